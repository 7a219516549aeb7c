//! The paper's reduced plants: (12) for the quadrotor, (39) for the octorotor, both with
//! ξ̈ = τ̃ (the input change (11) applied) and no actuator limits.

use crate::{ImuMean, ImuTruth, InitialState, rk4};
use nalgebra::{SVector, Vector3};
use protocol::{ActuatorCommand, Header, PlantSample, StageId};
use vehicle::reduced::{octorotor_accel, quadrotor_accel};

/// Which reduced model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReducedKind {
    /// (12): thrust u along body z (the command's `force_body.z`).
    Quadrotor,
    /// (39): body force U = (u_x, u_y, u_z).
    Octorotor,
}

/// State x = [η, η̇, ξ, ξ̇].
type State = SVector<f64, 12>;

/// A reduced plant.
#[derive(Clone, Debug)]
pub struct ReducedPlant {
    kind: ReducedKind,
    mass: f64,
    g: f64,
    /// Linear drag c, N·s/m (world-frame force −c η̇).
    drag: f64,
    t: f64,
    x: State,
    /// Body force of the last step's command (the IMU's specific force).
    last_force: Vector3<f64>,
    imu: ImuMean,
}

impl ReducedPlant {
    /// A plant of `kind` with mass m and gravity g, at `init`.
    pub fn new(kind: ReducedKind, mass: f64, g: f64, init: &InitialState) -> Self {
        let mut x = State::zeros();
        for i in 0..3 {
            x[i] = init.position[i];
            x[3 + i] = init.velocity[i];
            x[6 + i] = init.euler[i];
            x[9 + i] = init.euler_rates[i];
        }
        Self {
            kind,
            mass,
            g,
            drag: 0.0,
            t: 0.0,
            x,
            last_force: Vector3::zeros(),
            imu: ImuMean::default(),
        }
    }

    /// The same plant with a linear drag c (N·s/m): a world-frame force −c η̇.
    pub fn with_drag(mut self, c: f64) -> Self {
        self.drag = c;
        self
    }

    /// The body force U of command `u` ((0, 0, u) on the quadrotor).
    fn force(&self, u: &ActuatorCommand) -> Vector3<f64> {
        match self.kind {
            ReducedKind::Quadrotor => Vector3::new(0.0, 0.0, u.force_body[2]),
            ReducedKind::Octorotor => Vector3::from(u.force_body),
        }
    }

    /// Body rate ω = W_n ξ̇ of state `x` and specific force U/m of body force `force`.
    fn imu_of(&self, x: &State, force: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let xi = Vector3::new(x[6], x[7], x[8]);
        let omega = vehicle::kinematics::euler_rate_matrix(&xi) * Vector3::new(x[9], x[10], x[11]);
        (omega, force / self.mass)
    }

    /// The ideal IMU since the last call.
    pub fn take_imu(&mut self) -> ImuTruth {
        let now = self.imu_of(&self.x, &self.last_force);
        self.imu.take(now)
    }

    /// Current time, s.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// ẋ for command `u`.
    pub fn derivative(&self, x: &State, u: &ActuatorCommand) -> State {
        let xi = [x[6], x[7], x[8]];
        let acc = match self.kind {
            ReducedKind::Quadrotor => quadrotor_accel(self.mass, self.g, xi, u.force_body[2]),
            ReducedKind::Octorotor => octorotor_accel(self.mass, self.g, xi, u.force_body),
        };
        let mut dx = State::zeros();
        for i in 0..3 {
            dx[i] = x[3 + i];
            dx[3 + i] = if self.drag == 0.0 {
                acc[i]
            } else {
                acc[i] - self.drag / self.mass * x[3 + i]
            };
            dx[6 + i] = x[9 + i];
            dx[9 + i] = u.tau_tilde[i]; // ξ̈ = τ̃
        }
        dx
    }

    fn sample_of(&self, x: &State, t: f64, cycle: u64) -> PlantSample {
        let v3 = |i: usize| [x[i], x[i + 1], x[i + 2]];
        let xi = Vector3::new(x[6], x[7], x[8]);
        let q = nalgebra::UnitQuaternion::from_euler_angles(xi[2], xi[1], xi[0]);
        let omega = vehicle::kinematics::euler_rate_matrix(&xi) * Vector3::new(x[9], x[10], x[11]);
        PlantSample {
            header: Header {
                cycle,
                t,
                stage: StageId::Plant.wire(),
                ..Default::default()
            },
            position: v3(0),
            velocity: v3(3),
            euler: v3(6),
            euler_rates: v3(9),
            quaternion: vehicle::kinematics::quaternion_array(&q),
            body_rates: omega.into(),
            rotor_speeds: [0.0; protocol::MAX_ROTORS],
        }
    }

    /// The current state as a sample for `cycle`.
    pub fn sample(&self, cycle: u64) -> PlantSample {
        self.sample_of(&self.x, self.t, cycle)
    }

    /// One RK4 step of size `h`.
    pub fn advance(
        &mut self,
        h: f64,
        cycle: u64,
        control: &mut dyn FnMut(&PlantSample) -> ActuatorCommand,
    ) {
        let mut force = self.last_force;
        let x = rk4(self.t, &self.x, h, |t, x| {
            let u = control(&self.sample_of(x, t, cycle));
            force = self.force(&u);
            self.derivative(x, &u)
        });
        self.x = x;
        self.t += h;
        self.last_force = force;
        let (gyro, accel) = self.imu_of(&self.x, &force);
        self.imu.add(h, gyro, accel);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vehicle::kinematics::rotation;

    #[test]
    fn the_ideal_imu_reads_the_specific_force_and_body_rate() {
        // constant tilt (ξ̇ = 0, τ̃ = 0) and thrust u: over a period the velocity changes by
        // exactly (R (0, 0, u/m) − g e₃) Δt, so the IMU's mean must be (0, 0, u/m) and ω = 0
        let (m, g, u) = (2.0, 9.81, 25.0);
        let xi = [0.3, -0.2, 0.1];
        let mut p = ReducedPlant::new(
            ReducedKind::Quadrotor,
            m,
            g,
            &InitialState {
                euler: xi,
                ..Default::default()
            },
        );
        let cmd = ActuatorCommand {
            force_body: [0.0, 0.0, u],
            ..Default::default()
        };
        let v0 = Vector3::from(p.sample(0).velocity);
        for _ in 0..10 {
            p.advance(1e-4, 0, &mut |_| cmd);
        }
        let imu = p.take_imu();
        let dv = (Vector3::from(p.sample(0).velocity) - v0) / 1e-3;
        let r = rotation(&Vector3::from(xi));
        assert!((imu.dt - 1e-3).abs() < 1e-15);
        assert!((r * imu.accel - Vector3::z() * g - dv).norm() < 1e-10);
        assert!((imu.accel - Vector3::new(0.0, 0.0, u / m)).norm() < 1e-12);
        assert!(imu.gyro.norm() < 1e-15);
        // the mean restarts: nothing integrated since, so the next read is instantaneous
        assert_eq!(p.take_imu().dt, 0.0);
    }
}
