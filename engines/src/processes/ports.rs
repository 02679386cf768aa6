//! The orchestrator's ports: it creates every service of a run (with the
//! service table's limits) and keeps the factories until the end, so that no
//! service disappears while a child restarts a port.

use shared_types::AgentId;
use wire::ipc::{self, Access, Endpoint, Event, Notifier, PubSub, Publisher};
use wire::msg::{AgentMsg, DirectiveBatch, FleetCommand, Setup};
use wire::node::{Inbox, Role, WakeId, Waker};

pub struct Ports {
    pub cmd: Publisher<FleetCommand>,
    pub setup: Publisher<Setup>,
    pub directives: Inbox<DirectiveBatch>,
    pub plans: Vec<Option<Inbox<AgentMsg>>>,
    pub waker: Waker,
    pub to_supervisor: Notifier,
    pub to_agents: Vec<Notifier>,
    /// `--inject garbage`: a second publisher on `directives` and on agent 1's
    /// plan service, sending bad messages as if it were them.
    pub spare: Option<(Publisher<DirectiveBatch>, Publisher<AgentMsg>)>,
    _factories: Factories,
}

struct Factories {
    _cmd: PubSub<FleetCommand>,
    _setup: PubSub<Setup>,
    _directives: PubSub<DirectiveBatch>,
    _plans: Vec<PubSub<AgentMsg>>,
    _events: Vec<Event>,
}

impl Ports {
    /// Creates every service of a run of `n` agents and the orchestrator's
    /// ports (`spare`: for `--inject garbage`; `bridged`: for a bridge).
    pub fn create(
        node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
        n: usize,
        spare: bool,
        bridged: bool,
    ) -> Result<Self, ipc::IpcError> {
        // A bridge to other hosts opens two more nodes and a port more.
        let c = if bridged {
            Access::CreateWithSpare
        } else {
            Access::Create
        };
        let cs = if spare { Access::CreateWithSpare } else { c };
        let id = usize::from(WakeId(Role::Orchestrator));
        let cmd_f = ipc::command(node, n, c)?;
        let setup_f = ipc::setup(node, n, c)?;
        let dir_f = ipc::directives(node, n, cs)?;
        let mut plan_f = Vec::with_capacity(n);
        let mut plans = Vec::with_capacity(n);
        let mut events = Vec::with_capacity(n + 2);
        let mut to_agents = Vec::with_capacity(n);
        for j in 0..n {
            let a = AgentId(j as u16);
            let f = ipc::plan(node, a, n, if j == 0 { cs } else { c })?;
            plans.push(Some(Inbox::new(ipc::subscriber(&f)?, Some(a))));
            plan_f.push(f);
            let e = ipc::event(node, Endpoint::WakeAgent(a), n, c)?;
            to_agents.push(ipc::notifier(&e, id)?);
            events.push(e);
        }
        let wake_f = ipc::event(node, Endpoint::WakeOrchestrator, n, c)?;
        let sup_f = ipc::event(node, Endpoint::WakeSupervisor, n, c)?;
        let spare = if spare {
            Some((ipc::publisher(&dir_f)?, ipc::publisher(&plan_f[0])?))
        } else {
            None
        };
        let ports = Self {
            spare,
            cmd: ipc::publisher(&cmd_f)?,
            setup: ipc::publisher(&setup_f)?,
            directives: Inbox::new(ipc::subscriber(&dir_f)?, None),
            plans,
            waker: Waker::new(ipc::listener(&wake_f)?),
            to_supervisor: ipc::notifier(&sup_f, id)?,
            to_agents,
            _factories: Factories {
                _cmd: cmd_f,
                _setup: setup_f,
                _directives: dir_f,
                _plans: plan_f,
                _events: {
                    events.push(wake_f);
                    events.push(sup_f);
                    events
                },
            },
        };
        Ok(ports)
    }
}
