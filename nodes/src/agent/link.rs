//! The agent's link over iceoryx2: its ports, on the wire's node runtime.

use std::time::Duration;

use shared_types::AgentId;
use wire::ipc::{self, Access, Endpoint, IpcError, Notifier, Publisher};
use wire::msg::{AgentMsg, DirectiveBatch, FleetCommand, Setup};
use wire::node::{drain_plans, Inbox, Node, Role, WakeId};
use wire::process::Leave;

use super::protocol::{Link, Mailbox, Wake};

pub struct ShmLink {
    node: Node,
    cmd: Inbox<FleetCommand>,
    setup: Inbox<Setup>,
    directives: Inbox<DirectiveBatch>,
    /// The plan services of the other agents (None: this agent's own).
    plans: Vec<Option<Inbox<AgentMsg>>>,
    plan: Publisher<AgentMsg>,
    to_orchestrator: Notifier,
    to_supervisor: Notifier,
    to_agents: Vec<Option<Notifier>>,
}

impl ShmLink {
    pub fn open(node: Node) -> Result<Self, IpcError> {
        let Role::Agent(me) = node.role else {
            return Err(IpcError::Port {
                what: "the agent link",
                reason: format!("opened by {:?}", node.role),
            });
        };
        let n = node.size.agents;
        let o = Access::Open;
        let id = usize::from(WakeId(node.role));
        let nd = &node.node;
        let mut plans = Vec::with_capacity(n);
        let mut to_agents = Vec::with_capacity(n);
        let mut plan = None;
        for j in 0..n {
            let a = AgentId(j as u16);
            let svc = ipc::plan(nd, a, n, o)?;
            let ev = ipc::event(nd, Endpoint::WakeAgent(a), n, o)?;
            if a == me {
                plan = Some(ipc::publisher(&svc)?);
                plans.push(None);
                to_agents.push(None);
            } else {
                plans.push(Some(Inbox::new(ipc::subscriber(&svc)?, Some(a))));
                to_agents.push(Some(ipc::notifier(&ev, id)?));
            }
        }
        let plan = plan.ok_or(IpcError::Port {
            what: "own plan service",
            reason: "missing".into(),
        })?;
        Ok(Self {
            cmd: Inbox::new(ipc::subscriber(&ipc::command(nd, n, o)?)?, None),
            setup: Inbox::new(ipc::subscriber(&ipc::setup(nd, n, o)?)?, None),
            directives: Inbox::new(ipc::subscriber(&ipc::directives(nd, n, o)?)?, None),
            plans,
            plan,
            to_orchestrator: ipc::notifier(&ipc::event(nd, Endpoint::WakeOrchestrator, n, o)?, id)?,
            to_supervisor: ipc::notifier(&ipc::event(nd, Endpoint::WakeSupervisor, n, o)?, id)?,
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
            .drain(size, ready, &mut invalid, |c, l| mail.on_command(c, l));
        self.setup
            .drain(size, ready, &mut invalid, |s, _| mail.on_setup(s));
        self.directives
            .drain(size, ready, &mut invalid, |b, l| mail.on_batch(b, l));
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
            wire::node::Woken::All,
            size,
            ready,
            &mut invalid,
            |j, m, l| mail.on_plan(j, m, l),
        );
        mail.invalid += invalid;
    }

    fn publish(&mut self, mut m: AgentMsg, wake: Wake<'_>) -> Result<(), IpcError> {
        m.stamp_ns = wire::monotonic_ns();
        ipc::send(&self.plan, m)?;
        // A lost wake-up costs at most one poll period.
        match wake {
            Wake::Orchestrator => {
                let _ = ipc::notify(&self.to_orchestrator);
            }
            Wake::Supervisor => {
                let _ = ipc::notify(&self.to_supervisor);
            }
            Wake::Agents(list) => {
                for j in list {
                    if let Some(Some(nt)) = self.to_agents.get(j.index()) {
                        let _ = ipc::notify(nt);
                    }
                }
            }
        }
        Ok(())
    }

    fn clock(&self) -> fn() -> u64 {
        wire::monotonic_ns
    }
}
