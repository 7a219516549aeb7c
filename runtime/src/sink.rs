//! The loop of a polled reader — the logger, a monitor — owned by the runtime: a [`Sink`]
//! reads what is waiting when polled; this polls it on the schedule (real time: every period,
//! never woken per sample, a wake-up per sample costing the control stages more than anything
//! in their cycle; lock-step: woken by every sample of one channel, which otherwise overflows
//! between polls), beats, ends when the sink says its work is done or on a signal, and then
//! keeps polling until nothing new has come for a while — what the stages published before
//! they stopped is still in the buffers (after the flight's last cycle: a side channel's last
//! sample, the stages' final heartbeats).

use crate::transport::{Subscribe, WaitPolicy};
use crate::{Exit, Flow, Payload, RuntimeError, StageProcess, Stats};
use protocol::Sample;
use std::time::{Duration, Instant};

/// A polled reader.
pub trait Sink {
    /// The channel's sample that wakes it in lock-step.
    type Wake: Sample + Payload;
    /// One sample of the waking channel (lock-step: each, as it comes).
    fn woken(&mut self, s: &Self::Wake);
    /// Takes everything waiting; `wake` is the waking channel's subscriber when the loop is
    /// not woken by it (real time, the drain): the sink reads it too. [`Flow::Done`] once its
    /// work is.
    fn poll<R: Subscribe<Self::Wake>>(
        &mut self,
        stats: &mut Stats,
        wake: Option<&R>,
    ) -> Result<Flow, RuntimeError>;
    /// Samples taken so far: the drain at the end stops once it stands still.
    fn taken(&self) -> u64;
}

/// How a sink is polled.
#[derive(Clone, Copy, Debug)]
pub struct SinkWiring {
    /// Woken by every sample of the waking channel (lock-step), or polled every `period`.
    pub woken: bool,
    /// The poll period (also the drain's).
    pub period: Duration,
    /// At the end: the drain stops once nothing has come for this long …
    pub drain_quiet: Duration,
    /// … and after this long at most.
    pub drain_at_most: Duration,
}

/// Runs `sink` as the process `p`, `wake` its waking channel, until its work is done or a
/// signal, then drains it (see the module).
pub fn run_sink<S: Sink, R: Subscribe<S::Wake>>(
    p: &mut StageProcess,
    wake: &R,
    w: &SinkWiring,
    sink: &mut S,
) -> Result<Exit, RuntimeError> {
    let exit = if w.woken {
        p.run_on(wake, WaitPolicy::Block, |stats, s, _| {
            sink.woken(s);
            sink.poll::<R>(stats, None)
        })?
    } else {
        p.run_every(w.period, |stats| sink.poll(stats, Some(wake)))?
    };
    {
        let mut stats = Stats::default();
        let (since, mut quiet_since) = (Instant::now(), Instant::now());
        let mut seen = sink.taken();
        while since.elapsed() < w.drain_at_most && quiet_since.elapsed() < w.drain_quiet {
            sink.poll(&mut stats, Some(wake))?;
            if sink.taken() != seen {
                (seen, quiet_since) = (sink.taken(), Instant::now());
            }
            std::thread::sleep(w.period);
        }
    }
    Ok(exit)
}
