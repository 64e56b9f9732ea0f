//! The read and write ends of every graph: a source that streams the records
//! of an MCAP file in batches, and a sink that writes them (and whatever the
//! navigation stages add) into a new MCAP file.

use std::path::Path;

use anyhow::Result;

use super::{Emitter, Sink, Source};
use crate::io::{CopyStats, McapReader, McapWriter, Record};

/// Records per packet: large enough that channel overhead vanishes, small
/// enough that a packet stays a few hundred kB.
pub const BATCH: usize = 1024;

/// Streams every record of one file in file order, `BATCH` at a time.
pub struct McapRecordSource {
    reader: McapReader,
}

impl McapRecordSource {
    pub fn open(path: &Path) -> Result<Self> {
        Ok(Self {
            reader: McapReader::open(path)?,
        })
    }
}

impl Source for McapRecordSource {
    type Out = Vec<Record>;

    fn produce(&mut self, out: &mut Emitter<Vec<Record>>) -> Result<bool> {
        let mut batch = Vec::with_capacity(BATCH);
        while batch.len() < BATCH {
            match self.reader.next_record()? {
                Some(r) => batch.push(r),
                None => break,
            }
        }
        let more = batch.len() == BATCH;
        if !batch.is_empty() {
            out.emit(batch)?;
        }
        Ok(more)
    }
}

/// Writes every record it receives, unchanged, into a new file (the same
/// per-record copy as `io::copy_all`).
pub struct McapCopySink {
    writer: McapWriter,
    stats: CopyStats,
    source: String,
}

impl McapCopySink {
    /// `source` names the input in error messages.
    pub fn create(path: &Path, source: &Path) -> Result<Self> {
        Ok(Self {
            writer: McapWriter::create(path)?,
            stats: CopyStats::default(),
            source: source.display().to_string(),
        })
    }
}

impl Sink for McapCopySink {
    type In = Vec<Record>;
    type Output = u64;

    fn consume(&mut self, batch: Vec<Record>) -> Result<()> {
        batch
            .into_iter()
            .try_for_each(|r| self.stats.copy_record(&mut self.writer, r, &self.source))
    }

    fn finish(self) -> Result<u64> {
        self.writer.finish()?;
        Ok(self.stats.messages)
    }
}
