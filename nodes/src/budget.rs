//! The wall-clock budget of a planning step, the one the runtimes give the
//! planning core: the solver's own wall budget (`solver.wall_budget_ms`) and,
//! on the realtime clock, the step's monotonic deadline, whichever comes first.

use std::time::{Duration, Instant};

use agent::budget::{Budget, Unlimited};

/// Ends at `wall` or when `now()` reaches `deadline_ns`.
pub struct StepBudget {
    wall: Option<Instant>,
    deadline_ns: Option<u64>,
    now: fn() -> u64,
}

impl Budget for StepBudget {
    fn exhausted(&mut self) -> bool {
        self.wall.is_some_and(|w| Instant::now() >= w)
            || self.deadline_ns.is_some_and(|d| (self.now)() >= d)
    }
}

/// The budget of one step from now: `wall_ms` of wall time and, with a
/// deadline, until the clock `now` reaches it. No limit at all (`Unlimited`)
/// when neither is set, so a run without budgets depends only on its seed.
pub fn step_budget(
    wall_ms: Option<f64>,
    deadline_ns: Option<u64>,
    now: fn() -> u64,
) -> Box<dyn Budget> {
    if wall_ms.is_none() && deadline_ns.is_none() {
        return Box::new(Unlimited);
    }
    Box::new(StepBudget {
        wall: wall_ms.map(|ms| Instant::now() + Duration::from_secs_f64(ms / 1000.0)),
        deadline_ns,
        now,
    })
}
