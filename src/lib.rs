//! pignav: post-processed navigation of pipeline inspection tools.
//!
//! Pure math lives in `earth` (and, later, `ins`, `filter`, `smooth`, `align`,
//! `calib`); `io` reads and writes MCAP and the survey; `pipeline` wires stages
//! over bounded channels; `sim` makes realistic synthetic runs; `report`
//! evaluates against truth.
pub mod align;
pub mod calib;
pub mod cmd;
pub mod earth;
pub mod filter;
pub mod ins;
pub mod interrupt;
pub mod io;
pub mod markers;
pub mod msg;
pub mod odometer;
pub mod pipeline;
pub mod progress;
pub mod report;
pub mod sim;
pub mod smooth;
