//! `cascade replay`: stages rerun on a recording's inputs. With the flight's own config every
//! output equals the recorded bytes (the pipeline's own fields — sequence, stage id, clock
//! stamps, the shell's flag bits — taken from the recording), on real-time recordings and on
//! lock-step ones of the shipped configs; with another law the report says where the outputs
//! differ, and nothing where they do not.

mod common;

use common::{cascade, ok, tmp};
use std::path::Path;

fn fly(config: &str, lockstep: bool, out: &Path) {
    let mut c = cascade();
    c.args(["fly", "--config", config, "--duration", "2"]);
    if lockstep {
        c.arg("--lockstep");
    }
    ok(&c.arg("--out").arg(out).output().unwrap());
}

fn replay(recording: &Path, args: &[&str], out: &Path) -> serde_json::Value {
    let o = cascade()
        .arg("replay")
        .arg(recording)
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    ok(&o);
    assert!(out.join("replay.png").exists());
    serde_json::from_str(&std::fs::read_to_string(out.join("replay.json")).unwrap()).unwrap()
}

fn stage<'a>(r: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    r["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["stage"] == name)
        .unwrap_or_else(|| panic!("no {name} in {r}"))
}

fn all_equal(r: &serde_json::Value, what: &str) {
    for s in r["stages"].as_array().unwrap() {
        assert!(s["compared"].as_u64().unwrap() >= 2000, "{what}: {s}");
        assert_eq!(s["identical"], s["compared"], "{what}: {s}");
        assert!(s["first_divergence"].is_null(), "{what}: {s}");
        assert_eq!(s["skipped"], 0, "{what}: {s}");
    }
}

#[test]
fn a_replay_with_the_flights_config_gives_the_recorded_bytes_on_every_shipped_config() {
    let dir = tmp("replay", "same");
    // real time where the config flies in real time; continuous-time configs fly lock-step
    for (config, lockstep) in [
        ("configs/default.toml", false),
        ("configs/noisy.toml", false),
        ("configs/lmi-designed.toml", false),
        ("configs/paper/example1.toml", true),
        ("configs/paper/experiment.toml", true),
        ("configs/paper/octorotor-0level.toml", true),
        ("configs/paper/octorotor-1level.toml", true),
    ] {
        let name = config.replace(['/', '.'], "_");
        let rec = dir.join(&name);
        fly(config, lockstep, &rec);
        let r = replay(&rec, &["--chain"], &rec.join("replay"));
        assert_eq!(r["stages"].as_array().unwrap().len(), 3);
        all_equal(&r, config);
        // each stage alone on its recorded inputs, too
        for s in ["estimator", "outer-loop", "inner-loop"] {
            let one = replay(&rec, &["--stage", s], &rec.join(s));
            all_equal(&one, &format!("{config} --stage {s}"));
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_replay_with_another_law_says_where_the_outputs_differ() {
    let dir = tmp("replay", "other");
    let rec = dir.join("flight");
    fly("configs/default.toml", false, &rec);
    // the geometric SE(3) law in the outer loop's place (and its SO(3) attitude loop)
    let text = std::fs::read_to_string(common::root().join("configs/default.toml")).unwrap();
    assert!(text.contains("outer = \"quad_1level\""));
    let other = dir.join("se3.toml");
    std::fs::write(
        &other,
        text.replace("outer = \"quad_1level\"", "outer = \"se3\""),
    )
    .unwrap();
    let r = replay(
        &rec,
        &["--chain", "--config", other.to_str().unwrap()],
        &dir.join("out"),
    );
    // the estimator is the same: equal everywhere
    let est = stage(&r, "estimator");
    assert_eq!(est["identical"], est["compared"], "{est}");
    // the law is not: the outputs it computes differ, by field, from early on
    let outer = stage(&r, "outer-loop");
    let d = &outer["first_divergence"];
    assert!(d["cycle"].as_u64().unwrap() <= 1, "{outer}");
    let fields: Vec<&str> = outer["fields"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["field"].as_str().unwrap())
        .collect();
    assert!(fields.contains(&"thrust"), "{fields:?}");
    // η_d is the trajectory's, the same for every law: never said to differ
    assert!(!fields.contains(&"position_d"), "{fields:?}");
    for f in outer["fields"].as_array().unwrap() {
        let (max, rms) = (f["max_abs"].as_f64().unwrap(), f["rms"].as_f64().unwrap());
        assert!(max > 0.0 && rms > 0.0 && rms <= max, "{f}");
    }
    let inner = stage(&r, "inner-loop");
    assert!(
        inner["identical"].as_u64().unwrap() < inner["compared"].as_u64().unwrap(),
        "{inner}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
