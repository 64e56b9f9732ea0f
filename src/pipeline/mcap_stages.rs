//! The read and write ends of every graph: a source that streams the records
//! of an MCAP file in batches, and a sink that writes them (and whatever the
//! navigation stages add) into a new MCAP file.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};

use super::{Emitter, Sink, Source};
use crate::io::{ChannelId, McapReader, McapWriter, Record};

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

/// Writes every record it receives, unchanged, into a new file; channels are
/// re-registered on first sight (input channel id -> output channel id).
pub struct McapCopySink {
    writer: McapWriter,
    channels: BTreeMap<u16, ChannelId>,
    messages: u64,
}

impl McapCopySink {
    pub fn create(path: &Path) -> Result<Self> {
        Ok(Self {
            writer: McapWriter::create(path)?,
            channels: BTreeMap::new(),
            messages: 0,
        })
    }

    fn write(&mut self, r: Record) -> Result<()> {
        match r {
            Record::Schema(_) => {}
            Record::Channel(c) => {
                if !self.channels.contains_key(&c.id) {
                    let id = self.writer.add_raw_channel(&c)?;
                    self.channels.insert(c.id, id);
                }
            }
            Record::Message(m) => {
                let id = match self.channels.get(&m.channel.id) {
                    Some(id) => id,
                    None => {
                        let id = self.writer.add_raw_channel(&m.channel)?;
                        self.channels.entry(m.channel.id).or_insert(id)
                    }
                };
                self.writer.write_raw(id, &m).with_context(|| {
                    format!("topic {} at t={} ns", m.channel.topic, m.log_time_ns)
                })?;
                self.messages += 1;
            }
            Record::Metadata { name, metadata } => self.writer.write_metadata(&name, &metadata)?,
            Record::Attachment {
                log_time_ns,
                create_time_ns,
                name,
                media_type,
                data,
            } => self.writer.write_attachment(
                log_time_ns,
                create_time_ns,
                &name,
                &media_type,
                &data,
            )?,
        }
        Ok(())
    }
}

impl Sink for McapCopySink {
    type In = Vec<Record>;
    type Output = u64;

    fn consume(&mut self, batch: Vec<Record>) -> Result<()> {
        batch.into_iter().try_for_each(|r| self.write(r))
    }

    fn finish(self) -> Result<u64> {
        self.writer.finish()?;
        Ok(self.messages)
    }
}
