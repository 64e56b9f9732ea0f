//! Reports about a processed run: accuracy against truth (`evaluate`), and
//! the centreline with curvature, bending strain and bends (`centreline`).

pub mod centreline;
pub mod evaluate;
