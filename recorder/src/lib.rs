//! The flight recorder: every sample of every channel streamed to an MCAP file as it arrives.
//!
//! A pure library around [`mcap::Writer`]: the logger stage feeds it samples and its clock; it
//! owns no thread and reads no clock of its own, so a test drives it exactly.
//!
//! - **What is in a file.** One MCAP channel per wire channel (`/plant/truth`, … as
//!   `protocol::topology::GRAPH` names them, see [`topic`]; `/heartbeat`), its messages the very bytes that
//!   travelled, declared as ROS 1 messages ([`ros1`]: the bytes are their ROS 1 serialisation),
//!   so Foxglove and PlotJuggler plot every field by name and a replay or an export gets them
//!   back bit for bit. For the 3D panel, Foxglove's well-known `foxglove.PoseInFrame` (the
//!   vehicle, its desired pose) and `foxglove.FrameTransform` (`world` → `base_link`) in JSON,
//!   at [`VIEW_HZ`]. Events on `/events` (JSON). The flight's resolved config, mode and protocol
//!   version as metadata `cascade` at the start of every file; the logger's own account as
//!   metadata `cascade.end` when a file is closed.
//! - **What a kill loses.** The writer's chunk is closed and written out (LZ4) at least every
//!   [`FLUSH_NS`]; a chunk is the unit a reader recovers, so a `kill -9` loses at most the
//!   last 250 ms (plus the logger's poll period) and the truncated file still reads linearly
//!   ([`read`], or any MCAP reader that ignores a missing footer). The data reaches the page
//!   cache, not the disk: a power loss can lose more (no fsync per chunk; one at close).
//! - **Memory.** Bounded: the open chunk (≤ 250 ms of data) and the index of the open file's
//!   chunks; a new file ("segment") is started every [`SEGMENT_NS`] of flying, and after a
//!   restart of the logger, so nothing grows with the flight's length.
//! - **A full disk** (or any write error) stops the recording, not the flight: the error is
//!   returned once, naming the file and what was kept, and every later call does nothing.

pub mod read;
pub mod ros1;

use mcap::records::{MessageHeader, Metadata};
use protocol::Channel;
use protocol::topology::GRAPH;
use protocol::{AttitudeSetpoint, Plain, PlantSample, Sample};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// A chunk is written out at least this often (ns of the recorder's clock).
pub const FLUSH_NS: u64 = 250_000_000;
/// A new segment file is started after this long (ns of the recorder's clock): 10 minutes.
pub const SEGMENT_NS: u64 = 600_000_000_000;
/// Rate of the Foxglove pose and transform messages, Hz (the raw channels have every cycle).
pub const VIEW_HZ: f64 = 50.0;
/// Segment files are `recording-000.mcap`, `recording-001.mcap`, … in the flight's folder.
pub const SEGMENT_PREFIX: &str = "recording-";
/// Topic of the events.
pub const EVENTS_TOPIC: &str = "/events";
/// Topic of the vehicle's true pose (`foxglove.PoseInFrame`).
pub const POSE_TOPIC: &str = "/vehicle/pose";
/// Topic of the desired pose: η_d with ξ_d (`foxglove.PoseInFrame`).
pub const DESIRED_POSE_TOPIC: &str = "/vehicle/desired_pose";
/// Topic of the `world` → `base_link` transform (`foxglove.FrameTransform`).
pub const TF_TOPIC: &str = "/tf";
/// Name of the metadata record at the start of every segment.
pub const META_START: &str = "cascade";
/// Name of the metadata record written when a segment is closed.
pub const META_END: &str = "cascade.end";

/// The MCAP topic of a wire channel: `/` + its path in the graph, `-` written `_`
/// (`/outer_loop/setpoint`): a name every viewer's message-path syntax takes unquoted.
pub fn topic(ch: Channel) -> String {
    format!("/{}", protocol::topology::edge(ch).path.replace('-', "_"))
}

/// The path of segment `n` in `dir`.
pub fn segment_path(dir: &Path, n: u32) -> PathBuf {
    dir.join(format!("{SEGMENT_PREFIX}{n:03}.mcap"))
}

/// What every segment says about its flight.
#[derive(Clone, Debug)]
pub struct Flight {
    /// The resolved config the stages fly (TOML).
    pub config_toml: String,
    /// `lockstep` or `realtime`.
    pub mode: &'static str,
    /// The flight's last cycle (`u64::MAX`: until stopped).
    pub last_cycle: u64,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// The faults the flight injects, in `--inject` form (`kill:logger@2.5`).
    pub injections: Vec<String>,
}

/// The recording stopped: which file, why, and what it kept.
#[derive(Debug)]
pub struct Stopped {
    /// The file being written.
    pub path: PathBuf,
    /// The error.
    pub error: String,
    /// Flight time of the last sample the file holds as a reader gets it (where it cannot be
    /// read, of the last chunk flushed before the error), s.
    pub kept_until_t: Option<f64>,
}

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "recording stopped: cannot write {}: {}; ",
            self.path.display(),
            self.error
        )?;
        match self.kept_until_t {
            Some(t) => write!(f, "it keeps every sample up to t = {t:.3} s"),
            None => write!(f, "it keeps no sample"),
        }
    }
}

/// What a topic carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// A wire channel's samples, as ROS 1 messages.
    Wire(Channel),
    /// The true pose, `foxglove.PoseInFrame`.
    Pose,
    /// The desired pose, `foxglove.PoseInFrame`.
    DesiredPose,
    /// `world` → `base_link`, `foxglove.FrameTransform`.
    Transform,
    /// The events, `cascade.Event`.
    Events,
}

/// One topic of a recording (and of the live view): what it carries and how it is encoded.
#[derive(Clone, Copy, Debug)]
pub struct Topic {
    /// What it carries.
    pub kind: Kind,
    /// MCAP message encoding.
    pub encoding: &'static str,
}

impl Topic {
    /// Its name.
    pub fn topic(&self) -> String {
        match self.kind {
            Kind::Wire(ch) => topic(ch),
            Kind::Pose => POSE_TOPIC.into(),
            Kind::DesiredPose => DESIRED_POSE_TOPIC.into(),
            Kind::Transform => TF_TOPIC.into(),
            Kind::Events => EVENTS_TOPIC.into(),
        }
    }

    /// Its schema: name, encoding, data.
    pub fn schema(&self) -> (String, &'static str, String) {
        match self.kind {
            Kind::Wire(ch) => {
                let sample = protocol::topology::edge(ch).sample;
                (
                    format!("{}/{sample}", ros1::PACKAGE),
                    "ros1msg",
                    ros1::definition(sample).expect("every wire type maps (tested)"),
                )
            }
            Kind::Pose | Kind::DesiredPose => (
                "foxglove.PoseInFrame".into(),
                "jsonschema",
                POSE_SCHEMA.clone(),
            ),
            Kind::Transform => (
                "foxglove.FrameTransform".into(),
                "jsonschema",
                TF_SCHEMA.clone(),
            ),
            Kind::Events => ("cascade.Event".into(), "jsonschema", EVENT_SCHEMA.into()),
        }
    }
}

const fn topics() -> [Topic; GRAPH.len() + 4] {
    let mut t = [Topic {
        kind: Kind::Events,
        encoding: "json",
    }; GRAPH.len() + 4];
    let mut i = 0;
    while i < GRAPH.len() {
        t[i] = Topic {
            kind: Kind::Wire(GRAPH[i].channel),
            encoding: "ros1",
        };
        i += 1;
    }
    t[GRAPH.len()].kind = Kind::Pose;
    t[GRAPH.len() + 1].kind = Kind::DesiredPose;
    t[GRAPH.len() + 2].kind = Kind::Transform;
    t
}

/// Every topic, in this order: the wire channels (index = `Channel as usize`), the true
/// pose, the desired pose, the transform, the events.
pub const TOPICS: [Topic; GRAPH.len() + 4] = topics();
const POSE: usize = GRAPH.len();
const DESIRED: usize = GRAPH.len() + 1;
const TRANSFORM: usize = GRAPH.len() + 2;
const EVENTS: usize = GRAPH.len() + 3;

/// Where each message also goes (the live view): topic index, log time, bytes.
pub type Tee = Box<dyn FnMut(usize, u64, &[u8])>;

/// The ids of a segment's MCAP channels, by topic index.
type Ids = [u16; TOPICS.len()];

/// An open segment.
struct Segment {
    w: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    ids: Ids,
    opened_ns: u64,
    messages: u64,
}

/// The recorder of one logger process.
pub struct Recorder {
    dir: PathBuf,
    flight: Flight,
    seg: Option<Segment>,
    /// Number of the open (or next) segment.
    n: u32,
    stopped: bool,
    sequence: u32,
    last_flush_ns: u64,
    /// Latest flight time recorded, ns (stamps heartbeats and events).
    t_ns: u64,
    /// Flight time of the last sample written out in a closed chunk, ns.
    flushed_t_ns: Option<u64>,
    pending_t_ns: Option<u64>,
    /// Cycles between two view messages.
    view_every: u64,
    json: Vec<u8>,
    /// A write error not yet handed to the caller.
    pending_error: Option<Stopped>,
    tee: Option<Tee>,
    /// Samples recorded over all segments.
    pub samples: u64,
    /// Segments written (closed or open).
    pub segments: Vec<PathBuf>,
}

fn mcap_err(e: mcap::McapError) -> String {
    match e {
        mcap::McapError::Io(io) => io.to_string(),
        e => e.to_string(),
    }
}

impl Recorder {
    /// Starts recording `flight` into `dir`, in the first segment number not yet used there
    /// (a restarted logger continues in a new file). `now_ns`: the caller's clock.
    pub fn start(dir: &Path, flight: Flight, now_ns: u64) -> Result<Self, Stopped> {
        let n = (0..)
            .find(|&n| !segment_path(dir, n).exists())
            .expect("a free segment number");
        let mut r = Recorder {
            dir: dir.to_path_buf(),
            view_every: ((flight.rate_hz / VIEW_HZ).round() as u64).max(1),
            flight,
            seg: None,
            n,
            stopped: false,
            sequence: 0,
            last_flush_ns: now_ns,
            t_ns: 0,
            flushed_t_ns: None,
            pending_t_ns: None,
            json: Vec::with_capacity(512),
            pending_error: None,
            tee: None,
            samples: 0,
            segments: Vec::new(),
        };
        r.open(now_ns)?;
        Ok(r)
    }

    /// Also hands every message to `tee` (the live view), whether or not the file is written.
    pub fn with_tee(mut self, tee: Tee) -> Self {
        self.tee = Some(tee);
        self
    }

    /// The file being written, if any.
    pub fn path(&self) -> Option<&Path> {
        self.seg.as_ref().map(|s| s.path.as_path())
    }

    /// True once a write error stopped the recording.
    pub fn stopped(&self) -> bool {
        self.stopped
    }

    fn fail(&mut self, path: PathBuf, error: String) -> Stopped {
        self.stopped = true;
        // dropped without a summary: the writer is in an unknown state (its Drop tries
        // to finish and ignores the error)
        self.seg = None;
        // what the file really holds, as a reader gets it: between two flushes the writer
        // sends out a chunk of its own once one is full, so more than the last flush may be
        // on disk (read once, at the failure; the reader stops at the first broken record)
        let mut last: Option<u64> = None;
        let _ = read::read(&path, |m| {
            last = Some(last.map_or(m.log_time, |l| l.max(m.log_time)))
        });
        Stopped {
            path,
            error,
            kept_until_t: last.or(self.flushed_t_ns).map(|t| t as f64 * 1e-9),
        }
    }

    fn open(&mut self, now_ns: u64) -> Result<(), Stopped> {
        let path = segment_path(&self.dir, self.n);
        match Self::create(&path, &self.flight, self.n) {
            Ok((w, ids)) => {
                self.segments.push(path.clone());
                self.seg = Some(Segment {
                    w,
                    path,
                    ids,
                    opened_ns: now_ns,
                    messages: 0,
                });
                Ok(())
            }
            Err(e) => Err(self.fail(path, e)),
        }
    }

    fn create(
        path: &Path,
        flight: &Flight,
        n: u32,
    ) -> Result<(mcap::Writer<BufWriter<File>>, Ids), String> {
        let file = File::create_new(path).map_err(|e| e.to_string())?;
        let opts = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .profile("")
            .library(format!("cascade {}", env!("CARGO_PKG_VERSION")))
            // large enough that only the 250-ms flush closes a chunk
            .chunk_size(Some(64 << 20));
        let mut w = opts
            .create(BufWriter::with_capacity(1 << 16, file))
            .map_err(mcap_err)?;
        // the metadata first: a metadata record ends the open chunk, and a chunk of schemas and
        // channels alone (no message, so no message index) is spec-valid but refused by the
        // readers of @mcap/core before 2.1.7 — Foxglove Studio 1.x, and every viewer on them.
        // The schemas and channels then open the first chunk, which the first messages join.
        let meta = Metadata {
            name: META_START.into(),
            metadata: BTreeMap::from([
                (
                    "protocol_version".into(),
                    protocol::PROTOCOL_VERSION.to_string(),
                ),
                ("mode".into(), flight.mode.into()),
                ("segment".into(), n.to_string()),
                ("last_cycle".into(), flight.last_cycle.to_string()),
                ("rate_hz".into(), flight.rate_hz.to_string()),
                ("injections".into(), flight.injections.join(" ")),
                ("config_toml".into(), flight.config_toml.clone()),
            ]),
        };
        w.write_metadata(&meta).map_err(mcap_err)?;
        let mut ids: Ids = [0; TOPICS.len()];
        let none = BTreeMap::new();
        for (i, t) in TOPICS.iter().enumerate() {
            let (name, encoding, data) = t.schema();
            let schema = w
                .add_schema(&name, encoding, data.as_bytes())
                .map_err(mcap_err)?;
            ids[i] = w
                .add_channel(schema, &t.topic(), t.encoding, &none)
                .map_err(mcap_err)?;
        }
        Ok((w, ids))
    }

    fn write(&mut self, topic: usize, t_ns: u64, data: &[u8]) {
        if let Some(tee) = self.tee.as_mut() {
            tee(topic, t_ns, data);
        }
        if self.stopped {
            return;
        }
        let Some(seg) = self.seg.as_mut() else {
            return;
        };
        self.sequence = self.sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id: seg.ids[topic],
            sequence: self.sequence,
            // one meaning for both, on every topic: flight time (CLOCK_MONOTONIC stamps are
            // inside the wire messages, in their headers)
            log_time: t_ns,
            publish_time: t_ns,
        };
        match seg.w.write_to_known_channel(&header, data) {
            Ok(()) => {
                seg.messages += 1;
                self.pending_t_ns = Some(self.pending_t_ns.map_or(t_ns, |p| p.max(t_ns)));
            }
            Err(e) => {
                let path = seg.path.clone();
                // reported at the next `tick` (the caller's loop checks one place)
                self.pending_error = Some(self.fail(path, mcap_err(e)));
            }
        }
    }

    /// Records sample `s` of wire channel `ch`, and the Foxglove views of truth and setpoint.
    /// A sample of a cycle is logged at its cycle's flight time; a heartbeat, which belongs to
    /// no cycle, at the newest flight time recorded (as events are).
    pub fn record<T: Plain + Sample>(&mut self, ch: Channel, s: &T) {
        let h = *s.header();
        let t_ns = if protocol::topology::edge(ch).flight_time {
            let t = flight_ns(h.t);
            self.t_ns = self.t_ns.max(t);
            t
        } else {
            self.t_ns
        };
        self.write(ch as usize, t_ns, s.as_bytes());
        self.samples += 1;
        if !h.cycle.is_multiple_of(self.view_every) {
            return;
        }
        let bytes = s.as_bytes();
        match ch {
            Channel::Truth => {
                let p = PlantSample::from_bytes(bytes);
                let [w, x, y, z] = p.quaternion;
                self.view(POSE, t_ns, |j| pose_json(j, t_ns, p.position, [x, y, z, w]));
                self.view(TRANSFORM, t_ns, |j| {
                    tf_json(j, t_ns, p.position, [x, y, z, w])
                });
            }
            Channel::Setpoint => {
                let sp = AttitudeSetpoint::from_bytes(bytes);
                let q = quaternion_zyx(sp.xi_d);
                self.view(DESIRED, t_ns, |j| pose_json(j, t_ns, sp.position_d, q));
            }
            _ => {}
        }
    }

    fn view(&mut self, topic: usize, t_ns: u64, fill: impl FnOnce(&mut Vec<u8>)) {
        let mut j = std::mem::take(&mut self.json);
        j.clear();
        fill(&mut j);
        self.write(topic, t_ns, &j);
        self.json = j;
    }

    /// Records an event said by `source` (a stage name, `logger`, `supervisor`).
    pub fn event(&mut self, source: &str, what: &str) {
        let t_ns = self.t_ns;
        let v = serde_json::json!({ "t_s": t_ns as f64 * 1e-9, "source": source, "event": what });
        self.view(EVENTS, t_ns, |j| {
            serde_json::to_writer(j, &v).expect("to a Vec")
        });
    }

    /// The write error that stopped the recording, once.
    pub fn take_stopped(&mut self) -> Option<Stopped> {
        self.pending_error.take()
    }

    /// Writes the open chunk out when [`FLUSH_NS`] have passed since the last time, and
    /// starts a new segment after [`SEGMENT_NS`]. Call it at least every few ms.
    pub fn tick(&mut self, now_ns: u64) -> Result<(), Stopped> {
        if let Some(e) = self.pending_error.take() {
            return Err(e);
        }
        if self.stopped || now_ns < self.last_flush_ns + FLUSH_NS {
            return Ok(());
        }
        self.flush()?;
        self.last_flush_ns = now_ns;
        if self
            .seg
            .as_ref()
            .is_some_and(|s| now_ns >= s.opened_ns + SEGMENT_NS)
        {
            self.close(&BTreeMap::new())?;
            self.n += 1;
            self.open(now_ns)?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<(), Stopped> {
        let Some(seg) = self.seg.as_mut() else {
            return Ok(());
        };
        match seg.w.flush() {
            Ok(()) => {
                self.flushed_t_ns = self.pending_t_ns.or(self.flushed_t_ns);
                Ok(())
            }
            Err(e) => {
                let path = seg.path.clone();
                Err(self.fail(path, mcap_err(e)))
            }
        }
    }

    /// Closes the open segment with `end` (the logger's account) as metadata `cascade.end`,
    /// its summary and footer, and syncs it to disk.
    fn close(&mut self, end: &BTreeMap<String, String>) -> Result<(), Stopped> {
        let Some(mut seg) = self.seg.take() else {
            return Ok(());
        };
        let mut end = end.clone();
        end.insert("messages".into(), seg.messages.to_string());
        let meta = Metadata {
            name: META_END.into(),
            metadata: end,
        };
        let r = seg
            .w
            .write_metadata(&meta)
            .and_then(|_| seg.w.finish().map(|_| ()))
            .map_err(mcap_err)
            .and_then(|_| {
                let mut f = seg.w.into_inner();
                f.flush().map_err(|e| e.to_string())?;
                f.get_ref().sync_all().map_err(|e| e.to_string())
            });
        match r {
            Ok(()) => {
                self.flushed_t_ns = self.pending_t_ns.or(self.flushed_t_ns);
                Ok(())
            }
            Err(e) => Err(self.fail(seg.path, e)),
        }
    }

    /// Ends the recording: the open segment is closed with `end` as its last metadata.
    pub fn finish(mut self, end: &BTreeMap<String, String>) -> Result<Vec<PathBuf>, Stopped> {
        if let Some(e) = self.pending_error.take() {
            return Err(e);
        }
        self.close(end)?;
        Ok(std::mem::take(&mut self.segments))
    }
}

/// Flight time `t` (s) as MCAP log time (ns from the flight's start).
fn flight_ns(t: f64) -> u64 {
    if t.is_finite() && t > 0.0 {
        (t * 1e9).round() as u64
    } else {
        0
    }
}

/// Body→world quaternion (x, y, z, w) of ZYX Euler angles ξ = (ψ, θ, φ).
pub fn quaternion_zyx([psi, theta, phi]: [f64; 3]) -> [f64; 4] {
    let (sy, cy) = (psi * 0.5).sin_cos();
    let (sp, cp) = (theta * 0.5).sin_cos();
    let (sr, cr) = (phi * 0.5).sin_cos();
    [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]
}

fn time_json(t_ns: u64) -> serde_json::Value {
    serde_json::json!({ "sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000 })
}

fn pose_json(j: &mut Vec<u8>, t_ns: u64, p: [f64; 3], [x, y, z, w]: [f64; 4]) {
    let v = serde_json::json!({
        "timestamp": time_json(t_ns),
        "frame_id": "world",
        "pose": {
            "position": { "x": p[0], "y": p[1], "z": p[2] },
            "orientation": { "x": x, "y": y, "z": z, "w": w },
        },
    });
    serde_json::to_writer(j, &v).expect("to a Vec");
}

fn tf_json(j: &mut Vec<u8>, t_ns: u64, p: [f64; 3], [x, y, z, w]: [f64; 4]) {
    let v = serde_json::json!({
        "timestamp": time_json(t_ns),
        "parent_frame_id": "world",
        "child_frame_id": "base_link",
        "translation": { "x": p[0], "y": p[1], "z": p[2] },
        "rotation": { "x": x, "y": y, "z": z, "w": w },
    });
    serde_json::to_writer(j, &v).expect("to a Vec");
}

const TIME_SCHEMA: &str = r#"{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}}"#;
const VEC3_SCHEMA: &str = r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}}"#;
const QUAT_SCHEMA: &str = r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}"#;

/// `foxglove.PoseInFrame` as JSON schema (the fields of Foxglove's well-known schema).
pub static POSE_SCHEMA: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    format!(
        r#"{{"title":"foxglove.PoseInFrame","type":"object","properties":{{"timestamp":{TIME_SCHEMA},"frame_id":{{"type":"string"}},"pose":{{"type":"object","properties":{{"position":{VEC3_SCHEMA},"orientation":{QUAT_SCHEMA}}}}}}}}}"#
    )
});

/// `foxglove.FrameTransform` as JSON schema.
pub static TF_SCHEMA: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    format!(
        r#"{{"title":"foxglove.FrameTransform","type":"object","properties":{{"timestamp":{TIME_SCHEMA},"parent_frame_id":{{"type":"string"}},"child_frame_id":{{"type":"string"}},"translation":{VEC3_SCHEMA},"rotation":{QUAT_SCHEMA}}}}}"#
    )
});

/// An event: when, who said it, what.
pub const EVENT_SCHEMA: &str = r#"{"title":"cascade.Event","type":"object","properties":{"t_s":{"type":"number"},"source":{"type":"string"},"event":{"type":"string"}}}"#;
