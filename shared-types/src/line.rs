//! The supervisor's initial guess `q*_ib` (paper (6)-(9)): the straight segment from
//! the agent's position to the resource driven at constant speed, then at rest.
//!
//! The minimum-time guess takes `TT* = |p_b - p_i| / v_max`; the resource-deadlock
//! rule (10) may stretch it (same segment, driven more slowly). The velocity jumps at
//! both ends, which single-integrator dynamics without an acceleration bound allow.

#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;
use zerocopy::{FromBytes, Immutable, IntoBytes, KnownLayout};

use crate::geometry::Vec2;

#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable)]
#[repr(C)]
pub struct StraightLine {
    pub from: Vec2,
    pub to: Vec2,
    /// Departure time, s.
    pub t0_s: f64,
    /// Travel time `TT*`, s (>= 0).
    pub duration_s: f64,
}

impl StraightLine {
    /// The minimum-time guess at speed `v_max`.
    pub fn fastest(from: Vec2, to: Vec2, t0_s: f64, v_max_mps: f64) -> Self {
        Self {
            from,
            to,
            t0_s,
            duration_s: from.dist(to) / v_max_mps,
        }
    }

    pub fn with_duration(mut self, duration_s: f64) -> Self {
        self.duration_s = duration_s;
        self
    }

    pub fn t_end(&self) -> f64 {
        self.t0_s + self.duration_s
    }

    /// Constant velocity while moving.
    pub fn velocity(&self) -> Vec2 {
        if self.duration_s > 0.0 {
            (self.to - self.from) / self.duration_s
        } else {
            Vec2::ZERO
        }
    }

    #[inline]
    pub fn position(&self, t: f64) -> Vec2 {
        if self.duration_s <= 0.0 || t >= self.t_end() {
            return self.to;
        }
        if t <= self.t0_s {
            return self.from;
        }
        self.from.lerp(self.to, (t - self.t0_s) / self.duration_s)
    }

    pub fn is_valid(&self) -> bool {
        self.from.is_finite()
            && self.to.is_finite()
            && self.t0_s.is_finite()
            && self.duration_s.is_finite()
            && self.duration_s >= 0.0
    }

    /// Distance from point `p` to the segment (geometry only, time ignored).
    pub fn distance_to_point(&self, p: Vec2) -> f64 {
        segment_point_distance(self.from, self.to, p)
    }
}

/// Distance from `p` to the segment `[a, b]`.
pub fn segment_point_distance(a: Vec2, b: Vec2, p: Vec2) -> f64 {
    let ab = b - a;
    let l2 = ab.norm_sq();
    if l2 <= 0.0 {
        return p.dist(a);
    }
    let s = ((p - a).dot(ab) / l2).clamp(0.0, 1.0);
    p.dist(a + ab * s)
}
