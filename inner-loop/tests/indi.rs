//! INDI on a rigid body whose inertia the model has wrong, against its closed form.
//!
//! One axis, true inertia I, model Î = κ I, rotors of first-order lag τ (the model's own),
//! no filter: Ω̇ / ν = κ / (τ s + κ) (module `inner_loop::indi`), so a step ν gives
//! Ω̇(t) = ν (1 − e^(−κ t / τ)): the inertia error slows the response, and the steady state is
//! ν whatever κ. The computed torque (11) in the same place reaches κ ν.

use inner_loop::{IndiParams, InnerLoop, MotorModel};
use nalgebra::{SVector, Vector3};
use protocol::{AttitudeSetpoint, MAX_ROTORS, StateEstimate};
use vehicle::kinematics::euler_rate_matrix;
use vehicle::mixer::Mixer;
use vehicle::params::{RotorLayout, VehicleParams};
use vehicle::reduced::lagrangian_euler_accel;
use vehicle::{AttitudeLaw, PdGains};

/// The rotors' lag, s (the vehicle's and the model's).
const TAU: f64 = 0.05;
/// The control period, s, and the plant's RK4 substeps per period.
const H: f64 = 1e-3;
const SUBSTEPS: usize = 10;
/// The roll acceleration asked, rad/s².
const NU: f64 = 2.0;
/// Hover before the step (the filters and the motor model settle), s.
const SETTLE_S: f64 = 0.05;

/// ξ, ξ̇, four rotor speeds.
type X = SVector<f64, 10>;

struct Flight {
    /// Ω̇_x every period after the step, rad/s², with its time from the step.
    roll_accel: Vec<(f64, f64)>,
}

/// Flies `law` on a quadrotor whose true inertia is the model's divided by `kappa`, asking for
/// the roll acceleration NU from t = 0 (after SETTLE_S of hover) for `duration` s.
fn fly(law: AttitudeLaw, kappa: f64, filter_hz: Option<f64>, duration: f64) -> Flight {
    let p = VehicleParams::m100(RotorLayout::QuadX);
    let mixer = Mixer::new(&p);
    let true_inertia = p.inertia.map(|i| i / kappa);
    // zero gains: (21)'s τ̃ is ξ̈_d, the roll acceleration asked
    let gains = PdGains::diagonal([0.0; 3], [0.0; 3]);
    let mut stage = InnerLoop::new(gains, p.inertia, Some(mixer.clone()))
        .with_law(law)
        .with_motor_model(MotorModel {
            time_constant_s: TAU,
            torque_rate: 1.0,
            thrust_rate: 1.0,
            period_s: H,
        })
        .with_indi(IndiParams {
            filter_hz,
            actuator_rate: None,
            period_s: H,
        });
    let hover = (p.weight() / 4.0 / mixer.thrust_coefficient()).sqrt();
    let mut x = X::zeros();
    for r in 0..4 {
        x[6 + r] = hover;
    }
    let accel = |x: &X| -> (Vector3<f64>, Vector3<f64>) {
        let xi = Vector3::new(x[0], x[1], x[2]);
        let xi_dot = Vector3::new(x[3], x[4], x[5]);
        let w: [f64; MAX_ROTORS] = std::array::from_fn(|r| if r < 4 { x[6 + r] } else { 0.0 });
        let (_, tb) = mixer.wrench(&w);
        let tau = euler_rate_matrix(&xi).transpose() * tb;
        let xi_ddot = lagrangian_euler_accel(&true_inertia, &xi, &xi_dot, &tau).unwrap();
        (xi_ddot, tb)
    };
    let mut roll_accel = Vec::new();
    let cycles = ((SETTLE_S + duration) / H).round() as usize;
    let settle = (SETTLE_S / H).round() as usize;
    for k in 0..cycles {
        let nu = if k >= settle { NU } else { 0.0 };
        let state = StateEstimate {
            euler: [x[0], x[1], x[2]],
            euler_rates: [x[3], x[4], x[5]],
            ..Default::default()
        };
        let sp = AttitudeSetpoint {
            // ξ = (ψ, θ, φ): roll is the third
            xi_d_ddot: [0.0, 0.0, nu],
            force_body: [0.0, 0.0, p.weight()],
            ..Default::default()
        };
        let c = stage.step(&state, &sp);
        assert!(
            c.header.flags & protocol::flags::ROTOR_SATURATED == 0,
            "the test stays inside the rotor limits"
        );
        let f = |x: &X| -> X {
            let (xi_ddot, _) = accel(x);
            let mut dx = X::zeros();
            for j in 0..3 {
                dx[j] = x[3 + j];
                dx[3 + j] = xi_ddot[j];
            }
            for r in 0..4 {
                dx[6 + r] = (c.rotor_speeds[r] - x[6 + r]) / TAU;
            }
            dx
        };
        let dt = H / SUBSTEPS as f64;
        for _ in 0..SUBSTEPS {
            let k1 = f(&x);
            let k2 = f(&(x + k1 * (dt / 2.0)));
            let k3 = f(&(x + k2 * (dt / 2.0)));
            let k4 = f(&(x + k3 * dt));
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0);
        }
        if k >= settle {
            // Ω̇_x = φ̈ on a pure roll (θ = ψ = 0 stay zero)
            let (xi_ddot, _) = accel(&x);
            assert!(
                x[0].abs() < 1e-9 && x[1].abs() < 1e-9,
                "the roll stays pure"
            );
            roll_accel.push(((k + 1 - settle) as f64 * H, xi_ddot[2]));
        }
    }
    Flight { roll_accel }
}

#[test]
fn indi_under_an_inertia_error_responds_as_its_first_order_closed_form() {
    for kappa in [0.6, 1.0, 1.5] {
        let flight = fly(AttitudeLaw::Indi, kappa, None, 6.0 * TAU / kappa.min(1.0));
        let mut worst = 0.0f64;
        for &(t, a) in &flight.roll_accel {
            let truth = NU * (1.0 - (-kappa * t / TAU).exp());
            worst = worst.max((a - truth).abs());
        }
        // the discrete loop's own lag (the command held a period, the gyro's difference half
        // a period behind) is 0.4 % of ν here; the closed form of κ = 1 is 15–19 % away
        assert!(
            worst < 0.01 * NU,
            "κ = {kappa}: Ω̇ departs from ν (1 − e^(−κ t/τ)) by {worst:.4} rad/s² (ν = {NU})"
        );
        let (_, final_accel) = *flight.roll_accel.last().unwrap();
        assert!(
            (final_accel - NU).abs() < 0.01 * NU,
            "κ = {kappa}: steady state {final_accel}, ν = {NU}"
        );
    }
}

#[test]
fn filtered_indi_reaches_the_asked_acceleration_whatever_the_inertia_and_computed_torque_does_not()
{
    for kappa in [0.6, 1.5] {
        let indi = fly(AttitudeLaw::Indi, kappa, Some(30.0), 0.5);
        let (_, a) = *indi.roll_accel.last().unwrap();
        assert!(
            (a - NU).abs() < 0.01 * NU,
            "κ = {kappa}: INDI's steady state {a}, ν = {NU}"
        );
        let ct = fly(AttitudeLaw::ComputedTorque, kappa, None, 0.5);
        let (_, a) = *ct.roll_accel.last().unwrap();
        assert!(
            (a - kappa * NU).abs() < 0.01 * NU,
            "κ = {kappa}: computed torque's steady state {a}, κ ν = {}",
            kappa * NU
        );
    }
}
