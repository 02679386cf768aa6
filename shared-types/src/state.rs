//! An agent's state at an update time, as the supervisor sees it.

#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;

use crate::geometry::Vec2;
use crate::ids::{AgentId, ResourceId};

#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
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
    pub fn is_active(&self) -> bool {
        self.active != 0
    }
}
