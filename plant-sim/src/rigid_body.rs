//! Rigid-body plant: Newton–Euler with body torques, attitude as a unit quaternion (no Euler
//! singularity in the dynamics), rotor forces f = k w² and moments (7)–(9) through the mixer's
//! geometry, rotor speed limits and first-order motor lag.
//!
//! ṗ = v, v̇ = R(q) F_b / m − g e₃, q̇ = ½ q ⊗ (0, ω), 𝓘 ω̇ = τ_b − ω × 𝓘 ω,
//! ẇ_i = (sat(w_cmd,i) − w_i) / T_m. Neglected: rotor gyroscopic torques, drag, ground.
//! Euler angles are published unwrapped (continuous in time) for the controllers.
//!
//! A [`Disturbance`] adds what the controllers' model does not know (the robustness
//! campaign's uncertainties): a centre of mass off the rotors' centre (τ_b − c × F_b about
//! the CoM), wind acting through a linear drag on the air-relative velocity, c_w (v_w − v),
//! with first-order Gauss–Markov gusts, and a rotor that loses part of its thrust.

use crate::{ImuMean, ImuTruth, InitialState, rk4};
use nalgebra::{Quaternion, SVector, UnitQuaternion, Vector3};
use protocol::{ActuatorCommand, Header, MAX_ROTORS, PlantSample, StageId};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;
use vehicle::kinematics::euler_rate_matrix;
use vehicle::mixer::Mixer;
use vehicle::params::VehicleParams;

/// State x = [p (3), v (3), q (w, x, y, z), ω (3), rotor speeds (8)].
pub type State = SVector<f64, 21>;
const P: usize = 0;
const V: usize = 3;
const Q: usize = 6;
const W: usize = 10;
const ROT: usize = 13;

/// Wind on the airframe: a world-frame force c_w (v_w − v), v_w = mean + gust. Each gust axis
/// is a first-order Gauss–Markov process of standard deviation σ and correlation time T
/// (the Dryden longitudinal spectrum's shape, T = L/V), advanced exactly per integration
/// step: g ← a g + σ √(1 − a²) n, a = e^(−h/T), held over the step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wind {
    /// Mean wind velocity, world frame, m/s.
    pub mean_m_s: [f64; 3],
    /// Gust standard deviation per axis, m/s.
    pub gust_sigma_m_s: f64,
    /// Gust correlation time T, s.
    pub gust_time_s: f64,
    /// Drag coefficient c_w the wind acts through, N·s/m.
    pub drag_n_s_m: f64,
    /// Seed of the gusts.
    pub seed: u64,
}

/// A rotor that loses part of its thrust (a damaged propeller: it spins as commanded, its
/// force and moment, both ∝ w², drop to `thrust_fraction`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RotorLoss {
    /// Which rotor (mixer order).
    pub rotor: usize,
    /// Thrust left, 0 … 1.
    pub thrust_fraction: f64,
    /// From this time on, s.
    pub at_s: f64,
}

/// What the plant does that the controllers' model does not know.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Disturbance {
    /// Centre of mass from the rotors' centre, body axes, m.
    pub com_offset_m: [f64; 3],
    /// Wind, if any.
    pub wind: Option<Wind>,
    /// A rotor losing thrust, if any.
    pub rotor_loss: Option<RotorLoss>,
}

/// The gust process of a [`Wind`].
#[derive(Clone, Debug)]
struct Gust {
    wind: Wind,
    rng: Pcg64Mcg,
    value: Vector3<f64>,
}

impl Gust {
    fn new(wind: Wind) -> Self {
        let mut rng = Pcg64Mcg::seed_from_u64(wind.seed);
        // start in the stationary distribution
        let value = Vector3::from_fn(|_, _| wind.gust_sigma_m_s * normal(&mut rng));
        Self { wind, rng, value }
    }

    /// The wind velocity now, m/s.
    fn velocity(&self) -> Vector3<f64> {
        Vector3::from(self.wind.mean_m_s) + self.value
    }

    fn advance(&mut self, h: f64) {
        let a = (-h / self.wind.gust_time_s).exp();
        let s = self.wind.gust_sigma_m_s * (1.0 - a * a).sqrt();
        for i in 0..3 {
            self.value[i] = a * self.value[i] + s * normal(&mut self.rng);
        }
    }
}

fn normal(rng: &mut Pcg64Mcg) -> f64 {
    StandardNormal.sample(rng)
}

/// The rigid-body plant.
#[derive(Clone, Debug)]
pub struct RigidBodyPlant {
    params: VehicleParams,
    mixer: Mixer,
    t: f64,
    x: State,
    /// Euler angles of the last step, the reference for unwrapping.
    euler: Vector3<f64>,
    /// The command of the last step (ideal motors follow it).
    last: ActuatorCommand,
    imu: ImuMean,
    disturbance: Disturbance,
    gust: Option<Gust>,
}

pub use vehicle::kinematics::euler_of;

impl RigidBodyPlant {
    /// A plant of vehicle `params` at `init`, rotors spinning at hover speed.
    pub fn new(params: VehicleParams, init: &InitialState) -> Self {
        let mixer = Mixer::new(&params);
        let xi = Vector3::from(init.euler);
        let q = UnitQuaternion::from_euler_angles(xi[2], xi[1], xi[0]);
        let omega = euler_rate_matrix(&xi) * Vector3::from(init.euler_rates);
        let hover = mixer.allocate(&Vector3::new(0.0, 0.0, params.weight()), &Vector3::zeros());
        let mut x = State::zeros();
        x.fixed_rows_mut::<3>(P)
            .copy_from(&Vector3::from(init.position));
        x.fixed_rows_mut::<3>(V)
            .copy_from(&Vector3::from(init.velocity));
        (x[Q], x[Q + 1], x[Q + 2], x[Q + 3]) = (q.w, q.i, q.j, q.k);
        x.fixed_rows_mut::<3>(W).copy_from(&omega);
        for i in 0..mixer.count() {
            x[ROT + i] = hover.speeds[i];
        }
        Self {
            params,
            mixer,
            t: 0.0,
            x,
            euler: xi,
            last: ActuatorCommand::default(),
            imu: ImuMean::default(),
            disturbance: Disturbance::default(),
            gust: None,
        }
    }

    /// The same plant under `d`.
    pub fn with_disturbance(mut self, d: Disturbance) -> Self {
        self.gust = d.wind.map(Gust::new);
        self.disturbance = d;
        self
    }

    /// The wind's force on the body moving at `v` (world frame), N.
    fn wind_force(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.gust
            .as_ref()
            .map_or_else(Vector3::zeros, |g| (g.velocity() - v) * g.wind.drag_n_s_m)
    }

    /// The rotors' wrench about the centre of mass for speeds `w` at time `t`.
    fn rotor_wrench(&self, w: &[f64; MAX_ROTORS], t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let mut w = *w;
        if let Some(l) = self.disturbance.rotor_loss
            && t >= l.at_s
            && l.rotor < self.mixer.count()
        {
            // force and moment ∝ w²
            w[l.rotor] *= l.thrust_fraction.sqrt();
        }
        let (f, tau) = self.mixer.wrench(&w);
        let c = Vector3::from(self.disturbance.com_offset_m);
        (f, tau - c.cross(&f))
    }

    /// Body rate ω and specific force of state `x` under `cmd`: what an accelerometer reads,
    /// the rotors' force and the drag (when configured) over the mass, in the body frame.
    fn imu_of(&self, x: &State, cmd: &ActuatorCommand) -> (Vector3<f64>, Vector3<f64>) {
        let (mut f, _) = self.rotor_wrench(&self.rotor_speeds(x, cmd), self.t);
        let c = self.params.linear_drag;
        let v: Vector3<f64> = x.fixed_rows::<3>(V).into();
        if c != 0.0 {
            f -= Self::quaternion(x).inverse() * v * c;
        }
        if self.gust.is_some() {
            f += Self::quaternion(x).inverse() * self.wind_force(&v);
        }
        (x.fixed_rows::<3>(W).into(), f / self.params.mass)
    }

    /// The ideal IMU since the last call.
    pub fn take_imu(&mut self) -> ImuTruth {
        let now = self.imu_of(&self.x, &self.last);
        self.imu.take(now)
    }

    /// Current time, s.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// The vehicle's mixer.
    pub fn mixer(&self) -> &Mixer {
        &self.mixer
    }

    fn quaternion(x: &State) -> UnitQuaternion<f64> {
        UnitQuaternion::from_quaternion(Quaternion::new(x[Q], x[Q + 1], x[Q + 2], x[Q + 3]))
    }

    /// ẋ for body force `force_b`, body torque `torque_b` and rotor commands `w_cmd`
    /// (the wrench is passed separately so tests can drive the body directly).
    pub fn dynamics(
        &self,
        x: &State,
        force_b: &Vector3<f64>,
        torque_b: &Vector3<f64>,
        w_cmd: &[f64; MAX_ROTORS],
    ) -> State {
        let p = &self.params;
        let q = Self::quaternion(x);
        let v: Vector3<f64> = x.fixed_rows::<3>(V).into();
        let w: Vector3<f64> = x.fixed_rows::<3>(W).into();
        let inertia = Vector3::from(p.inertia);
        let mut acc = q * force_b / p.mass - Vector3::z() * p.g;
        if p.linear_drag != 0.0 {
            acc -= v * (p.linear_drag / p.mass);
        }
        if self.gust.is_some() {
            acc += self.wind_force(&v) / p.mass;
        }
        let iw = inertia.component_mul(&w);
        let w_dot = (torque_b - w.cross(&iw)).component_div(&inertia);
        let qd = Quaternion::new(x[Q], x[Q + 1], x[Q + 2], x[Q + 3])
            * Quaternion::new(0.0, w.x, w.y, w.z)
            * 0.5;
        let mut dx = State::zeros();
        dx.fixed_rows_mut::<3>(P).copy_from(&v);
        dx.fixed_rows_mut::<3>(V).copy_from(&acc);
        dx[Q] = qd.w;
        dx[Q + 1] = qd.i;
        dx[Q + 2] = qd.j;
        dx[Q + 3] = qd.k;
        dx.fixed_rows_mut::<3>(W).copy_from(&w_dot);
        let r = &p.rotors;
        for i in 0..self.mixer.count() {
            let target = if w_cmd[i] <= r.speed_max_rad_s {
                w_cmd[i].max(r.speed_min_rad_s)
            } else {
                r.speed_max_rad_s
            };
            dx[ROT + i] = if r.time_constant_s > 0.0 {
                (target - x[ROT + i]) / r.time_constant_s
            } else {
                0.0
            };
        }
        dx
    }

    fn rotor_speeds(&self, x: &State, cmd: &ActuatorCommand) -> [f64; MAX_ROTORS] {
        let r = &self.params.rotors;
        let mut w = [0.0; MAX_ROTORS];
        for (i, wi) in w.iter_mut().enumerate().take(self.mixer.count()) {
            *wi = if r.time_constant_s > 0.0 {
                x[ROT + i]
            } else {
                // ideal motors follow the (saturated) command instantly
                let c = cmd.rotor_speeds[i];
                if c <= r.speed_max_rad_s {
                    c.max(r.speed_min_rad_s)
                } else {
                    r.speed_max_rad_s
                }
            };
        }
        w
    }

    fn derivative(&self, x: &State, cmd: &ActuatorCommand, t: f64) -> State {
        let (f, t) = self.rotor_wrench(&self.rotor_speeds(x, cmd), t);
        self.dynamics(x, &f, &t, &cmd.rotor_speeds)
    }

    fn sample_of(&self, x: &State, t: f64, cycle: u64) -> PlantSample {
        let q = Self::quaternion(x);
        let r = q.to_rotation_matrix().into_inner();
        let xi = euler_of(&r, &self.euler);
        let omega: Vector3<f64> = x.fixed_rows::<3>(W).into();
        let xi_dot = euler_rate_matrix(&xi)
            .lu()
            .solve(&omega)
            .unwrap_or_else(Vector3::zeros);
        let mut rotor_speeds = [0.0; MAX_ROTORS];
        for (i, w) in rotor_speeds.iter_mut().enumerate().take(self.mixer.count()) {
            *w = x[ROT + i];
        }
        PlantSample {
            header: Header {
                cycle,
                t,
                stage: StageId::Plant.wire(),
                ..Default::default()
            },
            position: [x[P], x[P + 1], x[P + 2]],
            velocity: [x[V], x[V + 1], x[V + 2]],
            euler: xi.into(),
            euler_rates: xi_dot.into(),
            quaternion: vehicle::kinematics::quaternion_array(&q),
            body_rates: omega.into(),
            rotor_speeds,
        }
    }

    /// The current state as a sample for `cycle`.
    pub fn sample(&self, cycle: u64) -> PlantSample {
        self.sample_of(&self.x, self.t, cycle)
    }

    /// One RK4 step of size `h`, then renormalise the quaternion.
    pub fn advance(
        &mut self,
        h: f64,
        cycle: u64,
        control: &mut dyn FnMut(&PlantSample) -> ActuatorCommand,
    ) {
        let mut last = self.last;
        let mut x = rk4(self.t, &self.x, h, |t, x| {
            last = control(&self.sample_of(x, t, cycle));
            self.derivative(x, &last, t)
        });
        if self.params.rotors.time_constant_s <= 0.0 {
            let w = self.rotor_speeds(&x, &last);
            for i in 0..self.mixer.count() {
                x[ROT + i] = w[i];
            }
        }
        self.finish_step(x, h);
        self.last = last;
        let (gyro, accel) = self.imu_of(&self.x, &last);
        self.imu.add(h, gyro, accel);
        if let Some(g) = &mut self.gust {
            g.advance(h);
        }
    }

    /// Accepts the state after a step of size `h`: renormalises the quaternion and updates
    /// the Euler angles used for unwrapping.
    fn finish_step(&mut self, mut x: State, h: f64) {
        let n = x.fixed_rows::<4>(Q).norm();
        x.fixed_rows_mut::<4>(Q).unscale_mut(n);
        self.x = x;
        self.t += h;
        let r = Self::quaternion(&self.x).to_rotation_matrix().into_inner();
        self.euler = euler_of(&r, &self.euler);
    }

    /// Ground contact at height `ground_z` (world z up) for a vehicle that takes off from it
    /// and lands on it (an autopilot's simulator; the controllers' flights start in the air
    /// and never meet it). At or below the ground and not climbing, the vehicle rests: no
    /// sinking, no sliding (friction), level at its heading, not turning. Returns whether it
    /// rests; its IMU then reads the ground's reaction, which the caller gives (the mean of
    /// the steps taken is of free fall).
    pub fn rest_on_ground(&mut self, ground_z: f64) -> bool {
        if self.x[P + 2] > ground_z || self.x[V + 2] > 0.0 {
            return false;
        }
        let psi = self.euler[0];
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, psi);
        self.x[P + 2] = ground_z;
        self.x.fixed_rows_mut::<3>(V).fill(0.0);
        self.x.fixed_rows_mut::<3>(W).fill(0.0);
        (self.x[Q], self.x[Q + 1], self.x[Q + 2], self.x[Q + 3]) = (q.w, q.i, q.j, q.k);
        self.euler = Vector3::new(psi, 0.0, 0.0);
        true
    }

    /// Advances with a given body wrench, bypassing the rotors (for model cross-checks).
    pub fn advance_with_wrench(&mut self, h: f64, force_b: &Vector3<f64>, torque_b: &Vector3<f64>) {
        let idle = [0.0; MAX_ROTORS];
        let x = rk4(self.t, &self.x, h, |_, x| {
            self.dynamics(x, force_b, torque_b, &idle)
        });
        self.finish_step(x, h);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vehicle::kinematics::rotation;
    use vehicle::params::RotorLayout;
    use vehicle::reduced::lagrangian_euler_accel;

    #[test]
    fn initial_quaternion_matches_r_of_8() {
        let init = InitialState {
            euler: [0.4, -0.3, 0.2],
            ..Default::default()
        };
        let p = RigidBodyPlant::new(VehicleParams::m100(RotorLayout::QuadX), &init);
        let r = RigidBodyPlant::quaternion(&p.x)
            .to_rotation_matrix()
            .into_inner();
        assert!((r - rotation(&Vector3::from(init.euler))).norm() < 1e-14);
        let s = p.sample(0);
        assert!((Vector3::from(s.euler) - Vector3::from(init.euler)).norm() < 1e-14);
    }

    #[test]
    fn rigid_body_and_lagrangian_model_10_agree_for_equal_torques() {
        // Drive both with the same body torque τ_b(t); the Lagrangian model gets τ = W_nᵀ τ_b.
        let params = VehicleParams::m100(RotorLayout::QuadX);
        let init = InitialState {
            euler: [0.2, 0.1, -0.3],
            euler_rates: [0.5, -0.4, 0.8],
            ..Default::default()
        };
        let mut rb = RigidBodyPlant::new(params, &init);
        let torque = |t: f64| {
            Vector3::new(
                0.02 * (3.0 * t).sin(),
                -0.015 * (2.0 * t).cos(),
                0.01 * t.sin(),
            )
        };
        let mut y =
            SVector::<f64, 6>::from_iterator(init.euler.into_iter().chain(init.euler_rates));
        let h = 1e-4;
        for k in 0..20_000 {
            let t = k as f64 * h;
            rb.advance_with_wrench(h, &Vector3::zeros(), &torque(t + 0.5 * h));
            y = rk4(t, &y, h, |_, y| {
                let xi = Vector3::new(y[0], y[1], y[2]);
                let xd = Vector3::new(y[3], y[4], y[5]);
                let tau = euler_rate_matrix(&xi).transpose() * torque(t + 0.5 * h);
                let acc = lagrangian_euler_accel(&params.inertia, &xi, &xd, &tau).unwrap();
                SVector::<f64, 6>::new(xd[0], xd[1], xd[2], acc[0], acc[1], acc[2])
            });
        }
        let s = rb.sample(0);
        let xi_l = Vector3::new(y[0], y[1], y[2]);
        let xd_l = Vector3::new(y[3], y[4], y[5]);
        assert!(
            (Vector3::from(s.euler) - xi_l).norm() < 1e-9,
            "{:?} vs {xi_l}",
            s.euler
        );
        assert!((Vector3::from(s.euler_rates) - xd_l).norm() < 1e-8);
    }

    /// The rotor speeds that hold `params`' weight with no torque.
    fn hover_command(p: &RigidBodyPlant, params: &VehicleParams) -> ActuatorCommand {
        let hover = p
            .mixer()
            .allocate(&Vector3::new(0.0, 0.0, params.weight()), &Vector3::zeros());
        ActuatorCommand {
            rotor_speeds: hover.speeds,
            ..Default::default()
        }
    }

    /// A level M100 at rest at 2 m under `d`, its rotors at hover speed; the body rate and
    /// velocity after `steps` steps of 1e-5 s.
    fn hovering_under(d: Disturbance, steps: usize) -> (RigidBodyPlant, f64) {
        let params = VehicleParams::m100(RotorLayout::QuadX);
        let init = InitialState {
            position: [0.0, 0.0, 2.0],
            ..Default::default()
        };
        let mut p = RigidBodyPlant::new(params, &init).with_disturbance(d);
        let cmd = hover_command(&p, &params);
        let h = 1e-5;
        for _ in 0..steps {
            p.advance(h, 0, &mut |_| cmd);
        }
        (p, h * steps as f64)
    }

    #[test]
    fn a_centre_of_mass_offset_turns_the_hover_thrust_into_a_torque() {
        // about the CoM the thrust F = m g e₃ has the moment −c × F: ω̇ = 𝓘⁻¹ (−c × F) at rest
        let c = Vector3::new(0.02, -0.03, 0.01);
        let (p, t) = hovering_under(
            Disturbance {
                com_offset_m: c.into(),
                ..Default::default()
            },
            100,
        );
        let params = VehicleParams::m100(RotorLayout::QuadX);
        let f = Vector3::new(0.0, 0.0, params.weight());
        let want = (-c.cross(&f)).component_div(&Vector3::from(params.inertia)) * t;
        let got = Vector3::from(p.sample(0).body_rates);
        assert!((got - want).norm() < 1e-3 * want.norm(), "{got} vs {want}");
    }

    #[test]
    fn wind_pushes_with_its_drag_and_a_lost_rotor_drops_its_share() {
        let wind = Wind {
            mean_m_s: [4.0, -2.0, 0.0],
            gust_sigma_m_s: 0.0,
            gust_time_s: 1.0,
            drag_n_s_m: 0.5,
            seed: 1,
        };
        let (p, t) = hovering_under(
            Disturbance {
                wind: Some(wind),
                ..Default::default()
            },
            100,
        );
        let m = VehicleParams::m100(RotorLayout::QuadX).mass;
        let v = Vector3::from(p.sample(0).velocity);
        let want = Vector3::new(4.0, -2.0, 0.0) * (0.5 / m * t);
        assert!((v - want).norm() < 1e-3 * want.norm(), "{v} vs {want}");
        // rotor 0 at half thrust: the total drops by 1/8 of the weight on four rotors
        let (p, t) = hovering_under(
            Disturbance {
                rotor_loss: Some(RotorLoss {
                    rotor: 0,
                    thrust_fraction: 0.5,
                    at_s: 0.0,
                }),
                ..Default::default()
            },
            100,
        );
        let vz = p.sample(0).velocity[2];
        let want = -9.81 / 8.0 * t;
        assert!((vz - want).abs() < 1e-3 * want.abs(), "{vz} vs {want}");
    }

    #[test]
    fn gusts_have_their_variance_and_correlation_time() {
        let wind = Wind {
            mean_m_s: [0.0; 3],
            gust_sigma_m_s: 1.5,
            gust_time_s: 0.5,
            drag_n_s_m: 0.3,
            seed: 7,
        };
        let mut g = Gust::new(wind);
        let h = 0.01;
        let lag = (wind.gust_time_s / h) as usize;
        let n = 400_000;
        let mut x = Vec::with_capacity(n);
        for _ in 0..n {
            x.push(g.value[0]);
            g.advance(h);
        }
        let var = x.iter().map(|v| v * v).sum::<f64>() / n as f64;
        let cov = (0..n - lag).map(|k| x[k] * x[k + lag]).sum::<f64>() / (n - lag) as f64;
        // ~8000 correlation times: a few per cent of sampling error
        assert!((var.sqrt() / 1.5 - 1.0).abs() < 0.05, "σ {}", var.sqrt());
        assert!(
            (cov / var - (-1f64).exp()).abs() < 0.05,
            "ρ(T) {}",
            cov / var
        );
    }

    #[test]
    fn hovers_in_place_with_hover_speeds_and_motor_lag_converges() {
        let params = VehicleParams::m100(RotorLayout::QuadPlus);
        let mut p = RigidBodyPlant::new(
            params,
            &InitialState {
                position: [0.0, 0.0, 2.0],
                ..Default::default()
            },
        );
        let cmd = hover_command(&p, &params);
        for _ in 0..10_000 {
            p.advance(1e-4, 0, &mut |_| cmd);
        }
        let s = p.sample(0);
        assert!((Vector3::from(s.position) - Vector3::new(0.0, 0.0, 2.0)).norm() < 1e-9);
        // step the command: rotor speed follows 1 − e^{−t/T}
        let mut step = cmd;
        step.rotor_speeds[0] += 50.0;
        let w0 = p.sample(0).rotor_speeds[0];
        let tm = params.rotors.time_constant_s;
        for _ in 0..350 {
            p.advance(1e-4, 0, &mut |_| step);
        }
        let expect = w0 + 50.0 * (1.0 - (-0.035f64 / tm).exp());
        assert!((p.sample(0).rotor_speeds[0] - expect).abs() < 1e-6);
    }
}
