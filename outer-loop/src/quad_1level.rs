//! Quadrotor 1-level cascade: thrust (34) and θ_d, φ_d from (35), solved exactly.
//!
//! Assumption 1 (20) asks for η̈ = v with v = η̈_d + K_p e + K_v ė, i.e.
//! (u/m) b₃(ξ_d) = w, w = v + g e₃ (30)–(32). On the positive thrust branch:
//! u = m‖w‖ (equal to (34)); with p = w_x cψ_d + w_y sψ_d, q = w_x sψ_d − w_y cψ_d, r = w_z:
//! θ_d = atan2(p, r), φ_d = atan2(q, √(p² + r²)) (equal to (35)). ψ_d is free (the
//! reference's yaw). Evaluated on [`Jet`]s, this gives ξ̇_d and ξ̈_d exactly from ẇ, ẅ, which
//! need ë and e⃛ from the plant model (28) at the current state and thrust; and ξ⃛_d (for the
//! motor-level inner law) from w⃛, which needs e⁗, the model's η⁗: that depends on ξ̈, which
//! the outer loop does not measure, and is taken on the cascade's own premise that the attitude
//! follows ξ_d (ξ̈ = ξ̈_d), with the thrust's ü from ẅ.

use crate::limits::{CommandLimits, flown_thrust};
use crate::trajectory::Reference;
use crate::{Airframe, Kinematic, Law, LawEntry, LawOutput, nearest_copy};
use nalgebra::Vector3;
use protocol::flags;
use vehicle::PdGains;
use vehicle::jet::{Jet, Real, jet3, jet3_3};
use vehicle::reduced::quadrotor_accel;

/// Below this ‖w‖ (m/s²) the commanded specific force vanishes: free fall, attitude undefined.
pub const MIN_SPECIFIC_FORCE: f64 = 1e-6;
/// Below this ratio √(p² + r²)/‖w‖ (cos φ_d cos-like) the pitch direction is undefined.
pub const MIN_TILT_COSINE: f64 = 1e-9;

/// The quadrotor 1-level law (34)–(35).
#[derive(Clone, Copy, Debug)]
pub struct Quad1Level {
    /// Mass m, kg.
    pub mass: f64,
    /// Gravity g, m/s².
    pub g: f64,
    /// K_pη, K_vη of (20).
    pub gains: PdGains,
    /// Linear drag over mass c/m, 1/s: the model is m η̈ = u b₃ − m g e₃ − c η̇, and the law
    /// asks (u/m) b₃ = v + g e₃ + (c/m) η̇, still exact (0: the paper's model).
    pub drag: f64,
    /// How the thrust follows from w.
    pub thrust: ThrustRule,
}

/// The thrust for the specific force w asked.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ThrustRule {
    /// u = m‖w‖ (34): the whole demand along b₃(ξ_d), whatever the attitude flown.
    #[default]
    Norm,
    /// f = m w · b₃(ξ), w projected on the body axis flown (Lee, Leok and McClamroch 2010):
    /// the thrust grows as the attitude reaches b₃(ξ_d).
    Projected,
}

/// Thrust u and desired attitude angles (with derivatives) for specific force `w` (jets) and
/// yaw `psi`: the closed forms (34)–(35). Returns `None` where they are singular.
pub fn solve_attitude(mass: f64, w: [Jet; 3], psi: Jet) -> Option<(Jet, Jet, Jet)> {
    let norm = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    // NaN counts as singular
    if norm.v.is_nan() || norm.v <= MIN_SPECIFIC_FORCE {
        return None;
    }
    let (s, c) = (psi.sin(), psi.cos());
    let p = w[0] * c + w[1] * s;
    let q = w[0] * s - w[1] * c;
    let r = w[2];
    let pr = (p * p + r * r).sqrt();
    if pr.v.is_nan() || pr.v <= MIN_TILT_COSINE * norm.v {
        return None;
    }
    Some((mass * norm, p.atan2(r), q.atan2(pr)))
}

/// `controller.outer = "quad_1level"`.
pub const ENTRY: LawEntry = LawEntry {
    name: "quad_1level",
    summary: "quadrotor 1-level (34)-(35): thrust along body z, the attitude from the specific force",
    airframe: Airframe::Quadrotor,
    models_drag: true,
    inner: vehicle::AttitudeLaw::ComputedTorque,
    build: |p| {
        Box::new(Quad1Level {
            mass: p.mass,
            g: p.g,
            gains: p.gains,
            drag: p.linear_drag / p.mass,
            thrust: ThrustRule::Norm,
        })
    },
};

impl Law for Quad1Level {
    fn mass_g(&self) -> (f64, f64) {
        (self.mass, self.g)
    }

    /// (28) with the linear drag the law models.
    fn model_accel(&self, k: &Kinematic, force_body: &Vector3<f64>) -> Vector3<f64> {
        vehicle::kinematics::rotation(&k.xi) * force_body / self.mass
            - Vector3::z() * self.g
            - k.eta_dot * self.drag
    }

    /// Evaluates the law at state `k` and reference `r` within `limits`: bit for bit the
    /// exact law while w is within them, else the attitude and thrust of the specific force
    /// cut back altitude first ([`crate::limits`]), with the exact derivatives of that.
    fn evaluate_limited(&self, k: &Kinematic, r: &Reference, limits: &CommandLimits) -> LawOutput {
        let (m, g) = (self.mass, self.g);
        let PdGains { kp, kv } = self.gains;
        let e = r.pos[0] - k.eta;
        let e_dot = r.pos[1] - k.eta_dot;
        let v0 = r.pos[2] + kp * e + kv * e_dot + r.feedback[0];
        let d = self.drag;
        // the drag's share of w and of its derivatives (no arithmetic without drag: the
        // paper's law bit for bit)
        let with_drag = |v: Vector3<f64>, eta_derivative: Vector3<f64>| {
            if d == 0.0 { v } else { v + eta_derivative * d }
        };
        let w0 = with_drag(v0, k.eta_dot) + Vector3::z() * g;
        let cut = |w: [Jet; 3]| limits.allocate(m, g, w);
        let norm = w0.norm();
        let xi = [k.xi[0], k.xi[1], k.xi[2]];
        let xi_jet = jet3(xi, k.xi_dot.into(), [0.0; 3]);
        // the thrust flown: m‖w‖ of the exact law, or for the cut-back w at the attitude flown
        let b3z = xi_jet[1].cos() * xi_jet[2].cos();
        let limited = cut(jet3(w0.into(), [0.0; 3], [0.0; 3]));
        // w · b₃(ξ) on jets (the projected rule)
        let b3 = vehicle::kinematics::thrust_axis(xi_jet);
        let along = |w: &[Jet; 3]| w[0] * b3[0] + w[1] * b3[1] + w[2] * b3[2];
        let projected = self.thrust == ThrustRule::Projected;
        let u0 = match (projected, limited) {
            (true, None) => m * w0.dot(&Vector3::new(b3[0].v, b3[1].v, b3[2].v)),
            (true, Some(a)) => m * along(&a.w).v,
            (false, None) => m * norm,
            (false, Some(a)) => m * flown_thrust(&a.w, b3z).v,
        };
        // order of NOTES.md: v → u → ë → v̇ → u̇ → e⃛ → v̈
        let eta_ddot =
            with_drag(Vector3::from(quadrotor_accel(m, g, xi, u0)), -k.eta_dot) + r.accel_error[0];
        let e_ddot = r.pos[2] - eta_ddot;
        let v1 = r.pos[3] + kp * e_dot + kv * e_ddot + r.feedback[1];
        let w1 = with_drag(v1, eta_ddot);
        // the same regime as u0 (it is chosen on the values, which are w0's)
        let u1 = match (
            projected,
            limited.and_then(|_| cut(jet3(w0.into(), w1.into(), [0.0; 3]))),
        ) {
            (true, None) => m * along(&jet3(w0.into(), w1.into(), [0.0; 3])).d,
            (true, Some(a)) => m * along(&a.w).d,
            (false, None) => m * w0.dot(&w1) / norm,
            (false, Some(a)) => m * flown_thrust(&a.w, b3z).d,
        };
        let jerk = quadrotor_accel(m, g, xi_jet, Jet::new(u0, u1, 0.0)).map(|a| a.d);
        let jerk = with_drag(Vector3::from(jerk), -eta_ddot) + r.accel_error[1];
        let e_dddot = r.pos[3] - jerk;
        let v2 = r.pos[4] + kp * e_ddot + kv * e_dddot + r.feedback[2];
        let w2 = with_drag(v2, jerk);
        let w = jet3(w0.into(), w1.into(), w2.into());
        let psi = Jet::new3(r.yaw[0], r.yaw[1], r.yaw[2], r.yaw[3]);
        // one order further, for ξ⃛_d: ξ̈ = ξ̈_d (the cascade's premise) in the model's η⁗
        let w3 = {
            let cut_w = cut(w).map_or(w, |a| a.w);
            solve_attitude(m, cut_w, psi).map(|(_, theta, phi)| {
                let xi_jet = jet3(xi, k.xi_dot.into(), [r.yaw[2], theta.dd, phi.dd]);
                let b3 = vehicle::kinematics::thrust_axis(xi_jet);
                let along = |w: &[Jet; 3]| w[0] * b3[0] + w[1] * b3[1] + w[2] * b3[2];
                let b3z = xi_jet[1].cos() * xi_jet[2].cos();
                // the thrust on jets, in the regime u0 and u1 were chosen in
                let u = match (projected, limited.and_then(|_| cut(w))) {
                    (true, None) => m * along(&w),
                    (true, Some(a)) => m * along(&a.w),
                    (false, None) => m * crate::limits::norm(&w),
                    (false, Some(a)) => m * flown_thrust(&a.w, b3z),
                };
                let snap = quadrotor_accel(m, g, xi_jet, u).map(|a| a.dd);
                let snap = with_drag(Vector3::from(snap), -jerk);
                let e_ddddot = r.pos[4] - snap;
                let v3 = r.pos[5] + kp * e_dddot + kv * e_ddddot;
                with_drag(v3, snap)
            })
        };
        let w = match w3 {
            Some(w3) => jet3_3(w0.into(), w1.into(), w2.into(), w3.into()),
            None => w,
        };
        let (w, limit_flags) = match cut(w) {
            Some(a) => (a.w, a.flags),
            None => (w, 0),
        };
        match solve_attitude(m, w, psi) {
            Some((u, theta, phi)) if u.is_finite() && theta.is_finite() && phi.is_finite() => {
                let theta = nearest_copy(theta, k.xi[1]);
                let phi = nearest_copy(phi, k.xi[2]);
                // limited or projected: the thrust for the attitude flown (u0), else the exact
                // m‖w‖
                let u = if limit_flags == 0 && !projected {
                    u.v
                } else {
                    u0
                };
                LawOutput {
                    xi_d: [psi, theta, phi],
                    thrust: u,
                    force_body: Vector3::new(0.0, 0.0, u),
                    flags: limit_flags,
                }
            }
            // Free fall or horizontal thrust: hold level at the commanded thrust, flagged.
            _ => {
                let u = if u0.is_finite() { u0 } else { m * g };
                LawOutput {
                    xi_d: [
                        Jet::constant(r.yaw[0]),
                        Jet::constant(nearest_copy_f(0.0, k.xi[1])),
                        Jet::constant(nearest_copy_f(0.0, k.xi[2])),
                    ],
                    thrust: u,
                    force_body: Vector3::new(0.0, 0.0, u),
                    flags: flags::SINGULAR | limit_flags,
                }
            }
        }
    }
}

fn nearest_copy_f(a: f64, near: f64) -> f64 {
    nearest_copy(Jet::constant(a), near).v
}

#[cfg(test)]
mod tests {
    use super::*;
    use vehicle::kinematics::thrust_axis;

    use crate::test_rng as rng;

    #[test]
    fn closed_forms_satisfy_30_34_35_for_random_inputs() {
        let mut r = rng(7);
        let m = 2.335;
        for _ in 0..10_000 {
            let w = Vector3::new(20.0 * r(), 20.0 * r(), 20.0 * r());
            let psi = 3.0 * r();
            let (u, th, ph) =
                solve_attitude(m, jet3(w.into(), [0.0; 3], [0.0; 3]), Jet::constant(psi)).unwrap();
            // (30): (u/m) b₃(ψ_d, θ_d, φ_d) = w
            let b3 = Vector3::from(thrust_axis([psi, th.v, ph.v]));
            assert!((b3 * (u.v / m) - w).norm() < 1e-12 * (1.0 + w.norm()));
            // (34): u = m w_z / (cos φ_d cos θ_d)
            let c = ph.v.cos() * th.v.cos();
            if c.abs() > 1e-3 {
                assert!((u.v - m * w.z / c).abs() < 1e-10 * (1.0 + u.v));
                // (35) with w = numerators, w_z = denominator
                let (sp, cp) = psi.sin_cos();
                let lhs1 = ph.v.tan() * sp / th.v.cos() + th.v.tan() * cp;
                let lhs2 = sp * th.v.tan() - cp * ph.v.tan() / th.v.cos();
                assert!((lhs1 - w.x / w.z).abs() < 1e-9 * (1.0 + (w.x / w.z).abs()));
                assert!((lhs2 - w.y / w.z).abs() < 1e-9 * (1.0 + (w.y / w.z).abs()));
            }
        }
    }

    #[test]
    fn singular_commands_are_flagged_and_finite() {
        let law = Quad1Level {
            mass: 2.335,
            g: 9.81,
            gains: PdGains::diagonal([0.0; 3], [0.0; 3]),
            drag: 0.0,
            thrust: ThrustRule::Norm,
        };
        let k = Kinematic::default();
        // reference acceleration −g e₃: free fall, w = 0
        let mut r = Reference::default();
        r.pos[2] = Vector3::new(0.0, 0.0, -9.81);
        let out = law.evaluate(&k, &r);
        assert!(out.flags & flags::SINGULAR != 0);
        assert!(out.is_finite());
        // purely horizontal specific force: θ_d, φ_d defined only as limits
        r.pos[2] = Vector3::new(0.0, 3.0, -9.81);
        let out = law.evaluate(&k, &r);
        assert!(out.flags & flags::SINGULAR != 0 && out.is_finite());
    }
}
