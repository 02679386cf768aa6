//! The safety gate (docs/safety.md): before an agent executes a final
//! trajectory over the coming period `[tau_k, tau_k + T_c]`, the gate proves, for
//! every instant of that period (not only at samples), that
//!
//! - it stays within `xi` of the agent's own presumed trajectory (22), which is
//!   what its lower-priority neighbours avoided, and arrives no later than that
//!   presumed trajectory when the latter arrives within the period;
//! - it keeps `d_safe + xi` from the presumed trajectory of every higher-priority
//!   neighbour (23) until that one ends at a resource's input (its owner has
//!   arrived by then, by the first rule, or has stopped where it stood, by the
//!   third), and over the whole period from one that ends anywhere else (an
//!   agent giving way, docs/liveness.md, stays where its retreat ends);
//! - it keeps `d_safe` from where every other agent on the floor is at `tau_k`
//!   (the stop-safe rule: any of them may stop there);
//! - it keeps `r_o + d_safe / 2` from every obstacle (24) and stays on the floor.
//!
//! A trajectory that cannot be proven is not executed: the agent stops where it
//! is (velocity jumps are admissible for single integrators (1)-(2)). Stopping
//! is safe because everyone else keeps `d_safe` from that point.
//!
//! The proof is a bisection on Lipschitz bounds: a constraint `g(t) >= 0` whose
//! value changes at most `L` per second holds on `[a, b]` when
//! `g((a + b) / 2) >= L (b - a) / 2`; otherwise the interval is split, down to
//! [`MIN_SPAN_S`]. `L` comes from the convex-hull speed bound of each trajectory
//! involved, so the proof does not trust any sender's speed.

use shared_types::{Obstacle, PlanningParams, Trajectory, Vec2};

/// Intervals narrower than this are not split further: an unproven one counts
/// as a breach (a trajectory touching its bound to within `L * 50 us`).
pub const MIN_SPAN_S: f64 = 5e-5;
/// Initial grid of the proof, s.
const GRID_S: f64 = 0.02;
// Rounding allowance of the proof, m: the one the metrics share.
use shared_types::ROUNDING_M;

/// What a trajectory failed first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Breach {
    /// Left its own presumed tube (22), or arrives later than it.
    Tube,
    /// Too close to a higher-priority neighbour's presumed trajectory (23).
    Neighbour,
    /// Too close to where another agent is at `tau_k` (stop-safe rule).
    Body,
    /// Inside an obstacle's margin (24).
    Obstacle,
    /// Off the floor.
    Floor,
    /// A higher-priority neighbour or a body within reach did not fit in the
    /// directive: the plan cannot be checked against it.
    Unchecked,
}

/// Everything the gate checks a final trajectory against.
#[derive(Debug, Clone, Copy)]
pub struct Gate<'a> {
    pub params: &'a PlanningParams,
    /// `tau_k`.
    pub t0: f64,
    /// The agent's own presumed trajectory of this update.
    pub presumed: &'a Trajectory,
    /// Presumed trajectories of the higher-priority neighbours.
    pub neighbours: &'a [Trajectory],
    /// Where the other agents within stopping reach are at `tau_k`.
    pub bodies: &'a [Vec2],
    pub obstacles: &'a [Obstacle],
    /// The resources' inputs: a neighbour's trajectory that ends at one
    /// leaves the floor there (it is processed); ending anywhere else, it
    /// stays where it ends.
    pub exits: &'a [Vec2],
    /// The agent's own resource's input: a final trajectory that ends there
    /// within the period leaves the floor at its end (the agent is
    /// processed); one that ends anywhere else (a yield, a retreat) leaves
    /// the agent standing at its end for the rest of the period, checked so.
    pub goal: Vec2,
    /// Something within reach was left out of the directive.
    pub unchecked: bool,
}

/// `g >= 0` on `[a, b]`, given `|g'| <= l`: proven by bisection.
fn holds(a: f64, b: f64, l: f64, g: &impl Fn(f64) -> f64) -> bool {
    let m = 0.5 * (a + b);
    let v = g(m) + ROUNDING_M;
    if v < 0.0 {
        return false;
    }
    if v >= l * 0.5 * (b - a) {
        return true;
    }
    if b - a <= MIN_SPAN_S {
        return false;
    }
    holds(a, m, l, g) && holds(m, b, l, g)
}

/// `g >= 0` on `[a, b]`, on a grid first.
fn holds_on(a: f64, b: f64, l: f64, g: impl Fn(f64) -> f64) -> bool {
    if b < a {
        return true;
    }
    let steps = ((b - a) / GRID_S).ceil().max(1.0) as usize;
    let h = (b - a) / steps as f64;
    (0..steps).all(|k| holds(a + h * k as f64, a + h * (k + 1) as f64, l, &g))
}

impl Gate<'_> {
    /// The end of the period checked for `tr`: the period, or its arrival
    /// at the goal (an end anywhere else is no arrival: the agent stays).
    fn end(&self, tr: &Trajectory) -> f64 {
        let period = self.t0 + self.params.t_c_s;
        if tr.end().dist(self.goal) < 1e-9 {
            period.min(tr.t_end())
        } else {
            period
        }
    }

    /// Proves `tr` over the coming period; the first breach found otherwise.
    pub fn check(&self, tr: &Trajectory) -> Result<(), Breach> {
        if self.unchecked {
            return Err(Breach::Unchecked);
        }
        let p = self.params;
        let (a, b) = (self.t0, self.end(tr));
        let v = tr.speed_bound();
        // Own tube (22), and no later arrival than the presumed trajectory when
        // that one arrives within the period (lower-priority neighbours stop
        // avoiding it then).
        let pres = self.presumed;
        if pres.t_end() <= self.t0 + p.t_c_s && tr.t_end() > pres.t_end() + 1e-9 {
            return Err(Breach::Tube);
        }
        let l = v + pres.speed_bound();
        if !holds_on(a, b, l, |t| p.xi_m - tr.position(t).dist(pres.position(t))) {
            return Err(Breach::Tube);
        }
        // Until each neighbour's presumed trajectory ends at an input: by its
        // own G1 it has arrived by then, or it stopped where it stood (a body,
        // below). One that ends elsewhere (a retreat) stays at its end.
        // A neighbour whose presumed trajectory stands still stands exactly
        // there for the period (its promise): `d_safe` from it, as a body.
        for nb in self.neighbours {
            let l = v + nb.speed_bound();
            let still = nb.speed_bound() == 0.0;
            let need = if still {
                p.d_safe_m
            } else {
                p.d_safe_m + p.xi_m
            };
            let leaves = !still && self.exits.iter().any(|e| e.dist(nb.end()) < 1e-6);
            let until = if leaves { b.min(nb.t_end()) } else { b };
            if !holds_on(a, until, l, |t| tr.position(t).dist(nb.position(t)) - need) {
                return Err(Breach::Neighbour);
            }
        }
        for &q in self.bodies {
            if !holds_on(a, b, v, |t| tr.position(t).dist(q) - p.d_safe_m) {
                return Err(Breach::Body);
            }
        }
        for o in self.obstacles {
            let need = o.radius_m + p.d_safe_m / 2.0;
            if !holds_on(a, b, v, |t| tr.position(t).dist(o.center) - need) {
                return Err(Breach::Obstacle);
            }
        }
        let inside = |t: f64| {
            let q = tr.position(t);
            (q.x - p.floor_min.x)
                .min(p.floor_max.x - q.x)
                .min(q.y - p.floor_min.y)
                .min(p.floor_max.y - q.y)
        };
        if !holds_on(a, b, v, inside) {
            return Err(Breach::Floor);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Scenario C's parameters.
    fn params() -> PlanningParams {
        PlanningParams::default()
    }

    /// A straight drive from `a` to `b` at constant speed, starting at `t0`.
    fn line(a: Vec2, b: Vec2, t0: f64, duration: f64) -> Trajectory {
        let pts: Vec<Vec2> = (0..4).map(|k| a.lerp(b, k as f64 / 3.0)).collect();
        Trajectory::from_points(t0, duration, &pts).expect("valid points")
    }

    #[test]
    fn a_straight_plan_in_free_space_passes() {
        let p = params();
        let tr = line(Vec2::new(5.0, 5.0), Vec2::new(10.0, 5.0), 0.0, 4.0);
        let g = Gate {
            params: &p,
            t0: 0.0,
            presumed: &tr,
            neighbours: &[],
            bodies: &[Vec2::new(5.0, 7.0)],
            obstacles: &[],
            exits: &[],
            goal: Vec2::ZERO,
            unchecked: false,
        };
        assert_eq!(g.check(&tr), Ok(()));
    }

    #[test]
    fn a_body_in_the_way_is_a_breach_even_between_grid_points() {
        let p = params();
        let tr = line(Vec2::new(5.0, 5.0), Vec2::new(10.0, 5.0), 0.0, 4.0);
        // The plan passes 0.999 m from the body at some instant of the period.
        let at = tr.position(0.3);
        let body = at + Vec2::new(0.0, 0.999);
        let g = Gate {
            params: &p,
            t0: 0.0,
            presumed: &tr,
            neighbours: &[],
            bodies: &[body],
            obstacles: &[],
            exits: &[],
            goal: Vec2::ZERO,
            unchecked: false,
        };
        assert_eq!(g.check(&tr), Err(Breach::Body));
        let far = at + Vec2::new(0.0, 1.001);
        let g = Gate {
            bodies: &[far],
            ..g
        };
        assert_eq!(g.check(&tr), Ok(()));
    }

    #[test]
    fn leaving_the_tube_obstacles_floor_and_neighbours_are_breaches() {
        let p = params();
        let tr = line(Vec2::new(5.0, 5.0), Vec2::new(10.0, 5.0), 0.0, 4.0);
        let other = line(Vec2::new(5.0, 5.4), Vec2::new(10.0, 5.4), 0.0, 4.0);
        let base = Gate {
            params: &p,
            t0: 0.0,
            presumed: &tr,
            neighbours: &[],
            bodies: &[],
            obstacles: &[],
            exits: &[],
            goal: Vec2::ZERO,
            unchecked: false,
        };
        assert_eq!(
            Gate {
                presumed: &other,
                ..base
            }
            .check(&tr),
            Err(Breach::Tube)
        );
        assert_eq!(
            Gate {
                neighbours: &[other],
                ..base
            }
            .check(&tr),
            Err(Breach::Neighbour)
        );
        let o = [Obstacle {
            center: Vec2::new(6.0, 6.0),
            radius_m: 0.6,
        }];
        assert_eq!(
            Gate {
                obstacles: &o,
                ..base
            }
            .check(&tr),
            Err(Breach::Obstacle)
        );
        let off = line(Vec2::new(0.3, 5.0), Vec2::new(-3.0, 5.0), 0.0, 4.0);
        assert_eq!(
            Gate {
                presumed: &off,
                ..base
            }
            .check(&off),
            Err(Breach::Floor)
        );
        assert_eq!(
            Gate {
                unchecked: true,
                ..base
            }
            .check(&tr),
            Err(Breach::Unchecked)
        );
    }

    #[test]
    fn a_later_arrival_than_the_presumed_one_is_a_breach() {
        let p = params();
        let pres = line(Vec2::new(5.0, 5.0), Vec2::new(5.3, 5.0), 0.0, 0.3);
        let slow = line(Vec2::new(5.0, 5.0), Vec2::new(5.3, 5.0), 0.0, 0.4);
        let g = Gate {
            params: &p,
            t0: 0.0,
            presumed: &pres,
            neighbours: &[],
            bodies: &[],
            obstacles: &[],
            exits: &[],
            goal: Vec2::ZERO,
            unchecked: false,
        };
        assert_eq!(g.check(&slow), Err(Breach::Tube));
        assert_eq!(g.check(&pres), Ok(()));
    }

    #[test]
    fn stopping_passes_when_the_others_are_d_safe_away() {
        let p = params();
        let here = Vec2::new(5.0, 5.0);
        let stop = Trajectory::hold(here, 0.0);
        let g = Gate {
            params: &p,
            t0: 0.0,
            presumed: &stop,
            neighbours: &[],
            bodies: &[Vec2::new(6.0, 5.0)],
            obstacles: &[],
            exits: &[],
            goal: Vec2::ZERO,
            unchecked: false,
        };
        assert_eq!(g.check(&stop), Ok(()));
    }

    /// A neighbour's presumed trajectory that ends within the period: at a
    /// resource's input its owner leaves the floor, and the plan may pass
    /// there after it; ending anywhere else (a retreat), its owner stays, and
    /// the plan must keep clear of it for the whole period (a run of the
    /// corridor once brought two agents 0.89 m apart through this).
    #[test]
    fn a_neighbour_that_stops_short_of_an_input_is_avoided_for_the_whole_period() {
        let p = params();
        let end = Vec2::new(6.0, 5.0);
        let nb = line(Vec2::new(6.0, 6.0), end, 0.0, 0.1);
        // The plan reaches 0.5 m beside the neighbour's end after 0.4 s.
        let tr = line(Vec2::new(8.0, 5.5), Vec2::new(6.5, 5.0), 0.0, 0.4);
        let g = Gate {
            params: &p,
            t0: 0.0,
            presumed: &tr,
            neighbours: &[nb],
            bodies: &[],
            obstacles: &[],
            exits: &[],
            goal: Vec2::ZERO,
            unchecked: false,
        };
        assert_eq!(g.check(&tr), Err(Breach::Neighbour));
        let exits = [end];
        assert_eq!(Gate { exits: &exits, ..g }.check(&tr), Ok(()));
    }

    /// A neighbour whose presumed trajectory stands still keeps that promise
    /// exactly (its step 2 does not search): `d_safe` from where it stands
    /// is enough, not `d_safe + xi`.
    #[test]
    fn a_neighbour_standing_still_is_kept_d_safe_away() {
        let p = params();
        let still = Trajectory::hold(Vec2::new(6.0, 5.0), 0.0);
        // The plan passes 1.1 m from it within the period (d_safe 1 m, xi
        // 0.25 m: the rule for a moving neighbour would refuse it).
        let tr = line(Vec2::new(5.5, 6.1), Vec2::new(9.5, 6.1), 0.0, 4.0);
        let g = Gate {
            params: &p,
            t0: 0.0,
            presumed: &tr,
            neighbours: &[still],
            bodies: &[],
            obstacles: &[],
            exits: &[],
            goal: Vec2::ZERO,
            unchecked: false,
        };
        assert_eq!(g.check(&tr), Ok(()));
        let near = line(Vec2::new(5.5, 5.95), Vec2::new(9.5, 5.95), 0.0, 4.0);
        assert_eq!(
            Gate {
                presumed: &near,
                ..g
            }
            .check(&near),
            Err(Breach::Neighbour)
        );
    }

    /// The agent's own final trajectory that ends within the period: at its
    /// goal it leaves the floor there; anywhere else (a yield's short
    /// retreat) it stands at its end for the rest of the period, and must be
    /// proven clear there too (stress case 258 of the alcoves: a 0.09 s
    /// retreat into the path of a higher-priority neighbour, 0.94 m apart).
    #[test]
    fn an_own_plan_that_ends_short_of_the_goal_is_checked_for_the_whole_period() {
        let p = params();
        let end = Vec2::new(6.0, 5.0);
        let tr = line(Vec2::new(6.0, 5.1), end, 0.0, 0.09);
        // The neighbour arrives 0.6 m beside that end after 0.4 s.
        let nb = line(Vec2::new(6.0, 8.0), Vec2::new(6.0, 5.6), 0.0, 0.4);
        let g = Gate {
            params: &p,
            t0: 0.0,
            presumed: &tr,
            neighbours: &[nb],
            bodies: &[],
            obstacles: &[],
            exits: &[],
            goal: Vec2::new(20.0, 5.0),
            unchecked: false,
        };
        assert_eq!(g.check(&tr), Err(Breach::Neighbour));
        assert_eq!(Gate { goal: end, ..g }.check(&tr), Ok(()));
    }
}
