//! The inner loop's watch over its two inputs — a pure state machine, no I/O, no clock: the
//! plant's cycle count is its time, so every rule is tested here to the cycle. The inner-loop
//! stage process books into it what it reads and flies what it says.
//!
//! The rules: without a setpoint for more than the setpoint deadline, hold level on the newest
//! estimate (commands flagged [`flags::STALE_INPUT`]); without a fresh (unflagged) estimate for
//! more than the estimate deadline, flag the commands [`flags::FAILSAFE`] too, which the
//! actuator side answers with its own failsafe; a setpoint ends the hold, and a later hold
//! starts its descent clock over. In lock-step there are no deadlines.

use protocol::flags;
use protocol::validate::{Checked, Gate, Limits};
use protocol::{ActuatorCommand, StateEstimate};
use runtime::Stats;
use runtime::stage::is_evaluation;

/// The inner loop's view of its two inputs, and what it flies when they go stale. Deadlines
/// count plant cycles (the newest sample of the estimator's input, read polled), like the
/// actuator side's watchdog: a plant that stalls (a simulator descheduled) trips nothing, a
/// stage that stops while the plant runs does.
pub struct InnerWatch {
    /// Newest admitted estimate.
    pub state: Option<StateEstimate>,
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
    gate: Gate,
    clock_gate: Gate,
    seq: Option<u64>,
}

impl InnerWatch {
    /// Nothing seen yet; deadlines (setpoint, estimate) in plant cycles, `None` in lock-step;
    /// the control rate, Hz.
    pub fn new(timeouts: Option<(u64, u64)>, rate_hz: f64) -> Self {
        Self {
            state: None,
            now: 0,
            fresh: 0,
            setpoint: 0,
            hold_since: None,
            timeouts,
            rate_hz,
            gate: Gate::new(),
            clock_gate: Gate::new(),
            seq: None,
        }
    }

    /// Books a setpoint of plant cycle `cycle`: the setpoint deadline and the hold start over.
    pub fn setpoint_at(&mut self, cycle: u64) {
        self.now = self.now.max(cycle);
        (self.setpoint, self.hold_since) = (self.now, None);
    }

    /// Books an estimate taken at `now_ns`; false if rejected.
    pub fn take(
        &mut self,
        stats: &mut Stats,
        s: &StateEstimate,
        lim: &Limits,
        now_ns: u64,
    ) -> bool {
        if !stats.admit(&mut self.gate, s, lim, now_ns) {
            return false;
        }
        if !is_evaluation(s) {
            stats.track_sequence(&mut self.seq, s.header.sequence);
            if !s.header.has(flags::STALE_INPUT) {
                self.fresh = self.fresh.max(s.header.cycle);
            }
            self.now = self.now.max(s.header.cycle);
        }
        self.state = Some(*s);
        true
    }

    /// Books a sample of the plant's clock.
    pub fn tick<T: Checked>(&mut self, stats: &mut Stats, s: &T, lim: &Limits, now_ns: u64) {
        if !is_evaluation(s) && stats.admit(&mut self.clock_gate, s, lim, now_ns) {
            self.now = self.now.max(s.header().cycle);
        }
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

    /// The level hold of the newest estimate once setpoints are past their deadline (flagged
    /// stale; and a failsafe request when the estimate is stale too).
    pub fn hold(&mut self, law: &config::FailsafeLaw) -> Option<ActuatorCommand> {
        let (sp_timeout, _) = self.timeouts?;
        if self.now.saturating_sub(self.setpoint) <= sp_timeout {
            return None;
        }
        let st = self.state?;
        let since = *self.hold_since.get_or_insert(self.now);
        let mut c = law.hold(&st, (self.now - since) as f64 / self.rate_hz);
        c.header.flags |= flags::STALE_INPUT;
        if self.estimate_stale(self.now) {
            c.header.flags |= flags::FAILSAFE;
        }
        Some(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{Header, Plain};

    /// Deadlines of these tests: setpoints 50 cycles, estimates 100 cycles, at 1 kHz.
    const SP: u64 = 50;
    const EST: u64 = 100;
    const RATE: f64 = 1000.0;

    fn law() -> config::FailsafeLaw {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/default.toml");
        config::FlightConfig::load(std::path::Path::new(path))
            .unwrap()
            .failsafe_law()
    }

    fn estimate(cycle: u64, flags: u32) -> StateEstimate {
        StateEstimate {
            header: Header {
                sequence: cycle,
                cycle,
                t: cycle as f64 / RATE,
                flags,
                ..Default::default()
            },
            position: [0.0, 0.0, 2.0],
            quaternion: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    /// A watch that saw estimates and setpoints up to cycle `k`, then only estimates (their
    /// flags `est_flags`) up to cycle `until`.
    fn setpoints_stop(k: u64, until: u64, est_flags: u32) -> (InnerWatch, Stats) {
        let (mut w, mut stats, lim) = (
            InnerWatch::new(Some((SP, EST)), RATE),
            Stats::default(),
            Limits::default(),
        );
        for c in 0..=until {
            assert!(w.take(
                &mut stats,
                &estimate(c, if c <= k { 0 } else { est_flags }),
                &lim,
                0
            ));
            if c <= k {
                w.setpoint_at(c);
            }
        }
        (w, stats)
    }

    #[test]
    fn the_level_hold_starts_the_cycle_after_the_setpoint_deadline() {
        let law = law();
        // the last setpoint at cycle 10: up to cycle 10 + 50 it is still in time
        let (mut w, _) = setpoints_stop(10, 10 + SP, 0);
        assert_eq!(w.hold(&law), None);
        let (mut w, _) = setpoints_stop(10, 10 + SP + 1, 0);
        let c = w.hold(&law).expect("past the deadline by one cycle");
        assert!(c.header.has(flags::STALE_INPUT));
        assert!(!c.header.has(flags::FAILSAFE), "the estimate is fresh");
        // the hold flies the failsafe law on the newest estimate, from its start
        let want = law.hold(&estimate(10 + SP + 1, 0), 0.0);
        assert_eq!(
            c.as_bytes(),
            {
                let mut w = want;
                w.header.flags |= flags::STALE_INPUT;
                w
            }
            .as_bytes()
        );
    }

    #[test]
    fn the_hold_clock_counts_cycles_from_the_hold_start_and_a_setpoint_starts_it_over() {
        let law = law();
        let (mut w, mut stats) = setpoints_stop(0, SP + 1, 0);
        let lim = Limits::default();
        assert!(w.hold(&law).is_some());
        // 700 cycles later the hold has run 0.7 s
        for c in SP + 2..=SP + 701 {
            w.take(&mut stats, &estimate(c, 0), &lim, 0);
        }
        let c = w.hold(&law).unwrap();
        let mut want = law.hold(&estimate(SP + 701, 0), 0.7);
        want.header.flags |= flags::STALE_INPUT;
        assert_eq!(c.as_bytes(), want.as_bytes());
        // a setpoint ends the hold; when they stop again, its clock starts from zero
        w.setpoint_at(SP + 701);
        assert_eq!(w.hold(&law), None);
        for c in SP + 702..=2 * SP + 702 {
            w.take(&mut stats, &estimate(c, 0), &lim, 0);
        }
        let c = w.hold(&law).unwrap();
        let mut want = law.hold(&estimate(2 * SP + 702, 0), 0.0);
        want.header.flags |= flags::STALE_INPUT;
        assert_eq!(c.as_bytes(), want.as_bytes());
    }

    #[test]
    fn stale_estimates_past_their_deadline_turn_the_hold_into_a_failsafe_request() {
        let law = law();
        // after cycle 10 every estimate comes flagged STALE_INPUT: none is fresh
        let (mut w, _) = setpoints_stop(10, 10 + EST, flags::STALE_INPUT);
        assert!(!w.estimate_stale(10 + EST));
        let c = w.hold(&law).unwrap();
        assert!(
            !c.header.has(flags::FAILSAFE),
            "still within the estimate deadline"
        );
        let (mut w, _) = setpoints_stop(10, 10 + EST + 1, flags::STALE_INPUT);
        assert!(w.estimate_stale(10 + EST + 1));
        let c = w.hold(&law).unwrap();
        assert!(c.header.has(flags::FAILSAFE) && c.header.has(flags::STALE_INPUT));
    }

    #[test]
    fn the_plants_clock_alone_advances_the_deadlines() {
        // the estimator stopped: its last estimate at cycle 10, the plant's clock runs on
        let law = law();
        let (mut w, mut stats) = setpoints_stop(10, 10, 0);
        let lim = Limits::default();
        for c in 11..=10 + EST + 1 {
            let mut tick = estimate(c, 0);
            tick.header.sequence = c;
            w.tick(&mut stats, &tick, &lim, 0);
        }
        assert!(w.estimate_stale(10 + EST + 1));
        let c = w.hold(&law).unwrap();
        assert!(c.header.has(flags::FAILSAFE));
        // on the last estimate it has, the one of cycle 10
        assert_eq!(c.header.cycle, 10);
    }

    #[test]
    fn a_rejected_estimate_changes_nothing_and_lock_step_never_holds() {
        let law = law();
        let (mut w, mut stats) = setpoints_stop(10, 20, 0);
        let lim = Limits::default();
        let mut bad = estimate(21, 0);
        bad.position[0] = f64::NAN;
        assert!(!w.take(&mut stats, &bad, &lim, 0));
        assert_eq!(w.state.unwrap().header.cycle, 20);
        assert_eq!(stats.rejected.iter().sum::<u64>(), 1);
        // lock-step: no deadlines, however long nothing comes
        let mut w = InnerWatch::new(None, RATE);
        for c in 0..10_000 {
            w.take(&mut stats, &estimate(c, flags::STALE_INPUT), &lim, 0);
        }
        assert_eq!(w.hold(&law), None);
        assert!(!w.estimate_stale(10_000));
    }
}
