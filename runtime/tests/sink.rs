//! The runtime's sink role (`runtime::sink::run_sink`) on the in-memory transport: woken by
//! every sample of its waking channel (lock-step) or polled on its period (real time, reading
//! that channel itself), every sample taken exactly once, in order, the end when the sink
//! says its work is done, and the drain after it: what was still waiting is taken too.

use protocol::{ActuatorCommand, Channel, StageId};
use runtime::sink::{Sink, SinkWiring, run_sink};
use runtime::transport::{Memory, Publish, Subscribe, Transport};
use runtime::{Exit, Flow, ProcessOptions, RuntimeError, StageProcess, Stats};
use std::time::Duration;

/// Takes commands until it has the one of cycle `last` (or a later one).
struct Count {
    last: u64,
    cycles: Vec<u64>,
    woken: u64,
}

impl Sink for Count {
    type Wake = ActuatorCommand;
    fn woken(&mut self, c: &ActuatorCommand) {
        self.woken += 1;
        self.cycles.push(c.header.cycle);
    }
    fn poll<R: Subscribe<ActuatorCommand>>(
        &mut self,
        stats: &mut Stats,
        wake: Option<&R>,
    ) -> Result<Flow, RuntimeError> {
        if let Some(rx) = wake {
            while let Some(c) = rx.try_next()? {
                self.cycles.push(c.header.cycle);
            }
        }
        stats.cycles = self.cycles.len() as u64;
        Ok(if self.cycles.last().is_some_and(|&c| c >= self.last) {
            Flow::Done
        } else {
            Flow::Continue
        })
    }
    fn taken(&self) -> u64 {
        self.cycles.len() as u64
    }
}

fn run(woken: bool) -> Count {
    let m = Memory::new();
    let mut tx = m.publisher::<ActuatorCommand>(Channel::Command).unwrap();
    // three past the sink's last cycle: waiting when it says it is done
    for k in 0..53 {
        let mut c = ActuatorCommand::default();
        (c.header.cycle, c.header.sequence) = (k, k);
        tx.send(&c).unwrap();
    }
    let rx = m
        .subscriber::<ActuatorCommand>(Channel::Command, "logger", woken)
        .unwrap();
    let domain = format!("sink{}{woken}", std::process::id());
    let mut p = StageProcess::new(StageId::Logger, &domain, &ProcessOptions::default()).unwrap();
    let wiring = SinkWiring {
        woken,
        period: Duration::from_millis(1),
        drain_quiet: Duration::from_millis(10),
        drain_at_most: Duration::from_millis(100),
    };
    let mut sink = Count {
        last: 49,
        cycles: vec![],
        woken: 0,
    };
    assert_eq!(
        run_sink(&mut p, &rx, &wiring, &mut sink).unwrap(),
        Exit::Done
    );
    assert!(p.stats.cycles >= 50);
    sink
}

#[test]
fn woken_or_polled_a_sink_takes_every_sample_once_in_order() {
    let all: Vec<u64> = (0..53).collect();
    let woken = run(true);
    assert_eq!(woken.cycles, all, "the three after the last: drained");
    assert_eq!(
        woken.woken, 50,
        "lock-step: each sample wakes it, up to the last"
    );
    let polled = run(false);
    assert_eq!(polled.cycles, all);
    assert_eq!(polled.woken, 0, "real time: it reads the channel itself");
}
