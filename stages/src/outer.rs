//! The outer loop with references from outside (a ground station through the bridge): the
//! stage the runtime runs when the config has an envelope.

use protocol::{AttitudeSetpoint, ReferenceCommand, Stage, StateEstimate};
use runtime::transport::Subscribe;

/// The outer loop with references from outside: before each step it takes the oldest
/// reference the bridge passed, if any (a polled read on the flight's transport, no wake-up; one a cycle, so
/// that its setpoint's flags answer for exactly one), checks it against the envelope again (the
/// bridge is another process) and retargets from that cycle on if a transfer to it keeps inside
/// the envelope ([`outer_loop::OuterLoop::retarget`]). The setpoint of that cycle says which
/// (`REFERENCE_TAKEN` or `REFERENCE_REFUSED`): the bridge counts its answers from them.
pub(crate) struct Retargeting<R> {
    outer: outer_loop::OuterLoop,
    inbox: R,
    envelope: network::bridge::Envelope,
    taken: u64,
    refused: u64,
}

impl<R: Subscribe<ReferenceCommand>> Retargeting<R> {
    /// The outer loop `outer`, taking references from `inbox` inside `envelope`.
    pub(crate) fn new(
        outer: outer_loop::OuterLoop,
        inbox: R,
        envelope: network::bridge::Envelope,
    ) -> Self {
        Self {
            outer,
            inbox,
            envelope,
            taken: 0,
            refused: 0,
        }
    }

    /// The verdict on `r` at flight time `t`: a flag for the setpoint.
    fn take(&mut self, t: f64, r: &ReferenceCommand) -> u32 {
        let planned = network::bridge::admit(&self.envelope, r)
            .ok()
            .filter(|_| t.is_finite())
            .and_then(|r| {
                let goal = r.position.into();
                let plan = self
                    .outer
                    .retarget(t, goal, r.yaw, r.speed_m_s, &self.envelope);
                plan.ok()
            });
        if planned.is_some() {
            self.taken += 1;
            protocol::flags::REFERENCE_TAKEN
        } else {
            self.refused += 1;
            protocol::flags::REFERENCE_REFUSED
        }
    }
}

impl<R: Subscribe<ReferenceCommand>> Stage for Retargeting<R> {
    type Input = StateEstimate;
    type Output = AttitudeSetpoint;

    fn step(&mut self, input: &StateEstimate) -> AttitudeSetpoint {
        let verdict = match self.inbox.try_next() {
            Ok(Some(r)) => self.take(input.header.t, &r),
            _ => 0,
        };
        let mut out = self.outer.step(input);
        out.header.flags |= verdict;
        out
    }

    fn evaluate(&self, input: &StateEstimate) -> AttitudeSetpoint {
        self.outer.evaluate(input)
    }

    fn stop(&mut self) {
        if self.taken + self.refused > 0 {
            eprintln!(
                "outer-loop: references from the bridge: {} flown, {} refused",
                self.taken, self.refused
            );
        }
    }
}
