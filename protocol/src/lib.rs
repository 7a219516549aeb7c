//! The wire contract between the cascade stages.
//!
//! Every sample is a plain `#[repr(C)]`, `Copy` struct of fixed size, so the in-process
//! simulator hands them over by value and the real-time pipeline will hand the very same bytes
//! over shared memory (the iceoryx2 `ZeroCopySend` derive and service builders are added here
//! by the pipeline issue). Units are SI; angles in radians; vectors are world-frame unless the
//! field name says `body`.
//!
//! Data flow of one cycle:
//! `plant-sim → PlantSample → estimator → StateEstimate → outer-loop → AttitudeSetpoint →
//! inner-loop → ActuatorCommand → plant-sim`.

/// Largest number of rotors carried by a sample.
pub const MAX_ROTORS: usize = 8;

/// Which stage produced a sample.
#[repr(u32)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum StageId {
    /// Not set.
    #[default]
    Unknown = 0,
    /// Plant simulator (or the hardware driver in its place).
    Plant = 1,
    /// State estimator.
    Estimator = 2,
    /// Position outer loop.
    OuterLoop = 3,
    /// Attitude inner loop.
    InnerLoop = 4,
}

/// Header carried by every sample.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Header {
    /// Per-publisher sequence number, starting at 0, +1 per sample.
    pub sequence: u64,
    /// Control cycle this sample belongs to.
    pub cycle: u64,
    /// Flight time of the cycle, s (cycle × period in fixed-rate runs).
    pub t: f64,
    /// CLOCK_MONOTONIC at publication, ns (0 in the offline simulator).
    pub publish_time_ns: u64,
    /// CLOCK_MONOTONIC of the plant sample this one derives from, ns.
    pub source_time_ns: u64,
    /// Producer.
    pub stage: StageId,
    /// Status bits, see [`flags`].
    pub flags: u32,
}

/// Status bits of [`Header::flags`].
pub mod flags {
    /// The outer loop hit a singular command (‖v + g e₃‖ → 0, cos θ cos φ → 0): the setpoint is
    /// a defined fallback, not the exact law.
    pub const SINGULAR: u32 = 1 << 0;
    /// The exact law asks for negative thrust along body z, which rotors cannot produce.
    pub const NEGATIVE_THRUST: u32 = 1 << 1;
    /// An input was NaN or infinite; the output is a defined fallback.
    pub const INVALID_INPUT: u32 = 1 << 2;
    /// A rotor speed command was clamped to its limits.
    pub const ROTOR_SATURATED: u32 = 1 << 3;
}

/// What the plant publishes each tick: its true state (ground truth until sensors arrive).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlantSample {
    /// Header.
    pub header: Header,
    /// η = (x, y, z), m.
    pub position: [f64; 3],
    /// η̇, m/s.
    pub velocity: [f64; 3],
    /// ξ = (ψ, θ, φ), rad, unwrapped (continuous in time).
    pub euler: [f64; 3],
    /// ξ̇, rad/s.
    pub euler_rates: [f64; 3],
    /// Attitude quaternion body→world (w, x, y, z).
    pub quaternion: [f64; 4],
    /// Body angular velocity ω = W_n ξ̇, rad/s.
    pub body_rates: [f64; 3],
    /// Actual rotor speeds, rad/s (zero on the reduced plant).
    pub rotor_speeds: [f64; MAX_ROTORS],
}

/// The estimator's output: what the controllers fly on.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StateEstimate {
    /// Header.
    pub header: Header,
    /// η, m.
    pub position: [f64; 3],
    /// η̇, m/s.
    pub velocity: [f64; 3],
    /// ξ = (ψ, θ, φ), rad, unwrapped.
    pub euler: [f64; 3],
    /// ξ̇, rad/s.
    pub euler_rates: [f64; 3],
}

/// The outer loop's output: the attitude the inner loop must track and the translational input.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AttitudeSetpoint {
    /// Header.
    pub header: Header,
    /// ξ_d, rad.
    pub xi_d: [f64; 3],
    /// ξ̇_d, rad/s.
    pub xi_d_dot: [f64; 3],
    /// ξ̈_d, rad/s².
    pub xi_d_ddot: [f64; 3],
    /// Collective thrust u along body z, N (quadrotor (34); octorotor: u_z).
    pub thrust: f64,
    /// Body force U = (u_x, u_y, u_z), N ((39); (0, 0, u) for the quadrotor).
    pub force_body: [f64; 3],
    /// Reference η_d, m (for logs and monitors).
    pub position_d: [f64; 3],
    /// Position error e_η = η_d − η, m.
    pub position_error: [f64; 3],
}

/// The inner loop's output: what the actuators must do.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ActuatorCommand {
    /// Header.
    pub header: Header,
    /// τ̃ of (21), the new input of (11): ξ̈ = τ̃, rad/s².
    pub tau_tilde: [f64; 3],
    /// Generalised moments τ = C ξ̇ + J τ̃ (11), N·m.
    pub tau: [f64; 3],
    /// Body torque τ_b = W_n⁻ᵀ τ about body (x, y, z), N·m.
    pub torque_body: [f64; 3],
    /// Body force U, N (copied from the setpoint).
    pub force_body: [f64; 3],
    /// Rotor speed commands from the mixer, rad/s (zero without a mixer).
    pub rotor_speeds: [f64; MAX_ROTORS],
}

impl Header {
    /// True when every bit of `f` is set.
    pub fn has(&self, f: u32) -> bool {
        self.flags & f == f
    }
}
