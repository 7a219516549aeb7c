//! The wire contract between the cascade stages.
//!
//! Every sample is a plain `#[repr(C)]`, `Copy` struct of fixed size (iceoryx2's `ZeroCopySend`
//! with the `iceoryx2` feature, which the runtime turns on: the contract itself links no
//! transport), so the
//! in-process simulator hands them over by value and the real-time pipeline hands the very same
//! bytes over iceoryx2 shared memory. Each type carries an explicit, versioned `type_name`
//! (iceoryx2 checks only name, size and alignment): bump [`PROTOCOL_VERSION`] and the names
//! together when a layout changes, and mismatched builds refuse to connect. Units are SI; angles
//! in radians; vectors are world-frame unless the field name says `body`.
//!
//! Data flow of one cycle:
//! `plant-sim → SensorSample → estimator → StateEstimate → outer-loop → AttitudeSetpoint →
//! inner-loop → ActuatorCommand → plant-sim`. The plant's ground truth ([`PlantSample`]) goes to
//! the logger only (and to the estimator in its ground-truth mode).

#[cfg(feature = "iceoryx2")]
use iceoryx2::prelude::ZeroCopySend;

pub use channel::{Channel, MAX_FANOUT, Qos, service_name};
pub use stages::StageId;

pub mod channel;
pub mod record;
pub mod schema;
pub mod stages;
pub mod topology;
pub mod validate;

/// Version of the wire contract; part of every `type_name`.
pub const PROTOCOL_VERSION: u32 = 6;

/// A sample type of the contract, with its versioned wire name (iceoryx2's `type_name` of the
/// same type, checked equal in the tests).
pub trait WireType: Copy + 'static {
    /// `cascade.<Type>.v<PROTOCOL_VERSION>`.
    const TYPE_NAME: &'static str;
}

/// `WireType` for each sample type, with the name its iceoryx2 `type_name` carries.
macro_rules! wire_types {
    ($($t:ty => $name:literal,)*) => {
        $(impl WireType for $t {
            const TYPE_NAME: &'static str = $name;
        })*
    };
}

wire_types! {
    Header => "cascade.Header.v6",
    PlantSample => "cascade.PlantSample.v6",
    SensorSample => "cascade.SensorSample.v6",
    StateEstimate => "cascade.StateEstimate.v6",
    AttitudeSetpoint => "cascade.AttitudeSetpoint.v6",
    ActuatorCommand => "cascade.ActuatorCommand.v6",
    ReferenceCommand => "cascade.ReferenceCommand.v6",
    Heartbeat => "cascade.Heartbeat.v6",
    EnvelopeStatus => "cascade.EnvelopeStatus.v6",
}

/// Largest number of rotors carried by a sample.
pub const MAX_ROTORS: usize = 8;

/// Header carried by every sample.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("cascade.Header.v6")
)]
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
    /// When the producer should have started this cycle, CLOCK_MONOTONIC ns: the tick deadline
    /// for the plant, the input's publication for an event-driven stage (0 offline).
    pub scheduled_time_ns: u64,
    /// When the producer actually started this cycle (woke, or took its input), CLOCK_MONOTONIC
    /// ns; `wake − scheduled` is its wake-up latency, `publish − wake` its compute time.
    pub wake_time_ns: u64,
    /// Producer, a [`StageId`] wire value.
    pub stage: u32,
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
    /// The estimator has had no position fix for longer than its `fix_timeout_s`: the
    /// estimate is dead reckoning on the IMU and its covariance grows.
    pub const DEAD_RECKONING: u32 = 1 << 4;
    /// An IMU axis read at its range limit this tick (sensor) or the estimator propagated
    /// through such a reading (estimate).
    pub const SENSOR_SATURATED: u32 = 1 << 5;
    /// The actuator side flies its failsafe (no fresh, valid command): set on the plant's
    /// samples while it lasts; set by the inner loop on a command to ask for it.
    pub const FAILSAFE: u32 = 1 << 6;
    /// An input was stale (older than its deadline) and the output is a hold, not the law.
    pub const STALE_INPUT: u32 = 1 << 7;
    /// Not a cycle but an intermediate evaluation of the continuous-time closed loop (lock-step
    /// flights of `controller.continuous` configs): stages answer with `Stage::evaluate`,
    /// which changes no state, and the logger ignores it.
    pub const EVALUATION: u32 = 1 << 8;
    /// The law's demand exceeded the configured tilt limit: its specific force was cut back
    /// altitude first (the horizontal part shortened), so the position error no longer obeys
    /// (20).
    pub const TILT_SATURATED: u32 = 1 << 9;
    /// The law's thrust exceeded the configured limit: the vertical part served first, the
    /// horizontal part gets what is left.
    pub const THRUST_SATURATED: u32 = 1 << 10;
    /// The outer loop took a reference from outside this cycle and flies its transfer from
    /// here on (at most one reference a cycle).
    pub const REFERENCE_TAKEN: u32 = 1 << 11;
    /// The outer loop refused a reference from outside this cycle: no transfer from the
    /// reference flown to it keeps inside the envelope and its speed limit (or it failed the
    /// outer loop's own re-check of the envelope); the reference flown is unchanged.
    pub const REFERENCE_REFUSED: u32 = 1 << 12;
    /// The inner loop's guard saw the attitude error or the rotors' saturation run away and
    /// switched to its conservative fallback law, which flies every command from then on.
    pub const GUARD_ENGAGED: u32 = 1 << 13;
}

/// The plant's true state at a tick: ground truth, for the logger (and the estimator's
/// ground-truth mode), never what a controller should fly on.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("cascade.PlantSample.v6")
)]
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

/// Bits of [`SensorSample::valid`]: which measurements a sensor sample carries.
pub mod sensor {
    /// `fix_position` holds a position fix measured at `fix_cycle`.
    pub const POSITION: u32 = 1 << 0;
    /// `fix_quaternion` holds an attitude fix measured at `fix_cycle`.
    pub const ATTITUDE: u32 = 1 << 1;
    /// `mag` holds a magnetometer reading of this tick.
    pub const MAG: u32 = 1 << 2;
    /// A gyroscope axis read at its range limit.
    pub const GYRO_SATURATED: u32 = 1 << 3;
    /// An accelerometer axis read at its range limit.
    pub const ACCEL_SATURATED: u32 = 1 << 4;
}

/// What the vehicle's sensors deliver at a tick: the IMU every tick, a position (and attitude)
/// fix when one arrives — measured earlier, at `fix_cycle`, and delivered after its latency —
/// and the magnetometer at its rate. This is the estimator's input.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("cascade.SensorSample.v6")
)]
pub struct SensorSample {
    /// Header.
    pub header: Header,
    /// Gyroscope: body angular rate ω_m, the mean over the last `imu_dt`, rad/s.
    pub gyro: [f64; 3],
    /// Accelerometer: specific force f_m = Rᵀ(η̈ + g e₃) in body axes, the mean over the last
    /// `imu_dt`, m/s².
    pub accel: [f64; 3],
    /// Interval the IMU values are the mean of, s (0 at the first tick: instantaneous values).
    pub imu_dt: f64,
    /// Position fix η_m, m ([`sensor::POSITION`]).
    pub fix_position: [f64; 3],
    /// Attitude fix, quaternion body→world (w, x, y, z) ([`sensor::ATTITUDE`]).
    pub fix_quaternion: [f64; 4],
    /// Cycle at which the fix was measured (≤ `header.cycle`; the difference is its latency).
    pub fix_cycle: u64,
    /// Flight time at which the fix was measured, s.
    pub fix_t: f64,
    /// Magnetometer: the earth field in body axes, units of the field's magnitude
    /// ([`sensor::MAG`]).
    pub mag: [f64; 3],
    /// [`sensor`] bits.
    pub valid: u32,
    /// Padding, zero.
    pub reserved: u32,
}

impl SensorSample {
    /// True when every bit of `bits` ([`sensor`]) is set in `valid`.
    pub fn has(&self, bits: u32) -> bool {
        self.valid & bits == bits
    }
}

/// Error-state dimension of the estimator's covariance: δη, δη̇, δθ (body), δb_g, δb_a.
pub const ERROR_STATES: usize = 15;

/// The estimator's output: what the controllers fly on.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("cascade.StateEstimate.v6")
)]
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
    /// Attitude quaternion body→world (w, x, y, z).
    pub quaternion: [f64; 4],
    /// Estimated gyroscope bias b_g, rad/s (zero in ground-truth mode).
    pub gyro_bias: [f64; 3],
    /// Estimated accelerometer bias b_a, m/s² (zero in ground-truth mode).
    pub accel_bias: [f64; 3],
    /// Diagonal of the error-state covariance P: δη (m²), δη̇ (m²/s²), δθ about the body axes
    /// (rad²), δb_g, δb_a (zero in ground-truth mode).
    pub variance: [f64; ERROR_STATES],
}

/// The outer loop's output: the attitude the inner loop must track and the translational input.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("cascade.AttitudeSetpoint.v6")
)]
pub struct AttitudeSetpoint {
    /// Header.
    pub header: Header,
    /// ξ_d, rad.
    pub xi_d: [f64; 3],
    /// ξ̇_d, rad/s.
    pub xi_d_dot: [f64; 3],
    /// ξ̈_d, rad/s².
    pub xi_d_ddot: [f64; 3],
    /// ξ⃛_d, rad/s³ (the motor-level law commands the torque's rate from it).
    pub xi_d_dddot: [f64; 3],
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
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("cascade.ActuatorCommand.v6")
)]
pub struct ActuatorCommand {
    /// Header.
    pub header: Header,
    /// τ̃, the new input of (11): ξ̈ = τ̃, rad/s² ((21) for the computed torque; for the SO(3)
    /// law the ξ̈ its torque gives on (10)).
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

/// A new reference for the outer loop from outside the vehicle (a ground station over the
/// Zenoh bridge): fly from where the reference is now to `position` and hold there, at most at
/// `speed_m_s`, facing `yaw`. The bridge checks it against the flight envelope
/// (`[telemetry.zenoh.envelope]`) before it reaches the outer loop, which checks it again.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("cascade.ReferenceCommand.v6")
)]
pub struct ReferenceCommand {
    /// Header (`sequence` counts the sender's references; `t` is ignored: the outer loop
    /// starts the transfer at the cycle it takes the reference in).
    pub header: Header,
    /// Where to go, world frame, m.
    pub position: [f64; 3],
    /// ψ_d to hold, rad.
    pub yaw: f64,
    /// Largest speed along the transfer, m/s (0: the envelope's).
    pub speed_m_s: f64,
}

/// Where the vehicle is against its flight envelope (a box and a speed limit), from one
/// estimate: what the envelope monitor, the template's second example stage, publishes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("cascade.EnvelopeStatus.v6")
)]
pub struct EnvelopeStatus {
    /// Header (the estimate's cycle and time).
    pub header: Header,
    /// Signed distance from η to the box's nearest wall, m: positive inside, negative outside
    /// (minus the distance to the box).
    pub distance_m: f64,
    /// ‖η̇‖, m/s.
    pub speed_m_s: f64,
    /// The speed limit less ‖η̇‖, m/s (negative: too fast).
    pub speed_margin_m_s: f64,
    /// Cycles so far outside the box or above the speed limit.
    pub breach_cycles: u64,
}

impl Header {
    /// True when every bit of `f` is set.
    pub fn has(&self, f: u32) -> bool {
        self.flags & f == f
    }
}

/// Lifecycle state in a [`Heartbeat`].
pub mod lifecycle {
    /// Services open, waiting for the first input.
    pub const READY: u32 = 1;
    /// Cycling.
    pub const RUNNING: u32 = 2;
    /// Finished normally; the counters are final.
    pub const DONE: u32 = 3;
    /// Stopped on an error.
    pub const FAILED: u32 = 4;
}

/// Liveness and statistics of a stage process, published at start, periodically and at exit.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("cascade.Heartbeat.v6")
)]
pub struct Heartbeat {
    /// Header (`stage` says who).
    pub header: Header,
    /// [`lifecycle`] state.
    pub state: u32,
    /// [`PROTOCOL_VERSION`] of the sender.
    pub protocol_version: u32,
    /// OS process id.
    pub pid: u32,
    /// Padding, zero.
    pub reserved: u32,
    /// Cycles processed.
    pub cycles: u64,
    /// Cycles whose work ended after the deadline (the next tick).
    pub overruns: u64,
    /// Input samples lost (sequence gaps).
    pub dropped: u64,
    /// Longest step, ns.
    pub max_step_ns: u64,
    /// CPU time the process has used since its first heartbeat (user + system,
    /// `CLOCK_PROCESS_CPUTIME_ID`; start-up is not counted), ns.
    pub cpu_ns: u64,
    /// Input samples rejected, by [`validate::Reject`] reason.
    pub rejected: [u64; validate::REJECT_REASONS],
}

/// Sample types whose every bit pattern is a valid value: they can be viewed as bytes and
/// rebuilt from any bytes (recordings, fault injection).
///
/// # Safety
/// Implement only for `#[repr(C)]` types without padding made of `u64`, `u32` and `f64` fields
/// (and arrays and such structs of them).
pub unsafe trait Plain: Copy {
    /// The bytes of `self`.
    fn as_bytes(&self) -> &[u8] {
        // SAFETY: Plain: no padding, so every byte is initialised; the slice covers `*self`.
        unsafe { std::slice::from_raw_parts(self as *const Self as *const u8, size_of::<Self>()) }
    }

    /// The bytes of `self`, writable: any bytes written leave a valid value.
    fn as_bytes_mut(&mut self) -> &mut [u8] {
        // SAFETY: Plain: every bit pattern is valid; the slice covers exactly `*self`.
        unsafe { std::slice::from_raw_parts_mut(self as *mut Self as *mut u8, size_of::<Self>()) }
    }

    /// A value from the first `size_of::<Self>()` bytes of `b` (panics if shorter).
    fn from_bytes(b: &[u8]) -> Self {
        assert!(b.len() >= size_of::<Self>(), "too few bytes");
        // SAFETY: enough bytes, every bit pattern valid; read_unaligned needs no alignment.
        unsafe { std::ptr::read_unaligned(b.as_ptr() as *const Self) }
    }
}

// SAFETY: #[repr(C)] structs of u64/u32/f64 fields and arrays, sizes multiples of 8 (the
// schema test checks the fields cover each struct back to back: no padding).
unsafe impl Plain for Header {}
// SAFETY: as above.
unsafe impl Plain for PlantSample {}
// SAFETY: as above.
unsafe impl Plain for SensorSample {}
// SAFETY: as above.
unsafe impl Plain for StateEstimate {}
// SAFETY: as above.
unsafe impl Plain for AttitudeSetpoint {}
// SAFETY: as above.
unsafe impl Plain for ActuatorCommand {}
// SAFETY: as above.
unsafe impl Plain for Heartbeat {}
// SAFETY: as above.
unsafe impl Plain for ReferenceCommand {}
// SAFETY: as above.
unsafe impl Plain for EnvelopeStatus {}

/// Access to the header of any sample type.
pub trait Sample: Copy {
    /// The header.
    fn header(&self) -> &Header;
    /// The header, mutable (stamping publish times).
    fn header_mut(&mut self) -> &mut Header;
}

macro_rules! impl_sample {
    ($($t:ty),*) => {$(
        impl Sample for $t {
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        }
    )*};
}
impl_sample!(
    PlantSample,
    SensorSample,
    StateEstimate,
    AttitudeSetpoint,
    ActuatorCommand,
    Heartbeat,
    ReferenceCommand,
    EnvelopeStatus
);

/// A stage of the cascade: a pure step from its input to its output, with a lifecycle. The
/// same object runs in the offline simulator (called in order, samples by value) and in a
/// pipeline process (samples over shared memory).
pub trait Stage {
    /// What one cycle consumes.
    type Input;
    /// What one cycle produces.
    type Output: Sample;
    /// Called once before the first cycle.
    fn start(&mut self) {}
    /// One cycle.
    fn step(&mut self, input: &Self::Input) -> Self::Output;
    /// The output for `input` without advancing the stage (continuous-time evaluation).
    fn evaluate(&self, input: &Self::Input) -> Self::Output;
    /// Called once after the last cycle.
    fn stop(&mut self) {}
}

/// The inner loop's two inputs of one cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StateAndSetpoint {
    /// State estimate of the cycle.
    pub state: StateEstimate,
    /// Setpoint of the cycle.
    pub setpoint: AttitudeSetpoint,
}
