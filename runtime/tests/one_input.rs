//! The runtime's one-input loop, run whole in one test process on the in-memory transport:
//! its rules checked to the cycle — validation, lock-step evaluations, sequence gaps,
//! STALE_INPUT after missing cycles or on a stale input, the end at the last cycle.

use protocol::Channel;
use protocol::validate::{Limits, Reject};
use protocol::{PlantSample, Stage, StageId, StateEstimate, flags};
use runtime::stage::{OneInput, run_one_input};
use runtime::transport::{Memory, Publish, Transport, WaitPolicy};
use runtime::{Exit, ProcessOptions, StageProcess};

/// A stage that copies the pose, numbering its outputs.
#[derive(Default)]
struct Copy {
    sequence: u64,
    started: bool,
}

impl Stage for Copy {
    type Input = PlantSample;
    type Output = StateEstimate;
    fn start(&mut self) {
        self.started = true;
    }
    fn step(&mut self, s: &PlantSample) -> StateEstimate {
        assert!(self.started, "start() comes first");
        let e = self.evaluate(s);
        self.sequence += 1;
        e
    }
    fn evaluate(&self, s: &PlantSample) -> StateEstimate {
        StateEstimate {
            header: protocol::Header {
                // whatever the stage says: the runtime numbers its outputs (asserted below)
                sequence: 1000 + self.sequence,
                cycle: s.header.cycle,
                t: s.header.t,
                ..Default::default()
            },
            position: s.position,
            quaternion: s.quaternion,
            ..Default::default()
        }
    }
}

fn sample(cycle: u64, sequence: u64, fl: u32) -> PlantSample {
    let mut s = PlantSample {
        position: [cycle as f64, 0.0, 1.0],
        quaternion: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    };
    (s.header.cycle, s.header.sequence, s.header.flags) = (cycle, sequence, fl);
    s.header.t = cycle as f64 * 1e-3;
    s
}

#[test]
fn every_rule_of_the_one_input_loop_holds_to_the_cycle() {
    let m = Memory::new();
    let mut plant = m.publisher::<PlantSample>(Channel::Truth).unwrap();
    let mut nan = sample(3, 3, 0);
    nan.position[0] = f64::NAN;
    for s in [
        sample(0, 0, 0),
        sample(1, 1, 0),
        sample(2, 2, 0),
        nan,                              // rejected: no output
        sample(3, 0, flags::EVALUATION),  // answered, not stepped
        sample(5, 5, 0),                  // sequence 3, 4 and cycles 3, 4 missing
        sample(6, 6, flags::STALE_INPUT), // a stale input gives a stale output
        sample(7, 7, 0),                  // the last cycle
        sample(8, 8, 0),                  // never read
    ] {
        plant.send(&s).unwrap();
    }
    let domain = format!("oneinput{}", std::process::id());
    let mut p = StageProcess::new(StageId::Estimator, &domain, &ProcessOptions::default()).unwrap();
    let wiring = OneInput {
        input: Channel::Truth,
        output: Channel::State,
        wait: WaitPolicy::Block,
        limits: Limits::default(),
        last_cycle: 7,
        faults: &[],
    };
    let exit = run_one_input(&mut p, &m, &wiring, Copy::default()).unwrap();
    assert_eq!(exit, Exit::Done, "ends at the last cycle");
    let out = m.published::<StateEstimate>(Channel::State).unwrap();
    let got: Vec<(u64, u64, u32)> = out
        .iter()
        .map(|e| (e.header.cycle, e.header.sequence, e.header.flags))
        .collect();
    assert_eq!(
        got,
        [
            (0, 0, 0),
            (1, 1, 0),
            (2, 2, 0),
            (3, 3, flags::EVALUATION),
            (5, 3, flags::STALE_INPUT),
            (6, 4, flags::STALE_INPUT),
            (7, 5, 0),
        ]
    );
    assert!(out.iter().all(|e| e.position.iter().all(|x| x.is_finite())));
    // the stage's outputs carry the runtime's stamps and stage id
    assert!(
        out.iter()
            .all(|e| e.header.stage == StageId::Estimator.wire())
    );
    assert!(out.iter().all(|e| e.header.publish_time_ns > 0));
    assert_eq!(p.stats.cycles, 6, "stepped cycles 0, 1, 2, 5, 6, 7");
    assert_eq!(p.stats.rejected[Reject::NonFinite as usize], 1);
    assert_eq!(
        p.stats.dropped, 2,
        "sequence numbers 3 and 4 never admitted"
    );
}
