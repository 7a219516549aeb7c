//! `cascade gains` end to end, and configs whose gains are synthesized at load.
#![cfg(feature = "lmi")]

use cascade::sim::simulate;
use cascade::summary::summarize;
use config::FlightConfig;
use std::path::Path;
use std::process::Command;

fn cascade(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cascade"))
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .args(args)
        .output()
        .unwrap()
}

fn json(o: &std::process::Output) -> serde_json::Value {
    serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&o.stdout)))
}

#[test]
fn the_paper_configs_and_their_printed_certificates_certify() {
    for (cfg, cert) in [
        (
            "configs/paper/example1.toml",
            "configs/paper/example1-certificate.toml",
        ),
        (
            "configs/paper/octorotor-1level.toml",
            "configs/paper/octorotor-1level-certificate.toml",
        ),
    ] {
        let o = cascade(&[
            "gains",
            "certify",
            "--config",
            cfg,
            "--certificate",
            cert,
            "--json",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v = json(&o);
        assert_eq!(v["certified"], true);
        for l in ["position", "attitude"] {
            assert_eq!(v[l]["given"]["certified"], true, "{cfg} {l}");
            assert_eq!(v[l]["certificate"]["check"]["certified"], true, "{cfg} {l}");
            assert!(
                v[l]["certificate"]["check"]["lmi_eigs"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .all(|e| e.as_f64().unwrap() < 0.0)
            );
        }
    }
}

#[test]
fn unstable_gains_have_no_certificate_and_exit_nonzero() {
    let dir = std::env::temp_dir().join(format!("cascade-cert-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/paper/example1.toml"
    ))
    .unwrap();
    let bad = dir.join("unstable.toml");
    std::fs::write(
        &bad,
        text.replace("kv = [10.0, 10.0, 28.0]", "kv = [10.0, -10.0, 28.0]"),
    )
    .unwrap();
    let o = cascade(&["gains", "certify", "--config", bad.to_str().unwrap()]);
    assert!(!o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("NOT CERTIFIED") && out.contains("not stable"),
        "{out}"
    );
    // and the paper's X1 no longer certifies the changed gains
    let o = cascade(&[
        "gains",
        "certify",
        "--config",
        bad.to_str().unwrap(),
        "--certificate",
        "configs/paper/example1-certificate.toml",
    ]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("does NOT certify"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn synthesize_json_meets_the_spec_and_write_updates_the_config() {
    let o = cascade(&[
        "gains",
        "synthesize",
        "--loop",
        "attitude",
        "--decay-rate",
        "6",
        "--min-damping",
        "0.7",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v = json(&o);
    let d = &v["designs"][0];
    assert_eq!(d["loop"], "attitude");
    for p in d["check"]["poles"].as_array().unwrap() {
        let (re, im) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
        assert!(re <= -6.0 + 1e-6, "{re}");
        assert!(-re / re.hypot(im) >= 0.7 - 1e-6);
    }
    assert!(d["check"]["failures"].as_array().unwrap().is_empty());

    // --write replaces [gains.attitude] and keeps comments; the result loads and flies
    let dir = std::env::temp_dir().join(format!("cascade-write-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("flight.toml");
    std::fs::copy(
        concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/default.toml"),
        &path,
    )
    .unwrap();
    let o = cascade(&[
        "gains",
        "synthesize",
        "--loop",
        "attitude",
        "--decay-rate",
        "6",
        "--min-damping",
        "0.7",
        "--config",
        path.to_str().unwrap(),
        "--write",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("# 13-inch rotors"), "comments kept");
    let cfg = FlightConfig::load(&path).unwrap();
    let kp = d["gains"]["kp"][0][0].as_f64().unwrap();
    assert_eq!(cfg.gains.attitude.pd().kp[(0, 0)], kp);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn infeasible_specs_exit_nonzero_naming_what_to_relax() {
    let o = cascade(&[
        "gains",
        "synthesize",
        "--decay-rate",
        "30",
        "--max-input",
        "1",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("relax decay_rate or max_input"), "{err}");
}

#[test]
fn a_flight_with_synthesized_gains_converges_and_meets_its_decay() {
    let p = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/lmi-designed.toml"
    ));
    let cfg = FlightConfig::load(p).unwrap();
    for (g, alpha) in [
        (cfg.gains.position.pd(), 1.5),
        (cfg.gains.attitude.pd(), 10.0),
    ] {
        assert!(gains::check::poles(&g)[0].re <= -alpha + 1e-6);
    }
    let log = simulate(&cfg);
    let s = summarize("lmi-designed", &cfg, &log);
    assert!(s.settle_1cm_s.unwrap() < 8.0, "{s}");
    assert!(s.final_position_error_m < 1e-3, "{s}");
    assert_eq!(s.rotors.unwrap().saturated_cycles, 0);
}

#[test]
fn gains_are_either_numbers_or_specs() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/default.toml"
    ))
    .unwrap();
    let both = text.replace(
        "kv = [4.0, 4.0, 5.0]",
        "kv = [4.0, 4.0, 5.0]\nsynthesize = { decay_rate = 1.0 }",
    );
    let e = FlightConfig::from_toml(&both, "t").unwrap_err().to_string();
    assert!(e.contains("gains.position") && e.contains("either"), "{e}");
    let bad_spec = text.replace(
        "kp = [4.0, 4.0, 6.0]\nkv = [4.0, 4.0, 5.0]",
        "synthesize = { decay_rate = -1.0 }",
    );
    let e = FlightConfig::from_toml(&bad_spec, "t")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("gains.position.synthesize") && e.contains("decay_rate"),
        "{e}"
    );
    let unknown = text.replace(
        "kp = [4.0, 4.0, 6.0]\nkv = [4.0, 4.0, 5.0]",
        "synthesize = { decay = 1.0 }",
    );
    let e = FlightConfig::from_toml(&unknown, "t")
        .unwrap_err()
        .to_string();
    assert!(e.contains("decay"), "{e}");
}
