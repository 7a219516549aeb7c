//! The computed torque carried one level down, through the rotors.
//!
//! (21) assumes the torque it computes acts at once. Real rotors lag: with a first-order motor
//! ω̇_i = (ω_c,i − ω_i)/τ̂ the torque is a state, and the loop ξ̈ = τ̃ becomes
//! τ̂ s³ + s² + K_vξ s + K_pξ, Routh-stable only for τ̂ < K_vξ / K_pξ. The paper's construction
//! applies again one derivative further (the rotor forces f_i = k ω_i² are the new state, the
//! rotor commands the new input):
//!
//! - the attitude acceleration the rotors give now, from their speeds ω (measured, or the
//!   model run on the stage's own commands): Ω̇ = 𝓘⁻¹(τ_b(ω) − Ω × 𝓘Ω),
//!   ξ̈ = W_n⁻¹(Ω̇ − Ẇ_n ξ̇) (4);
//! - the jerk that makes the error linear:
//!   ξ⃛_c = ξ⃛_d + (K_vξ + λ) ë_ξ + (K_pξ + λ K_vξ) ė_ξ + λ K_pξ e_ξ (the setpoint carries
//!   ξ⃛_d), so e⃛_ξ = −(K_vξ + λ) ë_ξ − (K_pξ + λ K_vξ) ė_ξ − λ K_pξ e_ξ, the characteristic polynomial
//!   (s² + K_vξ s + K_pξ)(s + λ): (21)'s poles and one more at −λ;
//! - the torque rate that gives it: Ω̈ = W_n ξ⃛ + 2 Ẇ_n ξ̈ + Ẅ_n ξ̇ (W_n, Ẇ_n, Ẅ_n exactly, on
//!   jets), τ̇_b = 𝓘 Ω̈ + Ω̇ × 𝓘Ω + Ω × 𝓘Ω̇ (Euler's equation differentiated);
//! - the thrust: Ḟ_c = λ_F (F_d − F(ω)), a first-order approach to the setpoint's force;
//! - the rotor commands: ḟ = A⁺ (Ḟ_c, τ̇_b), ω̇_i = ḟ_i / (2 k ω_i), ω_c,i = ω_i + τ̂ ω̇_i: the
//!   model's own (7)–(9) and first-order lag, inverted exactly.
//!
//! With τ̂ = 0 the rotors need no lead and the law is (21).

use crate::MIN_COS_PITCH;
use nalgebra::{Matrix3, Vector3};
use protocol::{AttitudeSetpoint, MAX_ROTORS};
use vehicle::PdGains;
use vehicle::jet::jet3;
use vehicle::kinematics::{euler_rate_matrix, euler_rate_rows};
use vehicle::mixer::Mixer;

/// Below this rotor speed, rad/s, ω̇ = ḟ / (2 k ω) is not used (a stopped rotor is commanded
/// from its force directly).
pub const MIN_MODEL_SPEED: f64 = 1.0;

/// The rotors the motor-level law inverts, and its two extra gains.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotorModel {
    /// τ̂, s: the first-order motor lag the law assumes, ω̇ = (ω_c − ω)/τ̂.
    pub time_constant_s: f64,
    /// λ, 1/s: the third pole, the rate at which the angular acceleration error decays.
    pub torque_rate: f64,
    /// λ_F, 1/s: the rate at which the thrust approaches the setpoint's.
    pub thrust_rate: f64,
    /// The control period h, s: the model advances by it each cycle.
    pub period_s: f64,
}

impl MotorModel {
    /// The model's speeds after one period h of command `w_c` from `w`:
    /// ω_c + (ω − ω_c) e^(−h/τ̂) (the command is held over the period).
    pub fn advance(&self, w: &[f64; MAX_ROTORS], w_c: &[f64; MAX_ROTORS]) -> [f64; MAX_ROTORS] {
        let keep = if self.time_constant_s > 0.0 {
            (-self.period_s / self.time_constant_s).exp()
        } else {
            0.0
        };
        std::array::from_fn(|i| w_c[i] + (w[i] - w_c[i]) * keep)
    }
}

/// What the law commands.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotorCommand {
    /// Rotor speed commands ω_c, rad/s, within the limits.
    pub speeds: [f64; MAX_ROTORS],
    /// Some rotor's command was clamped to a limit.
    pub saturated: bool,
    /// τ̃ of (21): the angular acceleration the torque converges to at rate λ.
    pub tau_tilde: Vector3<f64>,
    /// ξ̈ the vehicle has now: the rotors' on the model (from ω) plus d̂.
    pub xi_ddot: Vector3<f64>,
    /// ξ⃛_c, the jerk commanded.
    pub xi_dddot: Vector3<f64>,
}

/// The motor-level law at measured ξ, ξ̇ and rotor speeds `w` (measured or modelled), with
/// `d_hat` the angular acceleration the vehicle has beyond what the rotors give on the model
/// ([`AttitudeObserver`]; zero on the model), for setpoint `sp`; `None` at gimbal lock (|cos θ|
/// below the limit).
#[allow(clippy::too_many_arguments)]
pub fn command(
    m: &MotorModel,
    mixer: &Mixer,
    gains: &PdGains,
    inertia: &[f64; 3],
    xi: &Vector3<f64>,
    xi_dot: &Vector3<f64>,
    w: &[f64; MAX_ROTORS],
    d_hat: &Vector3<f64>,
    sp: &AttitudeSetpoint,
) -> Option<MotorCommand> {
    if xi[1].cos().abs() <= MIN_COS_PITCH {
        return None;
    }
    let i = Matrix3::from_diagonal(&Vector3::from(*inertia));
    let wn = euler_rate_matrix(xi);
    let wn_inv = wn.try_inverse()?;
    let (force, torque) = mixer.wrench(w);
    // (4) and Euler's equation: what the rotors give now
    let omega = wn * xi_dot;
    let i_omega = i * omega;
    let model_omega_dot = i.try_inverse()? * (torque - omega.cross(&i_omega));
    let w1 = matrix(
        euler_rate_rows(jet3((*xi).into(), (*xi_dot).into(), [0.0; 3])),
        |j| j.d,
    );
    // what the rotors give on the model, and what the vehicle gets beyond it (a torque the
    // model does not know, held constant: its rate is zero)
    let model_xi_ddot = wn_inv * (model_omega_dot - w1 * xi_dot);
    let xi_ddot = model_xi_ddot + d_hat;
    let omega_dot = wn * xi_ddot + w1 * xi_dot;
    // the third-order error law
    let (kp, kv, lambda) = (gains.kp, gains.kv, m.torque_rate);
    let e = Vector3::from(sp.xi_d) - xi;
    let e_dot = Vector3::from(sp.xi_d_dot) - xi_dot;
    let e_ddot = Vector3::from(sp.xi_d_ddot) - xi_ddot;
    let tau_tilde = Vector3::from(sp.xi_d_ddot) + kp * e + kv * e_dot;
    let xi_dddot = Vector3::from(sp.xi_d_dddot)
        + (kv + Matrix3::identity() * lambda) * e_ddot
        + (kp + kv * lambda) * e_dot
        + kp * e * lambda;
    // the torque rate that gives it
    let jets = euler_rate_rows(jet3((*xi).into(), (*xi_dot).into(), xi_ddot.into()));
    let (w1, w2) = (matrix(jets, |j| j.d), matrix(jets, |j| j.dd));
    let omega_ddot = wn * xi_dddot + w1 * xi_ddot * 2.0 + w2 * xi_dot;
    let torque_rate = i * omega_ddot + omega_dot.cross(&i_omega) + omega.cross(&(i * omega_dot));
    let force_rate = (Vector3::from(sp.force_body) - force) * m.thrust_rate;
    let f_dot = mixer.force_rates(&force_rate, &torque_rate);
    let k = mixer.thrust_coefficient();
    let (lo, hi) = mixer.speed_limits();
    let mut speeds = [0.0; MAX_ROTORS];
    let mut saturated = false;
    for r in 0..mixer.count() {
        let wanted = if w[r] >= MIN_MODEL_SPEED {
            w[r] + m.time_constant_s * f_dot[r] / (2.0 * k * w[r])
        } else {
            // from rest: the speed whose force the rate reaches in τ̂
            ((k * w[r] * w[r] + m.time_constant_s * f_dot[r]).max(0.0) / k).sqrt()
        };
        // NaN fails both comparisons and lands on the lower limit
        let clamped = if wanted <= hi { wanted.max(lo) } else { hi };
        saturated |= clamped != wanted;
        speeds[r] = clamped;
    }
    Some(MotorCommand {
        speeds,
        saturated,
        tau_tilde,
        xi_ddot,
        xi_dddot,
    })
}

/// An observer of the angular acceleration the model does not explain (a centre-of-mass offset,
/// a weak rotor, an inertia or motor-lag error), the outer loop's acceleration-error observer
/// one level down: ζ̇ = ξ̈_model + d̂, d̂ = L (ξ̇ − ζ), so d̂ is the unexplained ξ̈ through a
/// first-order low-pass of bandwidth L, from the measured rates without differencing them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttitudeObserver {
    /// L, rad/s.
    pub bandwidth: f64,
    /// ζ, the rates the model predicts (none before the first cycle).
    zeta: Option<Vector3<f64>>,
}

impl AttitudeObserver {
    /// An observer of bandwidth `l`, rad/s.
    pub fn new(l: f64) -> Self {
        Self {
            bandwidth: l,
            zeta: None,
        }
    }

    /// d̂ for the measured rates ξ̇ (zero before the first update).
    pub fn estimate(&self, xi_dot: &Vector3<f64>) -> Vector3<f64> {
        self.zeta
            .map_or_else(Vector3::zeros, |z| (xi_dot - z) * self.bandwidth)
    }

    /// One period h: ζ ← ζ + h (ξ̈_model + d̂), `xi_ddot` being that sum (the law's ξ̈).
    pub fn advance(&mut self, xi_dot: &Vector3<f64>, xi_ddot: &Vector3<f64>, h: f64) {
        let z = self.zeta.unwrap_or(*xi_dot);
        let next = z + xi_ddot * h;
        // a non-finite input leaves the estimate where it was
        if next.iter().all(|x| x.is_finite()) {
            self.zeta = Some(next);
        }
    }
}

fn matrix<T: Copy>(rows: [[T; 3]; 3], part: impl Fn(T) -> f64) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| part(rows[r][c]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{SMatrix, SVector};
    use vehicle::params::{RotorLayout, VehicleParams};
    use vehicle::reduced::lagrangian_euler_accel;

    const TAU_HAT: f64 = 0.05;

    fn model() -> MotorModel {
        MotorModel {
            time_constant_s: TAU_HAT,
            torque_rate: 15.0,
            thrust_rate: 30.0,
            period_s: 1e-3,
        }
    }

    /// e⃛ = −(K_v + λ) ë − (K_p + λ K_v) ė − λ K_p e as a 9-state linear system (e, ė, ë).
    fn error_ode(gains: &PdGains, lambda: f64) -> SMatrix<f64, 9, 9> {
        let mut a = SMatrix::<f64, 9, 9>::zeros();
        let id = Matrix3::identity();
        a.fixed_view_mut::<3, 3>(0, 3).copy_from(&id);
        a.fixed_view_mut::<3, 3>(3, 6).copy_from(&id);
        a.fixed_view_mut::<3, 3>(6, 0)
            .copy_from(&(-gains.kp * lambda));
        a.fixed_view_mut::<3, 3>(6, 3)
            .copy_from(&(-(gains.kp + gains.kv * lambda)));
        a.fixed_view_mut::<3, 3>(6, 6)
            .copy_from(&(-(gains.kv + id * lambda)));
        a
    }

    #[test]
    fn through_first_order_rotors_the_attitude_error_obeys_its_third_order_ode_exactly() {
        // The truth: (10) driven by the torque of rotors that lag by exactly τ̂, the law
        // evaluated at every RK4 stage on the true rotor speeds (ESC telemetry), the setpoint a
        // cubic in time (ξ⃛_d constant, not zero: the law must take it from the setpoint); the
        // error (e, ė, ë) against exp(A t) of its linear ODE.
        let p = VehicleParams::m100(RotorLayout::QuadX);
        let mixer = Mixer::new(&p);
        let gains = PdGains {
            kp: Matrix3::new(400.0, 10.0, 0.0, -5.0, 300.0, 0.0, 0.0, 8.0, 350.0),
            kv: Matrix3::new(40.0, 0.0, 2.0, 0.0, 35.0, 0.0, 1.0, 0.0, 38.0),
        };
        let m = model();
        let (xd0, xd1, xd2, xd3) = (
            Vector3::new(0.2, 0.05, -0.04),
            Vector3::new(0.1, -0.05, 0.08),
            Vector3::new(-0.02, 0.03, 0.01),
            Vector3::new(0.03, -0.02, 0.025),
        );
        let sp_at = |t: f64| AttitudeSetpoint {
            xi_d: (xd0 + xd1 * t + xd2 * (t * t / 2.0) + xd3 * (t * t * t / 6.0)).into(),
            xi_d_dot: (xd1 + xd2 * t + xd3 * (t * t / 2.0)).into(),
            xi_d_ddot: (xd2 + xd3 * t).into(),
            xi_d_dddot: xd3.into(),
            force_body: [0.0, 0.0, p.weight()],
            ..Default::default()
        };
        // state: ξ, ξ̇, ω (4 rotors)
        type X = SVector<f64, 10>;
        // the law on the state: (ξ, ξ̇, ω) and its command
        let law = |t: f64, x: &X| {
            let xi = Vector3::new(x[0], x[1], x[2]);
            let xi_dot = Vector3::new(x[3], x[4], x[5]);
            let w: [f64; MAX_ROTORS] = std::array::from_fn(|r| if r < 4 { x[6 + r] } else { 0.0 });
            let c = command(
                &m,
                &mixer,
                &gains,
                &p.inertia,
                &xi,
                &xi_dot,
                &w,
                &Vector3::zeros(),
                &sp_at(t),
            )
            .unwrap();
            (xi, xi_dot, w, c)
        };
        let f = |t: f64, x: &X| -> X {
            let (xi, xi_dot, w, c) = law(t, x);
            assert!(
                !c.saturated,
                "t = {t}: the test must stay inside the rotor limits: {:?} from {w:?}",
                c.speeds
            );
            let (_, tb) = mixer.wrench(&w);
            let tau = euler_rate_matrix(&xi).transpose() * tb;
            let acc = lagrangian_euler_accel(&p.inertia, &xi, &xi_dot, &tau).unwrap();
            let mut dx = X::zeros();
            for j in 0..3 {
                dx[j] = x[3 + j];
                dx[3 + j] = acc[j];
            }
            for r in 0..4 {
                dx[6 + r] = (c.speeds[r] - w[r]) / TAU_HAT;
            }
            dx
        };
        // start off the setpoint, rotors near hover
        let hover = (p.weight() / 4.0 / mixer.thrust_coefficient()).sqrt();
        let mut x = X::zeros();
        for (j, v) in [0.198, 0.02, 0.0, 0.09, 0.1, -0.1].into_iter().enumerate() {
            x[j] = v;
        }
        for (r, dw) in [12.0, -8.0, 5.0, -3.0].into_iter().enumerate() {
            x[6 + r] = hover + dw;
        }
        let error = |t: f64, x: &X| -> SVector<f64, 9> {
            let (xi, xi_dot, _, c) = law(t, x);
            let sp = sp_at(t);
            let e = Vector3::from(sp.xi_d) - xi;
            let ed = Vector3::from(sp.xi_d_dot) - xi_dot;
            let edd = Vector3::from(sp.xi_d_ddot) - c.xi_ddot;
            SVector::<f64, 9>::from_iterator(e.iter().chain(ed.iter()).chain(edd.iter()).copied())
        };
        let a = error_ode(&gains, m.torque_rate);
        let e0 = error(0.0, &x);
        assert!(e0.norm() > 0.05, "the test starts off the setpoint");
        let h = 1e-4;
        let mut worst = 0.0f64;
        for k in 0..20_000 {
            let t = k as f64 * h;
            let k1 = f(t, &x);
            let k2 = f(t + h / 2.0, &(x + k1 * (h / 2.0)));
            let k3 = f(t + h / 2.0, &(x + k2 * (h / 2.0)));
            let k4 = f(t + h, &(x + k3 * h));
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
            if k % 100 == 99 {
                let t = t + h;
                let truth = (a * t).exp() * e0;
                worst = worst.max((error(t, &x) - truth).norm() / e0.norm());
            }
        }
        assert!(
            worst < 1e-7,
            "error departs from exp(At) e(0) by {worst:e} (relative)"
        );
        // and it converged (the slowest pole −λ = −15/s over 2 s)
        assert!(error(2.0, &x).norm() < 1e-3 * e0.norm());
    }

    #[test]
    fn on_the_setpoint_with_the_rotors_at_its_wrench_it_commands_that_wrench() {
        // zero error and ω at the allocation of (F_d, τ_b of (21)): no lead is needed
        let p = VehicleParams::m100(RotorLayout::QuadX);
        let mixer = Mixer::new(&p);
        let gains = PdGains::diagonal([400.0; 3], [40.0; 3]);
        let sp = AttitudeSetpoint {
            force_body: [0.0, 0.0, p.weight()],
            ..Default::default()
        };
        let a = mixer.allocate(&Vector3::new(0.0, 0.0, p.weight()), &Vector3::zeros());
        let c = command(
            &model(),
            &mixer,
            &gains,
            &p.inertia,
            &Vector3::zeros(),
            &Vector3::zeros(),
            &a.speeds,
            &Vector3::zeros(),
            &sp,
        )
        .unwrap();
        for r in 0..4 {
            assert!(
                (c.speeds[r] - a.speeds[r]).abs() < 1e-9,
                "{:?} vs {:?}",
                c.speeds,
                a.speeds
            );
        }
        assert!(c.xi_dddot.norm() < 1e-9, "{}", c.xi_dddot);
    }

    #[test]
    fn the_model_advances_as_the_first_order_lag_it_models() {
        let m = model();
        let (w, wc) = ([500.0; MAX_ROTORS], [600.0; MAX_ROTORS]);
        let mut x = w;
        for _ in 0..50 {
            x = m.advance(&x, &wc);
        }
        // after 50 ms of a held command: 600 − 100 e^(−t/τ̂)
        let truth = 600.0 - 100.0 * (-0.05f64 / TAU_HAT).exp();
        assert!((x[0] - truth).abs() < 1e-9, "{} vs {truth}", x[0]);
    }
}
