//! The floor, the job specs M.O.R.M. hands out, and the planning parameters every
//! agent and the supervisor share.

#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;
use zerocopy::{FromBytes, Immutable, IntoBytes, KnownLayout};

use crate::fixed::FixedVec;
use crate::geometry::Vec2;
use crate::ids::{AgentId, ResourceId};
use crate::{MAX_AGENTS, MAX_CANDIDATES, MAX_OBSTACLES, MAX_PASSAGES, MAX_RESOURCES};

crate::fixed_slots!(#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))] CandidateSlots: [ResourceId; MAX_CANDIDATES]);
crate::fixed_slots!(#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))] ResourceSlots: [ResourceSite; MAX_RESOURCES]);
crate::fixed_slots!(#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))] ObstacleSlots: [Obstacle; MAX_OBSTACLES]);
crate::fixed_slots!(#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))] PassageSlots: [Passage; MAX_PASSAGES]);
crate::fixed_slots!(#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))] JobSpecSlots: [JobSpec; MAX_AGENTS]);

/// A resource (machine): arriving agents end at its input (queue), leaving agents
/// start at its output.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable)]
#[repr(C)]
pub struct ResourceSite {
    pub id: ResourceId,
    pub reserved: [u8; 7],
    pub input: Vec2,
    pub output: Vec2,
}

/// A disc obstacle; `radius_m` already includes the robot's size.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable)]
#[repr(C)]
pub struct Obstacle {
    pub center: Vec2,
    pub radius_m: f64,
}

/// A one-way passage (a corridor, a door): a rectangle that agents cross
/// along its longer side, one direction at a time (docs/liveness.md).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable)]
#[repr(C)]
pub struct Passage {
    pub min: Vec2,
    pub max: Vec2,
}

impl Passage {
    /// Along x (0) or y (1): its longer side.
    pub fn axis(&self) -> usize {
        usize::from(self.max.y - self.min.y > self.max.x - self.min.x)
    }

    pub fn contains(&self, q: Vec2) -> bool {
        q.x >= self.min.x && q.x <= self.max.x && q.y >= self.min.y && q.y <= self.max.y
    }
}

/// One agent's production spec for its single operation (given by M.O.R.M.).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable)]
#[repr(C)]
pub struct JobSpec {
    pub agent: AgentId,
    pub reserved: [u8; 6],
    /// Start position `p_{i,init}`.
    pub start: Vec2,
    /// Release time `T_{i,init}`, s.
    pub t_init_s: f64,
    /// Operation due date `odd`, s.
    pub due_s: f64,
    /// Candidate resources `R_nl`.
    pub candidates: FixedVec<ResourceId, MAX_CANDIDATES>,
    pub reserved_2: [u8; 4],
    /// Processing time `opt` at each candidate, s (same order as `candidates`).
    pub opt_s: [f64; MAX_CANDIDATES],
}

impl JobSpec {
    /// Processing time at `r`, if `r` is a candidate.
    pub fn opt_at(&self, r: ResourceId) -> Option<f64> {
        self.candidates
            .iter()
            .position(|&c| c == r)
            .map(|k| self.opt_s[k])
    }
}

/// Parameters of the method shared by supervisor and agents.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable)]
#[repr(C)]
pub struct PlanningParams {
    /// Update period `T_c`, s.
    pub t_c_s: f64,
    /// Guaranteed horizon `T_p` of (22)-(23), s (`T_p > T_c`).
    pub t_p_s: f64,
    /// Speed bound `v_max`, m/s.
    pub v_max_mps: f64,
    /// Safety distance `d_safe`, m.
    pub d_safe_m: f64,
    /// Presumed-trajectory vicinity `xi`, m.
    pub xi_m: f64,
    /// Communication range `R_com`, m.
    pub r_com_m: f64,
    /// Floor bounds (for the search space), m.
    pub floor_min: Vec2,
    pub floor_max: Vec2,
    /// Control points per trajectory.
    pub n_control_points: u32,
    /// 1: the supervisor detects collision conflicts globally (the paper's
    /// anticipation); 0: no global detection (the comparison of §V.C).
    pub anticipation: u32,
    pub reserved: u32,
    pub reserved_2: u32,
    /// An agent overtakes another in the priority order only when its `IP`
    /// exceeds the other's by this much (0: the paper's plain order).
    pub priority_hysteresis: f64,
    /// An agent with a scheduling permission leaves its resource only for one whose
    /// completion time (11) is lower by more than this, s (0: the paper's argmin).
    pub switch_margin_s: f64,
}

impl Default for PlanningParams {
    fn default() -> Self {
        Self {
            t_c_s: 0.5,
            t_p_s: 1.0,
            v_max_mps: 1.5,
            d_safe_m: 1.0,
            xi_m: 0.25,
            r_com_m: 5.0,
            floor_min: Vec2::new(0.0, 0.0),
            floor_max: Vec2::new(30.0, 33.0),
            n_control_points: 10,
            anticipation: 1,
            reserved: 0,
            reserved_2: 0,
            priority_hysteresis: 0.15,
            switch_margin_s: 0.5,
        }
    }
}

impl PlanningParams {
    /// The resource-deadlock spacing `delta` of (10) (reading: `d_safe / v_max`).
    pub fn deadlock_gap_s(&self) -> f64 {
        self.d_safe_m / self.v_max_mps
    }

    /// The smallest `R_com` for which agents out of range cannot meet within `T_p`
    /// (algorithm.md §5): `2 v_max T_p + d_safe + 2 xi`.
    pub fn min_safe_r_com_m(&self) -> f64 {
        2.0 * self.v_max_mps * self.t_p_s + self.d_safe_m + 2.0 * self.xi_m
    }

    /// How far a moving agent can be from one at rest and still come within
    /// `d_safe` of it during one executed period: `d_safe + v_max T_c`
    /// (docs/safety.md).
    pub fn stop_reach_m(&self) -> f64 {
        self.d_safe_m + self.v_max_mps * self.t_c_s
    }

    /// How far two moving agents can be and still come within `d_safe` of each
    /// other during one executed period: `d_safe + 2 v_max T_c`. Every
    /// higher-priority agent this close must be in `HP_i`, so `R_com` may not be
    /// smaller (checked at config validation).
    pub fn interaction_reach_m(&self) -> f64 {
        self.d_safe_m + 2.0 * self.v_max_mps * self.t_c_s
    }
}
