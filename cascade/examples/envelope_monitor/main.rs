//! The template's second example: a stage of your own, with an output of its own. It reads
//! every state estimate and publishes where the vehicle is against its flight envelope (a box
//! and a speed limit) on its own channel, `monitor/envelope` (`EnvelopeStatus`); the logger
//! records it and `cascade export` writes it to `envelope.csv`, with no code of theirs.
//!
//! What it took, beside this file: one line in the stage registry (`Monitor` in
//! `protocol/src/stages.rs`), the sample type (`EnvelopeStatus` with its table, its checks)
//! and one entry in the graph (`Envelope` in `protocol/src/topology.rs`). Added to a flight by
//! its config section:
//!
//! ```toml
//! [stages.monitor]
//! executable = "target/release/examples/envelope_monitor"
//! args = ["--max-speed", "1.5"]
//! ```
//!
//! The box and the speed limit default to the config's `[telemetry.zenoh.envelope]` (the
//! bridge's; its defaults when there is none). The runtime's `run_one_input` owns the loop,
//! as for the driver template.

use anyhow::Result;
use cascade::pipeline::{StageArgs, load_config, wait_policy};
use clap::Parser;
use protocol::{Channel, EnvelopeStatus, Stage, StageId, StateEstimate};
use runtime::stage::{OneInput, run_one_input};
use runtime::transport::Iceoryx2;
use runtime::{Exit, StageProcess};

/// The stage's command line: the common part, then the envelope.
#[derive(Parser)]
#[command(about = "The envelope monitor: an example stage with a channel of its own")]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    /// The box's lower corner, world frame, m (`x,y,z`).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    min: Option<Vec<f64>>,
    /// The box's upper corner, m.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    max: Option<Vec<f64>>,
    /// The speed limit, m/s.
    #[arg(long)]
    max_speed: Option<f64>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let a = &args.stage;
    let cfg = load_config(&a.config, a.duration)?;
    let env = cfg
        .telemetry
        .zenoh
        .as_ref()
        .map(|z| z.envelope.clone())
        .unwrap_or_default();
    let corner = |flag: &str, v: &Option<Vec<f64>>, d: [f64; 3]| match v.as_deref() {
        None => Ok(d),
        Some(&[x, y, z]) => Ok([x, y, z]),
        Some(v) => Err(anyhow::anyhow!(
            "{flag}: {} values, allowed: three (x,y,z)",
            v.len()
        )),
    };
    let monitor = Monitor::new(
        corner("--min", &args.min, env.min_m)?,
        corner("--max", &args.max, env.max_m)?,
        args.max_speed.unwrap_or(env.max_speed_m_s),
    )?;
    let id = StageId::Monitor;
    let mut p = StageProcess::new(id, &a.domain, &cfg.process_options(id, a.lockstep))?;
    let x = Iceoryx2::new(p.node.clone(), &a.domain, cfg.wake())?;
    eprintln!(
        "envelope_monitor: box {:?} … {:?} m, {} m/s",
        monitor.lo, monitor.hi, monitor.max_speed
    );
    let wiring = OneInput {
        input: Channel::State,
        output: Channel::Envelope,
        wait: wait_policy(&cfg, a.lockstep),
        limits: cfg.limits(),
        last_cycle: cfg.cycles(),
        faults: &a.inject,
    };
    if run_one_input(&mut p, &x, &wiring, monitor)? == Exit::Signal {
        eprintln!("envelope_monitor: stopped by signal");
    }
    Ok(())
}

/// The monitor's math: a box `lo … hi` and a speed limit; it counts the cycles in breach.
struct Monitor {
    lo: [f64; 3],
    hi: [f64; 3],
    max_speed: f64,
    breaches: u64,
}

impl Monitor {
    fn new(lo: [f64; 3], hi: [f64; 3], max_speed: f64) -> Result<Self> {
        for i in 0..3 {
            anyhow::ensure!(
                lo[i].is_finite() && hi[i].is_finite() && lo[i] < hi[i],
                "--min/--max: component {i} is {} … {}, allowed: finite, min < max",
                lo[i],
                hi[i]
            );
        }
        anyhow::ensure!(
            max_speed.is_finite() && max_speed > 0.0,
            "--max-speed: {max_speed}, allowed: finite and > 0"
        );
        Ok(Self {
            lo,
            hi,
            max_speed,
            breaches: 0,
        })
    }

    /// Signed distance from `p` to the box's nearest wall: the smallest of the six wall
    /// distances inside, minus the Euclidean distance to the box outside.
    fn distance(&self, p: &[f64; 3]) -> f64 {
        let mut inside = f64::INFINITY;
        let mut outside = 0.0;
        for ((p, lo), hi) in p.iter().zip(&self.lo).zip(&self.hi) {
            inside = inside.min(p - lo).min(hi - p);
            let out = (lo - p).max(p - hi).max(0.0);
            outside += out * out;
        }
        if outside > 0.0 {
            -f64::sqrt(outside)
        } else {
            inside
        }
    }
}

impl Stage for Monitor {
    type Input = StateEstimate;
    type Output = EnvelopeStatus;

    fn step(&mut self, s: &StateEstimate) -> EnvelopeStatus {
        let mut out = self.evaluate(s);
        if out.distance_m < 0.0 || out.speed_margin_m_s < 0.0 {
            self.breaches += 1;
        }
        out.breach_cycles = self.breaches;
        out
    }

    fn evaluate(&self, s: &StateEstimate) -> EnvelopeStatus {
        let speed = s.velocity.iter().map(|v| v * v).sum::<f64>().sqrt();
        EnvelopeStatus {
            // the runtime adds the sequence number, the stage id and the timing fields
            header: protocol::Header {
                cycle: s.header.cycle,
                t: s.header.t,
                source_time_ns: s.header.source_time_ns,
                ..Default::default()
            },
            distance_m: self.distance(&s.position),
            speed_m_s: speed,
            speed_margin_m_s: self.max_speed - speed,
            breach_cycles: self.breaches,
        }
    }
}
