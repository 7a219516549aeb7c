//! The flight recorder end to end: real flights of separate processes, killed the hard way
//! (`kill -9` of the logger, of the supervisor, of the whole process group), on a full disk, with
//! a restarted logger; each recording then read back with the `mcap` crate's reader. The loss
//! window is measured on CLOCK_MONOTONIC: the kill's time against the publish time of the last
//! true state in the file (the recorder's promise: at most 250 ms of chunk plus the logger's
//! poll period; the bound: 0.5 s).

use protocol::Channel;
use protocol::{Plain, PlantSample, StageId};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

mod common;
use common::{cascade, summary};

static SERIAL: Mutex<()> = Mutex::new(());

/// The bound on what a kill may lose, ns.
const LOSS_NS: u64 = 500_000_000;

fn tmp(name: &str) -> PathBuf {
    common::tmp("recording", name)
}

fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a plain syscall writing into a local.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A real-time flight of the default config (plus `extra` TOML lines) in its own process group.
fn spawn(dir: &Path, duration: &str, extra: &str, inject: &[&str]) -> Child {
    let base = std::fs::read_to_string(common::root().join("configs/default.toml")).unwrap();
    let cfg = dir.join("flight.toml");
    std::fs::write(&cfg, format!("{base}\n{extra}")).unwrap();
    let mut c = cascade();
    c.arg("fly")
        .arg("--config")
        .arg(&cfg)
        .args(["--duration", duration, "--out"])
        .arg(dir);
    for f in inject {
        c.args(["--inject", f]);
    }
    c.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0)
        .spawn()
        .unwrap()
}

/// The processes whose parent is `pid`, with their command lines.
fn children(pid: u32) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else {
            continue;
        };
        // ppid is the 2nd field after the ")" that ends the command name
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, r)| r.split_whitespace().nth(1))
            .and_then(|s| s.parse::<u32>().ok());
        if ppid == Some(pid) {
            let cmd = std::fs::read(format!("/proc/{p}/cmdline")).unwrap_or_default();
            out.push((p, String::from_utf8_lossy(&cmd).replace('\0', " ")));
        }
    }
    out
}

/// Waits until the flight's recording has been written for `flying` (its plant runs).
fn wait_flying(dir: &Path, flight: &Child, flying: Duration) {
    let since = Instant::now();
    while !(dir.join("recording-000.mcap").exists()
        && children(flight.id())
            .iter()
            .any(|(_, c)| c.contains("stage plant-sim")))
    {
        assert!(
            since.elapsed() < Duration::from_secs(30),
            "the flight did not start"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(flying);
}

/// A real-time flight of `duration` s in its own folder `name`, 3 s under way.
fn flying(name: &str, duration: &str) -> (PathBuf, Child) {
    let dir = tmp(name);
    let flight = spawn(&dir, duration, "", &[]);
    wait_flying(&dir, &flight, Duration::from_secs(3));
    (dir, flight)
}

/// Says how the recording's last true state stands to the kill at `at` (the measured loss).
fn report(what: &str, at: u64, t: &[(u64, u64)]) -> u64 {
    let last = t.last().expect("a true state recorded").1;
    eprintln!(
        "kill -9 of {what}: the recording ends {:.1} ms {} the kill ({} cycles)",
        (at as f64 - last as f64).abs() * 1e-6,
        if last <= at { "before" } else { "after" },
        t.len()
    );
    last
}

fn kill(pid: i32) {
    // SAFETY: a plain syscall; a negative pid is a process group.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
}

/// Cycle and publish time of every true state in a segment, read by the `mcap` crate's own
/// message stream (the file may end in a half-written chunk: it ignores the missing end).
fn truths(path: &Path) -> Vec<(u64, u64)> {
    let bytes = std::fs::read(path).unwrap();
    let mut out = Vec::new();
    let stream =
        mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
            .unwrap();
    for m in stream {
        // a truncated file ends in an error: everything before it is what it holds
        let Ok(m) = m else { break };
        if m.channel.topic == "/plant/truth" {
            let s = PlantSample::from_bytes(&m.data);
            out.push((s.header.cycle, s.header.publish_time_ns));
        }
    }
    out
}

/// Every cycle from the first to the last, in order, none missing.
fn contiguous(t: &[(u64, u64)]) -> bool {
    t.windows(2).all(|w| w[1].0 == w[0].0 + 1)
}

fn wait_exit(mut c: Child, within: Duration) -> std::process::Output {
    let since = Instant::now();
    while c.try_wait().unwrap().is_none() {
        assert!(since.elapsed() < within, "the flight did not end");
        std::thread::sleep(Duration::from_millis(50));
    }
    c.wait_with_output().unwrap()
}

#[test]
fn kill_9_of_the_logger_loses_at_most_half_a_second_and_the_vehicle_flies_on() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // 12 s: the summary window is [10, 12] s, after the kill
    let (dir, flight) = flying("logger", "12");
    let (logger, _) = children(flight.id())
        .into_iter()
        .find(|(_, c)| c.contains("stage logger"))
        .expect("a logger");
    let at = now_ns();
    kill(logger as i32);
    let o = wait_exit(flight, Duration::from_secs(30));
    let err = String::from_utf8_lossy(&o.stderr);
    let seg = dir.join("recording-000.mcap");
    let t = truths(&seg);
    assert!(
        contiguous(&t) && t[0].0 == 0,
        "cycles missing before the kill"
    );
    let last = report("the logger", at, &t);
    assert!(last + LOSS_NS >= at, "lost {} ms", (at - last) / 1_000_000);
    // the logger was killed, not stopped: nothing after the kill
    assert!(last < at, "a sample after the kill");
    // the vehicle flew on to its end, the supervisor said the logger failed and the
    // recording was cut, and the log was still derived from what was kept
    assert!(
        err.contains("stage logger failed") && err.contains("not closed"),
        "{err}"
    );
    let s = summary(&dir);
    assert_eq!(
        s["pipeline"]["cycles_in_log"].as_u64(),
        Some(t.len() as u64)
    );
    let plant = s["pipeline"]["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|st| st["stage"] == "plant-sim")
        .unwrap()
        .clone();
    assert_eq!(plant["cycles"], 12000, "{plant}");
    // no cycle of the window was logged: no number is given for it
    assert_eq!(s["cycles_in_window"], 0, "{s}");
    assert!(s["rms_position_error_m"].is_null(), "{s}");
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("no cycle logged over [10.0, 12.0] s")
            && out.contains("no cycle was logged in that window"),
        "{out}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn kill_9_of_the_supervisor_leaves_a_closed_recording_that_exports() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (dir, flight) = flying("supervisor", "30");
    let pid = flight.id();
    let stages: Vec<u32> = children(pid).into_iter().map(|(p, _)| p).collect();
    let at = now_ns();
    kill(pid as i32);
    let _ = wait_exit(flight, Duration::from_secs(5));
    // the stages get SIGTERM from the kernel (PR_SET_PDEATHSIG): the logger closes the file
    let since = Instant::now();
    while stages
        .iter()
        .any(|p| Path::new(&format!("/proc/{p}")).exists())
    {
        assert!(since.elapsed() < Duration::from_secs(15), "stages left");
        std::thread::sleep(Duration::from_millis(50));
    }
    let seg = dir.join("recording-000.mcap");
    let info = recorder::read::read(&seg, |_| {}).unwrap();
    assert!(
        info.unfinished.is_none() && info.end.is_some(),
        "not closed"
    );
    assert_eq!(info.end.unwrap()["ended"], "a signal");
    let t = truths(&seg);
    assert!(contiguous(&t) && t[0].0 == 0);
    let last = report("the supervisor", at, &t);
    assert!(last + LOSS_NS >= at);
    // nobody derived the log: `cascade export` does it from the recording
    assert!(!dir.join("log.csv").exists());
    let out = dir.join("export");
    let o = cascade()
        .arg("export")
        .arg(&dir)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = std::fs::read_to_string(out.join("log.csv"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(rows, t.len() + 1, "a header and a row per recorded cycle");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn kill_9_of_the_whole_group_leaves_a_file_that_reads_up_to_the_last_chunk() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (dir, flight) = flying("group", "30");
    let at = now_ns();
    kill(-(flight.id() as i32));
    let _ = wait_exit(flight, Duration::from_secs(5));
    let seg = dir.join("recording-000.mcap");
    let t = truths(&seg);
    assert!(contiguous(&t) && t[0].0 == 0);
    let last = report("the group", at, &t);
    assert!(last + LOSS_NS >= at && last < at);
    let info = recorder::read::read(&seg, |_| {}).unwrap();
    assert!(info.unfinished.is_some() && info.end.is_none());
    // and the flight's files come back from it
    let o = cascade()
        .arg("export")
        .arg(&seg)
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        summary(&dir)["pipeline"]["cycles_in_log"].as_u64(),
        Some(t.len() as u64)
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_restarted_logger_continues_in_a_new_segment_and_together_they_cover_the_flight() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("restart");
    let flight = spawn(
        &dir,
        "6",
        "[failsafe]\non_stage_failure = \"restart\"\n",
        &["kill:logger@2.5"],
    );
    let o = wait_exit(flight, Duration::from_secs(60));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let (a, b) = (
        truths(&dir.join("recording-000.mcap")),
        truths(&dir.join("recording-001.mcap")),
    );
    assert!(contiguous(&a) && contiguous(&b) && a[0].0 == 0);
    assert_eq!(
        b.last().unwrap().0,
        6000,
        "the second segment runs to the end"
    );
    // the gap: the cycles flown between the first logger's last chunk and the second's start
    let gap_s = (b[0].1 - a.last().unwrap().1) as f64 * 1e-9;
    let restarted = err
        .lines()
        .find(|l| l.contains("restarted logger"))
        .expect("a restart event");
    eprintln!(
        "restarted logger: segments hold cycles 0..={} and {}..={}; gap {gap_s:.3} s",
        a.last().unwrap().0,
        b[0].0,
        b.last().unwrap().0
    );
    // no longer than the restart: the kill's loss (≤ 0.5 s) plus the new process's start
    assert!(gap_s < 2.0, "gap {gap_s} s ({restarted})");
    // both segments say what the flight injected, and the second that the logger restarted
    let info = recorder::read::read(&dir.join("recording-001.mcap"), |_| {}).unwrap();
    assert_eq!(info.start["injections"], "kill:logger@2.5");
    let s = summary(&dir);
    assert_eq!(s["pipeline"]["recording"].as_array().unwrap().len(), 2);
    assert_eq!(
        s["pipeline"]["cycles_in_log"].as_u64(),
        Some((a.len() + b.len()) as u64)
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_recordings_channels_schemas_and_counts_match_the_flight() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("channels");
    let o = cascade()
        .args(["fly", "--lockstep", "--duration", "2", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(dir.join("recording-000.mcap")).unwrap();
    // the closed file's summary section, read by the crate's indexed reader
    let sum = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let counts = sum.stats.as_ref().unwrap().channel_message_counts.clone();
    let by_topic = |t: &str| {
        let c = sum.channels.values().find(|c| c.topic == t).expect(t);
        (c.clone(), counts.get(&c.id).copied().unwrap_or(0))
    };
    for e in &protocol::topology::GRAPH {
        let (c, n) = by_topic(&recorder::topic(e.channel));
        let schema = c.schema.as_ref().unwrap();
        assert_eq!(
            (
                c.message_encoding.as_str(),
                schema.encoding.as_str(),
                schema.name.as_str()
            ),
            ("ros1", "ros1msg", format!("cascade/{}", e.sample).as_str())
        );
        match e.channel {
            // t = 0 … 2 s at 1 kHz: one per cycle, evaluations and nothing else
            _ if e.recorded => assert_eq!(n, 2001, "{}", e.path),
            protocol::Channel::Heartbeat => assert!(n >= 5, "{n} heartbeats"),
            // no bridge, no monitor in this flight: nothing on their channels, yet a topic
            _ if e
                .publisher
                .is_some_and(|p| !protocol::StageId::PROCESSES.contains(&p)) =>
            {
                assert_eq!(n, 0, "{}", e.path)
            }
            other => panic!("{other:?} is neither recorded per cycle nor known here"),
        }
    }
    for (t, schema) in [
        ("/vehicle/pose", "foxglove.PoseInFrame"),
        ("/vehicle/desired_pose", "foxglove.PoseInFrame"),
        ("/tf", "foxglove.FrameTransform"),
    ] {
        let (c, n) = by_topic(t);
        assert_eq!(c.schema.as_ref().unwrap().name, schema);
        assert_eq!(c.message_encoding, "json");
        // 50 Hz of 2001 cycles: cycles 0, 20, … 2000
        assert_eq!(n, 101, "{t}");
    }
    // the pose is the truth's, a valid Foxglove JSON message
    let stream = mcap::MessageStream::new(&bytes).unwrap();
    let (mut poses, mut truth) = (Vec::new(), Vec::new());
    for m in stream.map(Result::unwrap) {
        match m.channel.topic.as_str() {
            "/vehicle/pose" => {
                poses.push(serde_json::from_slice::<serde_json::Value>(&m.data).unwrap())
            }
            "/plant/truth" => truth.push(PlantSample::from_bytes(&m.data)),
            _ => {}
        }
    }
    let (p, s) = (&poses[5], &truth[100]);
    assert_eq!(p["pose"]["position"]["x"].as_f64(), Some(s.position[0]));
    assert_eq!(
        p["pose"]["orientation"]["w"].as_f64(),
        Some(s.quaternion[0])
    );
    assert_eq!(p["timestamp"]["nsec"].as_u64(), Some(100_000_000));
    assert_eq!(summary(&dir)["pipeline"]["cycles_logged"], 2001);
    let _ = Channel::Truth;
    std::fs::remove_dir_all(&dir).ok();
}

/// The logger's peak RSS of a lock-step flight of `seconds`, as its recording's end says.
fn logger_rss_kib(dir: &Path, seconds: &str) -> u64 {
    let o = cascade()
        .args(["fly", "--lockstep", "--duration", seconds, "--out"])
        .arg(dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let info = recorder::read::read(&dir.join("recording-000.mcap"), |_| {}).unwrap();
    info.end.unwrap()["logger_peak_rss_kib"].parse().unwrap()
}

#[test]
fn the_loggers_memory_does_not_grow_with_the_flight() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("rss");
    let short = logger_rss_kib(&dir, "5");
    let long = logger_rss_kib(&dir, "100");
    eprintln!("logger peak RSS: 5 s {short} KiB, 100 s {long} KiB");
    // 95 000 more cycles: a logger keeping them would grow by ~130 MB (1.4 KB a cycle)
    assert!(
        long < short + 8 * 1024,
        "logger RSS {short} KiB for 5 s, {long} KiB for 100 s"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_full_disk_stops_the_recording_says_what_was_kept_and_the_vehicle_flies_on() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("full");
    // a 512-KiB tmpfs: the recording fills it within the first second
    let mnt = dir.join("disk");
    std::fs::create_dir_all(&mnt).unwrap();
    let ok = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=512k", "tmpfs"])
        .arg(&mnt)
        .status()
        .unwrap();
    assert!(ok.success(), "this test mounts a tmpfs: it needs root");
    let flight = spawn(&mnt, "4", "", &[]);
    let o = wait_exit(flight, Duration::from_secs(60));
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    );
    let t = truths(&mnt.join("recording-000.mcap"));
    let _ = std::process::Command::new("umount").arg(&mnt).status();
    let stopped = err
        .lines()
        .find(|l| l.contains("recording stopped"))
        .unwrap_or_else(|| panic!("no report of the full disk: {err}"));
    assert!(stopped.contains("No space left on device"), "{stopped}");
    // no room for the log either: the supervisor says so, and the command fails
    assert!(
        !o.status.success() && err.contains("but") && err.contains("no log could be derived"),
        "{err}"
    );
    // what it says it kept is what the file holds
    let kept: f64 = stopped
        .split("up to t = ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{stopped}"));
    assert!(contiguous(&t) && !t.is_empty());
    assert!(
        (t.last().unwrap().0 as f64 * 1e-3 - kept).abs() < 0.0015,
        "{kept} vs {:?}",
        t.last()
    );
    // the vehicle flew on: every stage ran to the flight's end and exited normally
    for stage in StageId::PROCESSES.map(StageId::name) {
        let line = out
            .lines()
            .find(|l| l.trim_start().starts_with(stage))
            .unwrap_or_else(|| panic!("{stage}: {out}"));
        assert!(line.contains("exit status: 0"), "{line}");
    }
    let plant: Vec<&str> = out
        .lines()
        .find(|l| l.contains("plant-sim"))
        .unwrap()
        .split_whitespace()
        .collect();
    let at = plant.iter().position(|w| *w == "cycles").unwrap();
    assert_eq!(plant[at + 1], "4000", "{plant:?}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The first word after `marker` on the flight's stderr (read line by line as it comes), and
/// a thread that reads the rest (so the flight never blocks on a full pipe).
/// The line [`said`] found last.
static LAST_SAID: Mutex<String> = Mutex::new(String::new());

fn said(flight: &mut Child, marker: &str) -> (String, std::thread::JoinHandle<()>) {
    let mut err = std::io::BufReader::new(flight.stderr.take().unwrap());
    let mut line = String::new();
    loop {
        line.clear();
        let n = std::io::BufRead::read_line(&mut err, &mut line).unwrap();
        assert!(n > 0, "the flight never said {marker:?}");
        if let Some(word) = line
            .split(marker)
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
        {
            *LAST_SAID.lock().unwrap() = line.clone();
            let rest = std::thread::spawn(move || {
                let _ = std::io::Read::read_to_end(&mut err, &mut Vec::new());
            });
            return (word.to_string(), rest);
        }
    }
}

#[test]
fn top_shows_every_stage_of_a_running_flight() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("top");
    let mut flight = spawn(&dir, "6", "", &[]);
    // the supervisor says the flight's domain once every stage runs
    let (domain, rest) = said(&mut flight, "running in domain ");
    std::thread::sleep(Duration::from_secs(1));
    let o = cascade()
        .args(["top", "--frames", "3", "--hz", "2", "--domain"])
        .arg(&domain)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let last = text.rsplit("cascade top").next().unwrap();
    assert!(last.contains("failsafe: off"), "{last}");
    for stage in StageId::PROCESSES.map(StageId::name) {
        let row: Vec<&str> = last
            .lines()
            .find(|l| l.starts_with(stage))
            .unwrap_or_else(|| panic!("no {stage} row: {last}"))
            .split_whitespace()
            .collect();
        assert_eq!(row.last(), Some(&"running"), "{row:?}");
        let rate: f64 = row[2].parse().unwrap();
        assert!(rate > 0.0, "{stage} rate {rate}");
        if stage != "logger" {
            // a latency was measured from its outputs
            let p50: f64 = row[5].parse().unwrap_or_else(|_| panic!("{row:?}"));
            assert!(p50 > 0.0);
        }
    }
    let _ = flight.wait();
    rest.join().unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

/// A WebSocket client of the live view on `port`, offering `subprotocol`; checks the server
/// chose it.
fn live_client(
    port: u16,
    subprotocol: &str,
) -> tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<std::net::TcpStream>> {
    let mut req = tungstenite::client::IntoClientRequest::into_client_request(format!(
        "ws://127.0.0.1:{port}"
    ))
    .unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", subprotocol.parse().unwrap());
    let (ws, response) = tungstenite::connect(req).unwrap();
    assert_eq!(
        response.headers()["sec-websocket-protocol"],
        subprotocol,
        "the server speaks {subprotocol}"
    );
    ws
}

#[test]
fn the_live_view_streams_the_recorded_channels_on_the_flights_clock_to_old_and_new_clients() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("live");
    let base = std::fs::read_to_string(common::root().join("configs/default.toml")).unwrap();
    std::fs::write(dir.join("flight.toml"), base).unwrap();
    let mut flight = cascade()
        .arg("fly")
        .arg("--config")
        .arg(dir.join("flight.toml"))
        .args(["--duration", "6", "--live", "0", "--out"])
        .arg(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // the logger says where it listens (port 0: the kernel picked one), and the older
    // subprotocol's door
    let (port, drain) = said(&mut flight, "live view for Foxglove on ws://127.0.0.1:");
    let port: u16 = port.parse().unwrap();
    let v1_port = port_of_v1_door(port);
    // a current client (the SDK's subprotocol) is served on the main port
    let mut sdk = live_client(port, "foxglove.sdk.v1");
    let info = loop {
        if let tungstenite::Message::Text(t) = sdk.read().unwrap() {
            let v: serde_json::Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "serverInfo" {
                break v;
            }
        }
    };
    // it tells its viewers the flight's time
    let caps: Vec<&str> = info["capabilities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    assert!(caps.contains(&"time"), "{info}");
    drop(sdk);
    // a client as Foxglove Studio 1.x is one: the older subprotocol, through the door; it joins
    // late, after the stages started
    std::thread::sleep(Duration::from_millis(1500));
    let mut ws = live_client(v1_port, "foxglove.websocket.v1");
    let (mut truth_channel, mut events_channel) = (None, None);
    while truth_channel.is_none() || events_channel.is_none() {
        if let tungstenite::Message::Text(t) = ws.read().unwrap() {
            let v: serde_json::Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "advertise" {
                for c in v["channels"].as_array().unwrap() {
                    if c["topic"] == "/plant/truth" {
                        assert_eq!(c["encoding"], "ros1");
                        assert_eq!(c["schemaName"], "cascade/PlantSample");
                        truth_channel = c["id"].as_u64();
                    }
                    if c["topic"] == "/events" {
                        events_channel = c["id"].as_u64();
                    }
                }
            }
        }
    }
    let sub = serde_json::json!({"op": "subscribe", "subscriptions": [
        {"id": 7, "channelId": truth_channel},
        {"id": 8, "channelId": events_channel},
    ]});
    ws.send(tungstenite::Message::Text(sub.to_string().into()))
        .unwrap();
    let (mut cycles, mut times, mut truth_times, mut events) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    while cycles.len() < 200 || times.len() < 20 {
        let tungstenite::Message::Binary(b) = ws.read().unwrap() else {
            continue;
        };
        match b[0] {
            // message data: subscription id, log time, the payload
            1 => {
                let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
                let log_time = u64::from_le_bytes(b[5..13].try_into().unwrap());
                let payload = &b[13..];
                if sub == 8 {
                    let e: serde_json::Value = serde_json::from_slice(payload).unwrap();
                    events.push(e["event"].as_str().unwrap().to_string());
                    continue;
                }
                assert_eq!(sub, 7);
                assert_eq!(payload.len(), size_of::<PlantSample>());
                let s = PlantSample::from_bytes(payload);
                assert_eq!(
                    log_time,
                    (s.header.t * 1e9).round() as u64,
                    "log time is flight time"
                );
                cycles.push(s.header.cycle);
                truth_times.push(log_time);
            }
            // time: the flight's, ns
            2 => times.push(u64::from_le_bytes(b[1..9].try_into().unwrap())),
            _ => {}
        }
    }
    // the live samples are the flight's, in order (a slow client may miss some)
    assert!(cycles.windows(2).all(|w| w[1] > w[0]), "{cycles:?}");
    // the time it says is the flight's: increasing, 1.5 s or more in, within the samples'
    assert!(times.windows(2).all(|w| w[1] >= w[0]), "{times:?}");
    assert!(
        times[0] >= 1_000_000_000,
        "flight time, not the wall clock: {times:?}"
    );
    let newest = *truth_times.last().unwrap();
    assert!(
        *times.last().unwrap() <= newest + 100_000_000,
        "time {} ns, newest sample {newest} ns",
        times.last().unwrap()
    );
    // the events so far came to the client that joined late: every stage's start
    for stage in [
        "logger",
        "inner-loop",
        "outer-loop",
        "estimator",
        "plant-sim",
    ] {
        let started = format!("{stage} started");
        assert!(
            events.iter().any(|e| e.starts_with(&started)),
            "{started}: {events:?}"
        );
    }
    drop(ws);
    let _ = flight.wait();
    drain.join().unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

/// The port of the live view's `foxglove.websocket.v1` door: the logger's line names it after
/// the main port's.
fn port_of_v1_door(main: u16) -> u16 {
    let line = LAST_SAID.lock().unwrap().clone();
    let after = line
        .split("Foxglove Studio 1.x: ws://127.0.0.1:")
        .nth(1)
        .unwrap_or_else(|| panic!("no door in {line:?}"));
    let port: u16 = after.trim().trim_end_matches(')').parse().unwrap();
    assert_ne!(port, main);
    port
}

#[test]
fn a_live_client_that_subscribes_to_everything_and_stops_reading_never_stalls_the_recorder() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("stalled");
    let base = std::fs::read_to_string(common::root().join("configs/default.toml")).unwrap();
    std::fs::write(dir.join("flight.toml"), base).unwrap();
    let flight = cascade()
        .arg("fly")
        .arg("--config")
        .arg(dir.join("flight.toml"))
        .args(["--duration", "8", "--live", "0", "--out"])
        .arg(&dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut flight = flight;
    let (port, drain) = said(&mut flight, "live view for Foxglove on ws://127.0.0.1:");
    let mut ws = live_client(port.parse().unwrap(), "foxglove.sdk.v1");
    // every channel the server advertises, at full rate
    let mut ids = Vec::new();
    let since = Instant::now();
    while ids.len() < recorder::TOPICS.len() && since.elapsed() < Duration::from_secs(5) {
        if let tungstenite::Message::Text(t) = ws.read().unwrap() {
            let v: serde_json::Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "advertise" {
                ids.extend(
                    v["channels"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|c| c["id"].clone()),
                );
            }
        }
    }
    assert_eq!(ids.len(), recorder::TOPICS.len());
    let subs: Vec<serde_json::Value> = ids
        .iter()
        .enumerate()
        .map(|(i, id)| serde_json::json!({"id": i, "channelId": id}))
        .collect();
    let sub = serde_json::json!({"op": "subscribe", "subscriptions": subs});
    ws.send(tungstenite::Message::Text(sub.to_string().into()))
        .unwrap();
    // … and never reads again: the socket stays open, its buffers fill
    let o = flight.wait_with_output().unwrap();
    drop(ws);
    drain.join().unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}");
    // the recorder went on: every cycle is in the file, the logger was never taken for hung
    let s = summary(&dir);
    assert_eq!(s["pipeline"]["cycles_in_log"], 8001, "{out}");
    assert_eq!(s["pipeline"]["gaps"], serde_json::json!([0, 0, 0, 0, 0]));
    let logger = s["pipeline"]["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|st| st["stage"] == "logger")
        .unwrap()
        .clone();
    assert_eq!(logger["exit"], "exit status: 0", "{logger}");
    // what the strict readers need, read back with the MCAP crate: every chunk has messages
    // (so message indexes), every message is at flight time (publish = log time), and the
    // heartbeats are placed across the flight, not at 0
    let bytes = std::fs::read(dir.join("recording-000.mcap")).unwrap();
    let sum = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    assert!(!sum.chunk_indexes.is_empty());
    for c in &sum.chunk_indexes {
        assert!(
            !c.message_index_offsets.is_empty(),
            "a chunk without messages at {}",
            c.chunk_start_offset
        );
    }
    let mut beats = Vec::new();
    for m in mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
    {
        assert_eq!(m.publish_time, m.log_time, "{}", m.channel.topic);
        if m.channel.topic == "/heartbeat" {
            beats.push(m.log_time as f64 * 1e-9);
        }
    }
    let (first, last) = (beats[0], *beats.last().unwrap());
    assert!(
        first < 1.0 && last > 7.0 && beats.windows(2).all(|w| w[1] >= w[0]),
        "heartbeats at {first} .. {last} s of an 8-s flight"
    );
    std::fs::remove_dir_all(&dir).ok();
}
