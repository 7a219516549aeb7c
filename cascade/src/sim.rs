//! Offline, deterministic, in-process simulator.
//!
//! Each control cycle k at t_k = k/rate: the plant publishes its sample, the estimator, outer
//! loop and inner loop step in order, and the command is held (zero-order hold) over the
//! period's RK4 sub-steps. With `controller.continuous`, the same stage functions are instead
//! evaluated inside every RK4 stage — the continuous-time closed loop of the paper's analysis.

use config::{FlightConfig, Stages};
use protocol::{ActuatorCommand, AttitudeSetpoint, PlantSample, StateEstimate};
use std::time::Instant;

/// Everything exchanged in one control cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Record {
    /// Plant sample at t_k.
    pub plant: PlantSample,
    /// Estimate.
    pub estimate: StateEstimate,
    /// Outer-loop setpoint.
    pub setpoint: AttitudeSetpoint,
    /// Inner-loop command.
    pub command: ActuatorCommand,
    /// Wall-clock compute time of estimator + outer + inner loop, ns (not deterministic).
    pub compute_ns: u64,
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
    let Stages {
        mut plant,
        mut estimator,
        mut outer,
        mut inner,
    } = cfg.build();
    let cycles = cfg.cycles();
    let schedule = cfg.schedule();
    let h = schedule.step_s();
    let rotors = cfg.rotor_count();
    let mut records = Vec::with_capacity(cycles as usize + 1);
    for k in 0..=cycles {
        let sample = schedule.sample(&plant, k);
        let start = Instant::now();
        let estimate = estimator.step(&sample);
        let setpoint = outer.step(&estimate);
        let command = inner.step(&estimate, &setpoint);
        let compute_ns = start.elapsed().as_nanos() as u64;
        records.push(Record {
            plant: sample,
            estimate,
            setpoint,
            command,
            compute_ns,
        });
        if k == cycles {
            break;
        }
        if cfg.controller.continuous {
            for _ in 0..schedule.substeps {
                plant.advance(h, k, &mut |s| {
                    let e = estimator.evaluate(s);
                    inner.evaluate(&e, &outer.evaluate(&e))
                });
            }
        } else {
            schedule.hold(&mut plant, k, &command);
        }
    }
    FlightLog { records, rotors }
}
