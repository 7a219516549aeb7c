//! Rigid-body plant: Newton–Euler with body torques, attitude as a unit quaternion (no Euler
//! singularity in the dynamics), rotor forces f = k w² and moments (7)–(9) through the mixer's
//! geometry, rotor speed limits and first-order motor lag.
//!
//! ṗ = v, v̇ = R(q) F_b / m − g e₃, q̇ = ½ q ⊗ (0, ω), 𝓘 ω̇ = τ_b − ω × 𝓘 ω,
//! ẇ_i = (sat(w_cmd,i) − w_i) / T_m. Neglected: rotor gyroscopic torques, drag, ground.
//! Euler angles are published unwrapped (continuous in time) for the controllers.

use crate::{ImuMean, ImuTruth, InitialState, rk4};
use nalgebra::{Quaternion, SVector, UnitQuaternion, Vector3};
use protocol::{ActuatorCommand, Header, MAX_ROTORS, PlantSample, StageId};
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
        }
    }

    /// Body rate ω and specific force of state `x` under `cmd`: what an accelerometer reads,
    /// the rotors' force and the drag (when configured) over the mass, in the body frame.
    fn imu_of(&self, x: &State, cmd: &ActuatorCommand) -> (Vector3<f64>, Vector3<f64>) {
        let (mut f, _) = self.mixer.wrench(&self.rotor_speeds(x, cmd));
        let c = self.params.linear_drag;
        if c != 0.0 {
            let v: Vector3<f64> = x.fixed_rows::<3>(V).into();
            f -= Self::quaternion(x).inverse() * v * c;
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

    fn derivative(&self, x: &State, cmd: &ActuatorCommand) -> State {
        let (f, t) = self.mixer.wrench(&self.rotor_speeds(x, cmd));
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
            self.derivative(x, &last)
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
        let hover = p
            .mixer()
            .allocate(&Vector3::new(0.0, 0.0, params.weight()), &Vector3::zeros());
        let cmd = ActuatorCommand {
            rotor_speeds: hover.speeds,
            ..Default::default()
        };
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
