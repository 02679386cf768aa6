//! The orchestrator: reads a scenario, plays the M.O.R.M. level (job specs,
//! resource queues and waiting times), runs the fleet on an engine (in-process
//! reference, or separate supervisor and agent processes), records everything and
//! reports performance, safety and timing against `T_c`.

pub mod cli;

// The crates below, under the names they had as modules of this one.
pub use engines::{engine, inject, inprocess, launch, processes};
pub use factory::{morm, production, specs};
pub use record::{liveness, metrics, plot, provenance, replay, report, run, runlog, trace};
pub use scenario::{config, hosts, placement, shift};
pub use studies::{capacity, stress, sweep};

/// Exit codes of the `orchestrator` binary.
pub mod exit {
    /// The run completed: every agent done, no collision, no failure.
    pub const OK: u8 = 0;
    /// The runtime failed (I/O, spawning, IPC).
    pub const RUNTIME: u8 = 1;
    /// Bad input: config, command line, or (`replay`) a run log that is not
    /// valid. Nothing was run.
    pub const BAD_INPUT: u8 = 2;
    /// The run ended, but not well: a collision, or agents not done in time.
    pub const FLEET: u8 = 3;
    /// An agent or the supervisor failed during the run.
    pub const FAILED: u8 = 4;
    /// The run was safe and complete, but planning did not fit `T_c`: a
    /// deadline missed (`fits_t_c` false). `run --report-only` exits 0 instead.
    pub const LATE: u8 = 5;
    /// `replay --check`: the re-check from the run log does not agree with
    /// the run's summary.
    pub const DISAGREES: u8 = 6;
    /// The run was safe but did not complete: agents not done by the time
    /// limit (a deadlock, agents blocked by a dead agent, a livelock, or
    /// simply late: summary.json's `liveness.incomplete` says which), or (a
    /// shift) products not delivered.
    pub const INCOMPLETE: u8 = 7;
    /// Stopped by SIGINT/SIGTERM (partial results written).
    pub const INTERRUPTED: u8 = 130;
}
