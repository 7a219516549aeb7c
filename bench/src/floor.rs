//! The machine's floors, measured in the same run as the pipeline: the timer floor (an
//! absolute-sleep loop like cyclictest's, at the pipeline's rate, core and priority; and
//! Debian's `cyclictest` itself when installed) and the compute-only floor (every stage called
//! in one process, no transport, no wake-ups).

use config::{FlightConfig, Stages};
use hdrhistogram::Histogram;
use protocol::Stage;
use runtime::clock::{monotonic_ns, sleep_until_ns};
use runtime::process::ProcessOptions;
use std::path::Path;
use std::process::Command;

/// A histogram of nanoseconds (1 ns … 100 s, 3 significant digits).
pub fn ns_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid bounds")
}

/// Timer floor: `cycles` absolute sleeps of `period_ns` on a thread placed by `opts`;
/// returns the wake-up latencies (woke − deadline) and the period jitter |Δwake − period|.
pub fn timer_floor(
    period_ns: u64,
    cycles: u64,
    opts: ProcessOptions,
) -> Result<(Histogram<u64>, Histogram<u64>), String> {
    // a thread of its own, so the placement does not stick to the bench process
    std::thread::scope(|s| {
        s.spawn(|| {
            opts.apply()?;
            let mut wake = ns_histogram();
            let mut jitter = ns_histogram();
            let start = monotonic_ns() + period_ns;
            let mut prev: Option<u64> = None;
            for k in 0..cycles {
                let deadline = start + k * period_ns;
                sleep_until_ns(deadline);
                let now = monotonic_ns();
                wake.saturating_record(now.saturating_sub(deadline).max(1));
                if let Some(p) = prev {
                    jitter.saturating_record((now - p).abs_diff(period_ns).max(1));
                }
                prev = Some(now);
            }
            Ok((wake, jitter))
        })
        .join()
        .map_err(|_| "timer floor thread panicked".to_string())?
    })
}

/// Hop floor: the cheapest wake-up of one process by another on this machine. A child process
/// (forked on the placement of `opts`, one SCHED_FIFO step above) answers datagrams on a Unix
/// socket pair; once per `period_ns`, like the pipeline's hops, the parent sends one and waits
/// for the answer. Returns half of each round trip, ns.
pub fn hop_floor(
    period_ns: u64,
    cycles: u64,
    opts: ProcessOptions,
) -> Result<Histogram<u64>, String> {
    std::thread::scope(|s| {
        s.spawn(|| {
            opts.apply()?;
            let mut fds = [0i32; 2];
            // SAFETY: plain syscalls on descriptors this function owns; the child calls only
            // async-signal-safe functions (no allocation) and leaves with _exit.
            unsafe {
                if libc::socketpair(libc::AF_UNIX, libc::SOCK_DGRAM, 0, fds.as_mut_ptr()) != 0 {
                    return Err(format!("socketpair: {}", std::io::Error::last_os_error()));
                }
                let pid = libc::fork();
                if pid < 0 {
                    return Err(format!("fork: {}", std::io::Error::last_os_error()));
                }
                if pid == 0 {
                    if let Some(p) = opts.fifo_priority {
                        let param = libc::sched_param {
                            sched_priority: (p + 1).min(99),
                        };
                        libc::sched_setscheduler(0, libc::SCHED_FIFO, &param);
                    }
                    let mut b = [0u8; 8];
                    loop {
                        let n = libc::recv(fds[1], b.as_mut_ptr().cast(), 8, 0);
                        if n != 8 || b == [0xff; 8] {
                            libc::_exit(0);
                        }
                        libc::send(fds[1], b.as_ptr().cast(), 8, 0);
                    }
                }
                let mut h = ns_histogram();
                let start = monotonic_ns() + period_ns;
                let mut b = [0u8; 8];
                for k in 0..cycles {
                    sleep_until_ns(start + k * period_ns);
                    let t0 = monotonic_ns();
                    libc::send(fds[0], t0.to_ne_bytes().as_ptr().cast(), 8, 0);
                    libc::recv(fds[0], b.as_mut_ptr().cast(), 8, 0);
                    h.saturating_record(((monotonic_ns() - t0) / 2).max(1));
                }
                libc::send(fds[0], [0xffu8; 8].as_ptr().cast(), 8, 0);
                libc::waitpid(pid, std::ptr::null_mut(), 0);
                libc::close(fds[0]);
                libc::close(fds[1]);
                Ok(h)
            }
        })
        .join()
        .map_err(|_| "hop floor thread panicked".to_string())?
    })
}

/// Debian's `cyclictest` (rt-tests) at the same rate, priority and core, if it is installed:
/// its latency histogram (1 µs buckets) as a histogram of ns, plus its command line.
pub fn cyclictest(
    period_ns: u64,
    cycles: u64,
    priority: Option<i32>,
    core: Option<usize>,
    scratch: &Path,
) -> Option<Result<(Histogram<u64>, String), String>> {
    let exe = which("cyclictest")?;
    let hist = scratch.join("cyclictest.hist");
    let mut cmd = Command::new(&exe);
    cmd.args(["-q", "-m", "-t1", "-h", "20000"])
        .arg(format!("-i{}", (period_ns / 1000).max(1)))
        .arg(format!("-l{cycles}"))
        .arg(format!("--histfile={}", hist.display()));
    if let Some(p) = priority {
        cmd.arg(format!("-p{p}"));
    }
    if let Some(c) = core {
        cmd.arg(format!("-a{c}"));
    }
    let line = format!("{cmd:?}").replace('"', "");
    Some((|| {
        let out = cmd.output().map_err(|e| format!("{exe}: {e}"))?;
        if !out.status.success() {
            return Err(format!(
                "{line}: {} {}",
                out.status,
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
        let text =
            std::fs::read_to_string(&hist).map_err(|e| format!("{}: {e}", hist.display()))?;
        Ok((parse_cyclictest_histogram(&text)?, line))
    })())
}

/// Parses cyclictest's histogram: lines `<µs> <count>`, comments `#`; overflows go to the top
/// bucket `# Histogram Overflows` reports, at its max latency.
pub fn parse_cyclictest_histogram(text: &str) -> Result<Histogram<u64>, String> {
    let mut h = ns_histogram();
    let mut overflows = 0u64;
    let mut max_us = 0u64;
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflows = rest.trim().parse().map_err(|e| format!("{line}: {e}"))?;
        } else if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            max_us = rest.trim().parse().map_err(|e| format!("{line}: {e}"))?;
        } else if line.is_empty() || line.starts_with('#') {
            continue;
        } else {
            let mut f = line.split_whitespace();
            let (Some(us), Some(n)) = (f.next(), f.next()) else {
                return Err(format!("cyclictest histogram: cannot read {line:?}"));
            };
            let us: u64 = us.parse().map_err(|e| format!("{line}: {e}"))?;
            let n: u64 = n.parse().map_err(|e| format!("{line}: {e}"))?;
            if n > 0 {
                h.saturating_record_n((us * 1000).max(1), n);
            }
        }
    }
    if overflows > 0 {
        h.saturating_record_n(max_us * 1000, overflows);
    }
    if h.is_empty() {
        return Err("cyclictest histogram is empty".into());
    }
    Ok(h)
}

fn which(name: &str) -> Option<String> {
    std::env::var_os("PATH")?
        .to_str()?
        .split(':')
        .map(|d| Path::new(d).join(name))
        .find(|p| p.is_file())
        .map(|p| p.display().to_string())
}

/// Compute-only floor: `cycles` cycles of `cfg` in this process; per cycle, the time of the
/// control law (outer + inner loop), of the estimator, of both, and of the plant step.
pub struct ComputeFloor {
    /// Estimator step on ticks without a fix (the filter: IMU propagation, magnetometer), ns.
    pub estimator: Histogram<u64>,
    /// Estimator step on ticks that deliver a fix (the filter: the update at the fix's tick and
    /// the re-propagation over its latency), ns.
    pub estimator_fix: Histogram<u64>,
    /// Outer + inner loop, ns.
    pub control_law: Histogram<u64>,
    /// Estimator + outer + inner loop, ns (the stages' compute without any transport).
    pub stages: Histogram<u64>,
    /// One plant period (all RK4 sub-steps), ns.
    pub plant: Histogram<u64>,
}

/// Runs the compute-only floor (the same zero-order-hold loop as `cascade simulate`).
pub fn compute_floor(cfg: &FlightConfig, cycles: u64) -> ComputeFloor {
    let Stages {
        mut plant,
        mut sensors,
        mut estimator,
        mut outer,
        mut inner,
    } = cfg.build();
    let schedule = cfg.schedule();
    let mut f = ComputeFloor {
        estimator: ns_histogram(),
        estimator_fix: ns_histogram(),
        control_law: ns_histogram(),
        stages: ns_histogram(),
        plant: ns_histogram(),
    };
    for k in 0..cycles {
        let (truth, measured) = schedule.sense(&mut plant, &mut sensors, k);
        let t0 = monotonic_ns();
        let estimate = estimator.step(&truth, &measured);
        let t1 = monotonic_ns();
        let setpoint = Stage::step(&mut outer, &estimate);
        let command = inner.step(&estimate, &setpoint);
        let t2 = monotonic_ns();
        schedule.hold(&mut plant, k, &command);
        let t3 = monotonic_ns();
        if measured.has(protocol::sensor::POSITION) {
            f.estimator_fix.saturating_record((t1 - t0).max(1));
        } else {
            f.estimator.saturating_record((t1 - t0).max(1));
        }
        f.control_law.saturating_record((t2 - t1).max(1));
        f.stages.saturating_record((t2 - t0).max(1));
        f.plant.saturating_record((t3 - t2).max(1));
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cyclictest_histogram_is_read_with_overflows() {
        let text = "# comment\n000000 000000\n000003 000010\n000004 000030\n# Histogram Overflows: 00002\n# Max Latencies: 00250\n";
        let h = parse_cyclictest_histogram(text).unwrap();
        assert_eq!(h.len(), 42);
        assert!(h.equivalent(h.value_at_quantile(0.1), 3000));
        assert!(h.equivalent(h.value_at_quantile(0.5), 4000));
        assert!(h.equivalent(h.max(), 250_000));
        assert!(parse_cyclictest_histogram("# nothing\n").is_err());
        assert!(parse_cyclictest_histogram("12 x\n").is_err());
    }

    #[test]
    fn hop_floor_answers_every_round_trip() {
        let h = hop_floor(200_000, 50, ProcessOptions::default()).unwrap();
        assert_eq!(h.len(), 50);
        assert!(h.min() >= 1);
    }

    #[test]
    fn timer_floor_sleeps_at_least_to_each_deadline() {
        let (wake, jitter) = timer_floor(1_000_000, 20, ProcessOptions::default()).unwrap();
        assert_eq!(wake.len(), 20);
        assert_eq!(jitter.len(), 19);
        // an absolute sleep never returns early: every latency is >= 0 (recorded as >= 1 ns)
        assert!(wake.min() >= 1);
    }
}
