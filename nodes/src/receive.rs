//! The receive side every protocol of this crate runs on: [`Receive`], with
//! its iceoryx2 implementation [`ShmReceiver`] (the node runtime's inboxes);
//! the protocols' tests implement it with a script.

use std::time::Duration;

use shared_types::AgentId;
use wire::ipc::{self, Access, IpcError};
use wire::node::{Deliver, Inbox, Inboxes, Node};
use wire::process::Leave;

/// How long a wait lasts at most before a child checks its parent, signals
/// and every subscriber again.
pub const POLL: Duration = Duration::from_millis(100);

/// Pumps until `take(mail)` gives a value (the setup, the next tick); `Err`
/// when `stopped(mail)` (a stop command) or the process must leave.
pub fn next<R: Receive, D: Deliver, T>(
    rx: &mut R,
    mail: &mut D,
    stopped: impl Fn(&D) -> bool,
    mut take: impl FnMut(&mut D) -> Option<T>,
) -> Result<T, Leave> {
    loop {
        if stopped(mail) {
            return Err(Leave::Stop);
        }
        if let Some(t) = take(mail) {
            return Ok(t);
        }
        rx.pump(POLL, mail)?;
    }
}

/// What a protocol receives, and on which clock.
pub trait Receive {
    /// Sleeps until a wake-up or `timeout`, then delivers every admitted
    /// message to `to`; `Err`: the process must leave.
    fn pump<D: Deliver>(&mut self, timeout: Duration, to: &mut D) -> Result<(), Leave>;
    /// Delivers whatever the awaited plan services hold now, without waiting.
    fn drain_plans<D: Deliver>(&mut self, to: &mut D);
    /// The plan services a wait that names no agent (a timeout: a wake-up may
    /// have been lost) drains from now on: `peers`' (agents; none between
    /// the waits for neighbours).
    fn awaiting(&mut self, _peers: &[AgentId]) {}
    /// The monotonic clock the deadlines are on.
    fn clock(&self) -> fn() -> u64;
    /// The setup is in: every process of the run exists from now on, so one
    /// that is gone is dead.
    fn configured(&mut self) {}
    /// Subscribes to agent `peer`'s plans if not yet (agents only); `true`:
    /// subscribed now (what the peer sent before is not here unless it hands
    /// over its history: a poke). Scripted receivers deliver everything.
    fn listen(&mut self, _peer: AgentId) -> Result<bool, IpcError> {
        Ok(false)
    }
}

/// How often an agent asks whether the supervisor's process lives (an agent
/// that nobody tells of its death stops by itself).
pub const SUPERVISOR_CHECK_EVERY: Duration = Duration::from_secs(1);

/// A child's receive side over iceoryx2.
pub struct ShmReceiver {
    pub node: Node,
    inboxes: Inboxes,
    /// Agents: the supervisor's pid, to check it lives.
    supervisor_pid: Option<u32>,
    /// Agents, once configured: when the supervisor was last checked, ns.
    supervisor_checked_ns: Option<u64>,
}

impl ShmReceiver {
    /// Opens the command and setup services and, for agent `me`, the batch
    /// service; the plan services of other agents are opened as they come near
    /// ([`Receive::listen`]). The supervisor, `None`, needs neither: the tick
    /// carries every state. An agent checks once a second, once configured,
    /// that the process `supervisor_pid` lives.
    pub fn open(
        node: Node,
        me: Option<AgentId>,
        supervisor_pid: Option<u32>,
    ) -> Result<Self, IpcError> {
        let n = node.size.agents;
        let o = Access::Open;
        let nd = &node.node;
        let mut plans = Vec::new();
        let mut directives = None;
        if me.is_some() {
            plans = (0..n).map(|_| None).collect();
            directives = Some(Inbox::new(
                ipc::subscriber(&ipc::directives(nd, n, o)?)?,
                None,
            ));
        }
        let inboxes = Inboxes {
            cmd: Inbox::new(ipc::subscriber(&ipc::command(nd, n, o)?)?, None),
            setup: Inbox::new(ipc::subscriber(&ipc::setup(nd, n, o)?)?, None),
            directives,
            plans,
            // An agent waits on no plan service until it awaits its neighbours.
            awaited: me.map(|_| Vec::new()),
        };
        Ok(Self {
            node,
            inboxes,
            supervisor_pid,
            supervisor_checked_ns: None,
        })
    }
}

impl Receive for ShmReceiver {
    fn pump<D: Deliver>(&mut self, timeout: Duration, to: &mut D) -> Result<(), Leave> {
        self.inboxes.pump(&mut self.node, timeout, to)?;
        if let Some(at) = self.supervisor_checked_ns {
            let now = wire::monotonic_ns();
            if now.saturating_sub(at) >= SUPERVISOR_CHECK_EVERY.as_nanos() as u64 {
                self.supervisor_checked_ns = Some(now);
                if self
                    .supervisor_pid
                    .is_some_and(|p| !wire::process::alive(p))
                {
                    eprintln!(
                        "{}: the supervisor is dead (its process is gone): stopping",
                        self.node.role.node_name()
                    );
                    return Err(Leave::SupervisorGone);
                }
            }
        }
        Ok(())
    }

    fn configured(&mut self) {
        if matches!(self.node.role, wire::node::Role::Agent(_)) {
            self.supervisor_checked_ns = Some(wire::monotonic_ns());
        }
    }

    fn listen(&mut self, peer: AgentId) -> Result<bool, IpcError> {
        let me = match self.node.role {
            wire::node::Role::Agent(a) => a,
            _ => return Ok(false),
        };
        let n = self.node.size.agents;
        match self.inboxes.plans.get_mut(peer.index()) {
            Some(slot @ None) if peer != me => {
                let s = ipc::subscriber(&ipc::plan(&self.node.node, peer, n, Access::Open)?)?;
                *slot = Some(Inbox::new(s, Some(peer)));
                Ok(true)
            }
            _ => Ok(false),
        }
    }

    fn drain_plans<D: Deliver>(&mut self, to: &mut D) {
        self.inboxes.drain_plans(self.node.ready_ns, to);
    }

    fn awaiting(&mut self, peers: &[AgentId]) {
        self.inboxes.awaiting(peers.iter().map(|p| p.index()));
    }

    fn clock(&self) -> fn() -> u64 {
        wire::monotonic_ns
    }
}
