//! Limits that degrade gracefully: from large offsets (11 m off the path, 90° of yaw, upside
//! down, 30 m too high, 10 m too low) the limited outer loop never commands beyond its tilt or
//! thrust limit, never climbs above the path's altitude (or its start) by more than a margin,
//! and converges — where the first limit, which kept the thrust m‖w‖ while cutting the tilt,
//! climbed away (6.7 km in 30 s from 11 m off with a 25° limit).

use analysis::sim::{FlightLog, simulate};
use config::FlightConfig;
use std::f64::consts::{FRAC_PI_2, PI};
use std::path::Path;

/// How far above both the start and the path the vehicle may rise, m.
const CLIMB_MARGIN_M: f64 = 0.5;
/// The commanded tilt is within the limit at every cycle. The vehicle's own tilt lags it: at
/// the start the command steps onto the limit (or the vehicle starts upside down), and the
/// attitude loop (decay rate 10/s) gets this long to take the step up…
const ATTITUDE_SETTLE_S: f64 = 1.0;
/// …after which the flown tilt stays within this of the limit (its tracking error while the
/// command slides along the limit), deg.
const TILT_TRACKING_DEG: f64 = 2.0;
/// Convergence: the error at the end of the flight, m.
const FINAL_ERROR_M: f64 = 0.01;

struct Case {
    name: &'static str,
    config: &'static str,
    start: [f64; 3],
    euler: [f64; 3],
    tilt_deg: Option<f64>,
    thrust_hover_ratio: Option<f64>,
    duration_s: f64,
}

fn fly(c: &Case) -> (FlightConfig, FlightLog) {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(c.config);
    let mut cfg = FlightConfig::load(&p).unwrap();
    cfg.plant.initial.position_m = c.start;
    cfg.plant.initial.euler_rad = c.euler;
    cfg.controller.max_tilt_deg = c.tilt_deg;
    let hover = cfg.vehicle.mass_kg * cfg.vehicle.gravity_m_s2;
    cfg.controller.max_thrust_n = c.thrust_hover_ratio.map(|r| r * hover);
    cfg.simulation.duration_s = c.duration_s;
    cfg.summary.window_s = [0.5 * c.duration_s, c.duration_s];
    cfg.validate().unwrap();
    let log = simulate(&cfg);
    (cfg, log)
}

/// Tilt of the body z axis from the vertical, rad, from a quaternion (w, x, y, z).
fn tilt_of_quaternion(q: [f64; 4]) -> f64 {
    (1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))
        .clamp(-1.0, 1.0)
        .acos()
}

/// Tilt of ξ = (ψ, θ, φ), rad.
fn tilt_of_euler(xi: [f64; 3]) -> f64 {
    (xi[1].cos() * xi[2].cos()).clamp(-1.0, 1.0).acos()
}

fn check(c: &Case) {
    let (cfg, log) = fly(c);
    let r = &log.records;
    let top = r
        .iter()
        .map(|x| x.setpoint.position_d[2])
        .fold(c.start[2], f64::max);
    for x in r {
        let t = x.plant.header.t;
        let z = x.plant.position[2];
        assert!(
            z <= top + CLIMB_MARGIN_M,
            "{}: climbed to {z:.2} m at {t:.2} s (start and path at most {top:.2} m)",
            c.name
        );
        if let Some(limit) = c.tilt_deg {
            let commanded = tilt_of_euler(x.setpoint.xi_d).to_degrees();
            assert!(
                commanded <= limit + 1e-9,
                "{}: commanded tilt {commanded:.4}° at {t:.3} s",
                c.name
            );
            let flown = tilt_of_quaternion(x.plant.quaternion).to_degrees();
            if t > ATTITUDE_SETTLE_S {
                assert!(
                    flown <= limit + TILT_TRACKING_DEG,
                    "{}: flew {flown:.2}° at {t:.3} s (limit {limit}°)",
                    c.name
                );
            }
        }
        if let Some(ratio) = c.thrust_hover_ratio {
            let max = ratio * cfg.vehicle.mass_kg * cfg.vehicle.gravity_m_s2;
            let u = nalgebra::Vector3::from(x.setpoint.force_body).norm();
            assert!(
                u <= max * (1.0 + 1e-12),
                "{}: commanded {u:.3} N at {t:.3} s (limit {max:.3} N)",
                c.name
            );
        }
    }
    let last = r.last().unwrap();
    let e = nalgebra::Vector3::from(last.setpoint.position_error).norm();
    assert!(
        e < FINAL_ERROR_M,
        "{}: error {e:.4} m at the end ({} s)",
        c.name,
        c.duration_s
    );
    let saturated = r
        .iter()
        .filter(|x| {
            x.setpoint.header.flags
                & (protocol::flags::TILT_SATURATED | protocol::flags::THRUST_SATURATED)
                != 0
        })
        .count();
    assert!(saturated > 0, "{}: the limits never acted", c.name);
}

const QUAD: &str = "configs/lmi-designed.toml";

#[test]
fn quadrotor_from_11_m_off_and_a_quarter_turn_of_yaw_tilts_to_the_limit_and_converges() {
    check(&Case {
        name: "11 m off, 90° yaw",
        config: QUAD,
        start: [-5.0, -5.0, 2.0],
        euler: [FRAC_PI_2, 0.0, 0.0],
        tilt_deg: Some(25.0),
        thrust_hover_ratio: None,
        duration_s: 20.0,
    });
}

#[test]
fn quadrotor_started_upside_down_rights_itself_without_climbing() {
    check(&Case {
        name: "upside down, 10 m off",
        config: QUAD,
        start: [-5.0, 0.0, 2.0],
        euler: [0.0, 0.0, PI - 0.05],
        tilt_deg: Some(30.0),
        thrust_hover_ratio: Some(2.0),
        duration_s: 20.0,
    });
}

#[test]
fn quadrotor_30_m_too_high_descends_without_climbing() {
    check(&Case {
        name: "30 m high, far off",
        config: QUAD,
        start: [-5.0, -5.0, 32.0],
        euler: [0.0; 3],
        tilt_deg: Some(25.0),
        thrust_hover_ratio: Some(1.6),
        duration_s: 25.0,
    });
}

#[test]
fn quadrotor_10_m_too_low_climbs_at_full_thrust_and_does_not_overshoot() {
    check(&Case {
        name: "10 m low, 10 m off",
        config: QUAD,
        start: [15.0, 0.0, -8.0],
        euler: [0.0; 3],
        tilt_deg: Some(25.0),
        thrust_hover_ratio: Some(1.4),
        duration_s: 25.0,
    });
}

#[test]
fn octorotor_0level_from_10_m_off_keeps_the_thrust_limit_and_converges() {
    check(&Case {
        name: "octorotor 0-level, 10 m off",
        config: "configs/paper/octorotor-0level.toml",
        start: [-9.0, -1.0, 6.0],
        euler: [0.0; 3],
        tilt_deg: None,
        thrust_hover_ratio: Some(1.5),
        duration_s: 15.0,
    });
}
