//! The multi-process pipeline end to end: separate OS processes over iceoryx2. These tests
//! share the machine's iceoryx2 directories, so they run one at a time (a lock). No test
//! asserts a timing.

use iceoryx2::prelude::ZeroCopySend;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

static SERIAL: Mutex<()> = Mutex::new(());

mod common;
use common::{cascade, iceoryx_files, ok, root, summary};

fn tmp(name: &str) -> PathBuf {
    common::tmp("pipe", name)
}

/// Waits until a process of group `pgid` matches `pattern`; returns its pid.
fn wait_for_process(pgid: i32, pattern: &str) -> i32 {
    let since = Instant::now();
    loop {
        let ps = Command::new("pgrep")
            .args(["-g", &pgid.to_string(), "-f", pattern])
            .output()
            .unwrap();
        if let Some(pid) = String::from_utf8_lossy(&ps.stdout)
            .split_whitespace()
            .next()
        {
            return pid.parse().unwrap();
        }
        assert!(
            since.elapsed() < Duration::from_secs(60),
            "no process matching {pattern}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Runs `simulate` and `fly --lockstep` of `config` for `duration` s in `dir`; returns both
/// log.csv files and the flight's output folder.
fn simulate_and_fly_lockstep(
    config: &std::path::Path,
    duration: &str,
    dir: &std::path::Path,
) -> (Vec<u8>, Vec<u8>, PathBuf) {
    let (sim, fly) = (dir.join("sim"), dir.join("fly"));
    for (args, out) in [
        (&["simulate", "--no-plots"][..], &sim),
        (&["fly", "--lockstep"][..], &fly),
    ] {
        ok(&cascade()
            .args(args)
            .args(["--duration", duration, "--config"])
            .arg(config)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap());
    }
    (
        std::fs::read(sim.join("log.csv")).unwrap(),
        std::fs::read(fly.join("log.csv")).unwrap(),
        fly,
    )
}

/// A copy of `config` with ZOH (the pipeline cannot evaluate inside the plant's RK4 stages).
fn zoh_copy(config: &str, dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(root().join(config))
        .unwrap()
        .replace("continuous = true", "continuous = false");
    let p = dir.join(Path::new(config).file_name().unwrap());
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn lockstep_flights_equal_the_in_process_simulator_bit_for_bit() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("lockstep");
    for (config, duration) in [
        ("configs/default.toml", "3"),
        ("configs/noisy.toml", "1"),
        ("configs/paper/example1.toml", "2"),
        ("configs/paper/octorotor-1level.toml", "1"),
        ("configs/lmi-designed.toml", "1"),
    ] {
        let cfg = zoh_copy(config, &dir);
        let (a, b, fly) = simulate_and_fly_lockstep(cfg.as_ref(), duration, &dir);
        assert!(
            a.len() > 1000 && a == b,
            "{config}: lock-step log differs from simulate ({} vs {} bytes)",
            a.len(),
            b.len()
        );
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(fly.join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(
            s["pipeline"]["cycles_logged"],
            s["pipeline"]["cycles_expected"]
        );
        let stages = s["pipeline"]["stages"].as_array().unwrap();
        assert_eq!(stages.len(), 5);
        let pids: BTreeSet<u64> = stages
            .iter()
            .map(|st| st["pid"].as_u64().unwrap())
            .collect();
        assert_eq!(pids.len(), 5, "five separate processes");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn continuous_time_configs_fly_lock_step_equal_to_the_simulator_and_are_refused_in_real_time() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("continuous");
    for config in [
        "configs/paper/example1.toml",
        "configs/paper/octorotor-1level.toml",
    ] {
        let (a, b, _) = simulate_and_fly_lockstep(config.as_ref(), "0.3", &dir);
        assert!(
            a.len() > 1000 && a == b,
            "{config}: continuous lock-step log differs from simulate"
        );
    }
    let o = cascade()
        .args([
            "fly",
            "--duration",
            "1",
            "--config",
            "configs/paper/example1.toml",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("controller.continuous") && err.contains("--lockstep"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// A successful real-time flight of `config` for `duration` s into `dir`; its summary.
fn fly_real_time(config: &str, duration: &str, dir: &Path) -> serde_json::Value {
    let o = cascade()
        .args(["fly", "--duration", duration, "--config", config, "--out"])
        .arg(dir)
        .output()
        .unwrap();
    ok(&o);
    summary(dir)
}

#[test]
fn a_short_real_time_flight_converges() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("realtime");
    // starts 0.9 m off the path
    let s = fly_real_time("configs/lmi-designed.toml", "4", &dir);
    assert_eq!(s["pipeline"]["mode"], "realtime");
    let logged = s["pipeline"]["cycles_logged"].as_f64().unwrap();
    assert!(
        logged >= 0.9 * s["pipeline"]["cycles_expected"].as_f64().unwrap(),
        "{s}"
    );
    let final_err = s["final_position_error_m"].as_f64().unwrap();
    assert!(
        final_err < 0.05,
        "real-time flight did not converge: final error {final_err} m"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_default_flight_flies_in_real_time_on_the_filter_and_noisy_sensors() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("realtime-eskf");
    let s = fly_real_time("configs/default.toml", "4", &dir);
    let e = &s["estimation"];
    assert_eq!(e["estimator"], "eskf", "{s}");
    // 4 s at 100 Hz, the first 10 ms late: ~400 fixes reach the filter
    assert!(e["fixes"].as_u64().unwrap() > 350, "{e}");
    let est = e["rms_position_m"].as_f64().unwrap();
    assert!(est < 5e-3, "estimation RMS {est} m");
    let track = s["rms_position_error_m"].as_f64().unwrap();
    assert!(track < 1e-2, "tracking RMS {track} m");
    // five channels logged, none with gaps
    assert_eq!(s["pipeline"]["gaps"], serde_json::json!([0, 0, 0, 0, 0]));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn ctrl_c_and_the_end_of_a_flight_leave_no_process_and_no_iceoryx2_files() {
    use protocol::Plain;
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("ctrlc");
    // a first flight creates iceoryx2's machine-wide files; everything after must be transient
    ok(&cascade()
        .args(["fly", "--lockstep", "--duration", "0.5", "--out"])
        .arg(dir.join("warm"))
        .output()
        .unwrap());
    let before = iceoryx_files();
    ok(&cascade()
        .args(["fly", "--lockstep", "--duration", "1", "--out"])
        .arg(dir.join("end"))
        .output()
        .unwrap());
    assert_eq!(iceoryx_files(), before, "files left after a normal end");

    // Ctrl-C: SIGINT to the whole process group, as a terminal does
    use std::os::unix::process::CommandExt;
    let child = cascade()
        .args(["fly", "--duration", "60", "--out"])
        .arg(dir.join("int"))
        .process_group(0)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pgid = child.id() as i32;
    let log = dir.join("int").join("log.csv");
    // the supervisor starts the plant only once every other stage is ready
    wait_for_process(pgid, "stage plant-sim");
    std::thread::sleep(Duration::from_millis(1000));
    // SAFETY: signalling the process group we created.
    unsafe { libc::kill(-pgid, libc::SIGINT) };
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("interrupted"), "{err}");
    // SAFETY: probing the process group; ESRCH means no member is left.
    let alive = unsafe { libc::kill(-pgid, 0) } == 0;
    assert!(!alive, "a stage survived Ctrl-C");
    let rows = std::fs::read_to_string(&log)
        .map(|t| t.lines().count())
        .unwrap_or(0);
    assert!(
        rows > 100,
        "the log of an interrupted flight is written ({rows} rows)"
    );
    // the logger took everything the stages published before they stopped: the plant's last
    // cycle (its final heartbeat's count) is in the recording, and so is that heartbeat
    let (mut last_truth, mut plant_cycles) = (0, None);
    let seg = dir.join("int").join("recording-000.mcap");
    let info = recorder::read::read(&seg, |m| match m.channel {
        Some(protocol::Channel::Truth) => {
            last_truth = protocol::PlantSample::from_bytes(m.data).header.cycle;
        }
        Some(protocol::Channel::Heartbeat) => {
            let h = protocol::Heartbeat::from_bytes(m.data);
            if h.header.stage == protocol::StageId::Plant.wire() {
                plant_cycles = Some(h.cycles);
            }
        }
        _ => {}
    })
    .unwrap();
    assert!(info.unfinished.is_none(), "closed: {:?}", info.unfinished);
    let plant_cycles = plant_cycles.expect("the plant's heartbeats are recorded");
    assert_eq!(
        last_truth, plant_cycles,
        "the recording ends at cycle {last_truth}, the plant's last was {plant_cycles}"
    );
    assert_eq!(iceoryx_files(), before, "files left after Ctrl-C");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_hung_stage_is_detected_by_its_missing_heartbeats() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("hung");
    use std::os::unix::process::CommandExt;
    let child = cascade()
        .args(["fly", "--duration", "60", "--out"])
        .arg(&dir)
        .process_group(0)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pgid = child.id() as i32;
    // wait for the flight (the plant starts last), then freeze the outer loop (SIGSTOP: alive
    // but silent)
    wait_for_process(pgid, "stage plant-sim");
    let outer = wait_for_process(pgid, "stage outer-loop");
    std::thread::sleep(Duration::from_millis(1000));
    // SAFETY: signalling a process of the group we created.
    unsafe { libc::kill(outer, libc::SIGSTOP) };
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("outer-loop") && err.contains("heartbeat"),
        "{err}"
    );
    // SAFETY: probing the process group.
    assert!(
        unsafe { libc::kill(-pgid, 0) } != 0,
        "every stage was stopped"
    );
    // the frozen stage had to be killed: the next flight cleans its stale resources and flies
    ok(&cascade()
        .args(["fly", "--lockstep", "--duration", "0.2", "--out"])
        .arg(dir.join("after"))
        .output()
        .unwrap());
    std::fs::remove_dir_all(&dir).ok();
}

fn stage(name: &str, domain: &str) -> Command {
    let mut c = cascade();
    c.args([
        "stage",
        name,
        "--config",
        "configs/default.toml",
        "--domain",
        domain,
    ])
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    c
}

#[test]
fn a_stage_started_twice_is_refused() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let domain = format!("twice{}", std::process::id());
    let mut first = stage("estimator", &domain).spawn().unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let second = stage("estimator", &domain).output().unwrap();
    assert!(!second.status.success());
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(
        err.contains("another instance of this stage is already publishing"),
        "{err}"
    );
    // SAFETY: signalling our own child.
    unsafe { libc::kill(first.id() as i32, libc::SIGTERM) };
    assert!(
        first.wait().unwrap().success(),
        "the first instance stops cleanly on SIGTERM"
    );
}

/// A sample of another protocol version: same size, another type name.
#[derive(Clone, Copy, Debug)]
#[repr(C)]
#[derive(ZeroCopySend)]
#[type_name("cascade.SensorSample.v999")]
struct FutureSensorSample {
    bytes: [u8; std::mem::size_of::<protocol::SensorSample>()],
}

#[test]
fn a_protocol_version_mismatch_is_refused_with_a_clear_message() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    use iceoryx2::prelude::{NodeBuilder, ipc};
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let domain = format!("mismatch{}", std::process::id());
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let name = protocol::service_name(&domain, protocol::Channel::Sensors);
    let _future = node
        .service_builder(&name.as_str().try_into().unwrap())
        .publish_subscribe::<FutureSensorSample>()
        .open_or_create()
        .unwrap();
    let o = stage("estimator", &domain).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("protocol version mismatch"), "{err}");
}
