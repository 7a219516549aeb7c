//! Process placement and real-time options, applied once at start, before any loop.

/// Placement and scheduling of a stage process.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ProcessOptions {
    /// Allowed CPU cores as a bit mask (bit i = core i); `None` = any.
    pub cores: Option<u64>,
    /// Run under SCHED_FIFO at this priority (1–99).
    pub fifo_priority: Option<i32>,
    /// A refused SCHED_FIFO is a warning, not an error (`pipeline.fifo = "auto"`).
    pub fifo_optional: bool,
    /// Lock all pages in memory (no page faults in the loop).
    pub mlockall: bool,
}

/// Holds `/dev/cpu_dma_latency` at 0 µs while alive: the kernel keeps every CPU out of deep
/// idle states, so a timer or a wake-up does not first pay for leaving one (cyclictest does the
/// same). Measured here: the plant tick's wake-up p50 50 → 24 µs, sensor→actuator p99 ~80 →
/// ~50 µs. System-wide; released when dropped.
pub struct CpuDmaLatency(#[allow(dead_code)] std::fs::File);

impl CpuDmaLatency {
    /// Requests 0 µs (needs root, or write access to the device).
    pub fn zero() -> Result<Self, String> {
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")
            .map_err(|e| format!("/dev/cpu_dma_latency: {e}"))?;
        f.write_all(&0i32.to_ne_bytes())
            .map_err(|e| format!("/dev/cpu_dma_latency: {e}"))?;
        Ok(Self(f))
    }
}

/// Number of CPU cores online on this machine (not `available_parallelism`, which counts only
/// the cores of this process's affinity mask — a pinned supervisor's child would see one).
pub fn core_count() -> usize {
    // SAFETY: plain sysconf query.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    if n >= 1 { n as usize } else { 1 }
}

/// True when this process may use SCHED_FIFO (root, or a non-zero RLIMIT_RTPRIO).
pub fn fifo_permitted() -> bool {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: plain syscalls with valid pointers.
    unsafe {
        libc::geteuid() == 0
            || (libc::getrlimit(libc::RLIMIT_RTPRIO, &mut lim) == 0 && lim.rlim_cur > 0)
    }
}

/// Pins the calling thread to the cores of `mask`, and checks that it took. (A child inherits
/// its parent's mask, so this must be able to widen it.)
///
/// Why `sched_setaffinity` and not the design card's `core_affinity` crate: its
/// `set_for_current(CoreId { id })` can widen the mask (it sets any online core, whatever the
/// caller's mask), but it pins to exactly one core, and the one-core placement keeps the logger
/// and the supervisor on a set, every core but the control core; and it returns only a `bool`,
/// where this names the kernel's reason (EINVAL for a core that is offline, EPERM in a cpuset)
/// and checks the mask the kernel kept. Its `get_core_ids()` reads the caller's current mask,
/// which is the trap a pinned supervisor's children fell into ([`core_count`] counts the cores
/// online instead).
pub fn set_affinity(mask: u64) -> Result<(), String> {
    let n = core_count();
    let refused = |why: String| {
        format!(
            "cores {:?}: pinning refused ({why}); this machine has cores 0..{}",
            cores_of(mask),
            n - 1
        )
    };
    if mask == 0 || (n < 64 && mask >> n != 0) {
        return Err(refused("no such core".into()));
    }
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET/CPU_ISSET stay within it for
    // i < 64; the syscalls get valid pointers and the set's size.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for i in 0..64 {
            if mask & (1 << i) != 0 {
                libc::CPU_SET(i, &mut set);
            }
        }
        if libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(refused(std::io::Error::last_os_error().to_string()));
        }
        let mut now: libc::cpu_set_t = std::mem::zeroed();
        libc::sched_getaffinity(0, size_of::<libc::cpu_set_t>(), &mut now);
        let got = (0..64)
            .filter(|&i| libc::CPU_ISSET(i, &now))
            .fold(0u64, |m, i| m | 1 << i);
        if got != mask {
            return Err(refused(format!(
                "the kernel kept cores {:?}",
                cores_of(got)
            )));
        }
    }
    Ok(())
}

/// The core numbers of a mask.
pub fn cores_of(mask: u64) -> Vec<usize> {
    (0..64).filter(|i| mask & (1 << i) != 0).collect()
}

impl ProcessOptions {
    /// Applies the options. An option that was asked for and refused is an error, except an
    /// optional SCHED_FIFO, which comes back as a warning.
    pub fn apply(&self) -> Result<Option<String>, String> {
        if let Some(mask) = self.cores {
            set_affinity(mask)?;
        }
        let mut warning = None;
        if let Some(prio) = self.fifo_priority {
            let param = libc::sched_param {
                sched_priority: prio,
            };
            // SAFETY: plain syscall on this process with a valid sched_param.
            if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
                let e = std::io::Error::last_os_error();
                if self.fifo_optional {
                    warning = Some(format!(
                        "SCHED_FIFO refused ({e}); running on the normal scheduler (pipeline.fifo = \"auto\"); run as root or grant CAP_SYS_NICE for real-time priority"
                    ));
                } else {
                    return Err(format!(
                        "fifo_priority = {prio}: SCHED_FIFO refused ({e}); run as root or grant CAP_SYS_NICE"
                    ));
                }
            }
        }
        if self.mlockall {
            // SAFETY: plain syscall.
            if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
                return Err(format!(
                    "mlockall refused ({})",
                    std::io::Error::last_os_error()
                ));
            }
        }
        Ok(warning)
    }
}

/// Asks the kernel to send SIGTERM to this process when its parent dies (a supervisor killed
/// with SIGKILL cannot stop its stages): the stages then end as on Ctrl-C and the logger
/// writes its files. A parent already gone (re-parented to init) counts as dead.
pub fn stop_with_parent() {
    // SAFETY: prctl(PR_SET_PDEATHSIG) only records a signal number for this process; getppid
    // and raise have no preconditions.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
        if libc::getppid() == 1 {
            libc::raise(libc::SIGTERM);
        }
    }
}

/// Creates every file of this process from now on readable and writable by its owner only
/// (umask 077): iceoryx2's shared memory, its service files and the logger's outputs. The
/// pipeline's threat model: processes of the same user are trusted; no other user can open
/// the shared memory to read the samples or inject commands.
pub fn owner_only() {
    // SAFETY: umask only sets this process's file-creation mask; it cannot fail.
    unsafe {
        libc::umask(0o077);
    }
}
