//! The agent's send side over iceoryx2: its plan service and the wake-ups.

use shared_types::AgentId;
use wire::ipc::{self, Access, Endpoint, IpcError, Notifier, Publisher};
use wire::msg::AgentMsg;
use wire::node::{Node, WakeId};

use super::protocol::{Publish, Wake};

pub struct ShmPublisher {
    plan: Publisher<AgentMsg>,
    to_orchestrator: Notifier,
    /// Indexed by agent (None: this agent).
    to_agents: Vec<Option<Notifier>>,
}

impl ShmPublisher {
    pub fn open(node: &Node, me: AgentId) -> Result<Self, IpcError> {
        let n = node.size.agents;
        let o = Access::Open;
        let id = usize::from(WakeId(node.role));
        let nd = &node.node;
        let mut to_agents = Vec::with_capacity(n);
        for j in 0..n {
            let a = AgentId(j as u16);
            to_agents.push(if a == me {
                None
            } else {
                Some(ipc::notifier(
                    &ipc::event(nd, Endpoint::WakeAgent(a), n, o)?,
                    id,
                )?)
            });
        }
        let event = |ep| ipc::event(nd, ep, n, o).and_then(|e| ipc::notifier(&e, id));
        Ok(Self {
            plan: ipc::publisher(&ipc::plan(nd, me, n, o)?)?,
            to_orchestrator: event(Endpoint::WakeOrchestrator)?,
            to_agents,
        })
    }
}

impl Publish for ShmPublisher {
    fn publish(&mut self, mut m: AgentMsg, wake: Wake<'_>) -> Result<(), IpcError> {
        m.stamp_ns = wire::monotonic_ns();
        ipc::send(&self.plan, m)?;
        // A lost wake-up costs at most one poll period.
        let notify = |n: &Notifier| {
            let _ = ipc::notify(n);
        };
        match wake {
            Wake::Orchestrator => notify(&self.to_orchestrator),
            Wake::Agents(list) => list
                .iter()
                .filter_map(|j| self.to_agents.get(j.index()).and_then(Option::as_ref))
                .for_each(notify),
        }
        Ok(())
    }
}
