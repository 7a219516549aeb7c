//! `cascade`: the command line of the cascade flight-control pipeline.

use anyhow::{Context, Result};
use cascade::{csv, plot, sim, summary};
use clap::{Parser, Subcommand};
use config::FlightConfig;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "cascade",
    version,
    about = "Exact nonlinear cascade flight control: simulate, and soon fly, bench and tune"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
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
    },
}

fn main() -> std::process::ExitCode {
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Simulate {
            config,
            out,
            no_plots,
        } => {
            let cfg = FlightConfig::load(&config)?;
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
    }
}
