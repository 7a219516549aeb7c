//! Faults injected into real-time flights (`cascade fly --inject`): the plant's watchdog flies
//! the failsafe, the log keeps every cycle and the event, nothing is left running. Separate OS
//! processes over iceoryx2, one flight at a time: the end-to-end check of the supervisor's
//! signals, restarts and records. The rules themselves (deadlines, holds, the watchdog and
//! its release, rejections, injected delays and garbage) are tested to the cycle in memory by
//! shells.rs. No test here asserts a timing beyond the configured deadlines, counted in
//! control cycles.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Mutex;
use std::time::Duration;

static SERIAL: Mutex<()> = Mutex::new(());

mod common;
use common::{cascade, summary};

fn tmp(name: &str) -> PathBuf {
    common::tmp("faults", name)
}

fn fly(dir: &Path, duration: &str, inject: &[&str]) -> Output {
    fly_with(Path::new("configs/default.toml"), dir, duration, inject)
}

fn fly_with(config: &Path, dir: &Path, duration: &str, inject: &[&str]) -> Output {
    let mut c = cascade();
    c.arg("fly")
        .arg("--config")
        .arg(config)
        .args(["--duration", duration, "--out"])
        .arg(dir);
    for f in inject {
        c.args(["--inject", f]);
    }
    let child = c
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let o = child.wait_with_output().unwrap();
    // whatever the fault, the supervisor leaves no stage behind
    assert!(
        no_stage_left(pid),
        "a stage of flight {pid} is still running"
    );
    o
}

/// Flight times of log.csv and whether the plant flew its failsafe in each cycle.
fn failsafe_cycles(dir: &Path) -> (Vec<f64>, Vec<bool>) {
    let t = column(dir, "t").into_iter().map(Option::unwrap).collect();
    let fs = column::<u32>(dir, "plant_flags")
        .into_iter()
        .map(|f| f.unwrap() & protocol::flags::FAILSAFE != 0)
        .collect();
    (t, fs)
}

/// `configs/default.toml` with `extra` appended, written as `dir/name`.
fn default_with(dir: &Path, name: &str, extra: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let text = std::fs::read_to_string(common::root().join("configs/default.toml")).unwrap();
    let cfg = dir.join(name);
    std::fs::write(&cfg, text + extra).unwrap();
    cfg
}

/// A default flight in the background, its output silenced.
fn spawn_flight(dir: &Path, duration: &str) -> std::process::Child {
    cascade()
        .args([
            "fly",
            "--config",
            "configs/default.toml",
            "--duration",
            duration,
            "--out",
        ])
        .arg(dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap()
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
    // a failed stage fails the flight, with its own exit status (a service restarts on it)
    assert_eq!(o.status.code(), Some(5), "a failed stage fails the flight");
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
    // the failsafe's own exit status
    assert!(
        o.status.code() == Some(4) && err.contains("flew its failsafe"),
        "{:?} {err}",
        o.status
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
fn bad_injections_are_refused_naming_the_flag() {
    for (bad, says) in [
        ("kill:plant-sim@1", "the plant is the vehicle"),
        ("stop:estimator@1", "stop needs +W"),
        ("kill:estimator@-1", "must be a number >= 0"),
        ("freeze:estimator@1", "imu or fix"),
        ("drop:outer-loop@1,x", "integer >= 1"),
        ("nan:logger@1", "publishes nothing"),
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

/// Column `name` of every row, parsed (empty cells — a channel that did not arrive — as None).
fn column<T: std::str::FromStr>(dir: &Path, name: &str) -> Vec<Option<T>> {
    let (head, rows) = log_rows(dir);
    let c = col(&head, name);
    rows.iter().map(|r| r[c].parse().ok()).collect()
}

fn rejected(s: &serde_json::Value, stage: &str) -> serde_json::Value {
    s["pipeline"]["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|st| st["stage"] == stage)
        .unwrap()["rejected"]
        .clone()
}

fn total(v: &serde_json::Value) -> u64 {
    v.as_object()
        .unwrap()
        .values()
        .map(|x| x.as_u64().unwrap())
        .sum()
}

const STALE: u32 = protocol::flags::STALE_INPUT;

#[test]
fn a_restarted_outer_loop_resumes_tracking_and_the_flight_succeeds() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("restart");
    let cfg = default_with(
        &dir,
        "restart.toml",
        "\n[failsafe]\non_stage_failure = \"restart\"\n",
    );
    let out = dir.join("out");
    let before = common::iceoryx_files();
    let o = fly_with(&cfg, &out, "3", &["kill:outer-loop@1"]);
    assert_eq!(common::iceoryx_files(), before, "iceoryx2 files left");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let s = summary(&out);
    let events = s["pipeline"]["events"].to_string();
    assert!(events.contains("restarted outer-loop"), "{events}");
    let outer = s["pipeline"]["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|st| st["stage"] == "outer-loop")
        .unwrap()
        .clone();
    assert_eq!(
        (outer["restarts"].as_u64(), outer["exit"].as_str()),
        (Some(1), Some("exit status: 0"))
    );
    assert!(s["failsafe"].is_null());
    // the new process publishes setpoints again: the last second is flown on them, unflagged
    let cmd_flags: Vec<Option<u32>> = column(&out, "flags");
    assert!(
        cmd_flags[2000..]
            .iter()
            .all(|f| f.is_some_and(|f| f & STALE == 0))
    );
    assert!(s["rms_position_error_m"].as_f64().unwrap() < 0.02);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn nan_and_garbage_samples_are_rejected_counted_and_never_flown() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("garbage");
    let o = fly(
        &dir,
        "3",
        &["nan:estimator@1", "garbage:outer-loop@1.5+0.1"],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let s = summary(&dir);
    // one NaN estimate, seen by both its readers; 100 garbage setpoints (cycles 1500..1599)
    let (outer, inner) = (rejected(&s, "outer-loop"), rejected(&s, "inner-loop"));
    assert_eq!(outer["non_finite"], 1, "{outer}");
    assert_eq!(total(&outer), 1, "{outer}");
    assert_eq!(total(&inner), 101, "{inner}");
    // the logger records them too, and counts them (state, setpoint channels)
    let invalid = &s["pipeline"]["invalid"];
    assert_eq!(
        (invalid[2].as_u64(), invalid[3].as_u64()),
        (Some(1), Some(100)),
        "{invalid}"
    );
    let events = s["pipeline"]["events"].to_string();
    assert!(
        events.contains("outer-loop rejected 1 input sample(s): non_finite"),
        "{events}"
    );
    // the commands stay finite, the hold covers the garbage, no failsafe
    assert!(s["failsafe"].is_null());
    let (head, rows) = log_rows(&dir);
    for name in [
        "tau_tilde_psi",
        "tau_tilde_theta",
        "tau_tilde_phi",
        "tau_psi",
        "tau_theta",
        "tau_phi",
    ] {
        let c = col(&head, name);
        assert!(
            rows.iter()
                .all(|r| r[c].is_empty() || r[c].parse::<f64>().unwrap().is_finite())
        );
    }
    let cmd_flags: Vec<Option<u32>> = column(&dir, "flags");
    assert!(
        cmd_flags[1530..1600]
            .iter()
            .flatten()
            .all(|f| f & STALE != 0)
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_frozen_imu_is_detected_and_the_inner_loop_asks_for_the_failsafe() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("freeze");
    let o = fly(&dir, "3", &["freeze:imu@1"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("requested by the inner loop"), "{err}");
    let s = summary(&dir);
    let engaged = s["failsafe"]["engaged_at_s"].as_f64().unwrap();
    // stuck_imu_s (20 ms) + estimate_timeout_s (20 ms), before the command deadline (50 ms)
    assert!(
        (1.038..=1.045).contains(&engaged),
        "failsafe at {engaged} s"
    );
    let est_flags: Vec<Option<u32>> = column(&dir, "estimate_flags");
    let first = est_flags
        .iter()
        .position(|f| f.is_some_and(|f| f & STALE != 0))
        .unwrap();
    assert!((1019..=1022).contains(&first), "stale from cycle {first}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn shared_memory_is_owner_only() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    use std::os::unix::fs::PermissionsExt;
    let dir = tmp("perm");
    let before = common::iceoryx_files();
    let mut child = spawn_flight(&dir, "3");
    std::thread::sleep(Duration::from_millis(2000));
    let new: Vec<String> = common::iceoryx_files()
        .into_iter()
        .filter(|f| !before.contains(f))
        .collect();
    child.wait().unwrap();
    assert!(new.len() > 10, "the flight's files: {new:?}");
    for f in &new {
        if let Ok(m) = std::fs::metadata(f) {
            let mode = m.permissions().mode();
            assert_eq!(mode & 0o077, 0, "{} has mode {mode:o}", f);
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_restarted_estimator_starts_from_a_fix_settles_and_gets_the_vehicle_back() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("restart-estimator");
    let cfg = default_with(
        &dir,
        "rr.toml",
        "\n[failsafe]\non_stage_failure = \"restart\"\nrelease_after_s = 0.3\n",
    );
    let out = dir.join("out");
    let o = fly_with(&cfg, &out, "3", &["kill:estimator@1"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("restarted estimator") && err.contains("failsafe released"),
        "{err}"
    );
    let ef: Vec<Option<u32>> = column(&out, "estimate_flags");
    let (t, fs) = failsafe_cycles(&out);
    let first = fs.iter().position(|f| *f).unwrap();
    let last = fs.iter().rposition(|f| *f).unwrap();
    // the new filter's estimates are flagged until it settled, then the release follows
    let settled = (first..t.len())
        .find(|&i| ef[i].is_some_and(|f| f & STALE == 0))
        .unwrap();
    assert!(
        t[first] < 1.1 && t[settled] < 1.5,
        "failsafe {} settled {}",
        t[first],
        t[settled]
    );
    assert!(
        t[last] >= t[settled] + 0.29 && t[last] < t[settled] + 0.4,
        "released {}",
        t[last]
    );
    // back on the trajectory, on the new filter's estimate
    let s = summary(&out);
    assert!(s["final_position_error_m"].as_f64().unwrap() < 0.02, "{s}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_frozen_fix_is_refused_and_dead_reckoning_ends_in_the_failsafe() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("freeze-fix");
    let o = fly(&dir, "4", &["freeze:fix@1"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("requested by the inner loop"), "{err}");
    let s = summary(&dir);
    // the last good fix is from just before 1 s: dead reckoning after fix_timeout_s (0.25 s),
    // stale after max_dead_reckoning_s (2 s), failsafe within estimate_timeout_s (20 ms)
    let engaged = s["failsafe"]["engaged_at_s"].as_f64().unwrap();
    assert!((2.99..=3.03).contains(&engaged), "failsafe at {engaged} s");
    let ef: Vec<Option<u32>> = column(&dir, "estimate_flags");
    let dr = ef
        .iter()
        .position(|f| f.is_some_and(|f| f & protocol::flags::DEAD_RECKONING != 0))
        .unwrap();
    assert!(
        (1240..=1260).contains(&dr),
        "dead reckoning from cycle {dr}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
