//! Reading damaged MCAP files: a forward walk over the top-level records
//! that survives what [`super::McapReader`] stops at.
//!
//! * A file cut short (power lost while logging: no summary, no footer, the
//!   last chunk half written) yields every complete chunk; the point where
//!   the data ends is reported.
//! * A chunk whose CRC does not match (or that does not decompress) is
//!   skipped whole, with its time range reported; reading goes on with the
//!   next record, found through the chunk's record length.
//!
//! [`scan`] runs the walk to the end and builds, in memory, the index the
//! summary would have held: one entry per intact chunk (offsets and time
//! range, so bounded by the number of chunks), the channels and schemas,
//! message counts, and the metadata records. Indexed reading
//! ([`super::IndexedMessages::open_with_summary`]) then works on a truncated
//! file as on an intact one, and never touches a corrupt chunk.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context as _, anyhow, bail};
use mcap::records::{self, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::reader::{RECORD_LENGTH_LIMIT, StreamState, open_file, read_summary};
use super::sink::{ChunkEntry, RawChunk};
use super::{ChannelInfo, Record, Summary};

/// One damaged place in a file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Damage {
    /// A chunk that was skipped: CRC mismatch, or its data does not
    /// decompress or parse. Times from the chunk header.
    CorruptChunk {
        offset: u64,
        length: u64,
        start_ns: u64,
        end_ns: u64,
        reason: String,
    },
    /// The data section ends early at byte `offset` (no Data End record):
    /// everything from there on is lost. `last_ns` is the log time of the
    /// last message recovered.
    Truncated {
        offset: u64,
        file_len: u64,
        last_ns: Option<u64>,
        reason: String,
    },
    /// All data is there but the summary or footer is missing or damaged
    /// (nothing is lost; the file just cannot be read by index as it is).
    NoSummary { reason: String },
}

impl Damage {
    /// The log time the damage is reported at.
    pub fn time_ns(&self) -> u64 {
        match self {
            Damage::CorruptChunk { start_ns, .. } => *start_ns,
            Damage::Truncated { last_ns, .. } => last_ns.unwrap_or(0),
            Damage::NoSummary { .. } => 0,
        }
    }

    /// Whether data was lost.
    pub fn loses_data(&self) -> bool {
        !matches!(self, Damage::NoSummary { .. })
    }

    /// A sentence for the user, naming the file, bytes and times.
    pub fn describe(&self, path: &Path) -> String {
        let p = path.display();
        match self {
            Damage::CorruptChunk {
                offset,
                length,
                start_ns,
                end_ns,
                reason,
            } => format!(
                "{p}: corrupt chunk at byte {offset} ({length} bytes) skipped: {reason}; \
                 the messages from t={start_ns} ns to t={end_ns} ns in it are lost"
            ),
            Damage::Truncated {
                offset,
                file_len,
                last_ns,
                reason,
            } => match last_ns {
                Some(t) => format!(
                    "{p}: the file is truncated at byte {offset} of {file_len} ({reason}): \
                     data ends at t={t} ns; everything after it is lost"
                ),
                None => format!(
                    "{p}: the file is truncated at byte {offset} of {file_len} ({reason}): \
                     no complete chunk survives"
                ),
            },
            Damage::NoSummary { reason } => {
                format!("{p}: {reason}; all data is complete (read by a linear scan)")
            }
        }
    }
}

/// Forward reading that skips corrupt chunks and stops cleanly where a
/// truncated file ends. Yields the same records, in the same order, as
/// [`super::McapReader`] does on an intact file.
pub struct RecoveringReader {
    path: PathBuf,
    file: BufReader<File>,
    file_len: u64,
    /// Offset of the next top-level record.
    pos: u64,
    state: StreamState,
    /// Items of the chunk being yielded (at most one chunk's worth).
    pending: VecDeque<Item>,
    /// Compressed chunks are yielded whole ([`Item::Chunk`]).
    raw_chunks: bool,
    body: Vec<u8>,
    damage: Vec<Damage>,
    chunk_indexes: Vec<records::ChunkIndex>,
    metadata_indexes: Vec<records::MetadataIndex>,
    channel_counts: BTreeMap<u16, u64>,
    message_count: u64,
    time_range: Option<(u64, u64)>,
    attachments: u32,
    /// Per channel: the latest log time seen, in file order.
    last_time: HashMap<u16, u64>,
    disorder: Vec<Disorder>,
    disorder_count: u64,
    largest_back: BTreeMap<String, Disorder>,
    data_end: bool,
    done: bool,
}

/// What [`RecoveringReader::walk_chunk`] found in a chunk.
#[derive(Default)]
struct ChunkWalk {
    /// Why the chunk is unusable, if it is.
    failure: Option<String>,
    /// Its decoded records (with `raw`, only schemas and channels).
    records: Vec<Record>,
    /// With `raw`: its messages.
    entries: Vec<ChunkEntry>,
    /// The channels with messages in it: what the summary's message index
    /// offsets are keyed by (indexed reading filters chunks by topic on
    /// these keys; it does not use the offsets).
    channels: BTreeMap<u16, u64>,
    /// Records other than schemas, channels and messages (not expected in
    /// a chunk).
    other_records: bool,
}

/// What [`RecoveringReader::next_item`] yields.
#[derive(Clone, Debug)]
pub enum Item {
    Record(Record),
    /// An intact compressed chunk, to copy as it is: the schemas and
    /// channels first defined in it, then the chunk (its messages are
    /// checked and counted like yielded records, not decoded).
    Chunk {
        defs: Vec<Record>,
        chunk: RawChunk,
    },
}

/// A message whose log time is before one that precedes it in the file (on
/// the same channel). Indexed reading yields it in time order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Disorder {
    pub topic: String,
    pub log_time_ns: u64,
    /// The latest log time before it in the file.
    pub after_ns: u64,
}

/// At most this many out-of-order messages are listed.
const DISORDER_LISTED: usize = 20;

impl RecoveringReader {
    /// Opens `path`; errors if it is not readable, not a regular file, empty
    /// or does not start with the MCAP magic.
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let (mut file, file_len) = open_file(path)?;
        let mut magic = [0u8; 8];
        let mut got = 0;
        while got < 8 {
            let n = file
                .read(&mut magic[got..])
                .with_context(|| format!("{}: cannot read the file", path.display()))?;
            if n == 0 {
                break;
            }
            got += n;
        }
        if file_len == 0 {
            bail!(
                "{}: the file is empty (0 bytes), not an MCAP file",
                path.display()
            );
        }
        if got < 8 || magic != *mcap::MAGIC {
            bail!(
                "{}: not an MCAP file (no MCAP magic at the start; {file_len} bytes)",
                path.display()
            );
        }
        Ok(Self {
            path: path.to_path_buf(),
            file: BufReader::with_capacity(1 << 16, file),
            file_len,
            pos: 8,
            state: StreamState::default(),
            pending: VecDeque::new(),
            raw_chunks: false,
            body: Vec::new(),
            damage: Vec::new(),
            chunk_indexes: Vec::new(),
            metadata_indexes: Vec::new(),
            channel_counts: BTreeMap::new(),
            message_count: 0,
            time_range: None,
            attachments: 0,
            last_time: HashMap::new(),
            disorder: Vec::new(),
            disorder_count: 0,
            largest_back: BTreeMap::new(),
            data_end: false,
            done: false,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The damage found so far.
    pub fn damage(&self) -> &[Damage] {
        &self.damage
    }

    /// Yields compressed chunks whole from [`RecoveringReader::next_item`]
    /// (checked, not decoded into messages), for a copy that keeps them as
    /// they are. [`RecoveringReader::next_record`] then errors on one.
    pub fn with_raw_chunks(mut self) -> Self {
        self.raw_chunks = true;
        self
    }

    /// The next record of the data section, `None` at its end (or where a
    /// truncated file ends). Errors only on I/O failure or an interrupt.
    pub fn next_record(&mut self) -> anyhow::Result<Option<Record>> {
        match self.next_item()? {
            None => Ok(None),
            Some(Item::Record(r)) => Ok(Some(r)),
            Some(Item::Chunk { .. }) => bail!(
                "{}: a whole chunk was read where records were asked for",
                self.path.display()
            ),
        }
    }

    /// The next record or (with [`RecoveringReader::with_raw_chunks`])
    /// intact compressed chunk, `None` at the end of the data.
    pub fn next_item(&mut self) -> anyhow::Result<Option<Item>> {
        loop {
            crate::interrupt::check()?;
            if let Some(item) = self.pending.pop_front() {
                match &item {
                    Item::Record(Record::Message(m)) => {
                        let ch = Arc::clone(&m.channel);
                        self.count_message(&ch, m.log_time_ns);
                    }
                    Item::Record(Record::Attachment { .. }) => self.attachments += 1,
                    Item::Record(_) => {}
                    Item::Chunk { chunk, .. } => {
                        for e in &chunk.entries {
                            // The walk checked every message's channel.
                            if let Some(ch) = self.state.channel(e.channel_id) {
                                self.count_message(&ch, e.log_time_ns);
                            }
                        }
                    }
                }
                return Ok(Some(item));
            }
            if self.done {
                return Ok(None);
            }
            self.advance()?;
        }
    }

    fn count_message(&mut self, channel: &ChannelInfo, t: u64) {
        self.message_count += 1;
        *self.channel_counts.entry(channel.id).or_insert(0) += 1;
        let last = self.last_time.entry(channel.id).or_insert(t);
        if t < *last {
            self.disorder_count += 1;
            let d = Disorder {
                topic: channel.topic.clone(),
                log_time_ns: t,
                after_ns: *last,
            };
            let back = *last - t;
            match self.largest_back.get(&channel.topic) {
                Some(b) if b.after_ns - b.log_time_ns >= back => {}
                _ => {
                    self.largest_back.insert(channel.topic.clone(), d.clone());
                }
            }
            if self.disorder.len() < DISORDER_LISTED {
                self.disorder.push(d);
            }
        } else {
            *last = t;
        }
        self.time_range = Some(match self.time_range {
            None => (t, t),
            Some((a, b)) => (a.min(t), b.max(t)),
        });
    }

    fn truncated(&mut self, reason: String) {
        self.damage.push(Damage::Truncated {
            offset: self.pos,
            file_len: self.file_len,
            last_ns: self.time_range.map(|r| r.1),
            reason,
        });
        self.done = true;
    }

    fn no_summary(&mut self, reason: String) {
        self.damage.push(Damage::NoSummary { reason });
        self.done = true;
    }

    /// Reads one top-level record and queues what it yields.
    fn advance(&mut self) -> anyhow::Result<()> {
        let ctx = |pos: u64| format!("{}: read error at byte {pos}", self.path.display());
        let remaining = self.file_len - self.pos;
        if remaining == 0 {
            if self.data_end {
                self.no_summary("the file ends after the data section, without a footer".into());
            } else {
                self.truncated(
                    "it ends after a complete record, without a summary or footer".into(),
                );
            }
            return Ok(());
        }
        if remaining < 9 {
            let what = "it ends inside a record header";
            if self.data_end {
                self.no_summary(format!("the summary section is cut short ({what})"));
            } else {
                self.truncated(what.into());
            }
            return Ok(());
        }
        let mut head = [0u8; 9];
        self.file
            .read_exact(&mut head)
            .with_context(|| ctx(self.pos))?;
        let opcode = head[0];
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(&head[1..]);
        let len = u64::from_le_bytes(len8);
        if len > remaining - 9 {
            let what = format!(
                "a record (opcode {opcode:#04x}) declares {len} bytes, only {} remain",
                remaining - 9
            );
            if self.data_end {
                self.no_summary(format!("the summary section is cut short ({what})"));
            } else {
                self.truncated(what);
            }
            return Ok(());
        }
        let record_start = self.pos;
        if self.data_end && opcode != op::FOOTER {
            // Summary section: everything in it repeats the data section.
            self.file
                .seek_relative(len as i64)
                .with_context(|| ctx(self.pos))?;
            self.pos += 9 + len;
            return Ok(());
        }
        if len as usize > RECORD_LENGTH_LIMIT {
            self.truncated(format!(
                "a record (opcode {opcode:#04x}) declares {len} bytes, over the {} MiB limit: \
                 the rest of the file is not readable",
                RECORD_LENGTH_LIMIT >> 20
            ));
            return Ok(());
        }
        self.body.clear();
        self.body.resize(len as usize, 0);
        self.file
            .read_exact(&mut self.body)
            .with_context(|| ctx(self.pos))?;
        self.pos += 9 + len;
        match opcode {
            op::CHUNK => self.chunk(record_start, len),
            op::DATA_END => {
                self.data_end = true;
                Ok(())
            }
            op::FOOTER => {
                let mut magic = [0u8; 8];
                let tail = self.file_len - self.pos;
                if tail != 8 || self.file.read_exact(&mut magic).is_err() || magic != *mcap::MAGIC {
                    self.no_summary("the end magic after the footer is missing or wrong".into());
                } else if !self.data_end {
                    self.truncated("a footer without a Data End record before it".into());
                } else {
                    self.done = true;
                }
                self.done = true;
                Ok(())
            }
            _ => {
                if opcode == op::METADATA {
                    let body = std::mem::take(&mut self.body);
                    let r = self.state.handle(opcode, &body);
                    self.body = body;
                    match r {
                        Ok(Some(rec @ Record::Metadata { .. })) => {
                            if let Record::Metadata { name, .. } = &rec {
                                self.metadata_indexes.push(records::MetadataIndex {
                                    offset: record_start,
                                    length: 9 + len,
                                    name: name.clone(),
                                });
                            }
                            self.pending.push_back(Item::Record(rec));
                        }
                        Ok(_) => {}
                        Err(e) => self.skip_record(record_start, len, opcode, &e),
                    }
                    return Ok(());
                }
                let body = std::mem::take(&mut self.body);
                let r = self.state.handle(opcode, &body);
                self.body = body;
                match r {
                    Ok(Some(rec)) => self.pending.push_back(Item::Record(rec)),
                    Ok(None) => {}
                    Err(e) => self.skip_record(record_start, len, opcode, &e),
                }
                Ok(())
            }
        }
    }

    /// A malformed top-level record outside chunks: reported as damage of
    /// no known time range, and skipped.
    fn skip_record(&mut self, offset: u64, len: u64, opcode: u8, e: &anyhow::Error) {
        let t = self.time_range.map_or(0, |r| r.1);
        self.damage.push(Damage::CorruptChunk {
            offset,
            length: 9 + len,
            start_ns: t,
            end_ns: t,
            reason: format!("malformed record (opcode {opcode:#04x}): {e:#}"),
        });
    }

    /// Decompresses and checks one chunk; queues its records or reports it.
    fn chunk(&mut self, offset: u64, len: u64) -> anyhow::Result<()> {
        let header = match mcap::parse_record(op::CHUNK, &self.body) {
            Ok(records::Record::Chunk { header, .. }) => header,
            Ok(_) => unreachable!("a chunk opcode parses as a chunk"),
            Err(e) => {
                let t = self.time_range.map_or(0, |r| r.1);
                self.damage.push(Damage::CorruptChunk {
                    offset,
                    length: 9 + len,
                    start_ns: t,
                    end_ns: t,
                    reason: format!("its header does not parse: {e}"),
                });
                return Ok(());
            }
        };
        if header.uncompressed_size > RECORD_LENGTH_LIMIT as u64 {
            self.damage.push(Damage::CorruptChunk {
                offset,
                length: 9 + len,
                start_ns: header.message_start_time,
                end_ns: header.message_end_time,
                reason: format!(
                    "it declares {} bytes uncompressed, over the {} MiB limit",
                    header.uncompressed_size,
                    RECORD_LENGTH_LIMIT >> 20
                ),
            });
            return Ok(());
        }
        // Schemas and channels of a chunk that turns out corrupt must not stay.
        let mut saved = self.state.snapshot();
        let mut raw = self.raw_chunks && !header.compression.is_empty();
        let mut walk = self.walk_chunk(len, header.uncompressed_size, raw);
        if raw && walk.failure.is_none() && walk.other_records {
            raw = false;
            // Records that do not belong in a chunk (metadata, attachments)
            // would be copied but not indexed: decode this one instead.
            self.state.restore(saved);
            saved = self.state.snapshot();
            walk = self.walk_chunk(len, header.uncompressed_size, false);
        }
        let ChunkWalk {
            failure,
            records,
            entries,
            channels,
            ..
        } = walk;
        match failure {
            Some(reason) => {
                self.state.restore(saved);
                self.damage.push(Damage::CorruptChunk {
                    offset,
                    length: 9 + len,
                    start_ns: header.message_start_time,
                    end_ns: header.message_end_time,
                    reason,
                });
            }
            None => {
                let data_offset = 9 + 8 + 8 + 8 + 4 + 4 + header.compression.len() as u64 + 8;
                self.chunk_indexes.push(records::ChunkIndex {
                    message_start_time: header.message_start_time,
                    message_end_time: header.message_end_time,
                    chunk_start_offset: offset,
                    chunk_length: 9 + len,
                    message_index_offsets: channels,
                    message_index_length: 0,
                    compression: header.compression.clone(),
                    compressed_size: (9 + len).saturating_sub(data_offset),
                    uncompressed_size: header.uncompressed_size,
                });
                if raw {
                    self.pending.push_back(Item::Chunk {
                        defs: records,
                        chunk: RawChunk {
                            body: std::mem::take(&mut self.body),
                            compression: header.compression,
                            compressed_size: header.compressed_size,
                            uncompressed_size: header.uncompressed_size,
                            entries,
                        },
                    });
                } else {
                    self.pending.extend(records.into_iter().map(Item::Record));
                }
            }
        }
        Ok(())
    }

    /// Decompresses, checks and parses the chunk record in `self.body`
    /// (`len` bytes). With `raw`, messages are checked and indexed, not
    /// decoded.
    fn walk_chunk(&mut self, len: u64, uncompressed_size: u64, raw: bool) -> ChunkWalk {
        let mut reader = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_skip_start_magic(true)
                .with_skip_end_magic(true)
                .with_prevalidate_chunk_crcs(true)
                .with_record_length_limit(RECORD_LENGTH_LIMIT),
        );
        // The whole record: opcode, length, body.
        let mut fed = 0usize;
        let total = 9 + self.body.len();
        let mut walk = ChunkWalk::default();
        let mut inner_len = 0u64;
        walk.failure = loop {
            let Some(event) = reader.next_event() else {
                if inner_len != uncompressed_size {
                    break Some(format!(
                        "it holds {inner_len} bytes of records, its header says {uncompressed_size}"
                    ));
                }
                break None;
            };
            match event {
                Ok(LinearReadEvent::ReadRequest(n)) => {
                    let n = n.min(total - fed);
                    let buf = reader.insert(n);
                    // The record's bytes [fed, fed + n): its 9-byte opcode and
                    // length, then the body.
                    let mut head = [0u8; 9];
                    head[0] = op::CHUNK;
                    head[1..].copy_from_slice(&len.to_le_bytes());
                    let from_head = 9usize.saturating_sub(fed).min(n);
                    if from_head > 0 {
                        buf[..from_head].copy_from_slice(&head[fed..fed + from_head]);
                    }
                    if n > from_head {
                        let at = fed + from_head - 9;
                        buf[from_head..].copy_from_slice(&self.body[at..at + n - from_head]);
                    }
                    reader.notify_read(n);
                    fed += n;
                }
                Ok(LinearReadEvent::Record { opcode, data }) => {
                    let offset = inner_len;
                    inner_len += 9 + data.len() as u64;
                    if raw && opcode == op::MESSAGE {
                        // Message: channel id u16, sequence u32, log time u64,
                        // publish time u64, data (MCAP spec).
                        if data.len() < 22 {
                            break Some(
                                "a record in it is malformed: a message shorter than its header"
                                    .into(),
                            );
                        }
                        let channel_id = u16::from_le_bytes([data[0], data[1]]);
                        let mut t = [0u8; 8];
                        t.copy_from_slice(&data[6..14]);
                        let log_time_ns = u64::from_le_bytes(t);
                        if let Err(e) = self.state.message_channel(channel_id, log_time_ns) {
                            break Some(format!("a record in it is malformed: {e:#}"));
                        }
                        if walk
                            .entries
                            .last()
                            .is_none_or(|e| e.channel_id != channel_id)
                        {
                            walk.channels.insert(channel_id, 0);
                        }
                        walk.entries.push(ChunkEntry {
                            channel_id,
                            log_time_ns,
                            offset,
                        });
                        continue;
                    }
                    match self.state.handle(opcode, data) {
                        Ok(Some(r)) => {
                            if let Record::Message(m) = &r {
                                walk.channels.insert(m.channel.id, 0);
                            }
                            if !matches!(r, Record::Schema(_) | Record::Channel(_)) {
                                walk.other_records = true;
                            }
                            walk.records.push(r)
                        }
                        Ok(None) => {}
                        Err(e) => break Some(format!("a record in it is malformed: {e:#}")),
                    }
                }
                Err(mcap::McapError::BadChunkCrc { saved, calculated }) => {
                    break Some(format!(
                        "CRC mismatch (stored {saved:#010x}, computed {calculated:#010x})"
                    ));
                }
                Err(e) => break Some(format!("{e}")),
            }
        };
        walk
    }

    /// The index of what was read (call after `next_record` returned `None`).
    fn into_scan(self) -> Scan {
        let schemas: HashMap<u16, Arc<mcap::Schema<'static>>> = self
            .state
            .schemas()
            .map(|s| {
                (
                    s.id,
                    Arc::new(mcap::Schema {
                        id: s.id,
                        name: s.name.clone(),
                        encoding: s.encoding.clone(),
                        data: std::borrow::Cow::Owned(s.data.to_vec()),
                    }),
                )
            })
            .collect();
        let channels = self
            .state
            .channels()
            .map(|c| {
                (
                    c.id,
                    Arc::new(mcap::Channel {
                        id: c.id,
                        topic: c.topic.clone(),
                        schema: c.schema.as_ref().and_then(|s| schemas.get(&s.id).cloned()),
                        message_encoding: c.message_encoding.clone(),
                        metadata: c.metadata.clone(),
                    }),
                )
            })
            .collect::<HashMap<_, _>>();
        let (start, end) = self.time_range.unwrap_or((0, 0));
        let inner = mcap::Summary {
            stats: Some(records::Statistics {
                message_count: self.message_count,
                schema_count: schemas.len() as u16,
                channel_count: channels.len() as u32,
                attachment_count: self.attachments,
                metadata_count: self.metadata_indexes.len() as u32,
                chunk_count: self.chunk_indexes.len() as u32,
                message_start_time: start,
                message_end_time: end,
                channel_message_counts: self.channel_counts,
            }),
            channels,
            schemas,
            chunk_indexes: self.chunk_indexes,
            attachment_indexes: vec![],
            metadata_indexes: self.metadata_indexes,
        };
        Scan {
            summary: super::reader::convert_summary(inner, self.file_len),
            damage: self.damage,
            disorder: self.disorder,
            disorder_count: self.disorder_count,
            largest_back: self.largest_back,
        }
    }
}

/// The result of [`scan`]: an index good for indexed reading, and the damage.
#[derive(Clone, Debug)]
pub struct Scan {
    /// The file's own summary when the file is intact, else one built from
    /// the intact chunks.
    pub summary: Summary,
    pub damage: Vec<Damage>,
    /// Messages out of time order in the file (the first few).
    pub disorder: Vec<Disorder>,
    /// How many messages are out of order in all.
    pub disorder_count: u64,
    /// Per topic, the message that steps furthest back in time.
    pub largest_back: BTreeMap<String, Disorder>,
}

impl Scan {
    /// Whether any data was lost (truncation or a corrupt chunk).
    pub fn lost_data(&self) -> bool {
        self.damage.iter().any(Damage::loses_data)
    }
}

/// Walks the whole file once (decompressing and checking every chunk) and
/// returns an index of its intact chunks and what is damaged. Errors only
/// when the file is unreadable, empty or not MCAP.
pub fn scan(path: &Path) -> anyhow::Result<Scan> {
    let mut r = RecoveringReader::open(path)?.with_raw_chunks();
    while r.next_item()?.is_some() {}
    r.finish_scan()
}

impl RecoveringReader {
    /// The [`Scan`] of a walk that has read every record: the file's own
    /// summary when the file is intact and that summary matches the chunks
    /// found, else the index built from the intact chunks.
    pub fn finish_scan(mut self) -> anyhow::Result<Scan> {
        if self.damage.is_empty() {
            // Intact: the file's own summary has the message indexes, so topic
            // filters skip chunks. It is used only when its chunk index is the
            // one the scan found (a damaged summary can still parse).
            let key = |c: &records::ChunkIndex| {
                (
                    c.chunk_start_offset,
                    c.chunk_length,
                    c.message_start_time,
                    c.message_end_time,
                    c.compression.clone(),
                    c.compressed_size,
                    c.uncompressed_size,
                    c.message_index_offsets
                        .keys()
                        .copied()
                        .collect::<Vec<u16>>(),
                )
            };
            let mut found: Vec<_> = self.chunk_indexes.iter().map(key).collect();
            found.sort();
            match read_summary(&self.path) {
                Ok(summary) => {
                    let mut theirs: Vec<_> = summary.inner.chunk_indexes.iter().map(key).collect();
                    theirs.sort();
                    if theirs == found {
                        return Ok(Scan {
                            summary,
                            damage: vec![],
                            disorder: self.disorder,
                            disorder_count: self.disorder_count,
                            largest_back: self.largest_back,
                        });
                    }
                    self.damage.push(Damage::NoSummary {
                        reason: "the summary section does not match the data (damaged)".into(),
                    });
                }
                Err(e) => self.damage.push(Damage::NoSummary {
                    reason: format!("the summary section is not usable ({e:#})"),
                }),
            }
        }
        Ok(self.into_scan())
    }
}

/// What [`recover`] wrote.
#[derive(Clone, Debug)]
pub struct RecoverReport {
    pub stats: super::CopyStats,
    pub damage: Vec<Damage>,
}

/// Rewrites `input` whole into `output` (temp file + rename): every complete,
/// intact chunk, every metadata record and attachment, with a fresh summary.
pub fn recover(input: &Path, output: &Path, force: bool) -> anyhow::Result<RecoverReport> {
    super::ensure_distinct(input, output)?;
    if output.exists() && !force {
        bail!("{} exists; pass --force to replace it", output.display());
    }
    let mut reader = RecoveringReader::open(input)?.with_raw_chunks();
    let mut writer = super::McapWriter::create(output)?;
    let mut stats = super::CopyStats::default();
    let src = input.display().to_string();
    while let Some(item) = reader.next_item()? {
        stats.copy_item(&mut writer, item, &src)?;
    }
    writer.finish()?;
    Ok(RecoverReport {
        stats,
        damage: reader.damage,
    })
}

/// Like [`super::copy_all`], but over a damaged input: corrupt chunks are
/// skipped and a truncated file is copied up to its end. Returns the walk's
/// [`Scan`] too (the same as [`scan`]'s: the copy reads every record anyway).
/// Stops with an error once `cancel` is set (the caller gave up on the output).
pub fn copy_recovering(
    input: &Path,
    out: &mut super::McapWriter,
    cancel: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<(super::CopyStats, Scan)> {
    let mut reader = RecoveringReader::open(input)?.with_raw_chunks();
    let mut stats = super::CopyStats::default();
    let src = input.display().to_string();
    while let Some(item) = reader.next_item()? {
        if cancel.load(std::sync::atomic::Ordering::Relaxed) {
            anyhow::bail!("{src}: copy cancelled");
        }
        stats.copy_item(out, item, &src)?;
    }
    Ok((stats, reader.finish_scan()?))
}

/// The first metadata record named `name`, from a scan's index.
pub fn metadata_of(
    path: &Path,
    summary: &Summary,
    name: &str,
) -> anyhow::Result<Option<BTreeMap<String, String>>> {
    let Some(index) = summary.metadata_indexes.iter().find(|m| m.name == name) else {
        return Ok(None);
    };
    let (mut file, file_len) = open_file(path)?;
    if index.length < 9
        || index.length > 64 << 20
        || index
            .offset
            .checked_add(index.length)
            .is_none_or(|e| e > file_len)
    {
        return Err(anyhow!(
            "{}: metadata {name:?}: the index points outside the file",
            path.display()
        ));
    }
    let mut buf = vec![0u8; index.length as usize];
    file.seek(SeekFrom::Start(index.offset))?;
    file.read_exact(&mut buf)
        .with_context(|| format!("{}: metadata {name:?}", path.display()))?;
    match mcap::parse_record(op::METADATA, &buf[9..]) {
        Ok(records::Record::Metadata(m)) if m.name == name => Ok(Some(m.metadata)),
        _ => Err(anyhow!(
            "{}: the record at byte {} is not metadata {name:?}",
            path.display(),
            index.offset
        )),
    }
}
