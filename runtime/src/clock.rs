//! CLOCK_MONOTONIC time and absolute sleeps (`clock_nanosleep` with TIMER_ABSTIME: a periodic
//! loop on absolute deadlines does not drift, unlike relative sleeps or WaitSet intervals,
//! which were measured at ~900 Hz for 1 kHz here).

/// CLOCK_MONOTONIC, ns.
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// CPU time this process has used (user + system, all threads), ns.
pub fn process_cpu_ns() -> u64 {
    clock_ns(libc::CLOCK_PROCESS_CPUTIME_ID)
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec; both clocks used here always exist on Linux.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (returns at once if it has).
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// The time a stage loop runs on: the machine's CLOCK_MONOTONIC, or a test's manual clock.
/// The runtime reads every time through it (a stage's wake-ups, deadlines, stamps, injected
/// delays), so the same loop runs in real time or, on the in-memory transport, to the
/// nanosecond in a test with no sleep.
#[derive(Clone, Debug, Default)]
pub enum Clock {
    /// CLOCK_MONOTONIC; sleeps are real.
    #[default]
    Monotonic,
    /// A test's time: it moves only when a sleep or a wait moves it (shared by clones).
    Manual(std::rc::Rc<std::cell::Cell<u64>>),
}

impl Clock {
    /// A manual clock at `start_ns`.
    pub fn manual(start_ns: u64) -> Self {
        Clock::Manual(std::rc::Rc::new(std::cell::Cell::new(start_ns)))
    }

    /// Now, ns.
    #[inline]
    pub fn now_ns(&self) -> u64 {
        match self {
            Clock::Monotonic => monotonic_ns(),
            Clock::Manual(t) => t.get(),
        }
    }

    /// Sleeps until `deadline_ns` (a manual clock jumps there; never backwards).
    #[inline]
    pub fn sleep_until_ns(&self, deadline_ns: u64) {
        match self {
            Clock::Monotonic => sleep_until_ns(deadline_ns),
            Clock::Manual(t) => t.set(t.get().max(deadline_ns)),
        }
    }

    /// True for a manual clock (a busy-wait on it would never end).
    pub fn is_manual(&self) -> bool {
        matches!(self, Clock::Manual(_))
    }
}

#[cfg(test)]
mod clock_tests {
    use super::*;

    #[test]
    fn a_manual_clock_moves_only_forward_and_only_when_slept_on() {
        let c = Clock::manual(5);
        let d = c.clone();
        assert_eq!(c.now_ns(), 5);
        d.sleep_until_ns(1_000);
        assert_eq!(c.now_ns(), 1_000, "clones share the time");
        c.sleep_until_ns(10);
        assert_eq!(c.now_ns(), 1_000, "never backwards");
        let m = Clock::Monotonic;
        let t = m.now_ns();
        m.sleep_until_ns(t + 1_000_000);
        assert!(m.now_ns() >= t + 1_000_000);
    }
}
