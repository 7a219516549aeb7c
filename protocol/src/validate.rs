//! Validation of every sample a stage takes in: values must be finite and in range, a
//! publisher's sequence must advance, cycles never go back, and nothing is published after it
//! arrives. A rejected sample is counted by [`Reject`] reason and never reaches a control law;
//! the stage keeps its last good output (or the inner loop's hold, or the plant's failsafe,
//! takes over when the rejections last).
//!
//! Pure code, no I/O: the same [`Gate`] runs in unit tests, property tests and every process.

use crate::{
    ActuatorCommand, AttitudeSetpoint, EnvelopeStatus, Header, Heartbeat, PlantSample,
    ReferenceCommand, Sample, SensorSample, StateEstimate, flags, sensor,
};

/// Why a sample was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reject {
    /// A number is NaN or infinite.
    NonFinite = 0,
    /// A number is outside its [`Limits`] (or the cycle is beyond the flight).
    OutOfRange = 1,
    /// Same or older sequence number without a newer cycle: a repeat.
    Repeated = 2,
    /// Its cycle is older than the last accepted one.
    Back = 3,
    /// Published later than now (CLOCK_MONOTONIC) by more than the allowed skew.
    Future = 4,
}

/// Number of [`Reject`] reasons.
pub const REJECT_REASONS: usize = 5;

impl Reject {
    /// Every reason, in counter order.
    pub const ALL: [Reject; REJECT_REASONS] = [
        Reject::NonFinite,
        Reject::OutOfRange,
        Reject::Repeated,
        Reject::Back,
        Reject::Future,
    ];

    /// Name for logs and `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            Reject::NonFinite => "non_finite",
            Reject::OutOfRange => "out_of_range",
            Reject::Repeated => "repeated",
            Reject::Back => "back_in_time",
            Reject::Future => "from_the_future",
        }
    }
}

/// Plausibility bounds of the samples (config `[validation]`). They catch corrupt data, not
/// control limits: a vehicle flying within them is never refused.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// |η| component bound, m.
    pub max_position_m: f64,
    /// |η̇| component bound, m/s.
    pub max_speed_m_s: f64,
    /// |ξ| component bound (unwrapped angles), rad.
    pub max_angle_rad: f64,
    /// |ξ̇|, |ω| component bound, rad/s.
    pub max_rate_rad_s: f64,
    /// Accelerometer, ξ̈_d and ξ⃛_d component bound, m/s², rad/s² or rad/s³ (plausibility, not a limit).
    pub max_accel: f64,
    /// Thrust, force and torque component bound, N or N·m.
    pub max_force_n: f64,
    /// Largest deviation of a quaternion's norm from 1.
    pub quaternion_norm_tolerance: f64,
    /// Last cycle of the flight: a later one is corrupt.
    pub max_cycle: u64,
    /// How far a publish time may be ahead of the receiver's clock, ns.
    pub max_future_ns: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_position_m: 1e4,
            max_speed_m_s: 1e3,
            max_angle_rad: 1e4,
            max_rate_rad_s: 1e4,
            max_accel: 1e8,
            max_force_n: 1e8,
            quaternion_norm_tolerance: 1e-3,
            max_cycle: u64::MAX,
            max_future_ns: 1_000_000,
        }
    }
}

/// Value checks of one sample type.
pub trait Checked: Sample {
    /// Ok when every number is finite and within `lim`.
    fn check_values(&self, lim: &Limits) -> Result<(), Reject>;
}

/// All finite, then all within ±`bound`.
fn within(values: &[f64], bound: f64) -> Result<(), Reject> {
    if !values.iter().all(|v| v.is_finite()) {
        Err(Reject::NonFinite)
    } else if values.iter().any(|v| v.abs() > bound) {
        Err(Reject::OutOfRange)
    } else {
        Ok(())
    }
}

fn unit(q: &[f64; 4], lim: &Limits) -> Result<(), Reject> {
    within(q, 1.0 + lim.quaternion_norm_tolerance)?;
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    if (n - 1.0).abs() > lim.quaternion_norm_tolerance {
        return Err(Reject::OutOfRange);
    }
    Ok(())
}

fn header(h: &Header, lim: &Limits) -> Result<(), Reject> {
    if !h.t.is_finite() {
        return Err(Reject::NonFinite);
    }
    if h.cycle > lim.max_cycle || h.t < 0.0 {
        return Err(Reject::OutOfRange);
    }
    Ok(())
}

/// The header and the kinematic state the truth and the estimate share.
fn kinematics<T: Sample>(
    s: &T,
    [p, v, xi, xi_dot]: [&[f64; 3]; 4],
    q: &[f64; 4],
    lim: &Limits,
) -> Result<(), Reject> {
    header(s.header(), lim)?;
    within(p, lim.max_position_m)?;
    within(v, lim.max_speed_m_s)?;
    within(xi, lim.max_angle_rad)?;
    within(xi_dot, lim.max_rate_rad_s)?;
    unit(q, lim)
}

impl Checked for PlantSample {
    fn check_values(&self, lim: &Limits) -> Result<(), Reject> {
        let s = self;
        kinematics(
            s,
            [&s.position, &s.velocity, &s.euler, &s.euler_rates],
            &s.quaternion,
            lim,
        )?;
        within(&s.body_rates, lim.max_rate_rad_s)?;
        within(&s.rotor_speeds, lim.max_force_n)
    }
}

impl Checked for StateEstimate {
    fn check_values(&self, lim: &Limits) -> Result<(), Reject> {
        let s = self;
        kinematics(
            s,
            [&s.position, &s.velocity, &s.euler, &s.euler_rates],
            &s.quaternion,
            lim,
        )?;
        within(&s.gyro_bias, lim.max_rate_rad_s)?;
        within(&s.accel_bias, lim.max_accel)?;
        // a variance is a square: never negative
        within(&s.variance, f64::MAX)?;
        if s.variance.iter().any(|v| *v < 0.0) {
            return Err(Reject::OutOfRange);
        }
        Ok(())
    }
}

impl Checked for SensorSample {
    fn check_values(&self, lim: &Limits) -> Result<(), Reject> {
        header(&self.header, lim)?;
        let s = self;
        within(&s.gyro, lim.max_rate_rad_s)?;
        within(&s.accel, lim.max_accel)?;
        within(&[s.imu_dt, s.fix_t, s.mag[0], s.mag[1], s.mag[2]], f64::MAX)?;
        if !(0.0..=1.0).contains(&s.imu_dt) {
            return Err(Reject::OutOfRange);
        }
        if s.has(sensor::POSITION) {
            within(&s.fix_position, lim.max_position_m)?;
            // a fix is measured before it is delivered
            if s.fix_cycle > s.header.cycle || s.fix_t > s.header.t {
                return Err(Reject::OutOfRange);
            }
        }
        if s.has(sensor::ATTITUDE) {
            unit(&s.fix_quaternion, lim)?;
        }
        Ok(())
    }
}

impl Checked for AttitudeSetpoint {
    fn check_values(&self, lim: &Limits) -> Result<(), Reject> {
        header(&self.header, lim)?;
        let s = self;
        within(&s.xi_d, lim.max_angle_rad)?;
        within(&s.xi_d_dot, lim.max_rate_rad_s)?;
        within(&s.xi_d_ddot, lim.max_accel)?;
        within(&s.xi_d_dddot, lim.max_accel)?;
        within(&[s.thrust], lim.max_force_n)?;
        within(&s.force_body, lim.max_force_n)?;
        within(&s.position_d, lim.max_position_m)?;
        within(&s.position_error, f64::MAX)
    }
}

impl Checked for Heartbeat {
    /// Counters only, and the newest flight time the stage saw.
    fn check_values(&self, _: &Limits) -> Result<(), Reject> {
        within(&[self.header.t], f64::MAX)
    }
}

impl Checked for ReferenceCommand {
    /// Its header's time is ignored (the outer loop starts the transfer when it takes it);
    /// the envelope is the bridge's and the outer loop's to check.
    fn check_values(&self, lim: &Limits) -> Result<(), Reject> {
        within(&self.position, lim.max_position_m)?;
        within(&[self.yaw, self.speed_m_s], f64::MAX)
    }
}

impl Checked for EnvelopeStatus {
    fn check_values(&self, lim: &Limits) -> Result<(), Reject> {
        header(&self.header, lim)?;
        within(
            &[self.distance_m, self.speed_m_s, self.speed_margin_m_s],
            f64::MAX,
        )
    }
}

impl Checked for ActuatorCommand {
    fn check_values(&self, lim: &Limits) -> Result<(), Reject> {
        header(&self.header, lim)?;
        let s = self;
        within(&s.tau_tilde, lim.max_accel)?;
        within(&s.tau, lim.max_force_n)?;
        within(&s.torque_body, lim.max_force_n)?;
        within(&s.force_body, lim.max_force_n)?;
        // beyond the rotors' range is saturated by the actuator side and flagged, not refused
        within(&s.rotor_speeds, f64::MAX)
    }
}

/// The admission check of one input channel: values, then order and time against the last
/// accepted sample of the channel. Counts every rejection by reason.
#[derive(Clone, Copy, Debug, Default)]
pub struct Gate {
    last: Option<(u64, u64)>,
    /// Rejections by [`Reject`] reason.
    pub rejected: [u64; REJECT_REASONS],
    /// Times the publisher's sequence restarted on a newer cycle (a restarted stage).
    pub resyncs: u64,
}

impl Gate {
    /// A gate that has accepted nothing yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Admits `s` taken at `now_ns` (CLOCK_MONOTONIC), or says why not and counts it.
    /// Evaluations (continuous-time lock-step) repeat their cycle's sequence: only their
    /// values are checked.
    pub fn admit<T: Checked>(&mut self, s: &T, lim: &Limits, now_ns: u64) -> Result<(), Reject> {
        let r = self.check(s, lim, now_ns);
        if let Err(why) = r {
            self.rejected[why as usize] += 1;
        }
        r
    }

    fn check<T: Checked>(&mut self, s: &T, lim: &Limits, now_ns: u64) -> Result<(), Reject> {
        s.check_values(lim)?;
        let h = s.header();
        if h.publish_time_ns > now_ns.saturating_add(lim.max_future_ns) {
            return Err(Reject::Future);
        }
        if h.flags & flags::EVALUATION != 0 {
            return Ok(());
        }
        if let Some((seq, cycle)) = self.last {
            if h.cycle < cycle {
                return Err(Reject::Back);
            }
            if h.sequence <= seq {
                if h.cycle == cycle {
                    return Err(Reject::Repeated);
                }
                self.resyncs += 1;
            }
        }
        self.last = Some((h.sequence, h.cycle));
        Ok(())
    }

    /// Total rejections.
    pub fn total(&self) -> u64 {
        self.rejected.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn estimate(seq: u64, cycle: u64) -> StateEstimate {
        StateEstimate {
            header: Header {
                sequence: seq,
                cycle,
                t: cycle as f64 * 1e-3,
                publish_time_ns: 1_000,
                ..Default::default()
            },
            quaternion: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    #[test]
    fn each_reason_is_detected_and_counted() {
        let lim = Limits::default();
        let mut g = Gate::new();
        assert_eq!(g.admit(&estimate(0, 0), &lim, 2_000), Ok(()));
        let mut nan = estimate(1, 1);
        nan.velocity[1] = f64::NAN;
        assert_eq!(g.admit(&nan, &lim, 2_000), Err(Reject::NonFinite));
        let mut far = estimate(1, 1);
        far.position[2] = 2.0 * lim.max_position_m;
        assert_eq!(g.admit(&far, &lim, 2_000), Err(Reject::OutOfRange));
        let mut skew = estimate(1, 1);
        skew.quaternion = [1.1, 0.0, 0.0, 0.0];
        assert_eq!(g.admit(&skew, &lim, 2_000), Err(Reject::OutOfRange));
        assert_eq!(g.admit(&estimate(0, 0), &lim, 2_000), Err(Reject::Repeated));
        assert_eq!(g.admit(&estimate(1, 1), &lim, 2_000), Ok(()));
        assert_eq!(g.admit(&estimate(2, 0), &lim, 2_000), Err(Reject::Back));
        let mut ahead = estimate(2, 2);
        ahead.header.publish_time_ns = 2_000 + lim.max_future_ns + 1;
        assert_eq!(g.admit(&ahead, &lim, 2_000), Err(Reject::Future));
        assert_eq!(g.rejected, [1, 2, 1, 1, 1]);
        assert_eq!(g.total(), 6);
    }

    #[test]
    fn a_restarted_publisher_is_accepted_on_a_newer_cycle() {
        let lim = Limits::default();
        let mut g = Gate::new();
        for k in 0..5 {
            assert!(g.admit(&estimate(k, k), &lim, 2_000).is_ok());
        }
        assert!(g.admit(&estimate(0, 9), &lim, 2_000).is_ok());
        assert_eq!((g.resyncs, g.total()), (1, 0));
        assert_eq!(g.admit(&estimate(1, 8), &lim, 2_000), Err(Reject::Back));
    }

    #[test]
    fn a_rejected_sample_does_not_move_the_gate() {
        let lim = Limits::default();
        let mut g = Gate::new();
        g.admit(&estimate(0, 0), &lim, 2_000).unwrap();
        let mut bad = estimate(7, u64::MAX);
        bad.position[0] = f64::INFINITY;
        assert!(g.admit(&bad, &lim, 2_000).is_err());
        assert!(g.admit(&estimate(1, 1), &lim, 2_000).is_ok());
    }

    #[test]
    fn a_fix_from_after_its_delivery_is_refused() {
        let lim = Limits::default();
        let mut s = SensorSample {
            header: Header {
                cycle: 10,
                t: 0.01,
                ..Default::default()
            },
            valid: sensor::POSITION,
            fix_cycle: 8,
            fix_t: 0.008,
            ..Default::default()
        };
        assert_eq!(s.check_values(&lim), Ok(()));
        s.fix_cycle = 11;
        assert_eq!(s.check_values(&lim), Err(Reject::OutOfRange));
    }
}
