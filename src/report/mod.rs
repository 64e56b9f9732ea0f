//! Reports about a processed run: accuracy against truth (`evaluate`).

pub mod evaluate;
