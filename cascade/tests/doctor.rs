//! `cascade doctor` in real processes: once as this test runs, and once in a child whose rights
//! are taken away the way a non-root user's are — RLIMIT_RTPRIO 0 and RLIMIT_MEMLOCK 64 KiB set
//! with setrlimit, and (when the test runs as root) CAP_SYS_NICE and CAP_IPC_LOCK lost by
//! entering a new user namespace before exec — where it must name each missing right, say
//! what a flight does without it and the fix, and exit 1.

mod common;

use common::cascade;
use std::os::unix::process::CommandExt;

/// CAP_SYS_NICE and CAP_IPC_LOCK, bits of /proc/self/status CapEff.
const CAP_SYS_NICE: u32 = 23;
const CAP_IPC_LOCK: u32 = 14;
/// The memory-lock limit of the limited child, bytes: systemd's and most distributions'
/// default for a user.
const MEMLOCK_LIMIT: u64 = 64 << 10;

fn holds(bit: u32) -> bool {
    std::fs::read_to_string("/proc/self/status")
        .unwrap()
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .map(|v| u64::from_str_radix(v.trim(), 16).unwrap())
        .is_some_and(|caps| caps & (1 << bit) != 0)
}

const CHECKS: [&str; 8] = [
    "SCHED_FIFO (RLIMIT_RTPRIO / CAP_SYS_NICE)",
    "mlockall (RLIMIT_MEMLOCK / CAP_IPC_LOCK)",
    "CPU set (isolcpus / nohz_full)",
    "CPU frequency governor",
    "/dev/cpu_dma_latency",
    "kernel preemption",
    "/dev/shm (iceoryx2)",
    "clock source",
];

#[test]
fn the_doctor_passes_where_the_rights_are_held() {
    let o = cascade().arg("doctor").output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    eprintln!("{out}");
    for c in CHECKS {
        assert!(
            out.contains(&format!("] {c}: ")),
            "{c} not reported:\n{out}"
        );
    }
    if holds(CAP_SYS_NICE) && holds(CAP_IPC_LOCK) {
        // root (or both capabilities granted): both rights taken for real
        assert!(
            out.contains("[ok  ] SCHED_FIFO (RLIMIT_RTPRIO / CAP_SYS_NICE): priority 80 taken"),
            "{out}"
        );
        assert!(
            out.contains("[ok  ] mlockall (RLIMIT_MEMLOCK / CAP_IPC_LOCK): locked"),
            "{out}"
        );
        if !out.contains("[FAIL]") {
            assert!(o.status.success(), "{:?}\n{out}", o.status);
        }
    }
    // the verdict matches the exit status
    assert_eq!(
        o.status.success(),
        !out.contains("[FAIL]"),
        "{:?}\n{out}",
        o.status
    );
}

#[test]
fn in_a_child_without_the_rights_the_doctor_names_each_and_its_fix() {
    let root = holds(CAP_SYS_NICE);
    let mut cmd = cascade();
    cmd.arg("doctor");
    // SAFETY: only async-signal-safe syscalls between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            let set = |r, v: u64| {
                let l = libc::rlimit {
                    rlim_cur: v,
                    rlim_max: v,
                };
                if libc::setrlimit(r, &l) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            };
            set(libc::RLIMIT_RTPRIO, 0)?;
            set(libc::RLIMIT_MEMLOCK, MEMLOCK_LIMIT)?;
            // root's capabilities would override both limits: a new user namespace leaves
            // the exec'd program with none in the machine's (its uid is unmapped there)
            if root && libc::unshare(libc::CLONE_NEWUSER) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let o = cmd
        .output()
        .expect("cannot start the limited child (unshare(CLONE_NEWUSER) refused?)");
    let out = String::from_utf8_lossy(&o.stdout);
    eprintln!("{out}");
    assert_eq!(o.status.code(), Some(1), "{out}");
    for want in [
        "[FAIL] SCHED_FIFO (RLIMIT_RTPRIO / CAP_SYS_NICE): priority 80 refused",
        "(RLIMIT_RTPRIO 0, CAP_SYS_NICE not held)",
        "every stage runs on the normal scheduler",
        "setcap cap_sys_nice+ep",
        "LimitRTPRIO=98",
        "[FAIL] mlockall (RLIMIT_MEMLOCK / CAP_IPC_LOCK): refused",
        "(RLIMIT_MEMLOCK 65536 bytes, CAP_IPC_LOCK not held)",
        "memlock unlimited",
        "LimitMEMLOCK=infinity",
        "a flight here would not be real-time (FAIL above)",
    ] {
        assert!(out.contains(want), "missing {want:?}:\n{out}");
    }
    // what the child may still do is not reported as missing
    assert!(out.contains("] /dev/shm (iceoryx2): "), "{out}");
}
