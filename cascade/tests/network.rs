//! The network side against real processes, real Zenoh sessions and real sockets: a vehicle in
//! one network namespace, its ground station (or its remote stage) in another, joined by a
//! veth pair with loopback-range addresses (created and removed here; needs root). No test
//! asserts a timing.

use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

mod common;
use common::{cascade, ok, root, summary};

static SERIAL: Mutex<()> = Mutex::new(());

fn tmp(name: &str) -> PathBuf {
    common::tmp("net", name)
}

/// The default flight with `edit` applied, written to `dir/flight.toml`.
fn config(dir: &Path, edit: impl FnOnce(&mut toml_edit::DocumentMut)) -> PathBuf {
    let text = std::fs::read_to_string(root().join("configs/default.toml")).unwrap();
    let mut doc: toml_edit::DocumentMut = text.parse().unwrap();
    edit(&mut doc);
    let p = dir.join("flight.toml");
    std::fs::write(&p, doc.to_string()).unwrap();
    p
}

fn array(items: &[&str]) -> toml_edit::Item {
    let mut a = toml_edit::Array::new();
    for i in items {
        a.push(*i);
    }
    toml_edit::value(a)
}

/// `cascade <args>` inside namespace `ns`.
fn in_ns(ns: &str, args: &[&str]) -> Command {
    let mut c = Command::new("ip");
    c.args(["netns", "exec", ns])
        .arg(env!("CARGO_BIN_EXE_cascade"))
        .args(args)
        .current_dir(root());
    c
}

/// `cascade fly` of `cfg` into `out` inside namespace `ns`, its output to `log`.
fn fly_in(ns: &str, cfg: &Path, out: &Path, log: &Path) -> Child {
    let (cfg, out) = (cfg.to_str().unwrap(), out.to_str().unwrap());
    spawn(in_ns(ns, &["fly", "--config", cfg, "--out", out]), log)
}

fn spawn(mut c: Command, log: &Path) -> Child {
    let f = std::fs::File::create(log).unwrap();
    c.stdout(f.try_clone().unwrap())
        .stderr(f)
        .stdin(Stdio::null())
        .spawn()
        .unwrap()
}

fn wait_ok(mut c: Child, log: &Path) {
    let st = c.wait().unwrap();
    assert!(
        st.success(),
        "{st}; {}:\n{}",
        log.display(),
        std::fs::read_to_string(log).unwrap_or_default()
    );
}

fn pair(tag: &str, subnet: u8) -> network::netns::Pair {
    network::netns::Pair::create(&format!("{tag}{}", std::process::id() % 100_000), subnet)
        .expect("two network namespaces (the tests run as root)")
}

#[test]
fn state_and_references_cross_two_network_namespaces() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let ns = pair("br", 11);
    let dir = tmp("bridge");
    let endpoint = format!("tcp/{}:7447", ns.addr_a);
    let cfg = config(&dir, |d| {
        d["trajectory"] = toml_edit::table();
        d["trajectory"]["kind"] = toml_edit::value("hover");
        let mut p = toml_edit::Array::new();
        for x in [5.0, 0.0, 2.0] {
            p.push(x);
        }
        d["trajectory"]["position_m"] = toml_edit::value(p);
        d["simulation"]["duration_s"] = toml_edit::value(9.0);
        d["summary"]["window_s"] = toml_edit::value(toml_edit::Array::from_iter([0.0, 9.0]));
        d["telemetry"]["zenoh"]["vehicle"] = toml_edit::value("alpha");
        d["telemetry"]["zenoh"]["listen"] = array(&[&endpoint]);
        d["telemetry"]["zenoh"]["decimation"] = toml_edit::value(10);
    });
    let out = dir.join("fly");
    let fly_log = dir.join("fly.log");
    let fly = fly_in(&ns.a, &cfg, &out, &fly_log);
    // the station in the other namespace: it watches, and sends one reference 3 s in
    let report = dir.join("ground.json");
    let watch_log = dir.join("ground.log");
    let watcher = spawn(
        in_ns(
            &ns.b,
            &[
                "ground",
                "--connect",
                &endpoint,
                "--for",
                "9.5",
                "--send",
                "alpha",
                "--to",
                "4,0,3",
                "--after",
                "3",
                "--report",
                report.to_str().unwrap(),
            ],
        ),
        &watch_log,
    );
    // four malformed references from the other namespace, one of each kind
    for kind in ["wrong-type", "short", "nan", "outside"] {
        let o = in_ns(
            &ns.b,
            &[
                "ground",
                "--connect",
                &endpoint,
                "--for",
                "1.2",
                "--send",
                "alpha",
                "--to",
                "4,0,3",
                "--after",
                "0.6",
                "--invalid",
                kind,
            ],
        )
        .output()
        .unwrap();
        ok(&o);
    }
    wait_ok(watcher, &watch_log);
    wait_ok(fly, &fly_log);

    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let v = &rep["vehicles"]["alpha"];
    // at the configured rate (every 10th state of 1 kHz) with no gaps: consecutive numbers
    let (first, last, n) = (
        v["first_sequence"].as_u64().unwrap(),
        v["last_sequence"].as_u64().unwrap(),
        v["states"].as_u64().unwrap(),
    );
    assert_eq!(v["sequence_step"], 10, "{v}");
    assert_eq!(v["gaps"], 0, "{v}");
    assert_eq!(
        n,
        (last - first) / 10 + 1,
        "every published state arrived: {v}"
    );
    assert!(n >= 500, "at least 5 s of 100 Hz states: {n}");
    assert_eq!(v["unreadable"], 0);
    // the bridge refused each malformed one, by its reason, and took the good one
    let st = &v["status"];
    for reason in ["wrong_type", "wrong_size", "non_finite", "outside_envelope"] {
        assert_eq!(st["refused"][reason], 1, "{reason}: {st}");
    }
    assert_eq!(st["references_taken"], 1, "{st}");
    let fly_text = std::fs::read_to_string(&fly_log).unwrap();
    assert!(
        fly_text.contains("references from the bridge: 1 flown, 0 refused"),
        "{fly_text}"
    );
    // what the outer loop was sent is in the flight's record
    let bytes = std::fs::read(out.join("recording-000.mcap")).unwrap();
    let sum = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let counts = &sum.stats.as_ref().unwrap().channel_message_counts;
    let refs = sum
        .channels
        .values()
        .find(|c| c.topic == recorder::topic(protocol::services::Channel::Reference))
        .expect("a reference topic");
    assert_eq!(
        counts.get(&refs.id).copied(),
        Some(1),
        "one reference recorded"
    );
    // the reference changed the path: the vehicle left its hover point for (4, 0, 3)
    let csv = std::fs::read_to_string(out.join("log.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let lastrow: Vec<f64> = csv
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|x| x.parse().unwrap_or(f64::NAN))
        .collect();
    let p = [col("x"), col("y"), col("z")].map(|i| lastrow[i]);
    let e = ((p[0] - 4.0).powi(2) + p[1].powi(2) + (p[2] - 3.0).powi(2)).sqrt();
    assert!(
        e < 0.05,
        "final position {p:?}, {e} m from the new reference"
    );
}

#[test]
fn a_remote_outer_loop_flies_from_another_network_namespace() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let ns = pair("rs", 12);
    let dir = tmp("remote");
    let router = format!("tcp/{}:7450", ns.addr_a);
    let cfg = config(&dir, |d| {
        d["simulation"]["duration_s"] = toml_edit::value(4.0);
        d["summary"]["window_s"] = toml_edit::value(toml_edit::Array::from_iter([0.0, 4.0]));
        d["summary"]["limits_after_s"] = toml_edit::value(1.0);
        d["stages"]["outer_loop"]["remote"] = toml_edit::value(true);
        // another namespace, and shared memory of its own: as on another computer, nothing
        // but Zenoh reaches the rest of the flight (data and heartbeats)
        d["stages"]["outer_loop"]["wrapper"] = array(&[
            "ip",
            "netns",
            "exec",
            &ns.b,
            "unshare",
            "--mount",
            "sh",
            "-c",
            "mount -t tmpfs tmpfs /dev/shm && mkdir -p /tmp/iceoryx2 && mount -t tmpfs tmpfs /tmp/iceoryx2 && exec \"$@\"",
            "remote",
        ]);
        d["pipeline"]["zenoh"]["listen"] = array(&[&router]);
    });
    let out = dir.join("fly");
    let log = dir.join("fly.log");
    let mut fly = fly_in(&ns.a, &cfg, &out, &log);
    // the outer loop runs in the second namespace, with its own /dev/shm
    let since = Instant::now();
    let mark = out.display().to_string();
    let pid = loop {
        let found = std::fs::read_dir("/proc").unwrap().flatten().find_map(|e| {
            let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            let wrapped =
                cmd.starts_with("ip ") || cmd.starts_with("unshare ") || cmd.starts_with("sh ");
            (cmd.contains("stage outer-loop") && cmd.contains(&mark) && !wrapped)
                .then(|| e.file_name().to_string_lossy().into_owned())
        });
        if let Some(p) = found {
            break p;
        }
        assert!(
            since.elapsed() < Duration::from_secs(30),
            "no outer loop started"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let ino = |p: &str| std::fs::metadata(p).map(|m| m.ino());
    assert_eq!(
        ino(&format!("/proc/{pid}/ns/net")).unwrap(),
        ino(&format!("/run/netns/{}", ns.b)).unwrap(),
        "the outer loop is not in {}",
        ns.b
    );
    assert_ne!(
        ino(&format!("/proc/{pid}/ns/mnt")).unwrap(),
        ino("/proc/self/ns/mnt").unwrap(),
        "the outer loop shares this mount namespace"
    );
    let st = fly.wait().unwrap();
    assert!(
        st.success(),
        "{st}: {}",
        std::fs::read_to_string(&log).unwrap()
    );
    let s = summary(&out);
    let p = &s["pipeline"];
    // every cycle ran; a sample Zenoh dropped (its queue full at a stall: it never blocks the
    // publisher) is a cycle without a setpoint, counted, not an error
    let (logged, expected) = (
        p["cycles_logged"].as_u64().unwrap(),
        p["cycles_expected"].as_u64().unwrap(),
    );
    assert_eq!(p["cycles_in_log"], p["cycles_expected"], "{p}");
    assert!(
        logged * 100 >= expected * 98,
        "{logged} of {expected} cycles complete: {p}"
    );
    assert!(
        s["rms_position_error_m"].as_f64().unwrap() < 0.02,
        "{}",
        s["rms_position_error_m"]
    );
    // its hops are measured like the others: estimator → outer loop, outer loop → inner loop
    for i in [1, 2] {
        let h = &p["hop_latency_us"][i];
        assert!(h["p50"].as_f64().is_some_and(|x| x > 0.0), "hop {i}: {h}");
        assert_eq!(h["count"].as_u64(), Some(logged), "hop {i}: {h}");
    }
}

#[test]
fn lockstep_over_zenoh_is_the_simulation_bit_for_bit() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("lockstep");
    let cfg = config(&dir, |d| {
        d["pipeline"]["transport"] = toml_edit::value("zenoh");
        d["pipeline"]["zenoh"]["listen"] = array(&["tcp/127.0.0.1:7451"]);
    });
    let (sim, fly) = (dir.join("sim"), dir.join("fly"));
    let c = cfg.to_str().unwrap();
    ok(&cascade()
        .args([
            "simulate",
            "--config",
            c,
            "--duration",
            "1.5",
            "--out",
            sim.to_str().unwrap(),
            "--no-plots",
        ])
        .output()
        .unwrap());
    ok(&cascade()
        .args([
            "fly",
            "--lockstep",
            "--config",
            c,
            "--duration",
            "1.5",
            "--out",
            fly.to_str().unwrap(),
        ])
        .output()
        .unwrap());
    let a = std::fs::read(sim.join("log.csv")).unwrap();
    let b = std::fs::read(fly.join("log.csv")).unwrap();
    assert!(a.len() > 1000);
    assert!(
        a == b,
        "log.csv differs between simulate and a lock-step flight over Zenoh"
    );
}

#[test]
fn a_fleet_reports_to_one_ground_station() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("fleet");
    let fleet = dir.join("fleet.toml");
    std::fs::write(
        &fleet,
        format!(
            "[fleet]\nconfig = {:?}\nvehicles = [\"alpha\", \"bravo\"]\nspacing_m = 12.0\nground = \"tcp/127.0.0.1:7452\"\n",
            root().join("configs/default.toml").display().to_string()
        ),
    )
    .unwrap();
    let report = dir.join("ground.json");
    let glog = dir.join("ground.log");
    let mut g = cascade();
    g.args([
        "ground",
        "--listen",
        "tcp/127.0.0.1:7452",
        "--for",
        "7",
        "--report",
        report.to_str().unwrap(),
    ]);
    let ground = spawn(g, &glog);
    let o = cascade()
        .args([
            "fly",
            "--config",
            fleet.to_str().unwrap(),
            "--duration",
            "4",
            "--out",
            dir.join("out").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    ok(&o);
    let table = String::from_utf8_lossy(&o.stdout);
    assert_eq!(table.matches(" flew ").count(), 2, "{table}");
    wait_ok(ground, &glog);
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    // the default circle: radius 5 m about (0, 0, 2), vehicle i's shifted i × 12 m in x
    for (name, center_x) in [("alpha", 0.0), ("bravo", 12.0)] {
        let v = &rep["vehicles"][name];
        assert!(v["states"].as_u64().unwrap() > 100, "{name}: {v}");
        assert_eq!(v["gaps"], 0, "{name}: {v}");
        assert_eq!(v["status"]["vehicle"], name);
        let stages = v["status"]["stages"].as_object().unwrap();
        assert!(
            stages.contains_key("plant-sim") && stages.contains_key("bridge"),
            "{stages:?}"
        );
        // each flies its own path: on its circle, about its own centre, at the last state seen
        let p: Vec<f64> = serde_json::from_value(v["position"].clone()).unwrap();
        let r = ((p[0] - center_x).powi(2) + p[1].powi(2)).sqrt();
        assert!(
            (r - 5.0).abs() < 0.05,
            "{name} at {p:?}: {r} m from its centre"
        );
        let s = summary(&dir.join("out").join(name));
        assert!(s["rms_position_error_m"].as_f64().unwrap() < 0.05);
    }
}

/// `cascade fly` of `cfg` for 1 s, its files under `dir/o`.
fn fly_1s(cfg: &Path, dir: &Path) -> Output {
    cascade()
        .args([
            "fly",
            "--config",
            cfg.to_str().unwrap(),
            "--duration",
            "1",
            "--out",
        ])
        .arg(dir.join("o"))
        .output()
        .unwrap()
}

#[test]
fn a_plain_endpoint_off_loopback_is_refused_before_anything_listens() {
    let dir = tmp("refused");
    let cfg = config(&dir, |d| {
        d["telemetry"]["zenoh"]["vehicle"] = toml_edit::value("alpha");
        d["telemetry"]["zenoh"]["listen"] = array(&["tcp/0.0.0.0:7447"]);
    });
    let o = fly_1s(&cfg, &dir);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("telemetry.zenoh.listen")
            && err.contains("tcp/0.0.0.0:7447")
            && err.contains("loopback"),
        "{err}"
    );
    let cfg = config(&dir, |d| {
        d["telemetry"]["zenoh"]["vehicle"] = toml_edit::value("alpha/beta");
    });
    let o = fly_1s(&cfg, &dir);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("telemetry.zenoh.vehicle"),
        "{err}"
    );
}

#[test]
fn a_tls_bridge_talks_only_to_certificates_of_its_authority() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("tls");
    let (good, other) = (dir.join("certs"), dir.join("other"));
    for d in [&good, &other] {
        let o = Command::new(root().join("scripts/make-certs"))
            .arg(d)
            .output()
            .unwrap();
        ok(&o);
    }
    let f = |d: &Path, n: &str| d.join(n).to_str().unwrap().to_string();
    let endpoint = "tls/127.0.0.1:7454";
    let cfg = config(&dir, |d| {
        d["simulation"]["duration_s"] = toml_edit::value(5.0);
        d["summary"]["window_s"] = toml_edit::value(toml_edit::Array::from_iter([0.0, 5.0]));
        d["summary"]["limits_after_s"] = toml_edit::value(1.0);
        let z = &mut d["telemetry"]["zenoh"];
        z["vehicle"] = toml_edit::value("alpha");
        z["listen"] = array(&[endpoint]);
        z["tls"]["root_ca"] = toml_edit::value(f(&good, "ca.pem"));
        z["tls"]["cert"] = toml_edit::value(f(&good, "vehicle.pem"));
        z["tls"]["key"] = toml_edit::value(f(&good, "vehicle.key"));
    });
    let out = dir.join("fly");
    let fly_log = dir.join("fly.log");
    let mut c = cascade();
    c.args([
        "fly",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let fly = spawn(c, &fly_log);
    // three stations: with a certificate of the vehicle's authority, with one of another
    // authority, and plain TCP to the TLS port
    let station = |name: &str, args: &[String]| {
        let mut c = cascade();
        c.args(["ground", "--for", "5", "--report"])
            .arg(dir.join(format!("{name}.json")))
            .args(args);
        spawn(c, &dir.join(format!("{name}.log")))
    };
    let tls_args = |d: &Path| {
        vec![
            "--connect".to_string(),
            endpoint.to_string(),
            "--tls-ca".into(),
            f(d, "ca.pem"),
            "--tls-cert".into(),
            f(d, "ground.pem"),
            "--tls-key".into(),
            f(d, "ground.key"),
        ]
    };
    let stations = [
        ("trusted", station("trusted", &tls_args(&good))),
        ("stranger", station("stranger", &tls_args(&other))),
        (
            "plain",
            station(
                "plain",
                &["--connect".to_string(), "tcp/127.0.0.1:7454".to_string()],
            ),
        ),
    ];
    for (name, s) in stations {
        wait_ok(s, &dir.join(format!("{name}.log")));
    }
    wait_ok(fly, &fly_log);
    let seen = |name: &str| -> u64 {
        let rep: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(format!("{name}.json"))).unwrap(),
        )
        .unwrap();
        rep["vehicles"]["alpha"]["states"].as_u64().unwrap_or(0)
    };
    assert!(
        seen("trusted") > 200,
        "the trusted station saw {} states",
        seen("trusted")
    );
    assert_eq!(
        seen("stranger"),
        0,
        "a certificate of another authority got through"
    );
    assert_eq!(
        seen("plain"),
        0,
        "plain TCP got through to the TLS endpoint"
    );
}
