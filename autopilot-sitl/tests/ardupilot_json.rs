//! Against the real ArduPilot: an ArduCopter SITL build the machine provides in
//! `ARDUPILOT_SITL_DIR` flies our rigid-body plant through its JSON physics backend — its
//! EKF3 on the GPS, barometer and compass it synthesises from our state, its position,
//! attitude and rate controllers on our rotors — the path of configs/default.toml, in
//! lock-step. Where no build is provided each test prints "SKIPPED: …" with the reason and
//! returns; a build that is named but broken fails the test.
//!
//! What is asserted: the handshake (GUIDED heard, armed before the path, NAV_TAKEOFF
//! accepted); our frames (the JSON position from home, NED) read back in ArduCopter's EKF
//! origin, which it sets where the vehicle rests; lock-step (one frame per 1/1200 s of
//! physics, every frame answered); the position targets at their rate; the tracking against
//! our plant's truth within a bound, the tilt within ArduCopter's ANGLE_MAX; and the same flight twice
//! giving the same log, bit for bit.

use analysis::campaign::{Draw, Uncertainty};
use autopilot_sitl::ardupilot::{
    ArduPilotSitl, FRAME_RATE_HZ, Flight, PATH_START_S, TARGET_RATE_HZ,
};
use std::path::{Path, PathBuf};

/// Tracking RMS over the window that ArduCopter's own cascade stays within on the nominal
/// vehicle, m (measured 0.216 m: its position controller lags the 4 m/s circle).
const TRACKING_RMS_M: f64 = 0.40;

/// ArduCopter's lean angle limit (ANGLE_MAX, default 30°).
const ANGLE_MAX_DEG: f64 = 30.0;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The build, or None (SKIPPED printed) where the machine provides none.
fn sitl(instance: u16) -> Option<ArduPilotSitl> {
    let Some(dir) = std::env::var_os("ARDUPILOT_SITL_DIR") else {
        println!(
            "SKIPPED: no ArduPilot SITL build on this machine (ARDUPILOT_SITL_DIR is not set; docs/ardupilot.md says how to provide one)"
        );
        return None;
    };
    let mut s = ArduPilotSitl::new(PathBuf::from(dir)).expect("ARDUPILOT_SITL_DIR names a build");
    // clear of a campaign's instances (20, 21, …) and of hand-started ones (0, 1)
    s.base_instance = instance;
    s.work = std::env::temp_dir().join(format!("cascade-test-ardupilot-json-{instance}"));
    Some(s)
}

fn nominal() -> (config::FlightConfig, Draw) {
    let cfg = config::FlightConfig::load(&root().join("configs/default.toml")).unwrap();
    let draw = Draw::nominal(&cfg);
    (cfg, draw)
}

fn fly(s: &ArduPilotSitl) -> (config::FlightConfig, Flight) {
    let (cfg, draw) = nominal();
    let f = s
        .fly_draw(&cfg, &draw, &Uncertainty::default(), s.base_instance)
        .expect("ArduCopter flies our plant");
    (cfg, f)
}

#[test]
fn arducopter_flies_our_plant_in_lock_step_and_tracks_the_path() {
    let Some(s) = sitl(40) else { return };
    let (cfg, f) = fly(&s);
    let x = &f.facts;
    println!(
        "{} frames, {:.1} s of physics in {:.1} s ({:.1}x real time); GUIDED {:?} s, armed {:?} s, take-off {:?} s; origin {:?}; {} targets",
        x.frames,
        x.sim_s,
        x.wall_s,
        x.sim_s / x.wall_s,
        x.guided_at_s,
        x.armed_at_s,
        x.takeoff_at_s,
        x.origin_ned_m,
        x.position_targets
    );
    assert_eq!(x.failure, None);
    // the handshake, all before the path starts
    let armed = x.armed_at_s.expect("armed");
    let takeoff = x.takeoff_at_s.expect("NAV_TAKEOFF accepted");
    assert!(x.guided_at_s.expect("GUIDED") <= armed);
    assert!(armed <= takeoff && takeoff < PATH_START_S);
    // the vehicle rests 5 m east of home (our (5, 0, 0)): ArduCopter's EKF origin is there, so
    // it read our JSON position as NED from home (degE7 resolution: 1.1 cm; its GPS model's
    // fix ~1 cm)
    let o = x.origin_ned_m.expect("GPS_GLOBAL_ORIGIN heard");
    let off = ((o[0] - 0.0).powi(2) + (o[1] - 5.0).powi(2) + o[2].powi(2)).sqrt();
    assert!(off < 0.05, "EKF origin {o:?}, 5 m east expected");
    // lock-step: one frame per 1/1200 s, the log one record per frame of the path
    assert_eq!(x.frame_rate_hz, FRAME_RATE_HZ);
    let frame = 1.0 / f64::from(FRAME_RATE_HZ);
    assert!((x.sim_s - x.frames as f64 * frame).abs() < 1e-9);
    let duration = cfg.simulation.duration_s;
    let n = f.log.records.len() as f64;
    assert!((n - duration / frame).abs() <= 2.0, "{n} records");
    // position targets at their rate through the path
    assert!(x.position_targets as f64 >= 0.95 * TARGET_RATE_HZ * duration);
    // ArduCopter's cascade tracked the moving path on our plant, within its tilt limit
    let sm = analysis::summary::summarize("ardupilot", &cfg, &f.log);
    println!(
        "tracking RMS {:.3} m, max {:.3} m, tilt {:.1} deg",
        sm.rms_position_error_m, sm.max_position_error_m, sm.max_tilt_deg
    );
    assert!(sm.diverged_at_s.is_none());
    assert!(
        sm.rms_position_error_m < TRACKING_RMS_M,
        "{}",
        sm.rms_position_error_m
    );
    assert!(sm.max_tilt_deg < ANGLE_MAX_DEG, "{}", sm.max_tilt_deg);
}

#[test]
fn the_same_flight_twice_gives_the_same_log_bit_for_bit() {
    let Some(s) = sitl(42) else { return };
    let (_, a) = fly(&s);
    let (_, b) = fly(&s);
    assert_eq!(a.log.records.len(), b.log.records.len());
    let first_difference = a
        .log
        .records
        .iter()
        .zip(&b.log.records)
        .position(|(p, q)| p.plant != q.plant || p.command != q.command);
    assert_eq!(
        first_difference, None,
        "the two flights differ from record {first_difference:?} on"
    );
    assert_eq!(a.facts.takeoff_at_s, b.facts.takeoff_at_s);
}
