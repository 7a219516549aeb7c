//! What real-time flight needs of this machine, checked for real: each right is tried (a
//! SCHED_FIFO priority taken and given back, the pages locked and unlocked,
//! /dev/cpu_dma_latency opened), each setting read from the kernel, and each finding said with
//! what a flight does without it and the exact fix — what ros2_control's real-time guide asks
//! of a machine, and what `cascade doctor` prints. A [`Severity::Fail`] means a flight would
//! not be real-time; a [`Severity::Warn`] means it would be, with longer latency tails.

use std::fmt::Write as _;

/// How much a finding matters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    /// What real-time flight needs is there.
    Ok,
    /// A flight is real-time without it, with longer tails.
    Warn,
    /// A flight would not be real-time.
    Fail,
}

/// One check's finding.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Finding {
    /// What was checked.
    pub name: &'static str,
    /// How much it matters.
    pub severity: Severity,
    /// What was found.
    pub found: String,
    /// What a flight does without it (empty when all is well).
    pub without: String,
    /// The exact fix (empty when all is well).
    pub fix: String,
}

impl Finding {
    fn ok(name: &'static str, found: String) -> Self {
        Self {
            name,
            severity: Severity::Ok,
            found,
            without: String::new(),
            fix: String::new(),
        }
    }

    fn not(
        name: &'static str,
        severity: Severity,
        found: String,
        without: &str,
        fix: &str,
    ) -> Self {
        Self {
            name,
            severity,
            found,
            without: without.into(),
            fix: fix.into(),
        }
    }
}

/// The SCHED_FIFO priority the pipeline's stages ask for at most (`pipeline.fifo_priority`).
const FIFO_PRIORITY: i32 = 80;
/// /dev/shm below this much free space cannot hold a flight's iceoryx2 segments, bytes.
const SHM_MIN_FREE: u64 = 64 << 20;
/// CAP_SYS_NICE and CAP_IPC_LOCK, bits of /proc/self/status CapEff.
const CAP_SYS_NICE: u32 = 23;
const CAP_IPC_LOCK: u32 = 14;

/// Every check, in the order printed.
pub fn check() -> Vec<Finding> {
    vec![
        sched_fifo(),
        memlock(),
        cpus(),
        governor(),
        dma_latency(),
        preempt_rt(),
        shm(),
        clocksource(),
    ]
}

/// The worst severity of `findings` (Ok when empty).
pub fn worst(findings: &[Finding]) -> Severity {
    findings
        .iter()
        .map(|f| f.severity)
        .max()
        .unwrap_or(Severity::Ok)
}

/// The findings as the report `cascade doctor` prints.
pub fn report(findings: &[Finding]) -> String {
    let mut s = String::new();
    for f in findings {
        let tag = match f.severity {
            Severity::Ok => "ok  ",
            Severity::Warn => "warn",
            Severity::Fail => "FAIL",
        };
        let _ = writeln!(s, "[{tag}] {}: {}", f.name, f.found);
        if !f.without.is_empty() {
            let _ = writeln!(s, "       without it: {}", f.without);
        }
        if !f.fix.is_empty() {
            let _ = writeln!(s, "       fix: {}", f.fix);
        }
    }
    let verdict = match worst(findings) {
        Severity::Ok => "this machine can fly the pipeline in real time",
        Severity::Warn => {
            "this machine can fly the pipeline in real time, with longer latency tails (warnings above)"
        }
        Severity::Fail => "a flight here would not be real-time (FAIL above)",
    };
    let _ = writeln!(s, "{verdict}");
    s
}

fn read(path: &str) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_string())
}

/// Whether this process holds capability `bit` (CapEff of /proc/self/status).
fn has_capability(bit: u32) -> bool {
    read("/proc/self/status")
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("CapEff:"))
                .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
        })
        .is_some_and(|caps| caps & (1 << bit) != 0)
}

/// A resource limit's soft value, "unlimited" or a number.
fn limit(resource: libc::__rlimit_resource_t) -> (u64, String) {
    let mut l = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: plain syscall with a valid pointer.
    unsafe { libc::getrlimit(resource, &mut l) };
    let v = l.rlim_cur;
    let s = if v == libc::RLIM_INFINITY {
        "unlimited".to_string()
    } else {
        v.to_string()
    };
    (v, s)
}

fn sched_fifo() -> Finding {
    let name = "SCHED_FIFO (RLIMIT_RTPRIO / CAP_SYS_NICE)";
    let (_, rtprio) = limit(libc::RLIMIT_RTPRIO);
    let cap = has_capability(CAP_SYS_NICE);
    // tried for real on this thread, then given back
    let param = libc::sched_param {
        sched_priority: FIFO_PRIORITY,
    };
    // SAFETY: plain syscalls on the calling thread with valid pointers.
    let (took, err) = unsafe {
        let old = libc::sched_getscheduler(0);
        let mut old_param = libc::sched_param { sched_priority: 0 };
        libc::sched_getparam(0, &mut old_param);
        if libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0 {
            libc::sched_setscheduler(0, old, &old_param);
            (true, String::new())
        } else {
            (false, std::io::Error::last_os_error().to_string())
        }
    };
    let found = format!(
        "priority {FIFO_PRIORITY} {} (RLIMIT_RTPRIO {rtprio}, CAP_SYS_NICE {})",
        if took {
            "taken".to_string()
        } else {
            format!("refused: {err}")
        },
        if cap { "held" } else { "not held" }
    );
    if took {
        Finding::ok(name, found)
    } else {
        Finding::not(
            name,
            Severity::Fail,
            found,
            "every stage runs on the normal scheduler (pipeline.fifo = \"auto\"; \"on\" refuses to fly): any other process delays a control cycle, tails of milliseconds under load",
            "run as root, or grant it: `setcap cap_sys_nice+ep target/release/cascade`, or `@realtime - rtprio 98` in /etc/security/limits.d/ (and the user in group realtime), or LimitRTPRIO=98 in a systemd unit",
        )
    }
}

fn memlock() -> Finding {
    let name = "mlockall (RLIMIT_MEMLOCK / CAP_IPC_LOCK)";
    let (_, memlock) = limit(libc::RLIMIT_MEMLOCK);
    let cap = has_capability(CAP_IPC_LOCK);
    // SAFETY: plain syscalls; the pages of this process are locked and at once unlocked.
    let (took, err) = unsafe {
        if libc::mlockall(libc::MCL_CURRENT) == 0 {
            libc::munlockall();
            (true, String::new())
        } else {
            (false, std::io::Error::last_os_error().to_string())
        }
    };
    let found = format!(
        "{} (RLIMIT_MEMLOCK {memlock} bytes, CAP_IPC_LOCK {})",
        if took {
            "locked this process's pages".to_string()
        } else {
            format!("refused: {err}")
        },
        if cap { "held" } else { "not held" }
    );
    if took {
        Finding::ok(name, found)
    } else {
        Finding::not(
            name,
            Severity::Fail,
            found,
            "a stage's pages can be paged out or faulted in inside the hot loop (a major fault costs milliseconds)",
            "run as root, or `@realtime - memlock unlimited` in /etc/security/limits.d/, or LimitMEMLOCK=infinity in a systemd unit",
        )
    }
}

fn cpus() -> Finding {
    let name = "CPU set (isolcpus / nohz_full)";
    let online = crate::process::core_count();
    // SAFETY: plain syscall with a valid, zeroed set.
    let allowed = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0 {
            libc::CPU_COUNT(&set) as usize
        } else {
            0
        }
    };
    let isolated = read("/sys/devices/system/cpu/isolated").unwrap_or_default();
    let nohz = read("/sys/devices/system/cpu/nohz_full").unwrap_or_default();
    let shown = |s: &str| {
        if s.is_empty() || s == "(null)" {
            "none".to_string()
        } else {
            s.to_string()
        }
    };
    let found = format!(
        "{allowed} of {online} cores allowed to this process; isolated: {}; nohz_full: {}",
        shown(&isolated),
        shown(&nohz)
    );
    if online < 2 {
        return Finding::not(
            name,
            Severity::Fail,
            found,
            "the control stages and everything else share one core: no placement can keep a cycle free of the rest",
            "a machine (or VM) with at least two cores",
        );
    }
    if shown(&isolated) == "none" {
        Finding::not(
            name,
            Severity::Warn,
            found,
            "the control core is shared with the kernel's and other processes' work (the supervisor pins the stages, but nothing keeps others off that core)",
            &format!(
                "boot with `isolcpus={c} nohz_full={c} rcu_nocbs={c}` on the kernel command line and give the control core to the pipeline (`pipeline.cores`)",
                c = online - 1
            ),
        )
    } else {
        Finding::ok(name, found)
    }
}

fn governor() -> Finding {
    let name = "CPU frequency governor";
    let governors: Vec<String> = (0..crate::process::core_count())
        .filter_map(|c| {
            read(&format!(
                "/sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"
            ))
        })
        .collect();
    if governors.is_empty() {
        return Finding::ok(
            name,
            "no cpufreq on this machine (a VM, or a fixed clock): the host decides".into(),
        );
    }
    let found = governors.join(" ");
    if governors.iter().all(|g| g == "performance") {
        Finding::ok(name, found)
    } else {
        Finding::not(
            name,
            Severity::Warn,
            found,
            "a core clocks down between cycles and the next cycle first pays for speeding up",
            "`cpupower frequency-set -g performance` (or echo performance > /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor)",
        )
    }
}

fn dma_latency() -> Finding {
    let name = "/dev/cpu_dma_latency";
    match crate::process::CpuDmaLatency::zero() {
        Ok(held) => {
            drop(held);
            Finding::ok(
                name,
                "0 µs can be requested (the supervisor holds it during a flight)".into(),
            )
        }
        Err(e) => Finding::not(
            name,
            Severity::Warn,
            e,
            "CPUs may enter deep idle states, and a wake-up first pays for leaving one (here: the plant's wake-up p50 24 → 50 µs)",
            "run as root, or give the flight's user write access to /dev/cpu_dma_latency (a udev rule: KERNEL==\"cpu_dma_latency\", GROUP=\"realtime\", MODE=\"0660\")",
        ),
    }
}

fn preempt_rt() -> Finding {
    let name = "kernel preemption";
    let realtime = read("/sys/kernel/realtime").is_some_and(|v| v == "1");
    let version = read("/proc/sys/kernel/version").unwrap_or_default();
    let preempt = read("/sys/kernel/debug/sched/preempt").unwrap_or_default();
    let found = if realtime || version.contains("PREEMPT_RT") {
        format!("PREEMPT_RT ({version})")
    } else if version.contains("PREEMPT_DYNAMIC") || version.contains("PREEMPT") {
        format!("not PREEMPT_RT: {version} {preempt}")
    } else {
        format!("not PREEMPT_RT, not preemptible: {version}")
    };
    if found.starts_with("PREEMPT_RT") {
        Finding::ok(name, found)
    } else {
        Finding::not(
            name,
            Severity::Warn,
            found,
            "a cycle can wait behind a non-preemptible kernel section: the worst case is not bounded (tails of 100 µs to ms, docs/bench.md)",
            "a PREEMPT_RT kernel (Debian: `apt install linux-image-rt-amd64`, or -rt-arm64), booted",
        )
    }
}

fn shm() -> Finding {
    let name = "/dev/shm (iceoryx2)";
    // SAFETY: statvfs with a valid C string and a zeroed out-struct.
    let free = unsafe {
        let mut st: libc::statvfs = std::mem::zeroed();
        if libc::statvfs(c"/dev/shm".as_ptr(), &mut st) == 0 {
            Some((
                st.f_bavail as u64 * st.f_frsize as u64,
                st.f_blocks as u64 * st.f_frsize as u64,
            ))
        } else {
            None
        }
    };
    let probe = std::env::temp_dir().join(format!("cascade-doctor-{}", std::process::id()));
    let writable = std::fs::write("/dev/shm/cascade-doctor-probe", b"")
        .and_then(|_| std::fs::remove_file("/dev/shm/cascade-doctor-probe"))
        .is_ok();
    let tmp_ok = std::fs::write(&probe, b"")
        .and_then(|_| std::fs::remove_file(&probe))
        .is_ok();
    let Some((free, size)) = free else {
        return Finding::not(
            name,
            Severity::Fail,
            "/dev/shm is not mounted".into(),
            "iceoryx2 has nowhere to put its shared-memory segments: no flight starts",
            "mount it: `mount -t tmpfs -o size=512m tmpfs /dev/shm` (a container: `--shm-size=512m`)",
        );
    };
    let found = format!(
        "{} MiB free of {} MiB, {}; {} {}",
        free >> 20,
        size >> 20,
        if writable { "writable" } else { "not writable" },
        std::env::temp_dir().display(),
        if tmp_ok {
            "writable (iceoryx2's node files)"
        } else {
            "not writable (iceoryx2's node files)"
        }
    );
    if !writable || !tmp_ok || free < SHM_MIN_FREE {
        Finding::not(
            name,
            Severity::Fail,
            found,
            "iceoryx2 cannot create a flight's segments or node files: the flight does not start",
            "free /dev/shm (stale iceoryx2 files: `rm /dev/shm/iox2_*` when no flight runs) or enlarge it (`mount -o remount,size=512m /dev/shm`; a container: `--shm-size=512m`)",
        )
    } else {
        Finding::ok(name, found)
    }
}

fn clocksource() -> Finding {
    let name = "clock source";
    let current = read("/sys/devices/system/clocksource/clocksource0/current_clocksource")
        .unwrap_or_default();
    let found = if current.is_empty() {
        "unknown".to_string()
    } else {
        current.clone()
    };
    // reading the time on every cycle: tsc (and a VM's kvm-clock, arm's arch_sys_counter)
    // read in user space, hpet and acpi_pm trap into the kernel for each read
    if ["hpet", "acpi_pm", "jiffies"].contains(&current.as_str()) {
        Finding::not(
            name,
            Severity::Warn,
            found,
            "every clock read is a system call (microseconds): timestamps and deadlines cost more",
            "boot with `clocksource=tsc tsc=reliable` where the TSC is stable",
        )
    } else {
        Finding::ok(name, found)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_verdict_is_the_worst_finding() {
        let ok = Finding::ok("a", "fine".into());
        let warn = Finding::not("b", Severity::Warn, "meh".into(), "slower", "do x");
        let fail = Finding::not("c", Severity::Fail, "no".into(), "not real-time", "do y");
        assert_eq!(worst(&[]), Severity::Ok);
        assert_eq!(worst(&[ok.clone(), warn.clone()]), Severity::Warn);
        assert_eq!(
            worst(&[warn.clone(), fail.clone(), ok.clone()]),
            Severity::Fail
        );
        let r = report(&[ok, warn, fail]);
        assert!(r.contains("[ok  ] a: fine"), "{r}");
        assert!(
            r.contains("[warn] b: meh\n       without it: slower\n       fix: do x"),
            "{r}"
        );
        assert!(r.contains("[FAIL] c: no"), "{r}");
        assert!(
            r.ends_with("a flight here would not be real-time (FAIL above)\n"),
            "{r}"
        );
    }
}
