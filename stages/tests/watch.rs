//! The inner loop's watch (`stages::watch::InnerWatch`), rule by rule, to the cycle.

use protocol::StateEstimate;
use protocol::flags;
use protocol::{Header, Plain};
use stages::watch::InnerWatch;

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

/// A watch with the newest estimate it was given (the runtime keeps it; the hold flies it).
struct Fed {
    w: InnerWatch,
    state: Option<StateEstimate>,
}

impl Fed {
    fn take(&mut self, s: StateEstimate) {
        self.w.take(&s);
        self.state = Some(s);
    }

    fn hold(&mut self, law: &config::FailsafeLaw) -> Option<protocol::ActuatorCommand> {
        self.w.hold(law, self.state.as_ref())
    }
}

/// A watch that saw estimates and setpoints up to cycle `k`, then only estimates (their
/// flags `est_flags`) up to cycle `until`.
fn setpoints_stop(k: u64, until: u64, est_flags: u32) -> Fed {
    let mut f = Fed {
        w: InnerWatch::new(Some((SP, EST)), RATE),
        state: None,
    };
    for c in 0..=until {
        f.take(estimate(c, if c <= k { 0 } else { est_flags }));
        if c <= k {
            f.w.setpoint_at(c);
        }
    }
    f
}

#[test]
fn the_level_hold_starts_the_cycle_after_the_setpoint_deadline() {
    let law = law();
    // the last setpoint at cycle 10: up to cycle 10 + 50 it is still in time
    let mut w = setpoints_stop(10, 10 + SP, 0);
    assert_eq!(w.hold(&law), None);
    let mut w = setpoints_stop(10, 10 + SP + 1, 0);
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
    let mut w = setpoints_stop(0, SP + 1, 0);
    assert!(w.hold(&law).is_some());
    // 700 cycles later the hold has run 0.7 s
    for c in SP + 2..=SP + 701 {
        w.take(estimate(c, 0));
    }
    let c = w.hold(&law).unwrap();
    let mut want = law.hold(&estimate(SP + 701, 0), 0.7);
    want.header.flags |= flags::STALE_INPUT;
    assert_eq!(c.as_bytes(), want.as_bytes());
    // a setpoint ends the hold; when they stop again, its clock starts from zero
    w.w.setpoint_at(SP + 701);
    assert_eq!(w.hold(&law), None);
    for c in SP + 702..=2 * SP + 702 {
        w.take(estimate(c, 0));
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
    let mut w = setpoints_stop(10, 10 + EST, flags::STALE_INPUT);
    assert!(!w.w.estimate_stale(10 + EST));
    let c = w.hold(&law).unwrap();
    assert!(
        !c.header.has(flags::FAILSAFE),
        "still within the estimate deadline"
    );
    let mut w = setpoints_stop(10, 10 + EST + 1, flags::STALE_INPUT);
    assert!(w.w.estimate_stale(10 + EST + 1));
    let c = w.hold(&law).unwrap();
    assert!(c.header.has(flags::FAILSAFE) && c.header.has(flags::STALE_INPUT));
}

#[test]
fn the_plants_clock_alone_advances_the_deadlines() {
    // the estimator stopped: its last estimate at cycle 10, the plant's clock runs on
    let law = law();
    let mut w = setpoints_stop(10, 10, 0);
    for c in 11..=10 + EST + 1 {
        w.w.tick(c);
    }
    assert!(w.w.estimate_stale(10 + EST + 1));
    let c = w.hold(&law).unwrap();
    assert!(c.header.has(flags::FAILSAFE));
    // on the last estimate it has, the one of cycle 10
    assert_eq!(c.header.cycle, 10);
}

#[test]
fn lock_step_never_holds() {
    // no deadlines, however long nothing comes (a rejected estimate is the runtime's: see
    // `a_rejected_estimate_is_counted_and_the_command_pairs_with_the_one_before`)
    let law = law();
    let mut w = Fed {
        w: InnerWatch::new(None, RATE),
        state: None,
    };
    for c in 0..10_000 {
        w.take(estimate(c, flags::STALE_INPUT));
    }
    assert_eq!(w.hold(&law), None);
    assert!(!w.w.estimate_stale(10_000));
}
