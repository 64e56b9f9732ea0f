//! The stage graph (design.md "The shape"): each stage runs on its own thread
//! between two bounded crossbeam channels. End of stream and the error that
//! stopped a stage travel down the channels as packets, so a failing stage
//! stops the whole graph cleanly with its reason; stages never share state.
//!
//! ```text
//! source ──Packet<A>──► stage ──Packet<B>──► … ──► sink (on the caller's thread)
//! ```

mod graph;

pub use graph::{DownstreamGone, Emitter, Graph, Packet, Port, Sink, Source, Stage, StageStats};

pub mod curvature;
pub mod innovations;
mod input_spill;
pub mod mcap_stages;
pub mod process;
pub mod validate;
pub mod viewer;
