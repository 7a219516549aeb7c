//! The inner-loop process: the runtime's paired role ([`runtime::stage::run_paired`]) around
//! the inner-loop library — triggered by the setpoint of cycle k, paired with the estimate of
//! cycle k (polled: the estimator does not wake the inner loop), the plant's clock read for the
//! deadlines. What stays here is its policy, the watch ([`crate::watch`]): without a valid
//! setpoint for `failsafe.setpoint_timeout_s` it holds level at hover thrust on its estimate;
//! without a fresh estimate for `failsafe.estimate_timeout_s` it flags its commands
//! [`flags::FAILSAFE`], which the actuator side answers with its failsafe.

use crate::pipeline::StageArgs;
use crate::watch::InnerWatch;
use anyhow::Result;
use config::{EstimatorKind, FlightConfig};
use inner_loop::InnerLoop;
use protocol::validate::Checked;
use protocol::{
    ActuatorCommand, AttitudeSetpoint, Channel, PlantSample, SensorSample, Stage, StateAndSetpoint,
    StateEstimate, flags,
};
use runtime::inject::Fault;
use runtime::stage::{Paired, PairedWiring, run_paired};
use runtime::transport::{Transport, WaitPolicy};
use runtime::{Exit, Idle, Payload, StageProcess};

/// The inner loop with its watch and its failsafe law.
struct InnerShell {
    stage: InnerLoop,
    watch: InnerWatch,
    law: config::FailsafeLaw,
}

impl Paired for InnerShell {
    type Trigger = AttitudeSetpoint;
    type Side = StateEstimate;
    type Output = ActuatorCommand;

    fn start(&mut self) {
        self.stage.start();
    }

    fn step(&mut self, sp: &AttitudeSetpoint, state: &StateEstimate) -> ActuatorCommand {
        let both = StateAndSetpoint {
            state: *state,
            setpoint: *sp,
        };
        Stage::step(&mut self.stage, &both)
    }

    fn evaluate(&self, sp: &AttitudeSetpoint, state: &StateEstimate) -> ActuatorCommand {
        let both = StateAndSetpoint {
            state: *state,
            setpoint: *sp,
        };
        Stage::evaluate(&self.stage, &both)
    }

    fn triggered(&mut self, cycle: u64) {
        self.watch.setpoint_at(cycle);
    }

    fn side(&mut self, s: &StateEstimate) {
        self.watch.take(s);
    }

    fn time(&mut self, cycle: u64) {
        self.watch.tick(cycle);
    }

    fn finish(&self, c: &mut ActuatorCommand, cycle: u64) {
        // at the setpoint's cycle: a backlog of this stage's own is no stale estimate
        if self.watch.estimate_stale(cycle) {
            c.header.flags |= flags::FAILSAFE;
        }
    }

    fn hold(&mut self, state: Option<&StateEstimate>) -> Option<(ActuatorCommand, u64)> {
        let c = self.watch.hold(&self.law, state)?;
        Some((self.stage.number(c), self.watch.plant_cycle()))
    }

    fn stop(&mut self) {
        self.stage.stop();
    }
}

/// The inner loop's runner: its deadlines timed by the truth's cycle when it flies on the
/// truth, else by the sensors'.
pub(crate) fn run<X: Transport>(
    p: &mut StageProcess,
    x: &X,
    cfg: &FlightConfig,
    args: &StageArgs,
) -> Result<Exit> {
    let (wait, f) = (
        crate::pipeline::wait_policy(cfg, args.lockstep),
        &args.inject,
    );
    if cfg.estimator.kind == EstimatorKind::Truth {
        inner::<X, PlantSample>(p, x, wait, cfg, f, args.lockstep, Channel::Truth)
    } else {
        inner::<X, SensorSample>(p, x, wait, cfg, f, args.lockstep, Channel::Sensors)
    }
}

/// The inner loop as the process `p` on `x`; the plant's clock is read from `clock`, the
/// estimator's input (of type `C`).
#[allow(clippy::too_many_arguments)]
fn inner<X: Transport, C: Payload + Checked>(
    p: &mut StageProcess,
    x: &X,
    wait: WaitPolicy,
    cfg: &FlightConfig,
    faults: &[Fault],
    lockstep: bool,
    clock: Channel,
) -> Result<Exit> {
    let rate = cfg.controller.rate_hz;
    let ticks_of = |ns: u64| (ns as f64 * 1e-9 * rate).round() as u64;
    let (sp_timeout_ns, est_timeout_ns) = cfg.inner_loop_timeouts_ns();
    let shell = InnerShell {
        stage: cfg.build().inner,
        watch: InnerWatch::new(
            (!lockstep).then(|| (ticks_of(sp_timeout_ns), ticks_of(est_timeout_ns))),
            rate,
        ),
        law: cfg.failsafe_law(),
    };
    let woken = |c| protocol::topology::woken(c, p.id, lockstep);
    // quiet for half the setpoint deadline, then every period: the hold starts within a period
    // of the deadline, and no wait of a flowing cycle times out where its setpoint is due
    let period_ns = (1e9 / rate).round() as u64;
    let wiring = PairedWiring {
        trigger: Channel::Setpoint,
        side: Channel::State,
        clock,
        output: Channel::Command,
        woken: [
            woken(Channel::Setpoint),
            woken(Channel::State),
            woken(clock),
        ],
        wait,
        idle: (!lockstep).then(|| Idle {
            after_ns: (sp_timeout_ns / 2).max(period_ns),
            every_ns: period_ns,
        }),
        limits: cfg.limits(),
        last_cycle: cfg.cycles(),
        faults,
    };
    Ok(run_paired::<_, C, _>(p, x, &wiring, shell)?)
}
