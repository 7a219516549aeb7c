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
    example("driver_template")
}

/// An example of this package, built by `cargo test`.
fn example(name: &str) -> PathBuf {
    let exe = Path::new(env!("CARGO_BIN_EXE_cascade"))
        .parent()
        .unwrap()
        .join("examples")
        .join(name);
    assert!(
        exe.exists(),
        "{} is missing: build it with `cargo build --example {name}`",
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

/// A CSV file as its header and rows of numbers.
fn table(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let head = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    (head, rows)
}

/// The recipes "add a stage" and "add a channel" done for real: the envelope monitor (the
/// template's second example, a registry line, a sample type and a graph entry) flies beside
/// the pipeline, the logger records its channel and the export writes it, with no code of
/// theirs; the flight itself is unchanged.
#[test]
fn a_stage_and_a_channel_of_ones_own_are_recorded_and_exported() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = common::tmp("swap", "monitor");
    std::fs::create_dir_all(&dir).unwrap();
    let config = root().join("configs/lmi-designed.toml");
    // a speed limit the take-off exceeds: some cycles are in breach
    let (lo, hi, vmax) = ([-20.0, -20.0, 0.5], [20.0, 20.0, 10.0], 0.2);
    let with = dir.join("monitored.toml");
    let text = std::fs::read_to_string(&config).unwrap()
        + &format!(
            "\n[stages.monitor]\nexecutable = {:?}\nargs = [\"--min\", \"-20,-20,0.5\", \"--max\", \"20,20,10\", \"--max-speed\", \"{vmax}\"]\n",
            example("envelope_monitor").display().to_string()
        );
    std::fs::write(&with, text).unwrap();
    fly(&config, &dir.join("without"), &[]);
    let o = fly(&with, &dir.join("with"), &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("envelope_monitor: box"), "{err}");
    let read = |run: &str, f: &str| std::fs::read(dir.join(run).join(f)).unwrap();
    assert!(
        read("without", "log.csv") == read("with", "log.csv"),
        "the monitor changed the flight"
    );
    assert!(!dir.join("without/envelope.csv").exists());
    // the channel's file: its type's fields as columns, one row per cycle of the flight
    let (head, rows) = table(&dir.join("with/envelope.csv"));
    let col = |name: &str| head.iter().position(|h| h == name).unwrap();
    let (cycle, d, speed, margin, breaches) = (
        col("header.cycle"),
        col("distance_m"),
        col("speed_m_s"),
        col("speed_margin_m_s"),
        col("breach_cycles"),
    );
    assert_eq!(
        head.len(),
        9 + 4,
        "the header's nine fields and four of its own"
    );
    let (lhead, log) = table(&dir.join("with/log.csv"));
    let lcol = |name: &str| lhead.iter().position(|h| h == name).unwrap();
    assert_eq!(rows.len(), log.len(), "one status per cycle");
    // against the closed form of each cycle's estimate (log.csv's `_hat` columns)
    let mut breached = 0.0;
    for (r, l) in rows.iter().zip(&log) {
        let k = r[cycle];
        assert_eq!(
            r[col("header.t")],
            l[lcol("t")],
            "cycle {k}: the same cycle's row"
        );
        let p = ["x_hat", "y_hat", "z_hat"].map(|c| l[lcol(c)]);
        let v = ["vx_hat", "vy_hat", "vz_hat"].map(|c| l[lcol(c)]);
        let outside: f64 = (0..3)
            .map(|i| (lo[i] - p[i]).max(p[i] - hi[i]).max(0.0).powi(2))
            .sum();
        let inside = (0..3)
            .map(|i| (p[i] - lo[i]).min(hi[i] - p[i]))
            .fold(f64::INFINITY, f64::min);
        let want = if outside > 0.0 {
            -outside.sqrt()
        } else {
            inside
        };
        let vn = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        assert!((r[d] - want).abs() < 1e-12, "cycle {k}: {} vs {want}", r[d]);
        assert!((r[speed] - vn).abs() < 1e-12, "cycle {k}");
        assert!((r[margin] - (vmax - vn)).abs() < 1e-12, "cycle {k}");
        if want < 0.0 || vmax - vn < 0.0 {
            breached += 1.0;
        }
        assert_eq!(r[breaches], breached, "cycle {k}");
    }
    assert!(breached > 0.0 && breached < rows.len() as f64, "{breached}");
    // and in the recording, read with the MCAP crate: the channel's topic, every status
    let bytes = read("with", "recording-000.mcap");
    let n = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.channel.topic == "/monitor/envelope")
        .inspect(|m| {
            let s = m.channel.schema.as_ref().unwrap();
            assert_eq!(s.name, "cascade/EnvelopeStatus");
        })
        .count();
    assert_eq!(n, rows.len());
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
