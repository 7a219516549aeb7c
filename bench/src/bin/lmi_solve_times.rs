//! Solve times of the LMI gain designs: each problem solved `--runs` times in this process,
//! wall time of the whole call (build, solve, independent check) into an hdrhistogram,
//! reported as percentiles and as the ratio of medians to plain Theorem 1 certification.

use bench::{header, micros_histogram, row};
use clap::Parser;
use gains::design::{certify, synthesize};
use gains::{Spec, Structure};
use std::time::Instant;
use vehicle::PdGains;

/// A named problem to time.
type Problem = (&'static str, Box<dyn Fn()>);

#[derive(Parser)]
#[command(about = "LMI solve-time benchmark (single-threaded OpenBLAS)")]
struct Args {
    /// Solves per problem.
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    runs: u32,
}

fn main() {
    let args = Args::parse();
    let paper = PdGains::diagonal([20.0, 20.0, 30.0], [10.0, 10.0, 28.0]);
    let full = Structure::Full;
    let problems: Vec<Problem> = vec![
        (
            "Theorem 1 certificate (6x6, paper gains)",
            Box::new(move || drop(certify(&paper).unwrap())),
        ),
        (
            "decay rate, per axis",
            Box::new(|| {
                drop(
                    synthesize(&Spec {
                        decay_rate: Some(2.0),
                        ..Default::default()
                    })
                    .unwrap(),
                )
            }),
        ),
        (
            "decay + input bound, per axis",
            Box::new(|| {
                drop(
                    synthesize(&Spec {
                        decay_rate: Some(2.0),
                        max_input: Some(20.0),
                        ..Default::default()
                    })
                    .unwrap(),
                )
            }),
        ),
        (
            "decay + input bound, full 3x3",
            Box::new(move || {
                drop(
                    synthesize(&Spec {
                        decay_rate: Some(2.0),
                        max_input: Some(20.0),
                        structure: full,
                        ..Default::default()
                    })
                    .unwrap(),
                )
            }),
        ),
        (
            "disk + damping + strip, per axis",
            Box::new(|| {
                drop(
                    synthesize(&Spec {
                        decay_rate: Some(2.0),
                        disk_center: Some(-6.0),
                        disk_radius: Some(5.0),
                        min_damping: Some(0.7),
                        max_decay_rate: Some(10.0),
                        ..Default::default()
                    })
                    .unwrap(),
                )
            }),
        ),
        (
            "H-inf + decay + input bound, per axis",
            Box::new(|| {
                drop(
                    synthesize(&Spec {
                        hinf: true,
                        decay_rate: Some(1.0),
                        max_input: Some(40.0),
                        ..Default::default()
                    })
                    .unwrap(),
                )
            }),
        ),
        (
            "H-inf + decay + input bound, full 3x3",
            Box::new(move || {
                drop(
                    synthesize(&Spec {
                        hinf: true,
                        decay_rate: Some(1.0),
                        max_input: Some(40.0),
                        structure: full,
                        ..Default::default()
                    })
                    .unwrap(),
                )
            }),
        ),
    ];
    println!(
        "{} runs per problem; wall time per call incl. the independent check\n",
        args.runs
    );
    println!("{}", header());
    let mut baseline = 0.0;
    for (name, f) in &problems {
        f(); // warm-up: page faults, BLAS init
        let mut h = micros_histogram();
        for _ in 0..args.runs {
            let t = Instant::now();
            f();
            h.record((t.elapsed().as_micros() as u64).max(1))
                .expect("within bounds");
        }
        if baseline == 0.0 {
            baseline = h.value_at_quantile(0.5) as f64;
        }
        println!("{}", row(name, &h, baseline));
    }
}
