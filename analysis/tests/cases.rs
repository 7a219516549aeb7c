//! The paper's four cases and the default flight, run from their config files.

use analysis::sim::simulate;
use analysis::summary::{Summary, summarize};
use config::FlightConfig;
use std::path::Path;

fn run(path: &str, continuous: Option<bool>) -> Summary {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path);
    let mut cfg = FlightConfig::load(&p).unwrap();
    if let Some(c) = continuous {
        cfg.controller.continuous = c;
    }
    summarize(path, &cfg, &simulate(&cfg))
}

const PAPER: [&str; 4] = [
    "configs/paper/example1.toml",
    "configs/paper/octorotor-0level.toml",
    "configs/paper/octorotor-1level.toml",
    "configs/paper/experiment.toml",
];

#[test]
fn every_paper_case_converges_below_1mm_within_8s() {
    for case in PAPER {
        let s = run(case, None);
        assert!(
            s.continuous,
            "{case}: the paper configs reproduce the continuous-time figures"
        );
        assert_eq!(s.diverged_at_s, None, "{case}");
        let t = s.settle_1mm_s.unwrap_or(f64::INFINITY);
        assert!(t < 8.0, "{case}: |e| stays below 1 mm only from {t} s");
        assert!(
            s.final_position_error_m < 1e-6,
            "{case}: final error {}",
            s.final_position_error_m
        );
    }
}

#[test]
fn paper_cases_with_a_1khz_zero_order_hold_converge_below_1mm() {
    // the exact 1-level octorotor law too (the printed reading, with u_x, u_y at θ_d, keeps
    // |e| above 1 mm until 18 s under the hold)
    for case in PAPER {
        let s = run(case, Some(false));
        assert_eq!(s.diverged_at_s, None, "{case}");
        let t = s.settle_1mm_s.unwrap_or(f64::INFINITY);
        assert!(t < 8.0, "{case}: |e| stays below 1 mm only from {t} s");
        assert!(
            s.max_position_error_m < 5e-3,
            "{case}: max error in window {}",
            s.max_position_error_m
        );
    }
}

#[test]
fn the_se3_baseline_tracks_the_default_circle() {
    // the default flight (Kalman filter, rigid body, limits) with the one config value changed
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/default.toml");
    let mut cfg = FlightConfig::load(&p).unwrap();
    cfg.controller.outer = "se3".into();
    paper_inner_loop(&mut cfg);
    cfg.estimator.kind = config::EstimatorKind::Truth;
    let s = summarize("se3", &cfg, &simulate(&cfg));
    assert_eq!(s.diverged_at_s, None);
    assert!(
        s.rms_position_error_m < 1e-4,
        "RMS {}",
        s.rms_position_error_m
    );
    assert!(s.max_tilt_deg < 35.0, "tilt {}", s.max_tilt_deg);
}

#[test]
fn example1_performs_the_two_pitch_loops_of_the_paper() {
    // From the paper's initial state the ideal law flips the vehicle: θ ends near 4π (NOTES.md);
    // a wrapping θ_d would run away instead.
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/paper/example1.toml");
    let cfg = FlightConfig::load(&p).unwrap();
    let log = simulate(&cfg);
    let theta_end = log.records.last().unwrap().plant.euler[1];
    assert!(
        (theta_end - 4.0 * std::f64::consts::PI).abs() < 0.5,
        "θ(20 s) = {theta_end}"
    );
}

#[test]
fn default_flight_tracks_within_the_rotor_limits_after_the_entry() {
    // the default flies the Kalman filter on noisy motion capture and a MEMS IMU
    let s = run("configs/default.toml", None);
    let e = &s.estimation;
    assert_eq!(e.estimator, "eskf");
    assert!(
        e.rms_position_m < 2e-3,
        "estimation RMS {} m",
        e.rms_position_m
    );
    assert!(e.fixes > 2900 && e.dead_reckoning_cycles == 0, "{e:?}");
    let r = s.rotors.expect("rigid-body plant has rotors");
    assert_eq!(r.saturated_cycles, 0);
    assert!(
        r.min_speed_rad_s > r.limits_rad_s[0] && r.max_speed_rad_s < r.limits_rad_s[1],
        "{r:?}"
    );
    assert!(
        s.max_tilt_deg < 35.0,
        "the M100's max tilt is 35°, flew {}",
        s.max_tilt_deg
    );
    // millimetres: the estimate's noise, not the law, limits the tracking now
    assert!(
        s.rms_position_error_m < 5e-3,
        "RMS {}",
        s.rms_position_error_m
    );
    assert_eq!(s.flagged_cycles, [0; 5]);
}

#[test]
fn default_flight_on_ground_truth_tracks_to_a_fraction_of_a_millimetre() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/default.toml");
    let mut cfg = FlightConfig::load(&p).unwrap();
    paper_inner_loop(&mut cfg);
    cfg.estimator.kind = config::EstimatorKind::Truth;
    let s = summarize("truth", &cfg, &simulate(&cfg));
    assert!(
        s.rms_position_error_m < 1e-4,
        "RMS {}",
        s.rms_position_error_m
    );
}

#[test]
fn simulation_is_deterministic() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/default.toml");
    let mut cfg = FlightConfig::load(&p).unwrap();
    cfg.simulation.duration_s = 3.0;
    cfg.summary.window_s = [0.0, 3.0];
    let (a, b) = (simulate(&cfg), simulate(&cfg));
    let strip = |l: &analysis::sim::FlightLog| {
        l.records
            .iter()
            .map(|r| (r.plant, r.setpoint, r.command))
            .collect::<Vec<_>>()
    };
    assert!(strip(&a) == strip(&b));
}

/// The default flight's attitude loop replaced by the outer law's own (the paper's (21), or
/// SO(3) for `se3`), without the observer and guard: the laws that are exact on the model, so
/// on the truth they track to a fraction of a millimetre (the default's INDI lags: ~1.2 mm).
fn paper_inner_loop(cfg: &mut FlightConfig) {
    cfg.controller.inner = None;
    cfg.controller.guard = None;
    cfg.controller.disturbance_observer_rad_s = None;
}
