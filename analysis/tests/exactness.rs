//! Exactness of the cascade laws against the closed-form solution of the designed error
//! dynamics: with the controller evaluated continuously (inside every RK4 stage) on the paper's
//! reduced plant, e(t) = exp(A t) e(0) with A = [[0, I], [−K_p, −K_v]] — for the position loop
//! once ξ(0) = ξ_d(0), ξ̇(0) = ξ̇_d(0), and for the attitude loop from any start.

use analysis::sim::{FlightLog, simulate};
use config::FlightConfig;
use nalgebra::{SVector, Vector3};
use protocol::{Header, StateEstimate};

const BASE: &str = r#"
[vehicle]
kind = "VEHICLE"
mass_kg = 2.335
inertia_kg_m2 = [0.023442, 0.025871, 0.0264413]
arm_length_m = 0.65

[plant]
model = "reduced"
step_s = 1e-4

[plant.initial]
position_m = [0.3, -1.2, 2.1]

[controller]
outer = "LAW"
rate_hz = 1000
continuous = true

[gains.position]
kp = KP
kv = KV

[gains.attitude]
kp = [[80.0, 4.0, 0.0], [0.0, 90.0, -3.0], [2.0, 0.0, 70.0]]
kv = [40.0, 35.0, 45.0]

[trajectory]
kind = "sinusoids"
offset_m = [1.0, 0.0, 1.0]
x = [{ cos = 1.0, omega = 1.0 }]
y = [{ sin = -1.0, omega = 1.0 }]
z = [{ sin = 0.2, omega = 2.0 }]

[simulation]
duration_s = 10.0

[summary]
window_s = [0.0, 10.0]
"#;

fn config(vehicle: &str, law: &str, kp: &str, kv: &str) -> FlightConfig {
    config_with(vehicle, law, kp, kv, "")
}

/// The same with `extra` lines in `[vehicle]`.
fn config_with(vehicle: &str, law: &str, kp: &str, kv: &str, extra: &str) -> FlightConfig {
    let text = BASE
        .replace(
            "arm_length_m = 0.65",
            &format!("arm_length_m = 0.65\n{extra}"),
        )
        .replace("VEHICLE", vehicle)
        .replace("LAW", law)
        .replace("KP", kp)
        .replace("KV", kv);
    FlightConfig::from_toml(&text, "test").unwrap()
}

/// Sets ξ(0) = ξ_d(0) + `offset`, and ξ̇(0) = ξ̇_d(0) when `offset` is zero.
fn start_on_attitude_reference(cfg: &mut FlightConfig, offset: Vector3<f64>) {
    let stages = cfg.build();
    let i = &cfg.plant.initial;
    let mut s = StateEstimate {
        header: Header::default(),
        position: i.position_m,
        velocity: i.velocity_m_s,
        euler: [0.0; 3],
        euler_rates: [0.0; 3],
        ..Default::default()
    };
    // ξ_d depends on η, η̇ only; ξ̇_d also on ξ (through the plant model), not on ξ̇
    let sp = stages.outer.evaluate(&s);
    s.euler = sp.xi_d;
    let sp = stages.outer.evaluate(&s);
    cfg.plant.initial.euler_rad = (Vector3::from(sp.xi_d) + offset).into();
    cfg.plant.initial.euler_rates_rad_s = sp.xi_d_dot;
}

/// Max over the log of |e(t) − exp(A t) e(0)| for the position (`attitude = false`) or
/// attitude error.
fn max_deviation(cfg: &FlightConfig, log: &FlightLog, attitude: bool) -> f64 {
    let g = if attitude {
        &cfg.gains.attitude
    } else {
        &cfg.gains.position
    }
    .pd();
    let a = g.closed_loop();
    let err = |k: usize| {
        let r = &log.records[k];
        let (e, e_dot) = if attitude {
            (
                Vector3::from(r.setpoint.xi_d) - Vector3::from(r.plant.euler),
                Vector3::from(r.setpoint.xi_d_dot) - Vector3::from(r.plant.euler_rates),
            )
        } else {
            let rf = r.setpoint.position_d;
            let vel_d = reference_velocity(cfg, r.plant.header.t);
            (
                Vector3::from(rf) - Vector3::from(r.plant.position),
                vel_d - Vector3::from(r.plant.velocity),
            )
        };
        SVector::<f64, 6>::from_iterator(e.iter().chain(e_dot.iter()).copied())
    };
    let x0 = err(0);
    assert!(
        x0.norm() > 0.1,
        "the test needs a nonzero initial error, got {x0}"
    );
    (0..log.records.len())
        .map(|k| {
            let t = log.records[k].plant.header.t;
            let truth = (a * t).exp() * x0;
            (err(k) - truth).fixed_rows::<3>(0).norm()
        })
        .fold(0.0, f64::max)
}

fn reference_velocity(cfg: &FlightConfig, t: f64) -> Vector3<f64> {
    cfg.trajectory.build().sample(t, 0.0).pos[1]
}

#[test]
fn quadrotor_position_error_is_the_linear_ode_solution() {
    for (kp, kv) in [
        ("[20.0, 20.0, 30.0]", "[10.0, 10.0, 28.0]"),
        (
            "[[20.0, 3.0, 0.0], [-2.0, 15.0, 1.0], [0.0, 0.0, 30.0]]",
            "[[9.0, 0.0, 1.0], [0.0, 8.0, 0.0], [0.5, 0.0, 12.0]]",
        ),
    ] {
        let mut cfg = config("quadrotor", "quad_1level", kp, kv);
        start_on_attitude_reference(&mut cfg, Vector3::zeros());
        let log = simulate(&cfg);
        let dev = max_deviation(&cfg, &log, false);
        assert!(
            dev <= 1e-8,
            "kp {kp}: position error deviates from exp(At) e(0) by {dev:e} m"
        );
    }
}

#[test]
fn the_se3_baselines_position_error_is_the_same_linear_ode_solution_on_the_attitude_reference() {
    // Lee et al.'s f = F_d · R e₃ equals ‖F_d‖ once R = R_d, and the SO(3) loop with the exact
    // Ω_d, Ω̇_d feed-forward keeps R = R_d from R(0) = R_d(0), Ω(0) = Ω_d(0): then the
    // matched gains k_x = m K_p, k_v = m K_v give ë = −K_p e − K_v ė exactly, as the paper's
    // law does
    let mut cfg = config(
        "quadrotor",
        "se3",
        "[20.0, 20.0, 30.0]",
        "[10.0, 10.0, 28.0]",
    );
    start_on_attitude_reference(&mut cfg, Vector3::zeros());
    let dev = max_deviation(&cfg, &simulate(&cfg), false);
    assert!(dev <= 1e-8, "se3: deviation {dev:e} m");
    // off the attitude reference the projected thrust is not the paper's: the test sees it
    let mut off = config(
        "quadrotor",
        "se3",
        "[20.0, 20.0, 30.0]",
        "[10.0, 10.0, 28.0]",
    );
    start_on_attitude_reference(&mut off, Vector3::new(0.0, 0.2, -0.2));
    let dev = max_deviation(&off, &simulate(&off), false);
    assert!(dev > 1e-3, "se3 off the attitude reference: only {dev:e} m");
}

#[test]
fn with_linear_drag_the_quadrotor_position_error_is_still_the_linear_ode_solution() {
    // drag of 0.8 N s/m on 2.335 kg: up to ~0.5 m/s² on this path, modelled by the law
    let drag = "linear_drag_n_s_m = 0.8";
    let mut cfg = config_with(
        "quadrotor",
        "quad_1level",
        "[20.0, 20.0, 30.0]",
        "[10.0, 10.0, 28.0]",
        drag,
    );
    start_on_attitude_reference(&mut cfg, Vector3::zeros());
    let dev = max_deviation(&cfg, &simulate(&cfg), false);
    assert!(dev <= 1e-8, "with drag: deviation {dev:e} m");
    // and the law without the drag term, on the same dragged plant, is not exact: the test
    // sees the difference
    let mut stages = cfg.build();
    let mut blind = cfg.clone();
    blind.vehicle.linear_drag_n_s_m = 0.0;
    stages.outer = blind.build().outer;
    let log = analysis::sim::simulate_stages(&cfg, stages, |_, _| {});
    let dev = max_deviation(&cfg, &log, false);
    assert!(dev > 1e-3, "the unmodelled drag leaves only {dev:e} m");
}

#[test]
fn octorotor_position_errors_are_the_linear_ode_solution() {
    for law in ["octo_0level", "octo_1level", "octo_1level_printed"] {
        let mut cfg = config("octorotor", law, "[15.0, 20.0, 20.0]", "[5.0, 10.0, 10.0]");
        if law != "octo_0level" {
            start_on_attitude_reference(&mut cfg, Vector3::zeros());
        }
        let log = simulate(&cfg);
        let dev = max_deviation(&cfg, &log, false);
        eprintln!("{law}: max |e − exp(At) e0| = {dev:e} m");
        assert!(dev <= 1e-8, "{law}: deviation {dev:e} m");
    }
}

#[test]
fn the_exact_octorotor_1level_law_keeps_x_and_y_exact_from_any_attitude() {
    // x and y rows of (39) are exact at every instant in the exact reading: from an attitude
    // off θ_d(0) the x, y errors still follow exp(At) e(0); the printed reading's do not
    let deviation_xy = |law: &str| {
        let mut cfg = config("octorotor", law, "[15.0, 20.0, 20.0]", "[5.0, 10.0, 10.0]");
        start_on_attitude_reference(&mut cfg, Vector3::new(0.1, -0.3, 0.2));
        let log = simulate(&cfg);
        let a = cfg.gains.position.pd().closed_loop();
        let err = |k: usize| {
            let r = &log.records[k];
            let t = r.plant.header.t;
            let e = Vector3::from(r.setpoint.position_d) - Vector3::from(r.plant.position);
            let e_dot = reference_velocity(&cfg, t) - Vector3::from(r.plant.velocity);
            (
                t,
                SVector::<f64, 6>::from_iterator(e.iter().chain(e_dot.iter()).copied()),
            )
        };
        let (_, x0) = err(0);
        (0..log.records.len())
            .map(|k| {
                let (t, x) = err(k);
                let d = x - (a * t).exp() * x0;
                d[0].hypot(d[1])
            })
            .fold(0.0, f64::max)
    };
    let exact = deviation_xy("octo_1level");
    let printed = deviation_xy("octo_1level_printed");
    eprintln!("x, y deviation from exp(At) e0: exact {exact:e} m, printed {printed:e} m");
    assert!(exact <= 1e-8, "exact reading: x, y deviate by {exact:e} m");
    assert!(
        printed > 1e-3,
        "printed reading: x, y deviate by only {printed:e} m"
    );
}

#[test]
fn attitude_error_is_the_linear_ode_solution_from_any_start() {
    for (vehicle, law) in [
        ("quadrotor", "quad_1level"),
        ("octorotor", "octo_0level"),
        ("octorotor", "octo_1level"),
        ("octorotor", "octo_1level_printed"),
    ] {
        let mut cfg = config(vehicle, law, "[20.0, 20.0, 30.0]", "[10.0, 10.0, 28.0]");
        start_on_attitude_reference(&mut cfg, Vector3::new(0.2, -0.3, 0.25));
        cfg.plant.initial.euler_rates_rad_s = [0.5, -0.4, 0.3];
        let log = simulate(&cfg);
        let dev = max_deviation(&cfg, &log, true);
        eprintln!("{law}: max |e_ξ − exp(At) e_ξ0| = {dev:e} rad");
        assert!(dev <= 1e-8, "{law}: attitude error deviates by {dev:e} rad");
    }
}

/// Below this |cos θ| the ξ⃛_d check skips a sample (gimbal lock, see the test).
const MIN_COS_PITCH_FD: f64 = 0.1;

#[test]
fn desired_attitude_derivatives_match_finite_differences() {
    for (vehicle, law) in [
        ("quadrotor", "quad_1level"),
        ("quadrotor", "se3"),
        ("octorotor", "octo_1level"),
        ("octorotor", "octo_1level_printed"),
    ] {
        let mut cfg = config(vehicle, law, "[20.0, 20.0, 30.0]", "[10.0, 10.0, 28.0]");
        cfg.controller.rate_hz = 10_000.0; // log every 0.1 ms
        cfg.simulation.duration_s = 4.0;
        cfg.summary.window_s = [0.0, 4.0];
        // a slowly varying start (no fast attitude transient) keeps the O(h²) FD error small
        start_on_attitude_reference(&mut cfg, Vector3::zeros());
        let log = simulate(&cfg);
        let r = &log.records;
        let h = 1.0 / cfg.controller.rate_hz;
        let mut checked = 0;
        let (mut worst3, mut peak3) = (0.0f64, 0.0f64);
        for k in (1..r.len() - 1).step_by(7) {
            for i in 0..3 {
                let fd1 = (r[k + 1].setpoint.xi_d[i] - r[k - 1].setpoint.xi_d[i]) / (2.0 * h);
                let fd2 =
                    (r[k + 1].setpoint.xi_d_dot[i] - r[k - 1].setpoint.xi_d_dot[i]) / (2.0 * h);
                let (d1, d2) = (r[k].setpoint.xi_d_dot[i], r[k].setpoint.xi_d_ddot[i]);
                assert!(
                    (fd1 - d1).abs() <= 1e-5 * (1.0 + d1.abs()),
                    "{law} t={} axis {i}: ξ̇_d {d1} vs FD {fd1}",
                    r[k].plant.header.t
                );
                assert!(
                    (fd2 - d2).abs() <= 1e-4 * (1.0 + d2.abs()),
                    "{law} t={} axis {i}: ξ̈_d {d2} vs FD {fd2}",
                    r[k].plant.header.t
                );
                // ξ⃛_d, where the law carries it (the quadrotor's): on this flight the attitude
                // is on ξ_d, the premise its η⁗ is taken on
                // Not through the Euler angles' gimbal lock (this start pitches the vehicle
                // through θ = 90° at t = 0.027 s): there W_n is singular, and the SO(3) law,
                // which works on R and Ω, leaves ξ_d by rounding amplified by W_n⁻¹ — the
                // premise (ξ̈ = ξ̈_d) holds to 1e-11 rad only.
                let lock = r[k].estimate.euler[1].cos().abs() < MIN_COS_PITCH_FD;
                if vehicle == "quadrotor" && k >= 2 && k + 2 < r.len() && !lock {
                    // Richardson on central differences over h and 2h: O(h⁴), so that the
                    // check is far tighter than the FD's own O(h²) error (~1e-5 here)
                    let dd = |j: usize| r[j].setpoint.xi_d_ddot[i];
                    let fd_h = (dd(k + 1) - dd(k - 1)) / (2.0 * h);
                    let fd_2h = (dd(k + 2) - dd(k - 2)) / (4.0 * h);
                    let fd3 = (4.0 * fd_h - fd_2h) / 3.0;
                    let d3 = r[k].setpoint.xi_d_dddot[i];
                    worst3 = worst3.max((fd3 - d3).abs() / (1.0 + d3.abs()));
                    peak3 = peak3.max(d3.abs());
                }
                checked += 1;
            }
        }
        assert!(checked > 1000);
        if vehicle == "quadrotor" {
            eprintln!("{law}: ξ⃛_d up to {peak3:.3} rad/s³, FD mismatch ≤ {worst3:e} (relative)");
            assert!(peak3 > 0.1, "{law}: ξ⃛_d too small to test ({peak3})");
            assert!(worst3 < 1e-6, "{law}: ξ⃛_d departs from FD by {worst3:e}");
        }
    }
}
