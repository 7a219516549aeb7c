//! Swapping a stage by config only (the driver template in the estimator's place), and replay
//! of a recorded flight (`samples.bin`) through the same stages: both reproduce a lock-step
//! flight byte for byte. Separate OS processes over iceoryx2, one flight at a time.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::Mutex;

static SERIAL: Mutex<()> = Mutex::new(());

mod common;
use common::{cascade, root};

fn fly(config: &Path, out: &Path, extra: &[&str]) -> Output {
    let o = cascade()
        .arg("fly")
        .arg("--config")
        .arg(config)
        .args(["--lockstep", "--duration", "1.5", "--out"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o
}

/// The driver template, built with this package's examples (`cargo test` builds them).
fn template() -> PathBuf {
    let exe = Path::new(env!("CARGO_BIN_EXE_cascade"))
        .parent()
        .unwrap()
        .join("examples/driver_template");
    assert!(
        exe.exists(),
        "{} is missing: build it with `cargo build --example driver_template`",
        exe.display()
    );
    exe
}

#[test]
fn the_driver_template_in_the_estimators_place_flies_the_same_flight() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = common::tmp("swap", "template");
    std::fs::create_dir_all(&dir).unwrap();
    let config = root().join("configs/lmi-designed.toml");
    let swapped = dir.join("swapped.toml");
    let text = std::fs::read_to_string(&config).unwrap()
        + &format!(
            "\n[stages.estimator]\nexecutable = {:?}\nargs = [\"--source\", \"test\"]\n",
            template().display().to_string()
        );
    std::fs::write(&swapped, text).unwrap();
    fly(&config, &dir.join("built-in"), &[]);
    let o = fly(&swapped, &dir.join("template"), &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("driver_template: estimator from test"),
        "{err}"
    );
    let (a, b) = (
        std::fs::read(dir.join("built-in/log.csv")).unwrap(),
        std::fs::read(dir.join("template/log.csv")).unwrap(),
    );
    assert!(a == b, "the swapped flight's log differs");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn replaying_a_recorded_flight_through_the_same_stages_reproduces_it_exactly() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = common::tmp("swap", "replay");
    // the default config flies the filter on noisy sensors: the replay feeds it the same bytes
    let config = root().join("configs/default.toml");
    fly(&config, &dir.join("recorded"), &[]);
    let rec = dir.join("recorded/samples.bin");
    let r = rec.to_str().unwrap();
    fly(&config, &dir.join("replayed"), &["--replay", r]);
    let read = |run: &str, f: &str| std::fs::read(dir.join(run).join(f)).unwrap();
    assert!(
        read("recorded", "log.csv") == read("replayed", "log.csv"),
        "replayed log.csv differs from the recording"
    );
    // the recordings too, but for the wall-clock stamps of this run
    let cycles = |run: &str| -> Vec<Vec<u8>> {
        protocol::record::read(&read(run, "samples.bin"))
            .unwrap()
            .into_iter()
            .map(|mut c| {
                for h in [
                    &mut c.truth.header,
                    &mut c.sensors.header,
                    &mut c.estimate.header,
                    &mut c.setpoint.header,
                    &mut c.command.header,
                ] {
                    h.publish_time_ns = 0;
                    h.source_time_ns = 0;
                    h.scheduled_time_ns = 0;
                    h.wake_time_ns = 0;
                }
                protocol::Plain::as_bytes(&c).to_vec()
            })
            .collect()
    };
    let (a, b) = (cycles("recorded"), cycles("replayed"));
    assert_eq!(a.len(), 1501);
    assert!(a == b, "replayed samples differ from the recording");
    // a changed controller on the same data: the sensor columns stay, the setpoints change
    let changed = dir.join("changed.toml");
    let text = std::fs::read_to_string(&config)
        .unwrap()
        .replace("kp = [4.0, 4.0, 6.0]", "kp = [2.0, 2.0, 3.0]");
    std::fs::write(&changed, text).unwrap();
    fly(&changed, &dir.join("changed"), &["--replay", r]);
    let col = |run: &str, name: &str| -> Vec<String> {
        let text = std::fs::read_to_string(dir.join(run).join("log.csv")).unwrap();
        let mut lines = text.lines();
        let c = lines
            .next()
            .unwrap()
            .split(',')
            .position(|h| h == name)
            .unwrap();
        lines
            .map(|l| l.split(',').nth(c).unwrap().to_string())
            .collect()
    };
    assert_eq!(col("recorded", "gyro_x"), col("changed", "gyro_x"));
    assert_eq!(col("recorded", "x_hat"), col("changed", "x_hat"));
    assert_ne!(col("recorded", "thrust"), col("changed", "thrust"));
    // a recording that does not cover the flight is refused, naming the cycle
    let short = dir.join("short.bin");
    let bytes = std::fs::read(&rec).unwrap();
    // 16 header bytes, then 1501 cycles of 1.5 s at 1 kHz: keep the first 500
    let size = (bytes.len() - 16) / 1501;
    std::fs::write(&short, &bytes[..16 + size * 500]).unwrap();
    let o = cascade()
        .arg("fly")
        .arg("--config")
        .arg(&config)
        .args(["--lockstep", "--duration", "1.5", "--out"])
        .arg(dir.join("short"))
        .args(["--replay", short.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("is not in the recording"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
