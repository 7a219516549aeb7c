//! `cascade install-service`: the unit it writes is one systemd accepts (`systemd-analyze
//! verify`, systemd's own checker), with the rights a real-time flight needs and the restart
//! policy its exit statuses call for; and a real flight stopped by SIGTERM (how systemd stops
//! it) exits 3, the status the unit counts as success, its recording kept.

mod common;

use common::{cascade, ok, root, tmp};
use std::process::Command;
use std::time::{Duration, Instant};

#[test]
fn the_unit_passes_systemd_analyze_verify_with_the_limits_and_restart_policy() {
    let d = tmp("service", "unit");
    let o = cascade()
        .args(["install-service", "--config", "configs/default.toml"])
        .args(["--name", "cascade-test", "--cpus", "0-1", "--unit-dir"])
        .arg(&d)
        .output()
        .unwrap();
    ok(&o);
    let unit_path = d.join("cascade-test.service");
    let unit = std::fs::read_to_string(&unit_path).unwrap();
    for line in [
        "LimitRTPRIO=98",
        "LimitMEMLOCK=infinity",
        "CPUAffinity=0-1",
        "Restart=on-failure",
        "SuccessExitStatus=3",
        "RestartPreventExitStatus=2",
        "StandardOutput=journal",
        "WantedBy=multi-user.target",
    ] {
        assert!(unit.lines().any(|l| l == line), "{line} missing:\n{unit}");
    }
    // absolute paths: the binary that wrote it, the config, the output
    let exec = unit.lines().find(|l| l.starts_with("ExecStart=")).unwrap();
    let config = root().join("configs/default.toml").canonicalize().unwrap();
    assert!(exec.contains(env!("CARGO_BIN_EXE_cascade")), "{exec}");
    assert!(
        exec.contains(&format!("--config \"{}\"", config.display())),
        "{exec}"
    );
    // systemd's own verdict: no error, no warning
    let v = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&unit_path)
        .output()
        .expect("systemd-analyze (package systemd; .ci/run installs it)");
    let said = String::from_utf8_lossy(&v.stderr);
    assert!(v.status.success() && said.trim().is_empty(), "{said}");
    // and a unit it would refuse is refused: the checker is not a rubber stamp
    let bad = d.join("cascade-bad.service");
    std::fs::write(
        &bad,
        unit.replace("Restart=on-failure", "Restart=sometimes"),
    )
    .unwrap();
    let v = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&bad)
        .output()
        .unwrap();
    // (it only warns, "Failed to parse service restart specifier, ignoring: sometimes", and
    // exits 0: hence the empty-output check above)
    assert!(
        String::from_utf8_lossy(&v.stderr).contains("ignoring: sometimes"),
        "systemd-analyze let a bad Restart= pass"
    );
}

#[test]
fn a_unit_for_a_config_that_does_not_load_or_a_bad_name_is_refused() {
    let d = tmp("service", "refused");
    let o = cascade()
        .args([
            "install-service",
            "--config",
            "configs/no-such.toml",
            "--unit-dir",
        ])
        .arg(&d)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let o = cascade()
        .args(["install-service", "--name", "my flight", "--print"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--name \"my flight\""));
    assert_eq!(std::fs::read_dir(&d).unwrap().count(), 0, "nothing written");
}

#[test]
fn a_flight_stopped_by_sigterm_exits_3_with_its_recording() {
    let d = tmp("service", "sigterm");
    let child = cascade()
        .args([
            "fly",
            "--config",
            "configs/default.toml",
            "--duration",
            "60",
            "--out",
        ])
        .arg(&d)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // stop it once it flies (its recording has begun), as `systemctl stop` would
    let t0 = Instant::now();
    let recording = || {
        std::fs::read_dir(&d)
            .unwrap()
            .flatten()
            .any(|e| e.file_name().to_string_lossy().ends_with(".mcap"))
    };
    while !recording() && t0.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(2));
    // SAFETY: signalling our own child.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
    let out = child.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{said}");
    assert!(said.contains("flight interrupted"), "{said}");
    assert!(recording());
}
