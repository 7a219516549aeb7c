//! Faults injected into real-time flights (`cascade fly --inject`): the plant's watchdog flies
//! the failsafe, the log keeps every cycle and the event, nothing is left running. Separate OS
//! processes over iceoryx2, one flight at a time. No test asserts a timing beyond the
//! configured deadlines, counted in control cycles.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Mutex;
use std::time::{Duration, Instant};

static SERIAL: Mutex<()> = Mutex::new(());

mod common;
use common::{cascade, summary};

fn tmp(name: &str) -> PathBuf {
    common::tmp("faults", name)
}

fn fly(dir: &Path, duration: &str, inject: &[&str]) -> Output {
    let mut c = cascade();
    c.args([
        "fly",
        "--config",
        "configs/default.toml",
        "--duration",
        duration,
        "--out",
    ])
    .arg(dir);
    for f in inject {
        c.args(["--inject", f]);
    }
    c.output().unwrap()
}

/// Rows of log.csv as maps of column → value.
fn log_rows(dir: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(dir.join("log.csv")).unwrap();
    let mut lines = text.lines();
    let head: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (head, rows)
}

fn col(head: &[String], name: &str) -> usize {
    head.iter().position(|h| h == name).unwrap()
}

/// No process of the flight whose supervisor had `pid` is alive.
fn no_stage_left(pid: u32) -> bool {
    let o = Command::new("pgrep")
        .args(["-f", &format!("--domain fly{pid}x")])
        .output()
        .unwrap();
    o.stdout.is_empty()
}

#[test]
fn a_killed_inner_loop_gives_the_failsafe_within_the_deadline_and_the_log_keeps_every_cycle() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("kill");
    let o = fly(&dir, "5", &["kill:inner-loop@1.5"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "a failed stage fails the flight");
    assert!(
        err.contains("inner-loop failed") && err.contains("failsafe"),
        "{err}"
    );
    let s = summary(&dir);
    let fs = &s["failsafe"];
    let engaged = fs["engaged_at_s"].as_f64().expect("the failsafe engaged");
    // the last command applied is the one of the cycle before the kill: the failsafe engages
    // command_timeout_s (50 cycles) after it, give or take the cycle in flight
    let (head, rows) = log_rows(&dir);
    assert_eq!(rows.len(), 5001, "every cycle is in the log");
    let (t, flags, z, pf) = (
        col(&head, "t"),
        col(&head, "flags"),
        col(&head, "z"),
        col(&head, "plant_flags"),
    );
    let last_cmd = rows
        .iter()
        .filter(|r| !r[flags].is_empty())
        .map(|r| r[t].parse::<f64>().unwrap())
        .fold(0.0, f64::max);
    let late = engaged - last_cmd;
    assert!(
        (0.049..=0.052).contains(&late),
        "failsafe {late} s after the last command (deadline 0.05 s)"
    );
    // flagged from then on, in every cycle
    let flagged: Vec<bool> = rows
        .iter()
        .map(|r| r[pf].parse::<u32>().unwrap() & protocol::flags::FAILSAFE != 0)
        .collect();
    let first = flagged.iter().position(|f| *f).unwrap();
    assert!(flagged[first..].iter().all(|f| *f) && first == (engaged * 1000.0).round() as usize);
    // the hold keeps the altitude (floor: 5 cm below), then the descent takes it down
    let z0 = fs["altitude_at_engagement_m"].as_f64().unwrap();
    let min_hold = fs["min_altitude_during_hold_m"].as_f64().unwrap();
    assert!(
        min_hold > z0 - 0.05,
        "dropped to {min_hold} from {z0} during the hold"
    );
    let z_end: f64 = rows.last().unwrap()[z].parse().unwrap();
    // the vertical loop ż → −0.5 m/s is first order with τ = 1/k_v = 0.5 s: the drop after T s
    // of descent is v (T − τ (1 − e^{−T/τ}))
    let (v, tau, big_t) = (0.5, 0.5, 5.0 - engaged - 2.0);
    let want = v * (big_t - tau * (1.0 - (-big_t / tau).exp()));
    assert!(
        (z0 - z_end - want).abs() < 0.05,
        "descended {} m in {big_t} s, the first-order descent {want} m",
        z0 - z_end
    );
    // the event is in the summary, and nothing is left behind
    let events = s["pipeline"]["events"].to_string();
    assert!(events.contains("SIGKILL into inner-loop") && events.contains("inner-loop failed"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_stopped_estimator_trips_the_watchdog_and_the_flight_ends_cleanly() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("stop");
    let o = fly(&dir, "4", &["stop:estimator@1.0+0.5"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("flew its failsafe"),
        "{err}"
    );
    let s = summary(&dir);
    let engaged = s["failsafe"]["engaged_at_s"].as_f64().unwrap();
    assert!((1.0..1.1).contains(&engaged), "failsafe at {engaged} s");
    // the estimator came back (not a hang): every stage ended normally, every cycle logged
    for st in s["pipeline"]["stages"].as_array().unwrap() {
        assert_eq!(st["exit"], "exit status: 0", "{st}");
    }
    assert_eq!(s["pipeline"]["cycles_in_log"], 4001);
    let events = s["pipeline"]["events"].to_string();
    assert!(events.contains("SIGSTOP into estimator") && events.contains("SIGCONT into estimator"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_killed_supervisor_leaves_a_written_log_and_no_stage() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("supervisor");
    let mut child = cascade()
        .args([
            "fly",
            "--config",
            "configs/default.toml",
            "--duration",
            "30",
            "--out",
        ])
        .arg(&dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let pid = child.id();
    std::thread::sleep(Duration::from_secs(4));
    child.kill().unwrap(); // SIGKILL: no chance to stop anything
    child.wait().unwrap();
    // the stages get SIGTERM from the kernel (PR_SET_PDEATHSIG); the logger writes its files
    let since = Instant::now();
    while !(dir.join("summary.json").exists() && no_stage_left(pid)) {
        assert!(
            since.elapsed() < Duration::from_secs(15),
            "no log, or stages left running"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let (_, rows) = log_rows(&dir);
    assert!(rows.len() > 1000, "{} cycles logged", rows.len());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_injections_are_refused_naming_the_flag() {
    for (bad, says) in [
        ("kill:plant-sim@1", "not one of"),
        ("stop:estimator@1", "stop:STAGE@T+D"),
        ("kill:estimator@-1", "seconds >= 0"),
        ("freeze:estimator@1", "expected"),
    ] {
        let o = cascade()
            .args([
                "fly",
                "--duration",
                "1",
                "--out",
                "/tmp/never",
                "--inject",
                bad,
            ])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains("--inject") && err.contains(says),
            "{bad}: {err}"
        );
    }
}
