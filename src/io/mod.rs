//! Streaming MCAP I/O.
//!
//! Nothing here holds a whole file in memory: the forward reader
//! ([`McapReader`]) feeds an [`mcap::sans_io::LinearReader`] from a
//! [`std::fs::File`] in bounded reads and decompresses chunk by chunk; indexed
//! reading ([`IndexedMessages`], forward or reverse log-time order, topic and
//! time filters) seeks to the chunks it needs; the summary ([`read_summary`])
//! is read from the footer backwards.
//!
//! The writer ([`McapWriter`], over our own record layer [`sink`]) writes
//! zstd chunks with message indexes, statistics, summary offsets and CRCs
//! into a temporary file beside the output and renames it into place only in
//! [`McapWriter::finish`]; it can also copy an input's compressed chunk as it
//! is ([`McapWriter::copy_chunk`], what [`copy_recovering`] does). The same
//! sequence of writes always gives a byte-identical file.
//!
//! [`copy_all`] / [`copy_all_with`] stream every channel, schema, metadata
//! record, attachment and message of an input unchanged into a writer.

pub mod copy;
pub mod reader;
pub mod scan;
pub mod sink;
pub mod spill;
pub mod writer;

#[cfg(test)]
mod tests;

use std::collections::BTreeMap;
use std::sync::Arc;

use anyhow::Context as _;

pub use copy::{CopyStats, copy_all, copy_all_with};
pub use reader::{
    AttachmentIndexInfo, ChunkInfo, IndexedMessages, McapReader, MetadataIndexInfo, Order, Summary,
    read_metadata, read_summary,
};
pub use scan::{Damage, RecoverReport, RecoveringReader, Scan, copy_recovering, recover, scan};
pub use writer::{
    ChannelId, Compression, McapWriter, WriterOptions, drop_cached_pages, ensure_distinct,
};

/// An MCAP schema record.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SchemaInfo {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Arc<[u8]>,
}

/// An MCAP channel record, with its schema resolved (`None` when the channel
/// has schema id 0).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
    pub schema: Option<Arc<SchemaInfo>>,
}

/// One message with its channel, times and undecoded bytes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RawMessage {
    pub channel: Arc<ChannelInfo>,
    pub sequence: u32,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub data: Vec<u8>,
}

impl RawMessage {
    /// Decodes the protobuf payload. The error names the topic and the time.
    pub fn decode<M: prost::Message + Default>(&self) -> anyhow::Result<M> {
        M::decode(self.data.as_slice()).with_context(|| {
            format!(
                "topic {} at t={} ns: cannot decode the message as {}",
                self.channel.topic,
                self.log_time_ns,
                std::any::type_name::<M>()
            )
        })
    }

    /// The topic of the message's channel.
    pub fn topic(&self) -> &str {
        &self.channel.topic
    }
}

/// A record of the data section, as the forward reader yields it.
///
/// Schema and channel records are yielded once, when first seen; repeats (in
/// later chunks or the summary) are not yielded again.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Record {
    Schema(Arc<SchemaInfo>),
    Channel(Arc<ChannelInfo>),
    Message(RawMessage),
    Metadata {
        name: String,
        metadata: BTreeMap<String, String>,
    },
    Attachment {
        log_time_ns: u64,
        create_time_ns: u64,
        name: String,
        media_type: String,
        data: Vec<u8>,
    },
}

/// Errors unless every one of `topics` has messages in `summary` (the file
/// `input` is named in the error).
pub fn require_topics(
    input: &std::path::Path,
    summary: &Summary,
    topics: &[&str],
) -> anyhow::Result<()> {
    for topic in topics {
        if summary
            .message_count_by_topic
            .get(*topic)
            .copied()
            .unwrap_or(0)
            == 0
        {
            anyhow::bail!("{}: topic {topic} has no messages", input.display());
        }
    }
    Ok(())
}

/// The odometer resolution of a run: `odometer.meters_per_tick` of its
/// `pignav.run` metadata `run_meta` (contract §2), a positive number.
pub fn meters_per_tick(
    input: &std::path::Path,
    run_meta: &BTreeMap<String, String>,
) -> anyhow::Result<f64> {
    match run_meta.get("odometer.meters_per_tick") {
        Some(s) => s
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite() && *v > 0.0)
            .with_context(|| {
                format!(
                    "{}: metadata pignav.run odometer.meters_per_tick = `{s}` is not a positive number",
                    input.display()
                )
            }),
        None => anyhow::bail!(
            "{}: metadata pignav.run has no odometer.meters_per_tick",
            input.display()
        ),
    }
}
