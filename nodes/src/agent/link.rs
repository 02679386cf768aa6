//! The agent's send side over iceoryx2: its plan service and the wake-ups.
//!
//! The wake-up notifiers of other agents are opened as they are needed (a
//! peer that comes near, a dependent of this update), never all at start:
//! start-up stays linear in the fleet.

use std::rc::Rc;

use iceoryx2::prelude::{ipc::Service, Node as IoxNode};

use shared_types::AgentId;
use wire::ipc::{self, Access, Endpoint, IpcError, Notifier, Publisher};
use wire::msg::AgentMsg;
use wire::node::{Node, WakeId};

use super::protocol::{Publish, Wake};

pub struct ShmPublisher {
    node: Rc<IoxNode<Service>>,
    me: AgentId,
    /// The event id of this agent's wake-ups (`WakeId`).
    id: usize,
    n: usize,
    plan: Publisher<AgentMsg>,
    to_orchestrator: Notifier,
    /// Indexed by agent: opened when first needed (never for this agent).
    to_agents: Vec<Option<Notifier>>,
}

impl ShmPublisher {
    pub fn open(node: &Node, me: AgentId) -> Result<Self, IpcError> {
        let n = node.size.agents;
        let o = Access::Open;
        let id = usize::from(WakeId(node.role));
        let nd = &node.node;
        let to_orchestrator =
            ipc::event(nd, Endpoint::WakeOrchestrator, n, o).and_then(|e| ipc::notifier(&e, id))?;
        Ok(Self {
            node: Rc::clone(&node.node),
            me,
            id,
            n,
            plan: ipc::publisher(&ipc::plan(nd, me, n, o)?)?,
            to_orchestrator,
            to_agents: (0..n).map(|_| None).collect(),
        })
    }

    /// The notifier of agent `j`'s wake-up, opened now if it is not yet.
    fn notifier(&mut self, j: AgentId) -> Result<Option<&Notifier>, IpcError> {
        if j == self.me || j.index() >= self.n {
            return Ok(None);
        }
        let slot = &mut self.to_agents[j.index()];
        if slot.is_none() {
            let e = ipc::event(&self.node, Endpoint::WakeAgent(j), self.n, Access::Open)?;
            *slot = Some(ipc::notifier(&e, self.id)?);
        }
        Ok(slot.as_ref())
    }
}

impl Publish for ShmPublisher {
    fn publish(&mut self, mut m: AgentMsg, wake: Wake<'_>) -> Result<(), IpcError> {
        m.stamp_ns = wire::monotonic_ns();
        ipc::send(&self.plan, m)?;
        // A lost wake-up costs at most one poll period.
        match wake {
            Wake::Orchestrator => {
                let _ = ipc::notify(&self.to_orchestrator);
            }
            Wake::Agents(list) => {
                for &j in list {
                    if let Some(nt) = self.notifier(j)? {
                        let _ = ipc::notify(nt);
                    }
                }
            }
        }
        Ok(())
    }

    fn reach(&mut self, peer: AgentId) -> Result<(), IpcError> {
        self.notifier(peer).map(|_| ())
    }

    fn poke(&mut self, peer: AgentId, answer: bool) -> Result<(), IpcError> {
        let id = if answer {
            self.id
        } else {
            ipc::wake::POKE + self.me.index()
        };
        if let Some(nt) = self.notifier(peer)? {
            let _ = ipc::notify_id(nt, id);
        }
        Ok(())
    }

    fn refresh(&mut self) -> Result<(), IpcError> {
        ipc::refresh(&self.plan)
    }

    fn announce(&mut self) -> Result<(), IpcError> {
        ipc::notify(&self.to_orchestrator)
    }
}
