//! Attitude inner loop: computed torque (21) (written out per axis as (37) and (45)) and the
//! input change (11).
//!
//! τ̃ = ξ̈_d + K_pξ e_ξ + K_vξ ė_ξ with e_ξ = ξ_d − ξ (21), so that ξ̈ = τ̃ gives
//! ë_ξ = −K_pξ e_ξ − K_vξ ė_ξ. The plant's generalised moments follow from (11):
//! τ = C(ξ, ξ̇) ξ̇ + J(ξ) τ̃, the body torque from τ = W_nᵀ τ_b, and the rotor speeds from the
//! vehicle's mixer (7)–(9).

use nalgebra::Vector3;
use protocol::{
    ActuatorCommand, AttitudeSetpoint, Header, MAX_ROTORS, StageId, StateEstimate, flags,
};
use vehicle::PdGains;
use vehicle::kinematics::{coriolis_matrix, euler_rate_matrix, inertia_matrix};
use vehicle::mixer::Mixer;

/// Below this |cos θ| the Euler-rate matrix W_n is singular (gimbal lock).
pub const MIN_COS_PITCH: f64 = 1e-6;

/// The inner-loop stage.
#[derive(Clone, Debug)]
pub struct InnerLoop {
    gains: PdGains,
    inertia: [f64; 3],
    mixer: Option<Mixer>,
    sequence: u64,
}

impl InnerLoop {
    /// Computed torque with gains K_pξ, K_vξ for principal inertia `inertia`; rotor speeds
    /// are computed only when a mixer is given.
    pub fn new(gains: PdGains, inertia: [f64; 3], mixer: Option<Mixer>) -> Self {
        Self {
            gains,
            inertia,
            mixer,
            sequence: 0,
        }
    }

    /// τ̃ of (21).
    pub fn tau_tilde(
        &self,
        xi: &Vector3<f64>,
        xi_dot: &Vector3<f64>,
        sp: &AttitudeSetpoint,
    ) -> Vector3<f64> {
        let e = Vector3::from(sp.xi_d) - xi;
        let e_dot = Vector3::from(sp.xi_d_dot) - xi_dot;
        Vector3::from(sp.xi_d_ddot) + self.gains.kp * e + self.gains.kv * e_dot
    }

    /// The command for `state` and `sp`, without advancing the stage.
    pub fn evaluate(&self, state: &StateEstimate, sp: &AttitudeSetpoint) -> ActuatorCommand {
        let xi = Vector3::from(state.euler);
        let xi_dot = Vector3::from(state.euler_rates);
        let mut fl = sp.header.flags;
        let mut tau_tilde = self.tau_tilde(&xi, &xi_dot, sp);
        let mut force = Vector3::from(sp.force_body);
        if !(tau_tilde.iter().chain(force.iter()).all(|x| x.is_finite())) {
            // no usable input: no angular acceleration, thrust to hold weight kept if finite
            tau_tilde = Vector3::zeros();
            if !force.iter().all(|x| x.is_finite()) {
                force = Vector3::zeros();
            }
            fl |= flags::INVALID_INPUT;
        }
        let finite_state = xi.iter().chain(xi_dot.iter()).all(|x| x.is_finite());
        let (tau, torque_body) = if finite_state {
            // (11)
            let tau = coriolis_matrix(&self.inertia, &xi, &xi_dot) * xi_dot
                + inertia_matrix(&self.inertia, &xi) * tau_tilde;
            if xi[1].cos().abs() > MIN_COS_PITCH {
                let tb = euler_rate_matrix(&xi)
                    .transpose()
                    .lu()
                    .solve(&tau)
                    .unwrap_or_else(Vector3::zeros);
                (tau, tb)
            } else {
                fl |= flags::SINGULAR;
                (tau, Vector3::zeros())
            }
        } else {
            fl |= flags::INVALID_INPUT;
            (Vector3::zeros(), Vector3::zeros())
        };
        let mut rotor_speeds = [0.0; MAX_ROTORS];
        if let Some(m) = &self.mixer {
            let a = m.allocate(&force, &torque_body);
            rotor_speeds = a.speeds;
            if a.saturated {
                fl |= flags::ROTOR_SATURATED;
            }
        }
        ActuatorCommand {
            header: Header {
                sequence: self.sequence,
                cycle: sp.header.cycle,
                t: sp.header.t,
                publish_time_ns: 0,
                source_time_ns: sp.header.source_time_ns,
                stage: StageId::InnerLoop.wire(),
                flags: fl,
                ..Default::default()
            },
            tau_tilde: tau_tilde.into(),
            tau: tau.into(),
            torque_body: torque_body.into(),
            force_body: force.into(),
            rotor_speeds,
        }
    }

    /// One cycle: evaluate and advance the sequence number.
    pub fn step(&mut self, state: &StateEstimate, sp: &AttitudeSetpoint) -> ActuatorCommand {
        let out = self.evaluate(state, sp);
        self.sequence += 1;
        out
    }

    /// Numbers `c`, a command made by another law (the level hold when setpoints stop), as
    /// this stage's next output.
    pub fn number(&mut self, mut c: ActuatorCommand) -> ActuatorCommand {
        c.header.sequence = self.sequence;
        c.header.stage = StageId::InnerLoop.wire();
        self.sequence += 1;
        c
    }
}

impl protocol::Stage for InnerLoop {
    type Input = protocol::StateAndSetpoint;
    type Output = ActuatorCommand;
    fn step(&mut self, input: &protocol::StateAndSetpoint) -> ActuatorCommand {
        InnerLoop::step(self, &input.state, &input.setpoint)
    }
    fn evaluate(&self, input: &protocol::StateAndSetpoint) -> ActuatorCommand {
        InnerLoop::evaluate(self, &input.state, &input.setpoint)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vehicle::params::{M100_INERTIA, RotorLayout, VehicleParams};
    use vehicle::reduced::lagrangian_euler_accel;

    fn state(xi: [f64; 3], xi_dot: [f64; 3]) -> StateEstimate {
        StateEstimate {
            euler: xi,
            euler_rates: xi_dot,
            ..Default::default()
        }
    }

    #[test]
    fn input_change_11_makes_lagrangian_plant_follow_tau_tilde() {
        // (10) driven by τ of (11) must give ξ̈ = τ̃ exactly, for non-diagonal gains too.
        let gains = PdGains {
            kp: nalgebra::Matrix3::new(80.0, 5.0, 0.0, -3.0, 70.0, 2.0, 0.0, 1.0, 90.0),
            kv: nalgebra::Matrix3::new(40.0, 0.0, 1.0, 0.0, 35.0, 0.0, -1.0, 0.0, 45.0),
        };
        let il = InnerLoop::new(gains, M100_INERTIA, None);
        let sp = AttitudeSetpoint {
            xi_d: [0.3, -0.4, 0.2],
            xi_d_dot: [1.0, -0.5, 0.7],
            xi_d_ddot: [-2.0, 3.0, 1.0],
            ..Default::default()
        };
        for (xi, xd) in [
            ([0.1, 0.2, -0.3], [0.5, -1.0, 2.0]),
            ([2.0, -1.1, 1.3], [-3.0, 2.0, 0.1]),
        ] {
            let cmd = il.evaluate(&state(xi, xd), &sp);
            let acc =
                lagrangian_euler_accel(&M100_INERTIA, &xi.into(), &xd.into(), &cmd.tau.into())
                    .unwrap();
            assert!(
                (acc - Vector3::from(cmd.tau_tilde)).norm() < 1e-10,
                "{acc} vs {:?}",
                cmd.tau_tilde
            );
            // and τ̃ is (21)
            let expect = Vector3::from(sp.xi_d_ddot)
                + gains.kp * (Vector3::from(sp.xi_d) - Vector3::from(xi))
                + gains.kv * (Vector3::from(sp.xi_d_dot) - Vector3::from(xd));
            assert!((expect - Vector3::from(cmd.tau_tilde)).norm() < 1e-12);
            // τ = W_nᵀ τ_b
            let wn = euler_rate_matrix(&xi.into());
            assert!(
                (wn.transpose() * Vector3::from(cmd.torque_body) - Vector3::from(cmd.tau)).norm()
                    < 1e-12
            );
        }
    }

    #[test]
    fn mixer_realises_thrust_and_body_torque() {
        let p = VehicleParams::m100(RotorLayout::QuadX);
        let mixer = Mixer::new(&p);
        let il = InnerLoop::new(
            PdGains::diagonal([80.0; 3], [40.0; 3]),
            p.inertia,
            Some(mixer.clone()),
        );
        let sp = AttitudeSetpoint {
            xi_d: [0.0, 0.05, -0.03],
            force_body: [0.0, 0.0, 24.0],
            ..Default::default()
        };
        let cmd = il.evaluate(&state([0.0; 3], [0.0; 3]), &sp);
        assert!(!cmd.header.has(flags::ROTOR_SATURATED));
        let (f, t) = mixer.wrench(&cmd.rotor_speeds);
        assert!((f - Vector3::new(0.0, 0.0, 24.0)).norm() < 1e-9);
        assert!((t - Vector3::from(cmd.torque_body)).norm() < 1e-9);
    }

    #[test]
    fn invalid_and_singular_inputs_are_flagged_and_finite() {
        let il = InnerLoop::new(
            PdGains::diagonal([80.0; 3], [40.0; 3]),
            M100_INERTIA,
            Some(Mixer::new(&VehicleParams::m100(RotorLayout::QuadX))),
        );
        let sp = AttitudeSetpoint {
            xi_d: [f64::NAN, 0.0, 0.0],
            force_body: [0.0, 0.0, 20.0],
            ..Default::default()
        };
        let cmd = il.evaluate(&state([0.0; 3], [0.0; 3]), &sp);
        assert!(cmd.header.has(flags::INVALID_INPUT));
        let gimbal = il.evaluate(
            &state([0.0, std::f64::consts::FRAC_PI_2, 0.0], [0.0; 3]),
            &AttitudeSetpoint::default(),
        );
        assert!(gimbal.header.has(flags::SINGULAR));
        for c in [cmd, gimbal] {
            let all = c
                .tau_tilde
                .iter()
                .chain(&c.tau)
                .chain(&c.torque_body)
                .chain(&c.force_body)
                .chain(&c.rotor_speeds);
            assert!(all.copied().all(f64::is_finite));
        }
    }
}
