//! Writing MCAP files: zstd chunks, message indexes, statistics, summary
//! offsets and CRCs, into a temporary file renamed into place on `finish`.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{File, OpenOptions};
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context as _, anyhow, bail};
use mcap::records::MessageHeader;

use super::sink::{ChannelRec, RawChunk};
use super::{ChannelInfo, RawMessage, Record, SchemaInfo};

/// Chunk compression.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Compression {
    None,
    Zstd,
    Lz4,
}

/// Options of [`McapWriter::create_with`].
#[derive(Clone, Debug)]
pub struct WriterOptions {
    /// Target uncompressed chunk size in bytes (a chunk is closed once it
    /// grows past this).
    pub chunk_size: u64,
    pub compression: Compression,
    /// Compression level; 0 = the library default (zstd 3).
    pub compression_level: u32,
    /// MCAP header `profile`.
    pub profile: String,
    /// MCAP header `library`; fixed so output never depends on the mcap
    /// crate version.
    pub library: String,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            chunk_size: 4 << 20,
            compression: Compression::Zstd,
            compression_level: 0,
            profile: String::new(),
            library: format!("pignav {}", env!("CARGO_PKG_VERSION")),
        }
    }
}

/// A channel registered in a [`McapWriter`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ChannelId(pub u16);

struct ChannelEntry {
    rec: ChannelRec,
    next_sequence: u32,
}

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// The temp file beside `path`: `.NAME.tmp-<pid>-<n>`.
fn temp_path_for(path: &Path) -> anyhow::Result<PathBuf> {
    let name = path
        .file_name()
        .ok_or_else(|| anyhow!("{}: not a file path", path.display()))?;
    let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    let tmp_name = format!(".{}.tmp-{}-{n}", name.to_string_lossy(), std::process::id());
    Ok(path.with_file_name(tmp_name))
}

/// Errors if `input` and `output` name the same file (after resolving
/// symlinks, `.`/`..`, and hard links), so an input is never overwritten.
/// `input` must exist; `output` need not.
pub fn ensure_distinct(input: &Path, output: &Path) -> anyhow::Result<()> {
    let inp = input
        .canonicalize()
        .with_context(|| format!("{}: cannot resolve the input path", input.display()))?;
    let out = match output.canonicalize() {
        Ok(p) => p,
        Err(_) => {
            // Output does not exist (yet): resolve its directory.
            let name = output
                .file_name()
                .ok_or_else(|| anyhow!("{}: not a file path", output.display()))?;
            let parent = match output.parent() {
                Some(p) if !p.as_os_str().is_empty() => p,
                _ => Path::new("."),
            };
            parent
                .canonicalize()
                .with_context(|| {
                    format!("{}: cannot resolve the output directory", output.display())
                })?
                .join(name)
        }
    };
    let same = inp == out || {
        #[cfg(unix)]
        {
            use std::os::unix::fs::MetadataExt;
            match (std::fs::metadata(&inp), std::fs::metadata(&out)) {
                (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
                _ => false,
            }
        }
        #[cfg(not(unix))]
        false
    };
    if same {
        bail!(
            "{}: the output is the input file {}; refusing to overwrite it",
            output.display(),
            input.display()
        );
    }
    Ok(())
}

type Inner = super::sink::Sink<BufWriter<File>>;

/// Writes an MCAP file. Output goes to a temporary file in the same
/// directory, renamed to the final name only in [`McapWriter::finish`];
/// dropped without `finish`, the temporary file is removed.
pub struct McapWriter {
    path: PathBuf,
    tmp_path: PathBuf,
    inner: Option<Inner>,
    schemas: BTreeMap<u16, Arc<SchemaInfo>>,
    channels: BTreeMap<u16, ChannelEntry>,
    buf: Vec<u8>,
    finished: bool,
}

/// Drops the page cache of the file at `path`, if there is one, without
/// changing it (Linux `posix_fadvise` POSIX_FADV_DONTNEED on its clean
/// pages): the rename that later replaces an earlier output (`--force`)
/// then has fewer cached pages to free (0.24 -> 0.11 s for the 1 GB output
/// of the 114 km run). Best effort, a hint.
pub fn drop_cached_pages(path: &Path) {
    #[cfg(target_os = "linux")]
    if let Ok(f) = File::open(path) {
        use std::os::fd::AsRawFd;
        // SAFETY: a plain system call on the open file's descriptor.
        unsafe {
            libc::posix_fadvise(f.as_raw_fd(), 0, 0, libc::POSIX_FADV_DONTNEED);
        }
    }
}

impl McapWriter {
    pub fn create(path: &Path) -> anyhow::Result<Self> {
        Self::create_with(path, WriterOptions::default())
    }

    pub fn create_with(path: &Path, opts: WriterOptions) -> anyhow::Result<Self> {
        let tmp_path = temp_path_for(path)?;
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp_path)
            .with_context(|| {
                format!(
                    "{}: cannot create the temporary output file {}",
                    path.display(),
                    tmp_path.display()
                )
            })?;
        let inner = match Inner::new(
            BufWriter::with_capacity(1 << 16, file),
            opts.compression,
            opts.compression_level,
            opts.chunk_size,
            &opts.profile,
            &opts.library,
        ) {
            Ok(w) => w,
            Err(e) => {
                let _ = std::fs::remove_file(&tmp_path);
                return Err(anyhow!(
                    "{}: cannot start the MCAP file: {e:#}",
                    path.display()
                ));
            }
        };
        Ok(Self {
            path: path.to_path_buf(),
            tmp_path,
            inner: Some(inner),
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            buf: Vec::new(),
            finished: false,
        })
    }

    /// The final path (which exists only after `finish`).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The temporary file being written.
    pub fn temp_path(&self) -> &Path {
        &self.tmp_path
    }

    fn inner(&mut self) -> anyhow::Result<&mut Inner> {
        self.inner
            .as_mut()
            .ok_or_else(|| anyhow!("{}: the writer is already finished", self.path.display()))
    }

    /// Registers a schema, reusing an identical one (name, encoding, data).
    /// Keeps `preferred_id` when it is free.
    fn add_schema(
        &mut self,
        name: &str,
        encoding: &str,
        data: &[u8],
        preferred_id: Option<u16>,
    ) -> anyhow::Result<u16> {
        if let Some((&id, _)) = self
            .schemas
            .iter()
            .find(|(_, s)| s.name == name && s.encoding == encoding && *s.data == *data)
        {
            return Ok(id);
        }
        let id = match preferred_id {
            Some(id) if id != 0 && !self.schemas.contains_key(&id) => id,
            _ => (1..=u16::MAX)
                .find(|id| !self.schemas.contains_key(id))
                .ok_or_else(|| anyhow!("{}: too many schemas", self.path.display()))?,
        };
        self.register_schema(id, name, encoding, data, true)?;
        Ok(id)
    }

    /// Puts schema `id` into the tables (and, with `write`, its record into
    /// the file).
    fn register_schema(
        &mut self,
        id: u16,
        name: &str,
        encoding: &str,
        data: &[u8],
        write: bool,
    ) -> anyhow::Result<()> {
        let schema = Arc::new(SchemaInfo {
            id,
            name: name.to_string(),
            encoding: encoding.to_string(),
            data: Arc::from(data),
        });
        if write {
            self.inner()?.schema(&schema);
        }
        self.schemas.insert(id, schema);
        Ok(())
    }

    /// Registers a channel. Reuses `preferred_id` if it already holds exactly
    /// this channel, else keeps `preferred_id` if free, else reuses an
    /// identical channel, else takes the lowest free id.
    fn add_channel(
        &mut self,
        schema_id: u16,
        topic: &str,
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
        preferred_id: Option<u16>,
    ) -> anyhow::Result<ChannelId> {
        let rec = ChannelRec {
            schema_id,
            topic: topic.to_string(),
            message_encoding: message_encoding.to_string(),
            metadata: metadata.clone(),
        };
        let same = |c: &ChannelEntry| c.rec == rec;
        let id = match preferred_id {
            Some(id) if self.channels.get(&id).is_some_and(same) => return Ok(ChannelId(id)),
            Some(id) if !self.channels.contains_key(&id) => id,
            _ => {
                if let Some((&id, _)) = self.channels.iter().find(|(_, c)| same(c)) {
                    return Ok(ChannelId(id));
                }
                let used: BTreeSet<u16> = self.channels.keys().copied().collect();
                (1..=u16::MAX)
                    .chain(std::iter::once(0))
                    .find(|id| !used.contains(id))
                    .ok_or_else(|| anyhow!("{}: too many channels", self.path.display()))?
            }
        };
        self.register_channel(id, rec, true)?;
        Ok(ChannelId(id))
    }

    /// Puts channel `id` into the tables (and, with `write`, its record
    /// into the file).
    fn register_channel(&mut self, id: u16, rec: ChannelRec, write: bool) -> anyhow::Result<()> {
        let (schema_id, topic) = (rec.schema_id, &rec.topic);
        if schema_id != 0 && !self.schemas.contains_key(&schema_id) {
            bail!(
                "{}: the channel of topic {topic} refers to schema id {schema_id}, which is not registered",
                self.path.display()
            );
        }
        if write {
            let path = self.path.display().to_string();
            self.inner()?
                .channel(id, &rec)
                .map_err(|e| anyhow!("{path}: cannot write the channel of topic {topic}: {e:#}"))?;
        }
        self.channels.insert(
            id,
            ChannelEntry {
                rec,
                next_sequence: 0,
            },
        );
        Ok(())
    }

    /// Registers the schema of `M` (deduplicated by name and data) and a
    /// channel on `topic` with message encoding `protobuf`. Calling it again
    /// with the same type and topic returns the same channel.
    pub fn channel<M: crate::msg::Schema>(&mut self, topic: &str) -> anyhow::Result<ChannelId> {
        let def = M::schema();
        let schema_id = self.add_schema(&def.name, def.encoding, &def.data, None)?;
        self.add_channel(schema_id, topic, "protobuf", &BTreeMap::new(), None)
    }

    /// Copies a schema unchanged (keeping its id when free).
    pub fn add_raw_schema(&mut self, s: &SchemaInfo) -> anyhow::Result<u16> {
        self.add_schema(&s.name, &s.encoding, &s.data, Some(s.id))
    }

    /// Copies a channel and its schema unchanged: topic, encodings, metadata,
    /// schema name/encoding/data. Ids are kept when free.
    pub fn add_raw_channel(&mut self, ch: &ChannelInfo) -> anyhow::Result<ChannelId> {
        let schema_id = match &ch.schema {
            Some(s) => self.add_raw_schema(s)?,
            None => 0,
        };
        self.add_channel(
            schema_id,
            &ch.topic,
            &ch.message_encoding,
            &ch.metadata,
            Some(ch.id),
        )
    }

    /// Copies an input chunk as it is (compressed bytes, CRC, message
    /// records; fresh message indexes): `defs` are the schemas and channels
    /// first defined in it, which keep their ids (a chunk's records name
    /// them by id). Errors if an id is taken by different content.
    pub fn copy_chunk(&mut self, defs: &[Record], chunk: &RawChunk) -> anyhow::Result<()> {
        crate::interrupt::check()?;
        for d in defs {
            match d {
                Record::Schema(s) => self.exact_schema(s, false)?,
                Record::Channel(ch) => {
                    if let Some(s) = &ch.schema {
                        // Defined before this chunk but kept under another
                        // id (identical content): written again under its own.
                        let in_chunk = defs
                            .iter()
                            .any(|d| matches!(d, Record::Schema(x) if x.id == s.id));
                        if !in_chunk {
                            self.exact_schema(s, true)?;
                        }
                    }
                    self.exact_channel(ch)?;
                }
                _ => bail!(
                    "{}: a copied chunk defines a record other than a schema or channel",
                    self.path.display()
                ),
            }
        }
        if let Some(e) = chunk
            .entries
            .iter()
            .find(|e| !self.channels.contains_key(&e.channel_id))
        {
            bail!(
                "{}: a copied chunk has a message on channel id {} that is not registered",
                self.path.display(),
                e.channel_id
            );
        }
        let path = self.path.display().to_string();
        self.inner()?
            .copy_chunk(chunk)
            .map_err(|e| anyhow!("{path}: cannot copy a chunk: {e:#}"))
    }

    /// Schema `s` under its own id (`write`: its record into the file when
    /// it is not registered yet).
    fn exact_schema(&mut self, s: &SchemaInfo, write: bool) -> anyhow::Result<()> {
        match self.schemas.get(&s.id) {
            Some(k) if k.name == s.name && k.encoding == s.encoding && k.data == s.data => Ok(()),
            Some(k) => bail!(
                "{}: schema id {} is taken by {} and cannot hold {} of the copied chunk",
                self.path.display(),
                s.id,
                k.name,
                s.name
            ),
            None => self.register_schema(s.id, &s.name, &s.encoding, &s.data, write),
        }
    }

    /// Channel `ch`, defined in a copied chunk, under its own id.
    fn exact_channel(&mut self, ch: &ChannelInfo) -> anyhow::Result<()> {
        let rec = ChannelRec {
            schema_id: ch.schema.as_ref().map_or(0, |s| s.id),
            topic: ch.topic.clone(),
            message_encoding: ch.message_encoding.clone(),
            metadata: ch.metadata.clone(),
        };
        match self.channels.get(&ch.id) {
            Some(c) if c.rec == rec => Ok(()),
            Some(c) => bail!(
                "{}: channel id {} is taken by topic {} and cannot hold topic {} of the copied chunk",
                self.path.display(),
                ch.id,
                c.rec.topic,
                ch.topic
            ),
            None => self.register_channel(ch.id, rec, false),
        }
    }

    fn write_inner(
        &mut self,
        ch: ChannelId,
        header_of: impl FnOnce(&mut ChannelEntry) -> MessageHeader,
        data: Option<&[u8]>,
    ) -> anyhow::Result<()> {
        crate::interrupt::check()?;
        let Some(entry) = self.channels.get_mut(&ch.0) else {
            bail!(
                "{}: channel id {} was never registered",
                self.path.display(),
                ch.0
            );
        };
        let header = header_of(entry);
        let data = data.unwrap_or(&self.buf);
        let Some(inner) = self.inner.as_mut() else {
            bail!("{}: the writer is already finished", self.path.display());
        };
        inner
            .message(
                header.channel_id,
                header.sequence,
                header.log_time,
                header.publish_time,
                data,
            )
            .map_err(|e| {
                anyhow!(
                    "{}: topic {} at t={} ns: cannot write the message: {e:#}",
                    self.path.display(),
                    entry.rec.topic,
                    header.log_time
                )
            })
    }

    /// Writes `msg` with log_time = publish_time = `time_ns`; sequence counts
    /// per channel from 0.
    pub fn write<M: prost::Message>(
        &mut self,
        ch: &ChannelId,
        time_ns: u64,
        msg: &M,
    ) -> anyhow::Result<()> {
        self.buf.clear();
        msg.encode(&mut self.buf)
            .map_err(|e| anyhow!("{}: cannot encode a message: {e}", self.path.display()))?;
        self.write_inner(
            *ch,
            |entry| {
                let sequence = entry.next_sequence;
                entry.next_sequence = entry.next_sequence.wrapping_add(1);
                MessageHeader {
                    channel_id: ch.0,
                    sequence,
                    log_time: time_ns,
                    publish_time: time_ns,
                }
            },
            None,
        )
    }

    /// Writes a message unchanged (times, sequence, bytes) on `ch`.
    pub fn write_raw(&mut self, ch: &ChannelId, msg: &RawMessage) -> anyhow::Result<()> {
        self.write_inner(
            *ch,
            |_| MessageHeader {
                channel_id: ch.0,
                sequence: msg.sequence,
                log_time: msg.log_time_ns,
                publish_time: msg.publish_time_ns,
            },
            Some(&msg.data),
        )
    }

    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: &BTreeMap<String, String>,
    ) -> anyhow::Result<()> {
        let path = self.path.display().to_string();
        self.inner()?
            .metadata(name, metadata)
            .map_err(|e| anyhow!("{path}: cannot write metadata {name:?}: {e:#}"))
    }

    pub fn write_attachment(
        &mut self,
        log_time_ns: u64,
        create_time_ns: u64,
        name: &str,
        media_type: &str,
        data: &[u8],
    ) -> anyhow::Result<()> {
        let path = self.path.display().to_string();
        self.inner()?
            .attachment(log_time_ns, create_time_ns, name, media_type, data)
            .map_err(|e| anyhow!("{path}: cannot write attachment {name:?}: {e:#}"))
    }

    /// Starts the write-back to disk of everything written so far, without
    /// waiting for it (Linux `sync_file_range` with SYNC_FILE_RANGE_WRITE),
    /// so that [`Self::finish`]'s fsync has only the rest to wait for: after
    /// `process`'s copy of the input, 0.3 s less at the end of the 114 km
    /// run. Best effort, a hint: durability is still `finish`'s fsync.
    pub fn start_writeback(&mut self) {
        #[cfg(target_os = "linux")]
        if let Some(inner) = &mut self.inner {
            use std::io::Write;
            use std::os::fd::AsRawFd;
            let out = inner.out_mut();
            if out.flush().is_ok() {
                // SAFETY: a plain system call on the open file's descriptor.
                unsafe {
                    libc::sync_file_range(
                        out.get_ref().as_raw_fd(),
                        0,
                        0,
                        libc::SYNC_FILE_RANGE_WRITE,
                    );
                }
            }
        }
    }

    /// Writes the summary, flushes, fsyncs and renames the temporary file to
    /// the final name.
    pub fn finish(mut self) -> anyhow::Result<()> {
        let path = self.path.clone();
        let p = path.display();
        let inner = self
            .inner
            .take()
            .ok_or_else(|| anyhow!("{p}: already finished"))?;
        let channels: Vec<(u16, &ChannelRec)> =
            self.channels.iter().map(|(id, c)| (*id, &c.rec)).collect();
        let file = inner
            .finish(&self.schemas, &channels)
            .map_err(|e| anyhow!("{p}: cannot write the summary: {e:#}"))?
            .into_inner()
            .map_err(|e| anyhow!("{p}: cannot flush the output: {}", e.error()))?;
        file.sync_all()
            .with_context(|| format!("{p}: cannot sync the output"))?;
        drop(file);
        std::fs::rename(&self.tmp_path, &self.path).with_context(|| {
            format!(
                "{p}: cannot rename the temporary file {} into place",
                self.tmp_path.display()
            )
        })?;
        self.finished = true;
        // Make the rename durable (best effort).
        if let Some(dir) = self.path.parent() {
            let dir = if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            };
            if let Ok(d) = File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(())
    }
}

impl Drop for McapWriter {
    fn drop(&mut self) {
        if self.finished {
            return;
        }
        // The summary is never written: the file is discarded.
        drop(self.inner.take());
        let _ = std::fs::remove_file(&self.tmp_path);
    }
}
