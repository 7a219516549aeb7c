//! The actuator side's failsafe law, composed from the vehicle's level-hold reference and the
//! inner loop's computed torque (the very law the inner loop flies, on the true state here:
//! the plant stands for the flight controller's own attitude stabiliser).

use crate::{FailsafeAction, FailsafeConfig, FlightConfig};
use estimator::PassThrough;
use inner_loop::InnerLoop;
use protocol::{ActuatorCommand, AttitudeSetpoint, PlantSample, flags};
use vehicle::failsafe::LevelHold;

/// The failsafe of a flight.
#[derive(Clone, Debug)]
pub struct FailsafeLaw {
    cfg: FailsafeConfig,
    hold: LevelHold,
    inner: InnerLoop,
}

impl FailsafeLaw {
    /// The command for the true state `s`, `since_s` after the failsafe engaged.
    pub fn command(&self, s: &PlantSample, since_s: f64) -> ActuatorCommand {
        let mut c = match self.cfg.action {
            FailsafeAction::MotorsOff => ActuatorCommand::default(),
            FailsafeAction::HoldThenDescend => {
                let vz_d = if since_s < self.cfg.hold_s {
                    0.0
                } else {
                    -self.cfg.descent_rate_m_s
                };
                let [psi, theta, phi] = s.euler;
                let l = self.hold.setpoint(psi, theta, phi, s.velocity[2], vz_d);
                let sp = AttitudeSetpoint {
                    header: s.header,
                    xi_d: l.xi_d,
                    thrust: l.thrust,
                    force_body: [0.0, 0.0, l.thrust],
                    ..Default::default()
                };
                // the true state as the estimate: the stabiliser reads its own sensors
                self.inner.evaluate(&PassThrough::new().evaluate(s), &sp)
            }
        };
        c.header = s.header;
        c.header.flags |= flags::FAILSAFE;
        c
    }
}

impl FlightConfig {
    /// The failsafe law of `[failsafe]`.
    pub fn failsafe_law(&self) -> FailsafeLaw {
        let p = self.vehicle_params();
        FailsafeLaw {
            cfg: self.failsafe.clone(),
            hold: LevelHold {
                mass: p.mass,
                g: p.g,
                kv_z: self.failsafe.vertical_gain,
            },
            inner: self.build().inner,
        }
    }

    /// The command deadline in control periods.
    pub fn command_timeout_ticks(&self) -> u64 {
        (self.failsafe.command_timeout_s * self.controller.rate_hz).round() as u64
    }
}
