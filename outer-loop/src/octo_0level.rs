//! Octorotor 0-level law: solve (40) for U = (u_x, u_y, u_z) at the measured attitude.
//!
//! (40) asks R(ξ) U / m − g e₃ = v with v = η̈_d + K_p e + K_v ė, whose exact solution is
//! U = m R(ξ)ᵀ (v + g e₃) (the printed (41) is not; see NOTES.md). The attitude is held at
//! zero by the PD (42) — the inner loop (21) with ξ_d ≡ 0.

use crate::limits::CommandLimits;
use crate::trajectory::Reference;
use crate::{Airframe, Kinematic, Law, LawEntry, LawOutput};
use nalgebra::Vector3;
use protocol::flags;
use vehicle::PdGains;
use vehicle::jet::Jet;
use vehicle::kinematics::rotation;

/// The octorotor 0-level law (40)/(42).
#[derive(Clone, Copy, Debug)]
pub struct Octo0Level {
    /// Mass m, kg.
    pub mass: f64,
    /// Gravity g, m/s².
    pub g: f64,
    /// K_pη, K_vη of (40).
    pub gains: PdGains,
}

/// `controller.outer = "octo_0level"`.
pub const ENTRY: LawEntry = LawEntry {
    name: "octo_0level",
    summary: "octorotor 0-level (40)/(42): level attitude, the whole force in the body frame",
    airframe: Airframe::Octorotor,
    models_drag: false,
    inner: vehicle::AttitudeLaw::ComputedTorque,
    build: |p| {
        Box::new(Octo0Level {
            mass: p.mass,
            g: p.g,
            gains: p.gains,
        })
    },
};

impl Law for Octo0Level {
    fn mass_g(&self) -> (f64, f64) {
        (self.mass, self.g)
    }

    /// Evaluates the law within `limits`. The attitude is held level, so only the thrust
    /// limit acts: ‖U‖ = m‖w‖ (R is a rotation) and w is cut back altitude first
    /// ([`crate::limits`]); inside the limit, bit for bit the exact law.
    fn evaluate_limited(&self, k: &Kinematic, r: &Reference, limits: &CommandLimits) -> LawOutput {
        let PdGains { kp, kv } = self.gains;
        let v = r.pos[2] + kp * (r.pos[0] - k.eta) + kv * (r.pos[1] - k.eta_dot) + r.feedback[0];
        let w = v + Vector3::z() * self.g;
        let limits = limits.thrust_only();
        let cut = limits.allocate(self.mass, self.g, w.map(Jet::constant).into());
        let (w, limit_flags) = cut.map_or((w, 0), |a| (a.value(), a.flags));
        let u = self.mass * rotation(&k.xi).transpose() * w;
        // Rotors push along +body z only; the reduced model (39) has no such limit, so the
        // exact U is kept and the condition flagged.
        let flags = limit_flags
            | if u.z <= 0.0 {
                flags::NEGATIVE_THRUST
            } else {
                0
            };
        LawOutput {
            xi_d: [Jet::constant(0.0); 3],
            thrust: u.z,
            force_body: u,
            flags,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vehicle::reduced::octorotor_accel;

    #[test]
    fn closed_form_satisfies_40_for_random_inputs() {
        let mut r = crate::test_rng(99);
        let gains = PdGains::diagonal([20.0, 15.0, 30.0], [10.0, 5.0, 28.0]);
        let law = Octo0Level {
            mass: 2.335,
            g: 9.81,
            gains,
        };
        for _ in 0..10_000 {
            let k = Kinematic {
                eta: Vector3::new(r(), r(), r()) * 3.0,
                eta_dot: Vector3::new(r(), r(), r()) * 3.0,
                xi: Vector3::new(r() * 3.0, r() * 1.5, r() * 3.0),
                xi_dot: Vector3::zeros(),
            };
            let mut re = Reference::default();
            for p in re.pos.iter_mut().take(3) {
                *p = Vector3::new(r(), r(), r()) * 3.0;
            }
            let out = law.evaluate(&k, &re);
            let e = re.pos[0] - k.eta;
            let e_dot = re.pos[1] - k.eta_dot;
            // (40): η̈_d − f(ξ, U) = −K_p e − K_v ė
            let f = Vector3::from(octorotor_accel(
                2.335,
                9.81,
                k.xi.into(),
                out.force_body.into(),
            ));
            let residual = re.pos[2] - f + gains.kp * e + gains.kv * e_dot;
            assert!(residual.norm() < 1e-12 * (1.0 + f.norm()), "{residual}");
        }
    }

    #[test]
    fn negative_thrust_is_flagged() {
        let law = Octo0Level {
            mass: 2.335,
            g: 9.81,
            gains: PdGains::diagonal([1.0; 3], [1.0; 3]),
        };
        let mut re = Reference::default();
        re.pos[2] = Vector3::new(0.0, 0.0, -12.0); // v_z + g < 0
        let out = law.evaluate(&Kinematic::default(), &re);
        assert!(out.flags & flags::NEGATIVE_THRUST != 0 && out.is_finite());
    }
}
