//! Reports about a processed run: accuracy against truth (`evaluate`), and
//! the centreline with curvature, bending strain and bends (`centreline`),
//! the HTML report (`html`) and its bounded decimation (`series`).

pub mod centreline;
pub mod evaluate;
pub mod html;
pub mod series;
