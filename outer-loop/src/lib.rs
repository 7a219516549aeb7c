//! Position outer loop: reference trajectories and the Assumption-1 solvers of the paper.
//!
//! Each law picks ξ_d and u₁ so that the position error obeys ë = −K_p e − K_v ė exactly
//! (Assumption 1, (20)) and returns ξ_d with its exact first and second derivatives for the
//! computed-torque inner loop (21):
//! - [`quad_1level`]: quadrotor, thrust (34) and θ_d, φ_d from (35);
//! - [`octo_0level`]: octorotor, U from (40), attitude driven to 0 by (42);
//! - [`octo_1level`]: octorotor, (43)–(44) with θ as fictitious input;
//! - [`se3`]: the geometric SE(3) tracking controller's position loop (Lee, Leok and
//!   McClamroch 2010), the baseline the paper's laws are compared with.
//!
//! [`OuterLoop`] is the stage: a pure step from [`StateEstimate`] to [`AttitudeSetpoint`].

pub mod limits;
pub mod octo_0level;
pub mod octo_1level;
pub mod quad_1level;
pub mod se3;
pub mod trajectory;
pub mod transfer;

use nalgebra::Vector3;
use protocol::{AttitudeSetpoint, Header, StageId, StateEstimate, flags};
use std::f64::consts::TAU;
use trajectory::{Reference, Trajectory};
use vehicle::jet::Jet;

pub use limits::CommandLimits;
pub use octo_0level::Octo0Level;
pub use octo_1level::Octo1Level;
pub use quad_1level::Quad1Level;

/// The state the laws need: η, η̇, ξ, ξ̇.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Kinematic {
    /// η, m.
    pub eta: Vector3<f64>,
    /// η̇, m/s.
    pub eta_dot: Vector3<f64>,
    /// ξ = (ψ, θ, φ), rad.
    pub xi: Vector3<f64>,
    /// ξ̇, rad/s.
    pub xi_dot: Vector3<f64>,
}

impl From<&StateEstimate> for Kinematic {
    fn from(s: &StateEstimate) -> Self {
        Self {
            eta: s.position.into(),
            eta_dot: s.velocity.into(),
            xi: s.euler.into(),
            xi_dot: s.euler_rates.into(),
        }
    }
}

impl Kinematic {
    /// True when every entry is finite.
    pub fn is_finite(&self) -> bool {
        [self.eta, self.eta_dot, self.xi, self.xi_dot]
            .iter()
            .all(|v| v.iter().all(|x| x.is_finite()))
    }
}

/// What a law returns: ξ_d as jets (value, ξ̇_d, ξ̈_d) and the translational input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LawOutput {
    /// (ψ_d, θ_d, φ_d) with derivatives.
    pub xi_d: [Jet; 3],
    /// Thrust along body z, N.
    pub thrust: f64,
    /// Body force U, N.
    pub force_body: Vector3<f64>,
    /// [`protocol::flags`] bits.
    pub flags: u32,
}

impl LawOutput {
    /// True when every number is finite.
    pub fn is_finite(&self) -> bool {
        self.xi_d.iter().all(|j| j.is_finite())
            && self.thrust.is_finite()
            && self.force_body.iter().all(|x| x.is_finite())
    }
}

/// An Assumption-1 solution: ξ_d and the translational input for a state and a reference.
/// A new law is one file: a type implementing this, and a [`LawEntry`] for it in [`LAWS`]
/// (the name a config's `controller.outer` gives).
pub trait Law: std::fmt::Debug + Send + Sync {
    /// The vehicle's mass, kg, and gravity, m/s² (the level-hover fallback's thrust).
    fn mass_g(&self) -> (f64, f64);

    /// Evaluates the law at state `k` and reference `r` within `limits`: bit for bit the
    /// exact law while its demand is within them, else cut back altitude first
    /// ([`limits`]).
    fn evaluate_limited(&self, k: &Kinematic, r: &Reference, limits: &CommandLimits) -> LawOutput;

    /// The acceleration the law's model gives the vehicle at `k` under body force
    /// `force_body`: R(ξ) U / m − g e₃ (a law that models more, such as drag, says so).
    fn model_accel(&self, k: &Kinematic, force_body: &Vector3<f64>) -> Vector3<f64> {
        let (m, g) = self.mass_g();
        vehicle::kinematics::rotation(&k.xi) * force_body / m - Vector3::z() * g
    }

    /// The exact law, no limits (the paper's).
    fn evaluate(&self, k: &Kinematic, r: &Reference) -> LawOutput {
        self.evaluate_limited(k, r, &CommandLimits::default())
    }
}

/// A xorshift generator of uniform numbers in [-1, 1) for the laws' randomised tests.
#[cfg(test)]
pub(crate) fn test_rng(seed: u64) -> impl FnMut() -> f64 {
    let mut s = seed;
    move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

/// The copy a + 2πk nearest to `near` (keeps θ_d continuous: NOTES.md).
pub fn nearest_copy(a: Jet, near: f64) -> Jet {
    if !near.is_finite() {
        return a;
    }
    let k = ((near - a.v) / TAU).round();
    Jet::new3(a.v + k * TAU, a.d, a.dd, a.ddd)
}

/// The airframe a law is written for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Airframe {
    /// Thrust along body z only: the attitude steers the force.
    Quadrotor,
    /// A lateral body force as well (tilted rotors).
    Octorotor,
}

/// What every law is built from.
#[derive(Clone, Copy, Debug)]
pub struct LawParams {
    /// Mass m, kg.
    pub mass: f64,
    /// Gravity g, m/s².
    pub g: f64,
    /// K_pη, K_vη.
    pub gains: vehicle::PdGains,
    /// Linear drag c, N·s/m (only a law with [`LawEntry::models_drag`] may be given one).
    pub linear_drag: f64,
}

/// A law a config can name.
#[derive(Clone, Copy)]
pub struct LawEntry {
    /// `controller.outer` in a config.
    pub name: &'static str,
    /// One line for error messages and docs.
    pub summary: &'static str,
    /// The airframe it flies.
    pub airframe: Airframe,
    /// Whether it models a linear drag exactly (else a config with drag is refused).
    pub models_drag: bool,
    /// The attitude inner loop it flies with.
    pub inner: vehicle::AttitudeLaw,
    /// Builds it.
    pub build: fn(&LawParams) -> Box<dyn Law>,
}

/// Every law, by the name a config gives.
pub const LAWS: &[LawEntry] = &[
    quad_1level::ENTRY,
    octo_0level::ENTRY,
    octo_1level::ENTRY,
    octo_1level::PRINTED,
    se3::ENTRY,
];

/// The law called `name`.
pub fn law_named(name: &str) -> Option<&'static LawEntry> {
    LAWS.iter().find(|l| l.name == name)
}

/// The outer-loop stage: trajectory + law, a pure step on the wire types.
#[derive(Clone, Debug)]
pub struct OuterLoop {
    /// Shared, not copied: a law is its parameters, never changed once built.
    law: std::sync::Arc<dyn Law>,
    trajectory: Trajectory,
    yaw: f64,
    /// ψ_d along a retarget's transfer (its x component), after [`OuterLoop::retarget`].
    yaw_path: Option<transfer::Segment>,
    sequence: u64,
    limits: CommandLimits,
    integral: Option<Integral>,
    observer: Option<Observer>,
}

/// An acceleration-error observer: what the vehicle's acceleration does beyond what the law's
/// command gives on the model (a mass or thrust error, wind and drag, a weak rotor), estimated
/// from the estimate's velocity, with its rate. An extended-state observer of the velocity ζ,
/// the disturbance d̂ and its rate δ, all three poles at −L:
/// ζ̇ = a_model + d̂ + 3L ε, d̂̇ = δ + 3L² ε, δ̇ = L³ ε, ε = η̇ − ζ, so that
/// d̂ = d (3L² s + L³)/(s + L)³ and δ = ḋ L³/(s + L)³: a disturbance that ramps, or turns with the
/// vehicle on a circle, is followed without the lag a first-order estimate has (its error is
/// d s²(s + 3L)/(s + L)³: 3ω²/L² at ω ≪ L, against ω/L). The laws add a = −d̂ (ȧ = −δ, ä taken
/// as 0) to v and d̂, δ to their model's η̈, η⃛, so that ξ̇_d, ξ̈_d carry the disturbance's
/// turning too. On the nominal model d = 0 and d̂ stays 0: the law is exact as before.
/// ‖d̂‖ stays within [`MAX_DISTURBANCE_ACCEL`], ‖δ‖ within [`MAX_DISTURBANCE_RATE`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observer {
    /// Bandwidth L, rad/s.
    pub bandwidth: f64,
    /// The disturbance estimate d̂, m/s².
    pub d_hat: Vector3<f64>,
    /// Its rate δ, m/s³.
    pub d_hat_rate: Vector3<f64>,
    zeta: Vector3<f64>,
    a_model: Vector3<f64>,
    last_t: Option<f64>,
}

/// Integral action on the position error: z = ∫e dt, and the laws add a = K_i z (with
/// ȧ = K_i e, ä = K_i ė) to v, so that on the nominal model the error obeys the linear
/// e⃛ = −K_v ë − K_p ė − K_i e exactly (stable iff the Routh–Hurwitz conditions hold; for
/// diagonal gains k_v k_p > k_i > 0 per axis). z advances once per cycle, not while a command
/// limit acts or the input is invalid (no wind-up), and ‖K_i z‖ stays within
/// [`MAX_INTEGRAL_ACCEL`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Integral {
    /// K_i, 1/s³.
    pub ki: nalgebra::Matrix3<f64>,
    /// z = ∫e dt, m·s.
    pub z: Vector3<f64>,
    last_t: Option<f64>,
}

/// The most acceleration the integral may ask, m/s² (about 0.3 g: a 30 % mass error or a
/// strong wind).
pub const MAX_INTEGRAL_ACCEL: f64 = 3.0;

/// The most acceleration the observer may explain, m/s² (about 0.5 g: a vehicle 30 % heavier
/// than its model accelerating on a circle in a strong wind asks for ~3.5).
pub const MAX_DISTURBANCE_ACCEL: f64 = 5.0;

/// The fastest the observer's disturbance estimate may turn, m/s³: 2.5 m/s² turning at the
/// default circle's 0.8 rad/s, about what a 30 % mass error and the drag ask there. The rate
/// is the observer's noisiest state and reaches ξ̇_d directly; beyond the bound it is mostly
/// noise (measured on the shipped campaign: a bound of 9 lost 4 of 1000 light, noisy vehicles
/// flown 6–10 ms late, 2 none). A faster path keeps the bound's share and leaves the rest to
/// the feedback.
pub const MAX_DISTURBANCE_RATE: f64 = 2.0;

impl OuterLoop {
    /// A stage flying `trajectory` at constant yaw `yaw` with `law`.
    pub fn new(law: Box<dyn Law>, trajectory: Trajectory, yaw: f64) -> Self {
        Self {
            law: law.into(),
            trajectory,
            yaw,
            yaw_path: None,
            sequence: 0,
            limits: CommandLimits::default(),
            integral: None,
            observer: None,
        }
    }

    /// The same stage with an acceleration-error observer of bandwidth `bandwidth` rad/s
    /// ([`Observer`]).
    pub fn with_observer(mut self, bandwidth: f64) -> Self {
        self.observer = Some(Observer {
            bandwidth,
            d_hat: Vector3::zeros(),
            d_hat_rate: Vector3::zeros(),
            zeta: Vector3::zeros(),
            a_model: Vector3::zeros(),
            last_t: None,
        });
        self
    }

    /// The observer's state, if the stage has one.
    pub fn observer(&self) -> Option<&Observer> {
        self.observer.as_ref()
    }

    /// The same stage with integral action of gain `ki` ([`Integral`]).
    pub fn with_integral(mut self, ki: nalgebra::Matrix3<f64>) -> Self {
        self.integral = Some(Integral {
            ki,
            z: Vector3::zeros(),
            last_t: None,
        });
        self
    }

    /// The integral action's state, if the stage has one.
    pub fn integral(&self) -> Option<&Integral> {
        self.integral.as_ref()
    }

    /// The same stage, never commanding beyond `limits`.
    pub fn with_limits(mut self, limits: CommandLimits) -> Self {
        self.limits = limits;
        self
    }

    /// The reference at time t.
    pub fn reference(&self, t: f64) -> Reference {
        let mut r = self.trajectory.sample(t, self.yaw);
        if let Some(y) = &self.yaw_path {
            let s = y.sample(t);
            r.yaw = [s[0].x, s[1].x, s[2].x, s[3].x];
        }
        r
    }

    /// From flight time `t0` on, flies from where the reference is then to rest at `goal`
    /// facing `yaw`, never faster than about `speed` m/s once braked, inside `envelope`
    /// throughout, and holds there: the transfer of [`transfer::plan`], which starts with the
    /// reference's position, velocity, acceleration and jerk at `t0` (nothing the laws
    /// differentiate jumps). ψ_d moves along its own septic over the same time. Returns the
    /// plan; where no transfer fits, the reference flown is left as it was.
    pub fn retarget(
        &mut self,
        t0: f64,
        goal: Vector3<f64>,
        yaw: f64,
        speed: f64,
        envelope: &transfer::Envelope,
    ) -> Result<transfer::Plan, transfer::NoTransfer> {
        let r = self.reference(t0);
        let start = [r.pos[0], r.pos[1], r.pos[2], r.pos[3]];
        let plan = transfer::plan(t0, start, goal, speed, envelope)?;
        self.trajectory = Trajectory::Transfer(plan.transfer);
        let y = |v: f64| Vector3::new(v, 0.0, 0.0);
        // ψ_d turns the short way round
        let mut to = yaw;
        while to - r.yaw[0] > std::f64::consts::PI {
            to -= TAU;
        }
        while to - r.yaw[0] < -std::f64::consts::PI {
            to += TAU;
        }
        let ystart = [y(r.yaw[0]), y(r.yaw[1]), y(r.yaw[2]), y(0.0)];
        let duration = plan.transfer.arrival() - t0;
        self.yaw_path = Some(transfer::Segment::to_rest(t0, duration, ystart, y(to)));
        Ok(plan)
    }

    /// The setpoint for `state`, without advancing the stage (the continuous-time simulator
    /// calls it inside the integrator).
    pub fn evaluate(&self, state: &StateEstimate) -> AttitudeSetpoint {
        let t = state.header.t;
        let mut r = self.reference(t);
        let k = Kinematic::from(state);
        if let Some(i) = &self.integral {
            r.feedback = [
                i.ki * i.z,
                i.ki * (r.pos[0] - k.eta),
                i.ki * (r.pos[1] - k.eta_dot),
            ];
        }
        if let Some(o) = &self.observer {
            r.feedback[0] -= o.d_hat;
            r.feedback[1] -= o.d_hat_rate;
            r.accel_error = [o.d_hat, o.d_hat_rate];
        }
        let (mut out, invalid) = if k.is_finite() && t.is_finite() {
            (self.law.evaluate_limited(&k, &r, &self.limits), false)
        } else {
            (self.fallback(&r), true)
        };
        if invalid || !out.is_finite() {
            let f = out.flags;
            out = self.fallback(&r);
            out.flags |= f | flags::INVALID_INPUT;
        }
        let e = r.pos[0] - k.eta;
        AttitudeSetpoint {
            header: Header {
                sequence: self.sequence,
                cycle: state.header.cycle,
                t,
                publish_time_ns: 0,
                source_time_ns: state.header.source_time_ns,
                stage: StageId::OuterLoop.wire(),
                flags: out.flags,
                ..Default::default()
            },
            xi_d: out.xi_d.map(|j| j.v),
            xi_d_dot: out.xi_d.map(|j| j.d),
            xi_d_ddot: out.xi_d.map(|j| j.dd),
            xi_d_dddot: out.xi_d.map(|j| j.ddd),
            thrust: out.thrust,
            force_body: out.force_body.into(),
            position_d: r.pos[0].into(),
            position_error: if e.iter().all(|x| x.is_finite()) {
                e.into()
            } else {
                [0.0; 3]
            },
        }
    }

    /// One cycle: evaluate and advance the sequence number.
    pub fn step(&mut self, state: &StateEstimate) -> AttitudeSetpoint {
        let out = self.evaluate(state);
        self.sequence += 1;
        if let Some(i) = &mut self.integral {
            let t = state.header.t;
            let held = flags::TILT_SATURATED | flags::THRUST_SATURATED | flags::INVALID_INPUT;
            let e = Vector3::from(out.position_error);
            if let Some(last) = i.last_t
                && out.header.flags & held == 0
                && state.header.flags & flags::STALE_INPUT == 0
                && t > last
                && e.iter().all(|x| x.is_finite())
            {
                i.z += e * (t - last);
                let a = (i.ki * i.z).norm();
                if a > MAX_INTEGRAL_ACCEL {
                    i.z *= MAX_INTEGRAL_ACCEL / a;
                }
            }
            i.last_t = Some(t);
        }
        if let Some(o) = &mut self.observer {
            let k = Kinematic::from(state);
            if state.header.flags & flags::STALE_INPUT != 0 {
                // an estimate flagged stale (a filter started again and not yet settled, or
                // one held over a gap) jumps, and the vehicle meanwhile flies a hold, not this
                // stage's commands: the observer would take both for a disturbance. It keeps
                // what it knew (d̂), drops the rate it cannot extrapolate over the gap, and
                // starts again from the first trusted velocity.
                o.d_hat_rate = Vector3::zeros();
                o.last_t = None;
            } else if k.is_finite() && state.header.t.is_finite() {
                let t = state.header.t;
                let l = o.bandwidth;
                match o.last_t {
                    // the model's acceleration under the command held over the last period
                    Some(last) if t > last => {
                        let dt = t - last;
                        let eps = k.eta_dot - o.zeta;
                        o.zeta += (o.a_model + o.d_hat + eps * (3.0 * l)) * dt;
                        o.d_hat += (o.d_hat_rate + eps * (3.0 * l * l)) * dt;
                        o.d_hat_rate += eps * (l * l * l * dt);
                    }
                    Some(_) => {}
                    None => o.zeta = k.eta_dot,
                }
                if o.d_hat.norm() > MAX_DISTURBANCE_ACCEL {
                    // held at the bound: no rate outward
                    o.d_hat *= MAX_DISTURBANCE_ACCEL / o.d_hat.norm();
                    let out = o.d_hat.normalize();
                    o.d_hat_rate -= out * o.d_hat_rate.dot(&out).max(0.0);
                }
                if o.d_hat_rate.norm() > MAX_DISTURBANCE_RATE {
                    o.d_hat_rate *= MAX_DISTURBANCE_RATE / o.d_hat_rate.norm();
                }
                o.a_model = self.law.model_accel(&k, &Vector3::from(out.force_body));
                o.last_t = Some(t);
            }
        }
        out
    }

    /// Level attitude at hover thrust: the defined output for invalid input.
    fn fallback(&self, r: &Reference) -> LawOutput {
        let (m, g) = self.law.mass_g();
        let yaw = if r.yaw[0].is_finite() { r.yaw[0] } else { 0.0 };
        LawOutput {
            xi_d: [Jet::constant(yaw), Jet::constant(0.0), Jet::constant(0.0)],
            thrust: m * g,
            force_body: Vector3::new(0.0, 0.0, m * g),
            flags: 0,
        }
    }
}

impl protocol::Stage for OuterLoop {
    type Input = StateEstimate;
    type Output = AttitudeSetpoint;
    fn step(&mut self, input: &StateEstimate) -> AttitudeSetpoint {
        OuterLoop::step(self, input)
    }
    fn evaluate(&self, input: &StateEstimate) -> AttitudeSetpoint {
        OuterLoop::evaluate(self, input)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vehicle::PdGains;

    #[test]
    fn every_law_is_found_by_its_name_once_and_builds_with_its_parameters() {
        let p = LawParams {
            mass: 1.5,
            g: 9.7,
            gains: PdGains::diagonal([20.0; 3], [10.0; 3]),
            linear_drag: 0.0,
        };
        for entry in LAWS {
            assert_eq!(LAWS.iter().filter(|l| l.name == entry.name).count(), 1);
            assert_eq!(law_named(entry.name).unwrap().name, entry.name);
            assert_eq!((entry.build)(&p).mass_g(), (1.5, 9.7), "{}", entry.name);
        }
        assert!(law_named("lqr").is_none());
        // hovering on the reference, every law asks for its weight
        let k = Kinematic {
            eta: Vector3::new(0.0, 0.0, 1.0),
            ..Default::default()
        };
        let r = Trajectory::Hover {
            position: Vector3::new(0.0, 0.0, 1.0),
        }
        .sample(0.0, 0.0);
        for entry in LAWS {
            let out = (entry.build)(&p).evaluate(&k, &r);
            assert!(
                (out.force_body.norm() - 1.5 * 9.7).abs() < 1e-12,
                "{}",
                entry.name
            );
        }
    }

    #[test]
    fn a_retarget_from_rest_peaks_at_the_asked_speed_and_arrives() {
        let law = quad(PdGains::diagonal([20.0; 3], [10.0; 3]));
        let mut stage = OuterLoop::new(
            law,
            Trajectory::Hover {
                position: Vector3::new(0.0, 0.0, 2.0),
            },
            0.0,
        );
        let envelope = transfer::Envelope {
            min_m: [-10.0, -10.0, 0.5],
            max_m: [10.0, 10.0, 5.0],
            max_speed_m_s: 2.0,
        };
        let goal = Vector3::new(6.0, 0.0, 2.0);
        let (t0, speed) = (3.0, 2.0);
        let t1 = stage
            .retarget(t0, goal, 1.0, speed, &envelope)
            .unwrap()
            .transfer
            .arrival();
        // closed form: T = (35/16) d / v for a start at rest
        assert!((t1 - t0 - 35.0 / 16.0 * 6.0 / speed).abs() < 1e-12);
        let peak = (0..=1000)
            .map(|i| stage.reference(t0 + (t1 - t0) * i as f64 / 1000.0).pos[1].norm())
            .fold(0.0, f64::max);
        assert!((peak - speed).abs() < 1e-6, "peak speed {peak}");
        let end = stage.reference(t1 + 1.0);
        assert!((end.pos[0] - goal).norm() < 1e-9);
        assert!((end.yaw[0] - 1.0).abs() < 1e-9 && end.yaw[1] == 0.0);
        // a short hop still takes the shortest transfer
        let t2 = stage
            .retarget(
                t1 + 1.0,
                goal + Vector3::new(0.01, 0.0, 0.0),
                1.0,
                speed,
                &envelope,
            )
            .unwrap()
            .transfer
            .arrival();
        assert!((t2 - (t1 + 1.0) - transfer::MIN_TRANSFER_S).abs() < 1e-12);
        // a goal outside is refused, and the reference flown stays as it was
        let before = stage.reference(t2 + 1.0);
        let outside = Vector3::new(0.0, 0.0, 6.0);
        assert!(stage.retarget(t2, outside, 0.0, speed, &envelope).is_err());
        assert_eq!(stage.reference(t2 + 1.0), before);
    }

    #[test]
    fn nan_state_gives_flagged_finite_setpoint() {
        let law = quad(PdGains::diagonal([20.0; 3], [10.0; 3]));
        let stage = OuterLoop::new(
            law,
            Trajectory::Hover {
                position: Vector3::new(0.0, 0.0, 1.0),
            },
            0.0,
        );
        let mut s = StateEstimate::default();
        s.position[1] = f64::NAN;
        let sp = stage.evaluate(&s);
        assert!(sp.header.has(flags::INVALID_INPUT));
        let all = sp
            .xi_d
            .iter()
            .chain(&sp.xi_d_dot)
            .chain(&sp.xi_d_ddot)
            .chain(&sp.force_body)
            .chain(&sp.position_error);
        assert!(all.copied().chain([sp.thrust]).all(f64::is_finite));
        assert!((sp.thrust - 2.335 * 9.81).abs() < 1e-12);
    }

    /// The paper's quadrotor (M100 mass, no drag) under the 1-level law with `gains`.
    fn quad(gains: PdGains) -> Box<Quad1Level> {
        Box::new(Quad1Level {
            mass: 2.335,
            g: 9.81,
            gains,
            drag: 0.0,
            thrust: quad_1level::ThrustRule::Norm,
        })
    }

    fn hover_stage(limits: CommandLimits) -> OuterLoop {
        let law = quad(PdGains::diagonal([4.0, 4.0, 6.0], [4.0, 4.0, 5.0]));
        let hover = Trajectory::Hover {
            position: Vector3::new(0.0, 0.0, 1.0),
        };
        OuterLoop::new(law, hover, 0.0).with_limits(limits)
    }

    fn at(position: [f64; 3]) -> StateEstimate {
        StateEstimate {
            position,
            quaternion: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    #[test]
    fn limits_leave_a_feasible_setpoint_untouched_and_cut_an_infeasible_one_altitude_first() {
        let (m, g) = (2.335, 9.81);
        let limits = CommandLimits {
            max_tilt_rad: Some(30f64.to_radians()),
            max_thrust_n: Some(1.5 * m * g),
        };
        let (free, held) = (hover_stage(CommandLimits::default()), hover_stage(limits));
        // 1 cm off: well inside both limits, the exact law bit for bit
        let near = at([0.01, -0.01, 1.0]);
        assert_eq!(free.evaluate(&near), held.evaluate(&near));
        let tilt = |sp: &AttitudeSetpoint| (sp.xi_d[1].cos() * sp.xi_d[2].cos()).acos();
        let vertical = |sp: &AttitudeSetpoint| sp.thrust * sp.xi_d[1].cos() * sp.xi_d[2].cos();
        // 40 m off sideways at the right height: the exact law tilts steeply with a large
        // thrust; the limited one tilts to the limit, and while the vehicle is still level its
        // thrust is just the vertical force asked (m g), not m‖w‖ along a tilted axis
        let far = at([40.0, -30.0, 1.0]);
        let (a, b) = (free.evaluate(&far), held.evaluate(&far));
        assert!(tilt(&a) > 30f64.to_radians() && a.thrust > 1.5 * m * g);
        assert!(b.header.has(flags::TILT_SATURATED));
        assert!((tilt(&b) - 30f64.to_radians()).abs() < 1e-9, "{}", tilt(&b));
        assert!((b.thrust - m * g).abs() < 1e-9, "{}", b.thrust);
        // once the vehicle has the commanded attitude, the thrust along it gives m g upward
        let mut tilted = far;
        tilted.euler = [b.xi_d[0], b.xi_d[1], b.xi_d[2]];
        let b = held.evaluate(&tilted);
        assert!((vertical(&b) - m * g).abs() < 1e-9, "{}", vertical(&b));
        // the thrust axis leans the same way
        let lean = |sp: &AttitudeSetpoint| {
            let b3 = vehicle::kinematics::thrust_axis(sp.xi_d);
            b3[1].atan2(b3[0])
        };
        assert!(
            (lean(&a) - lean(&b)).abs() < 1e-9,
            "{} {}",
            lean(&a),
            lean(&b)
        );
        // 5 m low as well: the climb takes the whole thrust, nothing is left to tilt
        let low = at([40.0, -30.0, -4.0]);
        let c = held.evaluate(&low);
        assert!(c.header.has(flags::THRUST_SATURATED));
        assert!((c.thrust - 1.5 * m * g).abs() < 1e-9 && tilt(&c) < 1e-9);
        // 30 m high and far off: no climb — the vertical force is the floor, not m‖w‖
        let high = at([40.0, -30.0, 31.0]);
        let d = held.evaluate(&high);
        assert!(vertical(&d) <= limits::MIN_VERTICAL_FRACTION_OF_G * m * g + 1e-9);
        assert!(tilt(&d) <= 30f64.to_radians() + 1e-9);
        let n = Vector3::from(d.force_body).norm();
        assert!((n - d.thrust).abs() < 1e-9);
    }

    #[test]
    fn the_observer_follows_a_turning_disturbance_by_its_closed_form_transfer() {
        // level attitude held, so the model explains no horizontal acceleration: η̇_x = ∫ d
        // (and vertically the vehicle flies as the model says).
        // With d = A sin ωt the estimates settle to the steady responses of
        // d̂/d = (3L² s + L³)/(s + L)³ and δ/ḋ = L³/(s + L)³ at s = jω.
        let (a, w, l, dt) = (0.7, 0.8, 10.0, 1e-4);
        let mut stage = hover_stage(CommandLimits::default()).with_observer(l);
        let mut state = at([0.0, 0.0, 1.0]);
        let steps = (6.0 / dt) as usize;
        for i in 0..=steps {
            let t = i as f64 * dt;
            state.header.t = t;
            state.velocity[0] = a * (1.0 - (w * t).cos()) / w;
            let out = stage.step(&state);
            // vertically the vehicle is the model (no disturbance): η̈_z = u/m − g
            state.velocity[2] += (out.force_body[2] / 2.335 - 9.81) * dt;
            state.position[2] += state.velocity[2] * dt;
        }
        let t = steps as f64 * dt;
        let s = nalgebra::Complex::new(0.0, w);
        let cube = (s + l).powu(3);
        let h_d = (s * (3.0 * l * l) + l * l * l) / cube;
        let h_rate = nalgebra::Complex::new(l * l * l, 0.0) / cube;
        // a sin ωt is Im(a e^{jωt}); ḋ = Im(jω a e^{jωt})
        let phasor = nalgebra::Complex::new(0.0, w * t).exp() * a;
        let want_d = (h_d * phasor).im;
        let want_rate = (h_rate * phasor * s).im;
        let o = stage.observer().unwrap();
        // the step's Euler integration is first order in L dt = 1e-3
        assert!(
            (o.d_hat.x - want_d).abs() < 2e-3 * a,
            "d̂ {} vs {want_d}",
            o.d_hat.x
        );
        assert!(
            (o.d_hat_rate.x - want_rate).abs() < 2e-3 * a * w,
            "δ {} vs {want_rate}",
            o.d_hat_rate.x
        );
        // and the residual, d s²(s + 3L)/(s + L)³, is a fraction of a first-order
        // estimate's d s/(s + L)
        let d = a * (w * t).sin();
        let residual = (s * s * (s + 3.0 * l) / cube).norm() * a;
        assert!((d - o.d_hat.x).abs() < residual + 2e-3 * a);
        assert!(residual < 0.3 * (s / (s + l)).norm() * a);
    }

    #[test]
    fn a_stale_estimate_moves_neither_the_observer_nor_the_integral() {
        let mut stage = hover_stage(CommandLimits::default())
            .with_observer(10.0)
            .with_integral(nalgebra::Matrix3::identity());
        let mut state = at([0.0, 0.0, 1.0]);
        let dt = 1e-3;
        // a steady disturbance: the velocity ramps at 0.5 m/s² the model does not explain
        for i in 0..=2000 {
            state.header.t = i as f64 * dt;
            state.velocity[0] = 0.5 * state.header.t;
            stage.step(&state);
        }
        let known = *stage.observer().unwrap();
        // (what the model's own command explains is not in it: d̂ is less than the 0.5)
        assert!(known.d_hat.x > 0.2, "d̂ {}", known.d_hat.x);
        let z = stage.integral.unwrap().z;
        // a restarted filter's first estimates: 3 m/s off, flagged stale
        state.header.flags = flags::STALE_INPUT;
        for i in 2001..=2100 {
            state.header.t = i as f64 * dt;
            state.velocity[0] = 3.0;
            stage.step(&state);
        }
        let o = *stage.observer().unwrap();
        assert_eq!(o.d_hat, known.d_hat);
        assert_eq!(o.d_hat_rate, Vector3::zeros());
        assert_eq!(stage.integral.unwrap().z, z);
        // settled again: the observer starts from that velocity, no step in d̂
        state.header.flags = 0;
        state.header.t += dt;
        stage.step(&state);
        assert_eq!(stage.observer().unwrap().d_hat, known.d_hat);
        state.header.t += dt;
        state.velocity[0] += 0.5 * dt;
        stage.step(&state);
        let after = stage.observer().unwrap().d_hat.x;
        assert!((after - known.d_hat.x).abs() < 0.01, "d̂ {after}");
    }

    #[test]
    fn nearest_copy_keeps_continuity() {
        assert!((nearest_copy(Jet::constant(3.0), -3.0).v - (3.0 - TAU)).abs() < 1e-15);
        assert_eq!(nearest_copy(Jet::constant(0.1), 0.0).v, 0.1);
        assert!((nearest_copy(Jet::constant(0.1), 13.0).v - (0.1 + 2.0 * TAU)).abs() < 1e-12);
    }
}
