//! The actuator side's command watchdog: a command older than the deadline, one flagged
//! [`flags::FAILSAFE`] by the inner loop, or one that is not finite is never applied; the
//! plant (or the hardware driver in its place) flies its own failsafe instead: latched until
//! the end of the flight, or, when configured, released after a stretch of fresh, valid,
//! unflagged commands (a restarted stage taking the vehicle back).

use protocol::{ActuatorCommand, flags};

/// Why the failsafe engaged.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reason {
    /// No command for the deadline.
    StaleCommand,
    /// The inner loop asked for it (its state estimate went stale).
    Requested,
    /// The newest command held NaN or infinity.
    InvalidCommand,
}

impl Reason {
    /// Name for logs.
    pub fn name(self) -> &'static str {
        match self {
            Reason::StaleCommand => "stale command",
            Reason::Requested => "requested by the inner loop",
            Reason::InvalidCommand => "invalid command",
        }
    }
}

/// When and why the failsafe engaged.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Engaged {
    /// Cycle of engagement.
    pub cycle: u64,
    /// Why.
    pub reason: Reason,
}

/// True when every number of `c` is finite.
pub fn command_is_finite(c: &ActuatorCommand) -> bool {
    c.tau_tilde
        .iter()
        .chain(&c.tau)
        .chain(&c.torque_body)
        .chain(&c.force_body)
        .chain(&c.rotor_speeds)
        .all(|v| v.is_finite())
}

/// The watchdog.
#[derive(Clone, Copy, Debug)]
pub struct Watchdog {
    timeout_ticks: u64,
    engaged: Option<Engaged>,
    /// Release the failsafe after this many ticks of good commands (`None`: latched).
    release_ticks: Option<u64>,
    /// Since when the commands are good again, while engaged.
    good_since: Option<u64>,
}

impl Watchdog {
    /// A watchdog that accepts a command at most `timeout_ticks` cycles old.
    pub fn new(timeout_ticks: u64) -> Self {
        Self {
            timeout_ticks,
            engaged: None,
            release_ticks: None,
            good_since: None,
        }
    }

    /// The same watchdog, releasing the failsafe after `ticks` consecutive ticks whose newest
    /// command is on time (of the previous cycle), finite and not flagged.
    pub fn releasing_after(mut self, ticks: u64) -> Self {
        self.release_ticks = Some(ticks);
        self
    }

    /// Whether `latest` at tick `k` is a good command: on time, finite, not a request.
    fn good(k: u64, latest: &ActuatorCommand) -> bool {
        latest.header.cycle + 1 >= k
            && command_is_finite(latest)
            && !latest.header.has(flags::FAILSAFE)
    }

    /// The engagement, if any.
    pub fn engaged(&self) -> Option<Engaged> {
        self.engaged
    }

    /// At tick `k` with the newest command `latest` (of cycle ≤ k − 1 when on time): whether
    /// the failsafe flies this period.
    pub fn check(&mut self, k: u64, latest: &ActuatorCommand) -> Option<Engaged> {
        if self.engaged.is_none() {
            let reason = if !command_is_finite(latest) {
                Some(Reason::InvalidCommand)
            } else if latest.header.has(flags::FAILSAFE) {
                Some(Reason::Requested)
            } else if latest.header.cycle + self.timeout_ticks < k {
                Some(Reason::StaleCommand)
            } else {
                None
            };
            self.engaged = reason.map(|reason| Engaged { cycle: k, reason });
            self.good_since = None;
        } else if let Some(n) = self.release_ticks {
            if Self::good(k, latest) {
                let since = *self.good_since.get_or_insert(k);
                if k - since >= n {
                    self.engaged = None;
                    self.good_since = None;
                }
            } else {
                self.good_since = None;
            }
        }
        self.engaged
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::Header;

    fn cmd(cycle: u64) -> ActuatorCommand {
        ActuatorCommand {
            header: Header {
                cycle,
                ..Default::default()
            },
            ..Default::default()
        }
    }

    #[test]
    fn engages_one_tick_past_the_deadline_and_latches() {
        let mut w = Watchdog::new(50);
        // the command of cycle 9 is fresh at tick 10 and still acceptable at tick 59
        assert_eq!(w.check(10, &cmd(9)), None);
        assert_eq!(w.check(59, &cmd(9)), None);
        let e = w.check(60, &cmd(9)).unwrap();
        assert_eq!((e.cycle, e.reason), (60, Reason::StaleCommand));
        // a fresh command does not release it
        assert_eq!(w.check(61, &cmd(60)), Some(e));
    }

    #[test]
    fn a_releasing_watchdog_lets_go_after_a_stretch_of_good_commands_only() {
        let mut w = Watchdog::new(50).releasing_after(100);
        let e = w.check(60, &cmd(9)).unwrap();
        // good from tick 61; a late one at 120 restarts the count
        for k in 61..120 {
            assert_eq!(w.check(k, &cmd(k - 1)), Some(e));
        }
        assert_eq!(w.check(120, &cmd(100)), Some(e));
        let mut flagged = cmd(121);
        flagged.header.flags = flags::FAILSAFE;
        assert_eq!(w.check(122, &flagged), Some(e));
        for k in 123..223 {
            assert_eq!(w.check(k, &cmd(k - 1)), Some(e), "tick {k}");
        }
        assert_eq!(w.check(223, &cmd(222)), None);
        // and engages again on the next stale command
        assert_eq!(w.check(300, &cmd(222)).unwrap().cycle, 300);
    }

    #[test]
    fn a_requested_or_invalid_command_engages_at_once() {
        let mut w = Watchdog::new(50);
        let mut c = cmd(3);
        c.header.flags = flags::FAILSAFE;
        assert_eq!(w.check(4, &c).unwrap().reason, Reason::Requested);
        let mut w = Watchdog::new(50);
        let mut c = cmd(3);
        c.rotor_speeds[2] = f64::NAN;
        assert_eq!(w.check(4, &c).unwrap().reason, Reason::InvalidCommand);
    }
}
