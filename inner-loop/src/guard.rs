//! The guard: a cheap monitor that switches the attitude loop to a conservative law before a
//! vehicle is lost (as Agilicious falls back from its agile controller).
//!
//! A fast law tuned for the median vehicle (INDI with a strong lead through the motors) can
//! lose a vehicle at a corner of what it was not tuned for — slow motors, a light airframe,
//! strong wind and noisy gyros together. The loss announces itself: the attitude stops
//! following its setpoint, or the rotors sit at their limits for longer than any manoeuvre
//! holds them there. The guard watches both every cycle — the angle between R and R_d, and how
//! long some rotor has been saturated without a break — and when either passes its limit it
//! switches, once and for good, to the fallback law (the certified motor-level law), flagging
//! [`protocol::flags::GUARD_ENGAGED`] on every command from then on.

use vehicle::AttitudeLaw;

/// What the guard watches for, and what it switches to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuardParams {
    /// The angle between the attitude and its setpoint beyond which the law is taken to be
    /// losing the vehicle, rad.
    pub max_attitude_error_rad: f64,
    /// How long some rotor may stay saturated without a break, s.
    pub max_saturated_s: f64,
    /// The law it switches to.
    pub fallback: AttitudeLaw,
    /// The control period, s.
    pub period_s: f64,
}

/// Why the guard engaged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GuardTrip {
    /// The attitude error reached this angle, rad.
    AttitudeError(f64),
    /// Some rotor was saturated this long without a break, s.
    Saturation(f64),
}

/// The guard's state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Guard {
    /// Its parameters.
    pub params: GuardParams,
    saturated_cycles: u64,
    tripped: Option<GuardTrip>,
}

impl Guard {
    /// A guard that has not engaged.
    pub fn new(params: GuardParams) -> Self {
        Self {
            params,
            saturated_cycles: 0,
            tripped: None,
        }
    }

    /// Whether, and why, it has engaged.
    pub fn tripped(&self) -> Option<GuardTrip> {
        self.tripped
    }

    /// One cycle's attitude error (rad; not finite counts as beyond the limit) and whether a
    /// rotor was saturated; the reason, on the cycle it engages.
    pub fn observe(&mut self, attitude_error_rad: f64, saturated: bool) -> Option<GuardTrip> {
        if self.tripped.is_some() {
            return None;
        }
        self.saturated_cycles = if saturated {
            self.saturated_cycles + 1
        } else {
            0
        };
        let saturated_s = self.saturated_cycles as f64 * self.params.period_s;
        // an error that is not finite trips it
        let within = attitude_error_rad <= self.params.max_attitude_error_rad;
        let trip = if !within || attitude_error_rad.is_nan() {
            Some(GuardTrip::AttitudeError(attitude_error_rad))
        } else if saturated_s > self.params.max_saturated_s {
            Some(GuardTrip::Saturation(saturated_s))
        } else {
            None
        };
        self.tripped = trip;
        trip
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn guard() -> Guard {
        Guard::new(GuardParams {
            max_attitude_error_rad: 0.3,
            max_saturated_s: 0.1,
            fallback: AttitudeLaw::MotorLevel,
            period_s: 1e-3,
        })
    }

    #[test]
    fn it_trips_on_the_first_cycle_past_the_attitude_limit_and_stays_tripped() {
        let mut g = guard();
        for _ in 0..1000 {
            assert_eq!(g.observe(0.29, false), None);
        }
        assert_eq!(g.observe(0.31, false), Some(GuardTrip::AttitudeError(0.31)));
        // latched: it reports the switch once, and stays engaged when the error comes back
        assert_eq!(g.observe(0.0, false), None);
        assert_eq!(g.tripped(), Some(GuardTrip::AttitudeError(0.31)));
    }

    #[test]
    fn saturation_trips_it_only_when_unbroken_for_longer_than_the_limit() {
        let mut g = guard();
        // 100 saturated cycles, a break, 100 more: never more than 0.1 s without a break
        for _ in 0..2 {
            for _ in 0..100 {
                assert_eq!(g.observe(0.0, true), None);
            }
            assert_eq!(g.observe(0.0, false), None);
        }
        for _ in 0..100 {
            assert_eq!(g.observe(0.0, true), None);
        }
        let Some(GuardTrip::Saturation(s)) = g.observe(0.0, true) else {
            panic!("101 saturated cycles of 1 ms are past 0.1 s");
        };
        assert!((s - 0.101).abs() < 1e-12);
    }

    #[test]
    fn an_error_that_is_not_finite_trips_it() {
        let mut g = guard();
        assert!(matches!(
            g.observe(f64::NAN, false),
            Some(GuardTrip::AttitudeError(e)) if e.is_nan()
        ));
    }
}
