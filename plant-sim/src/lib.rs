//! Plant simulator library: the paper's reduced plants and a rigid-body plant, integrated with
//! fixed-step RK4. No I/O: the process shell and the offline simulator both drive it.
//!
//! A plant is advanced one integration step at a time with a control callback that maps the
//! plant's sample to an actuator command. The callback returns a held command for the usual
//! zero-order-hold run, or evaluates the whole controller at each RK4 stage for the
//! continuous-time closed loop used by the exactness tests.

pub mod reduced;
pub mod rigid_body;
pub mod sensors;
pub mod watchdog;

use nalgebra::{SVector, Vector3};
use protocol::{ActuatorCommand, PlantSample, SensorSample};

pub use reduced::{ReducedKind, ReducedPlant};
pub use rigid_body::{Disturbance, RigidBodyPlant, RotorLoss, Wind};
pub use sensors::{SensorParams, Sensors};

/// What an ideal IMU reads: body angular rate and specific force, the mean over the
/// integration steps since the last [`Plant::take_imu`] (an IMU's internal high-rate sampling
/// and decimation), or the instantaneous values when no step was taken.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ImuTruth {
    /// ω, body axes, rad/s.
    pub gyro: Vector3<f64>,
    /// f = Rᵀ(η̈ + g e₃), body axes, m/s².
    pub accel: Vector3<f64>,
    /// Interval of the mean, s (0: instantaneous).
    pub dt: f64,
}

/// Running mean of the ideal IMU over integration steps.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct ImuMean {
    gyro: Vector3<f64>,
    accel: Vector3<f64>,
    dt: f64,
}

impl ImuMean {
    /// Adds the values at the end of a step of size `h` (right-endpoint rule at the RK4 step).
    pub(crate) fn add(&mut self, h: f64, gyro: Vector3<f64>, accel: Vector3<f64>) {
        self.gyro += gyro * h;
        self.accel += accel * h;
        self.dt += h;
    }

    /// The mean since the last take (or `instant` when empty), and restarts.
    pub(crate) fn take(&mut self, instant: (Vector3<f64>, Vector3<f64>)) -> ImuTruth {
        let m = if self.dt > 0.0 {
            ImuTruth {
                gyro: self.gyro / self.dt,
                accel: self.accel / self.dt,
                dt: self.dt,
            }
        } else {
            ImuTruth {
                gyro: instant.0,
                accel: instant.1,
                dt: 0.0,
            }
        };
        *self = Self::default();
        m
    }
}

/// One classical Runge–Kutta step of size `h` of ẋ = f(t, x).
pub fn rk4<const N: usize>(
    t: f64,
    x: &SVector<f64, N>,
    h: f64,
    mut f: impl FnMut(f64, &SVector<f64, N>) -> SVector<f64, N>,
) -> SVector<f64, N> {
    let k1 = f(t, x);
    let k2 = f(t + 0.5 * h, &(x + k1 * (0.5 * h)));
    let k3 = f(t + 0.5 * h, &(x + k2 * (0.5 * h)));
    let k4 = f(t + h, &(x + k3 * h));
    x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
}

/// Initial condition of a flight.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct InitialState {
    /// η(0), m.
    pub position: [f64; 3],
    /// η̇(0), m/s.
    pub velocity: [f64; 3],
    /// ξ(0) = (ψ, θ, φ), rad.
    pub euler: [f64; 3],
    /// ξ̇(0), rad/s.
    pub euler_rates: [f64; 3],
}

/// The plant's fixed-rate schedule: the sample of cycle k (time k/rate, sequence k) and one
/// control period of integration under a held command. The offline simulator and the plant
/// process both go through it, so their floating-point operations are the same.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Schedule {
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// RK4 steps per control period.
    pub substeps: u32,
}

impl Schedule {
    /// Step of the integrator, s.
    pub fn step_s(&self) -> f64 {
        1.0 / (self.rate_hz * self.substeps as f64)
    }

    /// The sample of cycle `k`.
    pub fn sample(&self, plant: &Plant, k: u64) -> PlantSample {
        let mut s = plant.sample(k);
        // fixed-rate time base, free of accumulated rounding
        s.header.t = k as f64 / self.rate_hz;
        s.header.sequence = k;
        s
    }

    /// The true state and the sensor sample of cycle `k` (the IMU over the period before it).
    pub fn sense(
        &self,
        plant: &mut Plant,
        sensors: &mut Sensors,
        k: u64,
    ) -> (PlantSample, SensorSample) {
        let truth = self.sample(plant, k);
        let imu = plant.take_imu();
        (truth, sensors.measure(&truth, &imu))
    }

    /// Integrates one control period of cycle `k` holding `cmd` (zero-order hold).
    pub fn hold(&self, plant: &mut Plant, k: u64, cmd: &ActuatorCommand) {
        let h = self.step_s();
        for _ in 0..self.substeps {
            plant.advance(h, k, &mut |_| *cmd);
        }
    }
}

/// The plant selected by the configuration.
#[derive(Clone, Debug)]
pub enum Plant {
    /// The paper's reduced model (12) or (39): ξ̈ = τ̃, no limits.
    Reduced(Box<ReducedPlant>),
    /// Rigid body with rotors.
    RigidBody(Box<RigidBodyPlant>),
}

impl Plant {
    /// Current time, s.
    pub fn time(&self) -> f64 {
        match self {
            Plant::Reduced(p) => p.time(),
            Plant::RigidBody(p) => p.time(),
        }
    }

    /// The current state as a sample for `cycle`.
    pub fn sample(&self, cycle: u64) -> PlantSample {
        match self {
            Plant::Reduced(p) => p.sample(cycle),
            Plant::RigidBody(p) => p.sample(cycle),
        }
    }

    /// The ideal IMU reading since the last call (see [`ImuTruth`]); restarts the mean.
    pub fn take_imu(&mut self) -> ImuTruth {
        match self {
            Plant::Reduced(p) => p.take_imu(),
            Plant::RigidBody(p) => p.take_imu(),
        }
    }

    /// One RK4 step of size `h`; `control` gives the command for the sample at each stage.
    pub fn advance(
        &mut self,
        h: f64,
        cycle: u64,
        control: &mut dyn FnMut(&PlantSample) -> ActuatorCommand,
    ) {
        match self {
            Plant::Reduced(p) => p.advance(h, cycle, control),
            Plant::RigidBody(p) => p.advance(h, cycle, control),
        }
    }
}
