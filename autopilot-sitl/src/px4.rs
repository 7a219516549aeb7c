//! PX4 flying our plant: `simulator_mavlink`, the HIL interface jMAVSim and Gazebo-classic
//! use, served by our rigid-body plant in lock-step. PX4 (`PX4_SITL_DIR`, airframe 10016
//! `none_iris` with our vehicle's geometry and hover thrust) connects to us over TCP
//! 4560+I; we send HIL_SENSOR (IMU every frame, magnetometer and barometer at 50 Hz) and
//! HIL_GPS (10 Hz) from our state, and integrate each frame with the motor outputs of its
//! HIL_ACTUATOR_CONTROLS. A ground station on PX4's offboard link (UDP 14540+I) streams our
//! reference as SET_POSITION_TARGET_LOCAL_NED, switches to OFFBOARD and arms, so PX4's whole
//! stack — EKF2 on those sensors, its position, attitude and rate controllers and control
//! allocation — flies the same vehicle, path and window as our controllers.
//!
//! PX4's clock is the HIL_SENSOR timestamp: it runs as fast as our plant answers. Its
//! magnetometer must agree with the World Magnetic Model at the GPS position (EKF2 takes the
//! declination from it, the preflight checks the strength and inclination), so home is a
//! grid point of the model, where the field is the table's value.

use crate::ardupilot::{
    Facts, Flight, GROUND_Z, Sitl, TARGET_RATE_HZ, campaign_flight, drawn_on_the_ground,
    path_record,
};
use crate::physics::{AutopilotPlant, motor_map, quaternion};
use crate::station::{Heard, target};
use analysis::campaign::{Draw, External, Outcome, Uncertainty};
use analysis::sim::FlightLog;
use anyhow::{Context, Result, bail, ensure};
use config::FlightConfig;
use mavlink::MavHeader;
use mavlink::common::{
    COMMAND_LONG_DATA, HIL_GPS_DATA, HIL_SENSOR_DATA, HilSensorUpdatedFlags, MavCmd, MavMessage,
};
use mavlink_bridge::frames::{attitude_enu_flu_to_ned_frd, frd_flu, ned_enu};
use mavlink_bridge::messages::{self, Target};
use mavlink_bridge::offboard::{Autopilot, MODE_FLAG_SAFETY_ARMED, VehicleStatus};
use mavlink_bridge::setpoint::{EARTH_RADIUS_M, ned_of_geodetic};
use nalgebra::Vector3;
use std::io::Write;
use std::net::{TcpListener, UdpSocket};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Home (lat, lon in degrees, altitude m AMSL), our world origin, its ground at our z = 0: a
/// grid point of the World Magnetic Model (WMM-2020 at epoch 2024.4, 10° grid), so the field
/// below is the model's own value there, as PX4's table holds it.
pub const HOME: [f64; 3] = [50.0, 10.0, 300.0];
/// The geomagnetic field at [`HOME`]: declination, inclination (deg) and strength (gauss).
pub const FIELD: [f64; 3] = [3.919, 65.866, 0.49157];
/// The IMU rate, Hz: one physics frame per HIL_SENSOR (PX4's IMU_INTEG_RATE for simulators).
pub const FRAME_RATE_HZ: u32 = 250;
/// Magnetometer and barometer in every fifth HIL_SENSOR (50 Hz).
const SLOW_EVERY: u64 = 5;
/// HIL_GPS every 25 frames (10 Hz).
const GPS_EVERY: u64 = 25;
/// GPS accuracy sent (eph, epv), cm: an RTK-grade fix would be 2; a good single-frequency
/// one 30.
const GPS_ACCURACY_CM: [u16; 2] = [30, 40];
/// Physics time at which the path starts, s: EKF2 is ready and PX4 armable ~10 s into its
/// clock, the take-off to the path's start takes a few more.
pub const PATH_START_S: f64 = 20.0;
/// The vehicle must hover within this of the path's start when the path starts, m.
pub const START_TOLERANCE_M: f64 = 0.5;
/// No actuator message for this long (wall clock) once lock-step has begun: PX4 is gone.
pub const FRAME_TIMEOUT: Duration = Duration::from_secs(10);
/// PX4 must connect within this long of its start (wall clock).
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(60);
/// HIL_SENSOR's field bits: the IMU (accel and gyro, bits 0–5), the magnetometer (6–8), the
/// barometer (absolute pressure 9, pressure altitude 11, temperature 12).
const IMU_FIELDS: u32 = 0b11_1111;
const MAG_FIELDS: u32 = 0b1_1100_0000;
const BARO_FIELDS: u32 = (1 << 9) | (1 << 11) | (1 << 12);
/// Our MAVLink identity on PX4's offboard link: an onboard computer.
const OFFBOARD: MavHeader = MavHeader {
    system_id: 1,
    component_id: 191,
    sequence: 0,
};
/// The last PX4 instance with an offboard port of its own (14540 + I; px4-rc.mavlink sends
/// every instance above 9 to 14549).
pub const MAX_INSTANCE: u16 = 9;
/// Setpoints stream from this time of PX4's clock, s; OFFBOARD is asked from OFFBOARD_AT_S
/// (PX4 wants setpoints first), arming from ARM_AT_S (EKF2 ready), once a second until done.
const TARGETS_FROM_S: f64 = 1.0;
const OFFBOARD_AT_S: f64 = 3.0;
const ARM_AT_S: f64 = 6.0;
/// EKF2's origin, heard, must be the rest fix within this, m (degE7: 1.1 cm).
const ORIGIN_TOLERANCE_M: f64 = 0.05;
/// GPS_GLOBAL_ORIGIN's message id.
const GPS_GLOBAL_ORIGIN: f32 = 49.0;

/// A PX4 SITL build and how it is run.
#[derive(Clone, Debug)]
pub struct Px4Sitl {
    /// The build: `bin/px4` and `etc/` (`PX4_SITL_DIR`).
    pub dir: PathBuf,
    /// The first PX4 instance (`-i`); the campaign's threads take the next ones. At most
    /// [`MAX_INSTANCE`]: PX4 gives instances above 9 one shared offboard port.
    pub base_instance: u16,
    /// Where each instance's folder (parameters, log) goes.
    pub work: PathBuf,
}

/// The International Standard Atmosphere's pressure at `h` m above sea level, hPa, and its
/// temperature, °C (troposphere: T = 15 °C − 6.5 K/km h, p = 1013.25 (T/T₀)^5.2559).
pub fn atmosphere(h: f64) -> (f64, f64) {
    let t = 288.15 - 0.0065 * h;
    (1013.25 * (t / 288.15).powf(5.2559), t - 273.15)
}

/// The field at [`HOME`] in NED, gauss: H = F cos I north-east at the declination, F sin I
/// down.
pub fn field_ned() -> Vector3<f64> {
    let [d, i, f] = FIELD;
    let (d, i) = (d.to_radians(), i.to_radians());
    Vector3::new(f * i.cos() * d.cos(), f * i.cos() * d.sin(), f * i.sin())
}

/// A point of our world (ENU from home, m) as latitude, longitude (deg) and altitude (m
/// AMSL): the inverse of [`ned_of_geodetic`] on the tangent plane.
pub fn geodetic(p: &[f64; 3]) -> [f64; 3] {
    let lat0 = HOME[0].to_radians();
    [
        HOME[0] + (p[1] / EARTH_RADIUS_M).to_degrees(),
        HOME[1] + (p[0] / (EARTH_RADIUS_M * lat0.cos())).to_degrees(),
        HOME[2] + p[2],
    ]
}

/// HIL_SENSOR at `time_usec` of the IMU sample `measured` (body FLU), the attitude and
/// altitude of `truth`; the magnetometer and barometer when `slow`.
pub fn hil_sensor(
    time_usec: u64,
    truth: &protocol::PlantSample,
    measured: &protocol::SensorSample,
    slow: bool,
) -> MavMessage {
    let gyro = frd_flu(&Vector3::from(measured.gyro));
    let accel = frd_flu(&Vector3::from(measured.accel));
    let q = attitude_enu_flu_to_ned_frd(&quaternion(&truth.quaternion));
    let mag = q.inverse() * field_ned();
    let (p, temp) = atmosphere(HOME[2] + truth.position[2]);
    let mut fields = IMU_FIELDS;
    if slow {
        fields |= MAG_FIELDS | BARO_FIELDS;
    }
    let f = |v: f64| v as f32;
    MavMessage::HIL_SENSOR(HIL_SENSOR_DATA {
        time_usec,
        xacc: f(accel.x),
        yacc: f(accel.y),
        zacc: f(accel.z),
        xgyro: f(gyro.x),
        ygyro: f(gyro.y),
        zgyro: f(gyro.z),
        xmag: f(mag.x),
        ymag: f(mag.y),
        zmag: f(mag.z),
        abs_pressure: f(p),
        diff_pressure: 0.0,
        pressure_alt: f(HOME[2] + truth.position[2]),
        temperature: f(temp),
        fields_updated: HilSensorUpdatedFlags::from_bits_truncate(fields),
        id: 0,
    })
}

/// HIL_GPS at `time_usec` of `truth`: a 3D fix of the true position and velocity.
pub fn hil_gps(time_usec: u64, truth: &protocol::PlantSample) -> MavMessage {
    let [lat, lon, alt] = geodetic(&truth.position);
    let v = ned_enu(&Vector3::from(truth.velocity));
    let ground = v.x.hypot(v.y);
    let cog = v.y.atan2(v.x).to_degrees().rem_euclid(360.0);
    let cm = |x: f64| (x * 100.0).round().clamp(-32767.0, 32767.0) as i16;
    MavMessage::HIL_GPS(HIL_GPS_DATA {
        time_usec,
        lat: (lat * 1e7).round() as i32,
        lon: (lon * 1e7).round() as i32,
        alt: (alt * 1e3).round() as i32,
        eph: GPS_ACCURACY_CM[0],
        epv: GPS_ACCURACY_CM[1],
        vel: (ground * 100.0).round() as u16,
        vn: cm(v.x),
        ve: cm(v.y),
        vd: cm(v.z),
        cog: (cog * 100.0).round() as u16,
        fix_type: 3,
        satellites_visible: 12,
        id: 0,
        yaw: 0,
    })
}

/// Before PX4's first motor outputs (its start script runs, on the wall clock, while its
/// modules start on ours), a frame waits at most this long for them (wall clock).
const BOOT_FRAME: Duration = Duration::from_millis(4);

impl Px4Sitl {
    /// The build named by `PX4_SITL_DIR`, instances from 4 (clear of the 0 and 1 a
    /// hand-started PX4 takes, the tests' 7 and 8), folders under the system's temporary
    /// directory.
    pub fn from_env() -> Result<Self> {
        let Some(dir) = std::env::var_os("PX4_SITL_DIR").map(PathBuf::from) else {
            bail!(
                "no PX4 SITL build: set PX4_SITL_DIR to a folder with bin/px4 and etc/ (docs/px4.md)"
            );
        };
        Self::new(dir)
    }

    /// The build in `dir`.
    pub fn new(dir: PathBuf) -> Result<Self> {
        ensure!(
            dir.join("bin/px4").is_file() && dir.join("etc").is_dir(),
            "PX4_SITL_DIR = {}: no bin/px4 and etc/ in it",
            dir.display()
        );
        Ok(Self {
            dir,
            base_instance: 4,
            work: std::env::temp_dir().join(format!("cascade-px4-{}", std::process::id())),
        })
    }

    /// The parameters this flight sets on PX4 (its boot environment, `PX4_PARAM_*`): our
    /// rotors' places and moment ratios in its motor order (the QUAD/X order ArduCopter uses
    /// too), the nominal hover thrust, one IMU and one EKF2 instance, offboard without RC.
    pub fn parameters(nominal: &FlightConfig) -> Result<Vec<(String, f64)>> {
        let p = nominal.vehicle_params();
        let r = p.rotors;
        let full = r.thrust_coefficient * r.speed_max_rad_s * r.speed_max_rad_s;
        let hover = p.weight() / (r.layout.count() as f64 * full);
        let map = motor_map(&p)?;
        let mixer = vehicle::mixer::Mixer::new(&p);
        let ratio = r.moment_coefficient / r.thrust_coefficient;
        let mut v: Vec<(String, f64)> = vec![
            ("CA_ROTOR_COUNT".into(), 4.0),
            ("MPC_THR_HOVER".into(), hover),
            // thrust-linear outputs, as our ESC
            ("THR_MDL_FAC".into(), 0.0),
            ("EKF2_MULTI_IMU".into(), 1.0),
            ("SENS_IMU_MODE".into(), 1.0),
            ("COM_RCL_EXCEPT".into(), 4.0),
            ("NAV_DLL_ACT".into(), 0.0),
            ("COM_RC_IN_MODE".into(), 4.0),
        ];
        for (m, &rotor) in map.iter().enumerate() {
            let pos = frd_flu(&mixer.positions()[rotor]);
            let mut w = [0.0; protocol::MAX_ROTORS];
            w[rotor] = 1.0;
            // PX4's KM: positive for a counter-clockwise rotor (negative yaw torque, our z up)
            let ccw = mixer.wrench(&w).1.z < 0.0;
            v.push((format!("CA_ROTOR{m}_PX"), pos.x));
            v.push((format!("CA_ROTOR{m}_PY"), pos.y));
            v.push((format!("CA_ROTOR{m}_KM"), if ccw { ratio } else { -ratio }));
        }
        Ok(v)
    }

    /// Flies `nominal`'s path on `stages`' plant and sensors (resting on the ground below
    /// the path's start), the motor outputs `delay_s` late, as PX4 instance `instance`.
    pub fn fly(
        &self,
        nominal: &FlightConfig,
        stages: config::Stages,
        delay_s: f64,
        instance: u16,
    ) -> Result<Flight> {
        ensure!(
            instance <= MAX_INSTANCE,
            "PX4 instance {instance}: allowed 0 ..= {MAX_INSTANCE} (above, PX4 shares one offboard port among instances)"
        );
        let wall = Instant::now();
        let folder = self.work.join(format!("instance-{instance}"));
        let _ = std::fs::remove_dir_all(&folder);
        std::fs::create_dir_all(&folder)
            .with_context(|| format!("creating {}", folder.display()))?;
        let sim_port = 4560 + instance;
        let listener = TcpListener::bind(("127.0.0.1", sim_port))
            .with_context(|| format!("binding the simulator port 127.0.0.1:{sim_port}"))?;
        listener.set_nonblocking(true)?;
        let gcs_port = 14540 + instance;
        let gcs = UdpSocket::bind(("127.0.0.1", gcs_port))
            .with_context(|| format!("binding the offboard port 127.0.0.1:{gcs_port}"))?;
        gcs.set_nonblocking(true)?;
        let log_path = folder.join("px4.log");
        let log = std::fs::File::create(&log_path)?;
        let mut cmd = Command::new(self.dir.join("bin/px4"));
        cmd.args(["-d", "-i", &instance.to_string()])
            .arg(self.dir.join("etc"))
            .current_dir(&folder)
            .env("PX4_SYS_AUTOSTART", "10016")
            .env_remove("PX4_SIMULATOR")
            .env_remove("PX4_SIM_MODEL")
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log);
        for (n, v) in Self::parameters(nominal)? {
            cmd.env(format!("PX4_PARAM_{n}"), v.to_string());
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("starting {}", self.dir.join("bin/px4").display()))?;
        let _sitl = Sitl(child);
        let why = |what: String| -> anyhow::Error {
            anyhow::anyhow!("{what} (PX4's log: {})", log_path.display())
        };

        // PX4 connects to us
        let stream = loop {
            match listener.accept() {
                Ok((s, _)) => break s,
                Err(_) if wall.elapsed() < CONNECT_TIMEOUT => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                Err(e) => {
                    return Err(why(format!(
                        "PX4 did not connect to 127.0.0.1:{sim_port} within {} s ({e})",
                        CONNECT_TIMEOUT.as_secs()
                    )));
                }
            }
        };
        stream.set_nonblocking(false)?;
        stream.set_nodelay(true)?;
        let (tx, rx) = mpsc::channel::<MavMessage>();
        let mut reader = mavlink::peek_reader::PeekReader::new(stream.try_clone()?);
        std::thread::spawn(move || {
            while let Ok((_, m)) = mavlink::read_v2_msg::<MavMessage, _>(&mut reader) {
                if tx.send(m).is_err() {
                    return;
                }
            }
        });
        let mut out = stream;

        let vp = nominal.vehicle_params();
        let dt = 1.0 / f64::from(FRAME_RATE_HZ);
        let mut physics =
            AutopilotPlant::for_flight(nominal, stages, f64::from(FRAME_RATE_HZ), delay_s)?;
        let mut facts = Facts {
            folder: folder.clone(),
            frame_rate_hz: FRAME_RATE_HZ as u16,
            ..Default::default()
        };
        let trajectory = nominal.trajectory.build();
        let yaw = nominal.trajectory.yaw_rad();
        let start = trajectory.sample(0.0, yaw).pos[0];
        let alt = start.z - GROUND_Z;
        let duration = nominal.simulation.duration_s;
        let k_nominal = vp.rotors.thrust_coefficient;
        let mut records = Vec::new();
        // PX4 SITL's system id is its instance + 1 (MAV_SYS_ID set by its start script)
        let to = Target {
            system: instance as u8 + 1,
            component: 1,
        };
        let mut seq = 0u8;
        let mut peer = None;
        let mut gcs_buf = vec![0u8; 65536];
        let (mut offboard, mut armed) = (false, false);
        let mut heard = Heard::default();
        let (mut next_action, mut next_target) = (1.0, 0.0);
        let mut lockstep = false;
        let mut controls = [0.0f64; 4];
        let mut prev: Option<(f64, [f64; 3])> = None;
        let mut estimate_streamed = false;
        let (mut truth, mut measured) = physics.advance(dt, &[0.0; 4]);
        // the fix where the vehicle rests, as HIL_GPS sends it (degE7, mm): EKF2's origin
        let rest = geodetic(&truth.position);
        let rest = [
            (rest[0] * 1e7).round() / 1e7,
            (rest[1] * 1e7).round() / 1e7,
            (rest[2] * 1e3).round() / 1e3,
        ];
        let origin_ned = Vector3::from(ned_of_geodetic(HOME, rest));
        loop {
            let k = physics.frames();
            let t = physics.time();
            let time_usec = (t * 1e6).round() as u64;
            let mut frame = messages::encode(
                OFFBOARD,
                &hil_sensor(time_usec, &truth, &measured, k % SLOW_EVERY == 0),
            );
            if k % GPS_EVERY == 0 {
                frame.extend(messages::encode(OFFBOARD, &hil_gps(time_usec, &truth)));
            }
            out.write_all(&frame)
                .map_err(|e| why(format!("PX4 closed the simulator link ({e})")))?;
            // lock-step: PX4 answers every HIL_SENSOR with its motor outputs once its mixer
            // runs; before that (its first frames) a frame waits at most BOOT_FRAME
            let deadline = Instant::now() + if lockstep { FRAME_TIMEOUT } else { BOOT_FRAME };
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                match rx.recv_timeout(left) {
                    Ok(MavMessage::HIL_ACTUATOR_CONTROLS(a)) => {
                        lockstep = true;
                        for (c, v) in controls.iter_mut().zip(a.controls) {
                            *c = f64::from(v);
                        }
                        break;
                    }
                    Ok(_) => {}
                    Err(mpsc::RecvTimeoutError::Timeout) if !lockstep => break,
                    Err(e) => {
                        return Err(why(format!(
                            "PX4 sent no motor outputs for {} s at {t:.3} s of its clock ({e})",
                            FRAME_TIMEOUT.as_secs()
                        )));
                    }
                }
            }
            // the ground station, on PX4's offboard link
            while let Ok((n, from)) = gcs.recv_from(&mut gcs_buf) {
                peer = Some(from);
                messages::for_each_with_header(&gcs_buf[..n], |h, m| {
                    if h.system_id != to.system || h.component_id != to.component {
                        return;
                    }
                    match m {
                        MavMessage::HEARTBEAT(hb) => {
                            facts.heartbeats += 1;
                            let s = VehicleStatus::from_px4(hb.base_mode.bits(), hb.custom_mode);
                            offboard = s.offboard;
                            armed = hb.base_mode.bits() & MODE_FLAG_SAFETY_ARMED != 0;
                            if offboard && facts.guided_at_s.is_none() {
                                facts.guided_at_s = Some(t);
                            }
                            if armed && facts.armed_at_s.is_none() {
                                facts.armed_at_s = Some(t);
                            }
                        }
                        other => {
                            heard.take(other, t, &mut facts);
                        }
                    }
                });
            }
            let mut send = |msg: &MavMessage| -> Result<()> {
                if let Some(p) = peer {
                    let h = MavHeader {
                        sequence: seq,
                        ..OFFBOARD
                    };
                    seq = seq.wrapping_add(1);
                    gcs.send_to(&messages::encode(h, msg), p)?;
                }
                Ok(())
            };
            heard.compare(
                HOME,
                prev,
                nominal.summary.window_s,
                PATH_START_S,
                &mut facts,
            );
            // every decision on PX4's clock, as little as possible on what was heard when (its
            // replies reach us on the wall clock): setpoints from 1 s, OFFBOARD from 3 s,
            // arming from 6 s, once a second until its heartbeat says so
            if t >= next_action {
                next_action = (t + 1.0).floor();
                send(&messages::heartbeat())?;
                if heard.origin.is_none() {
                    send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                        param1: GPS_GLOBAL_ORIGIN,
                        command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
                        target_system: to.system,
                        target_component: to.component,
                        ..Default::default()
                    }))?;
                } else if !estimate_streamed {
                    estimate_streamed = true;
                    send(&messages::set_message_interval(
                        to,
                        32,
                        (1e6 / TARGET_RATE_HZ) as f32,
                    ))?;
                }
                if t >= OFFBOARD_AT_S && !offboard {
                    send(&messages::set_offboard(to, Autopilot::Px4, true))?;
                }
                if t >= ARM_AT_S && !armed {
                    send(&messages::arm(to))?;
                }
            }
            let tau = t - PATH_START_S;
            if t >= TARGETS_FROM_S && t >= next_target {
                next_target = t + 1.0 / TARGET_RATE_HZ;
                // LOCAL_NED is from EKF2's origin: the fix of where the vehicle rests
                let target = target(&trajectory, tau, yaw, &origin_ned);
                send(&messages::set_position_target(
                    &target,
                    to,
                    (t * 1e3) as u32,
                ))?;
                facts.position_targets += 1;
            }
            if let Some(o) = heard.origin
                && facts.origin_ned_m.is_none()
            {
                let heard = Vector3::from(ned_of_geodetic(HOME, o));
                facts.origin_ned_m = Some(heard.into());
                if (heard - origin_ned).norm() > ORIGIN_TOLERANCE_M {
                    return Err(why(format!(
                        "PX4's EKF2 origin is {heard:?} m NED from home, not the rest fix {origin_ned:?} m the setpoints are sent from"
                    )));
                }
            }
            if tau >= -1e-9 && records.is_empty() {
                let off = (Vector3::from(truth.position) - start).norm();
                let lifted = truth.position[2] > GROUND_Z + 0.8 * alt;
                if !(armed && offboard && lifted && off <= START_TOLERANCE_M) {
                    let what = format!(
                        "at {PATH_START_S} s of PX4's clock the vehicle was not hovering at the path's start: {off:.2} m from it (allowed {START_TOLERANCE_M}), offboard {offboard}, armed {armed}, EKF origin {}; PX4's last messages: [{}]",
                        if heard.origin.is_some() {
                            "set"
                        } else {
                            "not set"
                        },
                        facts
                            .status_texts
                            .iter()
                            .cloned()
                            .collect::<Vec<_>>()
                            .join("; ")
                    );
                    if !armed {
                        return Err(why(what));
                    }
                    facts.failure = Some(what);
                    break;
                }
            }
            if tau >= -1e-9 {
                let r = trajectory.sample(tau, yaw);
                records.push(path_record(&physics, tau, r.pos[0], k_nominal));
            }
            let diverged = !truth.position.iter().all(|x| x.is_finite());
            if diverged || tau >= duration {
                break;
            }
            prev = Some((t, truth.position));
            (truth, measured) = physics.advance(dt, &controls);
        }
        facts.frames = physics.frames();
        facts.sim_s = physics.time();
        facts.wall_s = wall.elapsed().as_secs_f64();
        Ok(Flight {
            log: FlightLog {
                records,
                rotors: vp.rotors.layout.count(),
            },
            facts,
        })
    }

    /// Flies run `draw` as instance `instance` (its rotor loss at its time on the path's clock).
    pub fn fly_draw(
        &self,
        nominal: &FlightConfig,
        draw: &Draw,
        u: &Uncertainty,
        instance: u16,
    ) -> Result<Flight> {
        let (stages, delay_s) = drawn_on_the_ground(nominal, draw, u, PATH_START_S);
        self.fly(nominal, stages, delay_s, instance)
    }
}

impl External for Px4Sitl {
    fn fly(
        &self,
        nominal: &FlightConfig,
        draw: &Draw,
        u: &Uncertainty,
        _run: usize,
    ) -> Result<Outcome> {
        campaign_flight("px4", nominal, self.base_instance, |i| {
            self.fly_draw(nominal, draw, u, i)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_atmosphere_and_the_field_are_their_closed_forms() {
        let (p0, t0) = atmosphere(0.0);
        assert!((p0 - 1013.25).abs() < 1e-9 && (t0 - 15.0).abs() < 1e-9);
        // ISA at 1000 m: 898.76 hPa, 8.5 °C
        let (p, t) = atmosphere(1000.0);
        assert!(
            (p - 898.76).abs() < 0.05 && (t - 8.5).abs() < 1e-9,
            "{p} {t}"
        );
        let b = field_ned();
        assert!((b.norm() - FIELD[2]).abs() < 1e-12);
        // declination: east of north; inclination: below the horizontal
        assert!((b.y.atan2(b.x).to_degrees() - FIELD[0]).abs() < 1e-9);
        assert!((b.z.atan2(b.x.hypot(b.y)).to_degrees() - FIELD[1]).abs() < 1e-9);
    }

    #[test]
    fn geodetic_is_the_inverse_of_the_tangent_plane() {
        let p = [123.0, -45.0, 7.0];
        let g = geodetic(&p);
        let ned = ned_of_geodetic(HOME, g);
        // NED from home of our ENU point
        assert!((ned[0] - p[1]).abs() < 1e-6 && (ned[1] - p[0]).abs() < 1e-6);
        assert!((ned[2] + p[2]).abs() < 1e-9);
    }
}
