//! An agent's state at an update time, as the supervisor sees it.

#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;
use zerocopy::{FromBytes, Immutable, IntoBytes, KnownLayout};

use crate::geometry::Vec2;
use crate::ids::{AgentId, ResourceId};
use crate::world::JobSpec;

#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable)]
#[repr(C)]
pub struct AgentState {
    pub agent: AgentId,
    /// 1 when navigating (released, not arrived, not failed).
    pub active: u8,
    /// 1 once the agent reached its resource input.
    pub arrived: u8,
    /// The resource the agent heads to (`cr_{i(k-1)}`).
    pub resource: ResourceId,
    pub reserved: [u8; 3],
    pub cycle: u64,
    pub position: Vec2,
    pub velocity: Vec2,
}

impl AgentState {
    /// Before its first update: where its spec starts it, not navigating,
    /// heading to its first candidate. The one initial state of every part of
    /// the runtime (the agent core, the supervisor's and the orchestrator's
    /// view of an agent not heard from yet).
    pub fn initial(spec: &JobSpec) -> Self {
        Self {
            agent: spec.agent,
            resource: spec
                .candidates
                .as_slice()
                .first()
                .copied()
                .unwrap_or_default(),
            position: spec.start,
            ..Default::default()
        }
    }

    pub fn is_active(&self) -> bool {
        self.active != 0
    }
}
