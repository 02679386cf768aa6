//! What the supervisor tells one agent at an update: scheduling permission,
//! priority, higher-priority neighbours and collision conflicts.

#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;
use zerocopy::{FromBytes, Immutable, IntoBytes, KnownLayout};

use crate::fixed::FixedVec;
use crate::geometry::Vec2;
use crate::ids::{AgentId, ResourceId};
use crate::line::StraightLine;
use crate::{MAX_AGENTS, MAX_BODIES, MAX_CANDIDATES, MAX_CONFLICTS, MAX_NEIGHBOURS};

crate::fixed_slots!(#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))] ConflictSlots: [Conflict; MAX_CONFLICTS]);
crate::fixed_slots!(#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))] HpSlots: [HpEntry; MAX_NEIGHBOURS]);
crate::fixed_slots!(#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))] BodySlots: [Vec2; MAX_BODIES]);
crate::fixed_slots!(#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))] DirectiveSlots: [Directive; MAX_AGENTS]);

/// A collision conflict `C_ijb = (j, b, I_ij, cd_ij)`: when going to `resource`, the
/// agent's initial guess comes within `d_safe` of `other`'s guess during
/// `[from_s, to_s]`; `guess` is `other`'s guess (to its presumed resource), whose
/// part over the interval is what constraint (20) keeps clear of.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable)]
#[repr(C)]
pub struct Conflict {
    pub other: AgentId,
    pub resource: ResourceId,
    pub reserved: u8,
    /// Conflict degree `cd_ij` (>= 1).
    pub degree: u32,
    pub from_s: f64,
    pub to_s: f64,
    pub guess: StraightLine,
}

/// A higher-priority neighbour `j in HP_i`, with the resource it currently heads to
/// (`cr_jk`) and its processing time there, for the fictive wait (12).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable)]
#[repr(C)]
pub struct HpEntry {
    pub agent: AgentId,
    pub resource: ResourceId,
    pub reserved: [u8; 5],
    pub opt_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable)]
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
    /// Neighbours that did not fit in `hp` (the nearest are kept).
    pub hp_dropped: u16,
    /// Bodies that did not fit in `bodies` (the nearest are kept).
    pub bodies_dropped: u16,
    /// 1 when the supervisor sees the agent stalled: no closer to its goal
    /// for a while (docs/liveness.md).
    pub stalled: u8,
    /// A [`Yield`] as an integer: why the agent gives way this update (0: it
    /// does not, it plans to its resource).
    pub yielding: u8,
    pub reserved: [u8; 10],
    pub cycle: u64,
    /// Update time `tau_k`, s.
    pub tau_s: f64,
    /// Individual performance `IP_i` (4).
    pub ip: f64,
    /// The resource the agent heads to now (`cr_{i(k-1)}`).
    pub current_resource: ResourceId,
    /// The supervisor's presumed resource `cr~_i`.
    pub presumed_resource: ResourceId,
    pub reserved_2: [u8; 6],
    /// Duration of the initial guess to each candidate (same order as the spec's
    /// candidates), after the resource-deadlock rule (10); 0 when not considered.
    pub guess_duration_s: [f64; MAX_CANDIDATES],
    /// Distance to the nearest higher-priority neighbour that did not fit in
    /// `hp`, m (infinite when none was dropped): the safety gate stops the agent
    /// when it is close enough to matter (docs/safety.md).
    pub hp_dropped_nearest_m: f64,
    /// Same for `bodies`.
    pub bodies_dropped_nearest_m: f64,
    /// Where a yielding agent plans to instead of its resource: a point back
    /// along the way it came (meaningful only when `yielding != 0`).
    pub yield_goal: Vec2,
    pub hp: FixedVec<HpEntry, MAX_NEIGHBOURS>,
    pub conflicts: FixedVec<Conflict, MAX_CONFLICTS>,
    /// Where every other agent on the floor (navigating or dead) within the
    /// stopping reach is at `tau_k`, nearest first: the safe backup of each of
    /// them is to stop there, so every plan keeps `d_safe` from these points over
    /// the executed period (docs/safety.md, the stop-safe rule).
    pub bodies: FixedVec<Vec2, MAX_BODIES>,
}

impl Default for Directive {
    fn default() -> Self {
        Self {
            agent: AgentId::default(),
            sch: 0,
            active: 0,
            rank: 0,
            conflicts_dropped: 0,
            hp_dropped: 0,
            bodies_dropped: 0,
            stalled: 0,
            yielding: 0,
            reserved: [0; 10],
            cycle: 0,
            tau_s: 0.0,
            ip: 0.0,
            current_resource: ResourceId::default(),
            presumed_resource: ResourceId::default(),
            reserved_2: [0; 6],
            guess_duration_s: [0.0; MAX_CANDIDATES],
            hp_dropped_nearest_m: f64::INFINITY,
            bodies_dropped_nearest_m: f64::INFINITY,
            yield_goal: Vec2::ZERO,
            hp: FixedVec::default(),
            conflicts: FixedVec::default(),
            bodies: FixedVec::default(),
        }
    }
}

impl Directive {
    pub fn may_schedule(&self) -> bool {
        self.sch != 0
    }

    /// Why the agent gives way this update, if it does.
    pub fn yields(&self) -> Option<Yield> {
        Yield::from_u8(self.yielding)
    }
}

/// Why the supervisor has an agent give way (back along the way it came, to
/// [`Directive::yield_goal`]) instead of planning to its resource: the
/// liveness rule of docs/liveness.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[repr(u8)]
pub enum Yield {
    /// It is the chosen agent of a deadlock: stalled agents waiting for one
    /// another in a cycle.
    Deadlock = 1,
    /// An agent giving way backs towards it: it makes room in turn.
    Cascade = 2,
    /// It is stalled with nothing ahead of it but agents at rest (dead or
    /// parked).
    DeadAgent = 3,
    /// It is stalled with nothing ahead of it at all (its planner finds no
    /// way on): backing off gives it another start.
    Stuck = 4,
    /// Its way crosses a one-way passage that others cross the other way: it
    /// waits beside the passage's mouth until the passage is its way's.
    Passage = 5,
}

impl Yield {
    pub const ALL: [Yield; 5] = [
        Yield::Deadlock,
        Yield::Cascade,
        Yield::DeadAgent,
        Yield::Stuck,
        Yield::Passage,
    ];

    /// The value of a directive's `yielding` (0 and unknown values: none).
    pub fn from_u8(v: u8) -> Option<Yield> {
        Yield::ALL.into_iter().find(|y| *y as u8 == v)
    }

    pub fn name(self) -> &'static str {
        match self {
            Yield::Deadlock => "deadlock",
            Yield::Cascade => "cascade",
            Yield::DeadAgent => "dead_agent",
            Yield::Stuck => "stuck",
            Yield::Passage => "passage",
        }
    }
}
