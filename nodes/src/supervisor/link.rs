//! The supervisor's link over iceoryx2: its ports, on the wire's node runtime.

use std::time::Duration;

use shared_types::AgentId;
use wire::ipc::{self, Access, Endpoint, IpcError, Notifier, Publisher};
use wire::msg::{AgentMsg, DirectiveBatch, FleetCommand, Setup};
use wire::node::{dead_agents, drain_plans, Inbox, Node, WakeId, Woken};
use wire::process::Leave;

use super::protocol::{Link, Mailbox};

pub struct ShmLink {
    node: Node,
    cmd: Inbox<FleetCommand>,
    setup: Inbox<Setup>,
    plans: Vec<Option<Inbox<AgentMsg>>>,
    directives: Publisher<DirectiveBatch>,
    to_orchestrator: Notifier,
    to_agents: Vec<Notifier>,
}

impl ShmLink {
    pub fn open(node: Node) -> Result<Self, IpcError> {
        let n = node.size.agents;
        let o = Access::Open;
        let id = usize::from(WakeId(node.role));
        let nd = &node.node;
        let mut plans = Vec::with_capacity(n);
        let mut to_agents = Vec::with_capacity(n);
        for j in 0..n {
            let a = AgentId(j as u16);
            let sub = ipc::subscriber(&ipc::plan(nd, a, n, o)?)?;
            plans.push(Some(Inbox::new(sub, Some(a))));
            to_agents.push(ipc::notifier(
                &ipc::event(nd, Endpoint::WakeAgent(a), n, o)?,
                id,
            )?);
        }
        Ok(Self {
            cmd: Inbox::new(ipc::subscriber(&ipc::command(nd, n, o)?)?, None),
            setup: Inbox::new(ipc::subscriber(&ipc::setup(nd, n, o)?)?, None),
            plans,
            directives: ipc::publisher(&ipc::directives(nd, n, o)?)?,
            to_orchestrator: ipc::notifier(&ipc::event(nd, Endpoint::WakeOrchestrator, n, o)?, id)?,
            to_agents,
            node,
        })
    }
}

impl Link for ShmLink {
    fn pump(&mut self, timeout: Duration, mail: &mut Mailbox) -> Result<(), Leave> {
        let w = self.node.wait(timeout)?;
        let (woken, ready) = (w.woken, w.ready_ns);
        let size = mail.size;
        let mut invalid = 0;
        self.cmd
            .drain(size, ready, &mut invalid, |c, _| mail.on_command(c));
        self.setup
            .drain(size, ready, &mut invalid, |s, _| mail.on_setup(s));
        drain_plans(
            &mut self.plans,
            woken,
            size,
            ready,
            &mut invalid,
            |j, m, l| mail.on_plan(j, m, l),
        );
        mail.invalid += invalid;
        Ok(())
    }

    fn drain_plans(&mut self, mail: &mut Mailbox) {
        let (size, ready) = (mail.size, self.node.ready_ns);
        let mut invalid = 0;
        drain_plans(
            &mut self.plans,
            Woken::All,
            size,
            ready,
            &mut invalid,
            |j, m, l| mail.on_plan(j, m, l),
        );
        mail.invalid += invalid;
    }

    fn publish(
        &mut self,
        fill: &mut dyn FnMut(&mut DirectiveBatch),
        wake_agents: bool,
    ) -> Result<(), IpcError> {
        ipc::send_in_place(&self.directives, |b| {
            fill(b);
            b.stamp_ns = wire::monotonic_ns();
        })?;
        let _ = ipc::notify(&self.to_orchestrator);
        if wake_agents {
            for nt in &self.to_agents {
                let _ = ipc::notify(nt);
            }
        }
        Ok(())
    }

    fn dead_agents(&self) -> Option<Vec<AgentId>> {
        dead_agents(&self.node.cfg, self.node.size.agents)
    }

    fn clock(&self) -> fn() -> u64 {
        wire::monotonic_ns
    }
}
