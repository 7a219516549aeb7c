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
        .find(|c| c.topic == recorder::topic(protocol::Channel::Reference))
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

/// A small deterministic generator for the hostile bytes (splitmix64).
struct Mix(u64);

impl Mix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }

    fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next() as u8).collect()
    }
}

/// The numbers of the bridge's last line: `references: N received, N taken, refused: N
/// wrong_type, …; N dropped, N pending`, by name.
fn bridge_counts(log: &str) -> std::collections::BTreeMap<String, u64> {
    let line = log
        .lines()
        .find(|l| l.starts_with("bridge:") && l.contains("references:"))
        .unwrap_or_else(|| panic!("no bridge line in:\n{log}"));
    let tail = &line[line.find("references:").unwrap() + "references:".len()..];
    tail.split([',', ';', ':'])
        .filter_map(|part| {
            let mut w = part.split_whitespace();
            let n = w.next()?.parse().ok()?;
            Some((w.next()?.to_string(), n))
        })
        .collect()
}

#[test]
fn hostile_references_are_all_accounted_for_and_one_taken_at_speed_keeps_inside_the_envelope() {
    use protocol::Plain;
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("hostile");
    let endpoint = "tcp/127.0.0.1:7461";
    // the docs' envelope; the default flight's circle runs at 4 m/s, twice its speed limit
    let (min, max, limit) = ([-20.0, -20.0, 0.5], [20.0, 20.0, 10.0], 2.0);
    let cfg = config(&dir, |d| {
        d["telemetry"]["zenoh"]["vehicle"] = toml_edit::value("alpha");
        d["telemetry"]["zenoh"]["listen"] = array(&[endpoint]);
        let e = &mut d["telemetry"]["zenoh"]["envelope"];
        e["min_m"] = toml_edit::value(toml_edit::Array::from_iter(min));
        e["max_m"] = toml_edit::value(toml_edit::Array::from_iter(max));
        e["max_speed_m_s"] = toml_edit::value(limit);
    });
    let out = dir.join("fly");
    let log = dir.join("fly.log");
    let mut c = Command::new(env!("CARGO_BIN_EXE_cascade"));
    c.current_dir(root())
        .args(["fly", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out);
    let fly = spawn(c, &log);
    let link = network::Link {
        listen: Vec::new(),
        connect: vec![endpoint.to_string()],
        tls: None,
    };
    let mut ground = network::ground::Ground::open(&link).expect("a ground session");
    let flight_time = |g: &mut network::ground::Ground| {
        g.poll();
        g.vehicles
            .get("alpha")
            .and_then(|v| v.state)
            .map_or(0.0, |s| s.header.t)
    };
    let wait_for = |g: &mut network::ground::Ground, t: f64| {
        let give_up = Instant::now() + Duration::from_secs(40);
        while flight_time(g) < t {
            assert!(
                Instant::now() < give_up,
                "the flight never reached t = {t} s"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    wait_for(&mut ground, 2.0);

    // 3000 hostile puts as fast as the link takes them: random bytes under random encodings,
    // the right encoding with the wrong size, NaN and infinities, points outside, absurd
    // speeds and yaws; spoofed telemetry on the vehicle's other keys between them
    let name = network::codec::type_name::<protocol::ReferenceCommand>();
    let size = size_of::<protocol::ReferenceCommand>();
    let mut rng = Mix(26);
    let mut sent = 0u64;
    let inside = protocol::ReferenceCommand {
        position: [3.0, -2.0, 3.0],
        yaw: 0.5,
        speed_m_s: limit,
        ..Default::default()
    };
    for i in 0..3000 {
        let mut r = inside;
        let (encoding, bytes): (&str, Vec<u8>) = match i % 7 {
            0 => {
                let n = rng.below(400) as usize;
                let enc = ["text/plain", "cascade.StateEstimate.v6", "", name];
                (enc[rng.below(4) as usize], rng.bytes(n))
            }
            1 => {
                let n = [0, 1, size - 1, size + 1, 2 * size][rng.below(5) as usize];
                (name, rng.bytes(n))
            }
            2 => {
                let bad = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][rng.below(3) as usize];
                match rng.below(5) {
                    k @ 0..=2 => r.position[k as usize] = bad,
                    3 => r.yaw = bad,
                    _ => r.speed_m_s = bad,
                }
                (name, r.as_bytes().to_vec())
            }
            3 => {
                let outside = [
                    (0, -20.001),
                    (0, 20.001),
                    (1, -1e9),
                    (1, 20.001),
                    (2, 0.49),
                    (2, 10.001),
                ];
                let (axis, x) = outside[rng.below(6) as usize];
                r.position[axis] = x;
                (name, r.as_bytes().to_vec())
            }
            4 => {
                r.speed_m_s = [limit + 1e-6, 1e9, -1.0][rng.below(3) as usize];
                (name, r.as_bytes().to_vec())
            }
            5 => {
                r.yaw = [3.2, -100.0, 1e300][rng.below(3) as usize];
                (name, r.as_bytes().to_vec())
            }
            _ => {
                // the right type and size, random contents, but never a point inside
                let mut b = rng.bytes(size);
                let z = 1e6f64.to_ne_bytes();
                let at = std::mem::offset_of!(protocol::ReferenceCommand, position) + 16;
                b[at..at + 8].copy_from_slice(&z);
                (name, b)
            }
        };
        ground.send_raw("alpha", encoding, &bytes).unwrap();
        sent += 1;
        if i % 100 == 0 {
            for k in [
                "cascade/alpha/state",
                "cascade/alpha/status",
                "cascade/alpha/setpoint",
            ] {
                ground.put(k, name, &rng.bytes(64)).unwrap();
            }
        }
    }
    // then one valid reference, taken while the vehicle flies the circle at 4 m/s
    wait_for(&mut ground, 7.0);
    ground.send_reference("alpha", &inside).unwrap();
    sent += 1;
    drop(ground);
    wait_ok(fly, &log);

    // every put accounted for: taken + refused by reason + dropped = received = sent
    let text = std::fs::read_to_string(&log).unwrap();
    let n = bridge_counts(&text);
    eprintln!("sent {sent}; the bridge: {n:?}");
    assert_eq!(n["received"], sent, "{text}");
    assert_eq!(n["taken"], 1, "{n:?}");
    assert_eq!(n["pending"], 0, "{n:?}");
    let refused: u64 = [
        "wrong_type",
        "wrong_size",
        "non_finite",
        "outside_envelope",
        "path_outside_envelope",
    ]
    .iter()
    .map(|k| n[*k])
    .sum();
    assert_eq!(n["taken"] + refused + n["dropped"], n["received"], "{n:?}");
    for k in ["wrong_type", "wrong_size", "non_finite", "outside_envelope"] {
        assert!(n[k] > 0, "no {k} counted: {n:?}");
    }
    assert!(
        text.contains("references from the bridge: 1 flown, 0 refused"),
        "{text}"
    );

    // the whole flown path, every cycle: inside the envelope, no faster than it was going
    // when it took the reference, and from the longest braking on (15/8 v₀ / 1 m/s²) no
    // faster than the speed asked; the tolerances are the tracking error's
    let csv = std::fs::read_to_string(out.join("log.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (t, flags) = (col("t"), col("flags"));
    let (p, pd, v) = (
        [col("x"), col("y"), col("z")],
        [col("x_d"), col("y_d"), col("z_d")],
        [col("vx"), col("vy"), col("vz")],
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| {
            l.split(',')
                .map(|x| x.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .filter(|r: &Vec<f64>| pd.iter().chain(&p).all(|&i| r[i].is_finite()))
        .collect();
    let taken = rows
        .iter()
        .position(|r| r[flags] as u32 & protocol::flags::REFERENCE_TAKEN != 0)
        .expect("a cycle flagged REFERENCE_TAKEN");
    let speed = |r: &Vec<f64>| v.iter().map(|&i| r[i] * r[i]).sum::<f64>().sqrt();
    let (t0, v0) = (rows[taken][t], speed(&rows[taken]));
    assert!(v0 > 3.5, "taken at speed: {v0} m/s at t = {t0}");
    let braked = t0 + outer_loop::transfer::STOP_PEAK_TO_MEAN_DECEL * v0 / 1.0;
    let tol = 0.05;
    let slack = 1.0 + outer_loop::transfer::SPEED_TOLERANCE;
    let margin = |r: &Vec<f64>, cols: &[usize; 3]| {
        (0..3)
            .map(|k| (r[cols[k]] - min[k]).min(max[k] - r[cols[k]]))
            .fold(f64::INFINITY, f64::min)
    };
    let (mut least, mut least_ref, mut peak, mut peak_late) =
        (f64::INFINITY, f64::INFINITY, 0.0f64, 0.0f64);
    for r in &rows[taken..] {
        least = least.min(margin(r, &p));
        least_ref = least_ref.min(margin(r, &pd));
        peak = peak.max(speed(r));
        if r[t] >= braked {
            peak_late = peak_late.max(speed(r));
        }
    }
    eprintln!(
        "taken at t = {t0:.3} s at {v0:.2} m/s: least envelope margin {least:.3} m (reference {least_ref:.3} m), peak speed {peak:.2} m/s, after braking {peak_late:.2} m/s (limit {limit})"
    );
    assert!(
        least_ref >= 0.0,
        "the reference left the envelope by {least_ref} m"
    );
    assert!(least >= -tol, "the vehicle left the envelope by {least} m");
    assert!(peak <= v0 * slack + tol, "peak speed {peak} m/s from {v0}");
    assert!(
        peak_late <= limit * slack + tol,
        "{peak_late} m/s after braking"
    );
    // and it arrived
    let last = rows.last().unwrap();
    let e = (0..3)
        .map(|k| (last[p[k]] - inside.position[k]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(e < tol, "final position {e} m from the reference");
}
