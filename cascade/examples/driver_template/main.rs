//! The template of a replacement stage (a hardware driver): copy this folder, keep `main`,
//! replace the marked part with your device's I/O.
//!
//! This one takes the estimator's place the way a motion-capture system would: it reads the
//! vehicle's pose (here the plant's truth channel stands in for the mocap stream) and publishes
//! the `StateEstimate` the controllers fly on. Swap it in by editing only the config:
//!
//! ```toml
//! [stages.estimator]
//! executable = "target/release/examples/driver_template"
//! args = ["--source", "vicon://192.168.1.10"]
//! ```
//!
//! The supervisor starts it with the arguments every stage gets (`--config F --domain D`,
//! `--lockstep`, `--duration S`, `--out DIR`, `--inject FAULT`: `runtime::StageArgs`) followed
//! by `args`. The stage is the [`Stage`] below: its math, and nothing else. The runtime's
//! `run_one_input` owns the loop and does what the contract (docs/stages.md) asks: beats READY
//! then RUNNING, validates every input, answers lock-step evaluations, counts sequence gaps and
//! flags the output STALE_INPUT after one, numbers the outputs, stamps the timing fields and
//! the stage id, never publishes a
//! non-finite value, applies `--inject` faults, ends on the flight's last cycle or on SIGTERM.

use anyhow::Result;
use cascade::pipeline::{StageArgs, load_config, wait_policy};
use clap::Parser;
use protocol::Channel;
use protocol::{PlantSample, Stage, StageId, StateEstimate};
use runtime::stage::{OneInput, run_one_input};
use runtime::transport::Iceoryx2;
use runtime::{Exit, StageProcess};

/// The stage's command line: the common part, then this driver's own options.
#[derive(Parser)]
#[command(about = "A replacement estimator stage: the driver template")]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    /// Your device: here only echoed (a real driver would connect to it).
    #[arg(long, default_value = "truth-channel")]
    source: String,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let a = &args.stage;
    let cfg = load_config(&a.config, a.duration)?;
    let id = StageId::Estimator;
    let mut p = StageProcess::new(id, &a.domain, &cfg.process_options(id, a.lockstep))?;
    let x = Iceoryx2::new(p.node.clone(), &a.domain, cfg.wake())?;
    eprintln!("driver_template: estimator from {}", args.source);
    // the input that wakes this stage, the output it owns
    let wiring = OneInput {
        input: Channel::Truth,
        output: Channel::State,
        wait: wait_policy(&cfg, a.lockstep),
        limits: cfg.limits(),
        last_cycle: cfg.cycles(),
        faults: &a.inject,
    };
    if run_one_input(&mut p, &x, &wiring, Mocap)? == Exit::Signal {
        eprintln!("driver_template: stopped by signal");
    }
    Ok(())
}

// ---- your device: replace from here ----
/// The stage: one estimate per pose.
#[derive(Default)]
struct Mocap;

impl Stage for Mocap {
    type Input = PlantSample;
    type Output = StateEstimate;

    fn step(&mut self, s: &PlantSample) -> StateEstimate {
        self.evaluate(s)
    }

    /// The estimate of cycle `s.header.cycle`: a real driver reads its device here (without
    /// blocking past the cycle) and converts to our frames — world z up, body x forward z
    /// up, quaternion body→world (w, x, y, z), ZYX Euler angles (ψ, θ, φ) and their rates.
    fn evaluate(&self, s: &PlantSample) -> StateEstimate {
        StateEstimate {
            // the runtime adds the sequence number, the stage id and the timing fields
            header: protocol::Header {
                cycle: s.header.cycle,
                t: s.header.t,
                source_time_ns: s.header.publish_time_ns,
                ..Default::default()
            },
            position: s.position,
            velocity: s.velocity,
            euler: s.euler,
            euler_rates: s.euler_rates,
            quaternion: s.quaternion,
            ..Default::default()
        }
    }
}
// ---- to here ----
