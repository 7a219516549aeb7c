//! `cascade simulate` end to end: the files a user gets, and the errors a user sees.

use std::process::Command;

fn cascade() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cascade"));
    c.current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    c
}

#[test]
fn simulate_writes_log_summary_and_plots() {
    let out = std::env::temp_dir().join(format!("cascade-cli-{}", std::process::id()));
    let o = cascade()
        .args([
            "simulate",
            "--config",
            "configs/paper/experiment.toml",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("tracking error") && stdout.contains("compute per cycle"),
        "{stdout}"
    );
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
    let header: Vec<&str> = log.lines().next().unwrap().split(',').collect();
    for col in [
        "t",
        "x",
        "y",
        "z",
        "psi",
        "theta",
        "phi",
        "x_d",
        "y_d",
        "z_d",
        "psi_d",
        "theta_d",
        "phi_d",
        "thrust",
        "e_x",
        "tau_tilde_theta",
    ] {
        assert!(header.contains(&col), "missing column {col}");
    }
    assert_eq!(
        log.lines().count(),
        1 + 20_001,
        "one row per 1 ms cycle over 20 s, plus the header"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert!(summary["rms_position_error_m"].as_f64().unwrap() < 1e-3);
    for png in [
        "position.png",
        "angles.png",
        "controls.png",
        "error.png",
        "path2d.png",
        "path3d.png",
    ] {
        let bytes = std::fs::read(out.join(png)).unwrap();
        assert!(
            bytes.starts_with(b"\x89PNG") && bytes.len() > 10_000,
            "{png}"
        );
    }
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn bad_config_exits_nonzero_with_the_field_named() {
    let dir = std::env::temp_dir().join(format!("cascade-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/default.toml"
    ))
    .unwrap();
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, text.replace("duration_s = 30.0", "duration_s = 0.0")).unwrap();
    let o = cascade()
        .args(["simulate", "--no-plots", "--out"])
        .arg(dir.join("out"))
        .arg("--config")
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("simulation.duration_s")
            && err.contains("(0, 3600]")
            && !err.contains("backtrace"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_closed_output_pipe_ends_the_command_quietly() {
    use std::os::unix::process::ExitStatusExt;
    // `cascade gains synthesize | head -0`: the reader is gone before anything is written
    let mut child = cascade()
        .args([
            "gains",
            "synthesize",
            "--decay-rate",
            "1.5",
            "--max-input",
            "8",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{err}");
    // ended by SIGPIPE (the default disposition), as `yes | head` ends `yes`
    assert_eq!(
        o.status.signal(),
        Some(libc::SIGPIPE),
        "{:?}: {err}",
        o.status
    );
}
