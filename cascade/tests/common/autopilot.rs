//! Helpers of the tests that fly a real autopilot through the MAVLink bridge (px4_sitl.rs,
//! ardupilot_sitl.rs).

use super::{cascade, root};
use mavlink::common::MavMessage;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

/// `start-px4`'s and `start-copter`'s exit status when the machine provides no build.
pub const NO_BUILD: i32 = 3;

/// A real autopilot SITL instance started by one of ../shared's start scripts, stopped when
/// dropped.
pub struct Sitl {
    pid: u32,
}

impl Sitl {
    /// Runs `../shared/<script> <work> <instance>` with `env` (the script waits until the
    /// autopilot is ready, as `env` asks) and takes the pid it writes to
    /// `<work>/<stem>-<instance>.pid`. `None`, said as "SKIPPED: …", where the script is
    /// absent or says the machine provides no build; any other failure fails the test, with
    /// the autopilot's log.
    pub fn start(
        script: &str,
        work: &str,
        stem: &str,
        instance: u16,
        env: &[(String, String)],
    ) -> Option<Self> {
        let script = root().join("../shared").join(script);
        if !script.exists() {
            eprintln!(
                "SKIPPED: {} is absent, so there is no autopilot SITL to fly against",
                script.display()
            );
            return None;
        }
        let work = root().join(work);
        let pid_file = work.join(format!("{stem}-{instance}.pid"));
        // an instance left by an aborted run would hold the ports
        if let Ok(pid) = std::fs::read_to_string(&pid_file) {
            let _ = Command::new("kill").arg(pid.trim()).status();
            std::thread::sleep(Duration::from_millis(500));
        }
        let o = Command::new(&script)
            .arg(&work)
            .arg(instance.to_string())
            .envs(env.iter().map(|(k, v)| (k, v)))
            .output()
            .unwrap();
        let said = String::from_utf8_lossy(&o.stderr);
        if o.status.code() == Some(NO_BUILD) {
            eprintln!("SKIPPED: {} says: {}", script.display(), said.trim());
            return None;
        }
        let log = std::fs::read_to_string(work.join(format!("{stem}-{instance}.log")))
            .unwrap_or_default();
        assert!(
            o.status.success(),
            "{} instance {instance} did not start ({}): {said}\n{log}",
            script.display(),
            o.status
        );
        let pid = std::fs::read_to_string(&pid_file)
            .unwrap()
            .trim()
            .parse()
            .unwrap();
        Some(Self { pid })
    }
}

impl Drop for Sitl {
    fn drop(&mut self) {
        let _ = Command::new("kill").arg(self.pid.to_string()).status();
    }
}

/// Every MAVLink 2 message of a datagram.
pub fn messages(bytes: &[u8]) -> Vec<MavMessage> {
    let mut r = mavlink::peek_reader::PeekReader::new(bytes);
    let mut out = Vec::new();
    loop {
        match mavlink::read_v2_msg::<MavMessage, _>(&mut r) {
            Ok((_, m)) => out.push(m),
            Err(mavlink::error::MessageReadError::Io(_)) => return out,
            Err(_) => {}
        }
    }
}

/// Flies `config` on the pipeline into `out`: the flight's output, once it is over.
pub fn fly(config: &Path, out: &Path) -> std::process::Output {
    cascade()
        .args(["fly", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
        .wait_with_output()
        .unwrap()
}

/// The bridge's report (`mavlink-bridge.json`) of a flight's folder.
pub fn bridge_report(out: &Path) -> serde_json::Value {
    let p = out.join("mavlink-bridge.json");
    serde_json::from_str(&std::fs::read_to_string(&p).unwrap_or_else(|e| {
        panic!("{}: {e}", p.display());
    }))
    .unwrap()
}

/// The handshake's phases the report lists, in order.
pub fn phases(r: &serde_json::Value) -> Vec<String> {
    r["phases_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["phase"].as_str().unwrap().to_string())
        .collect()
}
