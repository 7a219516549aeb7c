//! The recorder against the `mcap` crate's reader: what goes in comes out bit for bit, a file
//! copied while it is being written (what a `kill -9` leaves) reads up to its last flush.

use protocol::Channel;
use protocol::{ActuatorCommand, Header, Plain, PlantSample};
use recorder::{FLUSH_NS, Flight, Recorder, read};
use std::collections::BTreeMap;
use std::path::PathBuf;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cascade-rec-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn flight() -> Flight {
    Flight {
        config_toml: "[controller]\nrate_hz = 1000.0\n".into(),
        mode: "realtime",
        last_cycle: u64::MAX,
        rate_hz: 1000.0,
        injections: vec!["kill:logger@2.5".into()],
    }
}

fn truth(k: u64) -> PlantSample {
    PlantSample {
        header: Header {
            sequence: k,
            cycle: k,
            t: k as f64 * 1e-3,
            publish_time_ns: 1_000_000 + k * 1_000_000,
            ..Default::default()
        },
        position: [k as f64, -(k as f64), f64::NAN],
        quaternion: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    }
}

#[test]
fn every_sample_comes_back_bit_for_bit_with_its_metadata() {
    let dir = tmp("bits");
    let mut r = Recorder::start(&dir, flight(), 0).unwrap();
    for k in 0..2000u64 {
        r.record(Channel::Truth, &truth(k));
        let mut c = ActuatorCommand::default();
        c.header.cycle = k;
        r.record(Channel::Command, &c);
        r.tick(k * 1_000_000).unwrap();
    }
    r.event("supervisor", "injected SIGKILL into logger");
    let files = r
        .finish(&BTreeMap::from([("why".into(), "test".into())]))
        .unwrap();
    assert_eq!(files, vec![dir.join("recording-000.mcap")]);

    let mut got = Vec::new();
    let seg = read::read(&files[0], |m| {
        if m.channel == Some(Channel::Truth) {
            let s = PlantSample::from_bytes(m.data);
            // log time and publish time are both flight time; the sample's own
            // CLOCK_MONOTONIC publication is in its bytes (compared whole below)
            assert_eq!(m.log_time, s.header.cycle * 1_000_000);
            assert_eq!(m.publish_time, m.log_time);
            assert_ne!(s.header.publish_time_ns, m.publish_time);
            got.push(s);
        }
    })
    .unwrap();
    assert!(seg.unfinished.is_none(), "{:?}", seg.unfinished);
    assert_eq!(seg.start["mode"], "realtime");
    assert_eq!(seg.start["config_toml"], flight().config_toml);
    assert_eq!(seg.start["injections"], "kill:logger@2.5");
    assert_eq!(seg.end.as_ref().unwrap()["why"], "test");
    assert_eq!(seg.messages["/plant/truth"], 2000);
    assert_eq!(seg.messages["/inner_loop/command"], 2000);
    // 50 Hz views of a 1 kHz flight
    assert_eq!(seg.messages["/vehicle/pose"], 100);
    assert_eq!(seg.messages["/tf"], 100);
    assert_eq!(seg.messages["/events"], 1);
    assert_eq!(got.len(), 2000);
    for (k, s) in got.iter().enumerate() {
        assert_eq!(s.as_bytes(), truth(k as u64).as_bytes(), "cycle {k}");
    }
    // the summary the writer wrote at close, read by the crate's indexed reader
    let bytes = std::fs::read(&files[0]).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert_eq!(summary.stats.unwrap().message_count, 2000 * 2 + 100 * 2 + 1);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_file_taken_mid_flight_reads_up_to_its_last_flush() {
    let dir = tmp("kill");
    let mut r = Recorder::start(&dir, flight(), 0).unwrap();
    let path = r.path().unwrap().to_path_buf();
    let mut flushed_before = 0;
    // 1 ms per cycle; the copy is taken at 1.1 s, the last flush was at 1.0 s
    for k in 0..=1100u64 {
        let now = k * 1_000_000;
        if now == 4 * FLUSH_NS {
            flushed_before = k;
        }
        r.tick(now).unwrap();
        r.record(Channel::Truth, &truth(k));
    }
    let killed = dir.join("killed.mcap");
    std::fs::copy(&path, &killed).unwrap();
    let mut cycles = Vec::new();
    let seg = read::read(&killed, |m| {
        if m.channel == Some(Channel::Truth) {
            cycles.push(PlantSample::from_bytes(m.data).header.cycle);
        }
    })
    .unwrap();
    assert!(seg.unfinished.is_some() && seg.end.is_none());
    // every cycle before the 1.0-s flush, none lost in between, at most 250 ms lost at the end
    assert_eq!(cycles, (0..flushed_before).collect::<Vec<_>>());
    assert!(1100 - flushed_before <= FLUSH_NS / 1_000_000 + 1);
    drop(r);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_second_recorder_in_the_same_folder_starts_the_next_segment() {
    let dir = tmp("segments");
    let a = Recorder::start(&dir, flight(), 0).unwrap();
    let b = Recorder::start(&dir, flight(), 0).unwrap();
    assert_eq!(b.path().unwrap(), dir.join("recording-001.mcap"));
    drop((a, b));
    assert_eq!(
        read::segments(&dir).unwrap(),
        vec![
            dir.join("recording-000.mcap"),
            dir.join("recording-001.mcap")
        ]
    );
    std::fs::remove_dir_all(&dir).ok();
}
