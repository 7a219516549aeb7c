//! Sensor models: what the vehicle measures of the plant's true state, seeded and
//! deterministic (the same seed gives the same noise in `cascade simulate` and in a lock-step
//! flight).
//!
//! - IMU at the tick rate: gyroscope ω_m = ω + b_g + n_g and accelerometer
//!   f_m = Rᵀ(η̈ + g e₃) + b_a + n_a, the mean over the last tick ([`crate::ImuTruth`]). The
//!   white noise has density N (σ = N/√Δt for a mean over Δt); the bias starts at
//!   N(0, σ_b0²) and random-walks, b ← b + B √Δt w; each axis clips at ±range when one is set.
//! - Fix (motion capture, GNSS): position η + n_p and optionally attitude q ⊗ Exp(n_q),
//!   measured every 1/rate s and delivered `latency_s` later, none inside the `gaps_s`
//!   intervals.
//! - Magnetometer at its rate: Rᵀ m_w + n_m, m_w the unit earth field of the configured
//!   inclination and declination.
//!
//! Draws per tick, in order: gyro noise, accel noise, gyro bias walk, accel bias walk (3 each),
//! then a fix's position and attitude noise and the magnetometer's noise when they are due.

use crate::ImuTruth;
use nalgebra::{UnitQuaternion, Vector3};
use protocol::{Header, PlantSample, SensorSample, StageId, sensor};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use vehicle::kinematics::{quaternion, quaternion_array};

/// Noise of one IMU sensor (three identical axes). Units: gyroscope rad/s, accelerometer m/s².
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuNoise {
    /// White-noise density N: unit/√Hz (rad/s/√Hz, m/s²/√Hz).
    pub noise_density: f64,
    /// Bias random walk B: unit/√s (rad/s/√s, m/s²/√s).
    pub bias_random_walk: f64,
    /// Standard deviation σ_b0 of the turn-on bias: unit (rad/s, m/s²).
    pub initial_bias_sigma: f64,
    /// Range: each axis reads at most ±range (absent: no saturation), unit.
    #[serde(default)]
    pub range: Option<f64>,
}

impl ImuNoise {
    /// No noise, no bias, no range.
    pub const IDEAL: ImuNoise = ImuNoise {
        noise_density: 0.0,
        bias_random_walk: 0.0,
        initial_bias_sigma: 0.0,
        range: None,
    };
}

/// A MEMS gyroscope of a flight controller (ICM-42688 class): 0.003 °/s/√Hz, ±2000 °/s.
pub fn default_gyro() -> ImuNoise {
    ImuNoise {
        noise_density: 5.0e-5,
        bias_random_walk: 1.0e-5,
        initial_bias_sigma: 5.0e-3,
        range: Some(34.9),
    }
}

/// A MEMS accelerometer (ICM-42688 class): 70 µg/√Hz, ±16 g.
pub fn default_accel() -> ImuNoise {
    ImuNoise {
        noise_density: 7.0e-4,
        bias_random_walk: 1.0e-4,
        initial_bias_sigma: 2.0e-2,
        range: Some(156.9),
    }
}

/// A position (and attitude) fix source.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FixParams {
    /// Measurement rate, Hz; must divide the control rate.
    pub rate_hz: f64,
    /// Delay from measurement to delivery, s (rounded up to whole ticks).
    pub latency_s: f64,
    /// Standard deviation of each position axis, m.
    pub position_sigma_m: f64,
    /// Standard deviation of each attitude-error axis, rad (absent: position only).
    #[serde(default)]
    pub attitude_sigma_rad: Option<f64>,
    /// Intervals [start, end] of flight time, s, in which no fix is measured (outages).
    #[serde(default)]
    pub gaps_s: Vec<[f64; 2]>,
}

/// Motion capture: 100 Hz, 10 ms latency, 2 mm and 0.3° noise.
pub fn default_fix() -> FixParams {
    FixParams {
        rate_hz: 100.0,
        latency_s: 0.01,
        position_sigma_m: 2.0e-3,
        attitude_sigma_rad: Some(5.0e-3),
        gaps_s: Vec::new(),
    }
}

/// A magnetometer.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MagParams {
    /// Measurement rate, Hz; must divide the control rate.
    pub rate_hz: f64,
    /// Standard deviation of each axis, in units of the field's magnitude.
    pub sigma: f64,
    /// Inclination of the field below the horizontal, rad (Zurich: 1.1).
    #[serde(default = "default_inclination")]
    pub inclination_rad: f64,
    /// Declination: the field's heading from the world x axis, rad.
    #[serde(default)]
    pub declination_rad: f64,
}

fn default_inclination() -> f64 {
    1.1
}

impl MagParams {
    /// The unit earth field m_w in world axes (z up: a positive inclination points down).
    pub fn field(&self) -> Vector3<f64> {
        let (si, ci) = self.inclination_rad.sin_cos();
        let (sd, cd) = self.declination_rad.sin_cos();
        Vector3::new(ci * cd, ci * sd, -si)
    }
}

/// `[sensors]`: every sensor of the simulated vehicle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorParams {
    /// Seed of every random draw.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Gyroscope.
    #[serde(default = "default_gyro")]
    pub gyro: ImuNoise,
    /// Accelerometer.
    #[serde(default = "default_accel")]
    pub accel: ImuNoise,
    /// Position/attitude fix.
    #[serde(default = "default_fix")]
    pub fix: FixParams,
    /// Magnetometer (absent: none).
    #[serde(default)]
    pub mag: Option<MagParams>,
}

fn default_seed() -> u64 {
    1
}

impl Default for SensorParams {
    fn default() -> Self {
        Self {
            seed: default_seed(),
            gyro: default_gyro(),
            accel: default_accel(),
            fix: default_fix(),
            mag: None,
        }
    }
}

impl SensorParams {
    /// Ticks from a fix's measurement to its delivery at `rate_hz`.
    pub fn fix_latency_ticks(&self, rate_hz: f64) -> u64 {
        // a tolerance so 0.01 s × 1000 Hz is 10 ticks, not 11
        (self.fix.latency_s * rate_hz - 1e-9).ceil().max(0.0) as u64
    }
}

/// A fix measured but not yet delivered.
#[derive(Clone, Copy, Debug, Default)]
struct Pending {
    due: u64,
    cycle: u64,
    t: f64,
    position: [f64; 3],
    quaternion: [f64; 4],
    attitude: bool,
}

/// The sensors of one flight.
#[derive(Clone, Debug)]
pub struct Sensors {
    params: SensorParams,
    rng: Pcg64Mcg,
    /// Tick period, s.
    dt: f64,
    fix_every: u64,
    fix_latency: u64,
    mag_every: Option<u64>,
    mag_field: Vector3<f64>,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    /// Fixes in flight, oldest first; sized at construction (never grows in the loop).
    pending: std::collections::VecDeque<Pending>,
}

impl Sensors {
    /// The sensors of `params` sampled at `rate_hz` (the tick rate). Rates must divide it
    /// (the config checks).
    pub fn new(params: SensorParams, rate_hz: f64) -> Self {
        let mut rng = Pcg64Mcg::seed_from_u64(params.seed);
        let mut draw3 = |s: f64| Vector3::from_fn(|_, _| s * normal(&mut rng));
        let gyro_bias = draw3(params.gyro.initial_bias_sigma);
        let accel_bias = draw3(params.accel.initial_bias_sigma);
        let every = |r: f64| ((rate_hz / r).round() as u64).max(1);
        let fix_every = every(params.fix.rate_hz);
        let fix_latency = params.fix_latency_ticks(rate_hz);
        let capacity = (fix_latency / fix_every + 2) as usize;
        Self {
            fix_every,
            fix_latency,
            mag_every: params.mag.map(|m| every(m.rate_hz)),
            mag_field: params.mag.map_or_else(Vector3::zeros, |m| m.field()),
            dt: 1.0 / rate_hz,
            gyro_bias,
            accel_bias,
            pending: std::collections::VecDeque::with_capacity(capacity),
            rng,
            params,
        }
    }

    /// The parameters.
    pub fn params(&self) -> &SensorParams {
        &self.params
    }

    /// True biases (b_g, b_a) now, for tests and the log.
    pub fn biases(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.gyro_bias, self.accel_bias)
    }

    fn n3(&mut self, sigma: f64) -> Vector3<f64> {
        let rng = &mut self.rng;
        Vector3::from_fn(|_, _| sigma * normal(rng))
    }

    fn in_gap(&self, t: f64) -> bool {
        self.params
            .fix
            .gaps_s
            .iter()
            .any(|[a, b]| t >= *a - 1e-12 && t < *b)
    }

    /// The sensor sample of tick `truth.header.cycle`, from the true state and the ideal IMU
    /// over the tick before it. Header times are copied from `truth`.
    pub fn measure(&mut self, truth: &PlantSample, imu: &ImuTruth) -> SensorSample {
        let k = truth.header.cycle;
        let t = truth.header.t;
        let (g, a) = (self.params.gyro, self.params.accel);
        // the mean of white noise over Δt has σ = N/√Δt; instantaneous values: one tick's
        let span = if imu.dt > 0.0 { imu.dt } else { self.dt };
        let ng = self.n3(g.noise_density / span.sqrt());
        let na = self.n3(a.noise_density / span.sqrt());
        let mut valid = 0;
        let (gyro, gs) = clip(imu.gyro + self.gyro_bias + ng, g.range);
        let (accel, as_) = clip(imu.accel + self.accel_bias + na, a.range);
        if gs {
            valid |= sensor::GYRO_SATURATED;
        }
        if as_ {
            valid |= sensor::ACCEL_SATURATED;
        }
        // the bias walks on to the next tick
        let wg = self.n3(g.bias_random_walk * self.dt.sqrt());
        let wa = self.n3(a.bias_random_walk * self.dt.sqrt());
        self.gyro_bias += wg;
        self.accel_bias += wa;

        let q = quaternion(&truth.quaternion);
        if k.is_multiple_of(self.fix_every) && !self.in_gap(t) {
            let p = Vector3::from(truth.position) + self.n3(self.params.fix.position_sigma_m);
            let (qm, attitude) = match self.params.fix.attitude_sigma_rad {
                Some(s) => (q * UnitQuaternion::from_scaled_axis(self.n3(s)), true),
                None => (q, false),
            };
            if self.pending.len() < self.pending.capacity() {
                self.pending.push_back(Pending {
                    due: k + self.fix_latency,
                    cycle: k,
                    t,
                    position: p.into(),
                    quaternion: quaternion_array(&qm),
                    attitude,
                });
            }
        }
        let mut s = SensorSample {
            header: Header {
                stage: StageId::Plant.wire(),
                ..truth.header
            },
            gyro: gyro.into(),
            accel: accel.into(),
            imu_dt: imu.dt,
            valid,
            ..Default::default()
        };
        if let Some(f) = self.pending.front().copied()
            && f.due <= k
        {
            self.pending.pop_front();
            s.fix_position = f.position;
            s.fix_quaternion = f.quaternion;
            s.fix_cycle = f.cycle;
            s.fix_t = f.t;
            s.valid |= sensor::POSITION;
            if f.attitude {
                s.valid |= sensor::ATTITUDE;
            }
        }
        if let (Some(m), Some(every)) = (self.params.mag, self.mag_every)
            && k.is_multiple_of(every)
        {
            let b = q.inverse() * self.mag_field + self.n3(m.sigma);
            s.mag = b.into();
            s.valid |= sensor::MAG;
        }
        s
    }
}

fn normal(rng: &mut Pcg64Mcg) -> f64 {
    StandardNormal.sample(rng)
}

/// Clips each axis to ±range; true when one was clipped.
fn clip(v: Vector3<f64>, range: Option<f64>) -> (Vector3<f64>, bool) {
    match range {
        Some(r) => {
            let c = v.map(|x| x.clamp(-r, r));
            (c, c != v)
        }
        None => (v, false),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(k: u64, rate: f64) -> PlantSample {
        PlantSample {
            header: Header {
                cycle: k,
                t: k as f64 / rate,
                ..Default::default()
            },
            position: [1.0, 2.0, 3.0],
            quaternion: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    #[test]
    fn fixes_arrive_after_their_latency_at_their_rate() {
        let rate = 1000.0;
        let p = SensorParams {
            fix: FixParams {
                rate_hz: 100.0,
                latency_s: 0.025,
                gaps_s: vec![[0.1, 0.2]],
                ..default_fix()
            },
            ..Default::default()
        };
        let mut s = Sensors::new(p, rate);
        let mut got = Vec::new();
        for k in 0..400 {
            let m = s.measure(&truth(k, rate), &ImuTruth::default());
            if m.has(sensor::POSITION) {
                got.push((m.header.cycle, m.fix_cycle));
            }
        }
        // every 10 ticks, 25 ticks late, none measured in [0.1, 0.2) s
        let want: Vec<(u64, u64)> = (0..400)
            .step_by(10)
            .filter(|k| !(100..200).contains(k) && k + 25 < 400)
            .map(|k| (k + 25, k))
            .collect();
        assert_eq!(got, want);
    }

    #[test]
    fn same_seed_same_noise_other_seed_other_noise() {
        let run = |seed| {
            let mut s = Sensors::new(
                SensorParams {
                    seed,
                    ..Default::default()
                },
                1000.0,
            );
            (0..50)
                .map(|k| s.measure(&truth(k, 1000.0), &ImuTruth::default()).gyro)
                .collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }

    #[test]
    fn white_noise_has_the_configured_density() {
        // σ of the per-tick mean must be N/√Δt; 60 000 draws pin it to ±1 %
        let rate = 1000.0;
        let p = SensorParams {
            gyro: ImuNoise {
                noise_density: 1e-3,
                ..ImuNoise::IDEAL
            },
            ..Default::default()
        };
        let mut s = Sensors::new(p, rate);
        let imu = ImuTruth {
            dt: 1.0 / rate,
            ..Default::default()
        };
        let n = 20_000;
        let sum2: f64 = (0..n)
            .map(|k| Vector3::from(s.measure(&truth(k, rate), &imu).gyro).norm_squared())
            .sum();
        let sigma = (sum2 / (3 * n) as f64).sqrt();
        let want = 1e-3 * rate.sqrt();
        assert!((sigma / want - 1.0).abs() < 0.01, "{sigma} vs {want}");
    }

    #[test]
    fn saturation_clips_and_flags() {
        let p = SensorParams {
            gyro: ImuNoise {
                range: Some(1.0),
                ..ImuNoise::IDEAL
            },
            ..Default::default()
        };
        let mut s = Sensors::new(p, 1000.0);
        let imu = ImuTruth {
            gyro: Vector3::new(2.0, -0.5, -3.0),
            ..Default::default()
        };
        let m = s.measure(&truth(0, 1000.0), &imu);
        assert_eq!(m.gyro, [1.0, -0.5, -1.0]);
        assert!(m.has(sensor::GYRO_SATURATED) && !m.has(sensor::ACCEL_SATURATED));
    }

    #[test]
    fn magnetometer_reads_the_field_in_body_axes() {
        let mag = MagParams {
            rate_hz: 1000.0,
            sigma: 0.0,
            inclination_rad: 0.0,
            declination_rad: 0.0,
        };
        let mut s = Sensors::new(
            SensorParams {
                mag: Some(mag),
                ..Default::default()
            },
            1000.0,
        );
        // yawed by +90°: north (world x) is body −y
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let mut t = truth(0, 1000.0);
        t.quaternion = quaternion_array(&q);
        let m = s.measure(&t, &ImuTruth::default());
        assert!((Vector3::from(m.mag) - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
    }
}
