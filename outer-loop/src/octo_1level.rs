//! Octorotor 1-level cascade (43)–(44): pitch θ becomes the fictitious input of z.
//!
//! The z-row of (39) is made z̈ = θ, and θ is steered by the inner loop to θ_d = v_z (44c),
//! v = η̈_d + K_p e + K_v ė. Two readings of the force U = (u_x, u_y, u_z):
//!
//! - [`Reading::Exact`] (`octo_1level`): U = m R(ξ)ᵀ (v_x, v_y, θ + g) with the measured
//!   ξ = (ψ, θ, φ) throughout, exactly like the 0-level law's U = m R(ξ)ᵀ (v + g e₃). Then
//!   R(ξ) U / m − g e₃ = (v_x, v_y, θ): the x and y rows of (39) are ẍ = v_x, ÿ = v_y and the
//!   z-row is z̈ = θ at every instant, not only once θ = θ_d. (43) is its z-row solved for u_z.
//! - [`Reading::Printed`] (`octo_1level_printed`): u_z from (43) at the measured θ (misprint
//!   fixed: the paper prints sφ sθ), but u_x, u_y from (44a,b) read at θ_d, the first two
//!   entries of m R(ψ, θ_d, φ)ᵀ (v + g e₃): the x and y rows hold only once θ = θ_d.
//!
//! ψ_d = φ_d = 0. θ̇_d = v̇_z and θ̈_d = v̈_z, with ë and e⃛ from the plant model (39) at the
//! current state and input, as for the other laws.
//! θ⃛_d is not carried (the setpoint's ξ⃛_d is zero): the motor-level inner law, the one that
//! reads it, is flown on the quadrotor.

use crate::limits::CommandLimits;
use crate::trajectory::Reference;
use crate::{Airframe, Kinematic, Law, LawEntry, LawOutput};
use nalgebra::Vector3;
use protocol::flags;
use vehicle::PdGains;
use vehicle::jet::{Jet, Real, jet3};
use vehicle::kinematics::{mat_vec, rotation_rows};
use vehicle::reduced::octorotor_accel;

/// Below this |cos φ cos θ| the division in (43) is singular (printed reading only).
pub const MIN_COS_PRODUCT: f64 = 1e-6;

/// Which reading of (43)–(44) the law flies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reading {
    /// U = m R(ξ)ᵀ (v_x, v_y, θ + g): every row of (39) exact at every instant.
    Exact,
    /// (43) for u_z at the measured θ, (44a,b) for u_x, u_y at θ_d.
    Printed,
}

/// The octorotor 1-level law (43)–(44).
#[derive(Clone, Copy, Debug)]
pub struct Octo1Level {
    /// Mass m, kg.
    pub mass: f64,
    /// Gravity g, m/s².
    pub g: f64,
    /// K_pη, K_vη of (44).
    pub gains: PdGains,
    /// The reading of (43)–(44).
    pub reading: Reading,
}

/// U = m R(ξ)ᵀ (v_x, v_y, θ + g) for measured ξ and `v` = (v_x, v_y, ·): the exact reading,
/// generic so that it also yields U̇ on jets. Never singular (R is a rotation).
pub fn exact_body_force<T: Real>(mass: f64, g: f64, xi: [T; 3], v: [T; 3]) -> [T; 3] {
    let w = [v[0], v[1], xi[1] + T::constant(g)];
    mat_vec(&rotation_rows(xi), w, true).map(|c| c * T::constant(mass))
}

/// U = (u_x, u_y, u_z) of the printed reading of (43)–(44) for measured ξ = (ψ, θ, φ),
/// fictitious input θ_d and w = v + g e₃, generic so that it also yields U̇ on jets. `None`
/// where (43) is singular.
pub fn printed_body_force<T: Real>(
    mass: f64,
    g: f64,
    xi: [T; 3],
    theta_d: T,
    w: [T; 3],
) -> Option<[T; 3]> {
    let [psi, theta, phi] = xi;
    let m = T::constant(mass);
    let rd = rotation_rows([psi, theta_d, phi]);
    let ud = mat_vec(&rd, w, true);
    let (ux, uy) = (m * ud[0], m * ud[1]);
    let den = phi.cos() * theta.cos();
    let den_abs = den.value().abs();
    // NaN counts as singular
    if den_abs.is_nan() || den_abs <= MIN_COS_PRODUCT {
        return None;
    }
    let uz =
        (m * T::constant(g) + m * theta + ux * theta.sin() - uy * phi.sin() * theta.cos()) / den;
    Some([ux, uy, uz])
}

fn build(p: &crate::LawParams, reading: Reading) -> Box<dyn Law> {
    Box::new(Octo1Level {
        mass: p.mass,
        g: p.g,
        gains: p.gains,
        reading,
    })
}

/// `controller.outer = "octo_1level"`.
pub const ENTRY: LawEntry = LawEntry {
    name: "octo_1level",
    summary: "octorotor 1-level (43)-(44), exact: U = m R(xi)^T (v_x, v_y, theta + g), the pitch angle as the input of the z channel",
    airframe: Airframe::Octorotor,
    models_drag: false,
    inner: vehicle::AttitudeLaw::ComputedTorque,
    build: |p| build(p, Reading::Exact),
};

/// `controller.outer = "octo_1level_printed"`.
pub const PRINTED: LawEntry = LawEntry {
    name: "octo_1level_printed",
    summary: "octorotor 1-level (43)-(44) as printed: u_x, u_y at theta_d, exact only once theta = theta_d",
    airframe: Airframe::Octorotor,
    models_drag: false,
    inner: vehicle::AttitudeLaw::ComputedTorque,
    build: |p| build(p, Reading::Printed),
};

impl Law for Octo1Level {
    fn mass_g(&self) -> (f64, f64) {
        (self.mass, self.g)
    }

    /// Evaluates the law within `limits`. Here the tilt is θ_d = v_z itself (44c), so a tilt
    /// limit clamps the vertical channel's fictitious input (held while clamped); a thrust
    /// limit cuts U back with u_z first ([`cut_body_force`]). Inside both, bit for bit the
    /// exact law.
    fn evaluate_limited(&self, k: &Kinematic, r: &Reference, limits: &CommandLimits) -> LawOutput {
        let PdGains { kp, kv } = self.gains;
        let e = r.pos[0] - k.eta;
        let e_dot = r.pos[1] - k.eta_dot;
        let mut v0 = r.pos[2] + kp * e + kv * e_dot + r.feedback[0];
        let tilt_cut = limits.max_tilt_rad.filter(|a| v0.z.abs() > *a);
        if let Some(a) = tilt_cut {
            v0.z = a.copysign(v0.z);
        }
        let held = tilt_cut.is_some();
        let out = match self.reading {
            Reading::Exact => self.solve_exact(k, r, v0, held),
            Reading::Printed => self.solve_printed(k, r, v0, held),
        };
        let mut out = LawOutput {
            flags: out.flags | tilt_cut.map_or(0, |_| flags::TILT_SATURATED),
            ..out
        };
        if let Some(u) = limits
            .max_thrust_n
            .and_then(|max| cut_body_force(out.force_body, max))
        {
            out.force_body = u;
            out.thrust = u.z;
            out.flags |= flags::THRUST_SATURATED;
        }
        out
    }
}

impl Octo1Level {
    /// The exact reading for the outer input v0 (θ_d = v0_z); `held`: θ_d is clamped, its
    /// derivatives are zero.
    fn solve_exact(&self, k: &Kinematic, r: &Reference, v0: Vector3<f64>, held: bool) -> LawOutput {
        let (m, g) = (self.mass, self.g);
        let xi = [k.xi[0], k.xi[1], k.xi[2]];
        let u0 = exact_body_force(m, g, xi, v0.into());
        // η̈ from the model (39): (v_x, v_y, θ)
        let eta_ddot = Vector3::from(octorotor_accel(m, g, xi, u0));
        // U̇ on first-order jets: ξ measured with ξ̇, v designed with v̇
        let derivatives = |v1: Vector3<f64>| {
            let xi_j = jet3(xi, k.xi_dot.into(), [0.0; 3]);
            let v_j = jet3(v0.into(), v1.into(), [0.0; 3]);
            let u_j = exact_body_force(m, g, xi_j, v_j);
            Vector3::from(octorotor_accel(m, g, xi_j, u_j).map(|a| a.d))
        };
        self.output(r, k, (v0, held), (u0.into(), eta_ddot), derivatives)
    }

    /// The printed reading for the outer input v0 (θ_d = v0_z); `held` as above.
    fn solve_printed(
        &self,
        k: &Kinematic,
        r: &Reference,
        v0: Vector3<f64>,
        held: bool,
    ) -> LawOutput {
        let (m, g) = (self.mass, self.g);
        let w0 = v0 + Vector3::z() * g;
        let theta_d = v0.z; // (44c)
        let xi = [k.xi[0], k.xi[1], k.xi[2]];
        let Some(u0) = printed_body_force(m, g, xi, theta_d, w0.into()) else {
            // (43) singular: fall back to the exact solution at θ = θ_d, flagged.
            let u = m
                * nalgebra::Matrix3::from_fn(|i, j| rotation_rows([xi[0], theta_d, xi[2]])[j][i])
                * w0;
            return LawOutput {
                xi_d: [
                    Jet::constant(0.0),
                    Jet::constant(theta_d),
                    Jet::constant(0.0),
                ],
                thrust: u.z,
                force_body: u,
                flags: flags::SINGULAR,
            };
        };
        let eta_ddot = Vector3::from(octorotor_accel(m, g, xi, u0));
        // U̇ from the same formula on first-order jets (ψ, θ, φ measured; θ_d, w designed)
        let derivatives = |v1: Vector3<f64>| {
            let xi_j = jet3(xi, k.xi_dot.into(), [0.0; 3]);
            let w_j = jet3(w0.into(), v1.into(), [0.0; 3]);
            let u_j = printed_body_force(m, g, xi_j, Jet::new(theta_d, v1.z, 0.0), w_j)
                .unwrap_or([Jet::default(); 3]);
            Vector3::from(octorotor_accel(m, g, xi_j, u_j).map(|a| a.d))
        };
        self.output(r, k, (v0, held), (u0.into(), eta_ddot), derivatives)
    }

    /// θ_d = v_z with θ̇_d = v̇_z, θ̈_d = v̈_z: v̇ = η⃛_d + K_p ė + K_v ë and
    /// v̈ = η⁗_d + K_p ë + K_v e⃛, with ë = η̈_d − η̈ and e⃛ = η⃛_d − η⃛ from the model (η̈ under
    /// the force U, and `jerk` of v̇); `held`: θ_d is clamped.
    fn output(
        &self,
        r: &Reference,
        k: &Kinematic,
        (v0, held): (Vector3<f64>, bool),
        (u, eta_ddot): (Vector3<f64>, Vector3<f64>),
        jerk: impl Fn(Vector3<f64>) -> Vector3<f64>,
    ) -> LawOutput {
        let PdGains { kp, kv } = self.gains;
        let e_dot = r.pos[1] - k.eta_dot;
        let e_ddot = r.pos[2] - eta_ddot - r.accel_error[0];
        let mut v1 = r.pos[3] + kp * e_dot + kv * e_ddot + r.feedback[1];
        if held {
            v1.z = 0.0;
        }
        let e_dddot = r.pos[3] - jerk(v1) - r.accel_error[1];
        let mut v2 = r.pos[4] + kp * e_ddot + kv * e_dddot + r.feedback[2];
        if held {
            v2.z = 0.0;
        }
        LawOutput {
            xi_d: [
                Jet::constant(0.0),
                Jet::new(v0.z, v1.z, v2.z),
                Jet::constant(0.0),
            ],
            thrust: u.z,
            force_body: u,
            flags: if u.z <= 0.0 {
                flags::NEGATIVE_THRUST
            } else {
                0
            },
        }
    }
}

/// U cut back to ‖U‖ ≤ `max` (N) with u_z first: u_z clamped to `max`, (u_x, u_y) shortened
/// to what is left in their direction; `None` when ‖U‖ ≤ `max`.
pub fn cut_body_force(u: Vector3<f64>, max: f64) -> Option<Vector3<f64>> {
    if u.norm() <= max {
        return None;
    }
    let uz = u.z.min(max);
    let left = (max * max - uz * uz).max(0.0).sqrt();
    let h = u.xy().norm();
    let s = if h > left { left / h } else { 1.0 };
    Some(Vector3::new(u.x * s, u.y * s, uz))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn printed_closed_forms_satisfy_43_44_for_random_inputs() {
        let mut r = crate::test_rng(5);
        let (m, g) = (2.335, 9.81);
        for _ in 0..10_000 {
            let xi = [r() * 3.0, r() * 1.2, r() * 1.2];
            let w = [r() * 10.0, r() * 10.0, r() * 10.0 + g];
            let theta_d = w[2] - g;
            let [ux, uy, uz] = printed_body_force(m, g, xi, theta_d, w).unwrap();
            let [psi, theta, phi] = xi;
            let (sps, cps) = psi.sin_cos();
            let (sth, cth) = theta.sin_cos();
            let (sph, cph) = phi.sin_cos();
            // (43) with sφ cθ (corrected)
            let uz43 = (m * g + m * theta + ux * sth - uy * sph * cth) / (cph * cth);
            assert!((uz - uz43).abs() < 1e-12 * (1.0 + uz.abs()));
            // z-row of (39) gives z̈ = θ exactly
            let z_ddot = (-ux * sth + uy * cth * sph + uz * cth * cph) / m - g;
            assert!((z_ddot - theta).abs() < 1e-11 * (1.0 + theta.abs()));
            // (44a), (44b): (39)'s x, y rows at θ = θ_d with u_z from (43) at θ_d (corrected)
            let (std, ctd) = theta_d.sin_cos();
            let uzd_fixed = (g * m + m * theta_d + ux * std - uy * sph * ctd) / (cph * ctd);
            let (vx, vy) = (w[0], w[1]);
            let lhs_x = vx - ux / m * ctd * cps + uy / m * (cph * sps - cps * std * sph)
                - uzd_fixed / m * (sph * sps + cph * cps * std);
            let lhs_y = vy - ux / m * ctd * sps - uy / m * (cph * cps + sps * std * sph)
                + uzd_fixed / m * (sph * cps - cph * sps * std);
            assert!(lhs_x.abs() < 1e-10 * (1.0 + vx.abs()), "{lhs_x}");
            assert!(lhs_y.abs() < 1e-10 * (1.0 + vy.abs()), "{lhs_y}");
        }
    }

    #[test]
    fn the_exact_reading_makes_every_row_of_39_exact_on_random_states() {
        let mut r = crate::test_rng(17);
        let (m, g) = (2.335, 9.81);
        let gains = PdGains {
            kp: nalgebra::Matrix3::new(15.0, 2.0, 0.0, -1.0, 20.0, 3.0, 0.5, 0.0, 20.0),
            kv: nalgebra::Matrix3::new(5.0, 0.0, 1.0, 0.0, 10.0, 0.0, -1.0, 0.5, 10.0),
        };
        let law = Octo1Level {
            mass: m,
            g,
            gains,
            reading: Reading::Exact,
        };
        let mut worst = 0.0f64;
        for _ in 0..10_000 {
            let k = Kinematic {
                eta: Vector3::new(r(), r(), r()) * 3.0,
                eta_dot: Vector3::new(r(), r(), r()) * 3.0,
                // any attitude: the exact reading has no singularity
                xi: Vector3::new(r() * 3.0, r() * 1.5, r() * 3.0),
                xi_dot: Vector3::new(r(), r(), r()) * 2.0,
            };
            let mut re = Reference::default();
            for p in re.pos.iter_mut() {
                *p = Vector3::new(r(), r(), r()) * 3.0;
            }
            let out = law.evaluate(&k, &re);
            assert_eq!(out.flags & flags::SINGULAR, 0);
            let v = re.pos[2] + gains.kp * (re.pos[0] - k.eta) + gains.kv * (re.pos[1] - k.eta_dot);
            // (39) under U: ẍ = v_x, ÿ = v_y, z̈ = θ (the measured pitch), and θ_d = v_z (44c)
            let a = Vector3::from(octorotor_accel(m, g, k.xi.into(), out.force_body.into()));
            let want = Vector3::new(v.x, v.y, k.xi[1]);
            worst = worst.max((a - want).norm() / (1.0 + want.norm()));
            assert_eq!(out.xi_d[1].v, v.z);
            assert_eq!(
                (out.xi_d[0], out.xi_d[2]),
                (Jet::constant(0.0), Jet::constant(0.0))
            );
        }
        assert!(worst < 1e-12, "relative residual {worst:e}");
    }

    #[test]
    fn singular_pitch_is_flagged_and_finite_in_the_printed_reading_only() {
        let mut law = Octo1Level {
            mass: 2.335,
            g: 9.81,
            gains: PdGains::diagonal([1.0; 3], [1.0; 3]),
            reading: Reading::Printed,
        };
        let k = Kinematic {
            xi: Vector3::new(0.0, std::f64::consts::FRAC_PI_2, 0.0),
            ..Default::default()
        };
        let out = law.evaluate(&k, &Reference::default());
        assert!(out.flags & flags::SINGULAR != 0 && out.is_finite());
        law.reading = Reading::Exact;
        let out = law.evaluate(&k, &Reference::default());
        assert!(out.flags & flags::SINGULAR == 0 && out.is_finite());
    }
}
