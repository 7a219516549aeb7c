//! The aarch64 build (a companion computer's: Raspberry Pi 5, Jetson Orin) runs for real under
//! qemu-user and flies what x86 flies, bit for bit: the paper's example in `cascade simulate`,
//! and a lock-step `cascade fly` — five aarch64 processes over iceoryx2 shared memory, started
//! by the aarch64 supervisor through binfmt_misc — whose log equals x86's `simulate`.
//!
//! `.ci/run` cross-builds it (`cargo build --release --target aarch64-unknown-linux-gnu -p
//! cascade --no-default-features`, Debian's gcc-aarch64-linux-gnu as the linker), registers
//! qemu-aarch64 with binfmt_misc and names the binary in `CASCADE_AARCH64_CASCADE`; where it
//! is not named the test prints "SKIPPED: …" and returns (docs/deploy.md says how).

mod common;

use common::{ok, root, tmp};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The aarch64 `cascade`, or None (SKIPPED printed).
fn aarch64() -> Option<PathBuf> {
    let Some(p) = std::env::var_os("CASCADE_AARCH64_CASCADE") else {
        println!(
            "SKIPPED: no aarch64 build (CASCADE_AARCH64_CASCADE is not set; .ci/run builds one, docs/deploy.md)"
        );
        return None;
    };
    let p = PathBuf::from(p);
    assert!(
        p.is_file(),
        "CASCADE_AARCH64_CASCADE = {}: no such file",
        p.display()
    );
    // the supervisor execs `cascade stage …` itself: the kernel must hand aarch64 ELFs to qemu
    assert!(
        Path::new("/proc/sys/fs/binfmt_misc/qemu-aarch64").exists(),
        "qemu-aarch64 is not registered with binfmt_misc (.ci/run registers it)"
    );
    Some(p)
}

/// Runs `exe` with `args` from the repository root (qemu's sysroot from QEMU_LD_PREFIX, or
/// Debian's cross sysroot).
fn run(exe: &Path, args: &[&str], out: &Path) -> std::process::Output {
    let mut c = Command::new(exe);
    c.current_dir(root()).args(args).arg("--out").arg(out);
    if std::env::var_os("QEMU_LD_PREFIX").is_none() {
        c.env("QEMU_LD_PREFIX", "/usr/aarch64-linux-gnu");
    }
    c.output().unwrap()
}

fn csv(dir: &Path) -> Vec<u8> {
    std::fs::read(dir.join("log.csv")).unwrap()
}

#[test]
fn the_aarch64_build_simulates_the_papers_example_as_x86_does_bit_for_bit() {
    let Some(arm) = aarch64() else { return };
    let x86 = PathBuf::from(env!("CARGO_BIN_EXE_cascade"));
    let args = [
        "simulate",
        "--config",
        "configs/paper/example1.toml",
        "--no-plots",
    ];
    let (a, b) = (tmp("aarch64", "sim-arm"), tmp("aarch64", "sim-x86"));
    let o = run(&arm, &args, &a);
    ok(&o);
    // it ran as aarch64: the binary is an aarch64 ELF (e_machine 183)
    let elf = std::fs::read(&arm).unwrap();
    assert_eq!(u16::from_le_bytes([elf[18], elf[19]]), 183);
    ok(&run(&x86, &args, &b));
    assert!(csv(&a) == csv(&b), "aarch64 and x86 logs differ");
}

#[test]
fn a_lock_step_flight_of_aarch64_processes_equals_x86s_simulate_bit_for_bit() {
    let Some(arm) = aarch64() else { return };
    let x86 = PathBuf::from(env!("CARGO_BIN_EXE_cascade"));
    let cfg = ["--config", "configs/paper/example1.toml", "--duration", "2"];
    let (a, b) = (tmp("aarch64", "fly-arm"), tmp("aarch64", "sim-x86-2s"));
    let mut fly = vec!["fly", "--lockstep"];
    fly.extend(cfg);
    let o = run(&arm, &fly, &a);
    ok(&o);
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(said.contains("2001 of 2001 cycles logged"), "{said}");
    let mut sim = vec!["simulate", "--no-plots"];
    sim.extend(cfg);
    ok(&run(&x86, &sim, &b));
    assert!(
        csv(&a) == csv(&b),
        "the aarch64 flight's log differs from x86's simulate"
    );
}
