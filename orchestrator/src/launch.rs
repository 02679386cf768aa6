//! Which engine runs a fleet, on which clock: the choices of the command line
//! and the one place that builds the engine for them (`run`, `sweep` and
//! `stress` all start their fleets here).

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Context;
use clap::ValueEnum;

use crate::config::Scenario;
use crate::engine::Engine;
use crate::inject;
use crate::inprocess::InProcess;
use crate::processes::{self, ProcessEngine};
use crate::specs;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EngineKind {
    /// The supervisor and every agent as separate processes over iceoryx2.
    Processes,
    /// Supervisor and agents as library calls in this process (reference).
    Inprocess,
}

impl EngineKind {
    pub fn name(self) -> &'static str {
        match self {
            EngineKind::Processes => "processes",
            EngineKind::Inprocess => "inprocess",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ClockKind {
    /// The next update starts when every agent has its final trajectory.
    Lockstep,
    /// An update every T_c of wall time, with step deadlines (processes engine).
    Realtime,
}

impl ClockKind {
    pub fn name(self) -> &'static str {
        match self {
            ClockKind::Lockstep => "lockstep",
            ClockKind::Realtime => "realtime",
        }
    }
}

/// Builds the engine that runs one fleet (the process engine spawns and readies
/// the whole fleet here; `stop` interrupts its startup and its updates).
pub fn make_engine(
    kind: EngineKind,
    clock: ClockKind,
    sc: &Scenario,
    fleet: &specs::Fleet,
    seed: u64,
    stop: &Arc<AtomicBool>,
    faults: &[inject::Fault],
) -> anyhow::Result<Box<dyn Engine>> {
    Ok(match (kind, clock) {
        (EngineKind::Inprocess, ClockKind::Lockstep) => Box::new(InProcess::new(sc, fleet, seed)),
        (EngineKind::Inprocess, ClockKind::Realtime) => {
            anyhow::bail!("--clock realtime needs --engine processes")
        }
        (EngineKind::Processes, clock) => {
            let clock = match clock {
                ClockKind::Lockstep => processes::Clock::Lockstep,
                ClockKind::Realtime => processes::Clock::Realtime,
            };
            Box::new(
                ProcessEngine::with_faults(sc, fleet, seed, clock, Arc::clone(stop), faults)
                    .context("starting the fleet")?,
            )
        }
    })
}
