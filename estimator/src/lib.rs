//! State estimator stage: what the controllers fly on.
//!
//! - [`Eskf`]: an error-state Kalman filter fusing the IMU with delayed position/attitude fixes
//!   and the magnetometer, from the plant's [`SensorSample`]s.
//! - [`PassThrough`]: ground truth, the plant's true state unchanged (for tests and for the
//!   paper's reproductions, which assume the state is known).

pub mod eskf;

pub use eskf::{Eskf, EskfInitialSigma, EskfNoise, EskfParams};
use protocol::{Header, PlantSample, SensorSample, StageId, StateEstimate};

/// True when every number of `e` is finite.
pub fn is_finite(e: &StateEstimate) -> bool {
    e.position
        .iter()
        .chain(&e.velocity)
        .chain(&e.euler)
        .chain(&e.euler_rates)
        .chain(&e.quaternion)
        .chain(&e.gyro_bias)
        .chain(&e.accel_bias)
        .chain(&e.variance)
        .all(|v| v.is_finite())
}

/// Ground-truth pass-through estimator.
#[derive(Clone, Debug, Default)]
pub struct PassThrough {
    sequence: u64,
}

impl PassThrough {
    /// A new estimator.
    pub fn new() -> Self {
        Self::default()
    }

    /// The estimate for plant sample `s`, without advancing the stage.
    pub fn evaluate(&self, s: &PlantSample) -> StateEstimate {
        StateEstimate {
            header: Header {
                sequence: self.sequence,
                cycle: s.header.cycle,
                t: s.header.t,
                publish_time_ns: 0,
                source_time_ns: s.header.publish_time_ns,
                stage: StageId::Estimator.wire(),
                flags: 0,
                ..Default::default()
            },
            position: s.position,
            velocity: s.velocity,
            euler: s.euler,
            euler_rates: s.euler_rates,
            quaternion: s.quaternion,
            ..Default::default()
        }
    }

    /// One cycle.
    pub fn step(&mut self, s: &PlantSample) -> StateEstimate {
        let out = self.evaluate(s);
        self.sequence += 1;
        out
    }
}

impl protocol::Stage for PassThrough {
    type Input = PlantSample;
    type Output = StateEstimate;
    fn step(&mut self, input: &PlantSample) -> StateEstimate {
        PassThrough::step(self, input)
    }
    fn evaluate(&self, input: &PlantSample) -> StateEstimate {
        PassThrough::evaluate(self, input)
    }
}

/// The estimator a flight configures.
#[derive(Clone, Debug)]
pub enum Estimator {
    /// Ground truth.
    Truth(PassThrough),
    /// The Kalman filter.
    Eskf(Box<Eskf>),
}

impl Estimator {
    /// One cycle, from whichever input this estimator consumes (the in-process simulator has
    /// both; a pipeline process subscribes to the one it needs).
    pub fn step(&mut self, truth: &PlantSample, sensors: &SensorSample) -> StateEstimate {
        match self {
            Estimator::Truth(e) => e.step(truth),
            Estimator::Eskf(e) => e.step(sensors),
        }
    }

    /// The estimate without advancing (continuous-time evaluation).
    pub fn evaluate(&self, truth: &PlantSample, sensors: &SensorSample) -> StateEstimate {
        match self {
            Estimator::Truth(e) => e.evaluate(truth),
            Estimator::Eskf(e) => e.evaluate(sensors),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passes_truth_through_and_counts() {
        let mut e = PassThrough::new();
        let s = PlantSample {
            position: [1.0, 2.0, 3.0],
            euler_rates: [0.1, 0.2, 0.3],
            ..Default::default()
        };
        let a = e.step(&s);
        let b = e.step(&s);
        assert_eq!((a.position, a.euler_rates), (s.position, s.euler_rates));
        assert_eq!((a.header.sequence, b.header.sequence), (0, 1));
    }
}
