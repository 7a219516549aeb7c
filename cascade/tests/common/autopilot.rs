//! Helpers of the tests that fly a real autopilot through the MAVLink bridge (px4_sitl.rs,
//! ardupilot_sitl.rs).

use super::cascade;
use mavlink::common::MavMessage;
use std::path::Path;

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
