//! Reading recordings back: a segment linearly, from its first byte, through as much as was
//! written. A segment whose logger was killed has no summary or footer and may end inside a
//! chunk: reading stops at the last complete record and says so ([`Segment::unfinished`]).

use crate::{META_END, META_START, SEGMENT_PREFIX};
use mcap::read::{ChunkFlattener, Options};
use mcap::records::Record;
use protocol::services::Channel;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// One message as read.
#[derive(Clone, Copy, Debug)]
pub struct Message<'a> {
    /// Its channel's topic.
    pub topic: &'a str,
    /// The wire channel it records, if it is one (not a view or an event).
    pub channel: Option<Channel>,
    /// MCAP log time: flight time, ns.
    pub log_time: u64,
    /// MCAP publish time: flight time too, ns (the same as `log_time`).
    pub publish_time: u64,
    /// The bytes.
    pub data: &'a [u8],
}

/// What reading a segment found.
#[derive(Clone, Debug, Default)]
pub struct Segment {
    /// The file.
    pub path: PathBuf,
    /// Its `cascade` metadata (config, mode, protocol version …).
    pub start: BTreeMap<String, String>,
    /// Its `cascade.end` metadata: present when the logger closed it.
    pub end: Option<BTreeMap<String, String>>,
    /// Messages read, per topic.
    pub messages: BTreeMap<String, u64>,
    /// Why the file ended before a footer (a killed logger), if it did.
    pub unfinished: Option<String>,
}

/// The segment files of a recording: `path` itself if it is a file, else the
/// `recording-NNN.mcap` files in the folder `path`, in order.
pub fn segments(path: &Path) -> std::io::Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    let mut found: Vec<(u32, PathBuf)> = std::fs::read_dir(path)?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let n = name
                .strip_prefix(SEGMENT_PREFIX)?
                .strip_suffix(".mcap")?
                .parse()
                .ok()?;
            Some((n, e.path()))
        })
        .collect();
    found.sort();
    Ok(found.into_iter().map(|(_, p)| p).collect())
}

/// Reads segment `path`, handing every message to `on` in file order.
pub fn read(path: &Path, mut on: impl FnMut(Message<'_>)) -> Result<Segment, String> {
    read_each(path, |_, m| on(m))
}

/// [`read`], handing `on` each message with the segment's `cascade` metadata (written before
/// its first message), so a reader can interpret the messages as they come.
pub fn read_each(
    path: &Path,
    mut on: impl FnMut(&BTreeMap<String, String>, Message<'_>),
) -> Result<Segment, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let mut seg = Segment {
        path: path.to_path_buf(),
        ..Default::default()
    };
    let wire: HashMap<String, Channel> = protocol::topology::GRAPH
        .iter()
        .map(|e| (crate::topic(e.channel), e.channel))
        .collect();
    let mut topics: HashMap<u16, (String, Option<Channel>)> = HashMap::new();
    let records = ChunkFlattener::new_with_options(&bytes, Options::IgnoreEndMagic.into())
        .map_err(|e| format!("{}: not an MCAP file: {e}", path.display()))?;
    let mut footer = false;
    for r in records {
        match r {
            Ok(Record::Channel(c)) => {
                let ch = wire.get(&c.topic).copied();
                topics.insert(c.id, (c.topic, ch));
            }
            Ok(Record::Message { header, data }) => {
                let Some((topic, channel)) = topics.get(&header.channel_id) else {
                    return Err(format!(
                        "{}: a message on channel {} before its channel record",
                        path.display(),
                        header.channel_id
                    ));
                };
                *seg.messages.entry(topic.clone()).or_default() += 1;
                on(
                    &seg.start,
                    Message {
                        topic,
                        channel: *channel,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data: &data,
                    },
                );
            }
            Ok(Record::Metadata(m)) if m.name == META_START => seg.start = m.metadata,
            Ok(Record::Metadata(m)) if m.name == META_END => seg.end = Some(m.metadata),
            Ok(Record::Footer(_)) => footer = true,
            Ok(_) => {}
            Err(e) => {
                seg.unfinished = Some(format!(
                    "the file ends inside a record ({e}): it was not closed (the logger was killed, or the disk filled); read up to the last complete chunk"
                ));
                break;
            }
        }
    }
    if !footer && seg.unfinished.is_none() {
        seg.unfinished = Some("the file has no footer: it was not closed".into());
    }
    if seg.start.is_empty() {
        return Err(format!(
            "{}: no `{META_START}` metadata: not a cascade recording",
            path.display()
        ));
    }
    Ok(seg)
}
