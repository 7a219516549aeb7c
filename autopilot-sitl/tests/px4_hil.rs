//! Against the real PX4: a PX4 SITL build the machine provides in `PX4_SITL_DIR` (airframe
//! 10016 with our vehicle's rotor geometry and hover thrust) flies our rigid-body plant
//! through `simulator_mavlink` — EKF2 on the IMU, magnetometer, barometer and GPS we
//! synthesise from our state, its position, attitude and rate controllers and control
//! allocation on our rotors — the path of configs/default.toml, in lock-step. Where no build
//! is provided each test prints "SKIPPED: …" with the reason and returns; a build that is
//! named but broken fails the test.
//!
//! What is asserted: OFFBOARD and armed before the path; EKF2's origin at the fix where the
//! vehicle rests (our GPS read back through PX4); lock-step (one 250-Hz frame per
//! HIL_ACTUATOR_CONTROLS, PX4's clock ours); EKF2 within a bound of our truth; the tracking
//! within a bound, the tilt within PX4's MPC_TILTMAX_AIR; the same flight twice within 5 mm
//! of RMS (measured 0.562–0.564 m over eleven flights: PX4's start script and MAVLink receiver
//! run on the wall clock, so not bit for bit: docs/autopilots.md).

use analysis::campaign::{Draw, Uncertainty};
use autopilot_sitl::ardupilot::{Flight, TARGET_RATE_HZ};
use autopilot_sitl::px4::{FRAME_RATE_HZ, PATH_START_S, Px4Sitl};
use std::path::{Path, PathBuf};

/// Tracking RMS over the window that PX4's own cascade stays within on the nominal vehicle,
/// m (measured 0.56 m: its position controller at its default gains lags the 4 m/s circle).
const TRACKING_RMS_M: f64 = 0.9;
/// EKF2 against our truth over the window, m (measured 4 cm on a 30-cm GPS).
const ESTIMATE_RMS_M: f64 = 0.15;
/// PX4's tilt limit in position control (MPC_TILTMAX_AIR, default 45°).
const TILT_MAX_DEG: f64 = 45.0;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The build, or None (SKIPPED printed) where the machine provides none.
fn sitl(instance: u16) -> Option<Px4Sitl> {
    let Some(dir) = std::env::var_os("PX4_SITL_DIR") else {
        println!(
            "SKIPPED: no PX4 SITL build on this machine (PX4_SITL_DIR is not set; docs/px4.md says how to provide one)"
        );
        return None;
    };
    let mut s = Px4Sitl::new(PathBuf::from(dir)).expect("PX4_SITL_DIR names a build");
    // clear of a campaign's instances (4, 5, …) and of hand-started ones (0, 1)
    s.base_instance = instance;
    s.work = std::env::temp_dir().join(format!("cascade-test-px4-hil-{instance}"));
    Some(s)
}

fn fly(s: &Px4Sitl) -> (config::FlightConfig, Flight) {
    let cfg = config::FlightConfig::load(&root().join("configs/default.toml")).unwrap();
    let draw = Draw::nominal(&cfg);
    let f = s
        .fly_draw(&cfg, &draw, &Uncertainty::default(), s.base_instance)
        .expect("PX4 flies our plant");
    (cfg, f)
}

#[test]
fn px4_flies_our_plant_in_lock_step_and_tracks_the_path() {
    let Some(s) = sitl(7) else { return };
    let (cfg, f) = fly(&s);
    let x = &f.facts;
    println!(
        "{} frames, {:.1} s of PX4's clock in {:.1} s ({:.1}x real time); OFFBOARD {:?} s, armed {:?} s; origin {:?}; {} targets; EKF2 {:.3} m RMS",
        x.frames,
        x.sim_s,
        x.wall_s,
        x.sim_s / x.wall_s,
        x.guided_at_s,
        x.armed_at_s,
        x.origin_ned_m,
        x.position_targets,
        x.estimate_rms_m()
    );
    assert_eq!(x.failure, None);
    let armed = x.armed_at_s.expect("armed");
    assert!(x.guided_at_s.expect("OFFBOARD") <= armed && armed < PATH_START_S);
    // EKF2's origin is the fix where the vehicle rests, 5 m east of home
    let o = x.origin_ned_m.expect("GPS_GLOBAL_ORIGIN heard");
    assert!(
        o[0].abs() < 0.02 && (o[1] - 5.0).abs() < 0.02 && o[2].abs() < 0.01,
        "{o:?}"
    );
    // lock-step: PX4's clock is our frames'
    let frame = 1.0 / f64::from(FRAME_RATE_HZ);
    assert!((x.sim_s - x.frames as f64 * frame).abs() < 1e-9);
    let duration = cfg.simulation.duration_s;
    assert!((f.log.records.len() as f64 - duration / frame).abs() <= 2.0);
    assert!(x.position_targets as f64 >= 0.95 * TARGET_RATE_HZ * (PATH_START_S + duration - 1.0));
    // EKF2 on our sensors follows our truth
    assert!(x.estimate_samples > 100);
    assert!(
        x.estimate_rms_m() < ESTIMATE_RMS_M,
        "{}",
        x.estimate_rms_m()
    );
    let sm = analysis::summary::summarize("px4", &cfg, &f.log);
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
    assert!(sm.max_tilt_deg < TILT_MAX_DEG, "{}", sm.max_tilt_deg);
}

/// Two flights of the same draw agree within this RMS, m (0.9 % of it).
const REPEAT_RMS_M: f64 = 0.005;

#[test]
fn the_same_flight_twice_agrees_within_5_mm_of_rms() {
    let Some(s) = sitl(8) else { return };
    let (cfg, a) = fly(&s);
    let (_, b) = fly(&s);
    let rms = |f: &Flight| analysis::summary::summarize("px4", &cfg, &f.log).rms_position_error_m;
    let (ra, rb) = (rms(&a), rms(&b));
    println!("RMS {ra:.5} m and {rb:.5} m");
    assert!((ra - rb).abs() < REPEAT_RMS_M, "{ra} vs {rb}");
}
