//! The scenario a run plays: the TOML schema and its validation (every
//! refusal names its key), `--set`, the shift's and the hosts' sections, and
//! where each process runs (core placement).

pub mod check;
pub mod config;
pub mod files;
pub mod hosts;
pub mod placement;
pub mod shift;
