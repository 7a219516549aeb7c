//! Reading recordings back: a segment linearly, from its first byte, through as much as was
//! written. A segment whose logger was killed has no summary or footer and may end inside a
//! chunk: reading stops at the last complete record and says so ([`Segment::unfinished`]).

use crate::{META_END, META_START, SEGMENT_PREFIX};
use mcap::records::Record;
use protocol::Channel;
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

/// Every record of the MCAP file `path`, in file order (the records inside chunks too), read
/// in pieces: memory stays flat however long the file. Stops at the end, or at the first
/// record that does not read — a file cut by a crash — and returns why in that case. `on`
/// may stop the reading with an error of its own.
pub fn each_record(
    path: &Path,
    mut on: impl FnMut(Record<'_>) -> Result<(), String>,
) -> Result<Option<String>, String> {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    use std::io::Read;
    let mut file =
        std::fs::File::open(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    // a cut file has no end magic; whether it ended cleanly is for the footer to say
    let mut reader =
        LinearReader::new_with_options(LinearReaderOptions::default().with_skip_end_magic(true));
    let mut first = true;
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = file
                    .read(reader.insert(need.max(1 << 16)))
                    .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
                reader.notify_read(n);
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                let record = mcap::parse_record(opcode, data);
                first = false;
                match record {
                    Ok(r) => on(r)?,
                    Err(e) => return Ok(Some(e.to_string())),
                }
            }
            Err(e) if first => {
                return Err(format!("{}: not an MCAP file: {e}", path.display()));
            }
            Err(e) => return Ok(Some(e.to_string())),
        }
    }
    Ok(None)
}

/// Reads segment `path`, handing every message to `on` in file order.
pub fn read(path: &Path, mut on: impl FnMut(Message<'_>)) -> Result<Segment, String> {
    read_each(path, |_, m| on(m))
}

/// [`read`], handing `on` each message with the segment's `cascade` metadata (written before
/// its first message), so a reader can interpret the messages as they come. Memory stays
/// flat: the file is read in pieces ([`each_record`]).
pub fn read_each(
    path: &Path,
    mut on: impl FnMut(&BTreeMap<String, String>, Message<'_>),
) -> Result<Segment, String> {
    let mut seg = Segment {
        path: path.to_path_buf(),
        ..Default::default()
    };
    let wire: HashMap<String, Channel> = protocol::topology::GRAPH
        .iter()
        .map(|e| (crate::topic(e.channel), e.channel))
        .collect();
    let mut topics: HashMap<u16, (String, Option<Channel>)> = HashMap::new();
    let mut footer = false;
    let cut = each_record(path, |r| {
        match r {
            Record::Channel(c) => {
                let ch = wire.get(&c.topic).copied();
                topics.insert(c.id, (c.topic, ch));
            }
            Record::Message { header, data } => {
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
            Record::Metadata(m) if m.name == META_START => seg.start = m.metadata,
            Record::Metadata(m) if m.name == META_END => seg.end = Some(m.metadata),
            Record::Footer(_) => footer = true,
            _ => {}
        }
        Ok(())
    })?;
    if let Some(e) = cut {
        seg.unfinished = Some(format!(
            "the file ends inside a record ({e}): it was not closed (the logger was killed, or the disk filled); read up to the last complete chunk"
        ));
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

/// What [`recover`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct Recovered {
    /// Messages copied.
    pub messages: u64,
    /// Channels declared in the new file.
    pub channels: usize,
    /// Why the input ended before its footer, if it did (it was cut).
    pub cut: Option<String>,
}

/// Writes the records of `input` — a recording cut by a crash, or any MCAP file — that read,
/// into `output` as a closed, indexed MCAP file (summary, chunk and message indexes, footer),
/// as `mcap recover` does. Schemas, channels, every message with its times and sequence, and
/// the metadata are kept; the start metadata goes first and every schema and channel into the
/// first chunk with the first messages, so that no chunk is without messages (the strict
/// readers of Foxglove Studio 1.x refuse such chunks). Reads the input twice, in pieces: memory
/// stays flat.
pub fn recover(input: &Path, output: &Path) -> Result<Recovered, String> {
    use mcap::records::{Metadata, Record};
    let err = |e: mcap::McapError| format!("{}: {e}", output.display());
    // first pass: the schemas, the channels, and the metadata before the first message
    let mut schemas: BTreeMap<u16, SchemaRecord> = BTreeMap::new();
    let mut channels: BTreeMap<u16, ChannelRecord> = BTreeMap::new();
    let mut leading: Vec<Metadata> = Vec::new();
    let mut messages_seen = false;
    each_record(input, |r| {
        match r {
            Record::Schema { header, data } => {
                schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
            }
            Record::Channel(c) => {
                channels.insert(c.id, (c.schema_id, c.topic, c.message_encoding, c.metadata));
            }
            Record::Message { .. } => messages_seen = true,
            Record::Metadata(m) if !messages_seen => leading.push(m),
            _ => {}
        }
        Ok(())
    })?;
    let file = std::fs::File::create(output)
        .map_err(|e| format!("cannot create {}: {e}", output.display()))?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Lz4))
        .profile("")
        .library(format!("cascade {} (recovered)", env!("CARGO_PKG_VERSION")))
        .chunk_size(Some(4 << 20))
        .create(std::io::BufWriter::with_capacity(1 << 16, file))
        .map_err(err)?;
    for m in &leading {
        w.write_metadata(m).map_err(err)?;
    }
    // schemas and channels in the first chunk, with the first messages
    let mut ids: Option<HashMap<u16, u16>> = None;
    let mut copied = 0u64;
    let cut = each_record(input, |r| {
        match r {
            Record::Message { mut header, data } => {
                if ids.is_none() {
                    ids = Some(declare(&mut w, &schemas, &channels).map_err(err)?);
                }
                let Some(&id) = ids.as_ref().and_then(|i| i.get(&header.channel_id)) else {
                    return Err(format!(
                        "{}: a message on channel {} that no channel record declares",
                        input.display(),
                        header.channel_id
                    ));
                };
                header.channel_id = id;
                w.write_to_known_channel(&header, &data).map_err(err)?;
                copied += 1;
            }
            Record::Metadata(m) if ids.is_some() => w.write_metadata(&m).map_err(err)?,
            _ => {}
        }
        Ok(())
    })?;
    let declared = ids.is_some();
    let n_channels = channels.len();
    w.finish().map_err(err)?;
    let mut f = w.into_inner();
    std::io::Write::flush(&mut f).map_err(|e| format!("{}: {e}", output.display()))?;
    f.get_ref()
        .sync_all()
        .map_err(|e| format!("{}: {e}", output.display()))?;
    Ok(Recovered {
        messages: copied,
        channels: if declared { n_channels } else { 0 },
        cut,
    })
}

/// A schema: name, encoding, data.
type SchemaRecord = (String, String, Vec<u8>);
/// A channel: schema id, topic, message encoding, metadata.
type ChannelRecord = (u16, String, String, BTreeMap<String, String>);

/// Declares `schemas` and `channels` in `w`: the new id of each input channel id.
fn declare<W: std::io::Write + std::io::Seek>(
    w: &mut mcap::Writer<W>,
    schemas: &BTreeMap<u16, SchemaRecord>,
    channels: &BTreeMap<u16, ChannelRecord>,
) -> mcap::McapResult<HashMap<u16, u16>> {
    let mut schema_ids: HashMap<u16, u16> = HashMap::new();
    for (id, (name, encoding, data)) in schemas {
        schema_ids.insert(*id, w.add_schema(name, encoding, data)?);
    }
    let mut ids = HashMap::new();
    for (id, (schema, topic, encoding, meta)) in channels {
        // a channel without a schema (schema id 0) keeps none
        let s = schema_ids.get(schema).copied().unwrap_or(0);
        ids.insert(*id, w.add_channel(s, topic, encoding, meta)?);
    }
    Ok(ids)
}
