//! The template of a replacement stage (a hardware driver): copy this folder, keep the
//! skeleton, replace the marked part with your device's I/O.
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
//! `--lockstep`, `--duration S`, `--inject FAULT`, see `runtime::StageArgs`) followed
//! by `args`. What the contract asks of it (docs/stages.md): open the services, beat READY then
//! RUNNING every 200 ms (`StageProcess::run_on` does), validate every input (`Gate`), publish
//! one output per input with the input's cycle and never a non-finite value (`Outlet`), end on
//! the flight's last cycle or on SIGTERM.

use anyhow::Result;
use cascade::pipeline::{StageArgs, load_config, wait_policy};
use clap::Parser;
use protocol::services::Channel;
use protocol::validate::Gate;
use protocol::{PlantSample, StageId, StateEstimate, flags};
use runtime::inject::Outlet;
use runtime::transport::{Iceoryx2, Publish, Transport, Wake};
use runtime::{Exit, Flow, StageProcess};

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
    let wake = match cfg.pipeline.wake {
        config::WakeChoice::Doorbell => Wake::Doorbell,
        config::WakeChoice::Event => Wake::Event,
    };
    let x = Iceoryx2::new(p.node.clone(), &a.domain, wake)?;
    // the input that wakes this stage, and the output it owns
    let rx = x.subscriber::<PlantSample>(Channel::Truth, id.name(), true)?;
    let limits = cfg.limits();
    let mut tx = Outlet::new(x.publisher(Channel::State)?, id, &a.inject, limits);
    let mut gate = Gate::new();
    let last = cfg.cycles();
    eprintln!("driver_template: estimator from {}", args.source);

    let mut sequence = 0u64;

    let exit = p.run_on(&rx, wait_policy(&cfg, a.lockstep), |stats, s, wake| {
        if !stats.admit(&mut gate, s, &limits, wake) {
            return Ok(Flow::Continue); // rejected: publish nothing, it is counted
        }
        let mut e = from_device(s, sequence);
        let evaluation = s.header.has(flags::EVALUATION);
        if evaluation {
            e.header.flags |= flags::EVALUATION; // an RK4 stage of lock-step: answer, no step
        } else {
            sequence += 1;
            stats.cycles += 1;
        }
        e.header.scheduled_time_ns = s.header.publish_time_ns;
        e.header.wake_time_ns = wake;
        e.header.publish_time_ns = runtime::clock::monotonic_ns();
        tx.send(&e)?;
        Ok(if !evaluation && s.header.cycle >= last {
            Flow::Done
        } else {
            Flow::Continue
        })
    })?;
    if exit == Exit::Signal {
        eprintln!("driver_template: stopped by signal");
    }
    Ok(())
}

// ---- your device: replace from here ----
/// The estimate of cycle `s.header.cycle`: a real driver reads its device here (without
/// blocking past the cycle) and converts to our frames — world z up, body x forward z up,
/// quaternion body→world (w, x, y, z), ZYX Euler angles (ψ, θ, φ) and their rates.
fn from_device(s: &PlantSample, sequence: u64) -> StateEstimate {
    StateEstimate {
        header: protocol::Header {
            sequence,
            cycle: s.header.cycle,
            t: s.header.t,
            source_time_ns: s.header.publish_time_ns,
            stage: StageId::Estimator.wire(),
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
// ---- to here ----
