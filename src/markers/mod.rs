//! The marker survey (contract §3): surveyed above-ground markers with DGPS
//! coordinates and their 1-sigma accuracy.

pub mod check;
pub mod survey;

pub use survey::{MarkerKind, Survey, SurveyMarker};
