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
pub use jet::{Jet, Real};
pub use params::{RotorLayout, RotorParams, VehicleParams};
