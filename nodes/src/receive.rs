//! The receive side every protocol of this crate runs on: [`Receive`], with
//! its iceoryx2 implementation [`ShmReceiver`] (the node runtime's inboxes);
//! the protocols' tests implement it with a script.

use std::time::Duration;

use shared_types::AgentId;
use wire::ipc::{self, Access, IpcError};
use wire::node::{supervisor_dead, Deliver, Inbox, Inboxes, Node};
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
    /// Delivers whatever every plan service holds now, without waiting.
    fn drain_plans<D: Deliver>(&mut self, to: &mut D);
    /// The monotonic clock the deadlines are on.
    fn clock(&self) -> fn() -> u64;
    /// The setup is in: every process of the run exists from now on, so one
    /// that is gone is dead.
    fn configured(&mut self) {}
}

/// How often an agent asks iceoryx2's node list whether the supervisor lives
/// (an agent that nobody tells of its death stops by itself).
pub const SUPERVISOR_CHECK_EVERY: Duration = Duration::from_secs(1);

/// A child's receive side over iceoryx2.
pub struct ShmReceiver {
    pub node: Node,
    inboxes: Inboxes,
    /// Agents, once configured: when the supervisor was last checked, ns.
    supervisor_checked_ns: Option<u64>,
}

impl ShmReceiver {
    /// Opens the command and setup services and, for agent `me`, the batch
    /// service and the plan service of every other agent (the supervisor,
    /// `None`, needs neither: the tick carries every state).
    pub fn open(node: Node, me: Option<AgentId>) -> Result<Self, IpcError> {
        let n = node.size.agents;
        let o = Access::Open;
        let nd = &node.node;
        let mut plans = Vec::with_capacity(n);
        let mut directives = None;
        if let Some(me) = me {
            for j in 0..n {
                let a = AgentId(j as u16);
                plans.push(if a == me {
                    None
                } else {
                    Some(Inbox::new(
                        ipc::subscriber(&ipc::plan(nd, a, n, o)?)?,
                        Some(a),
                    ))
                });
            }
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
        };
        Ok(Self {
            node,
            inboxes,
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
                if supervisor_dead(&self.node.cfg) {
                    eprintln!(
                        "{}: the supervisor is dead (node list): stopping",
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

    fn drain_plans<D: Deliver>(&mut self, to: &mut D) {
        self.inboxes.drain_plans(self.node.ready_ns, to);
    }

    fn clock(&self) -> fn() -> u64 {
        wire::monotonic_ns
    }
}
