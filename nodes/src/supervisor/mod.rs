//! The supervisor process: `supervisor::Supervisor` driven by the supervisor
//! protocol ([`protocol`]) over iceoryx2 ([`link`]).
//!
//! Per update: tick (the state of every agent at this update as the orchestrator
//! recorded it: exactly the `AgentCore::state` the in-process engine passes) -> `update` -> one
//! directive batch for everybody (a single zero-copy sample) -> wake every agent
//! and the orchestrator. It sleeps on its wake-up event between messages.

pub mod link;
pub mod protocol;

use anyhow::Context;
use clap::Parser;

use wire::node::{Node, Role};
use wire::process::Leave;

use crate::receive::ShmReceiver;
use crate::RunArgs;

#[derive(Debug, Parser)]
#[command(
    name = "supervisor",
    about = "The supervisor of a fleet run (started by the orchestrator)"
)]
pub struct Args {
    #[command(flatten)]
    pub run: RunArgs,
}

/// The process's whole life: ports, ready, setup, updates until stop.
pub fn run(args: &Args) -> anyhow::Result<Leave> {
    let r = &args.run;
    r.lock_memory_if_asked()?;
    let node = Node::start(&r.prefix, &r.root, r.agents, Role::Supervisor, r.parent_pid)
        .context("supervisor: starting")?;
    let ports = |node| {
        let tx = link::ShmPublisher::open(&node)?;
        Ok::<_, wire::ipc::IpcError>((ShmReceiver::open(node, None, None)?, tx))
    };
    let (rx, tx) = ports(node).context("supervisor: opening ports")?;
    protocol::run(rx, tx, r.agents)
}
