//! `cascade bench`: the latency and jitter benchmark of the real multi-process pipeline, with
//! the transports, placements and floors compared in one run (the work is in the `bench`
//! crate; this is its command line).

use anyhow::{Context, Result, bail};
use bench::report::{self, Machine};
use bench::run::{Plan, RemoteOuter, Variant};
use config::{FifoChoice, Placement, TransportChoice, WaitChoice, WakeChoice};
use std::path::PathBuf;

/// `cascade bench` options.
#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    /// Flight configuration the variants start from.
    #[arg(long, default_value = "configs/default.toml")]
    pub config: PathBuf,
    /// Flight length per variant and rate, s.
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Cycles per variant instead of --duration (the same count at every rate).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=100_000_000))]
    pub cycles: Option<u64>,
    /// Control rates, Hz (a list sweeps: --rate 250,1000,4000,10000).
    #[arg(long, value_delimiter = ',', default_value = "1000")]
    pub rate: Vec<f64>,
    /// Also run the same stages over Unix-domain and UDP sockets, and the timer, hop,
    /// cyclictest and compute-only floors.
    #[arg(long)]
    pub compare: bool,
    /// Also run iceoryx2 with its own event wake-up, the other placements and the spin wait
    /// (why the default wins).
    #[arg(long)]
    pub strategies: bool,
    /// Also the network variants: every data channel over Zenoh (through the flight's
    /// router on loopback), the outer loop as a remote stage over Zenoh on loopback, and
    /// (as root) in another network namespace joined by a veth pair, which the bench creates
    /// and removes.
    #[arg(long)]
    pub remote: bool,
    /// Placement of every variant.
    #[arg(long, value_enum, default_value = "one-core")]
    pub placement: PlacementArg,
    /// SCHED_FIFO for every variant.
    #[arg(long, value_enum, default_value = "auto")]
    pub fifo: FifoArg,
    /// Wait strategy of every variant.
    #[arg(long, value_enum, default_value = "block")]
    pub wait: WaitArg,
    /// Extra subscribers on the state channel (fan-out).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u64).range(0..=8))]
    pub fanout: u64,
    /// Deadline for the overrun count, µs (default: one period).
    #[arg(long)]
    pub deadline_us: Option<f64>,
    /// Write every figure and the machine's description here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Percentile plot, .png or .svg (one per rate: `-<rate>hz` is added for a sweep).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Folder for the flights' outputs.
    #[arg(long, default_value = "target/bench")]
    pub out: PathBuf,
    /// Every metric in the table (hops, per-stage compute and wake-up), not just the headlines.
    #[arg(long)]
    pub all_metrics: bool,
    /// Cost-growth sweeps instead of the variants (a list: --sweep payload,fanout,vehicles,rate);
    /// each point runs iceoryx2, UDS and UDP, the floors run once; --duration is per flight.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub sweep: Vec<SweepArg>,
    /// Payload sweep: frame sizes, bytes.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "256,4096,65536,1048576,4194304"
    )]
    pub payload_bytes: Vec<usize>,
    /// Payload sweep: frames per second.
    #[arg(long, default_value_t = 30.0)]
    pub payload_rate: f64,
    /// Fan-out sweep: extra readers of the state channel.
    #[arg(long, value_delimiter = ',', default_value = "0,1,2,4,8")]
    pub fanouts: Vec<usize>,
    /// Vehicles sweep: complete pipelines flying at once.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8")]
    pub vehicles: Vec<usize>,
    /// Rate sweep: control rates, Hz.
    #[arg(long, value_delimiter = ',', default_value = "250,1000,4000,10000")]
    pub sweep_rates: Vec<f64>,
}

/// `--sweep`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum SweepArg {
    /// Frame size of a camera → vision channel beside the control stages.
    Payload,
    /// Extra readers of the state channel.
    Fanout,
    /// Complete pipelines at once, each its own domain.
    Vehicles,
    /// The control rate.
    Rate,
}

/// `--placement`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum PlacementArg {
    /// Control stages on the last core, rising SCHED_FIFO priorities.
    OneCore,
    /// Stages round-robin over the cores.
    Spread,
    /// No pinning.
    Unpinned,
}

/// `--fifo`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum FifoArg {
    /// When permitted.
    Auto,
    /// Required.
    On,
    /// Never.
    Off,
}

/// `--wait`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum WaitArg {
    /// Block until woken.
    Block,
    /// Bounded spin around the due time.
    Spin,
}

fn placement(p: PlacementArg) -> Placement {
    match p {
        PlacementArg::OneCore => Placement::OneCore,
        PlacementArg::Spread => Placement::Spread,
        PlacementArg::Unpinned => Placement::Unpinned,
    }
}

/// Runs the bench.
pub fn bench(a: &BenchArgs) -> Result<()> {
    for &r in &a.rate {
        if !(r.is_finite() && (1.0..=20_000.0).contains(&r)) {
            bail!("--rate {r}: allowed range [1, 20000] Hz");
        }
    }
    if !(a.duration.is_finite() && a.duration > 0.0 && a.duration <= 86_400.0) {
        bail!("--duration {}: allowed range (0, 86400] s", a.duration);
    }
    if let Some(d) = a.deadline_us
        && !(d.is_finite() && d > 0.0)
    {
        bail!("--deadline-us {d}: must be a positive number of microseconds");
    }
    let base = Variant {
        name: "iceoryx2".into(),
        transport: TransportChoice::Iceoryx2,
        wake: WakeChoice::Doorbell,
        placement: placement(a.placement),
        fifo: match a.fifo {
            FifoArg::Auto => FifoChoice::Auto,
            FifoArg::On => FifoChoice::On,
            FifoArg::Off => FifoChoice::Off,
        },
        wait: match a.wait {
            WaitArg::Block => WaitChoice::Block,
            WaitArg::Spin => WaitChoice::Spin,
        },
        fanout: a.fanout as usize,
        payload_bytes: 0,
        payload_rate_hz: a.payload_rate,
        remote_outer: None,
    };
    if !a.sweep.is_empty() {
        return sweeps(a, base);
    }
    let mut variants = vec![base.clone()];
    if a.compare {
        for (name, t) in [("uds", TransportChoice::Uds), ("udp", TransportChoice::Udp)] {
            variants.push(Variant {
                name: name.into(),
                transport: t,
                ..base.clone()
            });
        }
    }
    // held for the whole run: the remote variant's namespaces
    let mut _netns = None;
    if a.remote {
        let router = "tcp/127.0.0.1:7450".to_string();
        variants.push(Variant {
            name: "zenoh".into(),
            transport: TransportChoice::Zenoh,
            ..base.clone()
        });
        variants.push(Variant {
            name: "remote outer-loop (zenoh)".into(),
            remote_outer: Some(RemoteOuter {
                router: router.clone(),
                netns: None,
            }),
            ..base.clone()
        });
        match network::netns::Pair::create(&format!("bench{}", std::process::id() % 10_000), 200) {
            Ok(pair) => {
                variants.push(Variant {
                    name: "remote outer-loop (zenoh, netns)".into(),
                    remote_outer: Some(RemoteOuter {
                        router: format!("tcp/{}:7450", pair.addr_a),
                        netns: Some((pair.a.clone(), pair.b.clone())),
                    }),
                    ..base.clone()
                });
                _netns = Some(pair);
            }
            Err(e) => {
                eprintln!("bench: no network-namespace variant: {e} (it needs root and iproute2)")
            }
        }
    }
    if a.strategies {
        variants.push(Variant {
            name: "iceoryx2 event wake".into(),
            wake: WakeChoice::Event,
            ..base.clone()
        });
        for (name, p, w) in [
            ("iceoryx2 unpinned", Placement::Unpinned, WaitChoice::Block),
            ("iceoryx2 spread", Placement::Spread, WaitChoice::Block),
            ("iceoryx2 spread+spin", Placement::Spread, WaitChoice::Spin),
            (
                "iceoryx2 one-core+spin",
                Placement::OneCore,
                WaitChoice::Spin,
            ),
        ] {
            let v = Variant {
                name: name.into(),
                placement: p,
                wait: w,
                ..base.clone()
            };
            if v.placement != base.placement || v.wait != base.wait {
                variants.push(v);
            }
        }
    }
    // the config must load before anything starts
    config::FlightConfig::load(&a.config)
        .with_context(|| format!("--config {}", a.config.display()))?;
    let plan = Plan {
        exe: std::env::current_exe().context("cannot find the cascade executable")?,
        config: a.config.clone(),
        rates: a.rate.clone(),
        duration_s: a.duration,
        cycles: a.cycles,
        deadline_us: a.deadline_us,
        variants,
        floors: a.compare,
        out: a.out.clone(),
    };
    let mut machine = Machine::describe();
    let results = bench::run::run(&plan).map_err(anyhow::Error::msg)?;
    machine.finish();
    print_machine(&machine);
    print!("{}", report::table(&results, a.all_metrics));
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    if let Some(path) = &a.json {
        let doc = report::json(&machine, &command, &results);
        std::fs::write(path, serde_json::to_string_pretty(&doc)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    let plot = a.plot.clone().unwrap_or_else(|| a.out.join("bench.png"));
    for r in &results {
        let path = if results.len() > 1 {
            let stem = plot.file_stem().and_then(|s| s.to_str()).unwrap_or("bench");
            let ext = plot.extension().and_then(|s| s.to_str()).unwrap_or("png");
            plot.with_file_name(format!("{stem}-{}hz.{ext}", r.rate_hz))
        } else {
            plot.clone()
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        report::plot(r, &path).map_err(anyhow::Error::msg)?;
        println!("wrote {}", path.display());
    }
    if results
        .iter()
        .flat_map(|r| &r.outcomes)
        .any(|o| o.kind == "pipeline" && o.error.is_some())
    {
        bail!("a pipeline variant failed (see the table)");
    }
    Ok(())
}

/// `--sweep`: the cost-growth sweeps, their tables, JSON and plots.
fn sweeps(a: &BenchArgs, base: Variant) -> Result<()> {
    use bench::sweep::{self, Kind, SweepPlan};
    for &b in &a.payload_bytes {
        let ok = runtime::transport::frames::HEADER_BYTES..=runtime::transport::frames::MAX_BYTES;
        if !ok.contains(&b) {
            bail!(
                "--payload-bytes {b}: allowed range [{}, {}]",
                ok.start(),
                ok.end()
            );
        }
    }
    if let Some(&n) = a.fanouts.iter().find(|&&n| n > protocol::MAX_FANOUT) {
        bail!("--fanouts {n}: allowed range [0, {}]", protocol::MAX_FANOUT);
    }
    if let Some(&n) = a.vehicles.iter().find(|&&n| !(1..=32).contains(&n)) {
        bail!("--vehicles {n}: allowed range [1, 32]");
    }
    if let Some(&r) = a
        .sweep_rates
        .iter()
        .find(|r| !(r.is_finite() && (1.0..=20_000.0).contains(*r)))
    {
        bail!("--sweep-rates {r}: allowed range [1, 20000] Hz");
    }
    config::FlightConfig::load(&a.config)
        .with_context(|| format!("--config {}", a.config.display()))?;
    let plan = SweepPlan {
        exe: std::env::current_exe().context("cannot find the cascade executable")?,
        config: a.config.clone(),
        duration_s: a.duration,
        kinds: a
            .sweep
            .iter()
            .map(|s| match s {
                SweepArg::Payload => Kind::Payload,
                SweepArg::Fanout => Kind::Fanout,
                SweepArg::Vehicles => Kind::Vehicles,
                SweepArg::Rate => Kind::Rate,
            })
            .collect(),
        payloads: a.payload_bytes.clone(),
        payload_rate_hz: a.payload_rate,
        fanouts: a.fanouts.clone(),
        vehicles: a.vehicles.clone(),
        rates: a.sweep_rates.clone(),
        base,
        out: a.out.clone(),
    };
    let mut machine = Machine::describe();
    let (floors, results) = sweep::run(&plan).map_err(anyhow::Error::msg)?;
    machine.finish();
    print_machine(&machine);
    let floor_run = bench::run::RateResult {
        rate_hz: 0.0,
        cycles: 0,
        deadline_ns: 0,
        outcomes: floors,
    };
    print!(
        "floors, same run:\n{}",
        report::table(std::slice::from_ref(&floor_run), false)
    );
    print!("{}", sweep::table(&results));
    let targets = sweep::targets(&floor_run.outcomes, &results);
    println!("\ntargets (measured here, not asserted):");
    for t in &targets {
        println!(
            "  [{}] {}: {:.3} {} (limit {})",
            if t.met { "met" } else { "MISSED" },
            t.what,
            t.value,
            t.unit,
            t.limit
        );
    }
    if let Some(path) = &a.json {
        let command = std::env::args().collect::<Vec<_>>().join(" ");
        let doc = serde_json::json!({
            "command": command,
            "machine": machine,
            "units": "microseconds unless a figure's name says otherwise",
            "floors": report::json(&machine, &command, std::slice::from_ref(&floor_run))["rates"][0]["outcomes"],
            "sweeps": results,
            "targets": targets,
        });
        std::fs::write(path, serde_json::to_string_pretty(&doc)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    let plot = a.plot.clone().unwrap_or_else(|| a.out.join("sweep.png"));
    for s in &results {
        let stem = plot.file_stem().and_then(|s| s.to_str()).unwrap_or("sweep");
        let ext = plot.extension().and_then(|s| s.to_str()).unwrap_or("png");
        let path = plot.with_file_name(format!("{stem}-{}.{ext}", s.kind.name()));
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        match sweep::plot(s, &path) {
            Ok(()) => println!("wrote {}", path.display()),
            Err(e) => eprintln!("no plot for the {} sweep: {e}", s.kind.name()),
        }
    }
    if results
        .iter()
        .flat_map(|s| &s.rows)
        .any(|r| r.error.is_some())
    {
        bail!("a sweep point failed (see the table)");
    }
    Ok(())
}

fn print_machine(machine: &Machine) {
    println!(
        "machine: {} cores, {}, kernel {}, clock {}, load {} -> {}, SCHED_FIFO {}",
        machine.cores,
        machine.cpu,
        machine.kernel,
        machine.clocksource,
        machine.load_before,
        machine.load_after,
        if machine.fifo_permitted {
            "permitted"
        } else {
            "not permitted"
        }
    );
}
