//! The inner-loop process: triggered by the setpoint, the estimate polled beside it, the
//! failsafe hold ([`crate::watch`]) when either stops.

use crate::watch::InnerWatch;
use anyhow::Result;
use config::FlightConfig;
use protocol::Channel;
use protocol::flags;
use protocol::validate::{Checked, Gate};
use protocol::{AttitudeSetpoint, Stage, StateAndSetpoint, StateEstimate};
use runtime::Payload;
use runtime::inject::{Fault, Outlet};
use runtime::stage::{is_evaluation, stamp, step_done};
use runtime::transport::{Publish, Subscribe, Transport, WaitPolicy};
use runtime::{Exit, Flow, Idle, RuntimeError, StageProcess, Stats};

/// The inner loop: triggered by the setpoint of cycle k, paired with the estimate of cycle k
/// (polled: the estimator does not wake the inner loop). Without a valid setpoint for
/// `failsafe.setpoint_timeout_s` it holds level at hover thrust on its estimate; without a
/// fresh estimate for `failsafe.estimate_timeout_s` it flags its commands
/// [`flags::FAILSAFE`], which the actuator side answers with its failsafe. The plant's clock
/// is read from `clock`, the estimator's input (of type `C`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn inner<X: Transport, C: Payload + Checked>(
    p: &mut StageProcess,
    x: &X,
    wait: WaitPolicy,
    cfg: &FlightConfig,
    faults: &[Fault],
    lockstep: bool,
    clock: Channel,
) -> Result<Exit> {
    let me = p.id.name();
    let woken = |c| protocol::topology::woken(c, p.id, lockstep);
    let setpoints: X::Rx<AttitudeSetpoint> =
        x.subscriber(Channel::Setpoint, me, woken(Channel::Setpoint))?;
    let states: X::Rx<StateEstimate> = x.subscriber(Channel::State, me, woken(Channel::State))?;
    let ticks: X::Rx<C> = x.subscriber(clock, me, woken(clock))?;
    let limits = cfg.limits();
    let clock = p.clock.clone();
    let mut tx =
        Outlet::new(x.publisher(Channel::Command)?, p.id, faults, limits).with_clock(clock.clone());
    let mut stage = cfg.build().inner;
    let law = cfg.failsafe_law();
    let last = cfg.cycles();
    let rate = cfg.controller.rate_hz;
    let ticks_of = |ns: u64| (ns as f64 * 1e-9 * rate).round() as u64;
    let (mut seq, mut gate) = (None, Gate::new());
    let watch = std::cell::RefCell::new(InnerWatch::new(
        (!lockstep).then(|| {
            let (sp, est) = cfg.inner_loop_timeouts_ns();
            (ticks_of(sp), ticks_of(est))
        }),
        rate,
    ));
    let stage = std::cell::RefCell::new(&mut stage);
    let tx = std::cell::RefCell::new(&mut tx);
    let catch_up = |w: &mut InnerWatch, stats: &mut Stats, now: u64| -> Result<(), RuntimeError> {
        while let Some(c) = ticks.try_next()? {
            w.tick(stats, &c, &limits, now);
        }
        Ok(())
    };
    // the hold when the setpoints stop: checked while waiting, and on a rejected setpoint;
    // it ends the stage's work at the plant's last cycle, as a setpoint of that cycle would
    let fallback = |stats: &mut Stats, now: u64| -> Result<Flow, RuntimeError> {
        let mut w = watch.borrow_mut();
        catch_up(&mut w, stats, now)?;
        while let Some(s) = states.try_next()? {
            w.take(stats, &s, &limits, now);
        }
        if let Some(c) = w.hold(&law) {
            let c = stage.borrow_mut().number(c);
            let input_ns = c.header.publish_time_ns;
            tx.borrow_mut().send(&stamp(c, input_ns, now, &clock))?;
            if w.plant_cycle() >= last {
                return Ok(Flow::Done);
            }
        }
        Ok(Flow::Continue)
    };
    stage.borrow_mut().start();
    let on_setpoint = |stats: &mut Stats, sp: &AttitudeSetpoint, wake: u64| {
        let input_ns = sp.header.publish_time_ns;
        if !stats.admit(&mut gate, sp, &limits, wake) {
            return fallback(stats, wake);
        }
        let mut w = watch.borrow_mut();
        if is_evaluation(sp) {
            catch_up(&mut w, stats, wake)?;
            // lock-step: the newest estimate is the one this evaluation was made from
            while let Some(s) = states.try_next()? {
                w.take(stats, &s, &limits, wake);
            }
            let both = StateAndSetpoint {
                state: w.state.unwrap_or_default(),
                setpoint: *sp,
            };
            let c = Stage::evaluate(&**stage.borrow(), &both);
            tx.borrow_mut().send(&stamp(c, input_ns, wake, &clock))?;
            return Ok(Flow::Continue);
        }
        stats.track_sequence(&mut seq, sp.header.sequence);
        w.setpoint_at(sp.header.cycle);
        // the estimate of this cycle was published before the outer loop ran on it
        while w.state.is_none_or(|s| s.header.cycle < sp.header.cycle) {
            match states.try_next()? {
                Some(s) => {
                    w.take(stats, &s, &limits, wake);
                }
                None => break,
            }
        }
        let Some(st) = w.state else {
            stats.dropped += 1;
            return Ok(Flow::Continue);
        };
        let both = StateAndSetpoint {
            state: st,
            setpoint: *sp,
        };
        let mut c = Stage::step(&mut **stage.borrow_mut(), &both);
        if st.header.cycle != sp.header.cycle || sp.header.has(flags::STALE_INPUT) {
            c.header.flags |= flags::STALE_INPUT;
        }
        // at the setpoint's cycle: a backlog of this stage's own is no stale estimate
        if w.estimate_stale(sp.header.cycle) {
            c.header.flags |= flags::FAILSAFE;
        }
        tx.borrow_mut().send(&stamp(c, input_ns, wake, &clock))?;
        // the plant's clock only times the deadlines: read after the command is out, a cold
        // shared-memory read less between setpoint and command
        catch_up(&mut w, stats, wake)?;
        Ok(step_done(stats, wake, sp.header.cycle, last, &clock))
    };
    // quiet for half the setpoint deadline, then every period: the hold starts within a period
    // of the deadline, and no wait of a flowing cycle times out where its setpoint is due
    let period_ns = (1e9 / rate).round() as u64;
    let idle = (!lockstep).then(|| Idle {
        after_ns: (cfg.inner_loop_timeouts_ns().0 / 2).max(period_ns),
        every_ns: period_ns,
    });
    let exit = p.run_on_or_idle(&setpoints, wait, idle, on_setpoint, fallback)?;
    stage.borrow_mut().stop();
    Ok(exit)
}
