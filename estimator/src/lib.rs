//! State estimator stage. Until the estimator issue lands this is the ground-truth
//! pass-through: the plant's true state becomes the estimate, unchanged.

use protocol::{Header, PlantSample, StageId, StateEstimate};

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
