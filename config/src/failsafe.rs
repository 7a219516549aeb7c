//! The actuator side's failsafe law, composed from the vehicle's level-hold reference and the
//! inner loop's computed torque (the very law the inner loop flies, on the true state here:
//! the plant stands for the flight controller's own attitude stabiliser).

use crate::{FailsafeAction, FailsafeConfig, FlightConfig};
use estimator::PassThrough;
use inner_loop::InnerLoop;
use protocol::validate::Limits;
use protocol::{ActuatorCommand, AttitudeSetpoint, PlantSample, StateEstimate, flags};
use vehicle::failsafe::LevelHold;

/// The failsafe of a flight.
#[derive(Clone, Debug)]
pub struct FailsafeLaw {
    cfg: FailsafeConfig,
    hold: LevelHold,
    inner: InnerLoop,
}

impl FailsafeLaw {
    /// The actuator side's command for the true state `s`, `since_s` after the failsafe
    /// engaged, flagged [`flags::FAILSAFE`].
    pub fn command(&self, s: &PlantSample, since_s: f64) -> ActuatorCommand {
        let mut c = match self.cfg.action {
            FailsafeAction::MotorsOff => ActuatorCommand::default(),
            // the true state as the estimate: the stabiliser reads its own sensors
            FailsafeAction::HoldThenDescend => self.hold(&PassThrough::new().evaluate(s), since_s),
        };
        c.header = s.header;
        c.header.flags |= flags::FAILSAFE;
        c
    }

    /// The level hold for `hold_s`, then the descent, for the state `s`, `since_s` after it
    /// began, through the inner loop's computed torque; unflagged, with the header of `s` (the
    /// inner loop flies it on its estimate when its setpoints stop).
    pub fn hold(&self, s: &StateEstimate, since_s: f64) -> ActuatorCommand {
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
        let mut c = self.inner.evaluate(s, &sp);
        // the estimate's header, with the law's own flags (saturation), not the estimate's
        let fl = c.header.flags;
        c.header = s.header;
        c.header.flags = fl;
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

    /// The actuator side's command watchdog of `[failsafe]`.
    pub fn watchdog(&self) -> plant_sim::watchdog::Watchdog {
        let w = plant_sim::watchdog::Watchdog::new(self.command_timeout_ticks());
        match self.failsafe.release_after_s {
            Some(s) => w.releasing_after((s * self.controller.rate_hz).round() as u64),
            None => w,
        }
    }

    /// The command deadline in control periods.
    pub fn command_timeout_ticks(&self) -> u64 {
        (self.failsafe.command_timeout_s * self.controller.rate_hz).round() as u64
    }

    /// The inner loop's setpoint and estimate deadlines, ns.
    pub fn inner_loop_timeouts_ns(&self) -> (u64, u64) {
        let ns = |s: f64| (s * 1e9).round() as u64;
        (
            ns(self.failsafe.setpoint_timeout_s),
            ns(self.failsafe.estimate_timeout_s),
        )
    }

    /// The bounds of the stages' input check (`[validation]`; no cycle after the flight's).
    pub fn limits(&self) -> Limits {
        let v = &self.validation;
        Limits {
            max_position_m: v.max_position_m,
            max_speed_m_s: v.max_speed_m_s,
            max_angle_rad: v.max_angle_rad,
            max_rate_rad_s: v.max_rate_rad_s,
            max_accel: v.max_accel,
            max_force_n: v.max_force_n,
            quaternion_norm_tolerance: v.quaternion_norm_tolerance,
            max_cycle: self.cycles(),
            max_future_ns: (v.max_clock_skew_s * 1e9).round() as u64,
        }
    }
}
