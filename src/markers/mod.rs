//! The marker survey (contract §3): surveyed above-ground markers with DGPS
//! coordinates and their 1-sigma accuracy.

pub mod check;
pub mod survey;

pub use survey::{MarkerKind, Survey, SurveyMarker};

/// What the filters did with a survey point, from a `/nav/markers` message's
/// `used` and `reason`: "used", "used in part" (gated by one filter),
/// "rejected" (gated), or the first word of why it is no correction.
pub fn gate_outcome(used: bool, reason: &str) -> String {
    if used && reason.is_empty() {
        "used".into()
    } else if used {
        "used in part".into()
    } else if reason.starts_with("gated") {
        "rejected".into()
    } else {
        reason.split(':').next().unwrap_or("").to_string()
    }
}
