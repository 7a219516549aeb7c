//! `cascade`: the command line of the cascade flight-control pipeline.

use anyhow::{Context, Result};
use cascade::{csv, plot, sim, summary};
use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "cascade",
    version,
    about = "Exact nonlinear cascade flight control: simulate, fly the multi-process pipeline, benchmark it, design gains"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// `cascade campaign merge`.
#[derive(Subcommand)]
enum CampaignMerge {
    /// Join the shards of one campaign (`--shard K/N` outputs: folders holding
    /// shard-K-of-N.json, or the files) into the campaign.json, table and plots one run gives.
    Merge {
        /// The shards: folders or shard-K-of-N.json files, in any order.
        #[arg(required = true)]
        shards: Vec<PathBuf>,
        /// Output folder.
        #[arg(long, default_value = "out/campaign")]
        out: PathBuf,
        /// Skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
    },
}

#[derive(Subcommand)]
enum Command {
    /// Fly a configuration in the offline, deterministic, in-process simulator.
    Simulate {
        /// Flight configuration (TOML).
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
        /// Output folder for log.csv, summary.json and the plots.
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// Skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
        /// Override the flight duration, s.
        #[arg(long)]
        duration: Option<f64>,
    },
    /// Fly a configuration on the real-time multi-process pipeline (iceoryx2 shared memory).
    Fly {
        /// Flight configuration (TOML).
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
        /// Lock-step: the plant steps only when the cycle's command has arrived (deterministic;
        /// equals `cascade simulate` bit for bit).
        #[arg(long)]
        lockstep: bool,
        /// Override the flight duration, s.
        #[arg(long)]
        duration: Option<f64>,
        /// Output folder: the recording (recording-NNN.mcap) and, derived from it, log.csv,
        /// summary.json and the plots.
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// Inject a fault (repeatable), at flight time T s: kill:STAGE@T, stop:STAGE@T+W,
        /// delay:STAGE@T[+W],D, drop:STAGE@T,N, nan:STAGE@T[+W], garbage:STAGE@T[+W],
        /// freeze:imu@T[+W], freeze:fix@T[+W] (docs/faults.md).
        #[arg(long = "inject", value_name = "FAULT")]
        inject: Vec<cascade::fly::Fault>,
        /// Replay the sensor and truth samples of a recorded flight (its samples.bin) in place
        /// of the simulation: the estimator and controllers run on the same data again.
        #[arg(long, value_name = "FILE")]
        replay: Option<PathBuf>,
        /// Stream the flight live to Foxglove: a WebSocket server on 127.0.0.1:PORT (default
        /// 8765; open ws://127.0.0.1:PORT in Foxglove). Loopback only.
        #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "8765")]
        live: Option<u16>,
    },
    /// A seeded Monte Carlo robustness campaign: every run's draw of the declared
    /// uncertainties flown by every controller, in parallel over the cores (docs/campaign.md).
    #[command(args_conflicts_with_subcommands = true)]
    Campaign {
        #[command(subcommand)]
        merge: Option<CampaignMerge>,
        /// Fly only shard K of N (K from 0): the runs i with i mod N = K, each seeded by its
        /// index as in the whole campaign; writes OUT/shard-K-of-N.json for `campaign merge`.
        #[arg(long, value_name = "K/N")]
        shard: Option<cascade::campaign::Shard>,
        /// Campaign file (TOML): the nominal flight, the controllers, the uncertainties.
        #[arg(long, default_value = "configs/campaign.toml")]
        config: PathBuf,
        /// Output folder: campaign.json, campaign.md (the table) and the plots.
        #[arg(long, default_value = "out/campaign")]
        out: PathBuf,
        /// Runs (draws), overriding the file's.
        #[arg(long)]
        runs: Option<usize>,
        /// Seed, overriding the file's.
        #[arg(long)]
        seed: Option<u64>,
        /// Skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
    },
    /// Derive a flight's files (log.csv, samples.bin, timing.csv, summary.json, plots) from its
    /// recording: a folder of recording-NNN.mcap segments, or one segment file. `fly` does
    /// this at the end of every flight; after a crash, run it on what was recorded.
    Export {
        /// The recording: a flight's folder or one of its .mcap segments.
        recording: PathBuf,
        /// Where to write the files.
        #[arg(long)]
        out: PathBuf,
    },
    /// Rerun stages on a recording's inputs and compare their outputs with the recorded ones:
    /// equal byte for byte with the flight's own config; with another config or law, where
    /// they differ (per field max and RMS, the first cycle, replay.png).
    Replay {
        /// The recording: a flight's folder or one of its .mcap segments.
        recording: PathBuf,
        /// The stage to rerun on its recorded inputs.
        #[arg(
            long,
            value_enum,
            conflicts_with = "chain",
            required_unless_present = "chain"
        )]
        stage: Option<ReplayStage>,
        /// Rerun estimator, outer loop and inner loop, each on the one before (the plant's
        /// samples from the recording).
        #[arg(long)]
        chain: bool,
        /// Replay with this config instead of the recording's own (another law, other gains).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Where to write replay.json and replay.png.
        #[arg(long)]
        out: PathBuf,
    },
    /// Turn a recording cut by a crash (a killed logger: no summary, no footer) into a closed,
    /// indexed MCAP file that every reader opens, as `mcap recover` does: every record that
    /// reads is kept.
    Recover {
        /// The cut .mcap file.
        file: PathBuf,
        /// The file to write (default: FILE with `-recovered.mcap`).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Watch a running flight: per stage its rate, output latency (last, p50, p99, max),
    /// overruns, dropped and rejected inputs, state; the failsafe. Reads only, never wakes a
    /// stage.
    Top {
        /// The flight's domain (the supervisor prints it); default: the only one running.
        #[arg(long)]
        domain: Option<String>,
        /// Refreshes per second.
        #[arg(long, default_value_t = 4.0)]
        hz: f64,
        /// Stop after this many refreshes (default: when the flight ends, or Ctrl-C).
        #[arg(long)]
        frames: Option<u64>,
    },
    /// A ground station on Zenoh: lists the vehicles it sees (state, health, failsafe, what
    /// their bridges refused) and sends one a new reference.
    Ground {
        /// Endpoints to connect to (a vehicle's bridge, or a router): `tcp/` on loopback, or
        /// `tls/` with the --tls-* files.
        /// Default: tcp/127.0.0.1:7447 unless --listen is given.
        #[arg(long)]
        connect: Vec<String>,
        /// Endpoints to accept vehicles' bridges on (their `connect`).
        #[arg(long)]
        listen: Vec<String>,
        /// Certificate authority (PEM) for mutual TLS.
        #[arg(long, requires_all = ["tls_cert", "tls_key"])]
        tls_ca: Option<PathBuf>,
        /// This station's certificate (PEM).
        #[arg(long, requires = "tls_ca")]
        tls_cert: Option<PathBuf>,
        /// This station's private key (PEM).
        #[arg(long, requires = "tls_ca")]
        tls_key: Option<PathBuf>,
        /// Watch this long, s (default: until Ctrl-C).
        #[arg(long = "for")]
        watch_s: Option<f64>,
        /// Table refreshes per second.
        #[arg(long, default_value_t = 1.0)]
        hz: f64,
        /// Send a new reference to this vehicle (with --to).
        #[arg(long, requires = "to")]
        send: Option<String>,
        /// Where it flies to and holds: x,y,z in m (world frame, z up).
        #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
        to: Option<Vec<f64>>,
        /// ψ_d to hold there, rad.
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        yaw: f64,
        /// Largest speed on the way, m/s (0: the vehicle's envelope's).
        #[arg(long, default_value_t = 0.0)]
        speed: f64,
        /// Send it this long after start, s.
        #[arg(long, default_value_t = 1.0)]
        after: f64,
        /// Send a malformed reference of this kind instead (the bridge must refuse it).
        #[arg(long, requires = "send")]
        invalid: Option<cascade::ground::Invalid>,
        /// Write what was seen as JSON.
        #[arg(long)]
        report: Option<PathBuf>,
    },
    /// Run one stage process of the pipeline (the supervisor starts these).
    Stage {
        /// Which stage (protocol::stages::STAGES).
        #[arg(value_parser = stage_names())]
        stage: String,
        #[command(flatten)]
        args: cascade::pipeline::StageArgs,
    },
    /// LMI gain design: Theorem 1 certificates and synthesis with Remark 2's specifications.
    #[command(subcommand)]
    Gains(GainsCommand),
    /// Latency and jitter of the real-time pipeline: percentiles per cycle, the transports,
    /// placements and the machine's floors compared in one run.
    Bench(cascade::bench_cli::BenchArgs),
    /// Whether this machine can fly the pipeline in real time: SCHED_FIFO, mlockall, the CPU
    /// set, the governor, /dev/cpu_dma_latency, PREEMPT_RT, /dev/shm, the clock source — each
    /// tried or read, with what a flight does without it and the fix; exit 1 when a flight
    /// would not be real-time.
    Doctor,
    /// A systemd unit that flies CONFIG at boot and flies it again when a flight fails
    /// (failsafe, a failed stage, a crash), with LimitRTPRIO, LimitMEMLOCK and CPUAffinity,
    /// to the journal (docs/deploy.md). Writes UNIT_DIR/NAME.service, or prints it.
    InstallService {
        /// Flight configuration (TOML).
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
        /// Output folder of each flight.
        #[arg(long, default_value = "/var/lib/cascade/out")]
        out: PathBuf,
        /// The unit's name.
        #[arg(long, default_value = "cascade")]
        name: String,
        /// Where the unit file goes.
        #[arg(long, default_value = "/etc/systemd/system")]
        unit_dir: PathBuf,
        /// The CPUs the flight may run on (systemd's CPUAffinity, e.g. "0-3"); default: every
        /// online CPU, isolated ones included (the control core may be one).
        #[arg(long)]
        cpus: Option<String>,
        /// Run as this user (default: root).
        #[arg(long)]
        user: Option<String>,
        /// Seconds between a failed flight and the next.
        #[arg(long, default_value_t = 2)]
        restart_s: u32,
        /// Print the unit instead of writing it.
        #[arg(long)]
        print: bool,
    },
}

#[derive(Subcommand)]
enum GainsCommand {
    /// Find X > 0 satisfying Theorem 1 (23) for each loop's gains in a config; exit 1 if none.
    /// With --robust, prove a campaign's controllers stable over its box of uncertainties.
    Certify {
        /// Flight configuration (TOML).
        #[arg(long, required_unless_present = "robust")]
        config: Option<PathBuf>,
        /// A campaign file: certify each controller (the whole cascade, linearised, with the
        /// motors and the delay) over the box its [uncertainty] declares: mass, inertia, rotor
        /// constant, motor lag, delay (docs/campaign.md).
        #[arg(long, conflicts_with_all = ["config", "certificate"])]
        robust: Option<PathBuf>,
        /// With --robust: only this controller of the campaign.
        #[arg(long, requires = "robust")]
        controller: Option<String>,
        /// With --robust: prove this decay rate, 1/s (absent: the largest one, to 0.1/s).
        #[arg(long, requires = "robust")]
        decay: Option<f64>,
        /// Also check a given X: TOML with [position] and/or [attitude] tables, x = 6x6 rows.
        #[arg(long)]
        certificate: Option<PathBuf>,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Synthesize gains from specifications (flags, or the config's `synthesize` tables).
    /// With --robust, find the motor law's set that certifies a campaign's box.
    Synthesize {
        /// A campaign file: search the motor law's τ̂, λ and observer bandwidths for the set
        /// that certifies its box with the largest decay rate (docs/campaign.md).
        #[arg(long, requires = "controller", conflicts_with_all = ["config", "write"])]
        robust: Option<PathBuf>,
        /// With --robust: the campaign's controller to tune (a +motor one).
        #[arg(long, requires = "robust")]
        controller: Option<String>,
        /// Loop the flags design.
        #[arg(long = "loop", value_enum, default_value = "position")]
        loop_name: LoopArg,
        #[command(flatten)]
        spec: SpecArgs,
        /// Config: source of `synthesize` tables when no flag is given, target of --write.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Write the gains into the config's [gains.<loop>] table (comments are kept).
        #[arg(long, requires = "config")]
        write: bool,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
}

/// `cascade stage <name>`: the registry's processes, each with its line of help.
fn stage_names() -> clap::builder::PossibleValuesParser {
    protocol::stages::STAGES
        .iter()
        .filter(|s| s.start != protocol::stages::Start::Never)
        .map(|s| clap::builder::PossibleValue::new(s.name).help(s.about))
        .collect::<Vec<_>>()
        .into()
}

#[derive(Clone, Copy, ValueEnum)]
enum LoopArg {
    Position,
    Attitude,
}

#[derive(Clone, Copy, ValueEnum)]
enum StructureArg {
    /// Diagonal gains, one 2-state problem per axis.
    PerAxis,
    /// Full 3x3 gains, one 6-state problem.
    Full,
}

/// Remark 2's specifications (all optional, combinable).
#[derive(Args)]
struct SpecArgs {
    /// Every pole has Re <= -ALPHA (1/s).
    #[arg(long, value_name = "ALPHA")]
    decay_rate: Option<f64>,
    /// Every pole has Re >= -H (1/s): with --decay-rate, a vertical strip.
    #[arg(long, value_name = "H")]
    max_decay_rate: Option<f64>,
    /// |u| <= UMAX for every |[e(0); de(0)]| <= --initial-error (u: the loop's acceleration).
    #[arg(long, value_name = "UMAX")]
    max_input: Option<f64>,
    /// Radius e0 of the initial-error ball of --max-input (default 1).
    #[arg(long, value_name = "E0")]
    initial_error: Option<f64>,
    /// Disk region: centre on the real axis (negative, 1/s).
    #[arg(
        long,
        value_name = "C",
        allow_negative_numbers = true,
        requires = "disk_radius"
    )]
    disk_center: Option<f64>,
    /// Disk region: radius (1/s).
    #[arg(long, value_name = "R", requires = "disk_center")]
    disk_radius: Option<f64>,
    /// Conic sector: damping ratio of every pole >= ZETA (0 < ZETA < 1).
    #[arg(long, value_name = "ZETA")]
    min_damping: Option<f64>,
    /// Minimise the H-infinity norm from an acceleration disturbance to the error.
    #[arg(long)]
    hinf: bool,
    /// Gain structure.
    #[arg(long, value_enum, default_value = "per-axis")]
    structure: StructureArg,
}

#[cfg_attr(not(feature = "lmi"), allow(dead_code))]
impl SpecArgs {
    fn any(&self) -> bool {
        self.decay_rate.is_some()
            || self.max_decay_rate.is_some()
            || self.max_input.is_some()
            || self.disk_center.is_some()
            || self.min_damping.is_some()
            || self.hinf
    }

    fn spec(&self) -> gains::Spec {
        gains::Spec {
            decay_rate: self.decay_rate,
            max_decay_rate: self.max_decay_rate,
            max_input: self.max_input,
            initial_error: self.initial_error,
            disk_center: self.disk_center,
            disk_radius: self.disk_radius,
            min_damping: self.min_damping,
            hinf: self.hinf,
            structure: match self.structure {
                StructureArg::PerAxis => gains::Structure::PerAxis,
                StructureArg::Full => gains::Structure::Full,
            },
        }
    }
}

fn main() -> std::process::ExitCode {
    // `cascade … | head`: a closed pipe ends the process quietly, as for any Unix tool (Rust
    // ignores SIGPIPE, so every println! would panic instead); a flight's stages then get
    // SIGTERM from their parent's death and the logger still writes the record
    // SAFETY: restoring a signal's default disposition has no preconditions.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // iceoryx2 warns that it found no config file on every start: only errors unless asked
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            // a flight that ended early says how (3 interrupted, 4 failsafe, 5 a stage
            // failed: a service manager restarts on some, not others); anything else is 2
            let code = e
                .downcast_ref::<cascade::fly::FlightEnded>()
                .map_or(2, |f| f.ending.exit_code());
            std::process::ExitCode::from(code)
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Simulate {
            config,
            out,
            no_plots,
            duration,
        } => {
            let cfg = cascade::pipeline::load_config(&config, duration)?;
            if cfg.until_stopped() {
                anyhow::bail!(
                    "config field `simulation.duration_s` = inf (until stopped): the simulator needs a set duration; set it, or pass --duration S"
                );
            }
            let case = config
                .file_stem()
                .map_or("flight".into(), |s| s.to_string_lossy().into_owned());
            let log = sim::simulate(&cfg);
            std::fs::create_dir_all(&out)
                .with_context(|| format!("cannot create output folder {}", out.display()))?;
            let log_path = out.join("log.csv");
            let file = std::fs::File::create(&log_path)
                .with_context(|| format!("cannot write {}", log_path.display()))?;
            csv::write(&log, file)
                .with_context(|| format!("cannot write {}", log_path.display()))?;
            let s = summary::summarize(&case, &cfg, &log);
            std::fs::write(
                out.join("summary.json"),
                serde_json::to_string_pretty(&s)? + "\n",
            )?;
            if !no_plots {
                plot::write_all(&log, &out, &case)
                    .map_err(|e| anyhow::anyhow!("plotting failed: {e}"))?;
            }
            println!("{s}");
            if let Some(t) = s.diverged_at_s {
                anyhow::bail!("the flight diverged at t = {t:.3} s (log and summary written)");
            }
            println!(
                "  wrote {}/{{log.csv, summary.json{}}}",
                out.display(),
                if no_plots { "" } else { ", *.png" }
            );
            Ok(())
        }
        Command::Fly {
            config,
            lockstep,
            duration,
            out,
            inject,
            replay,
            live,
        } => match cascade::fleet::fleet_table(&config)? {
            Some(fleet) => {
                if lockstep || !inject.is_empty() || replay.is_some() || live.is_some() {
                    anyhow::bail!(
                        "{}: a fleet flies in real time without --lockstep, --inject, --replay or --live (fly one of its vehicles' configs for those)",
                        config.display()
                    );
                }
                cascade::fleet::fly_fleet(&config, &fleet, duration, &out)
            }
            None => cascade::fly::fly(
                &config,
                lockstep,
                duration,
                &out,
                &inject,
                replay.as_deref(),
                live,
            ),
        },
        Command::Replay {
            recording,
            stage,
            chain,
            config,
            out,
        } => {
            let target = match stage {
                _ if chain => cascade::replay::Target::Chain,
                Some(s) => cascade::replay::Target::Stage(s.id()),
                None => anyhow::bail!("replay: give --stage NAME or --chain"),
            };
            let r = cascade::replay::replay(&recording, target, config.as_deref(), &out)?;
            print!("{r}");
            println!("  wrote {}/{{replay.json, replay.png}}", out.display());
            Ok(())
        }
        Command::Recover { file, out } => {
            let out = out.unwrap_or_else(|| {
                let stem = file
                    .file_stem()
                    .map_or("recording".into(), |s| s.to_string_lossy());
                file.with_file_name(format!("{stem}-recovered.mcap"))
            });
            if out == file {
                anyhow::bail!("--out {}: that is the file being recovered", out.display());
            }
            let r = recorder::read::recover(&file, &out).map_err(anyhow::Error::msg)?;
            match &r.cut {
                Some(why) => println!(
                    "  {}: cut ({why}); {} messages on {} channels recovered",
                    file.display(),
                    r.messages,
                    r.channels
                ),
                None => println!(
                    "  {}: whole; {} messages on {} channels copied",
                    file.display(),
                    r.messages,
                    r.channels
                ),
            }
            println!("  wrote {} (closed, indexed)", out.display());
            Ok(())
        }
        Command::Export { recording, out } => {
            let e = cascade::export::export(&recording, &out)?;
            for s in &e.segments {
                let n: u64 = s.messages.values().sum();
                match &s.unfinished {
                    None => println!("  {}: {n} messages, closed", s.path.display()),
                    Some(why) => println!("  {}: {n} messages; {why}", s.path.display()),
                }
            }
            println!(
                "  wrote {} cycles to {}/{{log.csv, samples.bin, timing.csv, summary.json{}}}",
                e.cycles,
                out.display(),
                if e.files
                    .iter()
                    .any(|f| f.extension().is_some_and(|x| x == "png"))
                {
                    ", *.png"
                } else {
                    ""
                }
            );
            Ok(())
        }
        Command::Campaign {
            merge:
                Some(CampaignMerge::Merge {
                    shards,
                    out,
                    no_plots,
                }),
            ..
        } => campaign_merge(&shards, &out, no_plots),
        Command::Campaign {
            merge: None,
            shard,
            config,
            out,
            runs,
            seed,
            no_plots,
        } => campaign(&config, &out, runs, seed, shard, no_plots),
        Command::Top { domain, hz, frames } => cascade::top::top(domain.as_deref(), hz, frames),
        Command::Ground {
            connect,
            listen,
            tls_ca,
            tls_cert,
            tls_key,
            watch_s,
            hz,
            send,
            to,
            yaw,
            speed,
            after,
            invalid,
            report,
        } => {
            let tls = match (tls_ca, tls_cert, tls_key) {
                (Some(root_ca), Some(cert), Some(key)) => Some(network::Tls { root_ca, cert, key }),
                _ => None,
            };
            let send = match (send, to) {
                (Some(v), Some(p)) if p.len() == 3 => {
                    Some((v, [p[0], p[1], p[2]], yaw, speed, after))
                }
                (Some(_), Some(p)) => {
                    anyhow::bail!("--to {p:?}: three coordinates x,y,z in m, e.g. --to 0,0,4")
                }
                _ => None,
            };
            let connect = if connect.is_empty() && listen.is_empty() {
                vec!["tcp/127.0.0.1:7447".to_string()]
            } else {
                connect
            };
            cascade::ground::ground(&cascade::ground::Request {
                link: network::Link {
                    listen,
                    connect,
                    tls,
                },
                watch_s,
                hz,
                send,
                invalid,
                report,
            })
        }
        Command::Stage { stage, args } => {
            let id = protocol::StageId::from_name(&stage)
                .ok_or_else(|| anyhow::anyhow!("stage {stage}: not in the registry"))?;
            cascade::pipeline::run_stage(id, &args)
                .map_err(|e| anyhow::anyhow!("{}: {e:#}", id.name()))
        }
        Command::Gains(g) => gains(g),
        Command::Bench(b) => cascade::bench_cli::bench(&b),
        Command::InstallService {
            config,
            out,
            name,
            unit_dir,
            cpus,
            user,
            restart_s,
            print,
        } => install_service(
            &config, &out, &name, &unit_dir, cpus, user, restart_s, print,
        ),
        Command::Doctor => {
            let findings = runtime::doctor::check();
            print!("{}", runtime::doctor::report(&findings));
            if runtime::doctor::worst(&findings) == runtime::doctor::Severity::Fail {
                std::process::exit(1);
            }
            Ok(())
        }
    }
}

#[cfg(feature = "lmi")]
fn gains(g: GainsCommand) -> Result<()> {
    use cascade::gains_cli;
    match g {
        GainsCommand::Certify {
            robust: Some(campaign),
            controller,
            decay,
            ..
        } => {
            if !cascade::robust_cli::certify_robust(&campaign, controller.as_deref(), decay)? {
                anyhow::bail!("not every controller is certified on the box");
            }
            Ok(())
        }
        GainsCommand::Certify {
            config,
            certificate,
            json,
            ..
        } => {
            let config = config.expect("clap requires --config without --robust");
            if !gains_cli::certify_cmd(&config, certificate.as_deref(), json)? {
                anyhow::bail!("not every loop is certified");
            }
            Ok(())
        }
        GainsCommand::Synthesize {
            robust: Some(campaign),
            controller: Some(controller),
            ..
        } => cascade::robust_cli::synthesize_robust(&campaign, &controller),
        GainsCommand::Synthesize {
            loop_name,
            spec,
            config,
            write,
            json,
            ..
        } => {
            let name = match loop_name {
                LoopArg::Position => "position",
                LoopArg::Attitude => "attitude",
            };
            let job = spec.any().then(|| (name.to_string(), spec.spec()));
            gains_cli::synthesize_cmd(job, config.as_deref(), write, json)
        }
    }
}

#[cfg(not(feature = "lmi"))]
fn gains(_: GainsCommand) -> Result<()> {
    Err(gains::GainsError::NoSolver.into())
}

fn campaign(
    config: &std::path::Path,
    out: &std::path::Path,
    runs: Option<usize>,
    seed: Option<u64>,
    shard: Option<cascade::campaign::Shard>,
    no_plots: bool,
) -> Result<()> {
    use cascade::campaign::{self, CampaignFile};
    let (mut c, cfg) = CampaignFile::load(config)?;
    if let Some(n) = runs {
        anyhow::ensure!(n >= 1, "--runs 0: allowed >= 1");
        c.campaign.runs = n;
    }
    if let Some(s) = seed {
        c.campaign.seed = s;
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mine = shard.map_or(c.campaign.runs, |s| s.runs(c.campaign.runs).count());
    let flights = (mine * c.campaign.controllers.len()) as u64;
    println!(
        "campaign {}: {} runs x {} controllers ({}), {} s each, seed {}, on {} threads",
        config.display(),
        c.campaign.runs,
        c.campaign.controllers.len(),
        c.campaign.controllers.join(", "),
        c.campaign.duration_s,
        c.campaign.seed,
        rayon::current_num_threads()
    );
    let bar = indicatif::ProgressBar::new(flights).with_style(
        indicatif::ProgressStyle::with_template(
            "  {bar:40} {pos}/{len} flights, {elapsed} elapsed, eta {eta}",
        )
        .expect("a valid template"),
    );
    let autopilots = autopilots_of(&c.campaign.controllers)?;
    let externals: Vec<(&str, &dyn campaign::External)> = autopilots
        .iter()
        .map(|(n, e)| (*n, e.as_ref() as &dyn campaign::External))
        .collect();
    let start = std::time::Instant::now();
    if let Some(s) = shard {
        let r = campaign::run_shard_with(&c, &cfg, s, &externals, &|| bar.inc(1))?;
        bar.finish_and_clear();
        let path = out.join(s.file_name());
        std::fs::write(&path, serde_json::to_string_pretty(&r)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        println!(
            "  shard {} of {}: {mine} runs, {flights} flights in {:.1} s; wrote {} (join the shards with `cascade campaign merge`)",
            s.index,
            s.count,
            start.elapsed().as_secs_f64(),
            path.display()
        );
        return Ok(());
    }
    let report = campaign::run_with(&c, &cfg, &externals, &|| bar.inc(1))?;
    bar.finish_and_clear();
    let wall = start.elapsed().as_secs_f64();
    let how = format!(
        "{flights} flights in {wall:.0} s on {} threads",
        rayon::current_num_threads()
    );
    write_campaign(&report, &config.display().to_string(), &how, out, no_plots)?;
    println!("  {flights} flights in {wall:.1} s");
    Ok(())
}

/// `cascade install-service`.
#[allow(clippy::too_many_arguments)]
fn install_service(
    config: &std::path::Path,
    out: &std::path::Path,
    name: &str,
    unit_dir: &std::path::Path,
    cpus: Option<String>,
    user: Option<String>,
    restart_s: u32,
    print: bool,
) -> Result<()> {
    anyhow::ensure!(
        !name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.@".contains(c)),
        "--name {name:?}: allowed letters, digits and - _ . @ (a systemd unit name)"
    );
    // the config must load here: a unit that cannot fly would restart-loop at boot
    config::FlightConfig::load(config).map_err(|e| anyhow::anyhow!("{e}"))?;
    let abs = |p: &std::path::Path| -> Result<PathBuf> {
        Ok(if p.is_absolute() {
            p.to_path_buf()
        } else {
            std::env::current_dir()?.join(p)
        })
    };
    let service = cascade::service::Service {
        exe: std::env::current_exe().context("finding this cascade binary")?,
        config: abs(config)?.canonicalize().context("the config's path")?,
        out: abs(out)?,
        workdir: std::env::current_dir()?,
        cpus: cpus.unwrap_or_else(cascade::service::online_cpus),
        user,
        restart_s,
    };
    let unit = service.unit();
    if print {
        print!("{unit}");
        return Ok(());
    }
    let path = unit_dir.join(format!("{name}.service"));
    std::fs::write(&path, &unit).with_context(|| format!("writing {}", path.display()))?;
    println!(
        "wrote {}; to start it now and at every boot: systemctl daemon-reload && systemctl enable --now {name}; its output: journalctl -u {name}",
        path.display()
    );
    Ok(())
}

/// The real autopilots a campaign's `controllers` name, each from the build its environment
/// gives (ArduPilot: `ARDUPILOT_SITL_DIR`; PX4: `PX4_SITL_DIR`).
#[cfg(feature = "autopilots")]
fn autopilots_of(
    controllers: &[String],
) -> Result<Vec<(&'static str, Box<dyn cascade::campaign::External>)>> {
    let mut v: Vec<(&'static str, Box<dyn cascade::campaign::External>)> = Vec::new();
    if controllers.iter().any(|c| c == "ardupilot") {
        let sitl = autopilot_sitl::ardupilot::ArduPilotSitl::from_env()
            .context("campaign.controllers names ardupilot")?;
        v.push(("ardupilot", Box::new(sitl)));
    }
    if controllers.iter().any(|c| c == "px4") {
        let sitl =
            autopilot_sitl::px4::Px4Sitl::from_env().context("campaign.controllers names px4")?;
        v.push(("px4", Box::new(sitl)));
    }
    Ok(v)
}

/// Without the `autopilots` feature a campaign naming one is refused, naming the feature.
#[cfg(not(feature = "autopilots"))]
fn autopilots_of(
    controllers: &[String],
) -> Result<Vec<(&'static str, Box<dyn cascade::campaign::External>)>> {
    if let Some(c) = controllers
        .iter()
        .find(|c| cascade::campaign::is_external(c))
    {
        anyhow::bail!(
            "campaign.controllers names {c}: this cascade was built without the `autopilots` feature (cargo build --release --features autopilots)"
        );
    }
    Ok(Vec::new())
}

/// campaign.json, campaign.md and the plots of `report`; `how` says how it was flown.
fn write_campaign(
    report: &cascade::campaign::Report,
    name: &str,
    how: &str,
    out: &std::path::Path,
    no_plots: bool,
) -> Result<()> {
    let c = &report.campaign;
    let json = serde_json::to_string_pretty(report)?;
    std::fs::write(out.join("campaign.json"), json + "\n")?;
    let table = cascade::campaign::table(report);
    let md = format!(
        "# Campaign {name}\n\n{} runs per controller, seed {}, {} s flights, errors over [{}, {}] s; {how}.\n\n{table}",
        c.campaign.runs,
        c.campaign.seed,
        c.campaign.duration_s,
        c.campaign.window_s[0],
        c.campaign.window_s[1],
    );
    std::fs::write(out.join("campaign.md"), md)?;
    print!("{table}");
    let mut files = vec!["campaign.json", "campaign.md"];
    if !no_plots {
        cascade::plot::campaign(report, out).map_err(|e| anyhow::anyhow!("plots: {e}"))?;
        files.extend(["campaign_rms_cdf.png", "campaign_vs_uncertainty.png"]);
    }
    println!("  wrote {}/{{{}}}", out.display(), files.join(", "));
    Ok(())
}

/// `cascade campaign merge`: the shards in `paths` (folders or files) joined.
fn campaign_merge(paths: &[PathBuf], out: &std::path::Path, no_plots: bool) -> Result<()> {
    use cascade::campaign::ShardReport;
    let mut files = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut inside: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("reading {}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| {
                    f.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| n.starts_with("shard-") && n.ends_with(".json"))
                })
                .collect();
            anyhow::ensure!(
                !inside.is_empty(),
                "campaign merge: {} holds no shard-K-of-N.json",
                p.display()
            );
            inside.sort();
            files.extend(inside);
        } else {
            files.push(p.clone());
        }
    }
    let shards = files
        .iter()
        .map(|f| {
            let text =
                std::fs::read_to_string(f).with_context(|| format!("reading {}", f.display()))?;
            serde_json::from_str::<ShardReport>(&text)
                .with_context(|| format!("{} is not a campaign shard", f.display()))
        })
        .collect::<Result<Vec<_>>>()?;
    let n = shards.len();
    let report = cascade::campaign::merge(shards)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let how = format!("merged from {n} shards");
    write_campaign(&report, "(merged)", &how, out, no_plots)
}

/// A stage `cascade replay` can rerun.
#[derive(Clone, Copy, Debug, ValueEnum)]
enum ReplayStage {
    Estimator,
    OuterLoop,
    InnerLoop,
}

impl ReplayStage {
    fn id(self) -> protocol::StageId {
        match self {
            ReplayStage::Estimator => protocol::StageId::Estimator,
            ReplayStage::OuterLoop => protocol::StageId::OuterLoop,
            ReplayStage::InnerLoop => protocol::StageId::InnerLoop,
        }
    }
}
