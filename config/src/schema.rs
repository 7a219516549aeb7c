//! The TOML schema. Units are in the field names; angles in radians unless `_deg`.

use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

/// A whole flight.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlightConfig {
    /// The vehicle.
    pub vehicle: VehicleConfig,
    /// The plant model and initial state.
    pub plant: PlantConfig,
    /// Controller structure and rate.
    pub controller: ControllerConfig,
    /// Gains of both loops.
    pub gains: GainsConfig,
    /// Reference trajectory.
    pub trajectory: TrajectoryConfig,
    /// Flight length.
    pub simulation: SimulationConfig,
    /// Evaluation window of the summary.
    #[serde(default)]
    pub summary: SummaryConfig,
    /// Processes of the real-time pipeline (`cascade fly`).
    #[serde(default)]
    pub stages: StagesConfig,
    /// Transport, placement and waiting of the real-time pipeline.
    #[serde(default)]
    pub pipeline: PipelineConfig,
    /// The simulated vehicle's sensors (`plant_sim::sensors` documents each parameter).
    #[serde(default)]
    pub sensors: plant_sim::SensorParams,
    /// What the controllers fly on.
    #[serde(default)]
    pub estimator: EstimatorConfig,
    /// Watchdogs and failsafes of the real-time pipeline.
    #[serde(default)]
    pub failsafe: FailsafeConfig,
    /// Plausibility bounds every stage checks its input samples against.
    #[serde(default)]
    pub validation: ValidationConfig,
    /// Telemetry beyond the vehicle: the Zenoh bridge.
    #[serde(default)]
    pub telemetry: TelemetryConfig,
}

/// `[telemetry]`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TelemetryConfig {
    /// `[telemetry.zenoh]`: the bridge stage runs when this is present.
    #[serde(default)]
    pub zenoh: Option<ZenohBridgeConfig>,
}

/// Mutual TLS of a Zenoh session: PEM files, relative to the working directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsConfig {
    /// The certificate authority both ends' certificates are signed by.
    pub root_ca: String,
    /// This end's certificate.
    pub cert: String,
    /// This end's private key.
    pub key: String,
}

/// `[telemetry.zenoh]`: the bridge publishes `cascade/<vehicle>/<channel>` and takes
/// references at `cascade/<vehicle>/reference`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohBridgeConfig {
    /// The vehicle's name (1–64 of A–Z a–z 0–9 _ -): its keys' prefix.
    pub vehicle: String,
    /// Channels published: truth, sensors, state, setpoint, command.
    #[serde(default = "default_bridge_channels")]
    pub channels: Vec<String>,
    /// Publish every n-th sample of each channel (10: 100 Hz of a 1 kHz loop).
    #[serde(default = "default_decimation")]
    pub decimation: u64,
    /// How often the status document goes out, s.
    #[serde(default = "default_status_period")]
    pub status_period_s: f64,
    /// Endpoints the bridge accepts ground stations on: `tcp/` on loopback only, or `tls/`.
    #[serde(default = "default_bridge_listen")]
    pub listen: Vec<String>,
    /// Endpoints it connects to (a ground station or a router), retried until they answer.
    #[serde(default)]
    pub connect: Vec<String>,
    /// Mutual TLS; required by every `tls/` endpoint.
    #[serde(default)]
    pub tls: Option<TlsConfig>,
    /// Where a reference from the network may send the vehicle.
    #[serde(default)]
    pub envelope: EnvelopeConfig,
}

fn default_bridge_channels() -> Vec<String> {
    vec!["state".into(), "setpoint".into()]
}
fn default_decimation() -> u64 {
    10
}
fn default_status_period() -> f64 {
    0.2
}
fn default_bridge_listen() -> Vec<String> {
    vec!["tcp/127.0.0.1:7447".into()]
}

/// `[telemetry.zenoh.envelope]`: the box and speed a reference must keep to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvelopeConfig {
    /// Lower corner, world frame (z up), m.
    pub min_m: [f64; 3],
    /// Upper corner, m.
    pub max_m: [f64; 3],
    /// Largest transfer speed, m/s.
    pub max_speed_m_s: f64,
}

impl Default for EnvelopeConfig {
    fn default() -> Self {
        Self {
            min_m: [-20.0, -20.0, 0.5],
            max_m: [20.0, 20.0, 10.0],
            max_speed_m_s: 2.0,
        }
    }
}

/// `[pipeline.zenoh]`: the flight's Zenoh router (the supervisor) for `transport = "zenoh"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineZenohConfig {
    /// Where the router listens: `tcp/` on loopback only, or `tls/`.
    #[serde(default = "default_router_listen")]
    pub listen: Vec<String>,
    /// Where the stages connect (default: `listen`); a stage in another network namespace
    /// or on another host needs an address it can reach.
    #[serde(default)]
    pub connect: Vec<String>,
    /// Mutual TLS; required by every `tls/` endpoint.
    #[serde(default)]
    pub tls: Option<TlsConfig>,
}

fn default_router_listen() -> Vec<String> {
    vec!["tcp/127.0.0.1:7450".into()]
}

impl Default for PipelineZenohConfig {
    fn default() -> Self {
        Self {
            listen: default_router_listen(),
            connect: Vec::new(),
            tls: None,
        }
    }
}

/// `[validation]`: bounds of the input check of every stage (`protocol::validate`). A sample
/// outside them is corrupt and rejected (counted by reason); they are far beyond any flight,
/// so they never refuse a vehicle that flies.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ValidationConfig {
    /// Position component bound, m.
    pub max_position_m: f64,
    /// Velocity component bound, m/s.
    pub max_speed_m_s: f64,
    /// Euler angle component bound (unwrapped), rad.
    pub max_angle_rad: f64,
    /// Angular rate component bound, rad/s.
    pub max_rate_rad_s: f64,
    /// Linear (m/s²) and angular (rad/s²) acceleration component bound.
    pub max_accel: f64,
    /// Force (N) and torque (N·m) component bound.
    pub max_force_n: f64,
    /// Largest deviation of a quaternion's norm from 1.
    pub quaternion_norm_tolerance: f64,
    /// How far a sample's publish time may be ahead of the receiver's CLOCK_MONOTONIC, s.
    pub max_clock_skew_s: f64,
}

impl Default for ValidationConfig {
    fn default() -> Self {
        let l = protocol::validate::Limits::default();
        Self {
            max_position_m: l.max_position_m,
            max_speed_m_s: l.max_speed_m_s,
            max_angle_rad: l.max_angle_rad,
            max_rate_rad_s: l.max_rate_rad_s,
            max_accel: l.max_accel,
            max_force_n: l.max_force_n,
            quaternion_norm_tolerance: l.quaternion_norm_tolerance,
            max_clock_skew_s: l.max_future_ns as f64 * 1e-9,
        }
    }
}

/// What the actuator side flies when it has no fresh, valid command.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailsafeAction {
    /// Level attitude at the current heading with hover thrust for `hold_s`, then a descent
    /// at `descent_rate_m_s`.
    #[default]
    HoldThenDescend,
    /// Rotors to their minimum speed (no thrust) at once.
    MotorsOff,
}

/// What the supervisor does when a stage crashes or hangs during a real-time flight.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StageFailurePolicy {
    /// Keep the plant (the vehicle) and the logger running: the plant's watchdog flies the
    /// failsafe to the end of the flight; a hung stage is killed.
    #[default]
    FlyFailsafe,
    /// Start the failed stage again (at most `failsafe.max_restarts` times a flight); it
    /// re-opens its services after iceoryx2 cleaned the dead node's, and the others keep
    /// running. Until it is back, the watchdogs fly the vehicle.
    Restart,
    /// Stop the whole flight at once.
    Stop,
}

impl StageFailurePolicy {
    /// The config value.
    pub fn name(self) -> &'static str {
        match self {
            StageFailurePolicy::FlyFailsafe => "fly_failsafe",
            StageFailurePolicy::Restart => "restart",
            StageFailurePolicy::Stop => "stop",
        }
    }
}

/// `[failsafe]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FailsafeConfig {
    /// The plant applies no command older than this, s.
    #[serde(default = "default_command_timeout")]
    pub command_timeout_s: f64,
    /// What it flies instead.
    #[serde(default)]
    pub action: FailsafeAction,
    /// `hold_then_descend`: level hold before the descent, s.
    #[serde(default = "default_hold")]
    pub hold_s: f64,
    /// `hold_then_descend`: descent rate, m/s.
    #[serde(default = "default_descent")]
    pub descent_rate_m_s: f64,
    /// Gain of the vertical-velocity loop of the hold, 1/s.
    #[serde(default = "default_kv_z")]
    pub vertical_gain: f64,
    /// The supervisor's policy when a stage fails.
    #[serde(default)]
    pub on_stage_failure: StageFailurePolicy,
    /// Release the failsafe after this long of fresh, valid, unflagged commands, s (absent:
    /// latched to the end of the flight). With `restart`, a restarted stage takes the vehicle
    /// back.
    #[serde(default)]
    pub release_after_s: Option<f64>,
    /// The supervisor takes a running stage as hung after this long without a heartbeat (they
    /// beat every 0.2 s), s.
    #[serde(default = "default_heartbeat_timeout")]
    pub heartbeat_timeout_s: f64,
    /// `restart`: restarts allowed per flight (all stages together).
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
    /// The inner loop holds level at hover thrust after this long without a valid setpoint, s.
    #[serde(default = "default_input_timeout")]
    pub setpoint_timeout_s: f64,
    /// The inner loop asks the actuator side for its failsafe after this long without a valid,
    /// fresh state estimate, s.
    #[serde(default = "default_input_timeout")]
    pub estimate_timeout_s: f64,
}

fn default_heartbeat_timeout() -> f64 {
    3.0
}
fn default_max_restarts() -> u32 {
    3
}
fn default_input_timeout() -> f64 {
    0.02
}

fn default_command_timeout() -> f64 {
    0.05
}
fn default_hold() -> f64 {
    2.0
}
fn default_descent() -> f64 {
    0.5
}
fn default_kv_z() -> f64 {
    2.0
}

impl Default for FailsafeConfig {
    fn default() -> Self {
        Self {
            command_timeout_s: default_command_timeout(),
            action: FailsafeAction::default(),
            hold_s: default_hold(),
            descent_rate_m_s: default_descent(),
            vertical_gain: default_kv_z(),
            on_stage_failure: StageFailurePolicy::default(),
            release_after_s: None,
            heartbeat_timeout_s: default_heartbeat_timeout(),
            max_restarts: default_max_restarts(),
            setpoint_timeout_s: default_input_timeout(),
            estimate_timeout_s: default_input_timeout(),
        }
    }
}

/// Which estimator runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EstimatorKind {
    /// The plant's true state (the paper's assumption; tests and reproductions).
    #[default]
    Truth,
    /// The error-state Kalman filter on the sensor samples.
    Eskf,
}

/// `[estimator]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorConfig {
    /// Which estimator (default `truth` when the section is absent).
    #[serde(default)]
    pub kind: EstimatorKind,
    /// The estimate is flagged dead reckoning after this long without a position fix, s.
    #[serde(default = "default_fix_timeout")]
    pub fix_timeout_s: f64,
    /// Oldest fix the filter still applies (its history), s after measurement.
    #[serde(default = "default_max_fix_latency")]
    pub max_fix_latency_s: f64,
    /// Innovation gate: a measurement whose squared Mahalanobis distance exceeds this (χ², 3
    /// degrees of freedom) is rejected.
    #[serde(default = "default_gate")]
    pub innovation_gate: f64,
    /// The IMU is taken as stuck (the estimate flagged stale) when gyro and accelerometer
    /// repeat the very same values for this long, s; a noisy sensor never does (0: off; off
    /// as well when the configured IMU noise is zero).
    #[serde(default = "default_stuck_imu")]
    pub stuck_imu_s: f64,
    /// Without a position fix for this long the estimate is flagged stale (the inner loop
    /// then asks for the failsafe): dead reckoning on the IMU is not flown forever, s (0:
    /// never). A fix source that repeats its values bit for bit counts as none.
    #[serde(default = "default_max_dead_reckoning")]
    pub max_dead_reckoning_s: f64,
    /// Initial standard deviations; the filter starts at `plant.initial`.
    #[serde(default)]
    pub initial_sigma: InitialSigmaConfig,
    /// Noise the filter assumes; each value absent is taken from `[sensors]` (a matched
    /// filter).
    #[serde(default)]
    pub noise: EstimatorNoiseConfig,
}

fn default_fix_timeout() -> f64 {
    0.25
}
fn default_max_fix_latency() -> f64 {
    0.1
}
fn default_gate() -> f64 {
    100.0
}
fn default_stuck_imu() -> f64 {
    0.02
}
fn default_max_dead_reckoning() -> f64 {
    2.0
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            kind: EstimatorKind::default(),
            fix_timeout_s: default_fix_timeout(),
            max_fix_latency_s: default_max_fix_latency(),
            innovation_gate: default_gate(),
            stuck_imu_s: default_stuck_imu(),
            max_dead_reckoning_s: default_max_dead_reckoning(),
            initial_sigma: InitialSigmaConfig::default(),
            noise: EstimatorNoiseConfig::default(),
        }
    }
}

/// `[estimator.initial_sigma]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialSigmaConfig {
    /// Position, m.
    #[serde(default = "default_sigma_p")]
    pub position_m: f64,
    /// Velocity, m/s.
    #[serde(default = "default_sigma_v")]
    pub velocity_m_s: f64,
    /// Attitude, rad.
    #[serde(default = "default_sigma_att")]
    pub attitude_rad: f64,
    /// Gyroscope bias, rad/s (absent: `sensors.gyro.initial_bias_sigma`).
    #[serde(default)]
    pub gyro_bias_rad_s: Option<f64>,
    /// Accelerometer bias, m/s² (absent: `sensors.accel.initial_bias_sigma`).
    #[serde(default)]
    pub accel_bias_m_s2: Option<f64>,
}

fn default_sigma_p() -> f64 {
    0.05
}
fn default_sigma_v() -> f64 {
    0.05
}
fn default_sigma_att() -> f64 {
    0.02
}

impl Default for InitialSigmaConfig {
    fn default() -> Self {
        Self {
            position_m: default_sigma_p(),
            velocity_m_s: default_sigma_v(),
            attitude_rad: default_sigma_att(),
            gyro_bias_rad_s: None,
            accel_bias_m_s2: None,
        }
    }
}

/// `[estimator.noise]`: the filter's tuning, in the units of `[sensors]`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorNoiseConfig {
    /// Gyroscope white-noise density, rad/s/√Hz.
    #[serde(default)]
    pub gyro_noise_density: Option<f64>,
    /// Accelerometer white-noise density, m/s²/√Hz.
    #[serde(default)]
    pub accel_noise_density: Option<f64>,
    /// Gyroscope bias random walk, rad/s/√s.
    #[serde(default)]
    pub gyro_bias_random_walk: Option<f64>,
    /// Accelerometer bias random walk, m/s²/√s.
    #[serde(default)]
    pub accel_bias_random_walk: Option<f64>,
    /// Position fix σ, m.
    #[serde(default)]
    pub position_sigma_m: Option<f64>,
    /// Attitude fix σ, rad.
    #[serde(default)]
    pub attitude_sigma_rad: Option<f64>,
    /// Magnetometer σ, field units.
    #[serde(default)]
    pub mag_sigma: Option<f64>,
}

/// Data transport of the pipeline's four channels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TransportChoice {
    /// iceoryx2 zero-copy shared memory.
    #[default]
    Iceoryx2,
    /// Unix-domain datagram sockets (for comparison).
    Uds,
    /// UDP on loopback (for comparison).
    Udp,
    /// Zenoh, through the flight's router (`[pipeline.zenoh]`): a stage may run on another
    /// host.
    Zenoh,
}

/// How iceoryx2 wakes a stage whose input has arrived.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WakeChoice {
    /// A futex doorbell per channel next to the iceoryx2 service.
    #[default]
    Doorbell,
    /// iceoryx2's event service (a Unix datagram per notification).
    Event,
}

/// Where the stage processes run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Placement {
    /// Plant, estimator, outer and inner loop pinned to the last core, with SCHED_FIFO
    /// priorities rising along the data flow so each sample preempts its producer at once; the
    /// logger and the supervisor on the other cores. A same-core wake-up costs ~4 µs here, a
    /// cross-core one 25–40 µs.
    #[default]
    OneCore,
    /// The four stages round-robin over the cores in data-flow order (every hop crosses).
    Spread,
    /// No pinning: the scheduler decides.
    Unpinned,
}

/// Whether the stages run under SCHED_FIFO.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FifoChoice {
    /// SCHED_FIFO when permitted (root or CAP_SYS_NICE), else the normal scheduler with a
    /// warning.
    #[default]
    Auto,
    /// SCHED_FIFO, refusing to start without it.
    On,
    /// The normal scheduler.
    Off,
}

/// How an event-driven stage waits for its input.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WaitChoice {
    /// Block in the kernel until the producer wakes it.
    #[default]
    Block,
    /// Sleep until shortly before the input is due (the tick schedule is known), then poll
    /// for a bounded time, then block. Only useful when producer and consumer are on
    /// different cores.
    Spin,
}

/// `[pipeline]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineConfig {
    /// Data transport.
    #[serde(default)]
    pub transport: TransportChoice,
    /// How iceoryx2 wakes a waiting stage (`transport = "iceoryx2"`).
    #[serde(default)]
    pub wake: WakeChoice,
    /// Process placement.
    #[serde(default)]
    pub placement: Placement,
    /// SCHED_FIFO.
    #[serde(default)]
    pub fifo: FifoChoice,
    /// SCHED_FIFO priority of the plant; estimator, outer and inner loop get +1, +2, +3.
    #[serde(default = "default_fifo_priority")]
    pub fifo_priority: i32,
    /// Waiting strategy.
    #[serde(default)]
    pub wait: WaitChoice,
    /// `wait = "spin"`: start polling this long before the input is due, µs.
    #[serde(default = "default_spin_lead_us")]
    pub spin_lead_us: f64,
    /// `wait = "spin"`: poll at most this long past the due time, then block, µs.
    #[serde(default = "default_spin_budget_us")]
    pub spin_budget_us: f64,
    /// Extra subscribers on the state channel (the bench's fan-out), 0–8.
    #[serde(default)]
    pub fanout: usize,
    /// Bytes of an image-like frame a camera process sends to a vision process beside the
    /// control stages, on the flight's transport (the bench's payload sweep); 0: none.
    #[serde(default)]
    pub payload_bytes: usize,
    /// Frames per second of that camera.
    #[serde(default = "default_payload_rate_hz")]
    pub payload_rate_hz: f64,
    /// The logger reads every channel this often (it is never woken per sample), ms.
    #[serde(default = "default_logger_poll_ms")]
    pub logger_poll_ms: f64,
    /// `transport = "zenoh"`: the router and the endpoints.
    #[serde(default)]
    pub zenoh: PipelineZenohConfig,
    /// During a real-time flight, hold `/dev/cpu_dma_latency` at 0 so no CPU enters a deep idle
    /// state (needs root; a warning otherwise).
    #[serde(default = "default_true")]
    pub cpu_dma_latency_zero: bool,
}

fn default_true() -> bool {
    true
}

fn default_fifo_priority() -> i32 {
    50
}
fn default_spin_lead_us() -> f64 {
    20.0
}
fn default_spin_budget_us() -> f64 {
    100.0
}
fn default_payload_rate_hz() -> f64 {
    30.0
}
fn default_logger_poll_ms() -> f64 {
    2.0
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            transport: TransportChoice::default(),
            wake: WakeChoice::default(),
            placement: Placement::default(),
            fifo: FifoChoice::default(),
            fifo_priority: default_fifo_priority(),
            wait: WaitChoice::default(),
            spin_lead_us: default_spin_lead_us(),
            spin_budget_us: default_spin_budget_us(),
            fanout: 0,
            payload_bytes: 0,
            payload_rate_hz: default_payload_rate_hz(),
            logger_poll_ms: default_logger_poll_ms(),
            zenoh: PipelineZenohConfig::default(),
            cpu_dma_latency_zero: true,
        }
    }
}

/// `[stages.<name>]`: how the supervisor runs one stage process.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageProcessConfig {
    /// Executable; default: this `cascade` binary with `stage <name>`. A replacement gets the
    /// same arguments (`--config F --domain D [--lockstep] [--duration S]`) plus `args`.
    #[serde(default)]
    pub executable: Option<String>,
    /// Extra arguments.
    #[serde(default)]
    pub args: Vec<String>,
    /// Pin to this CPU core.
    #[serde(default)]
    pub core: Option<usize>,
    /// SCHED_FIFO priority (1–99).
    #[serde(default)]
    pub fifo_priority: Option<i32>,
    /// Lock memory (mlockall).
    #[serde(default)]
    pub mlockall: bool,
    /// Run the stage under this command, e.g. `["ip", "netns", "exec", "companion"]` (another
    /// network namespace) or `["ssh", "companion"]`: the stage's command line follows it.
    #[serde(default)]
    pub wrapper: Vec<String>,
    /// The stage runs on another host (or in another network namespace): its inputs and
    /// outputs cross Zenoh through the flight's router (`[pipeline.zenoh]`), the other
    /// stages keep shared memory between them. Plant, estimator, outer and inner loop only.
    #[serde(default)]
    pub remote: bool,
}

/// `[stages]`: one optional `[stages.<key>]` section per stage of the registry
/// (`protocol::stages::STAGES`' `key`: plant, estimator, outer_loop, inner_loop, logger, bridge,
/// and monitor, the template's example stage, which its section's `executable` adds);
/// a key the registry does not have is refused by name.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct StagesConfig(pub std::collections::BTreeMap<String, StageProcessConfig>);

/// Vehicle kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VehicleKind {
    /// 4 rotors, thrust along body z only: model (12).
    Quadrotor,
    /// 8 rotors, body force (u_x, u_y, u_z): model (39).
    Octorotor,
}

/// `[vehicle]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleConfig {
    /// Vehicle kind.
    pub kind: VehicleKind,
    /// Mass m, kg.
    pub mass_kg: f64,
    /// Gravity g, m/s².
    #[serde(default = "default_g")]
    pub gravity_m_s2: f64,
    /// Principal inertia (I_xx, I_yy, I_zz), kg·m².
    pub inertia_kg_m2: [f64; 3],
    /// Frame arm length l (rotor axes at l_c = l/2), m.
    pub arm_length_m: f64,
    /// Rotor constants; defaults documented in `vehicle::RotorParams`.
    #[serde(default)]
    pub rotors: Option<vehicle::RotorParams>,
    /// Linear aerodynamic drag c: a world-frame force −c η̇ on the airframe, N·s/m (0: none,
    /// the paper's model). Modelled by the quadrotor law and the rigid-body plant; PX4's SIH
    /// simulator flies with c = SIH_KDV (1.0 by default).
    #[serde(default)]
    pub linear_drag_n_s_m: f64,
}

fn default_g() -> f64 {
    vehicle::params::G
}

/// Plant model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlantModel {
    /// The paper's reduced model (12)/(39): ξ̈ = τ̃, no limits.
    Reduced,
    /// Rigid body with rotors, limits and motor lag.
    RigidBody,
}

/// `[plant]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// Plant model.
    pub model: PlantModel,
    /// RK4 integration step, s; must divide the control period.
    #[serde(default = "default_step")]
    pub step_s: f64,
    /// Initial state.
    pub initial: InitialConfig,
}

fn default_step() -> f64 {
    1e-4
}

/// `[plant.initial]`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialConfig {
    /// η(0), m.
    pub position_m: [f64; 3],
    /// η̇(0), m/s.
    #[serde(default)]
    pub velocity_m_s: [f64; 3],
    /// ξ(0) = (ψ, θ, φ), rad.
    #[serde(default)]
    pub euler_rad: [f64; 3],
    /// ξ̇(0), rad/s.
    #[serde(default)]
    pub euler_rates_rad_s: [f64; 3],
}

/// `[controller]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Outer-loop law: the name of one of `outer_loop::LAWS` (`quad_1level`, `se3` (the
    /// geometric baseline, with its SO(3) attitude loop), `octo_0level`, `octo_1level`,
    /// `octo_1level_printed`). The law also picks the attitude inner loop.
    pub outer: String,
    /// Control rate, Hz (zero-order hold between evaluations).
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    /// Evaluate the controller inside every integration stage (continuous-time closed loop)
    /// instead of at `rate_hz` with zero-order hold.
    #[serde(default)]
    pub continuous: bool,
    /// The outer loop never commands a tilt beyond this, degrees (absent: no limit, the
    /// paper's exact law); flagged `TILT_SATURATED` when it acts.
    #[serde(default)]
    pub max_tilt_deg: Option<f64>,
    /// The outer loop never commands ‖U‖ beyond this, N (absent: no limit); flagged
    /// `THRUST_SATURATED` when it acts. Refused below the hover thrust m g.
    #[serde(default)]
    pub max_thrust_n: Option<f64>,
    /// An acceleration-error observer of this bandwidth, rad/s, in the outer loop
    /// (`outer_loop::Observer`: it estimates what the vehicle accelerates beyond the law's
    /// model and subtracts it; zero on the nominal model). Absent: none. Needs the
    /// zero-order hold.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbance_observer_rad_s: Option<f64>,
    /// Attitude inner loop: the name of one of `inner_loop::LAWS` (`computed_torque`, `so3`,
    /// `motor` (the computed torque through the rotors' first-order lag; rigid-body plant),
    /// `indi` (incremental, from the filtered gyro; rigid-body plant)). Absent: the one the
    /// outer law flies with (computed torque, or `so3` for `se3`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inner: Option<String>,
    /// `[controller.motor]`: the model and the two extra gains of the `motor` attitude law
    /// (its `time_constant_s` is also the lag `indi`'s motor model runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motor: Option<MotorLawConfig>,
    /// `[controller.indi]`: the filter and actuator rate of the `indi` attitude law.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub indi: Option<IndiConfig>,
    /// `[controller.guard]`: a monitor that switches the attitude loop to a conservative law
    /// when the attitude error or the rotors' saturation runs away (`inner_loop::guard`).
    /// Absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guard: Option<GuardConfig>,
}

/// `[controller.guard]`: when the guard switches, and to what.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GuardConfig {
    /// The angle between the attitude and its setpoint that trips it, deg.
    pub max_attitude_error_deg: f64,
    /// How long some rotor may stay saturated without a break before it trips, s.
    pub max_saturated_s: f64,
    /// The attitude law it switches to, one of `inner_loop::LAWS` (with `motor`, the
    /// `[controller.motor]` set and its observer).
    pub fallback: String,
}

/// The highest INDI filter cutoff, as a fraction of the control rate (below Nyquist's 0.5,
/// where the prewarped bilinear transform diverges).
pub const MAX_INDI_FILTER_PER_HZ: f64 = 0.4;

/// `[controller.indi]`: what the `indi` attitude law filters and how it drives the rotors.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IndiConfig {
    /// The cutoff of the second-order Butterworth low-pass on the gyro and on the rotors'
    /// torque, Hz (the same on both, so the two feedbacks are of the same instant).
    #[serde(default = "default_indi_filter_hz")]
    pub filter_hz: f64,
    /// λ_a, 1/s: the model's rotors are driven to the allocation at this rate (a lead through
    /// the motors when faster than 1/τ̂). Absent: the allocation is commanded as it is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actuator_rate: Option<f64>,
}

impl Default for IndiConfig {
    fn default() -> Self {
        Self {
            filter_hz: default_indi_filter_hz(),
            actuator_rate: None,
        }
    }
}

fn default_indi_filter_hz() -> f64 {
    30.0
}

/// `[controller.motor]`: what the `motor` attitude law assumes of the rotors.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorLawConfig {
    /// τ̂, s: the first-order motor lag the law inverts. Absent: the vehicle's
    /// `rotors.time_constant_s`. A robust choice sits inside the range the real motors may
    /// have (docs/campaign.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_constant_s: Option<f64>,
    /// λ, 1/s: the third pole of the attitude error, the rate the angular acceleration error
    /// decays at.
    #[serde(default = "default_torque_rate")]
    pub torque_rate: f64,
    /// λ_F, 1/s: the rate the thrust approaches the setpoint's at.
    #[serde(default = "default_thrust_rate")]
    pub thrust_rate: f64,
    /// An observer of the angular acceleration the model does not explain (a centre of mass
    /// offset, a weak rotor, an inertia or motor-lag error), of this bandwidth, rad/s
    /// (`inner_loop::AttitudeObserver`). Absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observer_rad_s: Option<f64>,
}

impl Default for MotorLawConfig {
    fn default() -> Self {
        Self {
            time_constant_s: None,
            torque_rate: default_torque_rate(),
            thrust_rate: default_thrust_rate(),
            observer_rad_s: None,
        }
    }
}

fn default_torque_rate() -> f64 {
    20.0
}

fn default_thrust_rate() -> f64 {
    50.0
}

/// The most bandwidth an observer may have against the control rate (rad/s per Hz): a tenth
/// of the rate keeps its one-period delay small.
pub const MAX_OBSERVER_BANDWIDTH_PER_HZ: f64 = 0.1;

fn default_rate() -> f64 {
    1000.0
}

/// A gain matrix: a scalar (× I), three diagonal entries, or a full 3 × 3 matrix (rows).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(
    untagged,
    expecting = "a gain: a number, a list of 3 diagonal entries, or a 3x3 matrix as 3 rows of 3"
)]
pub enum Gain {
    /// k I.
    Scalar(f64),
    /// diag(k₁, k₂, k₃).
    Diagonal([f64; 3]),
    /// Full matrix, row by row.
    Full([[f64; 3]; 3]),
}

impl Gain {
    /// The matrix.
    pub fn matrix(&self) -> Matrix3<f64> {
        match *self {
            Gain::Scalar(k) => Matrix3::identity() * k,
            Gain::Diagonal(d) => Matrix3::from_diagonal(&d.into()),
            Gain::Full(m) => Matrix3::from_fn(|i, j| m[i][j]),
        }
    }
}

/// K_p and K_v of one loop: given as numbers, or as LMI specifications solved at load.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainPair {
    /// K_p.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kp: Option<Gain>,
    /// K_v.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kv: Option<Gain>,
    /// K_i, position loop only: integral action on the position error (`outer_loop::Integral`;
    /// the error then obeys e⃛ = −K_v ë − K_p ė − K_i e on the nominal model). Needs the
    /// zero-order hold (`controller.continuous = false`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ki: Option<Gain>,
    /// Specifications for Theorem 1 synthesis (Remark 2) instead of `kp`/`kv`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub synthesize: Option<gains::Spec>,
    /// The gains in force: `kp`/`kv`, or the synthesized ones once solved.
    #[serde(skip)]
    pub resolved: Option<vehicle::PdGains>,
}

/// `[gains]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainsConfig {
    /// K_pη, K_vη of (20).
    pub position: GainPair,
    /// K_pξ, K_vξ of (21).
    pub attitude: GainPair,
}

/// One harmonic `sin · sin(ω t) + cos · cos(ω t)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HarmonicConfig {
    /// Amplitude of sin(ω t), m.
    #[serde(default)]
    pub sin: f64,
    /// Amplitude of cos(ω t), m.
    #[serde(default)]
    pub cos: f64,
    /// ω, rad/s.
    pub omega: f64,
}

/// `[trajectory]`, selected by `kind`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TrajectoryConfig {
    /// Hold a point.
    Hover {
        /// Position, m.
        position_m: [f64; 3],
        /// ψ_d, rad.
        #[serde(default)]
        yaw_rad: f64,
    },
    /// Offset plus harmonics per axis (the paper's references).
    Sinusoids {
        /// Constant part, m.
        offset_m: [f64; 3],
        /// x harmonics.
        #[serde(default)]
        x: Vec<HarmonicConfig>,
        /// y harmonics.
        #[serde(default)]
        y: Vec<HarmonicConfig>,
        /// z harmonics.
        #[serde(default)]
        z: Vec<HarmonicConfig>,
        /// ψ_d, rad.
        #[serde(default)]
        yaw_rad: f64,
    },
    /// Horizontal circle entered smoothly from rest.
    Circle {
        /// Centre, m.
        center_m: [f64; 3],
        /// Radius, m.
        radius_m: f64,
        /// Final angular rate, rad/s.
        omega_rad_s: f64,
        /// Start phase, rad (0: start at centre + (r, 0, 0)).
        #[serde(default)]
        phase_rad: f64,
        /// Rest before the entry, s.
        #[serde(default)]
        hold_s: f64,
        /// Duration of the smooth speed ramp, s.
        #[serde(default)]
        entry_s: f64,
        /// ψ_d, rad.
        #[serde(default)]
        yaw_rad: f64,
    },
    /// Figure-eight (lemniscate of Gerono) starting at its centre.
    Lemniscate {
        /// Centre, m.
        center_m: [f64; 3],
        /// Half-width, m.
        size_m: f64,
        /// Final phase rate, rad/s.
        omega_rad_s: f64,
        /// Rest before the entry, s.
        #[serde(default)]
        hold_s: f64,
        /// Duration of the smooth ramp, s.
        #[serde(default)]
        entry_s: f64,
        /// ψ_d, rad.
        #[serde(default)]
        yaw_rad: f64,
    },
    /// C³ polynomial segments through timed waypoints.
    Waypoints {
        /// Points, m.
        points_m: Vec<[f64; 3]>,
        /// Times at which they are reached, s (strictly increasing).
        times_s: Vec<f64>,
        /// ψ_d, rad.
        #[serde(default)]
        yaw_rad: f64,
    },
}

/// `[simulation]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationConfig {
    /// Flight duration, s; `inf` (or left out) flies until stopped (Ctrl-C, SIGTERM), which
    /// only `cascade fly` in real time can.
    #[serde(default = "until_stopped")]
    pub duration_s: f64,
}

fn until_stopped() -> f64 {
    f64::INFINITY
}

/// `[summary]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SummaryConfig {
    /// Window [start, end] of the RMS and max position error, s.
    pub window_s: [f64; 2],
    /// Time after which rotor-limit hits count (the entry is excused), s.
    #[serde(default)]
    pub limits_after_s: f64,
}

impl Default for SummaryConfig {
    fn default() -> Self {
        Self {
            window_s: [5.0, 20.0],
            limits_after_s: 0.0,
        }
    }
}
