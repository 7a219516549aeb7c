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

/// A stage triggered by one input and paired with a second, read beside it (polled: its
/// publisher does not wake this stage) — the inner loop, triggered by the setpoint of cycle k
/// and paired with the estimate of cycle k. Its math is [`Paired::step`]; the hooks are its
/// policy (the inner loop's watch and hold), each a no-op unless the stage has one.
pub trait Paired {
    /// The input that triggers a cycle.
    type Trigger: Sample + Payload + Checked;
    /// The input paired with it: the newest admitted sample, of the trigger's cycle if it came.
    type Side: Sample + Payload + Checked + Default;
    /// What the stage publishes.
    type Output: Payload + Plain + Checked;
    /// Called once before the first cycle.
    fn start(&mut self) {}
    /// One cycle, on a trigger and its side sample.
    fn step(&mut self, trigger: &Self::Trigger, side: &Self::Side) -> Self::Output;
    /// A lock-step evaluation: the output without advancing the stage.
    fn evaluate(&self, trigger: &Self::Trigger, side: &Self::Side) -> Self::Output;
    /// An admitted trigger of plant cycle `cycle` is about to be stepped.
    fn triggered(&mut self, _cycle: u64) {}
    /// An admitted side sample (evaluations included).
    fn side(&mut self, _s: &Self::Side) {}
    /// An admitted sample of the plant's clock (not an evaluation) at `cycle`.
    fn time(&mut self, _cycle: u64) {}
    /// Last word on a stepped output of plant cycle `cycle`, before it is published.
    fn finish(&self, _out: &mut Self::Output, _cycle: u64) {}
    /// What to publish instead while triggers are missing or rejected (the newest side sample
    /// given), with the plant cycle it answers; none: nothing.
    fn hold(&mut self, _side: Option<&Self::Side>) -> Option<(Self::Output, u64)> {
        None
    }
    /// Called once after the last cycle.
    fn stop(&mut self) {}
}

/// How a [`Paired`] stage is wired into the flight.
#[derive(Clone, Copy, Debug)]
pub struct PairedWiring<'a> {
    /// The channel that triggers it.
    pub trigger: Channel,
    /// The channel paired with it.
    pub side: Channel,
    /// The channel whose cycles are the plant's time (polled, for the stage's deadlines).
    pub clock: Channel,
    /// The channel it publishes.
    pub output: Channel,
    /// Whether each input wakes the stage (lock-step: every one; real time: the trigger).
    pub woken: [bool; 3],
    /// How it waits for its trigger.
    pub wait: WaitPolicy,
    /// While no trigger comes: when [`Paired::hold`] is asked (none in lock-step).
    pub idle: Option<crate::Idle>,
    /// The value ranges of the validation gates.
    pub limits: Limits,
    /// The flight's last cycle.
    pub last_cycle: u64,
    /// Faults to inject into its output.
    pub faults: &'a [Fault],
}

/// The inputs of a [`Paired`] stage as the runtime reads them: each through its own gate,
/// the side's sequence tracked, its newest sample kept.
struct PairedInputs<'a, X: Transport, S: Paired, C: Sample + Payload + Checked> {
    side_rx: X::Rx<S::Side>,
    clock_rx: X::Rx<C>,
    side_gate: Gate,
    clock_gate: Gate,
    side_seq: Option<u64>,
    newest: Option<S::Side>,
    limits: &'a Limits,
}

impl<X: Transport, S: Paired, C: Sample + Payload + Checked> PairedInputs<'_, X, S, C> {
    /// Books every side sample waiting, or (`before`) those until one of that cycle.
    fn take_side(
        &mut self,
        stage: &mut S,
        stats: &mut Stats,
        now: u64,
        before: Option<u64>,
    ) -> Result<(), RuntimeError> {
        use crate::transport::Subscribe;
        while before.is_none_or(|k| self.newest.is_none_or(|s| s.header().cycle < k)) {
            let Some(s) = self.side_rx.try_next()? else {
                break;
            };
            if !stats.admit(&mut self.side_gate, &s, self.limits, now) {
                continue;
            }
            if !is_evaluation(&s) {
                stats.track_sequence(&mut self.side_seq, s.header().sequence);
            }
            stage.side(&s);
            self.newest = Some(s);
        }
        Ok(())
    }

    /// Books every sample of the plant's clock waiting.
    fn take_clock(
        &mut self,
        stage: &mut S,
        stats: &mut Stats,
        now: u64,
    ) -> Result<(), RuntimeError> {
        use crate::transport::Subscribe;
        while let Some(c) = self.clock_rx.try_next()? {
            if !is_evaluation(&c) && stats.admit(&mut self.clock_gate, &c, self.limits, now) {
                stage.time(c.header().cycle);
            }
        }
        Ok(())
    }
}

/// Runs the paired stage `stage` as the process `p` on transport `x`, wired by `w`, until the
/// last cycle or a signal. Per trigger: validated (a rejected one is answered as a missing
/// one, by the hold), a lock-step evaluation answered on the newest side sample, else its
/// sequence tracked, the side read up to the trigger's cycle (none yet: the trigger is
/// dropped), the output flagged [`flags::STALE_INPUT`] when the side sample is of another
/// cycle or the trigger was stale, stamped and published; the plant's clock is read after the
/// output is out. While no trigger comes ([`PairedWiring::idle`]) the stage's hold is flown,
/// and ends the work at the flight's last plant cycle as a trigger of that cycle would.
pub fn run_paired<S, C, X: Transport>(
    p: &mut StageProcess,
    x: &X,
    w: &PairedWiring,
    mut stage: S,
) -> Result<Exit, RuntimeError>
where
    S: Paired,
    C: Sample + Payload + Checked,
{
    let me = p.id.name();
    let triggers: X::Rx<S::Trigger> = x.subscriber(w.trigger, me, w.woken[0])?;
    let limits = w.limits;
    let mut inputs = PairedInputs::<X, S, C> {
        side_rx: x.subscriber(w.side, me, w.woken[1])?,
        clock_rx: x.subscriber(w.clock, me, w.woken[2])?,
        side_gate: Gate::new(),
        clock_gate: Gate::new(),
        side_seq: None,
        newest: None,
        limits: &limits,
    };
    let clock = p.clock.clone();
    let mut tx = Outlet::new(x.publisher::<S::Output>(w.output)?, p.id, w.faults, limits)
        .with_clock(clock.clone());
    let last = w.last_cycle;
    let (mut seq, mut gate) = (None, Gate::new());
    // the loop's two callbacks share the stage, its inputs and its outlet
    let shared = std::cell::RefCell::new((&mut stage, &mut inputs, &mut tx));
    let hold = |stats: &mut Stats, now: u64| -> Result<Flow, RuntimeError> {
        let (stage, inputs, tx) = &mut *shared.borrow_mut();
        inputs.take_clock(stage, stats, now)?;
        inputs.take_side(stage, stats, now, None)?;
        if let Some((out, cycle)) = stage.hold(inputs.newest.as_ref()) {
            let input_ns = out.header().publish_time_ns;
            tx.send(&stamp(out, input_ns, now, &clock))?;
            if cycle >= last {
                return Ok(Flow::Done);
            }
        }
        Ok(Flow::Continue)
    };
    shared.borrow_mut().0.start();
    let on_trigger = |stats: &mut Stats, t: &S::Trigger, wake: u64| -> Result<Flow, RuntimeError> {
        let input_ns = t.header().publish_time_ns;
        if !stats.admit(&mut gate, t, &limits, wake) {
            return hold(stats, wake);
        }
        let (stage, inputs, tx) = &mut *shared.borrow_mut();
        if is_evaluation(t) {
            inputs.take_clock(stage, stats, wake)?;
            // lock-step: the newest side sample is the one this evaluation was made from
            inputs.take_side(stage, stats, wake, None)?;
            let out = stage.evaluate(t, &inputs.newest.unwrap_or_default());
            tx.send(&stamp(out, input_ns, wake, &clock))?;
            return Ok(Flow::Continue);
        }
        stats.track_sequence(&mut seq, t.header().sequence);
        let k = t.header().cycle;
        stage.triggered(k);
        // the side sample of this cycle was published before its trigger
        inputs.take_side(stage, stats, wake, Some(k))?;
        let Some(side) = inputs.newest else {
            stats.dropped += 1;
            return Ok(Flow::Continue);
        };
        let mut out = stage.step(t, &side);
        if side.header().cycle != k || t.header().has(flags::STALE_INPUT) {
            out.header_mut().flags |= flags::STALE_INPUT;
        }
        stage.finish(&mut out, k);
        tx.send(&stamp(out, input_ns, wake, &clock))?;
        // the plant's clock only times the deadlines: read after the output is out, a cold
        // shared-memory read less between trigger and output
        inputs.take_clock(stage, stats, wake)?;
        Ok(step_done(stats, wake, k, last, &clock))
    };
    let exit = p.run_on_or_idle(&triggers, w.wait, w.idle, on_trigger, hold)?;
    shared.borrow_mut().0.stop();
    Ok(exit)
}
