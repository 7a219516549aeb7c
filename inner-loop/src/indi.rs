//! Incremental nonlinear dynamic inversion (INDI; Smeur, Chu & de Croon, "Adaptive Incremental
//! Nonlinear Dynamic Inversion for Attitude Control of Micro Air Vehicles", JGCD 39(3), 2016).
//!
//! Euler's equation Ω̇ = 𝓘⁻¹(τ_b − Ω × 𝓘Ω) holds at every instant, so over one short step
//! the angular acceleration changes only through the torque: Ω̇ ≈ Ω̇₀ + 𝓘⁻¹(τ_b − τ_b,0).
//! INDI asks for the angular acceleration ν by *incrementing* the torque the rotors give now,
//! τ_b,c = τ_b,0 + 𝓘̂ (ν − Ω̇₀), with Ω̇₀ measured (the gyro's filtered derivative) and τ_b,0 the
//! rotors' torque through the same filter, so the two are of the same instant. Everything the
//! model would have to know, and may not — the gyroscopic term, a centre-of-mass offset, a
//! weak rotor, aerodynamic moments — is inside the measured Ω̇₀; only the control
//! effectiveness 𝓘̂⁻¹ and the rotor geometry come from the model.
//!
//! **Inertia error, in closed form.** For one axis with true inertia I, model Î (κ = Î / I),
//! rotors A(s) and the filter H(s) on both feedbacks, τ_c = H A τ_c + Î (ν − H A τ_c / I), so
//!
//!   Ω̇ / ν = κ A / (1 + (κ − 1) H A):
//!
//! the steady state is ν whatever κ (robust by construction), and with first-order rotors
//! A = 1/(τ s + 1) and no filter the response is first order, κ / (τ s + κ): an inertia
//! underestimated (κ < 1) only slows it. (21) in the same place gives κ / (τ s + 1): the
//! steady state is off by κ.
//!
//! **The rotors.** INDI commands the speeds whose wrench is (F_d, τ_b,c); the motors' lag then
//! stays in the loop (Ω̇ follows ν through A), so the attitude gains must respect it
//! (τ K_pξ < K_vξ for first-order rotors). With an actuator rate λ_a the model's rotors are
//! instead driven to the allocation at λ_a (ω_c = ω̂ + τ̂ λ_a (ω_a − ω̂), a lead when
//! λ_a τ̂ > 1), so that A = λ_a / (s + λ_a) on the model.
//!
//! **Discrete time.** At cycle k the gyro gives Ω_k, the motor model ω̂_k (run on the stage's
//! own commands): (Ω_k − Ω_k−1)/h is the mean angular acceleration over the last period, and
//! the mean of the model's torques at its two ends the torque over it; both go through the
//! same second-order Butterworth low-pass (bilinear, prewarped), so H and the half-period lag
//! of the difference are the same on both sides.

use nalgebra::{Matrix3, Vector3};
use protocol::MAX_ROTORS;
use std::f64::consts::{PI, SQRT_2};
use vehicle::mixer::Mixer;

/// A second-order Butterworth low-pass on a 3-vector, discretised by the bilinear transform
/// with its cutoff prewarped: y_k = b₀ x_k + b₁ x_k−1 + b₂ x_k−2 − a₁ y_k−1 − a₂ y_k−2.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LowPass2 {
    b: [f64; 3],
    a: [f64; 2],
    /// (x_k−1, x_k−2, y_k−1, y_k−2); none before the first sample.
    past: Option<[Vector3<f64>; 4]>,
}

impl LowPass2 {
    /// The filter of cutoff `cutoff_hz` sampled every `period_s`; `None`: no filter (H = 1).
    pub fn new(cutoff_hz: Option<f64>, period_s: f64) -> Self {
        let (b, a) = match cutoff_hz {
            Some(fc) => {
                let k = (PI * fc * period_s).tan();
                let n = 1.0 / (1.0 + SQRT_2 * k + k * k);
                let b0 = k * k * n;
                (
                    [b0, 2.0 * b0, b0],
                    [2.0 * (k * k - 1.0) * n, (1.0 - SQRT_2 * k + k * k) * n],
                )
            }
            None => ([1.0, 0.0, 0.0], [0.0, 0.0]),
        };
        Self { b, a, past: None }
    }

    /// The output for input `x` now, without advancing (the input itself before the first).
    pub fn peek(&self, x: &Vector3<f64>) -> Vector3<f64> {
        match self.past {
            Some([x1, x2, y1, y2]) => {
                x * self.b[0] + x1 * self.b[1] + x2 * self.b[2] - y1 * self.a[0] - y2 * self.a[1]
            }
            None => *x,
        }
    }

    /// Takes input `x`: the first sample starts the filter at rest on it (unit DC gain).
    pub fn advance(&mut self, x: &Vector3<f64>) {
        let y = self.peek(x);
        self.past = Some(match self.past {
            Some([x1, _, y1, _]) => [*x, x1, y, y1],
            None => [*x, *x, *x, *x],
        });
    }

    /// The last output, once a sample has been taken.
    pub fn last(&self) -> Option<Vector3<f64>> {
        self.past.map(|p| p[2])
    }

    /// Forgets every sample.
    pub fn reset(&mut self) {
        self.past = None;
    }
}

/// INDI's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IndiParams {
    /// The cutoff of the low-pass on the gyro and on the rotors' torque, Hz; `None`: no
    /// filter.
    pub filter_hz: Option<f64>,
    /// λ_a, 1/s: the rate the model's rotors are driven to the allocation at; `None`: the
    /// allocation is commanded as it is (the rotors' own lag).
    pub actuator_rate: Option<f64>,
    /// The control period h, s.
    pub period_s: f64,
}

/// INDI's state: the two filters, and the model's torque one period ago.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Indi {
    /// The parameters.
    pub params: IndiParams,
    gyro: LowPass2,
    torque: LowPass2,
    /// (Ω_k−1, τ_b(ω̂_k−1)).
    last: Option<(Vector3<f64>, Vector3<f64>)>,
}

/// What INDI commands.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IndiCommand {
    /// Rotor speed commands ω_c, rad/s, within the limits.
    pub speeds: [f64; MAX_ROTORS],
    /// The allocation or a rotor's command was clamped to a limit.
    pub saturated: bool,
    /// τ_b,c, N m: the body torque asked of the rotors.
    pub torque_body: Vector3<f64>,
    /// Ω̇₀, rad/s²: the filtered angular acceleration it incremented from.
    pub omega_dot: Vector3<f64>,
}

impl Indi {
    /// INDI with parameters `params`, before its first sample.
    pub fn new(params: IndiParams) -> Self {
        Self {
            params,
            gyro: LowPass2::new(params.filter_hz, params.period_s),
            torque: LowPass2::new(params.filter_hz, params.period_s),
            last: None,
        }
    }

    /// (Ω̇₀, τ_b,0) at body rate `omega` and model torque `torque` now, once one sample has
    /// been taken: the filtered mean angular acceleration over the last period, and the
    /// filtered mean of the model's torque over it.
    pub fn feedback(
        &self,
        omega: &Vector3<f64>,
        torque: &Vector3<f64>,
    ) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let (_, torque_last) = self.last?;
        let omega_f_last = self.gyro.last()?;
        let omega_dot = (self.gyro.peek(omega) - omega_f_last) / self.params.period_s;
        let torque_mean = (torque + torque_last) * 0.5;
        Some((omega_dot, self.torque.peek(&torque_mean)))
    }

    /// Takes this cycle's body rate and model torque.
    pub fn advance(&mut self, omega: &Vector3<f64>, torque: &Vector3<f64>) {
        if !omega.iter().chain(torque.iter()).all(|x| x.is_finite()) {
            // a sample that is not finite would stay in the filters: start again
            self.reset();
            return;
        }
        self.gyro.advance(omega);
        if let Some((_, torque_last)) = self.last {
            self.torque.advance(&((torque + torque_last) * 0.5));
        } else {
            self.torque.advance(torque);
        }
        self.last = Some((*omega, *torque));
    }

    /// Forgets the past (after another law flew: the filters start again).
    pub fn reset(&mut self) {
        self.gyro.reset();
        self.torque.reset();
        self.last = None;
    }

    /// The command for angular acceleration `nu` (body axes) and body force `force`, at body
    /// rate `omega`, with the model's rotors at `w` under a first-order lag `tau_hat`;
    /// `None` before the first sample.
    #[allow(clippy::too_many_arguments)]
    pub fn command(
        &self,
        mixer: &Mixer,
        inertia: &[f64; 3],
        tau_hat: f64,
        omega: &Vector3<f64>,
        w: &[f64; MAX_ROTORS],
        nu: &Vector3<f64>,
        force: &Vector3<f64>,
    ) -> Option<IndiCommand> {
        let (_, torque_now) = mixer.wrench(w);
        let (omega_dot, torque_0) = self.feedback(omega, &torque_now)?;
        let i = Matrix3::from_diagonal(&Vector3::from(*inertia));
        let torque_body = torque_0 + i * (nu - omega_dot);
        let a = mixer.allocate(force, &torque_body);
        let mut speeds = a.speeds;
        let mut saturated = a.saturated;
        if let Some(rate) = self.params.actuator_rate {
            let (lo, hi) = mixer.speed_limits();
            for r in 0..mixer.count() {
                let wanted = w[r] + tau_hat * rate * (a.speeds[r] - w[r]);
                let clamped = wanted.clamp(lo, hi);
                saturated |= clamped != wanted;
                speeds[r] = clamped;
            }
        }
        Some(IndiCommand {
            speeds,
            saturated,
            torque_body,
            omega_dot,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_low_pass_has_the_butterworth_gain_at_its_cutoff_and_unit_gain_at_dc() {
        let h = 1e-3;
        let fc = 30.0;
        let mut f = LowPass2::new(Some(fc), h);
        // a sine at the cutoff: the bilinear transform prewarped there gives |H| = 1/√2
        let w = 2.0 * PI * fc;
        let mut peak = 0.0f64;
        for k in 0..5000 {
            let x = Vector3::new((w * k as f64 * h).sin(), 1.0, 0.0);
            let y = f.peek(&x);
            f.advance(&x);
            if k > 4000 {
                peak = peak.max(y[0].abs());
            }
            if k == 4999 {
                assert!((y[1] - 1.0).abs() < 1e-12, "DC gain {}", y[1]);
            }
        }
        assert!(
            (peak - 1.0 / SQRT_2).abs() < 5e-3,
            "gain at the cutoff {peak}, Butterworth 1/√2"
        );
    }

    #[test]
    fn without_a_filter_it_passes_its_input() {
        let mut f = LowPass2::new(None, 1e-3);
        f.advance(&Vector3::new(1.0, 2.0, 3.0));
        let x = Vector3::new(-4.0, 5.0, 0.5);
        assert_eq!(f.peek(&x), x);
    }
}
