//! Offline, deterministic, in-process simulator.
//!
//! Each control cycle k at t_k = k/rate: the plant publishes its true state and its sensors'
//! sample, the estimator, outer loop and inner loop step in order, and the command is held (zero-order hold) over the
//! period's RK4 sub-steps. With `controller.continuous`, the same stage functions are instead
//! evaluated inside every RK4 stage — the continuous-time closed loop of the paper's analysis.

use config::{FlightConfig, Stages};
use protocol::{ActuatorCommand, AttitudeSetpoint, PlantSample, SensorSample, StateEstimate};
use std::time::Instant;

/// Everything exchanged in one control cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Record {
    /// True state at t_k.
    pub plant: PlantSample,
    /// Sensor sample at t_k.
    pub sensors: SensorSample,
    /// Estimate.
    pub estimate: StateEstimate,
    /// Outer-loop setpoint.
    pub setpoint: AttitudeSetpoint,
    /// Inner-loop command.
    pub command: ActuatorCommand,
    /// Wall-clock compute time of estimator + outer + inner loop, ns (not deterministic).
    pub compute_ns: u64,
    /// Which samples the record holds, [`present`] bits (a pipeline flight with a failed stage
    /// logs cycles without its samples; the simulator has all).
    pub present: u8,
}

/// Bits of [`Record::present`].
pub mod present {
    use protocol::Channel;
    use protocol::topology::present_bit;
    /// The true state.
    pub const TRUTH: u8 = present_bit(Channel::Truth);
    /// The sensor sample.
    pub const SENSORS: u8 = present_bit(Channel::Sensors);
    /// The estimate.
    pub const ESTIMATE: u8 = present_bit(Channel::State);
    /// The setpoint.
    pub const SETPOINT: u8 = present_bit(Channel::Setpoint);
    /// The command.
    pub const COMMAND: u8 = present_bit(Channel::Command);
    /// All five.
    pub const ALL: u8 = protocol::topology::ALL_PRESENT;
}

impl Record {
    /// True when the record holds every sample of its cycle.
    pub fn complete(&self) -> bool {
        self.present == present::ALL
    }
}

/// The records of a flight, one per control cycle (t = 0 … duration inclusive).
#[derive(Clone, Debug)]
pub struct FlightLog {
    /// Records.
    pub records: Vec<Record>,
    /// Number of rotors (0 on the reduced plant).
    pub rotors: usize,
}

/// Runs the flight of `cfg`.
pub fn simulate(cfg: &FlightConfig) -> FlightLog {
    simulate_stages(cfg, cfg.build(), |_, _| {})
}

/// Runs the flight of `cfg` with `stages` (built from it, perhaps changed), calling `observe`
/// with each cycle's record and the stages after it (tests read the filter's covariance so).
pub fn simulate_stages(
    cfg: &FlightConfig,
    stages: Stages,
    observe: impl FnMut(&Record, &Stages),
) -> FlightLog {
    simulate_delayed(cfg, stages, 0, observe)
}

/// [`simulate_stages`] with the commands reaching the rotors `delay_cycles` control periods
/// late (a transport or ESC latency the controllers do not know; the first command is held
/// until the delayed ones arrive). Zero-order hold only.
pub fn simulate_delayed(
    cfg: &FlightConfig,
    stages: Stages,
    delay_cycles: usize,
    mut observe: impl FnMut(&Record, &Stages),
) -> FlightLog {
    assert!(
        delay_cycles == 0 || !cfg.controller.continuous,
        "a command delay needs the zero-order hold"
    );
    let mut st = stages;
    let mut queue = std::collections::VecDeque::with_capacity(delay_cycles + 1);
    let cycles = cfg.cycles();
    let schedule = cfg.schedule();
    let h = schedule.step_s();
    let rotors = cfg.rotor_count();
    let mut records = Vec::with_capacity(cycles as usize + 1);
    for k in 0..=cycles {
        let (sample, measured) = schedule.sense(&mut st.plant, &mut st.sensors, k);
        let start = Instant::now();
        let estimate = st.estimator.step(&sample, &measured);
        let setpoint = st.outer.step(&estimate);
        let command = st.inner.step(&estimate, &setpoint);
        let compute_ns = start.elapsed().as_nanos() as u64;
        records.push(Record {
            plant: sample,
            sensors: measured,
            estimate,
            setpoint,
            command,
            compute_ns,
            present: present::ALL,
        });
        observe(records.last().expect("just pushed"), &st);
        if k == cycles {
            break;
        }
        if cfg.controller.continuous {
            let Stages {
                plant,
                estimator,
                outer,
                inner,
                ..
            } = &mut st;
            for _ in 0..schedule.substeps {
                plant.advance(h, k, &mut |s| {
                    // continuous configs fly on truth (the config refuses a filter)
                    let e = estimator.evaluate(s, &measured);
                    inner.evaluate(&e, &outer.evaluate(&e))
                });
            }
        } else {
            queue.push_back(command);
            let applied = if queue.len() > delay_cycles {
                queue.pop_front().expect("not empty")
            } else {
                queue[0]
            };
            schedule.hold(&mut st.plant, k, &applied);
        }
    }
    FlightLog { records, rotors }
}
