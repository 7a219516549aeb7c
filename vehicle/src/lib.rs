//! Vehicle models of the paper (*A Novel Family of Exact Nonlinear Cascade Control Design
//! Solutions for a Class of UAV Systems*).
//!
//! Conventions (used everywhere in the workspace):
//! - world frame `R_o`: z up, gravity `-g e₃`; body frame `R_b`: z along the rotors' thrust;
//! - η = (x, y, z) position, ξ = (ψ, θ, φ) = (yaw, pitch, roll) Z-Y-X Euler angles;
//! - R(ξ) (8) maps body to world; its third column b₃(ξ) is the thrust direction;
//! - body angular velocity ω = W_n(ξ) ξ̇ (4), generalised moments τ = W_nᵀ τ_b.
//!
//! | paper | here |
//! |---|---|
//! | (4) W_n, J = W_nᵀ 𝓘 W_n | [`kinematics::euler_rate_matrix`], [`kinematics::inertia_matrix`] |
//! | (8) R | [`kinematics::rotation`] |
//! | (10), C | [`kinematics::coriolis_matrix`], [`reduced::lagrangian_euler_accel`] |
//! | (7)–(9) rotor forces and moments | [`mixer`] |
//! | (12), (28) quadrotor reduced plant | [`reduced::quadrotor_accel`] |
//! | (39) octorotor reduced plant | [`reduced::octorotor_accel`] |

pub mod failsafe;
pub mod gains;
pub mod jet;
pub mod kinematics;
pub mod mixer;
pub mod params;
pub mod reduced;

pub use gains::PdGains;

/// The attitude inner loop a position law is paired with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum AttitudeLaw {
    /// The paper's computed torque on the Euler angles (21) with the input change (11):
    /// ë_ξ = −K_pξ e_ξ − K_vξ ė_ξ exactly.
    #[default]
    ComputedTorque,
    /// The geometric tracking controller on SO(3) of Lee, Leok and McClamroch (2010): the
    /// attitude error e_R = ½ (R_dᵀ R − Rᵀ R_d)^∨ and rate error e_Ω = Ω − Rᵀ R_d Ω_d.
    So3,
    /// The computed torque carried one level down, through first-order rotors: the rotor
    /// speeds are commanded from the desired torque *and its rate*, so that the attitude error
    /// obeys e⃛_ξ = −(K_vξ + λ) ë_ξ − (K_pξ + λ K_vξ) ė_ξ − λ K_pξ e_ξ exactly on a model whose
    /// motors lag by τ̂.
    MotorLevel,
    /// Incremental nonlinear dynamic inversion (Smeur, Chu & de Croon, 2016): the torque the
    /// rotors give now incremented by 𝓘 (ν − Ω̇), Ω̇ from the filtered gyro, ν the angular
    /// acceleration (21) asks for; robust to inertia, centre-of-mass and rotor errors.
    Indi,
}
pub use jet::{Jet, Real};
pub use params::{RotorLayout, RotorParams, VehicleParams};
