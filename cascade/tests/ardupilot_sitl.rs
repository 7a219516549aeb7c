//! Against the real ArduPilot: an ArduCopter SITL build (ArduPilot's own multicopter physics,
//! EKF3, its attitude and rate controllers, failsafes) that the machine provides in
//! `ARDUPILOT_SITL_DIR`, started fresh for each flight by ../shared/ardupilot-sitl/start-copter
//! on its own instance (ports shifted by ten per instance), the pipeline flying it through the
//! MAVLink bridge in GUIDED_NOGPS with configs/ardupilot-sitl.toml: on the ground until ArduCopter
//! allows arming, take-off, a square, a circle, landing. Where no build is provided
//! (`start-copter` exits 3, or the script is absent) each test prints "SKIPPED: …" with the
//! reason and returns; any other failure to start ArduPilot fails the test.
//!
//! What is asserted: the bridge knows ArduPilot by its heartbeat, reads its hover throttle and
//! refuses the two settings that would change what our thrust means (GUID_OPTIONS without
//! bit 3: a climb rate; ATC_ANGLE_BOOST on: divided by the tilt's cosine) — on the real
//! ArduPilot, before anything flies; GUIDED_NOGPS and armed, never lost; the attitude ArduPilot
//! targets is ours; the pose streams at the rate asked for; the tilt within the config's limit;
//! the tracking within a bound against SIH-like ground truth (SIM_STATE). When our pipeline
//! stops, ArduCopter holds our last setpoint for GUID_TIMEOUT (3 s), then levels and holds its
//! altitude by itself, armed and in GUIDED_NOGPS: its documented setpoint-loss behaviour.

mod common;

use common::autopilot::{Sitl, bridge_report, fly, messages, phases};
use common::{root, summary, tmp};
use mavlink::common::{MavAutopilot, MavMessage};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// One flight at a time: each is a real-time pipeline next to a real-time autopilot.
static SERIAL: Mutex<()> = Mutex::new(());

/// The UDP port ArduPilot instance I sends its MAVLink (SERIAL1) to: 14550 + 10 I.
const MAVLINK_PORT: u16 = 14550;
/// ArduCopter's GUIDED_NOGPS (HEARTBEAT.custom_mode).
const GUIDED_NOGPS: u32 = 20;
/// ArduCopter's setpoint timeout (GUID_TIMEOUT, default 3 s).
const GUID_TIMEOUT_S: f64 = 3.0;
/// The config's `max_tilt_deg`.
const MAX_TILT_DEG: f64 = 30.0;
/// The boot settings the config's header names: thrust as thrust, no angle boost, no disarming
/// while armed on the ground, facing north at ArduPilot's test field.
const BOOT: [(&str, &str); 4] = [
    ("AP_PARAM_GUID_OPTIONS", "8"),
    ("AP_PARAM_ATC_ANGLE_BOOST", "0"),
    ("AP_PARAM_DISARM_DELAY", "0"),
    ("RUN_COPTER_HOME", "-35.363261,149.165230,584,0"),
];
/// Tracking RMS against the ground truth over the path, m, that a flight of ours stays within.
const TRACKING_RMS_M: f64 = 0.10;

/// A running ArduCopter SITL instance, stopped when dropped.
struct Copter;

impl Copter {
    /// ArduCopter SITL instance `instance` booted with `boot` (environment of start-copter),
    /// past its BOOT state; `None` (said, "SKIPPED: …") where the machine provides no build.
    fn start(instance: u16, boot: &[(&str, &str)]) -> Option<Sitl> {
        let env: Vec<(String, String)> = boot
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        Sitl::start(
            "ardupilot-sitl/start-copter",
            "target/ardupilot-test",
            "copter",
            instance,
            &env,
        )
    }
}

/// The bridge's pose and setpoint arguments in configs/ardupilot-sitl.toml.
const SHIPPED_ARGS: &str = r#""--pose", "sim-truth", "--attitude-lead"]"#;

/// configs/ardupilot-sitl.toml for instance `instance`, the bridge built next to the `cascade`
/// binary, cut to `duration` s if given.
fn config(dir: &Path, instance: u16, duration: Option<f64>) -> PathBuf {
    config_with(dir, instance, duration, SHIPPED_ARGS)
}

/// As [`config`], the bridge's pose and setpoint arguments `args` instead of the shipped ones.
fn config_with(dir: &Path, instance: u16, duration: Option<f64>, args: &str) -> PathBuf {
    let bridge = Path::new(env!("CARGO_BIN_EXE_cascade")).with_file_name("mavlink-bridge");
    assert!(bridge.exists(), "{} is not built", bridge.display());
    let mut text = std::fs::read_to_string(root().join("configs/ardupilot-sitl.toml")).unwrap();
    let at = |p: u16| format!("\"--listen\", \"127.0.0.1:{p}\"");
    let mut edits = vec![
        (
            "executable = \"target/release/mavlink-bridge\"".to_string(),
            format!("executable = \"{}\"", bridge.display()),
        ),
        (at(MAVLINK_PORT), at(MAVLINK_PORT + 10 * instance)),
        (SHIPPED_ARGS.to_string(), args.to_string()),
    ];
    if let Some(d) = duration {
        edits.push(("duration_s = 91.0".into(), format!("duration_s = {d}")));
        edits.push((
            "window_s = [59.0, 85.0]".into(),
            format!("window_s = [59.0, {d}]"),
        ));
    }
    for (shipped, instead) in edits {
        assert!(
            text.contains(&shipped),
            "configs/ardupilot-sitl.toml has no {shipped}"
        );
        text = text.replace(&shipped, &instead);
    }
    let path = dir.join("ardupilot.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn the_bridge_refuses_an_ardupilot_whose_thrust_would_mean_something_else() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // ArduCopter's defaults: GUID_OPTIONS 0 (thrust = climb rate), ATC_ANGLE_BOOST 1
    let Some(_ap) = Copter::start(2, &[]) else {
        return;
    };
    let dir = tmp("ardupilot", "refused");
    // the bridge refuses at once: the flight ends there
    let o = fly(&config(&dir, 2, None), &dir.join("out"));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "flew: {err}");
    assert!(
        err.contains("the vehicle's GUID_OPTIONS is 0: bit 3 (8) must be set"),
        "{err}"
    );
    assert!(!err.contains("Flying"), "{err}");
}

/// One flight of the path with the bridge's `args` on a fresh ArduCopter instance `instance`:
/// the logger's summary, the bridge's report and the flight's stderr; `None` where no build
/// is provided (said).
fn fly_path(
    instance: u16,
    name: &str,
    args: &str,
) -> Option<(serde_json::Value, serde_json::Value, String)> {
    let _ap = Copter::start(instance, &BOOT)?;
    let dir = tmp("ardupilot", name);
    let out = dir.join("out");
    let o = fly(&config_with(&dir, instance, None, args), &out);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "the flight failed: {err}");
    let (s, r) = (summary(&out), bridge_report(&out));
    let truth = &r["ground_truth"];
    eprintln!(
        "{name}: tracking RMS {:.3} m (logger), against SIM_STATE RMS {:.3} m, max {:.3} m; max tilt {:.1}° (truth {:.1}°); thrust max {:.3}; pose rates {}; ArduPilot's target vs ours {}; attitude vs its target {}",
        s["rms_position_error_m"].as_f64().unwrap(),
        truth["error_m"]["rms"].as_f64().unwrap(),
        truth["error_m"]["max"].as_f64().unwrap(),
        s["max_tilt_deg"].as_f64().unwrap(),
        truth["tilt_deg"]["max"].as_f64().unwrap(),
        r["px4_thrust_normalised"]["max"].as_f64().unwrap(),
        r["pose_rate_hz_achieved"],
        r["px4_target_vs_ours_deg"],
        r["attitude_vs_px4_target_deg"],
    );
    assert_eq!(r["autopilot"], "ardupilot", "{err}");
    assert_eq!(
        phases(&r),
        ["streaming", "request_offboard", "offboard", "flying"],
        "{err}"
    );
    // the hover throttle read from the vehicle (ArduCopter's MOT_THST_HOVER)
    let hover = r["vehicle"]["parameters"]["MOT_THST_HOVER"]
        .as_f64()
        .unwrap();
    assert!(hover > 0.2 && hover < 0.6, "{hover}");
    assert!(err.contains("MOT_THST_HOVER is"), "{err}");
    // the streams asked for (ATTITUDE_TARGET at 250 Hz; ArduCopter's default is none)
    let rates = &r["pose_rate_hz_achieved"];
    assert!(
        rates["attitude_target"].as_f64().unwrap() > 100.0,
        "{rates}"
    );
    assert!(truth["error_m"]["n"].as_u64().unwrap() > 1000, "{truth}");
    for tilt in [&r["tilt_deg"], &truth["tilt_deg"]] {
        assert!(tilt["max"].as_f64().unwrap() < MAX_TILT_DEG, "{tilt}");
    }
    Some((s, r, err))
}

fn truth_rms(r: &serde_json::Value) -> f64 {
    r["ground_truth"]["error_m"]["rms"].as_f64().unwrap()
}

#[test]
fn our_cascade_flies_ardupilot_in_guided_nogps_closer_than_its_own_position_controller() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let Some((_, r, _)) = fly_path(0, "ours", SHIPPED_ARGS) else {
        return;
    };
    // the attitude ArduPilot targets is ours (its target is our quaternion, input-shaped)
    let target = &r["px4_target_vs_ours_deg"];
    assert!(target["rms"].as_f64().unwrap() < 5.0, "{target}");
    let ours = truth_rms(&r);
    assert!(
        ours < TRACKING_RMS_M,
        "tracking RMS {ours} m against SIM_STATE"
    );
    let ours_tilt = r["ground_truth"]["tilt_deg"]["max"].as_f64().unwrap();

    // the baseline: ArduCopter's own position controller on its EKF3, the same path (GUIDED,
    // a take-off command, then position, velocity and acceleration targets)
    let position = r#""--pose", "sim-truth", "--setpoint", "position"]"#;
    let (_, r, err) = fly_path(3, "position", position).expect("ArduPilot started before");
    assert!(
        r["acks"]
            .as_array()
            .unwrap()
            .iter()
            .any(|a| a["command"] == "MAV_CMD_NAV_TAKEOFF" && a["result"] == 0),
        "{err}"
    );
    let base = truth_rms(&r);
    let base_tilt = r["ground_truth"]["tilt_deg"]["max"].as_f64().unwrap();
    eprintln!(
        "against SIM_STATE: ours {ours:.3} m RMS (max tilt {ours_tilt:.1}°), ArduCopter's position controller {base:.3} m (max tilt {base_tilt:.1}°)"
    );
    assert!(
        ours < base,
        "ours {ours:.3} m RMS, ArduCopter's own position controller {base:.3} m"
    );
}

#[test]
fn when_our_pipeline_stops_ardupilot_levels_and_holds_after_its_guid_timeout() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let instance = 1;
    let Some(_ap) = Copter::start(instance, &BOOT) else {
        return;
    };
    let dir = tmp("ardupilot", "loss");
    let out = dir.join("out");
    // take off and stop while hovering at 2 m
    let o = fly(&config(&dir, instance, Some(62.0)), &out);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "the flight failed: {err}");
    let r = bridge_report(&out);
    assert!(phases(&r).contains(&"flying".to_string()), "{err}");
    let last_setpoint_ns = r["last_setpoint_monotonic_ns"].as_u64().unwrap();
    // ArduPilot still sends to our port: its heartbeats (mode, armed) and the streams the
    // bridge asked for (SIM_STATE's altitude, ATTITUDE_TARGET's thrust)
    let sock = UdpSocket::bind(("127.0.0.1", MAVLINK_PORT + 10 * instance)).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut buf = [0u8; 2048];
    let watch = Instant::now() + Duration::from_secs(8);
    let (mut modes, mut armed) = (Vec::new(), Vec::new());
    let mut alt: Vec<(f64, f64)> = Vec::new();
    while Instant::now() < watch {
        let Ok((n, _)) = sock.recv_from(&mut buf) else {
            continue;
        };
        let t = (runtime::clock::monotonic_ns() - last_setpoint_ns) as f64 * 1e-9;
        for m in messages(&buf[..n]) {
            match m {
                MavMessage::HEARTBEAT(h)
                    if h.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA =>
                {
                    modes.push(h.custom_mode);
                    armed.push(h.base_mode.bits() & 128 != 0);
                }
                MavMessage::SIM_STATE(s) => alt.push((t, f64::from(s.alt))),
                _ => {}
            }
        }
    }
    eprintln!(
        "after our last setpoint: modes {modes:?}, armed {armed:?}, altitude {:.2} m at {:.1} s … {:.2} m at {:.1} s",
        alt.first().map_or(f64::NAN, |a| a.1),
        alt.first().map_or(f64::NAN, |a| a.0),
        alt.last().map_or(f64::NAN, |a| a.1),
        alt.last().map_or(f64::NAN, |a| a.0),
    );
    assert!(!modes.is_empty(), "no heartbeat after the flight");
    // no failsafe, no mode change: armed, in GUIDED_NOGPS
    assert!(modes.iter().all(|&m| m == GUIDED_NOGPS), "{modes:?}");
    assert!(armed.iter().all(|&a| a), "{armed:?}");
    // after its timeout it holds its altitude by itself: within half a metre of where it was
    // when the timeout began, over the rest of the watch
    let at_timeout = alt
        .iter()
        .find(|(t, _)| *t >= GUID_TIMEOUT_S)
        .expect("SIM_STATE after the timeout")
        .1;
    let after: Vec<f64> = alt
        .iter()
        .filter(|(t, _)| *t >= GUID_TIMEOUT_S + 2.0)
        .map(|a| a.1)
        .collect();
    assert!(!after.is_empty());
    for a in after {
        assert!((a - at_timeout).abs() < 0.5, "{a} m against {at_timeout} m");
    }
}
