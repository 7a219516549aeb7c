//! Our rigid-body plant as ArduPilot's physics: its motor outputs through an ESC to our
//! rotors, one lock-step frame per servo packet, the state back in ArduPilot's frames. No
//! I/O: [`crate::ardupilot`] is the shell that moves the datagrams.
//!
//! The ESC is the motor model ArduPilot's own mixer assumes, so that nothing is mistuned by
//! construction: throttle s = (pwm − PWM_MIN)/(PWM_MAX − PWM_MIN), thrust fraction
//! a = (s − SPIN_MIN)/(SPIN_MAX − SPIN_MIN) clamped to [0, 1], and with MOT_THST_EXPO 0 (a
//! thrust-linear ESC) the rotor speed w = w_max √a, so f = k w² = a k w_max². The draw's rotor
//! constant, motor lag, loss and delay then act on it as on our controllers' rotors.

use crate::json::{Servos, State};
use anyhow::{Result, bail, ensure};
use mavlink_bridge::frames::{attitude_enu_flu_to_ned_frd, frd_flu, ned_enu};
use nalgebra::{UnitQuaternion, Vector3};
use plant_sim::{ImuTruth, Plant, RigidBodyPlant, Sensors};
use protocol::{ActuatorCommand, MAX_ROTORS, PlantSample};
use std::collections::VecDeque;
use vehicle::params::VehicleParams;

/// ArduCopter's motor output range and thrust model, written to its parameters
/// ([`Esc::parameters`]) and used by our ESC: one definition for both sides.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Esc {
    /// MOT_PWM_MIN, µs.
    pub pwm_min: f64,
    /// MOT_PWM_MAX, µs.
    pub pwm_max: f64,
    /// MOT_SPIN_MIN: the throttle at which the rotor starts to push (thrust fraction 0).
    pub spin_min: f64,
    /// MOT_SPIN_MAX: the throttle of full thrust.
    pub spin_max: f64,
    /// The rotor's top speed, rad/s (our vehicle's).
    pub w_max: f64,
}

impl Esc {
    /// ArduCopter's defaults (1000–2000 µs, spin 0.15–0.95) on a rotor of top speed `w_max`.
    pub fn ardupilot_defaults(w_max: f64) -> Self {
        Self {
            pwm_min: 1000.0,
            pwm_max: 2000.0,
            spin_min: 0.15,
            spin_max: 0.95,
            w_max,
        }
    }

    /// The thrust fraction of `pwm`, unclamped.
    pub fn thrust_fraction(&self, pwm: u16) -> f64 {
        let s = (f64::from(pwm) - self.pwm_min) / (self.pwm_max - self.pwm_min);
        (s - self.spin_min) / (self.spin_max - self.spin_min)
    }

    /// The rotor speed command of `pwm`, rad/s, and whether it is at a limit (no thrust, or
    /// full thrust).
    pub fn speed(&self, pwm: u16) -> (f64, bool) {
        let a = self.thrust_fraction(pwm);
        let at_limit = !(0.0..1.0).contains(&a);
        (self.w_max * a.clamp(0.0, 1.0).sqrt(), at_limit)
    }

    /// The ArduCopter parameters of this model, for a vehicle that hovers at thrust
    /// fraction `hover` (its nominal weight over its rotors' full thrust).
    pub fn parameters(&self, hover: f64) -> Vec<(&'static str, f64)> {
        vec![
            ("MOT_PWM_MIN", self.pwm_min),
            ("MOT_PWM_MAX", self.pwm_max),
            ("MOT_SPIN_MIN", self.spin_min),
            ("MOT_SPIN_MAX", self.spin_max),
            // thrust-linear: ArduPilot's curve (1 − e) a + e a² with e = 0
            ("MOT_THST_EXPO", 0.0),
            ("MOT_THST_HOVER", hover),
        ]
    }
}

/// ArduCopter's QUAD/X motors (FRAME_CLASS 1, FRAME_TYPE 1), in output order: bearing from
/// the nose, clockwise, deg, and whether the rotor spins counter-clockwise seen from above
/// (AP_MotorsMatrix's quad X table).
pub const ARDUCOPTER_QUAD_X: [(f64, bool); 4] =
    [(45.0, true), (-135.0, true), (-45.0, false), (135.0, false)];

/// Which of our rotors each ArduCopter motor output drives, found from our mixer's geometry:
/// the rotor at the motor's bearing (our body frame is FLU, so at angle −bearing from the
/// nose) with its spin (a counter-clockwise rotor's reaction torque is clockwise seen from
/// above: negative about our body z).
pub fn motor_map(params: &VehicleParams) -> Result<[usize; 4]> {
    let mixer = vehicle::mixer::Mixer::new(params);
    ensure!(
        mixer.count() == 4,
        "vehicle.rotors.layout has {} rotors: ArduCopter's QUAD/X needs 4",
        mixer.count()
    );
    let mut map = [usize::MAX; 4];
    for (m, (bearing, ccw)) in ARDUCOPTER_QUAD_X.iter().enumerate() {
        let want = (-bearing).to_radians();
        let (i, off) = (0..4)
            .map(|i| {
                let p = mixer.positions()[i];
                let d = p.y.atan2(p.x) - want;
                (i, d.sin().atan2(d.cos()).abs())
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("four rotors");
        let mut w = [0.0; MAX_ROTORS];
        w[i] = 1.0;
        let yaw = mixer.wrench(&w).1.z;
        if off > 1e-6 || (yaw < 0.0) != *ccw {
            bail!(
                "vehicle.rotors.layout: no rotor of ours at ArduCopter's QUAD/X motor {} (bearing {bearing} deg, {}): quad_x is required",
                m + 1,
                if *ccw {
                    "counter-clockwise"
                } else {
                    "clockwise"
                }
            );
        }
        map[m] = i;
    }
    Ok(map)
}

/// Our plant in lock-step with ArduPilot.
pub struct AutopilotPlant {
    plant: Box<RigidBodyPlant>,
    sensors: Sensors,
    esc: Esc,
    map: [usize; 4],
    ground_z: f64,
    step_s: f64,
    delay: VecDeque<[f64; MAX_ROTORS]>,
    delay_frames: usize,
    frames: u64,
    last_count: Option<u32>,
    reply: State,
    commanded: [f64; MAX_ROTORS],
    at_limit: bool,
    resting: bool,
    g: f64,
    t: f64,
}

impl AutopilotPlant {
    /// `plant` (the rigid body, resting on the ground at `ground_z`) and its `sensors`, driven
    /// through `esc` (motor m on our rotor `map[m]`), integrated in steps of at most
    /// `step_s`, the motor outputs reaching the rotors `delay_frames` frames late.
    pub fn new(
        plant: Plant,
        sensors: Sensors,
        params: &VehicleParams,
        esc: Esc,
        ground_z: f64,
        step_s: f64,
        delay_frames: usize,
    ) -> Result<Self> {
        let Plant::RigidBody(plant) = plant else {
            bail!("plant.model must be \"rigid_body\" for an autopilot's simulator");
        };
        ensure!(
            step_s > 0.0 && step_s.is_finite(),
            "plant.step_s = {step_s}: allowed > 0"
        );
        Ok(Self {
            plant,
            sensors,
            esc,
            map: motor_map(params)?,
            ground_z,
            step_s,
            delay: VecDeque::with_capacity(delay_frames + 1),
            delay_frames,
            frames: 0,
            last_count: None,
            reply: State::default(),
            commanded: [0.0; MAX_ROTORS],
            at_limit: false,
            resting: true,
            g: params.g,
            t: 0.0,
        })
    }

    /// The plant and sensors of `stages` (resting on the ground at [`crate::ardupilot::GROUND_Z`]),
    /// `nominal`'s vehicle and integration step, through ArduCopter's default ESC model, at
    /// `frame_rate_hz` with the motor outputs `delay_s` late.
    pub fn for_flight(
        nominal: &config::FlightConfig,
        stages: config::Stages,
        frame_rate_hz: f64,
        delay_s: f64,
    ) -> Result<Self> {
        let vp = nominal.vehicle_params();
        Self::new(
            stages.plant,
            stages.sensors,
            &vp,
            Esc::ardupilot_defaults(vp.rotors.speed_max_rad_s),
            crate::ardupilot::GROUND_Z,
            nominal.plant.step_s,
            (delay_s * frame_rate_hz).round() as usize,
        )
    }

    /// Physics frames taken.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Physics time, s.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// The true state now.
    pub fn truth(&self) -> PlantSample {
        let mut s = self.plant.sample(self.frames);
        s.header.t = self.t;
        s
    }

    /// The rotor speed commands of the last frame (our order), rad/s, and whether a motor
    /// output was at a limit.
    pub fn commanded(&self) -> ([f64; MAX_ROTORS], bool) {
        (self.commanded, self.at_limit)
    }

    /// Resting on the ground after the last frame.
    pub fn resting(&self) -> bool {
        self.resting
    }

    /// Takes servo packet `s`: a new frame is integrated over 1/frame_rate and answered; the
    /// same frame again (ArduPilot re-sends after ~1 s without a reply) is answered with the
    /// same state, the plant not advanced.
    pub fn step(&mut self, s: &Servos) -> &State {
        if self.last_count == Some(s.frame_count) {
            return &self.reply;
        }
        self.last_count = Some(s.frame_count);
        let dt = 1.0 / f64::from(s.frame_rate_hz);
        let mut fractions = [0.0; 4];
        for (f, pwm) in fractions.iter_mut().zip(&s.pwm) {
            *f = self.esc.thrust_fraction(*pwm);
        }
        let (truth, measured) = self.advance(dt, &fractions);
        let q_ned = attitude_enu_flu_to_ned_frd(&quaternion(&truth.quaternion));
        self.reply = State {
            timestamp_s: self.frames as f64 * dt,
            gyro: frd_flu(&Vector3::from(measured.gyro)).into(),
            accel_body: frd_flu(&Vector3::from(measured.accel)).into(),
            position: ned_enu(&Vector3::from(truth.position)).into(),
            velocity: ned_enu(&Vector3::from(truth.velocity)).into(),
            quaternion: [q_ned.w, q_ned.i, q_ned.j, q_ned.k],
        };
        &self.reply
    }

    /// Integrates one frame of `dt` with motor m at thrust fraction `fractions[m]` (clamped
    /// to [0, 1]; the autopilot's motor order, [`motor_map`]): the true state after it and
    /// what the IMU read over it (the ground's reaction while resting).
    pub fn advance(
        &mut self,
        dt: f64,
        fractions: &[f64; 4],
    ) -> (PlantSample, protocol::SensorSample) {
        let mut speeds = [0.0; MAX_ROTORS];
        let mut at_limit = false;
        for (m, &rotor) in self.map.iter().enumerate() {
            let a = fractions[m];
            at_limit |= !(0.0..1.0).contains(&a);
            speeds[rotor] = self.esc.w_max * a.clamp(0.0, 1.0).sqrt();
        }
        self.commanded = speeds;
        self.at_limit = at_limit;
        self.delay.push_back(speeds);
        let applied = if self.delay.len() > self.delay_frames {
            self.delay.pop_front().expect("not empty")
        } else {
            self.delay[0]
        };
        let cmd = ActuatorCommand {
            rotor_speeds: applied,
            ..Default::default()
        };
        let n = (dt / self.step_s).ceil().max(1.0);
        let h = dt / n;
        let mut rested = false;
        for _ in 0..n as u32 {
            self.plant.advance(h, self.frames, &mut |_| cmd);
            rested |= self.plant.rest_on_ground(self.ground_z);
        }
        self.resting = rested;
        self.frames += 1;
        // a constant frame: the time exact at every frame, not a growing sum
        self.t = self.frames as f64 * dt;
        let mut truth = self.plant.sample(self.frames);
        truth.header.t = self.t;
        let mut imu = self.plant.take_imu();
        if rested {
            // the ground's reaction, not the free fall the steps integrated
            imu = ImuTruth {
                gyro: Vector3::zeros(),
                accel: quaternion(&truth.quaternion).inverse() * Vector3::z() * self.g,
                dt: imu.dt,
            };
        }
        let measured = self.sensors.measure(&truth, &imu);
        (truth, measured)
    }
}

/// The unit quaternion of a sample's (w, x, y, z).
pub fn quaternion(q: &[f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use vehicle::params::RotorLayout;

    fn physics(delay_frames: usize) -> (AutopilotPlant, VehicleParams) {
        let p = VehicleParams::m100(RotorLayout::QuadX);
        let init = plant_sim::InitialState {
            position: [5.0, 0.0, 0.0],
            ..Default::default()
        };
        let plant = Plant::RigidBody(Box::new(RigidBodyPlant::new(p, &init)));
        let quiet = plant_sim::sensors::ImuNoise {
            noise_density: 0.0,
            bias_random_walk: 0.0,
            initial_bias_sigma: 0.0,
            range: None,
        };
        let params = plant_sim::SensorParams {
            seed: 1,
            gyro: quiet,
            accel: quiet,
            fix: plant_sim::sensors::default_fix(),
            mag: None,
        };
        let sensors = Sensors::new(params, 1000.0);
        let esc = Esc::ardupilot_defaults(p.rotors.speed_max_rad_s);
        (
            AutopilotPlant::new(plant, sensors, &p, esc, 0.0, 1e-4, delay_frames).unwrap(),
            p,
        )
    }

    fn servos(count: u32, pwm: u16) -> Servos {
        let mut s = Servos {
            frame_rate_hz: 1200,
            frame_count: count,
            pwm: [0; 32],
            channels: 16,
        };
        s.pwm[..4].fill(pwm);
        s
    }

    /// The pwm of thrust fraction `a`, as ArduCopter's output stage computes it.
    fn pwm_of(esc: &Esc, a: f64) -> u16 {
        let s = esc.spin_min + (esc.spin_max - esc.spin_min) * a;
        (esc.pwm_min + (esc.pwm_max - esc.pwm_min) * s).round() as u16
    }

    #[test]
    fn arducopters_quad_x_motors_land_on_our_rotors_of_the_same_place_and_spin() {
        let p = VehicleParams::m100(RotorLayout::QuadX);
        // motor 1 front right, 2 back left, 3 front left, 4 back right (FLU: x ahead, y left)
        let map = motor_map(&p).unwrap();
        let m = vehicle::mixer::Mixer::new(&p);
        let at = |i: usize| m.positions()[map[i]];
        assert!(at(0).x > 0.0 && at(0).y < 0.0);
        assert!(at(1).x < 0.0 && at(1).y > 0.0);
        assert!(at(2).x > 0.0 && at(2).y > 0.0);
        assert!(at(3).x < 0.0 && at(3).y < 0.0);
        let err = motor_map(&VehicleParams::m100(RotorLayout::QuadPlus)).unwrap_err();
        assert!(err.to_string().contains("quad_x is required"), "{err}");
    }

    #[test]
    fn the_esc_is_thrust_linear_in_arducopters_thrust_fraction() {
        let esc = Esc::ardupilot_defaults(950.0);
        let k = 1.6e-5;
        let full = k * 950.0 * 950.0;
        for a in [0.0, 0.25, 0.3966, 0.8, 1.0] {
            let (w, _) = esc.speed(pwm_of(&esc, a));
            // one µs of pwm is 1/800 of the thrust range
            assert!((k * w * w / full - a).abs() < 1.0 / 800.0, "{a}: {w}");
        }
        assert!(esc.speed(1000).1 && esc.speed(2000).1 && !esc.speed(1500).1);
    }

    #[test]
    fn at_rest_on_the_ground_the_imu_reads_gravity_up_and_hover_thrust_lifts_off_at_g() {
        let (mut ph, p) = physics(0);
        let esc = ph.esc;
        for c in 0..1200 {
            let s = ph.step(&servos(c, 1000));
            // FRD: the specific force at rest points up, −g on z
            assert!((s.accel_body[2] + p.g).abs() < 1e-9, "{:?}", s.accel_body);
            assert_eq!(s.position[2], 0.0);
        }
        assert!(ph.resting());
        // our (5, 0, 0) ENU is 5 m east of home: NED (0, 5, 0)
        let s = ph.reply;
        assert!(s.position[0].abs() < 1e-9 && (s.position[1] - 5.0).abs() < 1e-9);
        // twice the hover thrust fraction: it climbs at ≈ g once the rotors spun up
        let hover = p.weight() / (4.0 * p.rotors.thrust_coefficient * 950.0 * 950.0);
        let pwm = pwm_of(&esc, 2.0 * hover);
        for c in 1200..(1200 + 2400) {
            ph.step(&servos(c, pwm));
        }
        assert!(!ph.resting());
        let t = ph.truth();
        // 2 s after the throttle step, its rotors 35 ms late: z ≈ ½ g (2 − τ)²
        let tau = p.rotors.time_constant_s;
        let expect = 0.5 * p.g * (2.0 - tau).powi(2);
        assert!(
            (t.position[2] - expect).abs() < 0.05 * expect,
            "{} vs {expect}",
            t.position[2]
        );
        // the same frame again is answered, not integrated
        let before = ph.frames();
        ph.step(&servos(1200 + 2399, pwm));
        assert_eq!(ph.frames(), before);
    }

    #[test]
    fn a_delay_holds_the_motor_outputs_back_by_whole_frames() {
        let (mut ph, _) = physics(3);
        let mut w = Vec::new();
        for c in 0..20 {
            ph.step(&servos(c, if c < 10 { 1000 } else { 1900 }));
            w.push(ph.plant.sample(0).rotor_speeds[0]);
        }
        // idle: the rotors spin down from hover toward their minimum through their lag ...
        for k in 1..13 {
            assert!(w[k] < w[k - 1], "frame {k}: {} after {}", w[k], w[k - 1]);
        }
        // ... the frame-10 output reaches them three frames late, at frame 13
        assert!(w[13] > w[12] + 1.0, "{:?}", &w[10..15]);
    }
}
