//! Against the real PX4: a PX4 SITL build (SIH quadrotor: commander, EKF2, PX4's attitude and
//! rate controllers, failsafes) that the machine provides in `PX4_SITL_DIR`, started fresh for
//! each flight by ../shared/px4-sitl/start-px4 on its own instance (ports shifted by the
//! instance number), the pipeline flying it through the MAVLink bridge with
//! configs/px4-sitl.toml: take-off, a square, a circle, landing. Where no build is provided
//! (`start-px4` exits 3, or the script is absent) each test prints "SKIPPED: …" with the
//! reason and returns; any other failure to start PX4 fails the test.
//!
//! What is asserted: PX4 reaches OFFBOARD and armed; the attitude setpoint PX4 flies
//! (its ATTITUDE_TARGET) is ours; the vehicle follows it; the pose streams come at the rate
//! asked for; the tilt stays within the configured limit. Flying on SIH's ground truth (the
//! motion-capture stand-in of the shipped config), the tracking RMS over the path is within
//! 5 cm and below that of PX4's own position controller flying the same path (the baseline,
//! same session, on its estimate); flying on PX4's estimate like the baseline, ours is no
//! worse than the baseline by more than the spread between flights. When our pipeline stops,
//! PX4 leaves OFFBOARD within its COM_OF_LOSS_T plus a heartbeat period. On motion capture
//! (configs/px4-mocap.toml: the truth forwarded to a PX4 whose EKF2 is booted on vision), PX4's
//! estimate follows the vision, ours tracks within 5 cm, and both ours on the motion capture and
//! ours on PX4's vision-fused estimate track closer than PX4's own position controller on it.

mod common;

use common::autopilot::{self, Sitl, bridge_report, messages, phases};
use common::{root, summary, tmp};
use mavlink::common::{MavAutopilot, MavMessage};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// One flight at a time: each is a real-time pipeline next to a real-time autopilot.
static SERIAL: Mutex<()> = Mutex::new(());

/// PX4's offboard-loss timeout (COM_OF_LOSS_T, SITL default) and its heartbeat period.
const COM_OF_LOSS_T_S: f64 = 1.0;
const PX4_HEARTBEAT_PERIOD_S: f64 = 1.0;
/// On PX4's GPS-grade estimate one flight's error is dominated by how the estimate happens to
/// drift: across flights the baseline's RMS spread over 0.38–0.69 m and ours over 0.21–0.39 m
/// (docs/px4.md), so one pair is compared with this allowance.
const BASELINE_SPREAD: f64 = 1.3;
/// The issue's goal: tracking RMS over the path after take-off, m.
const GOAL_RMS_M: f64 = 0.05;
/// The config's `max_tilt_deg`.
const MAX_TILT_DEG: f64 = 30.0;
/// The position gains for flying on PX4's estimate: those of configs/lmi-designed.toml.
const ESTIMATE_GAINS: &str = "synthesize = { decay_rate = 1.5, max_input = 8.0 }";
/// The port PX4 instance N sends its offboard link to.
const OFFBOARD_PORT: u16 = 14540;
/// PX4's custom main mode OFFBOARD (bits 16–23 of HEARTBEAT.custom_mode).
const PX4_MAIN_MODE_OFFBOARD: u32 = 6;

/// A running PX4 SITL instance, stopped when dropped.
struct Px4;

/// PX4's EKF2 booted for external vision instead of GPS, barometer and magnetometer, as
/// configs/px4-mocap.toml says: position, velocity and yaw from vision (EKF2_EV_CTRL 15),
/// vision the height reference, the noise floors at their minimum (position, attitude) or at
/// the bridge's stated velocity deviation, so the covariance the bridge sends counts.
const VISION_BOOT: [(&str, &str); 8] = [
    ("EKF2_EV_CTRL", "15"),
    ("EKF2_GPS_CTRL", "0"),
    ("EKF2_BARO_CTRL", "0"),
    ("EKF2_MAG_TYPE", "5"),
    ("EKF2_HGT_REF", "3"),
    ("EKF2_EVP_NOISE", "0.01"),
    ("EKF2_EVV_NOISE", "0.05"),
    ("EKF2_EVA_NOISE", "0.05"),
];

impl Px4 {
    /// PX4 SITL instance `instance`, ready for takeoff; `None` (said, "SKIPPED: …") where the
    /// machine provides no build.
    fn start(instance: u16) -> Option<Sitl> {
        Self::start_with(instance, &[])
    }

    /// PX4 SITL instance `instance` with the parameters `boot` set by its start script; with
    /// any, it is not awaited to be ready for takeoff (a PX4 booted for vision cannot be until
    /// the bridge streams it): the flight's handshake waits instead.
    fn start_with(instance: u16, boot: &[(&str, &str)]) -> Option<Sitl> {
        let mut env: Vec<(String, String)> = boot
            .iter()
            .map(|(n, v)| (format!("PX4_PARAM_{n}"), v.to_string()))
            .collect();
        if !boot.is_empty() {
            env.push(("PX4_READY".into(), "started".into()));
        }
        Sitl::start(
            "px4-sitl/start-px4",
            "target/px4-test",
            "px4",
            instance,
            &env,
        )
    }
}

/// The shipped bridge arguments (configs/px4-sitl.toml): fly on SIH's ground truth, the
/// motion-capture stand-in, with the attitude lead.
const SHIPPED_ARGS: &str = r#""--pose", "sim-truth", "--attitude-lead"]"#;
/// The shipped position gains (Theorem 1 synthesis, decay 3.5/s).
const SHIPPED_GAINS: &str = "synthesize = { decay_rate = 3.5, max_input = 40.0 }";

/// configs/px4-sitl.toml for PX4 instance `instance`, the bridge built next to the `cascade`
/// binary, with each `(shipped, instead)` of `edits` replaced and the flight cut to `duration`
/// s if given.
fn px4_config(dir: &Path, instance: u16, edits: &[(&str, &str)], duration: Option<f64>) -> PathBuf {
    config_of("px4-sitl.toml", dir, instance, edits, duration)
}

/// `configs/<name>` for PX4 instance `instance`, as [`px4_config`].
fn config_of(
    name: &str,
    dir: &Path,
    instance: u16,
    edits: &[(&str, &str)],
    duration: Option<f64>,
) -> PathBuf {
    let bridge = Path::new(env!("CARGO_BIN_EXE_cascade")).with_file_name("mavlink-bridge");
    assert!(
        bridge.exists(),
        "{} is not built: `cargo test --workspace` builds it (or `cargo build -p mavlink-bridge`)",
        bridge.display()
    );
    let mut text = std::fs::read_to_string(root().join("configs").join(name)).unwrap();
    let port = OFFBOARD_PORT + instance;
    let at = |p: u16| format!("\"--listen\", \"127.0.0.1:{p}\"");
    let mut edits = edits.to_vec();
    let (exe, listen) = (
        format!("executable = \"{}\"", bridge.display()),
        [at(OFFBOARD_PORT), at(port)],
    );
    edits.push(("executable = \"target/release/mavlink-bridge\"", &exe));
    edits.push((&listen[0], &listen[1]));
    let d = duration.map(|d| {
        (
            format!("duration_s = {d}"),
            format!("window_s = [9.0, {d}]"),
        )
    });
    if let Some((dur, win)) = &d {
        edits.push(("duration_s = 41.0", dur));
        edits.push(("window_s = [9.0, 35.0]", win));
    }
    for (shipped, instead) in edits {
        assert!(text.contains(shipped), "configs/{name} has no {shipped}");
        text = text.replace(shipped, instead);
    }
    let path = dir.join("px4.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// Flies `config` on the pipeline into `out`; returns when the flight is over.
fn fly(config: &Path, out: &Path) -> std::process::Output {
    let o = autopilot::fly(config, out);
    assert!(
        o.status.success(),
        "the flight failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// The whole path flown with the config's `edits` on PX4 instance `instance`: the
/// summary, the bridge's report and the flight's stderr; `None` where no PX4 build is
/// provided (said).
fn fly_path(
    instance: u16,
    name: &str,
    edits: &[(&str, &str)],
) -> Option<(serde_json::Value, serde_json::Value, String)> {
    fly_config("px4-sitl.toml", &[], instance, name, edits)
}

/// The whole path of `configs/<config>` flown as [`fly_path`], PX4 booted with `boot`.
fn fly_config(
    config: &str,
    boot: &[(&str, &str)],
    instance: u16,
    name: &str,
    edits: &[(&str, &str)],
) -> Option<(serde_json::Value, serde_json::Value, String)> {
    let _px4 = Px4::start_with(instance, boot)?;
    let dir = tmp("px4", name);
    let cfg = config_of(config, &dir, instance, edits, None);
    let out = dir.join("out");
    let o = fly(&cfg, &out);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    let (s, r) = (summary(&out), bridge_report(&out));
    eprintln!(
        "{name}: tracking RMS {:.3} m, max {:.3} m against the pose flown on; against SIH's ground truth RMS {:.3} m, max {:.3} m; max tilt {:.1}° (truth {:.1}°); pose rates {}; attitude vs PX4's setpoint {}; PX4's setpoint vs ours {}",
        s["rms_position_error_m"].as_f64().unwrap(),
        s["max_position_error_m"].as_f64().unwrap(),
        r["ground_truth"]["error_m"]["rms"].as_f64().unwrap(),
        r["ground_truth"]["error_m"]["max"].as_f64().unwrap(),
        s["max_tilt_deg"].as_f64().unwrap(),
        r["ground_truth"]["tilt_deg"]["max"].as_f64().unwrap(),
        r["pose_rate_hz_achieved"],
        r["attitude_vs_px4_target_deg"],
        r["px4_target_vs_ours_deg"],
    );
    Some((s, r, err))
}

/// What every flight of ours shows: the handshake, the hover throttle read from the vehicle,
/// PX4 flying our attitude, the pose streams, TIMESYNC, and the tilt within the config's 30°
/// (as PX4 reports the attitude and as SIH's ground truth has it).
fn assert_px4_flies_ours(r: &serde_json::Value, err: &str) {
    // streaming, OFFBOARD, armed, flying — and never lost while flying
    assert_eq!(
        phases(r),
        ["streaming", "request_offboard", "offboard", "flying"],
        "{err}"
    );
    assert!(
        err.contains("MPC_THR_HOVER is 0.500"),
        "read from the vehicle: {err}"
    );
    // the attitude PX4 flies is ours: its ATTITUDE_TARGET against the newest we sent
    let target = &r["px4_target_vs_ours_deg"];
    assert!(target["n"].as_u64().unwrap() > 1000, "{target}");
    assert!(target["rms"].as_f64().unwrap() < 1.0, "{target}");
    // and the vehicle follows it (within PX4's own attitude lag)
    let follow = &r["attitude_vs_px4_target_deg"];
    assert!(follow["rms"].as_f64().unwrap() < 10.0, "{follow}");
    // the pose streams at the rate asked for (250 Hz), not PX4's default tens of Hz
    let rates = &r["pose_rate_hz_achieved"];
    for m in ["attitude_quaternion", "local_position_ned"] {
        assert!(rates[m].as_f64().unwrap() > 100.0, "{m}: {rates}");
    }
    assert!(
        r["timesync"]["samples"].as_u64().unwrap() > 10,
        "{}",
        r["timesync"]
    );
    assert!(
        r["tilt_deg"]["max"].as_f64().unwrap() < MAX_TILT_DEG,
        "{}",
        r["tilt_deg"]
    );
    let truth = &r["ground_truth"];
    assert!(truth["error_m"]["n"].as_u64().unwrap() > 1000, "{truth}");
    assert!(
        truth["tilt_deg"]["max"].as_f64().unwrap() < MAX_TILT_DEG,
        "{truth}"
    );
}

fn rms(summary: &serde_json::Value) -> f64 {
    summary["rms_position_error_m"].as_f64().unwrap()
}

fn truth_rms(report: &serde_json::Value) -> f64 {
    report["ground_truth"]["error_m"]["rms"].as_f64().unwrap()
}

#[test]
fn our_cascade_flies_px4_along_the_path_within_5_cm_and_better_than_px4s_own_controller() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // the shipped config: on SIH's ground truth (the motion-capture stand-in)
    let Some((ours, r, err)) = fly_path(0, "mocap", &[]) else {
        return;
    };
    assert_px4_flies_ours(&r, &err);
    // the logger measures against the pose flown on, here the truth; the bridge against the
    // truth it took at its arrival
    let (ours_rms, ours_truth) = (rms(&ours), truth_rms(&r));
    assert!(ours_rms <= GOAL_RMS_M, "tracking RMS {ours_rms} m");
    assert!(
        ours_truth <= GOAL_RMS_M,
        "tracking RMS {ours_truth} m (bridge)"
    );

    // the baseline: PX4's position controller on the same path, from the same bridge, on
    // its own estimate (a PX4 user's setup); the logger measures it against that estimate,
    // the bridge against the truth
    let on_estimate = (
        SHIPPED_ARGS,
        r#""--pose", "estimate", "--setpoint", "position"]"#,
    );
    let (base, r, err) = fly_path(1, "position", &[on_estimate]).expect("PX4 started before");
    assert!(phases(&r).contains(&"flying".to_string()), "{err}");
    let (base_rms, base_truth) = (rms(&base), truth_rms(&r));
    eprintln!(
        "against SIH's truth: ours {ours_truth:.3} m RMS, PX4's position controller {base_truth:.3} m"
    );
    assert!(
        ours_truth < base_truth,
        "our cascade {ours_truth:.3} m RMS, PX4's own position controller {base_truth:.3} m"
    );

    // and with the same information: ours on PX4's estimate too, with the moderate gains
    // that suit an estimate that wanders (docs/px4.md), against the baseline's error from
    // the estimate it flew
    let (on_estimate, moderate) = (
        (SHIPPED_ARGS, r#""--pose", "estimate"]"#),
        (SHIPPED_GAINS, ESTIMATE_GAINS),
    );
    let (est, r, err) =
        fly_path(2, "estimate", &[on_estimate, moderate]).expect("PX4 started before");
    assert_px4_flies_ours(&r, &err);
    let est_rms = rms(&est);
    eprintln!(
        "against PX4's estimate: ours {est_rms:.3} m RMS, PX4's position controller {base_rms:.3} m"
    );
    assert!(est_rms < 0.6, "tracking RMS {est_rms} m");
    assert!(
        est_rms < BASELINE_SPREAD * base_rms,
        "our cascade {est_rms:.3} m RMS, PX4's own position controller {base_rms:.3} m"
    );
}

#[test]
fn when_our_pipeline_stops_px4_leaves_offboard_within_its_loss_timeout() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let instance = 3;
    let Some(_px4) = Px4::start(instance) else {
        return;
    };
    let dir = tmp("px4", "loss");
    // take off and stop while hovering at 2 m
    let cfg = px4_config(&dir, instance, &[], Some(11.0));
    let out = dir.join("out");
    let o = fly(&cfg, &out);
    let r = bridge_report(&out);
    assert!(
        phases(&r).contains(&"flying".to_string()),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let last_setpoint_ns = r["last_setpoint_monotonic_ns"].as_u64().unwrap();
    // PX4 still sends its heartbeats to our port; read its mode from them
    let sock = UdpSocket::bind(("127.0.0.1", OFFBOARD_PORT + instance)).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut buf = [0u8; 2048];
    let give_up = Instant::now() + Duration::from_secs(10);
    let mut left_at = None;
    let mut mode = 0;
    while left_at.is_none() && Instant::now() < give_up {
        let Ok((n, _)) = sock.recv_from(&mut buf) else {
            continue;
        };
        let now = runtime::clock::monotonic_ns();
        for m in messages(&buf[..n]) {
            if let MavMessage::HEARTBEAT(h) = m
                && h.autopilot == MavAutopilot::MAV_AUTOPILOT_PX4
            {
                mode = (h.custom_mode >> 16) & 0xff;
                if mode != PX4_MAIN_MODE_OFFBOARD {
                    left_at.get_or_insert(now);
                }
            }
        }
    }
    let left_at = left_at.expect("PX4 stayed in OFFBOARD for 10 s after our last setpoint");
    let after = (left_at - last_setpoint_ns) as f64 * 1e-9;
    eprintln!(
        "PX4 left OFFBOARD (main mode {PX4_MAIN_MODE_OFFBOARD} -> {mode}) seen {after:.2} s after our last setpoint"
    );
    assert!(
        after <= COM_OF_LOSS_T_S + PX4_HEARTBEAT_PERIOD_S + 0.5,
        "PX4 left OFFBOARD only {after:.2} s after our last setpoint"
    );
}

/// The bridge arguments of configs/px4-mocap.toml.
const MOCAP_ARGS: &str = r#""--vision", "sim-truth", "--pose", "sim-truth", "--attitude-lead"]"#;

/// What a flight on motion capture shows of PX4's EKF2: the pose forwarded at the rate the
/// issue asks (≥ 50 Hz), PX4's TIMESYNC requests answered (how it maps our stamps to its
/// clock), and its estimate on the pose it was given.
fn assert_px4_fuses_vision(r: &serde_json::Value) {
    let v = &r["vision"];
    assert_eq!(v["source"], "simtruth", "{v}");
    assert!(v["rate_hz_achieved"].as_f64().unwrap() >= 50.0, "{v}");
    assert!(
        r["timesync"]["vehicle_requests_answered"].as_u64().unwrap() > 10,
        "{}",
        r["timesync"]
    );
    // EKF2 fused it: its estimate within centimetres of the pose forwarded (GPS-grade EKF2
    // wanders 0.33 m RMS about SIH's truth, docs/px4.md)
    let e = &v["estimate_vs_vision_m"];
    assert!(e["n"].as_u64().unwrap() > 1000, "{e}");
    assert!(e["rms"].as_f64().unwrap() < VISION_FUSED_RMS_M, "{e}");
}

/// PX4's EKF2 estimate against the vision it fuses, RMS, m: an estimate on the motion
/// capture is within this of it (the forwarded pose's stated deviation is 1 cm).
const VISION_FUSED_RMS_M: f64 = 0.05;

#[test]
fn on_motion_capture_px4s_ekf2_fuses_it_and_our_cascade_tracks_closer_than_px4s_own_controller() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let boot = &VISION_BOOT;
    // ours on the motion capture itself (configs/px4-mocap.toml)
    let Some((_, r, err)) = fly_config("px4-mocap.toml", boot, 4, "vision-ours", &[]) else {
        return;
    };
    assert_px4_flies_ours(&r, &err);
    assert_px4_fuses_vision(&r);
    let ours = truth_rms(&r);
    assert!(
        ours <= GOAL_RMS_M,
        "tracking RMS {ours} m against SIH's truth"
    );
    let ours_tilt = r["ground_truth"]["tilt_deg"]["max"].as_f64().unwrap();
    let ours_thrust = r["px4_thrust_normalised"]["max"].as_f64().unwrap();

    // PX4's own position controller on its EKF2 fused with the same motion capture
    let position = (
        MOCAP_ARGS,
        r#""--vision", "sim-truth", "--pose", "sim-truth", "--setpoint", "position"]"#,
    );
    let (_, r, err) = fly_config("px4-mocap.toml", boot, 5, "vision-px4", &[position])
        .expect("PX4 started before");
    assert!(phases(&r).contains(&"flying".to_string()), "{err}");
    assert_px4_fuses_vision(&r);
    let px4 = truth_rms(&r);
    let px4_tilt = r["ground_truth"]["tilt_deg"]["max"].as_f64().unwrap();
    let px4_thrust = r["px4_thrust_normalised"]["max"].as_f64().unwrap();

    // ours on that same vision-fused estimate (mocap → PX4 EKF2 → offboard)
    let on_estimate = (
        MOCAP_ARGS,
        r#""--vision", "sim-truth", "--pose", "estimate", "--attitude-lead"]"#,
    );
    let (_, r, err) = fly_config("px4-mocap.toml", boot, 6, "vision-estimate", &[on_estimate])
        .expect("PX4 started before");
    assert_px4_flies_ours(&r, &err);
    assert_px4_fuses_vision(&r);
    let on_ekf2 = truth_rms(&r);
    let on_ekf2_tilt = r["ground_truth"]["tilt_deg"]["max"].as_f64().unwrap();
    eprintln!(
        "against SIH's truth, all on the motion capture: ours {ours:.3} m RMS (max tilt {ours_tilt:.1}°, thrust {ours_thrust:.2}), PX4's position controller {px4:.3} m (tilt {px4_tilt:.1}°, thrust {px4_thrust:.2}), ours on PX4's vision-fused EKF2 {on_ekf2:.3} m (tilt {on_ekf2_tilt:.1}°)"
    );
    assert!(
        ours < px4,
        "on the same motion capture: ours {ours:.3} m RMS, PX4's position controller {px4:.3} m"
    );
    assert!(
        on_ekf2 < px4,
        "on PX4's vision-fused estimate: ours {on_ekf2:.3} m RMS, PX4's position controller {px4:.3} m"
    );
}
