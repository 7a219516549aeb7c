//! Recordings and the live view in a real viewer: open-source Foxglove Studio 1.48 (the strict
//! floor of the Foxglove stack: what opens there opens in newer Foxglove and Lichtblick) in
//! headless Chromium, through ../shared/foxglove-studio (`install`, `studio-check`: the topics,
//! the time range and the viewer's own Problems list). Skipped, saying so, only when the
//! harness cannot be installed (no npm registry, no Chromium); every result after that is
//! real, and a harness failure (exit 2) fails the test. A check costs about half a minute of
//! both cores, so this is one test with three checks.

mod common;

use common::{cascade, root, tmp};
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

/// The harness, installed into target/foxglove-studio; `None` (said) where it cannot be.
fn harness() -> Option<(PathBuf, PathBuf)> {
    let tool = root().join("../shared/foxglove-studio");
    let cache = root().join("target/foxglove-studio");
    if !tool.join("studio-check").exists() {
        eprintln!("SKIPPED: {} is absent", tool.display());
        return None;
    }
    let o = Command::new(tool.join("install")).arg(&cache).output();
    match o {
        Ok(o) if o.status.success() => Some((tool, cache)),
        other => {
            eprintln!(
                "SKIPPED: the Foxglove Studio harness could not be installed ({other:?}); it needs the npm registry and Chromium"
            );
            None
        }
    }
}

/// `studio-check` with `args`, at nice 19: its exit code and its JSON report.
fn check(h: &(PathBuf, PathBuf), name: &str, args: &[&str]) -> (i32, serde_json::Value) {
    let json = h.1.join(format!("{name}.json"));
    let _ = std::fs::remove_file(&json);
    let status = Command::new("nice")
        .args(["-n", "19"])
        .arg(h.0.join("studio-check"))
        .arg(&h.1)
        .args(args)
        .arg("--json")
        .arg(&json)
        .status()
        .expect("studio-check runs");
    let report: serde_json::Value = std::fs::read(&json)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();
    let code = status.code().unwrap_or(-1);
    assert_ne!(code, 2, "{name}: harness failure: {}", report["error"]);
    eprintln!(
        "{name}: exit {code}, {} topics, data source {}, problems {}",
        report["topics"].as_array().map_or(0, |t| t.len()),
        report["data_source"],
        report["problems"]
    );
    (code, report)
}

/// The topics Studio lists.
fn topics(report: &serde_json::Value) -> Vec<String> {
    report["topics"]
        .as_array()
        .map(|t| {
            t.iter()
                .map(|x| x["name"].as_str().unwrap_or_default().to_string())
                .collect()
        })
        .unwrap_or_default()
}

/// Every topic a recording declares.
fn declared() -> Vec<String> {
    let mut t: Vec<String> = recorder::TOPICS.iter().map(|t| t.topic()).collect();
    t.sort();
    t
}

fn opens_whole(report: &serde_json::Value, code: i32, what: &str) {
    assert_eq!(
        code, 0,
        "{what}: Studio 1.48 lists problems: {}",
        report["problems"]
    );
    let mut seen = topics(report);
    seen.sort();
    assert_eq!(seen, declared(), "{what}: every topic");
}

/// The default flight for `duration` s into `out`, with the live view.
fn fly(out: &Path, duration: &str, live: bool) -> std::process::Child {
    let mut c = cascade();
    c.args([
        "fly",
        "--config",
        "configs/default.toml",
        "--duration",
        duration,
    ]);
    if live {
        c.args(["--live", "0"]);
    }
    c.arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn foxglove_studio_opens_the_recording_the_recovered_cut_and_the_live_view_on_the_flights_clock() {
    let Some(h) = harness() else {
        return;
    };
    let dir = tmp("viewer", "studio");

    // 1. live: Studio 1.48 connects as it does (the older subprotocol, at the door the logger
    // names), lists every topic, and its timeline is the flight's
    let whole = dir.join("whole");
    // long enough for Studio to load, connect and watch on a loaded machine
    let duration = 30.0;
    let mut flight = fly(&whole, &duration.to_string(), true);
    let mut err = std::io::BufReader::new(flight.stderr.take().unwrap());
    let marker = "Foxglove Studio 1.x: ws://127.0.0.1:";
    let door = loop {
        let mut line = String::new();
        assert!(err.read_line(&mut line).unwrap() > 0, "no live view said");
        if let Some(rest) = line.split(marker).nth(1) {
            break rest.trim().trim_end_matches(')').to_string();
        }
    };
    let drain = std::thread::spawn(move || {
        let mut rest = String::new();
        let _ = std::io::Read::read_to_string(&mut err, &mut rest);
        rest
    });
    // (a check that outlasted the flight would see the server close: a problem, exit 1)
    let url = format!("ws://127.0.0.1:{door}");
    let (code, live) = check(&h, "live", &["--ws", &url, "--seconds", "4"]);
    opens_whole(&live, code, "live");
    // flight time, not the viewer's clock (that would be ~1.8e9 s)
    let start = live["data_source"]["start_s"].as_f64().unwrap();
    let now = live["player"]["current_s"].as_f64().unwrap();
    assert!(
        (0.0..duration).contains(&start) && (start..=duration).contains(&now),
        "live timeline {start} .. {now} s"
    );
    let status = flight.wait().unwrap();
    let said = drain.join().unwrap();
    assert!(status.success(), "{said}");

    // 2. the file it recorded: every topic, the flight's whole duration, no problem
    let file = whole.join("recording-000.mcap");
    let (code, rec) = check(&h, "file", &["--file", file.to_str().unwrap()]);
    opens_whole(&rec, code, "recording");
    let d = rec["data_source"]["duration_s"].as_f64().unwrap();
    assert!((d - duration).abs() < 1e-3, "duration {d} s");

    // 3. a flight whose logger is killed: the file ends inside a chunk, with no summary (Studio
    // 1.48 refuses it: "Record content length … is too large"); recovered, it opens
    let cut = dir.join("cut");
    let mut flight = fly(&cut, "6", false);
    std::thread::sleep(Duration::from_secs(3));
    let mark = cut.display().to_string();
    let killed = Command::new("pkill")
        .args(["-9", "-f", &format!("stage logger .*{mark}")])
        .status()
        .unwrap();
    assert!(killed.success(), "the logger was running");
    let _ = flight.wait();
    let cut_file = cut.join("recording-000.mcap");
    let recovered = cut.join("recovered.mcap");
    let o = cascade()
        .arg("recover")
        .arg(&cut_file)
        .arg("--out")
        .arg(&recovered)
        .output()
        .unwrap();
    common::ok(&o);
    let (code, rec) = check(&h, "recovered", &["--file", recovered.to_str().unwrap()]);
    opens_whole(&rec, code, "recovered");
    let d = rec["data_source"]["duration_s"].as_f64().unwrap();
    assert!(d > 1.5 && d < 6.0, "what the logger kept: {d} s");
    let _ = std::fs::remove_dir_all(&dir);
}
