//! The loop of a one-input stage, owned by the runtime: a stage is a [`Stage`] (its math and
//! what it answers), and this does the rest — takes every sample of its triggering input in
//! order, validates it (a rejected one gives no output: downstream keeps its last good input
//! until its own deadline), answers lock-step evaluations without stepping, tracks sequence
//! numbers (gaps are counted) and numbers its outputs, flags the output [`flags::STALE_INPUT`] when the input was or
//! when cycles were missing just before it (the stage does not extrapolate), stamps the timing
//! fields and the stage's id, publishes through the [`Outlet`] (never a non-finite value; fault injection), beats,
//! and ends on the flight's last cycle or a signal. The built-in estimator and outer loop run
//! on it, and so does the driver template.

use crate::Payload;
use crate::clock::Clock;
use crate::inject::{Fault, Outlet, Plain};
use crate::transport::{Publish, Transport, WaitPolicy};
use crate::{Exit, Flow, RuntimeError, StageProcess, Stats};
use protocol::Channel;
use protocol::validate::{Checked, Gate, Limits};
use protocol::{Sample, Stage, flags};

/// How a one-input stage is wired into the flight.
#[derive(Clone, Copy, Debug)]
pub struct OneInput<'a> {
    /// The channel that triggers it.
    pub input: Channel,
    /// The channel it publishes.
    pub output: Channel,
    /// How it waits for its input.
    pub wait: WaitPolicy,
    /// The value ranges of the validation gate.
    pub limits: Limits,
    /// The flight's last cycle: the stage ends after its output for it.
    pub last_cycle: u64,
    /// Faults to inject into its output.
    pub faults: &'a [Fault],
}

/// True for a lock-step evaluation (an RK4 stage): answered, never stepped.
pub fn is_evaluation<T: Sample>(s: &T) -> bool {
    s.header().flags & flags::EVALUATION != 0
}

/// Stamps the timing fields of an output made from an input published at `input_ns` and taken
/// at `wake_ns`, published now by `clock`.
pub fn stamp<T: Sample>(mut s: T, input_ns: u64, wake_ns: u64, clock: &Clock) -> T {
    let h = s.header_mut();
    h.scheduled_time_ns = input_ns;
    h.wake_time_ns = wake_ns;
    h.publish_time_ns = clock.now_ns();
    s
}

/// Books a finished cycle taken at `t0` (its step time), and says whether it was the last.
pub fn step_done(stats: &mut Stats, t0: u64, cycle: u64, last: u64, clock: &Clock) -> Flow {
    stats.cycles += 1;
    stats.max_step_ns = stats.max_step_ns.max(clock.now_ns().saturating_sub(t0));
    if cycle >= last {
        Flow::Done
    } else {
        Flow::Continue
    }
}

/// Runs `stage` as the process `p` on transport `x`, wired by `w`, until the last cycle or a
/// signal: every admitted input gives one output.
pub fn run_one_input<S, X: Transport>(
    p: &mut StageProcess,
    x: &X,
    w: &OneInput,
    mut stage: S,
) -> Result<Exit, RuntimeError>
where
    S: Stage,
    S::Input: Sample + Payload + Checked,
    S::Output: Payload + Plain + Checked,
{
    let rx: X::Rx<S::Input> = x.subscriber(w.input, p.id.name(), true)?;
    let limits = w.limits;
    let clock = p.clock.clone();
    let mut tx = Outlet::new(x.publisher::<S::Output>(w.output)?, p.id, w.faults, limits)
        .with_clock(clock.clone());
    let last = w.last_cycle;
    let mut seq = None;
    let mut gate = Gate::new();
    let mut last_cycle: Option<u64> = None;
    // the runtime numbers what the stage publishes: 0, 1, 2 … per stepped output
    let mut sequence = 0u64;
    let id = p.id.wire();
    stage.start();
    let exit = p.run_on(&rx, w.wait, |stats, s, wake| {
        let input_ns = s.header().publish_time_ns;
        if !stats.admit(&mut gate, s, &limits, wake) {
            return Ok(Flow::Continue);
        }
        if is_evaluation(s) {
            let mut o = stage.evaluate(s);
            o.header_mut().flags |= flags::EVALUATION;
            // an evaluation carries the number the next step will: it repeats, never advances
            (o.header_mut().stage, o.header_mut().sequence) = (id, sequence);
            tx.send(&stamp(o, input_ns, wake, &clock))?;
            return Ok(Flow::Continue);
        }
        stats.track_sequence(&mut seq, s.header().sequence);
        let k = s.header().cycle;
        let gap = last_cycle.is_some_and(|c| k > c + 1);
        last_cycle = Some(k);
        let mut out = stage.step(s);
        (out.header_mut().stage, out.header_mut().sequence) = (id, sequence);
        sequence += 1;
        if gap || s.header().has(flags::STALE_INPUT) {
            out.header_mut().flags |= flags::STALE_INPUT;
        }
        tx.send(&stamp(out, input_ns, wake, &clock))?;
        Ok(step_done(stats, wake, k, last, &clock))
    })?;
    stage.stop();
    Ok(exit)
}
