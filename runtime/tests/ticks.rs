//! The runtime's periodic loop on a manual clock: absolute ticks, and what a late tick does —
//! a simulator catches up tick by tick, a driver skips to the newest tick due.

use protocol::StageId;
use runtime::clock::Clock;
use runtime::{Exit, Flow, Late, ProcessOptions, RuntimeError, StageProcess, Tick};

const P: u64 = 1_000_000;

/// Ticks 0..=20 from t = 1 s; at tick 3 the stage stalls for 10.5 periods. The ticks handled.
fn run(late: Late, name: &str) -> (Vec<Tick>, u64) {
    let clock = Clock::manual(1_000_000_000);
    let domain = format!("ticks{}{name}", std::process::id());
    let mut p = StageProcess::new(StageId::Plant, &domain, &ProcessOptions::default())
        .unwrap()
        .with_clock(clock.clone());
    let start = clock.now_ns();
    let mut seen = Vec::new();
    let exit = p
        .run_ticks(
            start,
            P,
            0..=20,
            late,
            |_, t| -> Result<Flow, RuntimeError> {
                seen.push(t);
                if t.k == 3 {
                    clock.sleep_until_ns(clock.now_ns() + 10 * P + P / 2);
                }
                Ok(Flow::Continue)
            },
        )
        .unwrap();
    assert_eq!(exit, Exit::Done);
    (seen, p.stats.overruns)
}

#[test]
fn ticks_are_on_an_absolute_schedule_and_a_simulator_catches_up_every_one() {
    let (seen, overruns) = run(Late::CatchUp, "up");
    assert_eq!(
        seen.iter().map(|t| t.k).collect::<Vec<_>>(),
        (0..=20).collect::<Vec<_>>()
    );
    for t in &seen {
        assert_eq!(t.deadline_ns, 1_000_000_000 + t.k * P, "tick {}", t.k);
    }
    // ticks 4..=13 are handled at once at the end of the stall (13.5 periods in)
    assert!(
        seen[4..=13]
            .iter()
            .all(|t| t.wake_ns == 1_000_000_000 + 13 * P + P / 2)
    );
    assert_eq!(seen[14].wake_ns, seen[14].deadline_ns, "on schedule again");
    assert_eq!(
        overruns, 0,
        "a simulator's catch-up is no overrun of the loop's"
    );
}

#[test]
fn a_driver_skips_the_ticks_it_missed_and_counts_them() {
    let (seen, overruns) = run(Late::Skip, "skip");
    let ks: Vec<u64> = seen.iter().map(|t| t.k).collect();
    // woken 13.5 periods in: tick 13 is the newest due, 4..=12 are skipped
    let want: Vec<u64> = (0..=3).chain(13..=20).collect();
    assert_eq!(ks, want);
    assert_eq!(overruns, 9);
    assert_eq!(seen[4].deadline_ns, 1_000_000_000 + 13 * P);
}
