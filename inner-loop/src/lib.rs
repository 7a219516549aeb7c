//! Attitude inner loop: computed torque (21) (written out per axis as (37) and (45)) and the
//! input change (11).
//!
//! τ̃ = ξ̈_d + K_pξ e_ξ + K_vξ ė_ξ with e_ξ = ξ_d − ξ (21), so that ξ̈ = τ̃ gives
//! ë_ξ = −K_pξ e_ξ − K_vξ ė_ξ. The plant's generalised moments follow from (11):
//! τ = C(ξ, ξ̇) ξ̇ + J(ξ) τ̃, the body torque from τ = W_nᵀ τ_b, and the rotor speeds from the
//! vehicle's mixer (7)–(9).
//!
//! With [`AttitudeLaw::So3`] the stage runs the geometric attitude controller of Lee, Leok
//! and McClamroch (2010) instead: e_R = ½ (R_dᵀ R − Rᵀ R_d)^∨, e_Ω = Ω − Rᵀ R_d Ω_d and
//! τ_b = 𝓘 (−K_R e_R − K_Ω e_Ω) + Ω × 𝓘 Ω − 𝓘 (Ω̂ Rᵀ R_d Ω_d − Rᵀ R_d Ω̇_d), so that
//! ė_Ω = −K_R e_R − K_Ω e_Ω; K_R, K_Ω are K_pξ, K_vξ reordered from (ψ, θ, φ) to the body axes
//! (x, y, z) = (roll, pitch, yaw), which gives both laws the same linearisation at hover.
//!
//! With [`AttitudeLaw::MotorLevel`] ([`motor`]) the computed torque is carried one level down
//! through first-order rotors ω̇ = (ω_c − ω)/τ̂: the rotor speeds are commanded from the
//! desired torque *and its rate*, so that e⃛_ξ = −(K_vξ + λ) ë_ξ − (K_pξ + λ K_vξ) ė_ξ
//! − λ K_pξ e_ξ on the model: the poles of (21) and a third at −λ, where (21) itself assumes
//! torque arrives at once (and is Routh-unstable behind a motor slower than K_vξ / K_pξ).
//!
//! With [`AttitudeLaw::Indi`] ([`indi`]) it runs incremental nonlinear dynamic inversion: the
//! torque the rotors give now, incremented by 𝓘 (ν − Ω̇₀) with Ω̇₀ from the filtered gyro and
//! ν the angular acceleration (21) asks for. A [`guard`] can watch any law and switch, once, to
//! a conservative fallback when the attitude error or the rotors' saturation runs away.
//!
//! A config names its law from [`LAWS`] (`controller.inner`).

use nalgebra::Matrix3;
use nalgebra::Vector3;
use protocol::{
    ActuatorCommand, AttitudeSetpoint, Header, MAX_ROTORS, StageId, StateEstimate, flags,
};
use vehicle::kinematics::{
    coriolis_matrix, euler_rate_matrix, euler_rate_matrix_partials, inertia_matrix, rotation,
};
use vehicle::mixer::Mixer;
use vehicle::reduced::lagrangian_euler_accel;
use vehicle::{AttitudeLaw, PdGains};

/// Below this |cos θ| the Euler-rate matrix W_n is singular (gimbal lock).
pub const MIN_COS_PITCH: f64 = 1e-6;
/// A state's quaternion is used as the attitude when | ‖q‖² − 1 | is below this.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-6;

pub mod guard;
pub mod indi;
pub mod motor;

pub use guard::{Guard, GuardParams, GuardTrip};
pub use indi::{Indi, IndiParams};
pub use motor::{AttitudeObserver, MotorModel};

/// An attitude law a config can name (`controller.inner`).
#[derive(Clone, Copy, Debug)]
pub struct InnerLawEntry {
    /// `controller.inner` in a config.
    pub name: &'static str,
    /// One line for error messages and docs.
    pub summary: &'static str,
    /// The law.
    pub law: AttitudeLaw,
    /// Whether it commands rotor speeds through a motor model (the rigid-body plant only).
    pub needs_rotors: bool,
}

/// Every attitude law, by the name a config gives.
pub const LAWS: &[InnerLawEntry] = &[
    InnerLawEntry {
        name: "computed_torque",
        summary: "the paper's computed torque (21) with the input change (11): torque assumed instant",
        law: AttitudeLaw::ComputedTorque,
        needs_rotors: false,
    },
    InnerLawEntry {
        name: "so3",
        summary: "Lee, Leok and McClamroch's geometric attitude law on SO(3)",
        law: AttitudeLaw::So3,
        needs_rotors: false,
    },
    InnerLawEntry {
        name: "motor",
        summary: "(21) carried through first-order rotors: rotor speeds from the torque and its rate",
        law: AttitudeLaw::MotorLevel,
        needs_rotors: true,
    },
    InnerLawEntry {
        name: "indi",
        summary: "incremental nonlinear dynamic inversion: the rotors' torque incremented from the filtered gyro's angular acceleration",
        law: AttitudeLaw::Indi,
        needs_rotors: true,
    },
];

/// The attitude law called `name`.
pub fn law_named(name: &str) -> Option<&'static InnerLawEntry> {
    LAWS.iter().find(|l| l.name == name)
}

/// The entry of attitude law `law` (every [`AttitudeLaw`] has one).
pub fn entry_of(law: AttitudeLaw) -> &'static InnerLawEntry {
    LAWS.iter()
        .find(|l| l.law == law)
        .expect("every AttitudeLaw is in LAWS")
}

/// The inner-loop stage.
#[derive(Clone, Debug)]
pub struct InnerLoop {
    gains: PdGains,
    inertia: [f64; 3],
    mixer: Option<Mixer>,
    law: AttitudeLaw,
    /// The motor model of [`AttitudeLaw::MotorLevel`], and its rotor speeds ω̂ (none before
    /// the first command).
    motor: Option<MotorModel>,
    speeds: Option<[f64; MAX_ROTORS]>,
    observer: Option<AttitudeObserver>,
    indi: Option<Indi>,
    guard: Option<Guard>,
    sequence: u64,
}

/// The permutation between ξ = (ψ, θ, φ) order and body axes (x, y, z) = (φ, θ, ψ) at hover.
fn xi_to_body_order(m: &Matrix3<f64>) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[(2 - i, 2 - j)])
}

/// The angle of R(ξ_d)ᵀ R(ξ), rad: how far the attitude is from its setpoint (NaN when either
/// is not finite).
pub fn attitude_error_angle(xi: &Vector3<f64>, xi_d: &Vector3<f64>) -> f64 {
    let r = rotation(xi_d).transpose() * rotation(xi);
    ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

/// Ẇ_n = Σ_j ∂W_n/∂ξ_j ξ̇_j, the Euler-rate matrix's rate at ξ, ξ̇.
fn euler_rate_derivative(xi: &Vector3<f64>, xi_dot: &Vector3<f64>) -> Matrix3<f64> {
    let dw = euler_rate_matrix_partials(xi);
    dw[0] * xi_dot[0] + dw[1] * xi_dot[1] + dw[2] * xi_dot[2]
}

/// v̂ w = v × w: the skew matrix of `v`.
fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    v.cross_matrix()
}

/// The vector of a skew matrix (hat⁻¹).
fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(m[(2, 1)], m[(0, 2)], m[(1, 0)])
}

/// The SO(3) attitude and rate errors of Lee et al. (2010) for attitude `r`, body rate
/// `omega`, desired attitude `rd` and body rate `omega_d`: (e_R, e_Ω).
pub fn so3_errors(
    r: &Matrix3<f64>,
    omega: &Vector3<f64>,
    rd: &Matrix3<f64>,
    omega_d: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let e_r = vee(&(rd.transpose() * r - r.transpose() * rd)) * 0.5;
    let e_w = omega - r.transpose() * rd * omega_d;
    (e_r, e_w)
}

impl InnerLoop {
    /// Computed torque with gains K_pξ, K_vξ for principal inertia `inertia`; rotor speeds
    /// are computed only when a mixer is given.
    pub fn new(gains: PdGains, inertia: [f64; 3], mixer: Option<Mixer>) -> Self {
        Self {
            gains,
            inertia,
            mixer,
            law: AttitudeLaw::ComputedTorque,
            motor: None,
            speeds: None,
            observer: None,
            indi: None,
            guard: None,
            sequence: 0,
        }
    }

    /// The same stage with motor model `m`, which [`AttitudeLaw::MotorLevel`] inverts (and
    /// runs on its own commands for the rotor speeds it does not measure).
    pub fn with_motor_model(mut self, m: MotorModel) -> Self {
        self.motor = Some(m);
        self
    }

    /// The same stage with an observer of the angular acceleration the motor model does not
    /// explain, of bandwidth `l` rad/s ([`AttitudeObserver`]; the motor law only).
    pub fn with_attitude_observer(mut self, l: f64) -> Self {
        self.observer = Some(AttitudeObserver::new(l));
        self
    }

    /// The same stage with INDI's parameters `p` (the law [`AttitudeLaw::Indi`]).
    pub fn with_indi(mut self, p: IndiParams) -> Self {
        self.indi = Some(Indi::new(p));
        self
    }

    /// The same stage watched by a guard of parameters `p` ([`guard`]): it switches to
    /// `p.fallback` when the attitude error or the rotors' saturation runs away.
    pub fn with_guard(mut self, p: GuardParams) -> Self {
        self.guard = Some(Guard::new(p));
        self
    }

    /// Whether, and why, the guard has switched to its fallback law.
    pub fn guard_trip(&self) -> Option<GuardTrip> {
        self.guard.and_then(|g| g.tripped())
    }

    /// The model's rotor speeds ω̂, rad/s, once a command has been given.
    pub fn model_speeds(&self) -> Option<[f64; MAX_ROTORS]> {
        self.speeds
    }

    /// Advances the motor model over one period under command `w_c` (the zero-order hold the
    /// rotors see): ω̂ ← ω_c + (ω̂ − ω_c) e^(−h/τ̂); the first command sets it.
    fn advance_model(&mut self, w_c: &[f64; MAX_ROTORS]) {
        let (AttitudeLaw::MotorLevel | AttitudeLaw::Indi, Some(m)) = (self.law, self.motor) else {
            return;
        };
        self.speeds = Some(match self.speeds {
            Some(w) => m.advance(&w, w_c),
            None => *w_c,
        });
    }

    /// The same stage running attitude law `law`.
    pub fn with_law(mut self, law: AttitudeLaw) -> Self {
        self.law = law;
        self
    }

    /// The attitude law it runs.
    pub fn law(&self) -> AttitudeLaw {
        self.law
    }

    /// The geometric attitude law's body torque τ_b and the (e_R, e_Ω) it acts on, for
    /// measured attitude `r`, ξ, ξ̇ and setpoint `sp` (R_d = R(ξ_d), Ω_d = W_n(ξ_d) ξ̇_d,
    /// Ω̇_d = W_n(ξ_d) ξ̈_d + Ẇ_n ξ̇_d).
    pub fn so3_torque(
        &self,
        r: &Matrix3<f64>,
        xi: &Vector3<f64>,
        xi_dot: &Vector3<f64>,
        sp: &AttitudeSetpoint,
    ) -> Vector3<f64> {
        let (xi_d, xi_d_dot) = (Vector3::from(sp.xi_d), Vector3::from(sp.xi_d_dot));
        let rd = rotation(&xi_d);
        let wd = euler_rate_matrix(&xi_d);
        let wd_dot = euler_rate_derivative(&xi_d, &xi_d_dot);
        let omega_d = wd * xi_d_dot;
        let omega_d_dot = wd * Vector3::from(sp.xi_d_ddot) + wd_dot * xi_d_dot;
        let omega = euler_rate_matrix(xi) * xi_dot;
        let (e_r, e_w) = so3_errors(r, &omega, &rd, &omega_d);
        let (k_r, k_w) = (
            xi_to_body_order(&self.gains.kp),
            xi_to_body_order(&self.gains.kv),
        );
        let i = Matrix3::from_diagonal(&Vector3::from(self.inertia));
        let rt_rd = r.transpose() * rd;
        i * (-k_r * e_r - k_w * e_w) + omega.cross(&(i * omega))
            - i * (hat(&omega) * rt_rd * omega_d - rt_rd * omega_d_dot)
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
        self.evaluate_full(state, sp).0
    }

    /// The command, and the motor law's ξ̈ (for its observer) when it ran.
    fn evaluate_full(
        &self,
        state: &StateEstimate,
        sp: &AttitudeSetpoint,
    ) -> (ActuatorCommand, Option<Vector3<f64>>) {
        let xi = Vector3::from(state.euler);
        let xi_dot = Vector3::from(state.euler_rates);
        let mut fl = sp.header.flags;
        if self.guard_trip().is_some() {
            fl |= flags::GUARD_ENGAGED;
        }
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
        if let (AttitudeLaw::MotorLevel, Some(m), Some(mixer), Some(w), true, false) = (
            self.law,
            &self.motor,
            &self.mixer,
            &self.speeds,
            finite_state,
            fl & flags::INVALID_INPUT != 0,
        ) {
            let d_hat = self
                .observer
                .map_or_else(Vector3::zeros, |o| o.estimate(&xi_dot));
            if let Some(out) = motor::command(
                m,
                mixer,
                &self.gains,
                &self.inertia,
                &xi,
                &xi_dot,
                w,
                &d_hat,
                sp,
            ) {
                let c =
                    self.command_of(sp, fl, out.tau_tilde, &xi, mixer, out.speeds, out.saturated);
                return (c, Some(out.xi_ddot));
            }
            fl |= flags::SINGULAR;
        }
        if let (AttitudeLaw::Indi, Some(indi), Some(m), Some(mixer), Some(w), true, false) = (
            self.law,
            &self.indi,
            &self.motor,
            &self.mixer,
            &self.speeds,
            finite_state,
            fl & flags::INVALID_INPUT != 0,
        ) {
            // ν = Ω̇_d: (21)'s ξ̈ in body axes, Ω̇ = W_n ξ̈ + Ẇ_n ξ̇ (no W_n⁻¹: INDI works in
            // the body frame)
            let omega = euler_rate_matrix(&xi) * xi_dot;
            let nu =
                euler_rate_matrix(&xi) * tau_tilde + euler_rate_derivative(&xi, &xi_dot) * xi_dot;
            if let Some(out) = indi.command(
                mixer,
                &self.inertia,
                m.time_constant_s,
                &omega,
                w,
                &nu,
                &force,
            ) {
                let c = self.command_of(sp, fl, tau_tilde, &xi, mixer, out.speeds, out.saturated);
                return (c, None);
            }
        }
        let (tau, torque_body) = if finite_state && self.law == AttitudeLaw::So3 {
            // the measured attitude from the quaternion (free of the Euler singularity) when
            // it is one, else from ξ
            let q = Vector3::new(
                state.quaternion[1],
                state.quaternion[2],
                state.quaternion[3],
            );
            let norm2 = state.quaternion[0].powi(2) + q.norm_squared();
            let r = if (norm2 - 1.0).abs() < QUATERNION_NORM_TOLERANCE {
                vehicle::kinematics::quaternion(&state.quaternion)
                    .to_rotation_matrix()
                    .into_inner()
            } else {
                rotation(&xi)
            };
            let sp_ok = Vector3::from(sp.xi_d)
                .iter()
                .chain(&sp.xi_d_dot)
                .chain(&sp.xi_d_ddot)
                .all(|x| x.is_finite());
            // (a setpoint that is not finite was flagged above: no angular acceleration)
            let tb = if sp_ok {
                self.so3_torque(&r, &xi, &xi_dot, sp)
            } else {
                Vector3::zeros()
            };
            let tau = euler_rate_matrix(&xi).transpose() * tb;
            // τ̃ stays what the wire says: the ξ̈ this torque gives on the model (10)
            tau_tilde = lagrangian_euler_accel(&self.inertia, &xi, &xi_dot, &tau)
                .filter(|a| a.iter().all(|x| x.is_finite()))
                .unwrap_or_else(Vector3::zeros);
            (tau, tb)
        } else if finite_state {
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
        let xi_ddot = None;
        if let Some(m) = &self.mixer {
            let a = m.allocate(&force, &torque_body);
            rotor_speeds = a.speeds;
            if a.saturated {
                fl |= flags::ROTOR_SATURATED;
            }
        }
        let c = ActuatorCommand {
            header: self.header(sp, fl),
            tau_tilde: tau_tilde.into(),
            tau: tau.into(),
            torque_body: torque_body.into(),
            force_body: force.into(),
            rotor_speeds,
        };
        (c, xi_ddot)
    }

    /// The header of this stage's output for setpoint `sp`, with flags `fl`.
    fn header(&self, sp: &AttitudeSetpoint, fl: u32) -> Header {
        Header {
            sequence: self.sequence,
            cycle: sp.header.cycle,
            t: sp.header.t,
            publish_time_ns: 0,
            source_time_ns: sp.header.source_time_ns,
            stage: StageId::InnerLoop.wire(),
            flags: fl,
            ..Default::default()
        }
    }

    /// The command of rotor speeds `speeds` (saturated or not): its wrench as the body
    /// force and torque, τ = W_nᵀ τ_b.
    #[allow(clippy::too_many_arguments)]
    fn command_of(
        &self,
        sp: &AttitudeSetpoint,
        mut fl: u32,
        tau_tilde: Vector3<f64>,
        xi: &Vector3<f64>,
        mixer: &Mixer,
        speeds: [f64; MAX_ROTORS],
        saturated: bool,
    ) -> ActuatorCommand {
        if saturated {
            fl |= flags::ROTOR_SATURATED;
        }
        let (force, torque_body) = mixer.wrench(&speeds);
        ActuatorCommand {
            header: self.header(sp, fl),
            tau_tilde: tau_tilde.into(),
            tau: (euler_rate_matrix(xi).transpose() * torque_body).into(),
            torque_body: torque_body.into(),
            force_body: force.into(),
            rotor_speeds: speeds,
        }
    }

    /// One cycle: evaluate, advance the motor model under the command and the sequence
    /// number.
    pub fn step(&mut self, state: &StateEstimate, sp: &AttitudeSetpoint) -> ActuatorCommand {
        let (mut out, xi_ddot) = self.evaluate_full(state, sp);
        if let (AttitudeLaw::Indi, Some(indi), Some(mixer), Some(w)) =
            (self.law, &mut self.indi, &self.mixer, &self.speeds)
        {
            // this cycle's rate and the model's torque, before the model moves on
            let xi = Vector3::from(state.euler);
            let omega = euler_rate_matrix(&xi) * Vector3::from(state.euler_rates);
            indi.advance(&omega, &mixer.wrench(w).1);
        }
        self.advance_model(&out.rotor_speeds);
        if let (Some(o), Some(a), Some(m)) = (&mut self.observer, xi_ddot, self.motor) {
            o.advance(&Vector3::from(state.euler_rates), &a, m.period_s);
        }
        if let Some(g) = &mut self.guard {
            let error = attitude_error_angle(&Vector3::from(state.euler), &Vector3::from(sp.xi_d));
            let saturated = out.header.flags & flags::ROTOR_SATURATED != 0;
            if g.observe(error, saturated).is_some() {
                // this cycle's command is the one it saw; the next flies the fallback
                self.law = g.params.fallback;
                out.header.flags |= flags::GUARD_ENGAGED;
            }
        }
        self.sequence += 1;
        out
    }

    /// Numbers `c`, a command made by another law (the level hold when setpoints stop), as
    /// this stage's next output.
    pub fn number(&mut self, mut c: ActuatorCommand) -> ActuatorCommand {
        c.header.sequence = self.sequence;
        c.header.stage = StageId::InnerLoop.wire();
        // the rotors fly it: the motor model follows what they were given, and INDI starts
        // its filters again when it flies next
        self.advance_model(&c.rotor_speeds);
        if let Some(indi) = &mut self.indi {
            indi.reset();
        }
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
    fn every_attitude_law_has_one_entry_by_name_and_by_law() {
        for law in [
            AttitudeLaw::ComputedTorque,
            AttitudeLaw::So3,
            AttitudeLaw::MotorLevel,
            AttitudeLaw::Indi,
        ] {
            let e = entry_of(law);
            assert_eq!(law_named(e.name).map(|l| l.law), Some(law));
            assert_eq!(LAWS.iter().filter(|l| l.name == e.name).count(), 1);
        }
    }

    #[test]
    fn the_guard_switches_to_its_fallback_on_the_first_cycle_past_its_limit_and_flags_it() {
        let p = VehicleParams::m100(RotorLayout::QuadX);
        let mixer = Mixer::new(&p);
        let period_s = 1e-3;
        let mut stage = InnerLoop::new(
            PdGains::diagonal([400.0; 3], [40.0; 3]),
            p.inertia,
            Some(mixer),
        )
        .with_law(AttitudeLaw::Indi)
        .with_indi(IndiParams {
            filter_hz: Some(70.0),
            actuator_rate: Some(100.0),
            period_s,
        })
        .with_motor_model(MotorModel {
            time_constant_s: 0.12,
            torque_rate: 5.0,
            thrust_rate: 50.0,
            period_s,
        })
        .with_guard(GuardParams {
            max_attitude_error_rad: 10f64.to_radians(),
            max_saturated_s: 1.0,
            fallback: AttitudeLaw::MotorLevel,
            period_s,
        });
        let sp = AttitudeSetpoint {
            force_body: [0.0, 0.0, p.weight()],
            ..Default::default()
        };
        let engaged = |c: &ActuatorCommand| c.header.flags & flags::GUARD_ENGAGED != 0;
        // 9.9 degrees of roll off the setpoint: watched, not tripped
        for _ in 0..5 {
            let c = stage.step(&state([0.0, 0.0, 9.9f64.to_radians()], [0.0; 3]), &sp);
            assert!(!engaged(&c) && stage.guard_trip().is_none());
        }
        assert_eq!(stage.law(), AttitudeLaw::Indi);
        // 10.1 degrees: that cycle's command is flagged, and the fallback flies from the next
        let c = stage.step(&state([0.0, 0.0, 10.1f64.to_radians()], [0.0; 3]), &sp);
        assert!(engaged(&c));
        assert!(matches!(
            stage.guard_trip(),
            Some(GuardTrip::AttitudeError(e)) if (e - 10.1f64.to_radians()).abs() < 1e-9
        ));
        assert_eq!(stage.law(), AttitudeLaw::MotorLevel);
        // for good, even on the setpoint
        let c = stage.step(&state([0.0; 3], [0.0; 3]), &sp);
        assert!(engaged(&c));
        assert_eq!(stage.law(), AttitudeLaw::MotorLevel);
    }

    #[test]
    fn the_attitude_error_angle_is_the_rotation_between_attitude_and_setpoint() {
        // a pure yaw of 0.3 rad, and a roll of 0.2 on a pitch of 0.1 (two rotations about
        // different axes: not the sum)
        let a = attitude_error_angle(&Vector3::new(0.3, 0.0, 0.0), &Vector3::zeros());
        assert!((a - 0.3).abs() < 1e-12);
        let (th, ph) = (0.1f64, 0.2f64);
        let b = attitude_error_angle(&Vector3::new(0.0, th, ph), &Vector3::zeros());
        // tr(R_y(θ) R_x(φ)) = cos θ + cos φ + cos θ cos φ
        let truth = ((th.cos() + ph.cos() + th.cos() * ph.cos() - 1.0) / 2.0).acos();
        assert!((b - truth).abs() < 1e-12, "{b} vs {truth}");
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
    fn the_so3_law_brings_a_170_degree_error_home_as_the_damped_pendulum_it_makes() {
        // R_d = I, Ω_d = 0, R(0) = exp(θ₀ n̂), Ω(0) = 0: with isotropic gains the law gives
        // Ω̇ = −k_R sin θ n − k_Ω Ω whatever the inertia, so the body turns about n with
        // θ̈ = −k_R sin θ − k_Ω θ̇ — a pendulum integrated here on its own as the truth
        let (kr, kw) = (80.0, 40.0);
        let il = InnerLoop::new(PdGains::diagonal([kr; 3], [kw; 3]), M100_INERTIA, None)
            .with_law(AttitudeLaw::So3);
        let n = nalgebra::Unit::new_normalize(Vector3::new(0.6, 0.0, 0.8));
        let theta0 = 170f64.to_radians();
        let inertia = Vector3::from(M100_INERTIA);
        type X = nalgebra::SVector<f64, 7>; // q (i, j, k, w) and ω
        let mut q = nalgebra::UnitQuaternion::from_axis_angle(&n, theta0);
        let mut w = Vector3::zeros();
        let mut euler = Vector3::zeros();
        let torque = |q: &nalgebra::UnitQuaternion<f64>, w: &Vector3<f64>, near: &Vector3<f64>| {
            let r = q.to_rotation_matrix().into_inner();
            let xi = vehicle::kinematics::euler_of(&r, near);
            let xi_dot = euler_rate_matrix(&xi).lu().solve(w).unwrap();
            let s = StateEstimate {
                euler: xi.into(),
                euler_rates: xi_dot.into(),
                quaternion: vehicle::kinematics::quaternion_array(q),
                ..Default::default()
            };
            let c = il.evaluate(&s, &AttitudeSetpoint::default());
            (Vector3::from(c.torque_body), xi)
        };
        let f = |q: &nalgebra::UnitQuaternion<f64>, w: &Vector3<f64>, near: &Vector3<f64>| {
            let (tb, _) = torque(q, w, near);
            let w_dot = (tb - w.cross(&inertia.component_mul(w))).component_div(&inertia);
            let qd = q.quaternion() * nalgebra::Quaternion::new(0.0, w.x, w.y, w.z) * 0.5;
            X::from_iterator(qd.coords.iter().chain(w_dot.iter()).copied())
        };
        let unpack = |x: &X| {
            let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                x[3], x[0], x[1], x[2],
            ));
            (q, Vector3::new(x[4], x[5], x[6]))
        };
        let pack = |q: &nalgebra::UnitQuaternion<f64>, w: &Vector3<f64>| {
            X::from_iterator(q.coords.iter().chain(w.iter()).copied())
        };
        let pendulum = |s: (f64, f64)| (s.1, -kr * s.0.sin() - kw * s.1);
        let (mut th, mut thd) = (theta0, 0.0);
        let h = 1e-4;
        let mut worst = 0.0f64;
        for k in 0..80_000 {
            // RK4 of the rigid body under the law, evaluated at every stage
            let x = pack(&q, &w);
            let g = |x: &X| {
                let (q, w) = unpack(x);
                f(&q, &w, &euler)
            };
            let k1 = g(&x);
            let k2 = g(&(x + k1 * (h / 2.0)));
            let k3 = g(&(x + k2 * (h / 2.0)));
            let k4 = g(&(x + k3 * h));
            (q, w) = unpack(&(x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)));
            euler = torque(&q, &w, &euler).1;
            // and of the pendulum
            let p1 = pendulum((th, thd));
            let p2 = pendulum((th + p1.0 * h / 2.0, thd + p1.1 * h / 2.0));
            let p3 = pendulum((th + p2.0 * h / 2.0, thd + p2.1 * h / 2.0));
            let p4 = pendulum((th + p3.0 * h, thd + p3.1 * h));
            th += (p1.0 + 2.0 * p2.0 + 2.0 * p3.0 + p4.0) * h / 6.0;
            thd += (p1.1 + 2.0 * p2.1 + 2.0 * p3.1 + p4.1) * h / 6.0;
            // the attitude error angle and axis against the pendulum's
            let angle = q.angle();
            let axis = q.axis().map_or(n.into_inner(), |a| a.into_inner());
            worst = worst.max((angle - th.abs()).abs());
            if angle > 1e-3 {
                assert!(
                    (axis - n.into_inner()).norm() < 1e-6,
                    "t = {}: axis {axis}",
                    k as f64 * h
                );
            }
        }
        assert!(
            worst < 1e-8,
            "angle deviates from the pendulum by {worst:e} rad"
        );
        // and after 8 s it is home (the slow pole of s² + 40 s + 80 is −2.1/s)
        assert!(
            q.angle() < 1e-5 && w.norm() < 1e-4,
            "{} rad left",
            q.angle()
        );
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
