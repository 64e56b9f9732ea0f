//! Streaming copy of a whole input file into a writer.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Context as _;

use super::{ChannelId, McapReader, McapWriter, RawMessage, Record};

/// What [`copy_all`] copied.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CopyStats {
    pub schemas: u64,
    pub channels: u64,
    pub messages: u64,
    pub metadata: u64,
    pub attachments: u64,
    /// Input channel id → output channel.
    pub channel_map: BTreeMap<u16, ChannelId>,
}

/// Copies every input channel, schema, metadata record and attachment
/// unchanged into `out`, streaming. Messages keep their channel (ids are
/// mapped, and kept when free), times, sequence and bytes.
pub fn copy_all(input: &Path, out: &mut McapWriter) -> anyhow::Result<CopyStats> {
    copy_all_with(input, out, |_| Ok(()))
}

/// Like [`copy_all`], calling `on_message` for each message as it streams
/// (before it is written); an error from it stops the copy and is returned
/// with the topic and time as context.
pub fn copy_all_with(
    input: &Path,
    out: &mut McapWriter,
    mut on_message: impl FnMut(&RawMessage) -> anyhow::Result<()>,
) -> anyhow::Result<CopyStats> {
    let mut reader = McapReader::open(input)?;
    let mut stats = CopyStats::default();
    let inp = input.display().to_string();
    while let Some(record) = reader.next_record()? {
        if let Record::Message(m) = &record {
            on_message(m).with_context(|| {
                format!("{inp}: topic {} at t={} ns", m.channel.topic, m.log_time_ns)
            })?;
        }
        stats.copy_record(out, record, &inp)?;
    }
    Ok(stats)
}

impl CopyStats {
    /// Writes one item of a [`super::RecoveringReader`] walk into `out`: a
    /// record as [`CopyStats::copy_record`] does, a compressed chunk as it
    /// is (its channels keep their ids).
    pub fn copy_item(
        &mut self,
        out: &mut McapWriter,
        item: super::scan::Item,
        source: &str,
    ) -> anyhow::Result<()> {
        match item {
            super::scan::Item::Record(r) => self.copy_record(out, r, source),
            super::scan::Item::Chunk { defs, chunk } => {
                out.copy_chunk(&defs, &chunk)
                    .with_context(|| format!("{source}: copying a chunk"))?;
                for d in &defs {
                    match d {
                        Record::Schema(_) => self.schemas += 1,
                        Record::Channel(ch) => {
                            self.channel_map.insert(ch.id, ChannelId(ch.id));
                            self.channels += 1;
                        }
                        _ => {}
                    }
                }
                self.messages += chunk.entries.len() as u64;
                Ok(())
            }
        }
    }

    /// Writes one record of `source` into `out` unchanged: schemas and
    /// channels are registered (channel ids mapped through `channel_map`),
    /// messages, metadata and attachments copied byte for byte.
    pub fn copy_record(
        &mut self,
        out: &mut McapWriter,
        record: Record,
        source: &str,
    ) -> anyhow::Result<()> {
        match record {
            Record::Schema(s) => {
                out.add_raw_schema(&s)
                    .with_context(|| format!("{source}: copying schema {}", s.name))?;
                self.schemas += 1;
            }
            Record::Channel(ch) => {
                let id = out.add_raw_channel(&ch).with_context(|| {
                    format!("{source}: copying the channel of topic {}", ch.topic)
                })?;
                self.channel_map.insert(ch.id, id);
                self.channels += 1;
            }
            Record::Message(m) => {
                let ctx = || {
                    format!(
                        "{source}: topic {} at t={} ns",
                        m.channel.topic, m.log_time_ns
                    )
                };
                let id = match self.channel_map.get(&m.channel.id).copied() {
                    Some(id) => id,
                    None => {
                        // A message whose channel record was not seen first (the
                        // reader yields it with its channel): register it now.
                        let id = out.add_raw_channel(&m.channel).with_context(ctx)?;
                        self.channel_map.insert(m.channel.id, id);
                        self.channels += 1;
                        id
                    }
                };
                out.write_raw(&id, &m).with_context(ctx)?;
                self.messages += 1;
            }
            Record::Metadata { name, metadata } => {
                out.write_metadata(&name, &metadata)
                    .with_context(|| format!("{source}: copying metadata {name:?}"))?;
                self.metadata += 1;
            }
            Record::Attachment {
                log_time_ns,
                create_time_ns,
                name,
                media_type,
                data,
            } => {
                out.write_attachment(log_time_ns, create_time_ns, &name, &media_type, &data)
                    .with_context(|| format!("{source}: copying attachment {name:?}"))?;
                self.attachments += 1;
            }
        }
        Ok(())
    }
}
