//! The inner loop's watch over its two inputs — a pure state machine, no I/O, no clock: the
//! plant's cycle count is its time, so every rule is tested to the cycle
//! (`stages/tests/watch.rs`: the crate's lib and bin are not compiled a second time as test
//! harnesses). The inner-loop stage ([`crate::inner`]) books into it what the runtime admits
//! and flies what it says.
//!
//! The rules: without a setpoint for more than the setpoint deadline, hold level on the newest
//! estimate (commands flagged [`flags::STALE_INPUT`]); without a fresh (unflagged) estimate for
//! more than the estimate deadline, flag the commands [`flags::FAILSAFE`] too, which the
//! actuator side answers with its own failsafe; a setpoint ends the hold, and a later hold
//! starts its descent clock over. In lock-step there are no deadlines.

use protocol::flags;
use protocol::{ActuatorCommand, StateEstimate};
use runtime::stage::is_evaluation;

/// The inner loop's view of its two inputs, and what it flies when they go stale. Deadlines
/// count plant cycles (the newest sample of the estimator's input, read polled), like the
/// actuator side's watchdog: a plant that stalls (a simulator descheduled) trips nothing, a
/// stage that stops while the plant runs does.
pub struct InnerWatch {
    /// Newest plant cycle seen.
    now: u64,
    /// Cycle of the newest admitted, unflagged estimate.
    fresh: u64,
    /// Plant cycle at which the newest admitted setpoint arrived.
    setpoint: u64,
    /// Plant cycle at which the level hold began.
    hold_since: Option<u64>,
    /// Deadlines (setpoint, estimate), cycles; `None` in lock-step (nothing can be late).
    timeouts: Option<(u64, u64)>,
    rate_hz: f64,
}

impl InnerWatch {
    /// Nothing seen yet; deadlines (setpoint, estimate) in plant cycles, `None` in lock-step;
    /// the control rate, Hz.
    pub fn new(timeouts: Option<(u64, u64)>, rate_hz: f64) -> Self {
        Self {
            now: 0,
            fresh: 0,
            setpoint: 0,
            hold_since: None,
            timeouts,
            rate_hz,
        }
    }

    /// Books a setpoint of plant cycle `cycle`: the setpoint deadline and the hold start over.
    pub fn setpoint_at(&mut self, cycle: u64) {
        self.now = self.now.max(cycle);
        (self.setpoint, self.hold_since) = (self.now, None);
    }

    /// Books an admitted estimate (the runtime validated it; an evaluation moves no clock).
    pub fn take(&mut self, s: &StateEstimate) {
        if !is_evaluation(s) {
            if !s.header.has(flags::STALE_INPUT) {
                self.fresh = self.fresh.max(s.header.cycle);
            }
            self.now = self.now.max(s.header.cycle);
        }
    }

    /// Books an admitted sample of the plant's clock, of plant cycle `cycle`.
    pub fn tick(&mut self, cycle: u64) {
        self.now = self.now.max(cycle);
    }

    /// The newest plant cycle seen.
    pub fn plant_cycle(&self) -> u64 {
        self.now
    }

    /// The estimate is past its deadline at plant cycle `at`.
    pub fn estimate_stale(&self, at: u64) -> bool {
        self.timeouts
            .is_some_and(|(_, e)| at.saturating_sub(self.fresh) > e)
    }

    /// The level hold of `state`, the newest estimate, once setpoints are past their deadline
    /// (flagged stale; and a failsafe request when the estimate is stale too).
    pub fn hold(
        &mut self,
        law: &config::FailsafeLaw,
        state: Option<&StateEstimate>,
    ) -> Option<ActuatorCommand> {
        let (sp_timeout, _) = self.timeouts?;
        if self.now.saturating_sub(self.setpoint) <= sp_timeout {
            return None;
        }
        let st = *state?;
        let since = *self.hold_since.get_or_insert(self.now);
        let mut c = law.hold(&st, (self.now - since) as f64 / self.rate_hz);
        c.header.flags |= flags::STALE_INPUT;
        if self.estimate_stale(self.now) {
            c.header.flags |= flags::FAILSAFE;
        }
        Some(c)
    }
}
