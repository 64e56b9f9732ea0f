//! Reading MCAP files: forward streaming, the summary, metadata by index, and
//! indexed (time-ordered, filtered, forward or reverse) message reading.
//!
//! Every reader works from a [`File`] in bounded reads; none holds the file
//! (or more than a few chunks of it) in memory.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{ErrorKind, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context as _, anyhow, bail};
use mcap::records::op;
use mcap::sans_io::{
    IndexedReadEvent, IndexedReader, IndexedReaderOptions, LinearReadEvent, LinearReader,
    LinearReaderOptions, SummaryReadEvent, SummaryReader, SummaryReaderOptions,
    indexed_reader::ReadOrder,
};
use mcap::{McapError, records};

use super::{ChannelInfo, RawMessage, Record, SchemaInfo};

/// Largest single read from the file.
pub(crate) const READ_BLOCK: usize = 1 << 20;
/// Largest record (or decompressed chunk) the readers accept. Our own chunks
/// are ~4 MiB; anything near this limit is malformed or hostile.
pub(crate) const RECORD_LENGTH_LIMIT: usize = 512 << 20;
/// Largest summary-section record accepted.
const SUMMARY_RECORD_LIMIT: usize = 256 << 20;
/// Largest metadata record read through the metadata index.
const METADATA_RECORD_LIMIT: u64 = 64 << 20;

pub(crate) fn open_file(path: &Path) -> anyhow::Result<(File, u64)> {
    let file =
        File::open(path).with_context(|| format!("{}: cannot open the file", path.display()))?;
    let meta = file
        .metadata()
        .with_context(|| format!("{}: cannot stat the file", path.display()))?;
    if !meta.is_file() {
        bail!("{}: not a regular file", path.display());
    }
    Ok((file, meta.len()))
}

/// `read` that retries on `Interrupted`.
fn read_some(file: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    loop {
        match file.read(buf) {
            Err(e) if e.kind() == ErrorKind::Interrupted => continue,
            other => return other,
        }
    }
}

/// Checks that an attachment record body is long enough for `parse_record`
/// (which slices `body[..len - 4]` after the header and would panic on a
/// short, malformed body).
fn attachment_body_ok(body: &[u8]) -> bool {
    let mut off = 16usize; // log_time, create_time
    for _ in 0..2 {
        // name, media_type: u32 length + bytes
        let Some(len_bytes) = body.get(off..off + 4) else {
            return false;
        };
        let mut len = [0u8; 4];
        len.copy_from_slice(len_bytes);
        off = off
            .saturating_add(4)
            .saturating_add(u32::from_le_bytes(len) as usize);
    }
    // data_len u64, then at least the crc u32
    off.saturating_add(8).saturating_add(4) <= body.len()
}

fn schema_info(id: u16, name: String, encoding: String, data: &[u8]) -> SchemaInfo {
    SchemaInfo {
        id,
        name,
        encoding,
        data: Arc::from(data),
    }
}

/// Where the forward reader is, for error messages.
#[derive(Default)]
struct Progress {
    messages: u64,
    /// The channel and log time of the last message.
    last: Option<(Arc<ChannelInfo>, u64)>,
}

impl Progress {
    fn describe(&self) -> String {
        match &self.last {
            None => "no message was read before it".to_string(),
            Some((channel, t)) => format!(
                "{} messages were read before it, the last on topic {} at t={t} ns",
                self.messages, channel.topic
            ),
        }
    }
}

/// Decoding state of the forward reader, kept apart from the `LinearReader`
/// so a record borrowed from the reader's buffer can be handled.
#[derive(Default)]
pub(crate) struct StreamState {
    schemas: HashMap<u16, Arc<SchemaInfo>>,
    channels: HashMap<u16, Arc<ChannelInfo>>,
    past_data_end: bool,
    progress: Progress,
}

/// The schema and channel tables of a [`StreamState`], to roll back a chunk.
pub(crate) struct StreamSnapshot {
    schemas: HashMap<u16, Arc<SchemaInfo>>,
    channels: HashMap<u16, Arc<ChannelInfo>>,
}

impl StreamState {
    pub(crate) fn snapshot(&self) -> StreamSnapshot {
        StreamSnapshot {
            schemas: self.schemas.clone(),
            channels: self.channels.clone(),
        }
    }

    pub(crate) fn restore(&mut self, s: StreamSnapshot) {
        self.schemas = s.schemas;
        self.channels = s.channels;
    }

    pub(crate) fn schemas(&self) -> impl Iterator<Item = &Arc<SchemaInfo>> {
        self.schemas.values()
    }

    pub(crate) fn channel(&self, id: u16) -> Option<Arc<ChannelInfo>> {
        self.channels.get(&id).cloned()
    }

    pub(crate) fn channels(&self) -> impl Iterator<Item = &Arc<ChannelInfo>> {
        self.channels.values()
    }

    /// The channel of a message at `log_time_ns`, which must be defined
    /// before it; counts the message for progress reports.
    pub(crate) fn message_channel(
        &mut self,
        channel_id: u16,
        log_time_ns: u64,
    ) -> anyhow::Result<&Arc<ChannelInfo>> {
        let channel = self.channels.get(&channel_id).ok_or_else(|| {
            anyhow!(
                "message at t={log_time_ns} ns refers to channel id {channel_id}, which is not defined before it"
            )
        })?;
        self.progress.messages += 1;
        match &mut self.progress.last {
            Some((last, t)) => {
                if !Arc::ptr_eq(last, channel) {
                    last.clone_from(channel);
                }
                *t = log_time_ns;
            }
            None => self.progress.last = Some((Arc::clone(channel), log_time_ns)),
        }
        Ok(channel)
    }

    pub(crate) fn handle(&mut self, opcode: u8, data: &[u8]) -> anyhow::Result<Option<Record>> {
        if self.past_data_end {
            // The summary section only repeats what the data section had.
            return Ok(None);
        }
        match opcode {
            op::SCHEMA => {
                let records::Record::Schema { header, data } = mcap::parse_record(opcode, data)?
                else {
                    bail!("schema record did not parse as a schema");
                };
                if header.id == 0 {
                    bail!("schema {:?} has the invalid id 0", header.name);
                }
                if let Some(known) = self.schemas.get(&header.id) {
                    if known.name == header.name
                        && known.encoding == header.encoding
                        && *known.data == *data
                    {
                        return Ok(None);
                    }
                    bail!(
                        "schema id {} is defined twice with different content ({:?} and {:?})",
                        header.id,
                        known.name,
                        header.name
                    );
                }
                let s = Arc::new(schema_info(header.id, header.name, header.encoding, &data));
                self.schemas.insert(s.id, s.clone());
                Ok(Some(Record::Schema(s)))
            }
            op::CHANNEL => {
                let records::Record::Channel(ch) = mcap::parse_record(opcode, data)? else {
                    bail!("channel record did not parse as a channel");
                };
                let schema = if ch.schema_id == 0 {
                    None
                } else {
                    Some(self.schemas.get(&ch.schema_id).cloned().ok_or_else(|| {
                        anyhow!(
                            "channel {} (topic {}) refers to schema id {}, which is not defined before it",
                            ch.id,
                            ch.topic,
                            ch.schema_id
                        )
                    })?)
                };
                let info = ChannelInfo {
                    id: ch.id,
                    topic: ch.topic,
                    message_encoding: ch.message_encoding,
                    metadata: ch.metadata,
                    schema,
                };
                if let Some(known) = self.channels.get(&info.id) {
                    if **known == info {
                        return Ok(None);
                    }
                    bail!(
                        "channel id {} is defined twice with different content (topics {} and {})",
                        info.id,
                        known.topic,
                        info.topic
                    );
                }
                let info = Arc::new(info);
                self.channels.insert(info.id, info.clone());
                Ok(Some(Record::Channel(info)))
            }
            op::MESSAGE => {
                let records::Record::Message { header, data } = mcap::parse_record(opcode, data)?
                else {
                    bail!("message record did not parse as a message");
                };
                let channel = Arc::clone(self.message_channel(header.channel_id, header.log_time)?);
                Ok(Some(Record::Message(RawMessage {
                    channel,
                    sequence: header.sequence,
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    data: data.into_owned(),
                })))
            }
            op::METADATA => {
                let records::Record::Metadata(m) = mcap::parse_record(opcode, data)? else {
                    bail!("metadata record did not parse as metadata");
                };
                Ok(Some(Record::Metadata {
                    name: m.name,
                    metadata: m.metadata,
                }))
            }
            op::ATTACHMENT => {
                if !attachment_body_ok(data) {
                    bail!(
                        "attachment record of {} bytes is too short for its header",
                        data.len()
                    );
                }
                let records::Record::Attachment { header, data, .. } =
                    mcap::parse_record(opcode, data)?
                else {
                    bail!("attachment record did not parse as an attachment");
                };
                Ok(Some(Record::Attachment {
                    log_time_ns: header.log_time,
                    create_time_ns: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data: data.into_owned(),
                }))
            }
            op::DATA_END => {
                self.past_data_end = true;
                Ok(None)
            }
            // Header, message indexes, chunk indexes, statistics, summary
            // offsets, index records, private records: nothing to yield.
            _ => Ok(None),
        }
    }
}

/// Forward streaming over every record in file order (a linear read, chunk by
/// chunk). Each chunk's CRC is checked before any of its records is yielded,
/// so a truncated or corrupted file yields the records of every complete,
/// intact chunk and then an error.
pub struct McapReader {
    path: PathBuf,
    file: File,
    file_len: u64,
    bytes_fed: u64,
    reader: LinearReader,
    state: StreamState,
    done: bool,
    failed: bool,
}

impl McapReader {
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let (file, file_len) = open_file(path)?;
        let options = LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_record_length_limit(RECORD_LENGTH_LIMIT);
        Ok(Self {
            path: path.to_path_buf(),
            file,
            file_len,
            bytes_fed: 0,
            reader: LinearReader::new_with_options(options),
            state: StreamState::default(),
            done: false,
            failed: false,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The channel with this id, if its record has been read already.
    pub fn channel(&self, id: u16) -> Option<&Arc<ChannelInfo>> {
        self.state.channels.get(&id)
    }

    /// Number of messages yielded so far.
    pub fn messages_read(&self) -> u64 {
        self.state.progress.messages
    }

    /// The next schema, channel, message, metadata or attachment record of the
    /// data section, `None` at the end of a complete file.
    pub fn next_record(&mut self) -> anyhow::Result<Option<Record>> {
        if self.failed {
            bail!(
                "{}: reading already stopped on an earlier error",
                self.path.display()
            );
        }
        if self.done {
            return Ok(None);
        }
        crate::interrupt::check()?;
        match self.next_record_inner() {
            Ok(r) => Ok(r),
            Err(e) => {
                self.failed = true;
                Err(e)
            }
        }
    }

    fn next_record_inner(&mut self) -> anyhow::Result<Option<Record>> {
        loop {
            let Some(event) = self.reader.next_event() else {
                self.done = true;
                return Ok(None);
            };
            match event {
                Ok(LinearReadEvent::ReadRequest(n)) => {
                    let n = n.clamp(1, READ_BLOCK);
                    let buf = self.reader.insert(n);
                    let read = read_some(&mut self.file, buf).with_context(|| {
                        format!(
                            "{}: read error at byte {}",
                            self.path.display(),
                            self.bytes_fed
                        )
                    })?;
                    self.reader.notify_read(read);
                    self.bytes_fed += read as u64;
                }
                Ok(LinearReadEvent::Record { opcode, data }) => {
                    match self.state.handle(opcode, data) {
                        Ok(Some(rec)) => return Ok(Some(rec)),
                        Ok(None) => {}
                        Err(e) => {
                            return Err(e.context(format!(
                                "{}: malformed record (opcode {opcode:#04x}) before byte {} of {}; {}",
                                self.path.display(),
                                self.bytes_fed,
                                self.file_len,
                                self.state.progress.describe()
                            )));
                        }
                    }
                }
                Err(McapError::UnexpectedEof) if self.file_len < 8 => {
                    bail!(
                        "{}: not an MCAP file ({} bytes, shorter than the MCAP magic)",
                        self.path.display(),
                        self.file_len
                    );
                }
                Err(McapError::UnexpectedEof) => {
                    bail!(
                        "{}: the file is truncated: it ends ({} bytes) in the middle of a record{}; {}",
                        self.path.display(),
                        self.file_len,
                        if self.state.past_data_end {
                            " of the summary section, after all data"
                        } else {
                            ", the data after the last complete chunk is lost"
                        },
                        self.state.progress.describe()
                    );
                }
                Err(e) => {
                    let what = match e {
                        McapError::BadMagic if self.bytes_fed <= 8 => {
                            "not an MCAP file (bad magic at the start)".to_string()
                        }
                        McapError::BadMagic => {
                            "bad magic after the footer (truncated or damaged end of file)"
                                .to_string()
                        }
                        McapError::BadChunkCrc { .. } => format!("corrupted chunk: {e}"),
                        _ => format!("malformed MCAP: {e}"),
                    };
                    bail!(
                        "{}: {what}, before byte {} of {}; {}",
                        self.path.display(),
                        self.bytes_fed,
                        self.file_len,
                        self.state.progress.describe()
                    );
                }
            }
        }
    }

    /// The next message, skipping all other records.
    pub fn next_message(&mut self) -> anyhow::Result<Option<RawMessage>> {
        loop {
            match self.next_record()? {
                None => return Ok(None),
                Some(Record::Message(m)) => return Ok(Some(m)),
                Some(_) => {}
            }
        }
    }
}

/// Iterates over messages (not other records); stops after the first error.
impl Iterator for McapReader {
    type Item = anyhow::Result<RawMessage>;
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        self.next_message().transpose()
    }
}

/// A metadata index entry of the summary.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MetadataIndexInfo {
    pub name: String,
    pub offset: u64,
    pub length: u64,
}

/// An attachment index entry of the summary.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AttachmentIndexInfo {
    pub name: String,
    pub media_type: String,
    pub log_time_ns: u64,
    pub create_time_ns: u64,
    pub data_size: u64,
    pub offset: u64,
    pub length: u64,
}

/// The summary section of a file.
#[derive(Clone, Debug)]
pub struct Summary {
    pub schemas: BTreeMap<u16, Arc<SchemaInfo>>,
    pub channels: BTreeMap<u16, Arc<ChannelInfo>>,
    /// Whether the file has a Statistics record; without one the counts below
    /// are empty/zero and the times come from the chunk indexes.
    pub has_statistics: bool,
    pub message_count: u64,
    pub message_count_by_channel: BTreeMap<u16, u64>,
    /// Summed over channels sharing a topic.
    pub message_count_by_topic: BTreeMap<String, u64>,
    pub message_start_time_ns: u64,
    pub message_end_time_ns: u64,
    pub chunk_count: usize,
    pub metadata_indexes: Vec<MetadataIndexInfo>,
    pub attachment_indexes: Vec<AttachmentIndexInfo>,
    pub file_len: u64,
    pub(crate) inner: mcap::Summary,
}

/// Where one chunk is and what time it covers (from the chunk index).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChunkInfo {
    pub offset: u64,
    pub length: u64,
    pub start_ns: u64,
    pub end_ns: u64,
}

impl Summary {
    /// The chunks of the index, in file order.
    pub fn chunks(&self) -> Vec<ChunkInfo> {
        let mut v: Vec<ChunkInfo> = self
            .inner
            .chunk_indexes
            .iter()
            .map(|c| ChunkInfo {
                offset: c.chunk_start_offset,
                length: c.chunk_length,
                start_ns: c.message_start_time,
                end_ns: c.message_end_time,
            })
            .collect();
        v.sort_by_key(|c| c.offset);
        v
    }

    /// Channels with this topic (usually one).
    pub fn channels_on(&self, topic: &str) -> impl Iterator<Item = &Arc<ChannelInfo>> {
        self.channels.values().filter(move |c| c.topic == topic)
    }
}

/// Reads the raw mcap summary, seeking to the footer; bounded.
fn load_summary(path: &Path, file: &mut File, file_len: u64) -> anyhow::Result<mcap::Summary> {
    let ctx = || format!("{}: cannot read the summary", path.display());
    let mut magic = [0u8; 8];
    file.seek(SeekFrom::Start(0)).with_context(ctx)?;
    let got = read_some(file, &mut magic).with_context(ctx)?;
    if got < 8 || magic != *mcap::MAGIC {
        bail!(
            "{}: not an MCAP file (no MCAP magic at the start; {file_len} bytes)",
            path.display()
        );
    }
    let mut reader = SummaryReader::new_with_options(
        SummaryReaderOptions::default()
            .with_file_size(file_len)
            .with_record_length_limit(SUMMARY_RECORD_LIMIT),
    );
    let truncated_hint = "the file may be truncated (an interrupted write) or damaged; \
                          a forward read (McapReader) still returns every complete chunk";
    while let Some(event) = reader.next_event() {
        match event {
            Ok(SummaryReadEvent::ReadRequest(n)) => {
                let buf = reader.insert(n.clamp(1, READ_BLOCK));
                let read = read_some(file, buf).with_context(ctx)?;
                reader.notify_read(read);
            }
            Ok(SummaryReadEvent::SeekRequest(to)) => {
                let pos = file.seek(to).with_context(ctx)?;
                reader.notify_seeked(pos);
            }
            Err(McapError::BadMagic | McapError::BadFooter | McapError::UnexpectedEof) => {
                bail!(
                    "{}: no valid footer at the end of the file ({file_len} bytes): {truncated_hint}",
                    path.display()
                );
            }
            Err(e) => {
                bail!(
                    "{}: malformed summary section: {e}; {truncated_hint}",
                    path.display()
                );
            }
        }
    }
    reader.finish().ok_or_else(|| {
        anyhow!(
            "{}: the file has no summary section (written without one, or {truncated_hint})",
            path.display()
        )
    })
}

pub(crate) fn convert_summary(inner: mcap::Summary, file_len: u64) -> Summary {
    let schemas: BTreeMap<u16, Arc<SchemaInfo>> = inner
        .schemas
        .iter()
        .map(|(&id, s)| {
            (
                id,
                Arc::new(schema_info(id, s.name.clone(), s.encoding.clone(), &s.data)),
            )
        })
        .collect();
    let channels: BTreeMap<u16, Arc<ChannelInfo>> = inner
        .channels
        .iter()
        .map(|(&id, c)| {
            let schema = c.schema.as_ref().and_then(|s| schemas.get(&s.id).cloned());
            (
                id,
                Arc::new(ChannelInfo {
                    id,
                    topic: c.topic.clone(),
                    message_encoding: c.message_encoding.clone(),
                    metadata: c.metadata.clone(),
                    schema,
                }),
            )
        })
        .collect();
    let mut message_count_by_topic = BTreeMap::new();
    let (has_statistics, message_count, by_channel, start, end) = match &inner.stats {
        Some(st) => {
            for (id, n) in &st.channel_message_counts {
                let topic = channels
                    .get(id)
                    .map(|c| c.topic.clone())
                    .unwrap_or_else(|| format!("<unknown channel {id}>"));
                *message_count_by_topic.entry(topic).or_insert(0) += n;
            }
            (
                true,
                st.message_count,
                st.channel_message_counts.clone(),
                st.message_start_time,
                st.message_end_time,
            )
        }
        None => {
            let start = inner
                .chunk_indexes
                .iter()
                .map(|c| c.message_start_time)
                .min()
                .unwrap_or(0);
            let end = inner
                .chunk_indexes
                .iter()
                .map(|c| c.message_end_time)
                .max()
                .unwrap_or(0);
            (false, 0, BTreeMap::new(), start, end)
        }
    };
    let chunk_count = if inner.chunk_indexes.is_empty() {
        inner.stats.as_ref().map_or(0, |s| s.chunk_count as usize)
    } else {
        inner.chunk_indexes.len()
    };
    Summary {
        metadata_indexes: inner
            .metadata_indexes
            .iter()
            .map(|m| MetadataIndexInfo {
                name: m.name.clone(),
                offset: m.offset,
                length: m.length,
            })
            .collect(),
        attachment_indexes: inner
            .attachment_indexes
            .iter()
            .map(|a| AttachmentIndexInfo {
                name: a.name.clone(),
                media_type: a.media_type.clone(),
                log_time_ns: a.log_time,
                create_time_ns: a.create_time,
                data_size: a.data_size,
                offset: a.offset,
                length: a.length,
            })
            .collect(),
        schemas,
        channels,
        has_statistics,
        message_count,
        message_count_by_channel: by_channel,
        message_count_by_topic,
        message_start_time_ns: start,
        message_end_time_ns: end,
        chunk_count,
        file_len,
        inner,
    }
}

/// Reads the summary section (seeking to the footer; bounded). Errors if the
/// file has none, suggesting it may be truncated.
pub fn read_summary(path: &Path) -> anyhow::Result<Summary> {
    let (mut file, file_len) = open_file(path)?;
    let inner = load_summary(path, &mut file, file_len)?;
    Ok(convert_summary(inner, file_len))
}

/// The first metadata record named `name`, found through the metadata index
/// (reads only the summary and that record).
pub fn read_metadata(path: &Path, name: &str) -> anyhow::Result<Option<BTreeMap<String, String>>> {
    let (mut file, file_len) = open_file(path)?;
    let summary = load_summary(path, &mut file, file_len)?;
    let Some(index) = summary.metadata_indexes.iter().find(|m| m.name == name) else {
        return Ok(None);
    };
    let ctx = || {
        format!(
            "{}: metadata {name:?} (index: offset {}, length {})",
            path.display(),
            index.offset,
            index.length
        )
    };
    if index.length < 9
        || index.length > METADATA_RECORD_LIMIT
        || index
            .offset
            .checked_add(index.length)
            .is_none_or(|e| e > file_len)
    {
        return Err(anyhow!("the metadata index points outside the file").context(ctx()));
    }
    let mut buf = vec![0u8; index.length as usize];
    file.seek(SeekFrom::Start(index.offset)).with_context(ctx)?;
    file.read_exact(&mut buf).with_context(ctx)?;
    let mut len = [0u8; 8];
    len.copy_from_slice(&buf[1..9]);
    if buf[0] != op::METADATA || u64::from_le_bytes(len) != index.length - 9 {
        return Err(
            anyhow!("the metadata index does not point at a metadata record").context(ctx()),
        );
    }
    match mcap::parse_record(op::METADATA, &buf[9..]).with_context(ctx)? {
        records::Record::Metadata(m) if m.name == name => Ok(Some(m.metadata)),
        _ => Err(anyhow!("the indexed record is not metadata {name:?}").context(ctx())),
    }
}

/// Order of indexed reading.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Order {
    /// Increasing log time.
    Forward,
    /// Decreasing log time: exactly the forward sequence reversed.
    Reverse,
}

/// Indexed reading: topic filter, optional `[start, end)` range in ns,
/// forward or reverse log-time order. Uses the chunk indexes of the summary
/// and seeks to the chunks it needs; holds only the chunks that overlap in
/// time with the one being read (one, for a file written in time order).
pub struct IndexedMessages {
    path: PathBuf,
    file: File,
    file_len: u64,
    reader: Option<IndexedReader>,
    channels: HashMap<u16, Arc<ChannelInfo>>,
    buf: Vec<u8>,
    failed: bool,
}

impl IndexedMessages {
    /// `topics` empty means every topic. Topics that are not in the file
    /// select nothing.
    pub fn open(
        path: &Path,
        topics: &[&str],
        range_ns: Option<(u64, u64)>,
        order: Order,
    ) -> anyhow::Result<Self> {
        let (mut file, file_len) = open_file(path)?;
        let inner = load_summary(path, &mut file, file_len)?;
        let summary = convert_summary(inner, file_len);
        Self::from_summary(path, file, &summary, topics, range_ns, order)
    }

    /// Like [`Self::open`] with a summary already read (saves re-reading it).
    pub fn open_with_summary(
        path: &Path,
        summary: &Summary,
        topics: &[&str],
        range_ns: Option<(u64, u64)>,
        order: Order,
    ) -> anyhow::Result<Self> {
        let (file, _) = open_file(path)?;
        Self::from_summary(path, file, summary, topics, range_ns, order)
    }

    fn from_summary(
        path: &Path,
        file: File,
        summary: &Summary,
        topics: &[&str],
        range_ns: Option<(u64, u64)>,
        order: Order,
    ) -> anyhow::Result<Self> {
        if summary.inner.chunk_indexes.is_empty() && summary.message_count > 0 {
            bail!(
                "{}: the summary has no chunk indexes, so the file cannot be read by time; \
                 read it forward instead",
                path.display()
            );
        }
        let mut options = IndexedReaderOptions::new()
            .with_order(match order {
                Order::Forward => ReadOrder::LogTime,
                Order::Reverse => ReadOrder::ReverseLogTime,
            })
            .with_record_length_limit(RECORD_LENGTH_LIMIT);
        if let Some((start, end)) = range_ns {
            if start > end {
                bail!(
                    "{}: time range start {start} ns is after its end {end} ns",
                    path.display()
                );
            }
            options = options.starting_at(start).ending_before(end);
        }
        let mut select_nothing = matches!(range_ns, Some((s, e)) if s == e);
        if !topics.is_empty() {
            // The mcap reader treats "no matching channel" as "no filter".
            select_nothing |= !summary
                .channels
                .values()
                .any(|c| topics.contains(&c.topic.as_str()));
            options = options.include_topics(topics.iter().copied());
        }
        let reader = if select_nothing {
            None
        } else {
            Some(
                IndexedReader::new_with_options(&summary.inner, options).map_err(|e| {
                    anyhow!(
                        "{}: cannot set up indexed reading: {e} (damaged chunk indexes?)",
                        path.display()
                    )
                })?,
            )
        };
        Ok(Self {
            path: path.to_path_buf(),
            file,
            file_len: summary.file_len,
            reader,
            channels: summary
                .channels
                .iter()
                .map(|(&id, c)| (id, c.clone()))
                .collect(),
            buf: Vec::new(),
            failed: false,
        })
    }

    pub fn next_message(&mut self) -> anyhow::Result<Option<RawMessage>> {
        let mut slot = None;
        self.next_message_into(&mut slot)?;
        Ok(slot)
    }

    /// Like [`IndexedMessages::next_message`], into `slot` (its buffer
    /// reused when it holds a message): the message, `None` at the end.
    pub fn next_message_into<'a>(
        &mut self,
        slot: &'a mut Option<RawMessage>,
    ) -> anyhow::Result<Option<&'a RawMessage>> {
        if self.failed {
            bail!(
                "{}: reading already stopped on an earlier error",
                self.path.display()
            );
        }
        crate::interrupt::check()?;
        match self.next_inner(slot) {
            Ok(true) => Ok(slot.as_ref()),
            Ok(false) => Ok(None),
            Err(e) => {
                self.failed = true;
                Err(e)
            }
        }
    }

    fn next_inner(&mut self, slot: &mut Option<RawMessage>) -> anyhow::Result<bool> {
        let Self {
            path,
            file,
            file_len,
            reader,
            channels,
            buf,
            ..
        } = self;
        let Some(reader) = reader else {
            return Ok(false);
        };
        loop {
            let Some(event) = reader.next_event() else {
                return Ok(false);
            };
            match event {
                Ok(IndexedReadEvent::ReadChunkRequest { offset, length }) => {
                    let ctx = || {
                        format!(
                            "{}: chunk data at byte {offset} ({length} bytes)",
                            path.display()
                        )
                    };
                    if offset
                        .checked_add(length as u64)
                        .is_none_or(|end| end > *file_len)
                    {
                        return Err(anyhow!(
                            "the chunk index points past the end of the file ({file_len} bytes)"
                        )
                        .context(ctx()));
                    }
                    buf.clear();
                    file.seek(SeekFrom::Start(offset)).with_context(ctx)?;
                    // read_to_end fills the spare capacity without zeroing it.
                    let got = (&mut *file)
                        .take(length as u64)
                        .read_to_end(buf)
                        .with_context(ctx)?;
                    if got != length {
                        return Err(anyhow!("the file ends {} bytes into it", got).context(ctx()));
                    }
                    reader
                        .insert_chunk_record_data(offset, buf)
                        .map_err(|e| anyhow!("corrupted chunk: {e}").context(ctx()))?;
                }
                Ok(IndexedReadEvent::Message { header, data }) => {
                    let channel = || {
                        channels.get(&header.channel_id).cloned().ok_or_else(|| {
                            anyhow!(
                                "{}: message at t={} ns refers to channel id {}, which the summary does not list",
                                path.display(),
                                header.log_time,
                                header.channel_id
                            )
                        })
                    };
                    match slot {
                        Some(m) => {
                            if m.channel.id != header.channel_id {
                                m.channel = channel()?;
                            }
                            m.sequence = header.sequence;
                            m.log_time_ns = header.log_time;
                            m.publish_time_ns = header.publish_time;
                            m.data.clear();
                            m.data.extend_from_slice(data);
                        }
                        None => {
                            *slot = Some(RawMessage {
                                channel: channel()?,
                                sequence: header.sequence,
                                log_time_ns: header.log_time,
                                publish_time_ns: header.publish_time,
                                data: data.to_vec(),
                            })
                        }
                    }
                    return Ok(true);
                }
                Err(e) => bail!("{}: indexed reading failed: {e}", path.display()),
            }
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Stops after the first error.
impl Iterator for IndexedMessages {
    type Item = anyhow::Result<RawMessage>;
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        self.next_message().transpose()
    }
}
