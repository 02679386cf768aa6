//! One-way passages \[extension\] (docs/liveness.md, "One-way passages"): a
//! corridor too narrow for two agents to pass is crossed one direction at a
//! time, as fleet managers run their one-way zones. The layout declares the
//! passages (`[[passages]]`); the supervisor, which sees every agent, gives
//! each passage a way and has the agents bound the other way wait beside its
//! mouth.
//!
//! - An agent **needs** a passage when it is inside it, or when its position
//!   and its goal lie on the two sides of the passage's span along its axis
//!   (its longer side).
//! - The passage's **way** is the direction of the agents inside it (the
//!   highest-priority one's when both are); when it is empty, the way of the
//!   highest-priority agent that needs it.
//! - An agent that needs it the other way, or the same way once the way has
//!   been held for [`TURN_S`] while others wait, **waits**: the directive
//!   names a waiting place beside the mouth on its side, out of the line of
//!   the agents coming out (slots in a row away from the mouth, clear of the
//!   obstacles and the floor's edge, kept for the whole wait), with
//!   `yielding = Passage`. Its step 1 plans there; the safety gate is as ever.
//! - Waiting agents are not stalled (the liveness rule leaves them alone).

use shared_types::{AgentState, Directive, Obstacle, Passage, PlanningParams, ResourceSite, Vec2};
use shared_types::{Yield, MAX_PASSAGES};

use crate::priority::input_of;

/// A way is held at most this long while agents wait the other way, s.
pub const TURN_S: f64 = 45.0;
/// The first waiting place is this far beyond `d_safe + xi` before the mouth, m.
const MOUTH_GAP_M: f64 = 1.5;
/// Waiting places tried per side of a passage.
const SLOTS: usize = 48;

/// One passage's state.
#[derive(Debug, Clone, Copy, Default)]
struct Way {
    /// +1 or -1 along the axis; 0: nobody needs it.
    dir: i8,
    /// Since when the way is `dir`.
    since_s: f64,
}

/// The passages of a floor and who waits for them.
#[derive(Debug, Clone, Default)]
pub struct Passages {
    zones: Vec<Passage>,
    way: Vec<Way>,
    /// Per agent waiting: (passage, side: 0 below the span, 1 above, slot).
    waiting: Vec<Option<(usize, usize, usize)>>,
    /// Per passage and side, its waiting places (`None`: blocked).
    slots: Vec<[Vec<Option<Vec2>>; 2]>,
}

/// What an agent needs of a passage: the direction it crosses it in, and
/// whether it is inside.
fn need(z: &Passage, q: Vec2, goal: Vec2) -> Option<(i8, bool)> {
    let a = z.axis();
    let (lo, hi) = (coord(z.min, a), coord(z.max, a));
    let (x, g) = (coord(q, a), coord(goal, a));
    let dir = if g >= x { 1 } else { -1 };
    if z.contains(q) {
        return Some((dir, true));
    }
    let crosses = (x < lo && g > hi) || (x > hi && g < lo);
    crosses.then_some((dir, false))
}

fn coord(q: Vec2, axis: usize) -> f64 {
    if axis == 0 {
        q.x
    } else {
        q.y
    }
}

fn point(axis: usize, along: f64, across: f64) -> Vec2 {
    if axis == 0 {
        Vec2::new(along, across)
    } else {
        Vec2::new(across, along)
    }
}

impl Passages {
    /// `zones` (at most [`MAX_PASSAGES`]) on a floor with `obstacles`.
    pub fn new(zones: &[Passage], obstacles: &[Obstacle], p: &PlanningParams) -> Self {
        let zones: Vec<Passage> = zones.iter().copied().take(MAX_PASSAGES).collect();
        let slots = zones
            .iter()
            .map(|z| [0, 1].map(|side| waiting_places(z, side, &zones, obstacles, p)))
            .collect();
        Self {
            way: vec![Way::default(); zones.len()],
            zones,
            waiting: Vec::new(),
            slots,
        }
    }

    /// Gives every passage its way at `tau_s` and has the agents bound the
    /// other way wait (their directives get `yielding = Passage` and the
    /// waiting place). Returns, per agent, whether it waits.
    pub fn update(
        &mut self,
        tau_s: f64,
        states: &[AgentState],
        resources: &[ResourceSite],
        rank: &[u16],
        out: &mut [Directive],
    ) -> Vec<bool> {
        let n = states.len().min(out.len());
        self.waiting.resize(n, None);
        let mut held = vec![false; n];
        if self.zones.is_empty() {
            return held;
        }
        let navigating = |i: usize| states[i].is_active() && states[i].arrived == 0;
        let rank_of = |i: usize| rank.get(i).copied().unwrap_or(u16::MAX);
        for z in 0..self.zones.len() {
            let zone = self.zones[z];
            let needs: Vec<(usize, i8, bool)> = (0..n)
                .filter(|&i| navigating(i))
                .filter_map(|i| {
                    let goal = input_of(resources, states[i].resource);
                    need(&zone, states[i].position, goal).map(|(d, inside)| (i, d, inside))
                })
                .collect();
            let (dir, turn_over) = self.choose_way(z, tau_s, &needs, &rank_of);
            for &(i, d, inside) in &needs {
                let wait = !inside && (d != dir || turn_over);
                if wait && !held[i] {
                    held[i] = true;
                    let side = usize::from(d < 0);
                    let slot = self.slot_for(i, z, side);
                    if let Some(q) = slot.and_then(|s| self.slots[z][side][s]) {
                        out[i].yielding = Yield::Passage as u8;
                        out[i].yield_goal = q;
                    }
                }
            }
        }
        for (i, w) in self.waiting.iter_mut().enumerate() {
            if !held.get(i).copied().unwrap_or(false) {
                *w = None;
            }
        }
        held
    }

    /// The passage's way now: the way of those inside (the highest-priority
    /// one's), else kept while agents still come that way and its turn is not
    /// over, else the highest-priority needing agent's; 0 when none needs it.
    /// Also whether the way's turn is over (no one else enters that way).
    fn choose_way(
        &mut self,
        z: usize,
        tau_s: f64,
        needs: &[(usize, i8, bool)],
        rank_of: &impl Fn(usize) -> u16,
    ) -> (i8, bool) {
        let first = |inside_only: bool| {
            needs
                .iter()
                .filter(|&&(_, _, inside)| inside || !inside_only)
                .min_by_key(|&&(i, _, _)| (rank_of(i), i))
                .map(|&(_, d, _)| d)
        };
        let way = self.way[z];
        let coming = |d: i8| needs.iter().any(|&(_, e, _)| e == d);
        let others_wait = needs.iter().any(|&(_, e, inside)| !inside && e != way.dir);
        let turn_over = tau_s - way.since_s >= TURN_S && others_wait;
        let dir = match first(true) {
            Some(d) => d,
            None if way.dir != 0 && coming(way.dir) && !turn_over => way.dir,
            None if turn_over => -way.dir,
            None => first(false).unwrap_or(0),
        };
        if dir != way.dir {
            self.way[z] = Way {
                dir,
                since_s: tau_s,
            };
        }
        let way = self.way[z];
        let turn_over = way.dir != 0
            && tau_s - way.since_s >= TURN_S
            && needs.iter().any(|&(_, e, inside)| !inside && e != dir);
        (dir, turn_over)
    }

    /// Agent `i`'s waiting place on `side` of passage `z`: the one it has,
    /// else the first free one.
    fn slot_for(&mut self, i: usize, z: usize, side: usize) -> Option<usize> {
        if let Some((wz, ws, s)) = self.waiting[i] {
            if (wz, ws) == (z, side) {
                return Some(s);
            }
        }
        let taken = |s: usize| {
            self.waiting
                .iter()
                .any(|w| matches!(w, Some((wz, ws, t)) if (*wz, *ws, *t) == (z, side, s)))
        };
        let s = (0..self.slots[z][side].len())
            .find(|&s| self.slots[z][side][s].is_some() && !taken(s))?;
        self.waiting[i] = Some((z, side, s));
        Some(s)
    }
}

/// Waiting places on `side` (0: below the span along the axis, 1: above) of
/// passage `z`: rows beside the mouth, both sides of its centre line, out of
/// the way of agents coming out, nearest first; a place inside an obstacle's
/// margin, off the floor or in a passage is `None`.
fn waiting_places(
    z: &Passage,
    side: usize,
    zones: &[Passage],
    obstacles: &[Obstacle],
    p: &PlanningParams,
) -> Vec<Option<Vec2>> {
    let a = z.axis();
    let b = 1 - a;
    let out = if side == 0 { -1.0 } else { 1.0 };
    let mouth = if side == 0 {
        coord(z.min, a)
    } else {
        coord(z.max, a)
    };
    let (c0, c1) = (coord(z.min, b), coord(z.max, b));
    let centre = 0.5 * (c0 + c1);
    let half = 0.5 * (c1 - c0);
    let spacing = p.d_safe_m + 2.0 * p.xi_m + 0.25;
    let gap = p.d_safe_m + p.xi_m + MOUTH_GAP_M;
    let edge = p.d_safe_m / 2.0 + p.xi_m;
    let clear = |q: Vec2| {
        q.x >= p.floor_min.x + edge
            && q.x <= p.floor_max.x - edge
            && q.y >= p.floor_min.y + edge
            && q.y <= p.floor_max.y - edge
            && obstacles
                .iter()
                .all(|o| q.dist(o.center) >= o.radius_m + edge + 0.1)
            && !zones.iter().any(|w| w.contains(q))
    };
    (0..SLOTS)
        .map(|k| {
            // Alternating sides of the centre line, then further out.
            let lateral = if k % 2 == 0 { 1.0 } else { -1.0 };
            let row = (k / 2) % 4;
            let depth = (k / 8) as f64;
            let across = centre + lateral * (half + p.d_safe_m + p.xi_m + row as f64 * spacing);
            let along = mouth + out * (gap + depth * spacing);
            let q = point(a, along, across);
            clear(q).then_some(q)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::{AgentId, ResourceId};

    fn params() -> PlanningParams {
        PlanningParams {
            floor_min: Vec2::new(0.0, 0.0),
            floor_max: Vec2::new(36.0, 14.0),
            d_safe_m: 1.0,
            xi_m: 0.25,
            ..PlanningParams::default()
        }
    }

    fn corridor() -> Passage {
        Passage {
            min: Vec2::new(12.0, 5.5),
            max: Vec2::new(24.0, 8.5),
        }
    }

    fn sites() -> Vec<ResourceSite> {
        [(1.5, 7.0), (34.5, 7.0)]
            .iter()
            .enumerate()
            .map(|(k, &(x, y))| ResourceSite {
                reserved: [0; 7],
                id: ResourceId(k as u8),
                input: Vec2::new(x, y),
                output: Vec2::new(x, y + 1.0),
            })
            .collect()
    }

    fn state(i: u16, x: f64, y: f64, r: u8) -> AgentState {
        AgentState {
            agent: AgentId(i),
            active: 1,
            resource: ResourceId(r),
            position: Vec2::new(x, y),
            ..AgentState::default()
        }
    }

    /// Two agents head-on at the corridor's two mouths: the higher-priority
    /// one's way wins, the other waits beside its mouth, off the corridor's
    /// line, on its own side, and keeps its place while it waits; once the
    /// first is through, the other goes.
    #[test]
    fn the_way_goes_to_one_side_and_the_other_waits_beside_the_mouth() {
        let p = params();
        let mut ps = Passages::new(&[corridor()], &[], &p);
        // A1 (rank 0) at the left mouth bound right; A2 at the right bound left.
        let st = [state(0, 10.0, 7.0, 1), state(1, 26.0, 7.0, 0)];
        let mut out = vec![Directive::default(); 2];
        let held = ps.update(0.0, &st, &sites(), &[0, 1], &mut out);
        assert_eq!(held, vec![false, true]);
        assert_eq!(out[1].yields(), Some(Yield::Passage));
        let q = out[1].yield_goal;
        assert!(q.x > 24.0 + 2.0, "beyond the right mouth: {q:?}");
        assert!(
            !(5.5..=8.5).contains(&q.y),
            "off the corridor's line: {q:?}"
        );
        // A1 inside: still its way; A2 keeps its place.
        let st = [state(0, 18.0, 7.0, 1), state(1, 25.0, 9.0, 0)];
        let mut out = vec![Directive::default(); 2];
        assert_eq!(
            ps.update(5.0, &st, &sites(), &[1, 0], &mut out),
            vec![false, true]
        );
        assert_eq!(out[1].yield_goal, q);
        // A1 through: A2's turn.
        let st = [state(0, 30.0, 7.0, 1), state(1, 26.0, 9.5, 0)];
        let mut out = vec![Directive::default(); 2];
        assert_eq!(
            ps.update(12.0, &st, &sites(), &[0, 1], &mut out),
            vec![false, false]
        );
        assert_eq!(out[1].yields(), None);
    }

    /// A way held past its turn while others wait: no one else enters that
    /// way, and once the passage is empty the other way has it.
    #[test]
    fn a_way_is_held_at_most_its_turn_while_the_other_waits() {
        let p = params();
        let mut ps = Passages::new(&[corridor()], &[], &p);
        let mut out = vec![Directive::default(); 3];
        // A1 in the corridor bound right, A3 behind it, A2 waits on the right.
        let st = [
            state(0, 15.0, 7.0, 1),
            state(1, 27.0, 10.0, 0),
            state(2, 9.0, 7.0, 1),
        ];
        assert_eq!(
            ps.update(0.0, &st, &sites(), &[0, 1, 2], &mut out),
            vec![false, true, false]
        );
        let later = TURN_S + 1.0;
        let st = [
            state(0, 30.0, 7.0, 1),
            state(1, 27.0, 10.0, 0),
            state(2, 9.0, 7.0, 1),
        ];
        let mut out = vec![Directive::default(); 3];
        assert_eq!(
            ps.update(later, &st, &sites(), &[2, 0, 1], &mut out),
            vec![false, false, true]
        );
    }

    /// Waiting places avoid obstacles, the floor's edge and passages.
    #[test]
    fn waiting_places_are_clear() {
        let p = params();
        let block = [Obstacle {
            center: Vec2::new(26.75, 9.75),
            radius_m: 0.5,
        }];
        let places = waiting_places(&corridor(), 1, &[corridor()], &block, &p);
        assert_eq!(places[0], None, "the first place is inside the disc");
        for q in places.iter().flatten() {
            assert!(q.dist(block[0].center) >= 0.5 + 0.75 + 0.1 - 1e-9);
            assert!(q.x > 24.0 && q.y >= 0.75 && q.y <= 13.25, "{q:?}");
        }
    }
}
