//! The geometric tracking controller on SE(3) (T. Lee, M. Leok, N. H. McClamroch, "Geometric
//! tracking control of a quadrotor UAV on SE(3)", CDC 2010): the baseline the paper's laws are
//! compared with. Its position loop is here; its attitude loop on SO(3) is the inner loop's
//! [`vehicle::AttitudeLaw::So3`], which this law's entry selects.
//!
//! In this workspace's frames (z up, e = η_d − η):
//! - the desired force F_d = m (η̈_d + g e₃) + k_x e + k_v ė, written with k_x = m K_p,
//!   k_v = m K_v as F_d = m w, w = v + g e₃, v = η̈_d + K_p e + K_v ė;
//! - the desired thrust axis b₃,d = F_d / ‖F_d‖, and the thrust f = F_d · R e₃ — the force
//!   projected on the body axis flown, not ‖F_d‖ as the paper's (34);
//! - R_d = [b₁,d b₂,d b₃,d] with the heading fixed PX4's way (b₁,d in the vertical plane of
//!   the reference yaw ψ_d), which is R(ψ_d, θ_d, φ_d) of (8) with the θ_d, φ_d of
//!   [`crate::quad_1level::solve_attitude`]; Lee et al. project b₁ differently (b₂,d ⊥ the
//!   heading), which differs only in the yaw of a tilted vehicle;
//! - Ω_d, Ω̇_d from the exact derivatives of R_d, which need ë and e⃛ from the model
//!   (28) with the thrust f flown, as Lee et al. derive them: they travel as ξ̇_d, ξ̈_d and the
//!   inner loop turns them into Ω_d = W_n(ξ_d) ξ̇_d and its derivative.
//!
//! Gains are matched to the paper's law by construction: with k_x = m K_p, k_v = m K_v,
//! k_R = 𝓘 K_pξ, k_Ω = 𝓘 K_vξ both controllers have the same linearisation at hover (the same
//! closed-loop poles of both loops), so a config flies either with the same `[gains]` and
//! they differ in the nonlinear terms only. The command limits (tilt, thrust) cut w back as
//! for the paper's law ([`crate::limits`]).

use crate::quad_1level::{Quad1Level, ThrustRule};
use crate::{Airframe, LawEntry};

/// `controller.outer = "se3"`.
pub const ENTRY: LawEntry = LawEntry {
    name: "se3",
    summary: "geometric SE(3) tracking (Lee, Leok, McClamroch 2010): thrust F_d . R e3, attitude error on SO(3); the baseline",
    airframe: Airframe::Quadrotor,
    models_drag: false,
    inner: vehicle::AttitudeLaw::So3,
    build: |p| {
        Box::new(Quad1Level {
            mass: p.mass,
            g: p.g,
            gains: p.gains,
            drag: 0.0,
            thrust: ThrustRule::Projected,
        })
    },
};
