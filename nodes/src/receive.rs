//! The receive side every protocol of this crate runs on: [`Receive`], with
//! its iceoryx2 implementation [`ShmReceiver`] (the node runtime's inboxes);
//! the protocols' tests implement it with a script.

use std::time::Duration;

use shared_types::AgentId;
use wire::ipc::{self, Access, IpcError};
use wire::node::{dead_agents, Deliver, Inbox, Inboxes, Node};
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
    /// The agents whose processes are dead (`None`: cannot tell now).
    fn dead_agents(&self) -> Option<Vec<AgentId>>;
    /// The monotonic clock the deadlines are on.
    fn clock(&self) -> fn() -> u64;
}

/// A child's receive side over iceoryx2.
pub struct ShmReceiver {
    pub node: Node,
    inboxes: Inboxes,
}

impl ShmReceiver {
    /// Opens the command, setup and (`directives`) batch services and the
    /// plan service of every agent but `me`.
    pub fn open(node: Node, directives: bool, me: Option<AgentId>) -> Result<Self, IpcError> {
        let n = node.size.agents;
        let o = Access::Open;
        let nd = &node.node;
        let mut plans = Vec::with_capacity(n);
        for j in 0..n {
            let a = AgentId(j as u16);
            plans.push(if Some(a) == me {
                None
            } else {
                Some(Inbox::new(
                    ipc::subscriber(&ipc::plan(nd, a, n, o)?)?,
                    Some(a),
                ))
            });
        }
        let directives = if directives {
            Some(Inbox::new(
                ipc::subscriber(&ipc::directives(nd, n, o)?)?,
                None,
            ))
        } else {
            None
        };
        let inboxes = Inboxes {
            cmd: Inbox::new(ipc::subscriber(&ipc::command(nd, n, o)?)?, None),
            setup: Inbox::new(ipc::subscriber(&ipc::setup(nd, n, o)?)?, None),
            directives,
            plans,
        };
        Ok(Self { node, inboxes })
    }
}

impl Receive for ShmReceiver {
    fn pump<D: Deliver>(&mut self, timeout: Duration, to: &mut D) -> Result<(), Leave> {
        self.inboxes.pump(&mut self.node, timeout, to)
    }

    fn drain_plans<D: Deliver>(&mut self, to: &mut D) {
        self.inboxes.drain_plans(self.node.ready_ns, to);
    }

    fn dead_agents(&self) -> Option<Vec<AgentId>> {
        dead_agents(&self.node.cfg, self.node.size.agents)
    }

    fn clock(&self) -> fn() -> u64 {
        wire::monotonic_ns
    }
}
