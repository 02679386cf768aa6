//! The supervisor's send side over iceoryx2: the directive batches and the
//! wake-ups.

use shared_types::AgentId;
use wire::ipc::{self, Access, Endpoint, IpcError, Notifier, Publisher};
use wire::msg::DirectiveBatch;
use wire::node::{Node, WakeId};

use super::protocol::PublishBatch;

pub struct ShmPublisher {
    directives: Publisher<DirectiveBatch>,
    to_orchestrator: Notifier,
    to_agents: Vec<Notifier>,
}

impl ShmPublisher {
    pub fn open(node: &Node) -> Result<Self, IpcError> {
        let n = node.size.agents;
        let o = Access::Open;
        let id = usize::from(WakeId(node.role));
        let nd = &node.node;
        let event = |ep| ipc::event(nd, ep, n, o).and_then(|e| ipc::notifier(&e, id));
        Ok(Self {
            directives: ipc::publisher(&ipc::directives(nd, n, o)?)?,
            to_orchestrator: event(Endpoint::WakeOrchestrator)?,
            to_agents: (0..n)
                .map(|j| event(Endpoint::WakeAgent(AgentId(j as u16))))
                .collect::<Result<_, _>>()?,
        })
    }
}

impl PublishBatch for ShmPublisher {
    fn publish(
        &mut self,
        fill: &mut dyn FnMut(&mut DirectiveBatch),
        wake: &[AgentId],
    ) -> Result<(), IpcError> {
        ipc::send_in_place(&self.directives, |b| {
            fill(b);
            b.stamp_ns = wire::monotonic_ns();
        })?;
        let _ = ipc::notify(&self.to_orchestrator);
        for nt in wake.iter().filter_map(|a| self.to_agents.get(a.index())) {
            let _ = ipc::notify(nt);
        }
        Ok(())
    }

    fn announce(&mut self) -> Result<(), IpcError> {
        ipc::notify(&self.to_orchestrator)
    }
}
