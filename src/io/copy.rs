//! Streaming copy of a whole input file into a writer.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context as _, anyhow};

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
    let inp = input.display();
    while let Some(record) = reader.next_record()? {
        match record {
            Record::Schema(s) => {
                out.add_raw_schema(&s)
                    .with_context(|| format!("{inp}: copying schema {}", s.name))?;
                stats.schemas += 1;
            }
            Record::Channel(ch) => {
                let id = out
                    .add_raw_channel(&ch)
                    .with_context(|| format!("{inp}: copying the channel of topic {}", ch.topic))?;
                stats.channel_map.insert(ch.id, id);
                stats.channels += 1;
            }
            Record::Message(m) => {
                let ctx = || format!("{inp}: topic {} at t={} ns", m.channel.topic, m.log_time_ns);
                on_message(&m).with_context(ctx)?;
                let id = stats
                    .channel_map
                    .get(&m.channel.id)
                    .copied()
                    .ok_or_else(|| anyhow!("channel {} was not copied", m.channel.id))
                    .with_context(ctx)?;
                out.write_raw(&id, &m).with_context(ctx)?;
                stats.messages += 1;
            }
            Record::Metadata { name, metadata } => {
                out.write_metadata(&name, &metadata)
                    .with_context(|| format!("{inp}: copying metadata {name:?}"))?;
                stats.metadata += 1;
            }
            Record::Attachment {
                log_time_ns,
                create_time_ns,
                name,
                media_type,
                data,
            } => {
                out.write_attachment(log_time_ns, create_time_ns, &name, &media_type, &data)
                    .with_context(|| format!("{inp}: copying attachment {name:?}"))?;
                stats.attachments += 1;
            }
        }
    }
    Ok(stats)
}
