//! Types shared by every part of the fleet: ids and units, the world description
//! (resources, obstacles, job specs), the supervisor's directive, and the trajectory
//! types with their math (clamped cubic B-splines, straight-line guesses, distances).
//!
//! Everything here is plain data with a fixed layout (`#[repr(C)]`, fixed arrays plus
//! a count, no heap), so the very values the planning core computes can travel as
//! zero-copy messages between processes unchanged. This crate is the model only:
//! it does no I/O and, without its `zero-copy` feature (which only the `wire`
//! crate turns on, to derive iceoryx2's `ZeroCopySend`), depends on no
//! inter-process library.

pub mod directive;
pub mod distance;
pub mod fixed;
pub mod geometry;
pub mod ids;
pub mod line;
pub mod roadmap;
pub mod spline;
pub mod state;
pub mod world;

pub use directive::{Conflict, Directive, HpEntry, Yield};
pub use fixed::FixedVec;
pub use geometry::Vec2;
pub use ids::{AgentId, ResourceId};
pub use line::StraightLine;
pub use spline::Trajectory;
pub use state::AgentState;
pub use world::{JobSpec, Obstacle, Passage, PlanningParams, ResourceSite};
/// For `fixed_slots!`'s derives in the crates that declare a storage.
pub use zerocopy;

/// Largest fleet a run may have (message capacity).
pub const MAX_AGENTS: usize = 256;

/// The one rounding allowance of every distance check, m (a nanometre:
/// floating-point evaluation of a spline at rest is not exactly its control
/// point): the safety gate proves `g >= -ROUNDING_M`, and the run's metrics
/// and `replay --check` count a violation only below it, so what the gate
/// let through is never a violation of the metrics for rounding alone.
pub const ROUNDING_M: f64 = 1e-9;
/// Largest number of resources on a floor (machines, stations and parking
/// places: a shift config names every place an agent drives to).
pub const MAX_RESOURCES: usize = 64;
/// Largest number of candidate resources in one job spec.
pub const MAX_CANDIDATES: usize = 8;
/// Largest number of B-spline control points of one trajectory.
pub const MAX_CONTROL_POINTS: usize = 16;
/// Largest number of collision conflicts the supervisor sends one agent.
pub const MAX_CONFLICTS: usize = 32;
/// Largest number of higher-priority neighbours of one agent.
pub const MAX_NEIGHBOURS: usize = 32;
/// Largest number of bodies (other agents within stopping reach) in one
/// directive (docs/safety.md: why 32 is enough for any fleet whose agents are
/// `d_safe` apart).
pub const MAX_BODIES: usize = 32;
/// Largest number of obstacles on a floor (a wall is a row of discs).
pub const MAX_OBSTACLES: usize = 128;
/// One-way passages of a floor.
pub const MAX_PASSAGES: usize = 8;
