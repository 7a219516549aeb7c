//! The runtime's paired role (`runtime::stage::run_paired`), run whole on the in-memory
//! transport: a trigger paired with the side sample of its cycle, STALE_INPUT when the side
//! sample is of another cycle or the trigger was stale, lock-step evaluations answered on the
//! newest side sample without stepping, a rejected trigger answered by the stage's hold, the
//! side input's gate and the plant's clock handed to the stage's policy, the end at the last
//! cycle.

use protocol::Channel;
use protocol::validate::{Limits, Reject};
use protocol::{ActuatorCommand, AttitudeSetpoint, PlantSample, StageId, StateEstimate, flags};
use runtime::stage::{Paired, PairedWiring, run_paired};
use runtime::transport::{Memory, Publish, Transport, WaitPolicy};
use runtime::{Exit, ProcessOptions, StageProcess};

/// A stage whose output says which trigger and which side sample made it (`tau[0]` the side
/// sample's cycle, `tau[1]` 1 for a hold), and what its hooks were told.
#[derive(Default)]
struct Echo {
    started: bool,
    told: std::rc::Rc<std::cell::RefCell<Told>>,
}

/// What the hooks were told.
#[derive(Default)]
struct Told {
    triggered: Vec<u64>,
    sides: Vec<u64>,
    times: Vec<u64>,
    holds: u64,
}

fn out(trigger: &AttitudeSetpoint, side: &StateEstimate, fl: u32) -> ActuatorCommand {
    let mut c = ActuatorCommand::default();
    (c.header.cycle, c.header.t, c.header.flags) = (trigger.header.cycle, trigger.header.t, fl);
    c.tau[0] = side.header.cycle as f64;
    c
}

impl Paired for Echo {
    type Trigger = AttitudeSetpoint;
    type Side = StateEstimate;
    type Output = ActuatorCommand;
    fn start(&mut self) {
        self.started = true;
    }
    fn step(&mut self, t: &AttitudeSetpoint, s: &StateEstimate) -> ActuatorCommand {
        assert!(self.started, "start() comes first");
        out(t, s, 0)
    }
    fn evaluate(&self, t: &AttitudeSetpoint, s: &StateEstimate) -> ActuatorCommand {
        out(t, s, flags::EVALUATION)
    }
    fn triggered(&mut self, cycle: u64) {
        self.told.borrow_mut().triggered.push(cycle);
    }
    fn side(&mut self, s: &StateEstimate) {
        self.told.borrow_mut().sides.push(s.header.cycle);
    }
    fn time(&mut self, cycle: u64) {
        self.told.borrow_mut().times.push(cycle);
    }
    fn hold(&mut self, side: Option<&StateEstimate>) -> Option<(ActuatorCommand, u64)> {
        self.told.borrow_mut().holds += 1;
        let s = side?;
        let mut c = out(&AttitudeSetpoint::default(), s, flags::STALE_INPUT);
        (c.header.cycle, c.tau[1]) = (s.header.cycle, 1.0);
        Some((c, s.header.cycle))
    }
}

fn setpoint(cycle: u64, sequence: u64, fl: u32) -> AttitudeSetpoint {
    let mut s = AttitudeSetpoint::default();
    (s.header.cycle, s.header.sequence, s.header.flags) = (cycle, sequence, fl);
    s.header.t = cycle as f64 * 1e-3;
    s
}

fn estimate(cycle: u64) -> StateEstimate {
    let mut s = StateEstimate {
        quaternion: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    };
    (s.header.cycle, s.header.sequence) = (cycle, cycle);
    s.header.t = cycle as f64 * 1e-3;
    s
}

#[test]
fn every_rule_of_the_paired_loop_holds_to_the_cycle() {
    let m = Memory::new();
    let mut sides = m.publisher::<StateEstimate>(Channel::State).unwrap();
    let mut triggers = m.publisher::<AttitudeSetpoint>(Channel::Setpoint).unwrap();
    let mut ticks = m.publisher::<PlantSample>(Channel::Truth).unwrap();
    // the side input has cycles 0, 1, 3, 4: cycle 2's never came
    for k in [0, 1, 3, 4] {
        sides.send(&estimate(k)).unwrap();
    }
    for k in 0..=6 {
        let mut t = PlantSample::default();
        (t.header.cycle, t.header.sequence, t.header.t) = (k, k, k as f64 * 1e-3);
        t.quaternion = [1.0, 0.0, 0.0, 0.0];
        ticks.send(&t).unwrap();
    }
    let mut nan = setpoint(4, 4, 0);
    nan.xi_d[0] = f64::NAN;
    for s in [
        setpoint(0, 0, 0),
        setpoint(1, 1, 0),
        setpoint(2, 2, 0),                  // paired with cycle 3's: stale
        setpoint(3, 3, 0),                  // with cycle 3's: fresh
        setpoint(3, 0, flags::EVALUATION),  // on the newest side sample, not stepped
        nan,                                // rejected: the hold answers
        setpoint(5, 6, flags::STALE_INPUT), // sequence 5 missing; a stale trigger
        setpoint(6, 7, 0),                  // the last cycle
        setpoint(7, 8, 0),                  // never read
    ] {
        triggers.send(&s).unwrap();
    }
    let domain = format!("paired{}", std::process::id());
    let mut p = StageProcess::new(StageId::InnerLoop, &domain, &ProcessOptions::default()).unwrap();
    let wiring = PairedWiring {
        trigger: Channel::Setpoint,
        side: Channel::State,
        clock: Channel::Truth,
        output: Channel::Command,
        woken: [true, false, false],
        wait: WaitPolicy::Block,
        idle: None,
        limits: Limits::default(),
        last_cycle: 6,
        faults: &[],
    };
    let echo = Echo::default();
    let told = echo.told.clone();
    let exit = run_paired::<_, PlantSample, _>(&mut p, &m, &wiring, echo).unwrap();
    let echo = told.borrow();
    assert_eq!(exit, Exit::Done, "ends at the last cycle");
    let got: Vec<(u64, u64, u32, bool)> = m
        .published::<ActuatorCommand>(Channel::Command)
        .unwrap()
        .iter()
        .map(|c| {
            (
                c.header.cycle,
                c.tau[0] as u64,
                c.header.flags,
                c.tau[1] == 1.0,
            )
        })
        .collect();
    let stale = flags::STALE_INPUT;
    assert_eq!(
        got,
        [
            (0, 0, 0, false),
            (1, 1, 0, false),
            (2, 3, stale, false),
            (3, 3, 0, false),
            (3, 4, flags::EVALUATION, false),
            (4, 4, stale, true),
            (5, 4, stale, false),
            (6, 4, stale, false),
        ]
    );
    assert_eq!(echo.triggered, [0, 1, 2, 3, 5, 6], "stepped triggers only");
    assert_eq!(echo.sides, [0, 1, 3, 4], "each admitted side sample once");
    assert_eq!(echo.holds, 1, "the rejected trigger");
    assert!(!echo.times.is_empty() && echo.times.windows(2).all(|w| w[0] < w[1]));
    assert_eq!(p.stats.cycles, 6);
    assert_eq!(p.stats.rejected[Reject::NonFinite as usize], 1);
    assert_eq!(
        p.stats.dropped, 3,
        "trigger sequences 4 (rejected) and 5, and the side's cycle 2, never admitted"
    );
}
