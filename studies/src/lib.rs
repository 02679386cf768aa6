//! Studies over many runs: the sweep (Table III), the stress suite and the
//! capacity search.

pub mod capacity;
pub mod stress;
pub mod sweep;
