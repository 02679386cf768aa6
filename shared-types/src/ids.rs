//! Validated newtype ids. Agents and resources are numbered from 0 inside the
//! runtime; reports show them from 1, as the paper does (`A1`, `R1`).

use std::fmt;
use zerocopy::{FromBytes, Immutable, IntoBytes, KnownLayout};

#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;

crate::fixed_slots!(#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))] AgentIdSlots: [AgentId; crate::MAX_AGENTS]);

/// An AGV, 0-based.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable)]
#[repr(C)]
pub struct AgentId(pub u16);

/// A resource (machine), 0-based.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable)]
#[repr(C)]
pub struct ResourceId(pub u8);

impl AgentId {
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

impl ResourceId {
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

impl fmt::Display for AgentId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "A{}", self.0 as u32 + 1)
    }
}

impl fmt::Display for ResourceId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "R{}", self.0 as u32 + 1)
    }
}
