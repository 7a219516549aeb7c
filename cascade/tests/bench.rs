//! `cascade bench` smoke: a short comparison run produces a complete JSON document and the
//! plots. Timings are never asserted (this machine is shared and noisy); only that every
//! figure is there, is a number, and is consistent with the flights that produced it.

use std::process::Command;

fn cascade() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cascade"));
    c.current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    c
}

const PERCENTILES: [&str; 6] = ["p50", "p90", "p99", "p999", "p9999", "max"];

/// The bench tests fly one at a time: two benches at once would measure each other.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn bench_compare_writes_every_figure_and_the_machine() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = std::env::temp_dir().join(format!("cascade-bench-{}", std::process::id()));
    let json = out.join("bench.json");
    let o = cascade()
        .args([
            "bench",
            "--compare",
            "--rate",
            "500,1000",
            "--cycles",
            "1500",
            "--fanout",
            "2",
            "--json",
        ])
        .arg(&json)
        .arg("--plot")
        .arg(out.join("bench.svg"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains("sensor->actuator") && stdout.contains("targets"),
        "{stdout}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let m = &v["machine"];
    assert!(m["cores"].as_u64().unwrap() >= 1);
    for k in ["cpu", "kernel", "clocksource", "load_before", "load_after"] {
        assert!(!m[k].as_str().unwrap().is_empty(), "machine.{k}");
    }
    let rates = v["rates"].as_array().unwrap();
    assert_eq!(rates.len(), 2);
    for (r, hz) in rates.iter().zip([500.0, 1000.0]) {
        assert_eq!(r["rate_hz"].as_f64(), Some(hz));
        assert_eq!(r["cycles"].as_u64(), Some(1500));
        assert!((r["deadline_us"].as_f64().unwrap() - 1e6 / hz).abs() < 1e-6);
        let outcomes = r["outcomes"].as_array().unwrap();
        let names: Vec<&str> = outcomes
            .iter()
            .map(|o| o["name"].as_str().unwrap())
            .collect();
        for want in [
            "iceoryx2",
            "uds",
            "udp",
            "timer floor",
            "hop floor",
            "compute floor",
        ] {
            assert!(names.contains(&want), "{want} missing from {names:?}");
        }
        if std::path::Path::new("/usr/bin/cyclictest").exists() {
            assert!(
                names.contains(&"cyclictest"),
                "cyclictest is installed but not run"
            );
        }
        for o in outcomes {
            let name = o["name"].as_str().unwrap();
            assert!(o["error"].is_null(), "{name}: {}", o["error"]);
            let metrics = o["metrics"].as_array().unwrap();
            assert!(!metrics.is_empty(), "{name}");
            for mt in metrics {
                let count = mt["count"].as_u64().unwrap();
                assert!(count > 0, "{name} {}", mt["name"]);
                let p: Vec<f64> = PERCENTILES
                    .iter()
                    .map(|k| mt[*k].as_f64().unwrap())
                    .collect();
                assert!(
                    p.iter().all(|x| x.is_finite() && *x > 0.0)
                        && p.windows(2).all(|w| w[0] <= w[1]),
                    "{name} {}: percentiles {p:?} not finite and ordered",
                    mt["name"]
                );
            }
            if o["kind"] == "pipeline" {
                let c = &o["counters"];
                assert_eq!(c["cycles"].as_u64(), Some(1501), "{name}: cycles 0..=1500");
                assert!(c["cycles_logged"].as_u64().unwrap() <= 1501);
                let e2e = &metrics[0];
                assert_eq!(e2e["name"], "sensor->actuator");
                // every cycle but the first (published before the clock starts) is timed
                assert_eq!(
                    e2e["count"].as_u64(),
                    Some(c["cycles_logged"].as_u64().unwrap() - 1),
                    "{name}"
                );
                // the reference of every ratio is the first variant itself
                if name == "iceoryx2" {
                    assert_eq!(e2e["ratio_p50"].as_f64(), Some(1.0));
                } else {
                    assert!(e2e["ratio_p50"].as_f64().unwrap() > 0.0, "{name}");
                }
                assert!(
                    o["settings"].as_str().unwrap().contains("fanout=2"),
                    "{name}"
                );
            }
        }
        assert!(!r["targets"].as_array().unwrap().is_empty());
        let svg = std::fs::read_to_string(out.join(format!("bench-{hz}hz.svg"))).unwrap();
        assert!(
            svg.starts_with("<svg")
                && (svg.contains("sensor-&gt;actuator") || svg.contains("sensor->actuator")),
            "bench-{hz}hz.svg"
        );
    }
    std::fs::remove_dir_all(&out).ok();
}

/// The four sweeps in one short run: every point flown on the three transports, every row
/// consistent with the flights behind it (frames counted by the vision process, the vehicles'
/// cycles adding up), the floors measured once, one plot per sweep.
#[test]
fn bench_sweeps_fly_every_point_on_every_transport() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = std::env::temp_dir().join(format!("cascade-sweep-{}", std::process::id()));
    let json = out.join("sweep.json");
    let o = cascade()
        .args([
            "bench",
            "--sweep",
            "payload,fanout,vehicles,rate",
            "--duration",
            "1",
            "--payload-bytes",
            "256,1048576",
            "--fanouts",
            "0,2",
            "--vehicles",
            "2",
            "--sweep-rates",
            "500",
            "--json",
        ])
        .arg(&json)
        .arg("--plot")
        .arg(out.join("sweep.svg"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let floors: Vec<&str> = v["floors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    for want in ["timer floor", "hop floor", "compute floor"] {
        assert!(floors.contains(&want), "{want} missing from {floors:?}");
    }
    let sweeps = v["sweeps"].as_array().unwrap();
    let kinds: Vec<&str> = sweeps.iter().map(|s| s["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds, ["payload", "fanout", "vehicles", "rate"]);
    let points = [
        vec![256.0, 1048576.0],
        vec![0.0, 2.0],
        vec![2.0],
        vec![500.0],
    ];
    for (s, xs) in sweeps.iter().zip(points) {
        let kind = s["kind"].as_str().unwrap();
        let rows = s["rows"].as_array().unwrap();
        assert_eq!(
            rows.len(),
            3 * xs.len(),
            "{kind}: a row per point and transport"
        );
        for (r, x) in rows.iter().zip(xs.iter().flat_map(|x| [*x; 3])) {
            let what = format!("{kind} {} {}", r["x"], r["transport"]);
            assert!(r["error"].is_null(), "{what}: {}", r["error"]);
            assert_eq!(r["x"].as_f64(), Some(x), "{what}");
            let h = &r["headline"];
            let p: Vec<f64> = PERCENTILES
                .iter()
                .map(|k| h[*k].as_f64().unwrap())
                .collect();
            assert!(
                p.iter().all(|x| x.is_finite() && *x > 0.0) && p.windows(2).all(|w| w[0] <= w[1]),
                "{what}: percentiles {p:?}"
            );
            let figures = r["figures"].as_array().unwrap();
            assert!(!figures.is_empty(), "{what}");
            let count = h["count"].as_u64().unwrap();
            match kind {
                // 30 frames a second for a second (31 with frame 0), every one intact
                "payload" => {
                    assert!((28..=31).contains(&count), "{what}: {count} frames");
                    assert_eq!(r["lost"].as_u64(), Some(0), "{what}");
                    let cpu = figures
                        .iter()
                        .find(|f| f[0] == "camera+vision CPU ms/s")
                        .unwrap()[1]
                        .as_f64()
                        .unwrap();
                    assert!(cpu > 0.0 && cpu < 1000.0, "{what}: {cpu} ms/s");
                }
                // the cycles the logger got, cycle 0 untimed (two vehicles' in one histogram);
                // a cycle it missed is counted lost (a Unix socket's queue holds 10 samples)
                _ => {
                    let n = match kind {
                        "vehicles" => 2 * 1000,
                        "rate" => 500,
                        _ => 1000,
                    };
                    let lost = r["lost"].as_u64().unwrap();
                    assert!(
                        count <= n && count + lost >= n,
                        "{what}: {count} timed, {lost} lost of {n}"
                    );
                }
            }
        }
        let svg = std::fs::read_to_string(out.join(format!("sweep-{kind}.svg"))).unwrap();
        assert!(svg.starts_with("<svg"), "sweep-{kind}.svg");
    }
    assert!(!v["targets"].as_array().unwrap().is_empty());
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn bench_flags_out_of_range_are_refused_with_the_flag_named() {
    for (args, want) in [
        (
            &["bench", "--rate", "0"][..],
            "--rate 0: allowed range [1, 20000]",
        ),
        (
            &["bench", "--duration=-1"][..],
            "--duration -1: allowed range (0, 86400]",
        ),
        (&["bench", "--fanout", "9"][..], "--fanout"),
        (&["bench", "--config", "nope.toml"][..], "nope.toml"),
    ] {
        let o = cascade().args(args).output().unwrap();
        assert!(!o.status.success(), "{args:?} accepted");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(want), "{args:?}: {err}");
    }
}
