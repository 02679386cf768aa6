//! The agent process: one `agent::AgentCore` driven by the agent protocol
//! ([`protocol`]) over iceoryx2 ([`link`]).
//!
//! Per update it does exactly what the in-process engine does with the same
//! library calls, so a lockstep run gives the same trajectories:
//! tick (its state as recorded: `adopt`; released now: active) -> directive batch ->
//! `step1` -> presumed trajectory to the agents that have this one in their
//! higher-priority list -> presumed trajectories of its own `hp` list (in `hp`
//! order) -> `step2` -> `advance` -> final trajectory and report to the
//! orchestrator. It sleeps on its wake-up event between messages, never spins.

pub mod link;
pub mod protocol;

use anyhow::Context;
use clap::Parser;

use shared_types::AgentId;
use wire::node::{Node, Role};
use wire::process::Leave;

use crate::receive::ShmReceiver;
use crate::RunArgs;

#[derive(Debug, Parser)]
#[command(
    name = "agent",
    about = "One AGV planner of a fleet run (started by the orchestrator)"
)]
pub struct Args {
    #[command(flatten)]
    pub run: RunArgs,
    /// This agent's id, 0-based.
    #[arg(long)]
    pub agent: u16,
    /// The supervisor's pid: the agent stops when it is gone and nobody said so.
    #[arg(long)]
    pub supervisor_pid: u32,
}

/// The process's whole life: ports, ready, setup, updates until stop.
pub fn run(args: &Args) -> anyhow::Result<Leave> {
    let me = AgentId(args.agent);
    let r = &args.run;
    r.lock_memory_if_asked()?;
    let node = Node::start(&r.prefix, &r.root, r.agents, Role::Agent(me), r.parent_pid)
        .with_context(|| format!("agent {me}: starting"))?;
    let ports = |node| {
        let tx = link::ShmPublisher::open(&node, me)?;
        Ok::<_, wire::ipc::IpcError>((
            ShmReceiver::open(node, Some(me), Some(args.supervisor_pid))?,
            tx,
        ))
    };
    let (rx, tx) = ports(node).with_context(|| format!("agent {me}: opening ports"))?;
    protocol::run(rx, tx, me, r.agents)
}
