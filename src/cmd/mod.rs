//! The work behind each CLI command: file handling and orchestration around
//! the pure library modules. `main.rs` only parses arguments and maps errors.

pub mod align;
pub mod calibrate;
pub mod check_markers;
pub mod export;
pub mod import;
pub mod layout;
pub mod report;
pub mod simulate;
