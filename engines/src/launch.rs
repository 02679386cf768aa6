//! Which engine runs a fleet, on which clock: the choices of the command line
//! and the one place that builds the engine for them (`run`, `sweep` and
//! `stress` all start their fleets here).

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Context;
use clap::ValueEnum;

use crate::engine::Engine;
use crate::inject;
use crate::inprocess::InProcess;
use crate::processes::{self, ProcessEngine};
use factory::specs;
use scenario::config::Scenario;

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

/// What a process fleet of `sc` with `n_agents` needs from this machine, asked
/// before anything of the run exists: a placement of its agents on the hosts
/// (`[[hosts]]`) that this build can run, room in `/dev/shm` ([`check_room`])
/// and the cores and scheduler of `runtime`
/// ([`scenario::placement::Placement::probe`]).
pub fn preflight(sc: &Scenario, n_agents: usize) -> Result<(), String> {
    if !sc.hosts.is_empty() {
        if !cfg!(feature = "net") {
            return Err(
                "error: the scenario places agents on other hosts ([[hosts]]), but this \
                 orchestrator was built without the network transport: cargo build --release \
                 --workspace --features orchestrator/net\n"
                    .into(),
            );
        }
        scenario::hosts::place(&sc.hosts, n_agents).map_err(|e| format!("error: {e}\n"))?;
    }
    check_room(n_agents)?;
    let bins = processes::launcher().map_err(|e| format!("error: {e:#}\n"))?;
    sc.runtime
        .placement
        .probe(&bins.agent)
        .map_err(|e| format!("error: {e}\n"))
}

/// Refuses a process fleet of `n_agents` that `/dev/shm` cannot hold, before
/// anything is created (a full tmpfs kills a process with SIGBUS later).
pub fn check_room(n_agents: usize) -> Result<(), String> {
    match wire::ipc::shm_available() {
        Some(free) => room(free, n_agents),
        None => Ok(()),
    }
}

/// The decision of [`check_room`] for `free` bytes: the estimate of
/// `wire::ipc::shm_estimate` with a quarter to spare.
pub fn room(free: u64, n_agents: usize) -> Result<(), String> {
    let need = wire::ipc::shm_estimate(n_agents) / 4 * 5;
    if free >= need {
        return Ok(());
    }
    let mb = |b: u64| b as f64 / 1e6;
    Err(format!(
        "/dev/shm has {:.1} MB free; a fleet of {n_agents} agents needs up to {:.1} MB \
         (every message queue of the run, a quarter to spare): free some, enlarge it, or run \
         fewer agents\n",
        mb(free),
        mb(need)
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_dev_shm_is_refused_with_the_numbers() {
        assert!(room(u64::MAX, 128).is_ok());
        let e = room(64 * 1024, 10).expect_err("64 KiB cannot hold 10 agents");
        assert!(e.contains("0.1 MB free") && e.contains("10 agents"), "{e}");
        // The estimate grows with the fleet (directive batches dominate).
        let (a, b) = (wire::ipc::shm_estimate(10), wire::ipc::shm_estimate(50));
        assert!(b > 4 * a && a > 10_000_000, "{a} {b}");
    }
}
