//! The source role: a periodic stage that starts each cycle — the plant, a camera, a vehicle
//! bridge in the plant's place. The runtime owns its loop ([`run_source`]): the absolute
//! schedule (no drift), what a late wake-up does ([`Late`]), the heartbeats, the end after
//! the last tick or on a signal. The source keeps only what one tick does.

use crate::{Exit, Flow, Late, RuntimeError, StageProcess, Stats, Tick};

/// A periodic source.
pub trait Source {
    /// Its error (a driver's may be richer than the runtime's).
    type Error: From<RuntimeError>;

    /// Tick `t`: read what arrived since the last, publish what is due, count in `stats`.
    fn tick(&mut self, stats: &mut Stats, t: Tick) -> Result<Flow, Self::Error>;
}

/// When a source ticks.
#[derive(Clone, Debug)]
pub struct Schedule {
    /// Tick 0's time, ns of the stage's clock.
    pub start_ns: u64,
    /// The period, ns.
    pub period_ns: u64,
    /// The ticks to run (the flight's cycles).
    pub ticks: std::ops::RangeInclusive<u64>,
    /// What a tick woken more than a period late does.
    pub late: Late,
}

/// Runs `source` as the process `p` on `schedule` until its last tick, [`Flow::Done`] or a
/// signal.
pub fn run_source<S: Source>(
    p: &mut StageProcess,
    schedule: &Schedule,
    source: &mut S,
) -> Result<Exit, S::Error> {
    let Schedule {
        start_ns,
        period_ns,
        ref ticks,
        late,
    } = *schedule;
    p.run_ticks(start_ns, period_ns, ticks.clone(), late, |stats, t| {
        source.tick(stats, t)
    })
}
