//! The MCAP record layer under [`super::McapWriter`]: records serialized as
//! the MCAP specification lays them out (<https://mcap.dev/spec>), chunks
//! compressed and indexed here, and an input's compressed chunk copied as it
//! is (`copy_chunk`) with fresh message indexes — which the `mcap` crate's
//! writer cannot do, and which spares `process` re-compressing its input.
//!
//! File layout (the same as the `mcap` crate writes): magic, Header, the data
//! section (top-level records; chunks, each followed by its Message Index
//! records), Data End with the CRC of every byte before it, then the summary
//! (Schemas, Channels, Statistics, Chunk Indexes, Attachment Indexes,
//! Metadata Indexes), Summary Offsets, Footer, magic.

use std::collections::BTreeMap;
use std::io::Write;

use anyhow::{Context as _, bail};

use super::SchemaInfo;
use super::writer::Compression;

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const ATTACHMENT: u8 = 0x09;
    pub const ATTACHMENT_INDEX: u8 = 0x0A;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const SUMMARY_OFFSET: u8 = 0x0E;
    pub const DATA_END: u8 = 0x0F;
}

/// Little-endian field encoders of the MCAP spec's primitive types.
trait Put {
    fn u8(&mut self, v: u8);
    fn u16(&mut self, v: u16);
    fn u32(&mut self, v: u32);
    fn u64(&mut self, v: u64);
    /// `String`: u32 byte length, UTF-8 bytes.
    fn str(&mut self, s: &str);
    /// `Map<String, String>`: u32 byte length, then key/value pairs.
    fn map(&mut self, m: &BTreeMap<String, String>);
}

impl Put for Vec<u8> {
    fn u8(&mut self, v: u8) {
        self.push(v);
    }
    fn u16(&mut self, v: u16) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn str(&mut self, s: &str) {
        self.u32(s.len() as u32);
        self.extend_from_slice(s.as_bytes());
    }
    fn map(&mut self, m: &BTreeMap<String, String>) {
        let len: usize = m.iter().map(|(k, v)| 8 + k.len() + v.len()).sum();
        self.u32(len as u32);
        for (k, v) in m {
            self.str(k);
            self.str(v);
        }
    }
}

/// Starts a record in `buf`: opcode and a length patched by [`end_record`].
fn begin_record(buf: &mut Vec<u8>, opcode: u8) -> usize {
    buf.u8(opcode);
    let at = buf.len();
    buf.u64(0);
    at
}

fn end_record(buf: &mut [u8], at: usize) {
    let len = (buf.len() - at - 8) as u64;
    buf[at..at + 8].copy_from_slice(&len.to_le_bytes());
}

/// A channel's content, as its record holds it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct ChannelRec {
    pub schema_id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

fn schema_record(buf: &mut Vec<u8>, s: &SchemaInfo) {
    let at = begin_record(buf, op::SCHEMA);
    buf.u16(s.id);
    buf.str(&s.name);
    buf.str(&s.encoding);
    buf.u32(s.data.len() as u32);
    buf.extend_from_slice(&s.data);
    end_record(buf, at);
}

fn channel_record(buf: &mut Vec<u8>, id: u16, c: &ChannelRec) {
    let at = begin_record(buf, op::CHANNEL);
    buf.u16(id);
    buf.u16(c.schema_id);
    buf.str(&c.topic);
    buf.str(&c.message_encoding);
    buf.map(&c.metadata);
    end_record(buf, at);
}

/// One message of a chunk being copied: its channel, log time and the
/// offset of its record in the chunk's uncompressed records.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChunkEntry {
    pub channel_id: u16,
    pub log_time_ns: u64,
    pub offset: u64,
}

/// An input chunk to copy as it is: the body of its Chunk record (header,
/// compression, compressed records) and what it holds.
#[derive(Clone, Debug)]
pub struct RawChunk {
    /// The Chunk record's body, without opcode and length.
    pub body: Vec<u8>,
    pub compression: String,
    pub compressed_size: u64,
    pub uncompressed_size: u64,
    /// Every message of the chunk, in record order.
    pub entries: Vec<ChunkEntry>,
}

struct ChunkIndexRec {
    start_ns: u64,
    end_ns: u64,
    offset: u64,
    length: u64,
    message_index_offsets: BTreeMap<u16, u64>,
    message_index_length: u64,
    compression: &'static str,
    compressed_size: u64,
    uncompressed_size: u64,
}

/// `compression` borrowed as a `'static` name when it is one we know.
fn compression_name(c: &str) -> anyhow::Result<&'static str> {
    Ok(match c {
        "zstd" => "zstd",
        "lz4" => "lz4",
        "" => "",
        other => bail!("chunk compression {other:?} is not supported"),
    })
}

struct AttachmentIndexRec {
    offset: u64,
    length: u64,
    log_time_ns: u64,
    create_time_ns: u64,
    data_size: u64,
    name: String,
    media_type: String,
}

/// Writes MCAP records to `out`, chunking messages, and keeps what the
/// summary needs besides the schemas and channels, which the writer hands
/// to [`Sink::finish`] (bounded by the number of chunks, channels,
/// metadata records and attachments).
pub(crate) struct Sink<W: Write> {
    out: W,
    /// Bytes written so far (the offset of the next record).
    pos: u64,
    /// CRC of the data section so far (from the magic on).
    crc: crc32fast::Hasher,
    chunk_size: u64,
    compression: Compression,
    /// The level as given (lz4: 0 is its fast default).
    level: u32,
    /// zstd chunks filled by messages are compressed on this thread while
    /// the next chunk fills (one in flight; `pending` its time range and
    /// message index): `process`'s pass 3 fills chunks on one core and
    /// compresses them on the other. Written in order, so the bytes are
    /// those of compressing in place.
    worker: Option<ZstdWorker>,
    pending: Option<(Option<(u64, u64)>, MessageIndex)>,
    /// A chunk buffer back from the worker, for the next chunk.
    spare: Vec<u8>,
    /// The open chunk: its uncompressed records, time range, per channel
    /// the (log time, offset) of its messages.
    chunk: Vec<u8>,
    chunk_times: Option<(u64, u64)>,
    chunk_index: MessageIndex,
    /// Scratch: the compressed chunk, an encoded record.
    compressed: Vec<u8>,
    scratch: Vec<u8>,
    chunk_indexes: Vec<ChunkIndexRec>,
    attachment_indexes: Vec<AttachmentIndexRec>,
    metadata_indexes: Vec<(u64, u64, String)>,
    message_counts: BTreeMap<u16, u64>,
    time_range: Option<(u64, u64)>,
}

fn widen(r: &mut Option<(u64, u64)>, t: u64) {
    *r = Some(match *r {
        None => (t, t),
        Some((a, b)) => (a.min(t), b.max(t)),
    });
}

/// A chunk's messages per channel: (log time, offset in the chunk).
type MessageIndex = BTreeMap<u16, Vec<(u64, u64)>>;

/// A compressed chunk: its uncompressed bytes, the compressed ones, the CRC
/// of the uncompressed.
type Compressed = (Vec<u8>, Vec<u8>, u32);

/// A zstd compression thread: chunks in, (chunk, compressed, CRC of the
/// chunk) out, in order.
struct ZstdWorker {
    jobs: crossbeam_channel::Sender<(Vec<u8>, Vec<u8>)>,
    done: crossbeam_channel::Receiver<anyhow::Result<Compressed>>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl ZstdWorker {
    fn start(level: i32) -> anyhow::Result<Self> {
        let mut z =
            zstd::bulk::Compressor::new(level).context("cannot start the zstd compressor")?;
        let (jobs, rx) = crossbeam_channel::bounded::<(Vec<u8>, Vec<u8>)>(1);
        let (tx, done) = crossbeam_channel::bounded(1);
        let handle = std::thread::Builder::new()
            .name("pignav-zstd".into())
            .spawn(move || {
                for (chunk, mut compressed) in rx {
                    compressed.clear();
                    compressed.reserve(zstd::zstd_safe::compress_bound(chunk.len()));
                    let r = z
                        .compress_to_buffer(&chunk, &mut compressed)
                        .context("zstd compression of a chunk failed")
                        .map(|_| {
                            let crc = crc32fast::hash(&chunk);
                            (chunk, compressed, crc)
                        });
                    if tx.send(r).is_err() {
                        break;
                    }
                }
            })
            .context("cannot start the zstd compression thread")?;
        Ok(Self {
            jobs,
            done,
            handle: Some(handle),
        })
    }
}

impl Drop for ZstdWorker {
    fn drop(&mut self) {
        // Closing the job channel ends the thread; a result it still holds
        // is dropped with `done`.
        let (dead, _) = crossbeam_channel::bounded(0);
        drop(std::mem::replace(&mut self.jobs, dead));
        let (_, dead) = crossbeam_channel::bounded(0);
        drop(std::mem::replace(&mut self.done, dead));
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl<W: Write> Sink<W> {
    /// Writes the magic and the Header record.
    pub fn new(
        out: W,
        compression: Compression,
        level: u32,
        chunk_size: u64,
        profile: &str,
        library: &str,
    ) -> anyhow::Result<Self> {
        // Level 0 is zstd's own default (3), as in the mcap crate.
        let zstd_level = if level == 0 { 3 } else { level as i32 };
        let worker = match compression {
            Compression::Zstd => Some(ZstdWorker::start(zstd_level)?),
            _ => None,
        };
        let mut s = Self {
            out,
            pos: 0,
            crc: crc32fast::Hasher::new(),
            chunk_size: chunk_size.max(1),
            compression,
            level,
            worker,
            pending: None,
            spare: Vec::new(),
            chunk: Vec::new(),
            chunk_times: None,
            chunk_index: BTreeMap::new(),
            compressed: Vec::new(),
            scratch: Vec::new(),
            chunk_indexes: Vec::new(),
            attachment_indexes: Vec::new(),
            metadata_indexes: Vec::new(),
            message_counts: BTreeMap::new(),
            time_range: None,
        };
        s.put(MAGIC)?;
        let mut buf = std::mem::take(&mut s.scratch);
        buf.clear();
        let at = begin_record(&mut buf, op::HEADER);
        buf.str(profile);
        buf.str(library);
        end_record(&mut buf, at);
        s.put(&buf)?;
        s.scratch = buf;
        Ok(s)
    }

    /// Writes data-section bytes.
    fn put(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        self.out.write_all(bytes)?;
        self.crc.update(bytes);
        self.pos += bytes.len() as u64;
        Ok(())
    }

    /// The output itself (for a flush before a write-back hint).
    pub fn out_mut(&mut self) -> &mut W {
        &mut self.out
    }

    /// Puts a Schema record into the open chunk.
    pub fn schema(&mut self, s: &SchemaInfo) {
        schema_record(&mut self.chunk, s);
    }

    /// Puts a Channel record into the open chunk.
    pub fn channel(&mut self, id: u16, c: &ChannelRec) -> anyhow::Result<()> {
        channel_record(&mut self.chunk, id, c);
        self.close_chunk_if_full()
    }

    /// Appends a Message record to the open chunk.
    pub fn message(
        &mut self,
        channel_id: u16,
        sequence: u32,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> anyhow::Result<()> {
        let offset = self.chunk.len() as u64;
        let buf = &mut self.chunk;
        buf.u8(op::MESSAGE);
        buf.u64(2 + 4 + 8 + 8 + data.len() as u64);
        buf.u16(channel_id);
        buf.u32(sequence);
        buf.u64(log_time_ns);
        buf.u64(publish_time_ns);
        buf.extend_from_slice(data);
        self.chunk_index
            .entry(channel_id)
            .or_default()
            .push((log_time_ns, offset));
        widen(&mut self.chunk_times, log_time_ns);
        *self.message_counts.entry(channel_id).or_insert(0) += 1;
        widen(&mut self.time_range, log_time_ns);
        self.close_chunk_if_full()
    }

    fn close_chunk_if_full(&mut self) -> anyhow::Result<()> {
        if self.chunk.len() as u64 >= self.chunk_size {
            if self.worker.is_some() {
                self.drain()?;
                self.submit()?;
            } else {
                self.close_chunk()?;
            }
        }
        Ok(())
    }

    /// Hands the open chunk to the compression thread.
    fn submit(&mut self) -> anyhow::Result<()> {
        let w = self.worker.as_ref().context("no compression thread")?;
        let chunk = std::mem::replace(&mut self.chunk, std::mem::take(&mut self.spare));
        let compressed = std::mem::take(&mut self.compressed);
        w.jobs
            .send((chunk, compressed))
            .map_err(|_| anyhow::anyhow!("the zstd compression thread stopped"))?;
        self.pending = Some((
            self.chunk_times.take(),
            std::mem::take(&mut self.chunk_index),
        ));
        Ok(())
    }

    /// Writes the chunk in flight on the compression thread, if any.
    fn drain(&mut self) -> anyhow::Result<()> {
        let Some((times, index)) = self.pending.take() else {
            return Ok(());
        };
        let w = self.worker.as_ref().context("no compression thread")?;
        let (mut chunk, compressed, crc) = w
            .done
            .recv()
            .map_err(|_| anyhow::anyhow!("the zstd compression thread stopped"))??;
        let r = self.write_chunk(&chunk, &compressed, crc, "zstd", times, index);
        self.compressed = compressed;
        chunk.clear();
        self.spare = chunk;
        r
    }

    /// Compresses and writes the open chunk and its message indexes (after
    /// the one in flight, if any).
    pub fn close_chunk(&mut self) -> anyhow::Result<()> {
        self.drain()?;
        if self.chunk.is_empty() {
            return Ok(());
        }
        if self.worker.is_some() {
            self.submit()?;
            return self.drain();
        }
        let mut compressed = std::mem::take(&mut self.compressed);
        compressed.clear();
        let mut chunk = std::mem::take(&mut self.chunk);
        let name = match self.compression {
            Compression::None => "",
            Compression::Zstd => bail!("zstd chunks go through the compression thread"),
            Compression::Lz4 => {
                let mut enc = lz4::EncoderBuilder::new()
                    .level(self.level.min(16))
                    .build(compressed)
                    .context("cannot start the lz4 compressor")?;
                enc.write_all(&chunk)?;
                let (c, r) = enc.finish();
                r.context("lz4 compression of a chunk failed")?;
                compressed = c;
                "lz4"
            }
        };
        let records: &[u8] = if name.is_empty() { &chunk } else { &compressed };
        let (times, index) = (
            self.chunk_times.take(),
            std::mem::take(&mut self.chunk_index),
        );
        let r = self.write_chunk(&chunk, records, crc32fast::hash(&chunk), name, times, index);
        self.compressed = compressed;
        chunk.clear();
        self.chunk = chunk;
        r
    }

    /// Writes a chunk of these uncompressed bytes, compressed as `records`
    /// (the same bytes for no compression), and its message indexes.
    fn write_chunk(
        &mut self,
        chunk: &[u8],
        records: &[u8],
        crc: u32,
        name: &'static str,
        times: Option<(u64, u64)>,
        index: MessageIndex,
    ) -> anyhow::Result<()> {
        let (start, end) = times.unwrap_or((0, 0));
        let mut body = std::mem::take(&mut self.scratch);
        body.clear();
        body.u64(start);
        body.u64(end);
        body.u64(chunk.len() as u64);
        body.u32(crc);
        body.str(name);
        body.u64(records.len() as u64);
        let compressed_size = records.len() as u64;
        let uncompressed_size = chunk.len() as u64;
        let r = self.chunk_record(
            &body,
            records,
            name,
            compressed_size,
            uncompressed_size,
            start,
            end,
            index,
        );
        self.scratch = body;
        r
    }

    /// Writes a Chunk record (`head` its fields up to the records' length,
    /// then `records`), then one Message Index per channel, and notes its
    /// Chunk Index.
    #[allow(clippy::too_many_arguments)]
    fn chunk_record(
        &mut self,
        head: &[u8],
        records: &[u8],
        compression: &'static str,
        compressed_size: u64,
        uncompressed_size: u64,
        start_ns: u64,
        end_ns: u64,
        mut index: MessageIndex,
    ) -> anyhow::Result<()> {
        let offset = self.pos;
        let len = (head.len() + records.len()) as u64;
        let mut oplen = [0u8; 9];
        oplen[0] = op::CHUNK;
        oplen[1..].copy_from_slice(&len.to_le_bytes());
        self.put(&oplen)?;
        self.put(head)?;
        self.put(records)?;
        let length = self.pos - offset;
        let index_start = self.pos;
        let mut offsets = BTreeMap::new();
        let mut buf = Vec::new();
        for (ch, entries) in &mut index {
            // Readers take the entries in log-time order (MCAP spec,
            // Message Index); the sort is stable so equal times keep
            // record order.
            entries.sort_by_key(|e| e.0);
            buf.clear();
            let at = begin_record(&mut buf, op::MESSAGE_INDEX);
            buf.u16(*ch);
            buf.u32((entries.len() * 16) as u32);
            for (t, o) in entries.iter() {
                buf.u64(*t);
                buf.u64(*o);
            }
            end_record(&mut buf, at);
            offsets.insert(*ch, self.pos);
            self.put(&buf)?;
        }
        self.chunk_indexes.push(ChunkIndexRec {
            start_ns,
            end_ns,
            offset,
            length,
            message_index_offsets: offsets,
            message_index_length: self.pos - index_start,
            compression,
            compressed_size,
            uncompressed_size,
        });
        Ok(())
    }

    /// Copies an input chunk as it is (its schemas and channels are in the
    /// writer's tables, their records inside the chunk), with fresh message
    /// indexes. The chunk's time fields are set to its messages' range.
    pub fn copy_chunk(&mut self, c: &RawChunk) -> anyhow::Result<()> {
        self.close_chunk()?;
        let compression = compression_name(&c.compression)?;
        if c.body.len() < 16 || (c.compressed_size as usize) > c.body.len() {
            bail!("a copied chunk's body is shorter than its header");
        }
        let mut times = None;
        let mut index: MessageIndex = BTreeMap::new();
        for e in &c.entries {
            widen(&mut times, e.log_time_ns);
            widen(&mut self.time_range, e.log_time_ns);
            *self.message_counts.entry(e.channel_id).or_insert(0) += 1;
            index
                .entry(e.channel_id)
                .or_default()
                .push((e.log_time_ns, e.offset));
        }
        let split = c.body.len() - c.compressed_size as usize;
        let mut head = c.body[..split].to_vec();
        let (start, end) = match times {
            Some(t) => t,
            None => (
                u64::from_le_bytes(head[0..8].try_into()?),
                u64::from_le_bytes(head[8..16].try_into()?),
            ),
        };
        head[0..8].copy_from_slice(&start.to_le_bytes());
        head[8..16].copy_from_slice(&end.to_le_bytes());
        self.chunk_record(
            &head,
            &c.body[split..],
            compression,
            c.compressed_size,
            c.uncompressed_size,
            start,
            end,
            index,
        )
    }

    /// A top-level Metadata record (closing the open chunk first).
    pub fn metadata(&mut self, name: &str, m: &BTreeMap<String, String>) -> anyhow::Result<()> {
        self.close_chunk()?;
        let mut buf = Vec::new();
        let at = begin_record(&mut buf, op::METADATA);
        buf.str(name);
        buf.map(m);
        end_record(&mut buf, at);
        self.metadata_indexes
            .push((self.pos, buf.len() as u64, name.to_string()));
        self.put(&buf)
    }

    /// A top-level Attachment record (closing the open chunk first).
    pub fn attachment(
        &mut self,
        log_time_ns: u64,
        create_time_ns: u64,
        name: &str,
        media_type: &str,
        data: &[u8],
    ) -> anyhow::Result<()> {
        self.close_chunk()?;
        let mut buf = Vec::with_capacity(data.len() + 64);
        let at = begin_record(&mut buf, op::ATTACHMENT);
        buf.u64(log_time_ns);
        buf.u64(create_time_ns);
        buf.str(name);
        buf.str(media_type);
        buf.u64(data.len() as u64);
        buf.extend_from_slice(data);
        // The CRC covers every field before it (MCAP spec, Attachment).
        let crc = crc32fast::hash(&buf[at + 8..]);
        buf.u32(crc);
        end_record(&mut buf, at);
        self.attachment_indexes.push(AttachmentIndexRec {
            offset: self.pos,
            length: buf.len() as u64,
            log_time_ns,
            create_time_ns,
            data_size: data.len() as u64,
            name: name.to_string(),
            media_type: media_type.to_string(),
        });
        self.put(&buf)
    }

    /// Closes the data section and writes the summary (with these schemas
    /// and channels: the writer's tables), summary offsets, footer and end
    /// magic; returns the output stream.
    pub fn finish(
        mut self,
        schemas: &BTreeMap<u16, std::sync::Arc<SchemaInfo>>,
        channels: &[(u16, &ChannelRec)],
    ) -> anyhow::Result<W> {
        self.close_chunk()?;
        let data_crc = self.crc.clone().finalize();
        let mut buf = Vec::new();
        let at = begin_record(&mut buf, op::DATA_END);
        buf.u32(data_crc);
        end_record(&mut buf, at);
        self.out.write_all(&buf)?;
        let summary_start = self.pos + buf.len() as u64;

        // The summary, built in memory (bounded by chunks and channels) so
        // its groups' offsets and its CRC come from one buffer.
        let mut s = Vec::new();
        let mut groups: Vec<(u8, u64, u64)> = Vec::new();
        let mut group = |s: &mut Vec<u8>, opcode: u8, from: usize| {
            if s.len() > from {
                groups.push((opcode, summary_start + from as u64, (s.len() - from) as u64));
            }
        };
        let from = s.len();
        for sc in schemas.values() {
            schema_record(&mut s, sc);
        }
        group(&mut s, op::SCHEMA, from);
        let from = s.len();
        for (id, c) in channels {
            channel_record(&mut s, *id, c);
        }
        group(&mut s, op::CHANNEL, from);
        let from = s.len();
        let (t0, t1) = self.time_range.unwrap_or((0, 0));
        let at = begin_record(&mut s, op::STATISTICS);
        s.u64(self.message_counts.values().sum());
        s.u16(schemas.len() as u16);
        s.u32(channels.len() as u32);
        s.u32(self.attachment_indexes.len() as u32);
        s.u32(self.metadata_indexes.len() as u32);
        s.u32(self.chunk_indexes.len() as u32);
        s.u64(t0);
        s.u64(t1);
        s.u32((self.message_counts.len() * 10) as u32);
        for (ch, n) in &self.message_counts {
            s.u16(*ch);
            s.u64(*n);
        }
        end_record(&mut s, at);
        group(&mut s, op::STATISTICS, from);
        let from = s.len();
        for c in &self.chunk_indexes {
            let at = begin_record(&mut s, op::CHUNK_INDEX);
            s.u64(c.start_ns);
            s.u64(c.end_ns);
            s.u64(c.offset);
            s.u64(c.length);
            s.u32((c.message_index_offsets.len() * 10) as u32);
            for (ch, o) in &c.message_index_offsets {
                s.u16(*ch);
                s.u64(*o);
            }
            s.u64(c.message_index_length);
            s.str(c.compression);
            s.u64(c.compressed_size);
            s.u64(c.uncompressed_size);
            end_record(&mut s, at);
        }
        group(&mut s, op::CHUNK_INDEX, from);
        let from = s.len();
        for a in &self.attachment_indexes {
            let at = begin_record(&mut s, op::ATTACHMENT_INDEX);
            s.u64(a.offset);
            s.u64(a.length);
            s.u64(a.log_time_ns);
            s.u64(a.create_time_ns);
            s.u64(a.data_size);
            s.str(&a.name);
            s.str(&a.media_type);
            end_record(&mut s, at);
        }
        group(&mut s, op::ATTACHMENT_INDEX, from);
        let from = s.len();
        for (offset, length, name) in &self.metadata_indexes {
            let at = begin_record(&mut s, op::METADATA_INDEX);
            s.u64(*offset);
            s.u64(*length);
            s.str(name);
            end_record(&mut s, at);
        }
        group(&mut s, op::METADATA_INDEX, from);
        let summary_offset_start = summary_start + s.len() as u64;
        for (opcode, start, length) in &groups {
            let at = begin_record(&mut s, op::SUMMARY_OFFSET);
            s.u8(*opcode);
            s.u64(*start);
            s.u64(*length);
            end_record(&mut s, at);
        }
        // Footer: its CRC covers the summary and the footer up to itself.
        s.u8(op::FOOTER);
        s.u64(8 + 8 + 4);
        s.u64(summary_start);
        s.u64(summary_offset_start);
        let crc = crc32fast::hash(&s);
        s.u32(crc);
        s.extend_from_slice(MAGIC);
        self.out.write_all(&s)?;
        self.out.flush()?;
        Ok(self.out)
    }
}
