//! Flight configuration: one TOML file describes a flight (vehicle, plant, controller, gains,
//! trajectory, simulation). Unknown keys are errors; every invalid value is reported with its
//! field path, the value and the allowed range. [`FlightConfig::build`] turns a validated
//! configuration into the stage objects, so every front end (simulator, pipeline) builds the
//! same stages from the same file.

mod failsafe;
mod schema;
mod validate;

pub use failsafe::FailsafeLaw;
pub use schema::*;

use estimator::{Eskf, EskfInitialSigma, EskfNoise, EskfParams, Estimator, PassThrough};
use inner_loop::InnerLoop;
use outer_loop::trajectory::{Harmonic, PhaseRamp, PolySegments, Trajectory};
use outer_loop::{LawParams, OuterLoop};
use plant_sim::{InitialState, Plant, ReducedKind, ReducedPlant, RigidBodyPlant};
use runtime::ProcessOptions;
use std::path::Path;
use vehicle::PdGains;
use vehicle::mixer::Mixer;
use vehicle::params::VehicleParams;

/// A configuration error.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// TOML syntax, unknown key, missing key or wrong type (the message names the key).
    #[error("config {path}: {message}")]
    Parse {
        /// File.
        path: String,
        /// What toml/serde said, with the key and line.
        message: String,
    },
    /// A value outside its allowed range, or values inconsistent with each other.
    #[error("config field `{field}` = {value}: {allowed}")]
    Invalid {
        /// Dotted path of the field.
        field: String,
        /// The offending value.
        value: String,
        /// What is allowed.
        allowed: String,
    },
}

impl ConfigError {
    pub(crate) fn invalid(
        field: impl Into<String>,
        value: impl std::fmt::Display,
        allowed: impl Into<String>,
    ) -> Self {
        ConfigError::Invalid {
            field: field.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }
}

impl FlightConfig {
    /// Parses TOML text and resolves the gains (solving `synthesize` specs), without the range
    /// checks of [`FlightConfig::validate`].
    pub fn parse(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let mut cfg: FlightConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        cfg.gains.position.resolve("gains.position")?;
        cfg.gains.attitude.resolve("gains.attitude")?;
        Ok(cfg)
    }

    /// Parses and validates TOML text (`origin` names it in errors).
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg = Self::parse(text, origin)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads and parses a file without the range checks (see [`FlightConfig::parse`]).
    pub fn load_unchecked(path: &Path) -> Result<Self, ConfigError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: origin.clone(),
            source,
        })?;
        Self::parse(&text, &origin)
    }

    /// Reads, parses and validates a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: origin.clone(),
            source,
        })?;
        Self::from_toml(&text, &origin)
    }

    /// Reads, parses and validates a file, with the flight cut to `duration` s if given (the
    /// summary window and the limits' start cut with it).
    pub fn load_for_flight(path: &Path, duration: Option<f64>) -> Result<Self, ConfigError> {
        let mut cfg = Self::load(path)?;
        if let Some(d) = duration {
            cfg.cut_to(d);
            cfg.validate()?;
        }
        Ok(cfg)
    }

    /// The flight cut to `d` s: the summary window and the limits' start cut with it (a
    /// window past the end becomes the whole flight).
    pub fn cut_to(&mut self, d: f64) {
        self.simulation.duration_s = d;
        let [w0, w1] = self.summary.window_s;
        self.summary.window_s = if w0 < d { [w0, w1.min(d)] } else { [0.0, d] };
        self.summary.limits_after_s = self.summary.limits_after_s.min(d);
    }

    /// The config with every gain in force written as numbers (`synthesize` tables replaced
    /// by the gains they were solved to), as TOML: what the supervisor hands its stages, so
    /// that no stage needs the LMI solver and every stage flies the same numbers.
    pub fn resolved_toml(&self) -> String {
        let mut c = self.clone();
        for g in [&mut c.gains.position, &mut c.gains.attitude] {
            let pd = g.pd();
            let rows = |m: &nalgebra::Matrix3<f64>| {
                std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
            };
            g.kp = Some(Gain::Full(rows(&pd.kp)));
            g.kv = Some(Gain::Full(rows(&pd.kv)));
            g.synthesize = None;
        }
        toml::to_string(&c).expect("a parsed config serializes")
    }

    /// Where stage `id` runs and at what priority, from `[pipeline]` (placement, fifo) and
    /// `[stages.<name>]` (an explicit core or priority wins). Lock-step has no deadlines, so
    /// its stages keep the normal scheduler: four busy SCHED_FIFO stages would starve a logger
    /// that shares their core.
    pub fn process_options(&self, id: protocol::StageId, lockstep: bool) -> ProcessOptions {
        let pl = &self.pipeline;
        let n = runtime::process::core_count().min(64);
        let control = 1u64 << (n - 1);
        let all = if n == 64 { u64::MAX } else { (1u64 << n) - 1 };
        // the bench's camera and vision share the control core just below the plant: a frame
        // hop is then a wake-up on that core like the cycle's, which preempts it
        let side = match id {
            protocol::StageId::Camera => Some(2),
            protocol::StageId::Vision => Some(1),
            _ => None,
        };
        if let Some(below) = side {
            let on_core = pl.placement == Placement::OneCore;
            return ProcessOptions {
                cores: on_core.then_some(control),
                fifo_priority: (pl.fifo != FifoChoice::Off && !lockstep)
                    .then(|| (pl.fifo_priority - below).max(1)),
                fifo_optional: pl.fifo == FifoChoice::Auto,
                mlockall: false,
            };
        }
        let chain = id.chain_index();
        let cores = match (pl.placement, chain) {
            (Placement::OneCore, Some(_)) => Some(control),
            // the logger (and the supervisor) keep off the control core
            (Placement::OneCore, None) if n >= 2 => Some(all & !control),
            (Placement::Spread, Some(i)) => Some(1u64 << (i % n)),
            _ => None,
        };
        let fifo = match (pl.fifo, chain) {
            _ if lockstep => None,
            (FifoChoice::Off, _) | (_, None) => None,
            // rising along the data flow: on one core a published sample preempts its producer
            (_, Some(i)) => Some(pl.fifo_priority + i as i32),
        };
        let sc = self.stages.of(id);
        ProcessOptions {
            cores: sc.core.map(|c| 1u64 << c).or(cores),
            fifo_priority: sc.fifo_priority.filter(|_| !lockstep).or(fifo),
            fifo_optional: sc.fifo_priority.is_none() && pl.fifo == FifoChoice::Auto,
            mlockall: sc.mlockall,
        }
    }

    /// Whether this flight runs the optional stage `id` (the registry's `config` says which
    /// setting adds it): the bench's fan-out, camera and vision (not in lock-step), the bridge,
    /// and a stage without a built-in runner whose `[stages.<key>]` names its executable.
    pub fn adds_stage(&self, id: protocol::StageId, lockstep: bool) -> bool {
        use protocol::StageId;
        use protocol::stages::Start;
        match id {
            StageId::Fanout => self.pipeline.fanout > 0,
            StageId::Camera | StageId::Vision => self.pipeline.payload_bytes > 0 && !lockstep,
            StageId::Bridge => self.telemetry.zenoh.is_some(),
            _ => match id.info().start {
                Start::External(_) => self
                    .stages
                    .0
                    .get(id.info().key)
                    .is_some_and(|s| s.executable.is_some()),
                _ => false,
            },
        }
    }

    /// The stages configured `remote` (their channels cross Zenoh).
    pub fn remote_stages(&self) -> Vec<protocol::StageId> {
        protocol::StageId::PROCESSES
            .into_iter()
            .filter(|&id| self.stages.of(id).remote)
            .collect()
    }

    /// Whether the flight needs the supervisor's Zenoh router.
    pub fn needs_router(&self) -> bool {
        self.pipeline.transport == TransportChoice::Zenoh || !self.remote_stages().is_empty()
    }

    /// How the iceoryx2 transport wakes a subscriber (`pipeline.wake`).
    pub fn wake(&self) -> runtime::transport::Wake {
        match self.pipeline.wake {
            WakeChoice::Doorbell => runtime::transport::Wake::Doorbell,
            WakeChoice::Event => runtime::transport::Wake::Event,
        }
    }

    /// Vehicle parameters.
    pub fn vehicle_params(&self) -> VehicleParams {
        let v = &self.vehicle;
        VehicleParams {
            mass: v.mass_kg,
            g: v.gravity_m_s2,
            inertia: v.inertia_kg_m2,
            arm_lc: v.arm_length_m / 2.0,
            rotors: v.rotors.unwrap_or_else(|| default_rotors(v.kind)),
            linear_drag: v.linear_drag_n_s_m,
        }
    }

    /// Number of control cycles of the flight: the last cycle's number; `u64::MAX` for a
    /// flight until stopped.
    pub fn cycles(&self) -> u64 {
        if !self.until_stopped() {
            return (self.simulation.duration_s * self.controller.rate_hz).round() as u64;
        }
        u64::MAX
    }

    /// True when the flight has no set duration: it flies until stopped.
    pub fn until_stopped(&self) -> bool {
        self.simulation.duration_s == f64::INFINITY
    }

    /// Integration steps per control period.
    pub fn substeps(&self) -> u32 {
        (1.0 / (self.controller.rate_hz * self.plant.step_s)).round() as u32
    }

    /// The plant's fixed-rate schedule.
    pub fn schedule(&self) -> plant_sim::Schedule {
        plant_sim::Schedule {
            rate_hz: self.controller.rate_hz,
            substeps: self.substeps(),
        }
    }

    /// Rotors logged (0 on the reduced plant).
    pub fn rotor_count(&self) -> usize {
        match self.plant.model {
            PlantModel::Reduced => 0,
            PlantModel::RigidBody => self.vehicle_params().rotors.layout.count(),
        }
    }

    /// Builds the four stages of the flight.
    pub fn build(&self) -> Stages {
        let p = self.vehicle_params();
        let init = InitialState {
            position: self.plant.initial.position_m,
            velocity: self.plant.initial.velocity_m_s,
            euler: self.plant.initial.euler_rad,
            euler_rates: self.plant.initial.euler_rates_rad_s,
        };
        let (plant, mixer) = match self.plant.model {
            PlantModel::Reduced => {
                let kind = match self.vehicle.kind {
                    VehicleKind::Quadrotor => ReducedKind::Quadrotor,
                    VehicleKind::Octorotor => ReducedKind::Octorotor,
                };
                (
                    Plant::Reduced(Box::new(
                        ReducedPlant::new(kind, p.mass, p.g, &init).with_drag(p.linear_drag),
                    )),
                    None,
                )
            }
            PlantModel::RigidBody => (
                Plant::RigidBody(Box::new(RigidBodyPlant::new(p, &init))),
                Some(Mixer::new(&p)),
            ),
        };
        let pos = self.gains.position.pd();
        let entry = self.outer_law().expect("a validated config names a law");
        let law = (entry.build)(&LawParams {
            mass: p.mass,
            g: p.g,
            gains: pos,
            linear_drag: p.linear_drag,
        });
        Stages {
            plant,
            sensors: plant_sim::Sensors::new(self.sensors.clone(), self.controller.rate_hz),
            estimator: match self.estimator.kind {
                EstimatorKind::Truth => Estimator::Truth(PassThrough::new()),
                EstimatorKind::Eskf => Estimator::Eskf(Box::new(Eskf::new(self.eskf_params()))),
            },
            outer: {
                let o = OuterLoop::new(law, self.trajectory.build(), self.trajectory.yaw_rad())
                    .with_limits(outer_loop::CommandLimits {
                        max_tilt_rad: self.controller.max_tilt_deg.map(f64::to_radians),
                        max_thrust_n: self.controller.max_thrust_n,
                    });
                let o = match &self.gains.position.ki {
                    Some(ki) => o.with_integral(ki.matrix()),
                    None => o,
                };
                match self.controller.disturbance_observer_rad_s {
                    Some(l) => o.with_observer(l),
                    None => o,
                }
            },
            inner: {
                let law = self
                    .inner_law()
                    .expect("a validated config names an attitude law")
                    .law;
                let m = self.controller.motor.unwrap_or_default();
                let il = InnerLoop::new(self.gains.attitude.pd(), p.inertia, mixer);
                let fallback = self
                    .guard_fallback()
                    .expect("a validated config names its guard's fallback");
                let motor_law = |l: vehicle::AttitudeLaw| l == vehicle::AttitudeLaw::MotorLevel;
                let il = match m.observer_rad_s {
                    Some(l) if motor_law(law) || fallback.is_some_and(|f| motor_law(f.law)) => {
                        il.with_attitude_observer(l)
                    }
                    _ => il,
                };
                let il = match (&self.controller.guard, fallback) {
                    (Some(g), Some(f)) => il.with_guard(inner_loop::GuardParams {
                        max_attitude_error_rad: g.max_attitude_error_deg.to_radians(),
                        max_saturated_s: g.max_saturated_s,
                        fallback: f.law,
                        period_s: 1.0 / self.controller.rate_hz,
                    }),
                    _ => il,
                };
                let il = match law {
                    vehicle::AttitudeLaw::Indi => {
                        let i = self.controller.indi.unwrap_or_default();
                        il.with_indi(inner_loop::IndiParams {
                            filter_hz: Some(i.filter_hz),
                            actuator_rate: i.actuator_rate,
                            period_s: 1.0 / self.controller.rate_hz,
                        })
                    }
                    _ => il,
                };
                il.with_law(law).with_motor_model(inner_loop::MotorModel {
                    time_constant_s: m.time_constant_s.unwrap_or(p.rotors.time_constant_s),
                    torque_rate: m.torque_rate,
                    thrust_rate: m.thrust_rate,
                    period_s: 1.0 / self.controller.rate_hz,
                })
            },
        }
    }
}

impl FlightConfig {
    /// The filter's parameters: `[estimator]`, with the noise `[sensors]` simulates where the
    /// estimator's own is not given.
    pub fn eskf_params(&self) -> EskfParams {
        let (e, s) = (&self.estimator, &self.sensors);
        let n = &e.noise;
        let rate = self.controller.rate_hz;
        EskfParams {
            rate_hz: rate,
            g: self.vehicle.gravity_m_s2,
            noise: EskfNoise {
                gyro_noise_density: n.gyro_noise_density.unwrap_or(s.gyro.noise_density),
                accel_noise_density: n.accel_noise_density.unwrap_or(s.accel.noise_density),
                gyro_bias_random_walk: n.gyro_bias_random_walk.unwrap_or(s.gyro.bias_random_walk),
                accel_bias_random_walk: n
                    .accel_bias_random_walk
                    .unwrap_or(s.accel.bias_random_walk),
                position_sigma_m: n.position_sigma_m.unwrap_or(s.fix.position_sigma_m),
                attitude_sigma_rad: n
                    .attitude_sigma_rad
                    .or(s.fix.attitude_sigma_rad)
                    .unwrap_or(0.0),
                mag_sigma: n.mag_sigma.or(s.mag.map(|m| m.sigma)).unwrap_or(0.0),
            },
            initial_sigma: EskfInitialSigma {
                position_m: e.initial_sigma.position_m,
                velocity_m_s: e.initial_sigma.velocity_m_s,
                attitude_rad: e.initial_sigma.attitude_rad,
                gyro_bias_rad_s: e
                    .initial_sigma
                    .gyro_bias_rad_s
                    .unwrap_or(s.gyro.initial_bias_sigma),
                accel_bias_m_s2: e
                    .initial_sigma
                    .accel_bias_m_s2
                    .unwrap_or(s.accel.initial_bias_sigma),
            },
            initial_position: self.plant.initial.position_m,
            initial_velocity: self.plant.initial.velocity_m_s,
            initial_euler: self.plant.initial.euler_rad,
            mag_field: s.mag.map_or([0.0; 3], |m| m.field().into()),
            history_ticks: (e.max_fix_latency_s * rate).ceil() as usize,
            fix_timeout_ticks: (e.fix_timeout_s * rate).round() as u64,
            innovation_gate: e.innovation_gate,
            // a noise-free IMU on a still vehicle repeats its values legitimately
            stale_after_ticks: (e.max_dead_reckoning_s * rate).round() as u64,
            stuck_imu_ticks: if s.gyro.noise_density > 0.0 && s.accel.noise_density > 0.0 {
                (e.stuck_imu_s * rate).round() as u64
            } else {
                0
            },
        }
    }
}

/// The stages of one flight, built from a configuration.
#[derive(Clone, Debug)]
pub struct Stages {
    /// Plant.
    pub plant: Plant,
    /// The plant's sensors.
    pub sensors: plant_sim::Sensors,
    /// Estimator.
    pub estimator: Estimator,
    /// Outer loop.
    pub outer: OuterLoop,
    /// Inner loop.
    pub inner: InnerLoop,
}

impl StagesConfig {
    /// The process settings of stage `id` (`[stages.<name>]`).
    /// A stage without a section of its own in the registry (the bench's fan-out) runs with
    /// the logger's: off the control chain, like it.
    pub fn of(&self, id: protocol::StageId) -> &StageProcessConfig {
        static DEFAULT: std::sync::LazyLock<StageProcessConfig> =
            std::sync::LazyLock::new(StageProcessConfig::default);
        let key = match id.info().key {
            "" => "logger",
            k => k,
        };
        self.0.get(key).unwrap_or(&DEFAULT)
    }
}

/// Default rotors for a vehicle kind.
pub fn default_rotors(kind: VehicleKind) -> vehicle::RotorParams {
    let layout = match kind {
        VehicleKind::Quadrotor => vehicle::RotorLayout::QuadX,
        VehicleKind::Octorotor => vehicle::RotorLayout::OctoTilted,
    };
    let mut r = vehicle::RotorParams {
        layout,
        ..Default::default()
    };
    if kind == VehicleKind::Octorotor {
        r.tilt_deg = 20.0;
    }
    r
}

impl GainPair {
    /// Numbers given directly.
    pub fn new(kp: Gain, kv: Gain) -> Self {
        Self {
            kp: Some(kp),
            kv: Some(kv),
            ki: None,
            synthesize: None,
            resolved: Some(PdGains {
                kp: kp.matrix(),
                kv: kv.matrix(),
            }),
        }
    }

    /// The gains in force (resolved at parse time).
    pub fn pd(&self) -> PdGains {
        self.resolved
            .expect("gains are resolved when the config is parsed")
    }

    /// Fixes the gains in force: `kp`/`kv` as given, or solved from `synthesize`.
    pub fn resolve(&mut self, field: &str) -> Result<(), ConfigError> {
        match (&self.kp, &self.kv, &self.synthesize) {
            (Some(kp), Some(kv), None) => {
                self.resolved = Some(PdGains {
                    kp: kp.matrix(),
                    kv: kv.matrix(),
                });
                Ok(())
            }
            (None, None, Some(spec)) => {
                let g = synthesize(spec).map_err(|e| {
                    ConfigError::invalid(
                        format!("{field}.synthesize"),
                        format!("{spec:?}"),
                        e.to_string(),
                    )
                })?;
                self.resolved = Some(g);
                Ok(())
            }
            _ => Err(ConfigError::invalid(
                field,
                format!(
                    "kp {}, kv {}, synthesize {}",
                    given(&self.kp),
                    given(&self.kv),
                    given(&self.synthesize)
                ),
                "give either both kp and kv, or synthesize = { ... } (LMI specs) alone",
            )),
        }
    }
}

fn given<T>(o: &Option<T>) -> &'static str {
    if o.is_some() { "given" } else { "missing" }
}

#[cfg(feature = "lmi")]
fn synthesize(spec: &gains::Spec) -> Result<PdGains, gains::GainsError> {
    gains::design::synthesize(spec).map(|d| d.gains)
}

#[cfg(not(feature = "lmi"))]
fn synthesize(_: &gains::Spec) -> Result<PdGains, gains::GainsError> {
    Err(gains::GainsError::NoSolver)
}

impl TrajectoryConfig {
    /// The constant yaw reference ψ_d.
    pub fn yaw_rad(&self) -> f64 {
        match self {
            TrajectoryConfig::Hover { yaw_rad, .. }
            | TrajectoryConfig::Sinusoids { yaw_rad, .. }
            | TrajectoryConfig::Circle { yaw_rad, .. }
            | TrajectoryConfig::Lemniscate { yaw_rad, .. }
            | TrajectoryConfig::Waypoints { yaw_rad, .. } => *yaw_rad,
        }
    }

    /// The trajectory object.
    pub fn build(&self) -> Trajectory {
        let harmonics = |h: &[HarmonicConfig]| {
            h.iter()
                .map(|h| Harmonic {
                    sin: h.sin,
                    cos: h.cos,
                    omega: h.omega,
                })
                .collect()
        };
        match self {
            TrajectoryConfig::Hover { position_m, .. } => Trajectory::Hover {
                position: (*position_m).into(),
            },
            TrajectoryConfig::Sinusoids {
                offset_m, x, y, z, ..
            } => Trajectory::Sinusoids {
                offset: (*offset_m).into(),
                terms: [harmonics(x), harmonics(y), harmonics(z)],
            },
            TrajectoryConfig::Circle {
                center_m,
                radius_m,
                omega_rad_s,
                phase_rad,
                hold_s,
                entry_s,
                ..
            } => Trajectory::Circle {
                center: (*center_m).into(),
                radius: *radius_m,
                omega: *omega_rad_s,
                phase: *phase_rad,
                ramp: PhaseRamp {
                    hold: *hold_s,
                    entry: *entry_s,
                },
            },
            TrajectoryConfig::Lemniscate {
                center_m,
                size_m,
                omega_rad_s,
                hold_s,
                entry_s,
                ..
            } => Trajectory::Lemniscate {
                center: (*center_m).into(),
                size: *size_m,
                omega: *omega_rad_s,
                ramp: PhaseRamp {
                    hold: *hold_s,
                    entry: *entry_s,
                },
            },
            TrajectoryConfig::Waypoints {
                points_m, times_s, ..
            } => {
                let pts: Vec<_> = points_m
                    .iter()
                    .map(|p| nalgebra::Vector3::from(*p))
                    .collect();
                Trajectory::Waypoints(PolySegments::new(&pts, times_s))
            }
        }
    }
}
