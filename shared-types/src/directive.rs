//! What the supervisor tells one agent at an update: scheduling permission,
//! priority, higher-priority neighbours and collision conflicts.

use iceoryx2::prelude::ZeroCopySend;

use crate::fixed::FixedVec;
use crate::ids::{AgentId, ResourceId};
use crate::line::StraightLine;
use crate::{MAX_CANDIDATES, MAX_CONFLICTS, MAX_NEIGHBOURS};

/// A collision conflict `C_ijb = (j, b, I_ij, cd_ij)`: when going to `resource`, the
/// agent's initial guess comes within `d_safe` of `other`'s guess during
/// `[from_s, to_s]`; `guess` is `other`'s guess (to its presumed resource), whose
/// part over the interval is what constraint (20) keeps clear of.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Conflict {
    pub other: AgentId,
    pub resource: ResourceId,
    /// Conflict degree `cd_ij` (>= 1).
    pub degree: u32,
    pub from_s: f64,
    pub to_s: f64,
    pub guess: StraightLine,
}

/// A higher-priority neighbour `j in HP_i`, with the resource it currently heads to
/// (`cr_jk`) and its processing time there, for the fictive wait (12).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct HpEntry {
    pub agent: AgentId,
    pub resource: ResourceId,
    pub opt_s: f64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Directive {
    pub agent: AgentId,
    /// 1 when the agent may choose its resource at this update (`sch_i`).
    pub sch: u8,
    /// 1 when the agent is navigating (released and not yet arrived).
    pub active: u8,
    /// Position in the priority order, 0 = highest.
    pub rank: u16,
    /// Conflicts that did not fit in `conflicts` (reported, not sent).
    pub conflicts_dropped: u16,
    /// Neighbours that did not fit in `hp`.
    pub hp_dropped: u16,
    pub cycle: u64,
    /// Update time `tau_k`, s.
    pub tau_s: f64,
    /// Individual performance `IP_i` (4).
    pub ip: f64,
    /// The resource the agent heads to now (`cr_{i(k-1)}`).
    pub current_resource: ResourceId,
    /// The supervisor's presumed resource `cr~_i`.
    pub presumed_resource: ResourceId,
    /// Duration of the initial guess to each candidate (same order as the spec's
    /// candidates), after the resource-deadlock rule (10); 0 when not considered.
    pub guess_duration_s: [f64; MAX_CANDIDATES],
    pub hp: FixedVec<HpEntry, MAX_NEIGHBOURS>,
    pub conflicts: FixedVec<Conflict, MAX_CONFLICTS>,
}

impl Directive {
    pub fn may_schedule(&self) -> bool {
        self.sch != 0
    }
}
