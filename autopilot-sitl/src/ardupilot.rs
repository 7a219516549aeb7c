//! ArduCopter flying our plant: the shell around [`AutopilotPlant`] that starts a real
//! `arducopter` SITL (`ARDUPILOT_SITL_DIR`) with `--model JSON`, answers its servo frames in
//! lock-step, and flies the path as a ground station would — GUIDED, arm, NAV_TAKEOFF, then
//! our reference as SET_POSITION_TARGET_LOCAL_NED — so that ArduCopter's whole stack (EKF3 on
//! the GPS, barometer and compass it synthesises from our state; its position, attitude and
//! rate controllers) flies the same vehicle, path and window as our controllers.
//!
//! Ports of SITL instance I: physics UDP 9002+10I (we bind, ArduPilot sends from an
//! ephemeral port, we answer it), MAVLink UDP 14550+10I (ArduPilot's SERIAL1 sends to it),
//! and ArduPilot's own SERIAL0 TCP 5760+10I, which nothing uses here.

use crate::json::{Servos, State};
use crate::physics::{AutopilotPlant, Esc};
use crate::station::{Heard, target};
use analysis::campaign::{Draw, External, Outcome, Uncertainty, drawn_stages, outcome};
use analysis::sim::{FlightLog, Record, present};
use anyhow::{Context, Result, bail, ensure};
use config::FlightConfig;
use mavlink::MavHeader;
use mavlink::common::{COMMAND_LONG_DATA, MavCmd, MavMessage, MavResult};
use mavlink_bridge::messages::{self, Target};
use mavlink_bridge::offboard::{ARDUCOPTER_MODE_GUIDED, Autopilot, MODE_FLAG_SAFETY_ARMED};
use mavlink_bridge::setpoint::ned_of_geodetic;
use nalgebra::Vector3;
use protocol::{ActuatorCommand, AttitudeSetpoint, flags};
use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Where SITL puts home (lat, lon in degrees, altitude m AMSL): ArduPilot's own default
/// (CMAC, Canberra); our world origin, its ground at our z = 0.
pub const HOME: [f64; 3] = [-35.363261, 149.165230, 584.0];
/// Our ground plane, m (z up).
pub const GROUND_Z: f64 = 0.0;
/// ArduCopter's physics rate, Hz (SIM_RATE_HZ, its default).
pub const FRAME_RATE_HZ: u16 = 1200;
/// Physics time at which the path starts, s: ArduCopter's EKF3 uses the GPS 41 s into the
/// physics (measured here; 42–50 s on its own SITL physics, ../shared/ardupilot-sitl/README.md),
/// GUIDED arms only then (42 s), and the take-off to the path's start at 2 m takes ~4 s more.
pub const PATH_START_S: f64 = 60.0;
/// The vehicle must hover within this of the path's start when the path starts, m.
pub const START_TOLERANCE_M: f64 = 0.5;
/// Position targets per second of physics time (ArduCopter's GUIDED runs its position
/// controller at 400 Hz on the latest target; 50 Hz is what a ground station's offboard
/// script sends).
pub const TARGET_RATE_HZ: f64 = 50.0;
/// No servo frame for this long (wall clock): ArduCopter is gone or hung.
pub const FRAME_TIMEOUT: Duration = Duration::from_secs(10);
/// Our MAVLink identity: a ground station.
const GCS: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};

/// An ArduCopter SITL build and how it is run.
#[derive(Clone, Debug)]
pub struct ArduPilotSitl {
    /// The build: `bin/arducopter` and `share/copter.parm` (`ARDUPILOT_SITL_DIR`).
    pub dir: PathBuf,
    /// The first SITL instance (`-I`); the campaign's threads take the next ones.
    pub base_instance: u16,
    /// `--speedup`: how much faster than real time ArduPilot may run (lock-step: our plant
    /// answers each frame at once).
    pub speedup: u32,
    /// Where each instance's folder (parameters, eeprom, log) goes.
    pub work: PathBuf,
}

/// What a flight on ArduCopter showed besides the log.
#[derive(Clone, Debug, Default)]
pub struct Facts {
    /// Physics frames answered.
    pub frames: u64,
    /// The frame rate ArduCopter ran at, Hz.
    pub frame_rate_hz: u16,
    /// Wall-clock time of the flight, s.
    pub wall_s: f64,
    /// Physics time flown, s.
    pub sim_s: f64,
    /// Physics time of the first HEARTBEAT in GUIDED, of arming and of the take-off's
    /// acceptance, s.
    pub guided_at_s: Option<f64>,
    /// See `guided_at_s`.
    pub armed_at_s: Option<f64>,
    /// See `guided_at_s`.
    pub takeoff_at_s: Option<f64>,
    /// The EKF origin from home, NED, m (GPS_GLOBAL_ORIGIN).
    pub origin_ned_m: Option<[f64; 3]>,
    /// HEARTBEATs heard.
    pub heartbeats: u64,
    /// Position targets sent.
    pub position_targets: u64,
    /// ArduCopter's own estimate (EKF3's LOCAL_POSITION_NED, from its origin) against our
    /// plant's truth over the summary's window: Σ‖e‖², and the samples.
    pub estimate_error_sq_m2: f64,
    /// See `estimate_error_sq_m2`.
    pub estimate_samples: u64,
    /// Why the flight ended before its path: armed, yet not hovering at the path's start
    /// when it began (a vehicle the autopilot could not take off with; the campaign counts it
    /// lost). None: the path was flown.
    pub failure: Option<String>,
    /// ArduCopter's last STATUSTEXTs.
    pub status_texts: VecDeque<String>,
    /// The instance's folder (its log: `arducopter.log`).
    pub folder: PathBuf,
}

impl Facts {
    /// RMS of ArduCopter's estimate against the truth over the window, m (NaN: none heard).
    pub fn estimate_rms_m(&self) -> f64 {
        (self.estimate_error_sq_m2 / self.estimate_samples as f64).sqrt()
    }
}

/// A flight: the log on the path's clock (τ = 0 at the path's start) and the facts.
pub struct Flight {
    /// One record per physics frame over [0, duration].
    pub log: FlightLog,
    /// What the flight showed.
    pub facts: Facts,
}

/// One record of the path's log at path time `tau`: the truth, the reference position, the
/// rotor commands of the autopilot's last motor outputs and their thrust on the nominal
/// rotors (what the autopilot asked for, as our controllers' setpoint thrust is), flagged
/// ROTOR_SATURATED when a motor output was at a limit.
pub(crate) fn path_record(
    physics: &AutopilotPlant,
    tau: f64,
    reference: Vector3<f64>,
    k_nominal: f64,
) -> Record {
    let (w, at_limit) = physics.commanded();
    let thrust: f64 = w.iter().map(|w| k_nominal * w * w).sum();
    let mut plant = physics.truth();
    plant.header.t = tau;
    Record {
        plant,
        setpoint: AttitudeSetpoint {
            position_d: reference.into(),
            thrust,
            ..Default::default()
        },
        command: ActuatorCommand {
            header: protocol::Header {
                flags: if at_limit { flags::ROTOR_SATURATED } else { 0 },
                ..Default::default()
            },
            force_body: [0.0, 0.0, thrust],
            rotor_speeds: w,
            ..Default::default()
        },
        present: present::ALL,
        ..Default::default()
    }
}

/// The child autopilot, killed when dropped (a JSON arducopter waiting for a reply never
/// acts on SIGTERM, ../shared/ardupilot-sitl/README.md; a lock-step PX4 waits likewise).
pub(crate) struct Sitl(pub(crate) Child);

impl Drop for Sitl {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The ground station's side of a flight.
struct Gcs {
    sock: UdpSocket,
    peer: Option<SocketAddr>,
    to: Target,
    seq: u8,
    mode: Option<u32>,
    armed: bool,
    status: u8,
    takeoff_accepted: bool,
    next_action_s: f64,
    next_target_s: f64,
    estimate_streamed: bool,
    heard: Heard,
    buf: Vec<u8>,
}

/// MAV_STATE_STANDBY: booted, ready for commands (a DO_SET_MODE before it is lost).
const STANDBY: u8 = 3;
/// GPS_GLOBAL_ORIGIN's message id.
const GPS_GLOBAL_ORIGIN: f32 = 49.0;
/// LOCAL_POSITION_NED's message id.
const LOCAL_POSITION_NED: u32 = 32;

impl Gcs {
    fn send(&mut self, msg: &MavMessage) -> Result<()> {
        let Some(peer) = self.peer else {
            return Ok(());
        };
        let h = MavHeader {
            sequence: self.seq,
            ..GCS
        };
        self.seq = self.seq.wrapping_add(1);
        self.sock
            .send_to(&messages::encode(h, msg), peer)
            .context("sending to ArduCopter's MAVLink port")?;
        Ok(())
    }

    /// Takes what ArduCopter sent since the last call.
    fn poll(&mut self, t: f64, facts: &mut Facts) {
        loop {
            let (n, from) = match self.sock.recv_from(&mut self.buf) {
                Ok(x) => x,
                Err(_) => return,
            };
            self.peer = Some(from);
            let bytes = self.buf[..n].to_vec();
            messages::for_each_with_header(&bytes, |h, m| {
                if h.system_id != self.to.system {
                    return;
                }
                match m {
                    MavMessage::HEARTBEAT(hb) if h.component_id == self.to.component => {
                        facts.heartbeats += 1;
                        self.mode = Some(hb.custom_mode);
                        self.armed = hb.base_mode.bits() & MODE_FLAG_SAFETY_ARMED != 0;
                        self.status = hb.system_status as u8;
                        if hb.custom_mode == ARDUCOPTER_MODE_GUIDED && facts.guided_at_s.is_none() {
                            facts.guided_at_s = Some(t);
                        }
                        if self.armed && facts.armed_at_s.is_none() {
                            facts.armed_at_s = Some(t);
                        }
                    }
                    MavMessage::COMMAND_ACK(a)
                        if a.command == MavCmd::MAV_CMD_NAV_TAKEOFF
                            && a.result == MavResult::MAV_RESULT_ACCEPTED =>
                    {
                        self.takeoff_accepted = true;
                        facts.takeoff_at_s.get_or_insert(t);
                    }
                    other => {
                        self.heard.take(other, t, facts);
                    }
                }
            });
        }
    }

    /// Once a second of physics time: the next step of the handshake (GUIDED, the EKF
    /// origin, arm, take off to `alt_m`).
    fn act(&mut self, t: f64, alt_m: f64) -> Result<()> {
        if t < self.next_action_s {
            return Ok(());
        }
        self.next_action_s = t + 1.0;
        self.send(&messages::heartbeat())?;
        if self.status < STANDBY {
            return Ok(());
        }
        if self.mode != Some(ARDUCOPTER_MODE_GUIDED) {
            return self.send(&messages::set_offboard(self.to, Autopilot::ArduPilot, true));
        }
        if self.heard.origin.is_none() {
            self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: GPS_GLOBAL_ORIGIN,
                command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
                target_system: self.to.system,
                target_component: self.to.component,
                ..Default::default()
            }))?;
        }
        if self.heard.origin.is_some() && !self.estimate_streamed {
            // EKF3's position at the rate of the targets, to compare with the truth
            self.estimate_streamed = true;
            self.send(&messages::set_message_interval(
                self.to,
                LOCAL_POSITION_NED,
                (1e6 / TARGET_RATE_HZ) as f32,
            ))?;
        }
        if !self.armed {
            return self.send(&messages::arm(self.to));
        }
        if !self.takeoff_accepted {
            return self.send(&messages::takeoff(self.to, alt_m as f32));
        }
        Ok(())
    }
}

impl ArduPilotSitl {
    /// The build named by `ARDUPILOT_SITL_DIR`, instances from 20 (clear of the instances 0
    /// and 1 a hand-started SITL takes), 100× real time at most, folders under the system's
    /// temporary directory.
    pub fn from_env() -> Result<Self> {
        let dir = std::env::var_os("ARDUPILOT_SITL_DIR").map(PathBuf::from);
        let Some(dir) = dir else {
            bail!(
                "no ArduPilot SITL build: set ARDUPILOT_SITL_DIR to a folder with bin/arducopter and share/copter.parm (docs/ardupilot.md)"
            );
        };
        Self::new(dir)
    }

    /// The build in `dir`.
    pub fn new(dir: PathBuf) -> Result<Self> {
        for f in ["bin/arducopter", "share/copter.parm"] {
            ensure!(
                dir.join(f).is_file(),
                "ARDUPILOT_SITL_DIR = {}: no {f} in it (a folder with bin/arducopter and share/copter.parm)",
                dir.display()
            );
        }
        Ok(Self {
            dir,
            base_instance: 20,
            speedup: 100,
            work: std::env::temp_dir().join(format!("cascade-ardupilot-{}", std::process::id())),
        })
    }

    /// The parameters this flight sets on ArduCopter: its frame (QUAD/X), the ESC model
    /// ([`Esc::parameters`]) at the nominal vehicle's hover thrust, the physics rate.
    pub fn parameters(nominal: &FlightConfig) -> Vec<(&'static str, f64)> {
        let p = nominal.vehicle_params();
        let r = p.rotors;
        let full = r.thrust_coefficient * r.speed_max_rad_s * r.speed_max_rad_s;
        let hover = p.weight() / (r.layout.count() as f64 * full);
        let mut v = vec![
            ("FRAME_CLASS", 1.0),
            ("FRAME_TYPE", 1.0),
            ("SIM_RATE_HZ", f64::from(FRAME_RATE_HZ)),
        ];
        v.extend(Esc::ardupilot_defaults(r.speed_max_rad_s).parameters(hover));
        v
    }

    /// Flies `nominal`'s path (its duration, window and reference) on `stages`' plant and
    /// sensors (resting on the ground below the path's start), the motor outputs
    /// `delay_s` late, as SITL instance `instance`.
    pub fn fly(
        &self,
        nominal: &FlightConfig,
        stages: config::Stages,
        delay_s: f64,
        instance: u16,
    ) -> Result<Flight> {
        let wall = Instant::now();
        let folder = self.work.join(format!("instance-{instance}"));
        let _ = std::fs::remove_dir_all(&folder);
        std::fs::create_dir_all(&folder)
            .with_context(|| format!("creating {}", folder.display()))?;
        let parm = folder.join("cascade.parm");
        let text: String = Self::parameters(nominal)
            .iter()
            .map(|(n, v)| format!("{n} {v}\n"))
            .collect();
        std::fs::write(&parm, text).with_context(|| format!("writing {}", parm.display()))?;

        let port = |base: u16| base + 10 * instance;
        let physics_sock = UdpSocket::bind(("127.0.0.1", port(9002)))
            .with_context(|| format!("binding the physics port 127.0.0.1:{}", port(9002)))?;
        physics_sock.set_read_timeout(Some(FRAME_TIMEOUT))?;
        let gcs_sock = UdpSocket::bind(("127.0.0.1", port(14550)))
            .with_context(|| format!("binding the MAVLink port 127.0.0.1:{}", port(14550)))?;
        gcs_sock.set_nonblocking(true)?;
        let log_path = folder.join("arducopter.log");
        let log = std::fs::File::create(&log_path)?;
        let defaults = format!(
            "{},{}",
            self.dir.join("share/copter.parm").display(),
            parm.display()
        );
        let home = format!("{},{},{},0", HOME[0], HOME[1], HOME[2]);
        let child = Command::new(self.dir.join("bin/arducopter"))
            .args(["--model", "JSON:127.0.0.1", "--speedup"])
            .arg(self.speedup.to_string())
            .args(["--defaults", &defaults, "-I", &instance.to_string()])
            .args(["--home", &home, "--serial0", "tcp:0", "--serial1"])
            .arg(format!("udpclient:127.0.0.1:{}", port(14550)))
            .current_dir(&folder)
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting {}", self.dir.join("bin/arducopter").display()))?;
        let _sitl = Sitl(child);

        let vp = nominal.vehicle_params();
        let mut physics =
            AutopilotPlant::for_flight(nominal, stages, f64::from(FRAME_RATE_HZ), delay_s)?;
        let mut gcs = Gcs {
            sock: gcs_sock,
            peer: None,
            to: Target {
                system: 1,
                component: 1,
            },
            seq: 0,
            mode: None,
            armed: false,
            status: 0,
            takeoff_accepted: false,
            next_action_s: 0.0,
            next_target_s: 0.0,
            estimate_streamed: false,
            heard: Heard::default(),
            buf: vec![0; 65536],
        };
        let mut facts = Facts {
            folder: folder.clone(),
            ..Default::default()
        };
        let trajectory = nominal.trajectory.build();
        let yaw = nominal.trajectory.yaw_rad();
        let start = trajectory.sample(0.0, yaw).pos[0];
        let alt = start.z - GROUND_Z;
        let duration = nominal.simulation.duration_s;
        let k_nominal = vp.rotors.thrust_coefficient;
        let mut records = Vec::with_capacity((duration * f64::from(FRAME_RATE_HZ)) as usize + 2);
        let mut buf = [0u8; 512];
        let mut reply = String::with_capacity(512);
        let mut last_count: Option<u32> = None;
        let mut prev: Option<(f64, [f64; 3])> = None;
        let why = |facts: &Facts, what: String| -> anyhow::Error {
            anyhow::anyhow!(
                "{what} (ArduCopter's last messages: [{}]; its log: {})",
                facts
                    .status_texts
                    .iter()
                    .cloned()
                    .collect::<Vec<_>>()
                    .join("; "),
                log_path.display()
            )
        };
        loop {
            let (n, from) = physics_sock.recv_from(&mut buf).map_err(|e| {
                why(
                    &facts,
                    format!(
                        "arducopter sent no servo frame for {} s ({e})",
                        FRAME_TIMEOUT.as_secs()
                    ),
                )
            })?;
            let servos = Servos::parse(&buf[..n]).map_err(|e| why(&facts, e.to_string()))?;
            if let Some(c) = last_count
                && servos.frame_count < c
            {
                return Err(why(
                    &facts,
                    format!(
                        "arducopter restarted (frame_count {c} then {})",
                        servos.frame_count
                    ),
                ));
            }
            if last_count.is_none() {
                ensure!(
                    servos.frame_rate_hz == FRAME_RATE_HZ,
                    "arducopter runs its physics at {} Hz, SIM_RATE_HZ {FRAME_RATE_HZ} was set",
                    servos.frame_rate_hz
                );
            }
            last_count = Some(servos.frame_count);
            let state: State = *physics.step(&servos);
            let t = physics.time();
            let tau = t - PATH_START_S;
            let diverged = !state.is_finite();
            // the ground station's turn comes while ArduCopter waits for this frame's reply:
            // what it sent before its servo packet is in our socket (loopback delivers at
            // once), and what we send is in its socket before it runs on, so both sides see
            // each other at the same frame in every run (lock-step for the MAVLink too)
            gcs.poll(t, &mut facts);
            gcs.act(t, alt)?;
            // ArduCopter's estimate was made on the state it had: the previous frame's
            gcs.heard.compare(
                HOME,
                prev,
                nominal.summary.window_s,
                PATH_START_S,
                &mut facts,
            );
            let truth = physics.truth();
            prev = Some((t, truth.position));
            let lifted = truth.position[2] > GROUND_Z + 0.8 * alt;
            if tau >= -1e-9 && records.is_empty() {
                // the path starts: ArduCopter must be hovering at its start
                let off = (Vector3::from(truth.position) - start).norm();
                if !(gcs.takeoff_accepted && lifted && off <= START_TOLERANCE_M) {
                    let what = format!(
                        "at {PATH_START_S} s of physics time ArduCopter was not hovering at the path's start: {off:.2} m from it (allowed {START_TOLERANCE_M}), mode {:?}, armed {}, take-off accepted {}, EKF origin {}",
                        gcs.mode,
                        gcs.armed,
                        gcs.takeoff_accepted,
                        if gcs.heard.origin.is_some() {
                            "set"
                        } else {
                            "not set"
                        }
                    );
                    if !gcs.armed {
                        return Err(why(&facts, what));
                    }
                    facts.failure = Some(what);
                    break;
                }
            }
            if gcs.takeoff_accepted
                && lifted
                && t >= gcs.next_target_s
                && let Some(origin) = gcs.heard.origin
            {
                gcs.next_target_s = t + 1.0 / TARGET_RATE_HZ;
                // LOCAL_NED is from the EKF origin; our world (and the JSON position) from home
                let o = Vector3::from(ned_of_geodetic(HOME, origin));
                facts.origin_ned_m = Some(o.into());
                let target = target(&trajectory, tau, yaw, &o);
                gcs.send(&messages::set_position_target(
                    &target,
                    gcs.to,
                    (t * 1e3) as u32,
                ))?;
                facts.position_targets += 1;
            }
            if tau >= -1e-9 {
                let r = trajectory.sample(tau, yaw);
                records.push(path_record(&physics, tau, r.pos[0], k_nominal));
            }
            if diverged || tau >= duration {
                break;
            }
            state.write(&mut reply);
            physics_sock.send_to(reply.as_bytes(), from)?;
        }
        facts.frames = physics.frames();
        facts.frame_rate_hz = FRAME_RATE_HZ;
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

    /// `nominal` moved to the ground below its start, for [`drawn_stages`].
    pub fn on_the_ground(nominal: &FlightConfig) -> FlightConfig {
        let mut g = nominal.clone();
        g.plant.initial.position_m[2] = GROUND_Z;
        g.plant.initial.velocity_m_s = [0.0; 3];
        g
    }

    /// Flies run `draw` as instance `instance`; the draw's rotor loss happens at its time on
    /// the path's clock.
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

    /// Where the flights' folders go.
    pub fn work(&self) -> &Path {
        &self.work
    }
}

impl External for ArduPilotSitl {
    fn fly(
        &self,
        nominal: &FlightConfig,
        draw: &Draw,
        u: &Uncertainty,
        _run: usize,
    ) -> Result<Outcome> {
        campaign_flight("ardupilot", nominal, self.base_instance, |i| {
            self.fly_draw(nominal, draw, u, i)
        })
    }
}

/// `draw`'s stages for an autopilot whose path starts at `path_start_s` of its clock: the
/// vehicle on the ground below the path's start, the draw's rotor loss at its time on the
/// path's clock; and the draw's command delay, s.
pub(crate) fn drawn_on_the_ground(
    nominal: &FlightConfig,
    draw: &Draw,
    u: &Uncertainty,
    path_start_s: f64,
) -> (config::Stages, f64) {
    let mut d = draw.clone();
    if let Some(l) = &mut d.rotor_loss {
        l.2 += path_start_s;
    }
    let stages = drawn_stages(&ArduPilotSitl::on_the_ground(nominal), &d, u);
    (
        stages,
        draw.delay_cycles as f64 / nominal.controller.rate_hz,
    )
}

/// One campaign flight of autopilot `name`: SITL instance `base` + the campaign thread's index
/// (its own ports and folder); a SITL that did not start or arm is not a lost run, so it is
/// flown once more, then an error.
pub(crate) fn campaign_flight(
    name: &str,
    nominal: &FlightConfig,
    base: u16,
    fly: impl Fn(u16) -> Result<Flight>,
) -> Result<Outcome> {
    let instance = base + rayon::current_thread_index().unwrap_or(0) as u16;
    let f = fly(instance).or_else(|_| fly(instance))?;
    Ok(outcome(name, nominal, &f.log))
}
