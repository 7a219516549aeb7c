//! Gain design by linear matrix inequalities: Theorem 1 (23)–(24) of the paper and the
//! performance specifications of its Remark 2.
//!
//! Each loop of the cascade has the error system (25): d/dt [e; ė] = (A + B K) [e; ė] with
//! A = [[0, I], [0, 0]], B = [0; I] and K = [−K_p, −K_v]. With X = P⁻¹ and M = K X, Theorem 1's
//! condition is X > 0, A X + B M + (*) < 0, and the gains follow from (24): K = M X⁻¹.
//!
//! - [`check`]: independent checks that need no solver — closed-loop poles, eigenvalues of
//!   each LMI at a given X, the H∞ norm by a frequency sweep, the input bound of an ellipsoid.
//! - [`design`] (feature `solver`): certification of given gains and synthesis from a [`Spec`]
//!   with the clarabel conic solver; every solution is re-checked with [`check`].
//!
//! "Input" u here is the loop's own input in (25): the acceleration correction
//! u = −K_p e − K_v ė (m/s² for position, rad/s² for attitude).

pub mod check;
#[cfg(feature = "solver")]
pub mod design;
#[cfg(feature = "solver")]
mod lmi;
pub mod robust;
pub mod spec;

pub use spec::{Spec, Structure};

/// An error of certification or synthesis.
#[derive(Debug, thiserror::Error)]
pub enum GainsError {
    /// The specification is malformed or self-contradictory before any solve.
    #[error("synthesize.{field} = {value}: {reason}")]
    BadSpec {
        /// Field of the spec.
        field: &'static str,
        /// Its value.
        value: String,
        /// What is wrong.
        reason: String,
    },
    /// The LMIs have no solution.
    #[error("{0}")]
    Infeasible(String),
    /// The solver returned a solution that fails the independent check.
    #[error("the solver's answer ({status}) fails the independent check: {failures}")]
    CheckFailed {
        /// Solver status.
        status: String,
        /// What failed.
        failures: String,
    },
    /// This build has no solver.
    #[error(
        "this build has no LMI solver: rebuild with the `lmi` feature (needs libopenblas-dev, see scripts/setup)"
    )]
    NoSolver,
}
