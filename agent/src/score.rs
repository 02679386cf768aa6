//! How every solver judges a candidate, and what a solve reports: solver-neutral
//! (the problems, the swarm and PANOC all use them).

/// Violations at or below this count as feasible.
pub const FEASIBLE_TOL: f64 = 1e-9;

/// A scored candidate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    pub objective: f64,
    pub violation: f64,
}

impl Score {
    pub const WORST: Score = Score {
        objective: f64::INFINITY,
        violation: f64::INFINITY,
    };

    /// Deb's rules; NaN scores never win.
    pub fn better_than(&self, o: &Score) -> bool {
        let fa = self.violation <= FEASIBLE_TOL;
        let fb = o.violation <= FEASIBLE_TOL;
        match (fa, fb) {
            (true, true) => self.objective < o.objective,
            (true, false) => true,
            (false, true) => false,
            (false, false) => self.violation < o.violation,
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SolveStats {
    pub iterations: u32,
    pub evaluations: u32,
    /// The budget stopped the search before its iteration count.
    pub cut_short: bool,
    /// The gradient solver found nothing feasible and the swarm searched too.
    pub rescued: bool,
}
