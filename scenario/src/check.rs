//! What validation collects: every problem with the path of its key
//! ([`ConfigError`]), the warnings, and the checks shared by every section
//! of the config (numbers, bounds, points on the floor).

use std::fmt;

use shared_types::{PlanningParams, Vec2};

/// Longest simulated time, and longest duration of any kind, s (about 11.6 days).
pub const MAX_TIME_S: f64 = 1e6;

#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    /// Field path, e.g. `resources[2].input`.
    pub path: String,
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.path.is_empty() {
            write!(f, "{}", self.message)
        } else {
            write!(f, "{}: {}", self.path, self.message)
        }
    }
}

/// Collects every problem (and every warning) found while validating.
pub(crate) struct Check {
    pub(crate) errors: Vec<ConfigError>,
    pub(crate) warnings: Vec<String>,
}

impl Check {
    /// Records a problem that does not stop a run.
    pub(crate) fn warn(&mut self, message: String) {
        self.warnings.push(message);
    }

    pub(crate) fn err(&mut self, path: impl Into<String>, message: impl Into<String>) {
        self.errors.push(ConfigError {
            path: path.into(),
            message: message.into(),
        });
    }

    pub(crate) fn positive(&mut self, path: &str, v: f64) {
        if !(v.is_finite() && v > 0.0) {
            self.err(path, format!("must be a positive number, got {v}"));
        }
    }

    pub(crate) fn non_negative(&mut self, path: &str, v: f64) {
        if !(v.is_finite() && v >= 0.0) {
            self.err(path, format!("must be a non-negative number, got {v}"));
        }
    }

    /// An upper bound (with why): a finite value above `max` is refused.
    pub(crate) fn at_most(&mut self, path: &str, v: f64, max: f64, why: &str) {
        if v.is_finite() && v > max {
            self.err(path, format!("must be at most {max} ({why}), got {v}"));
        }
    }

    /// An upper bound on a count (with why).
    pub(crate) fn count_at_most(&mut self, path: &str, v: u32, max: u32, why: &str) {
        if v > max {
            self.err(path, format!("must be at most {max} ({why}), got {v}"));
        }
    }

    pub(crate) fn point(&mut self, path: &str, p: [f64; 2], lo: Vec2, hi: Vec2) -> Vec2 {
        let v = Vec2::new(p[0], p[1]);
        if !v.is_finite() {
            self.err(path, format!("must be finite, got [{}, {}]", p[0], p[1]));
        } else if v.x < lo.x || v.x > hi.x || v.y < lo.y || v.y > hi.y {
            self.err(
                path,
                format!(
                    "[{}, {}] is outside the floor [{}, {}]..[{}, {}]",
                    p[0], p[1], lo.x, lo.y, hi.x, hi.y
                ),
            );
        }
        v
    }

    /// A point an agent stands on (a start, a resource's input or output, a
    /// parking place): on the floor with its whole body, at least `d_safe / 2`
    /// from the edge. A body on the edge could never be proven on the floor
    /// when it moves (docs/liveness.md).
    pub(crate) fn body_point(&mut self, path: &str, p: [f64; 2], params: &PlanningParams) -> Vec2 {
        let (lo, hi) = (params.floor_min, params.floor_max);
        let v = self.point(path, p, lo, hi);
        let edge = (v.x - lo.x).min(hi.x - v.x).min(v.y - lo.y).min(hi.y - v.y);
        let body = params.d_safe_m / 2.0;
        if v.is_finite() && edge >= 0.0 && edge < body {
            self.err(
                path,
                format!(
                    "[{}, {}] is {edge:.3} m from the floor's edge, closer than the body (d_safe / 2 = {body} m)",
                    p[0], p[1]
                ),
            );
        }
        v
    }

    pub(crate) fn range(&mut self, path: &str, r: [f64; 2]) -> (f64, f64) {
        if !(r[0].is_finite() && r[1].is_finite() && r[0] >= 0.0 && r[0] <= r[1]) {
            self.err(
                path,
                format!(
                    "must be [lo, hi] with 0 <= lo <= hi, got [{}, {}]",
                    r[0], r[1]
                ),
            );
        }
        (r[0], r[1])
    }
}
