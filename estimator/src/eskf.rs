//! Error-state Kalman filter (ESKF) fusing the IMU with delayed position/attitude fixes and
//! the magnetometer (Solà, "Quaternion kinematics for the error-state Kalman filter", 2017).
//!
//! Nominal state: η, η̇, q (body→world), gyro bias b_g, accelerometer bias b_a. Error state
//! δx = [δη, δη̇, δθ, δb_g, δb_a] with the attitude error about the body axes,
//! q_true = q ⊗ Exp(δθ).
//!
//! Propagation over a tick Δt with the IMU means ω_m, f_m:
//! ω̂ = ω_m − b_g, â = R_½(f_m − b_a) − g e₃ (R_½ the attitude at mid-tick, q ⊗ Exp(ω̂Δt/2)),
//! η ← η + η̇ Δt + ½ â Δt², η̇ ← η̇ + â Δt, q ← q ⊗ Exp(ω̂ Δt), and P ← F P Fᵀ + Q with
//! F = [[I, IΔt, 0, 0, 0], [0, I, −R[f_m − b_a]×Δt, 0, −RΔt], [0, 0, Exp(ω̂Δt)ᵀ, −IΔt, 0],
//! [0, 0, 0, I, 0], [0, 0, 0, 0, I]] and Q = diag(0, N_a²Δt, N_g²Δt, B_g²Δt, B_a²Δt) (the
//! IMU delivers means, whose white noise has variance N²/Δt).
//!
//! Latency: the filter keeps its posterior and the IMU of the last `history` ticks. A fix
//! measured at an earlier tick is applied to the posterior of that tick, and the ticks since
//! are propagated again (re-applying their magnetometer readings): the result is the estimate
//! a filter would have had with the fix on time. Fixes older than the history are dropped and
//! counted.
//!
//! The step allocates nothing: the history is sized at construction.

use nalgebra::{Matrix3, SMatrix, SVector, UnitQuaternion, Vector3};
use protocol::{ERROR_STATES, Header, SensorSample, StageId, StateEstimate, flags, sensor};
use vehicle::kinematics::{euler_of, euler_rate_matrix, quaternion, quaternion_array};

/// Error-state covariance.
pub type Cov = SMatrix<f64, ERROR_STATES, ERROR_STATES>;
type Vec15 = SVector<f64, ERROR_STATES>;

/// Offsets of the error-state blocks.
pub mod block {
    /// δη.
    pub const P: usize = 0;
    /// δη̇.
    pub const V: usize = 3;
    /// δθ.
    pub const TH: usize = 6;
    /// δb_g.
    pub const BG: usize = 9;
    /// δb_a.
    pub const BA: usize = 12;
}
use block::{BA, BG, P, TH, V};

/// Noise the filter assumes (its tuning; matched to the sensors by default).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EskfNoise {
    /// Gyroscope white-noise density N_g, rad/s/√Hz.
    pub gyro_noise_density: f64,
    /// Accelerometer white-noise density N_a, m/s²/√Hz.
    pub accel_noise_density: f64,
    /// Gyroscope bias random walk B_g, rad/s/√s.
    pub gyro_bias_random_walk: f64,
    /// Accelerometer bias random walk B_a, m/s²/√s.
    pub accel_bias_random_walk: f64,
    /// Position fix σ per axis, m.
    pub position_sigma_m: f64,
    /// Attitude fix σ per axis, rad.
    pub attitude_sigma_rad: f64,
    /// Magnetometer σ per axis, field units.
    pub mag_sigma: f64,
}

/// Initial standard deviations of the error state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EskfInitialSigma {
    /// δη, m.
    pub position_m: f64,
    /// δη̇, m/s.
    pub velocity_m_s: f64,
    /// δθ, rad.
    pub attitude_rad: f64,
    /// δb_g, rad/s.
    pub gyro_bias_rad_s: f64,
    /// δb_a, m/s².
    pub accel_bias_m_s2: f64,
}

/// Everything the filter needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EskfParams {
    /// Tick rate, Hz.
    pub rate_hz: f64,
    /// Gravity g, m/s².
    pub g: f64,
    /// Noise model.
    pub noise: EskfNoise,
    /// Initial uncertainty.
    pub initial_sigma: EskfInitialSigma,
    /// Initial η, m.
    pub initial_position: [f64; 3],
    /// Initial η̇, m/s.
    pub initial_velocity: [f64; 3],
    /// Initial ξ = (ψ, θ, φ), rad.
    pub initial_euler: [f64; 3],
    /// Unit earth field m_w in world axes (magnetometer updates).
    pub mag_field: [f64; 3],
    /// Oldest fix applied, ticks after its measurement (the history length).
    pub history_ticks: usize,
    /// Flag [`flags::DEAD_RECKONING`] after this many ticks without a position fix.
    pub fix_timeout_ticks: u64,
    /// Reject a measurement whose squared Mahalanobis innovation exceeds this (χ², 3 dof).
    pub innovation_gate: f64,
    /// Flag [`flags::STALE_INPUT`] once gyro and accelerometer repeated the very same values
    /// for this many ticks: a noisy IMU never does, a stuck one always (0: off).
    pub stuck_imu_ticks: u64,
    /// Flag [`flags::STALE_INPUT`] after this many ticks without a fix: dead reckoning has
    /// gone on too long to fly on (0: never).
    pub stale_after_ticks: u64,
}

impl EskfParams {
    /// A MEMS IMU with 100 Hz motion capture (the default config's figures) at `rate_hz`,
    /// starting at rest at `position`: for examples and tests.
    pub fn example(rate_hz: f64, position: [f64; 3]) -> Self {
        Self {
            rate_hz,
            g: 9.81,
            noise: EskfNoise {
                gyro_noise_density: 5e-5,
                accel_noise_density: 7e-4,
                gyro_bias_random_walk: 1e-5,
                accel_bias_random_walk: 1e-4,
                position_sigma_m: 2e-3,
                attitude_sigma_rad: 5e-3,
                mag_sigma: 1e-2,
            },
            initial_sigma: EskfInitialSigma {
                position_m: 0.05,
                velocity_m_s: 0.05,
                attitude_rad: 0.02,
                gyro_bias_rad_s: 5e-3,
                accel_bias_m_s2: 2e-2,
            },
            initial_position: position,
            initial_velocity: [0.0; 3],
            initial_euler: [0.0; 3],
            mag_field: [0.45, 0.0, -0.89],
            history_ticks: (0.1 * rate_hz).ceil() as usize,
            fix_timeout_ticks: (0.25 * rate_hz).round() as u64,
            innovation_gate: 100.0,
            // the examples' samples are noise-free: repeats are legitimate, no stuck check
            stuck_imu_ticks: 0,
            stale_after_ticks: (2.0 * rate_hz).round() as u64,
        }
    }
}

/// The nominal state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Nominal {
    /// η, m.
    pub p: Vector3<f64>,
    /// η̇, m/s.
    pub v: Vector3<f64>,
    /// Attitude body→world.
    pub q: UnitQuaternion<f64>,
    /// b_g, rad/s.
    pub bg: Vector3<f64>,
    /// b_a, m/s².
    pub ba: Vector3<f64>,
}

/// One tick of history: the IMU that propagated into it, its magnetometer reading and the
/// posterior after it.
#[derive(Clone, Copy, Debug)]
struct Slot {
    cycle: u64,
    gyro: Vector3<f64>,
    accel: Vector3<f64>,
    dt: f64,
    mag: Option<Vector3<f64>>,
    x: Nominal,
    p: Cov,
}

/// Counters of the filter's decisions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EskfCounters {
    /// Fixes applied.
    pub fixes: u64,
    /// Fixes applied to an earlier tick and re-propagated.
    pub late_fixes: u64,
    /// Fixes older than the history, dropped.
    pub stale_fixes: u64,
    /// Measurements rejected by the innovation gate.
    pub rejected: u64,
    /// Fixes refused because they repeated the previous fix's values bit for bit (a stuck
    /// source; checked like the IMU, when `stuck_imu_ticks` > 0).
    pub stuck_fixes: u64,
    /// Magnetometer readings applied.
    pub mags: u64,
    /// Samples with a non-finite value (the value was not used).
    pub invalid: u64,
}

/// The error-state Kalman filter.
#[derive(Clone, Debug)]
pub struct Eskf {
    prm: EskfParams,
    x: Nominal,
    p: Cov,
    history: Vec<Slot>,
    started: bool,
    last_cycle: u64,
    last_fix_cycle: Option<u64>,
    /// The last good IMU (used in place of a non-finite one).
    gyro: Vector3<f64>,
    accel: Vector3<f64>,
    euler: Vector3<f64>,
    sequence: u64,
    counters: EskfCounters,
    /// Consecutive samples whose IMU values equal the previous ones bit for bit.
    repeats: u64,
    /// The previous fix's position.
    last_fix: [f64; 3],
    /// Started mid-flight (a restart): the initial state is unknown until the first fix.
    joined: Joined,
}

/// How a filter that started mid-flight comes to an estimate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Joined {
    /// Started at cycle 0 from the configured initial state.
    AtStart,
    /// Started later: waiting for a fix to start from.
    AwaitingFix,
    /// Started from a fix; flagged stale until the velocity is known to [`SETTLED_SIGMA_V`].
    Settling,
    /// Settled.
    Settled,
}

/// Velocity standard deviation below which a filter that joined mid-flight is flown on, m/s.
pub const SETTLED_SIGMA_V: f64 = 0.05;
/// Velocity standard deviation a filter joining mid-flight starts with, m/s.
const JOIN_SIGMA_V: f64 = 2.0;
/// Attitude standard deviation a filter joining mid-flight starts with without an attitude
/// fix, rad.
const JOIN_SIGMA_ATTITUDE: f64 = 0.2;

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    v.cross_matrix()
}

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl Eskf {
    /// A filter at the initial state of `prm`.
    pub fn new(prm: EskfParams) -> Self {
        let e = prm.initial_euler;
        let x = Nominal {
            p: prm.initial_position.into(),
            v: prm.initial_velocity.into(),
            q: UnitQuaternion::from_euler_angles(e[2], e[1], e[0]),
            bg: Vector3::zeros(),
            ba: Vector3::zeros(),
        };
        let s = prm.initial_sigma;
        let mut d = Vec15::zeros();
        for (o, sig) in [
            (P, s.position_m),
            (V, s.velocity_m_s),
            (TH, s.attitude_rad),
            (BG, s.gyro_bias_rad_s),
            (BA, s.accel_bias_m_s2),
        ] {
            d.fixed_rows_mut::<3>(o).fill(sig * sig);
        }
        let p = Cov::from_diagonal(&d);
        let slot = Slot {
            cycle: u64::MAX,
            gyro: Vector3::zeros(),
            accel: Vector3::zeros(),
            dt: 0.0,
            mag: None,
            x,
            p,
        };
        Self {
            history: vec![slot; prm.history_ticks + 1],
            x,
            p,
            started: false,
            last_cycle: 0,
            last_fix_cycle: None,
            gyro: Vector3::zeros(),
            accel: Vector3::new(0.0, 0.0, prm.g),
            euler: Vector3::from(e),
            sequence: 0,
            counters: EskfCounters::default(),
            repeats: 0,
            last_fix: [f64::NAN; 3],
            joined: Joined::AtStart,
            prm,
        }
    }

    /// The nominal state.
    pub fn nominal(&self) -> &Nominal {
        &self.x
    }

    /// Overrides the nominal state (tests start the filter off the truth this way).
    pub fn set_nominal(&mut self, x: Nominal) {
        self.x = x;
        self.euler = euler_of(&x.q.to_rotation_matrix().into_inner(), &self.euler);
    }

    /// The error-state covariance.
    pub fn covariance(&self) -> &Cov {
        &self.p
    }

    /// Decision counters.
    pub fn counters(&self) -> EskfCounters {
        self.counters
    }

    /// The parameters.
    pub fn params(&self) -> &EskfParams {
        &self.prm
    }

    fn slot(&mut self, cycle: u64) -> &mut Slot {
        let n = self.history.len();
        &mut self.history[(cycle % n as u64) as usize]
    }

    /// x, P ← one tick of propagation with the IMU means `gyro`, `accel` over `dt`.
    fn propagate(
        x: &mut Nominal,
        p: &mut Cov,
        prm: &EskfParams,
        gyro: &Vector3<f64>,
        accel: &Vector3<f64>,
        dt: f64,
    ) {
        if dt <= 0.0 {
            return;
        }
        let w = gyro - x.bg;
        let f = accel - x.ba;
        // the specific force is a mean over the tick: rotate it by the tick's mid attitude
        let r = (x.q * UnitQuaternion::from_scaled_axis(w * (0.5 * dt)))
            .to_rotation_matrix()
            .into_inner();
        let a = r * f - Vector3::z() * prm.g;
        x.p += x.v * dt + a * (0.5 * dt * dt);
        x.v += a * dt;
        let dq = UnitQuaternion::from_scaled_axis(w * dt);
        x.q *= dq;
        // F P Fᵀ by blocks: F is identity but for five 3×3 blocks
        let m_vth = -r * skew(&f) * dt;
        let m_vba = -r * dt;
        let m_thth = dq.to_rotation_matrix().into_inner().transpose();
        let fp = Self::apply_f(p, dt, &m_vth, &m_vba, &m_thth);
        *p = Self::apply_f(&fp.transpose(), dt, &m_vth, &m_vba, &m_thth);
        let n = &prm.noise;
        for (o, q) in [
            (V, n.accel_noise_density.powi(2) * dt),
            (TH, n.gyro_noise_density.powi(2) * dt),
            (BG, n.gyro_bias_random_walk.powi(2) * dt),
            (BA, n.accel_bias_random_walk.powi(2) * dt),
        ] {
            for i in o..o + 3 {
                p[(i, i)] += q;
            }
        }
        *p = (*p + p.transpose()) * 0.5;
    }

    /// F · M for the block-sparse transition F (by column: three 3×3 blocks per column; the
    /// generic 3×15 products cost 4× more here).
    fn apply_f(
        m: &Cov,
        dt: f64,
        m_vth: &Matrix3<f64>,
        m_vba: &Matrix3<f64>,
        m_thth: &Matrix3<f64>,
    ) -> Cov {
        const N: usize = ERROR_STATES;
        let mut out = *m;
        let (src, dst) = (m.as_slice(), out.as_mut_slice());
        for j in 0..N {
            let c = &src[j * N..(j + 1) * N];
            let o = &mut dst[j * N..(j + 1) * N];
            for i in 0..3 {
                o[P + i] = c[P + i] + dt * c[V + i];
                let mut v = c[V + i];
                let mut th = -dt * c[BG + i];
                for l in 0..3 {
                    v += m_vth[(i, l)] * c[TH + l] + m_vba[(i, l)] * c[BA + l];
                    th += m_thth[(i, l)] * c[TH + l];
                }
                o[V + i] = v;
                o[TH + i] = th;
            }
        }
        out
    }

    /// Measurement update of a 3-row measurement whose Jacobian is `h` on the block at `o`:
    /// innovation `y`, noise variance `r` per axis. False when the gate rejects it.
    fn update(
        x: &mut Nominal,
        p: &mut Cov,
        gate: f64,
        o: usize,
        h: &Matrix3<f64>,
        y: &Vector3<f64>,
        r: f64,
    ) -> bool {
        let pht: SMatrix<f64, ERROR_STATES, 3> = p.fixed_columns::<3>(o) * h.transpose();
        let s = h * pht.fixed_rows::<3>(o) + Matrix3::identity() * r;
        let Some(s_inv) = s.try_inverse() else {
            return false;
        };
        if (y.transpose() * s_inv * y)[0] > gate {
            return false;
        }
        let k = pht * s_inv;
        let dx = k * y;
        *p -= k * pht.transpose();
        // inject, then reset the attitude block: G = I − [½δθ]×
        x.p += dx.fixed_rows::<3>(P);
        x.v += dx.fixed_rows::<3>(V);
        let dth: Vector3<f64> = dx.fixed_rows::<3>(TH).into();
        x.q *= UnitQuaternion::from_scaled_axis(dth);
        x.bg += dx.fixed_rows::<3>(BG);
        x.ba += dx.fixed_rows::<3>(BA);
        let g = Matrix3::identity() - skew(&dth) * 0.5;
        let rows = g * p.fixed_rows::<3>(TH);
        p.fixed_rows_mut::<3>(TH).copy_from(&rows);
        let cols = p.fixed_columns::<3>(TH) * g.transpose();
        p.fixed_columns_mut::<3>(TH).copy_from(&cols);
        *p = (*p + p.transpose()) * 0.5;
        true
    }

    fn mag_update(x: &mut Nominal, p: &mut Cov, prm: &EskfParams, m: &Vector3<f64>) -> bool {
        let pred = x.q.inverse() * Vector3::from(prm.mag_field);
        // h(δθ) = Exp(δθ)ᵀ Rᵀ m_w ≈ Rᵀm_w + [Rᵀm_w]× δθ
        Self::update(
            x,
            p,
            prm.innovation_gate,
            TH,
            &skew(&pred),
            &(m - pred),
            prm.noise.mag_sigma.powi(2),
        )
    }

    /// The position (and attitude) fix of `s`, applied to x, P.
    fn fix_update(x: &mut Nominal, p: &mut Cov, prm: &EskfParams, s: &SensorSample) -> u64 {
        let mut rejected = 0;
        let n = &prm.noise;
        let y = Vector3::from(s.fix_position) - x.p;
        if !Self::update(
            x,
            p,
            prm.innovation_gate,
            P,
            &Matrix3::identity(),
            &y,
            n.position_sigma_m.powi(2),
        ) {
            rejected += 1;
        }
        if s.has(sensor::ATTITUDE) {
            let qm = quaternion(&s.fix_quaternion);
            let y = (x.q.inverse() * qm).scaled_axis();
            if !Self::update(
                x,
                p,
                prm.innovation_gate,
                TH,
                &Matrix3::identity(),
                &y,
                n.attitude_sigma_rad.powi(2),
            ) {
                rejected += 1;
            }
        }
        rejected
    }

    fn fix_is_finite(s: &SensorSample) -> bool {
        finite3(&s.fix_position)
            && (!s.has(sensor::ATTITUDE) || s.fix_quaternion.iter().all(|v| v.is_finite()))
    }

    /// Time from the last sample to cycle `k`, s (0 for the first sample or one not newer; a
    /// lost sample in between: the IMU mean stands for the whole interval).
    fn interval_to(&self, k: u64) -> f64 {
        if self.started && k > self.last_cycle {
            (k - self.last_cycle) as f64 / self.prm.rate_hz
        } else {
            0.0
        }
    }

    /// Advances the filter by sample `s` (the filter's state changes; see [`Eskf::evaluate`]).
    fn advance(&mut self, s: &SensorSample) -> u32 {
        let k = s.header.cycle;
        let mut out_flags = 0;
        let imu_ok = finite3(&s.gyro) && finite3(&s.accel) && s.imu_dt.is_finite();
        let same = self.started
            && Vector3::from(s.gyro) == self.gyro
            && Vector3::from(s.accel) == self.accel;
        self.repeats = if same { self.repeats + 1 } else { 0 };
        if self.prm.stuck_imu_ticks > 0 && self.repeats >= self.prm.stuck_imu_ticks {
            out_flags |= flags::STALE_INPUT;
        }
        if imu_ok {
            self.gyro = s.gyro.into();
            self.accel = s.accel.into();
        } else {
            self.counters.invalid += 1;
            out_flags |= flags::INVALID_INPUT;
        }
        if s.valid & (sensor::GYRO_SATURATED | sensor::ACCEL_SATURATED) != 0 {
            out_flags |= flags::SENSOR_SATURATED;
        }
        let dt = self.interval_to(k);
        let (gyro, accel) = (self.gyro, self.accel);
        Self::propagate(&mut self.x, &mut self.p, &self.prm, &gyro, &accel, dt);
        let mag = (s.has(sensor::MAG) && finite3(&s.mag)).then(|| Vector3::from(s.mag));
        if s.has(sensor::MAG) && mag.is_none() {
            self.counters.invalid += 1;
            out_flags |= flags::INVALID_INPUT;
        }
        if let Some(m) = mag {
            if Self::mag_update(&mut self.x, &mut self.p, &self.prm, &m) {
                self.counters.mags += 1;
            } else {
                self.counters.rejected += 1;
            }
        }
        let (x, p) = (self.x, self.p);
        *self.slot(k) = Slot {
            cycle: k,
            gyro,
            accel,
            dt,
            mag,
            x,
            p,
        };
        self.started = true;
        self.last_cycle = k;
        if s.has(sensor::POSITION) {
            let stuck = self.prm.stuck_imu_ticks > 0 && s.fix_position == self.last_fix;
            self.last_fix = s.fix_position;
            if !Self::fix_is_finite(s) || s.fix_cycle > k {
                self.counters.invalid += 1;
                out_flags |= flags::INVALID_INPUT;
            } else if stuck {
                // a noisy fix never repeats: a stuck one is no fix (dead reckoning follows)
                self.counters.stuck_fixes += 1;
            } else {
                self.apply_fix(s);
            }
        }
        let timeout = self.prm.fix_timeout_ticks;
        if self
            .last_fix_cycle
            .is_none_or(|c| k.saturating_sub(c) > timeout)
            && k > timeout
        {
            out_flags |= flags::DEAD_RECKONING;
            let stale = self.prm.stale_after_ticks;
            if stale > 0
                && self
                    .last_fix_cycle
                    .is_none_or(|c| k.saturating_sub(c) > stale)
            {
                out_flags |= flags::STALE_INPUT;
            }
        }
        out_flags
    }

    /// Applies the fix of `s` at its measurement tick and re-propagates to now.
    fn apply_fix(&mut self, s: &SensorSample) {
        let (m, now) = (s.fix_cycle, s.header.cycle);
        if now - m >= self.history.len() as u64 || self.slot(m).cycle != m {
            self.counters.stale_fixes += 1;
            return;
        }
        let prm = self.prm;
        let at = self.slot(m);
        let (mut x, mut p) = (at.x, at.p);
        self.counters.rejected += Self::fix_update(&mut x, &mut p, &prm, s);
        self.counters.fixes += 1;
        self.last_fix_cycle = Some(self.last_fix_cycle.map_or(m, |c| c.max(m)));
        self.slot(m).x = x;
        self.slot(m).p = p;
        if m < now {
            self.counters.late_fixes += 1;
        }
        for c in m + 1..=now {
            // the IMU and magnetometer of the tick, not the whole slot (P is 1.8 kB)
            let sl = self.slot(c);
            if sl.cycle != c {
                continue; // a lost sample: nothing stored for it
            }
            let (gyro, accel, dt, mag) = (sl.gyro, sl.accel, sl.dt, sl.mag);
            Self::propagate(&mut x, &mut p, &prm, &gyro, &accel, dt);
            if let Some(mg) = mag {
                Self::mag_update(&mut x, &mut p, &prm, &mg);
            }
            let slot = self.slot(c);
            slot.x = x;
            slot.p = p;
        }
        self.x = x;
        self.p = p;
    }

    fn output(
        &self,
        (x, p): (&Nominal, &Cov),
        s: &SensorSample,
        gyro: &Vector3<f64>,
        euler: &Vector3<f64>,
        out_flags: u32,
    ) -> StateEstimate {
        let xi = euler_of(&x.q.to_rotation_matrix().into_inner(), euler);
        let omega = gyro - x.bg;
        let xi_dot = euler_rate_matrix(&xi)
            .lu()
            .solve(&omega)
            .unwrap_or_else(Vector3::zeros);
        let mut variance = [0.0; ERROR_STATES];
        for (i, v) in variance.iter_mut().enumerate() {
            *v = p[(i, i)];
        }
        let mut e = StateEstimate {
            header: Header {
                sequence: self.sequence,
                cycle: s.header.cycle,
                t: s.header.t,
                source_time_ns: s.header.source_time_ns,
                stage: StageId::Estimator.wire(),
                flags: out_flags,
                ..Default::default()
            },
            position: x.p.into(),
            velocity: x.v.into(),
            euler: xi.into(),
            euler_rates: xi_dot.into(),
            quaternion: quaternion_array(&x.q),
            gyro_bias: x.bg.into(),
            accel_bias: x.ba.into(),
            variance,
        };
        if !crate::is_finite(&e) {
            // never publish NaN: the last orientation of a diverged filter is no estimate
            e = StateEstimate {
                header: Header {
                    flags: out_flags | flags::INVALID_INPUT,
                    ..e.header
                },
                ..Default::default()
            };
        }
        e
    }

    /// Starts the filter from the fix of `s` (position, and attitude if it has one), at rest,
    /// with wide velocity and attitude uncertainty, forgetting the history.
    fn join_at(&mut self, s: &SensorSample) {
        let prm = &self.prm;
        self.x.p = s.fix_position.into();
        self.x.v = Vector3::zeros();
        let mut sig_th = JOIN_SIGMA_ATTITUDE;
        if s.has(sensor::ATTITUDE) && s.fix_quaternion.iter().all(|v| v.is_finite()) {
            self.x.q = quaternion(&s.fix_quaternion);
            sig_th = prm.noise.attitude_sigma_rad;
        }
        let i = prm.initial_sigma;
        let mut d = Vec15::zeros();
        for (o, sig) in [
            (P, prm.noise.position_sigma_m),
            (V, JOIN_SIGMA_V),
            (TH, sig_th),
            (BG, i.gyro_bias_rad_s),
            (BA, i.accel_bias_m_s2),
        ] {
            d.fixed_rows_mut::<3>(o).fill(sig * sig);
        }
        self.p = Cov::from_diagonal(&d);
        for slot in &mut self.history {
            slot.cycle = u64::MAX;
        }
        self.last_fix_cycle = Some(s.fix_cycle);
    }

    /// A filter started after cycle 0 (a restarted stage) knows nothing of the vehicle: it
    /// starts from the first fix and is flagged stale until it has settled.
    fn join(&mut self, s: &SensorSample) {
        if !self.started && s.header.cycle > 0 {
            self.joined = Joined::AwaitingFix;
        }
        if self.joined == Joined::AwaitingFix && s.has(sensor::POSITION) && Self::fix_is_finite(s) {
            self.join_at(s);
            self.joined = Joined::Settling;
        }
    }

    /// After a tick: [`flags::STALE_INPUT`] while a filter that joined mid-flight has no
    /// estimate to fly on yet.
    fn settle(&mut self) -> u32 {
        if self.joined == Joined::Settling
            && (0..3).all(|i| self.p[(V + i, V + i)] < SETTLED_SIGMA_V * SETTLED_SIGMA_V)
        {
            self.joined = Joined::Settled;
        }
        match self.joined {
            Joined::AwaitingFix | Joined::Settling => flags::STALE_INPUT,
            _ => 0,
        }
    }

    /// One tick: propagate with the IMU, apply the magnetometer and any (late) fix.
    pub fn step(&mut self, s: &SensorSample) -> StateEstimate {
        self.join(s);
        let f = self.advance(s) | self.settle();
        let out = self.output((&self.x, &self.p), s, &self.gyro, &self.euler, f);
        self.euler = out.euler.into();
        self.sequence += 1;
        out
    }

    /// The estimate for `s` without changing the filter: the nominal state propagated by its
    /// IMU, no measurement applied.
    pub fn evaluate(&self, s: &SensorSample) -> StateEstimate {
        let mut x = self.x;
        let mut p = self.p;
        let dt = self.interval_to(s.header.cycle);
        let (gyro, accel) = if finite3(&s.gyro) && finite3(&s.accel) {
            (Vector3::from(s.gyro), Vector3::from(s.accel))
        } else {
            (self.gyro, self.accel)
        };
        Self::propagate(&mut x, &mut p, &self.prm, &gyro, &accel, dt);
        self.output((&x, &p), s, &gyro, &self.euler, 0)
    }
}

impl protocol::Stage for Eskf {
    type Input = SensorSample;
    type Output = StateEstimate;
    fn step(&mut self, input: &SensorSample) -> StateEstimate {
        Eskf::step(self, input)
    }
    fn evaluate(&self, input: &SensorSample) -> StateEstimate {
        Eskf::evaluate(self, input)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Tick `k` of a vehicle at rest at (0, 0, 2) m, level, yaw 0.
    fn at_rest(k: u64) -> SensorSample {
        SensorSample {
            header: Header {
                cycle: k,
                t: k as f64 * 1e-3,
                ..Default::default()
            },
            accel: [0.0, 0.0, 9.81],
            imu_dt: if k == 0 { 0.0 } else { 1e-3 },
            ..Default::default()
        }
    }

    fn with_fix(mut s: SensorSample, measured: u64, position: [f64; 3]) -> SensorSample {
        s.fix_cycle = measured;
        s.fix_position = position;
        s.valid |= sensor::POSITION;
        s
    }

    #[test]
    fn a_filter_started_mid_flight_waits_for_a_fix_starts_from_it_and_settles() {
        // configured for (10, 10, 10), started at cycle 5000 with the vehicle at rest at
        // (0, 0, 2): nothing to fly on until a fix, then the fix, flagged until settled
        let mut f = Eskf::new(EskfParams::example(1000.0, [10.0, 10.0, 10.0]));
        let k0 = 5000;
        for k in k0..k0 + 5 {
            assert!(f.step(&at_rest(k)).header.has(flags::STALE_INPUT));
        }
        let mut settled = None;
        for k in k0 + 5..k0 + 3000 {
            let s = if k % 10 == 5 {
                with_fix(at_rest(k), k, [0.0, 0.0, 2.0])
            } else {
                at_rest(k)
            };
            let e = f.step(&s);
            if k == k0 + 5 {
                assert!((Vector3::from(e.position) - Vector3::new(0.0, 0.0, 2.0)).norm() < 1e-9);
                assert!(e.header.has(flags::STALE_INPUT));
            }
            if settled.is_none() && !e.header.has(flags::STALE_INPUT) {
                settled = Some(k - k0);
                // settled: the velocity variance is below the threshold on every axis
                assert!(
                    e.variance[V..V + 3]
                        .iter()
                        .all(|v| *v < SETTLED_SIGMA_V.powi(2))
                );
            }
        }
        let after = settled.expect("the filter settles");
        assert!(after < 3000, "settled after {after} ticks");
        // a filter started at cycle 0 is not flagged
        let mut g = Eskf::new(EskfParams::example(1000.0, [0.0, 0.0, 2.0]));
        assert!(!g.step(&at_rest(0)).header.has(flags::STALE_INPUT));
    }

    #[test]
    fn at_rest_without_fixes_the_variance_grows_as_the_imu_model_says() {
        // δη̇_z of a level vehicle at rest integrates the accelerometer's white noise and its
        // bias uncertainty: after t its variance grows by N_a² t + σ_ba² t² (closed form; the
        // tilt terms do not reach the vertical axis to first order)
        let prm = EskfParams::example(1000.0, [0.0, 0.0, 2.0]);
        let mut f = Eskf::new(prm);
        let v0 = f.covariance()[(V + 2, V + 2)];
        for k in 0..=100 {
            f.step(&at_rest(k));
        }
        let dv = f.covariance()[(V + 2, V + 2)] - v0;
        let white = prm.noise.accel_noise_density.powi(2) * 0.1;
        let bias = prm.initial_sigma.accel_bias_m_s2.powi(2) * 0.1f64.powi(2);
        assert!(
            (dv - (white + bias)).abs() < 0.02 * (white + bias),
            "{dv} vs {}",
            white + bias
        );
        // and the estimate stays put: the IMU reads exactly gravity
        assert!((f.nominal().p - Vector3::new(0.0, 0.0, 2.0)).norm() < 1e-12);
    }

    #[test]
    fn non_finite_inputs_are_flagged_and_never_published() {
        let mut f = Eskf::new(EskfParams::example(1000.0, [0.0, 0.0, 2.0]));
        f.step(&at_rest(0));
        let mut bad = at_rest(1);
        bad.gyro[1] = f64::NAN;
        let e = f.step(&bad);
        assert!(e.header.has(flags::INVALID_INPUT) && crate::is_finite(&e));
        let bad_fix = with_fix(at_rest(2), 2, [f64::INFINITY, 0.0, 2.0]);
        let e = f.step(&bad_fix);
        assert!(e.header.has(flags::INVALID_INPUT) && crate::is_finite(&e));
        assert_eq!(f.counters().fixes, 0);
        assert_eq!(f.counters().invalid, 2);
        // a fix from the future is malformed too
        let e = f.step(&with_fix(at_rest(3), 9, [0.0, 0.0, 2.0]));
        assert!(e.header.has(flags::INVALID_INPUT));
    }

    #[test]
    fn a_fix_older_than_the_history_is_dropped_and_an_outlier_rejected() {
        let mut prm = EskfParams::example(1000.0, [0.0, 0.0, 2.0]);
        prm.history_ticks = 20;
        let mut f = Eskf::new(prm);
        for k in 0..30 {
            f.step(&at_rest(k));
        }
        f.step(&with_fix(at_rest(30), 5, [0.0, 0.0, 2.0]));
        assert_eq!((f.counters().stale_fixes, f.counters().fixes), (1, 0));
        // 10 m off with σ of centimetres: far outside the gate
        f.step(&with_fix(at_rest(31), 31, [10.0, 0.0, 2.0]));
        assert_eq!(f.counters().rejected, 1);
        assert!((f.nominal().p - Vector3::new(0.0, 0.0, 2.0)).norm() < 1e-9);
    }

    #[test]
    fn a_position_fix_pulls_the_estimate_by_the_kalman_gain() {
        // one update from a diagonal P: the gain of each axis is P/(P + R), a closed form
        let prm = EskfParams::example(1000.0, [0.0, 0.0, 2.0]);
        let mut f = Eskf::new(prm);
        let p0 = prm.initial_sigma.position_m.powi(2);
        let r = prm.noise.position_sigma_m.powi(2);
        f.step(&with_fix(at_rest(0), 0, [0.1, -0.2, 2.3]));
        let k = p0 / (p0 + r);
        let want = Vector3::new(0.1 * k, -0.2 * k, 2.0 + 0.3 * k);
        assert!(
            (f.nominal().p - want).norm() < 1e-12,
            "{} vs {want}",
            f.nominal().p
        );
        assert!((f.covariance()[(P, P)] - p0 * r / (p0 + r)).abs() < 1e-15);
    }

    #[test]
    fn the_magnetometer_corrects_the_heading() {
        // start 0.2 rad off in yaw; the field read in a level body at yaw 0 brings it back
        // (position fixes pin the tilt, which the field alone cannot tell from the heading)
        let mut prm = EskfParams::example(1000.0, [0.0, 0.0, 2.0]);
        prm.initial_euler = [0.2, 0.0, 0.0];
        prm.initial_sigma.attitude_rad = 0.3;
        let field = prm.mag_field;
        let mut f = Eskf::new(prm);
        for k in 0..2000 {
            let mut s = at_rest(k);
            if k % 10 == 0 {
                s = with_fix(s, k, [0.0, 0.0, 2.0]);
                s.mag = field;
                s.valid |= sensor::MAG;
            }
            f.step(&s);
        }
        let r = f.nominal().q.to_rotation_matrix().into_inner();
        let yaw = euler_of(&r, &Vector3::zeros())[0];
        assert!(yaw.abs() < 1e-3, "yaw {yaw}");
        assert_eq!(f.counters().mags, 200);
    }
}
