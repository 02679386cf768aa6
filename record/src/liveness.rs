//! What the run saw of liveness (docs/liveness.md): how long each agent stood
//! still while navigating, how long the supervisor saw it stalled, the yields
//! it was given and why, and, for a run that did not complete, why not.

use serde::Serialize;
use shared_types::{AgentId, Vec2, Yield};

/// Per agent, over the run.
#[derive(Debug, Clone, Default)]
pub struct Tracker {
    /// Time navigating without moving (less than [`STILL_M`] over a period), s.
    pub stood_still_s: Vec<f64>,
    /// Time the supervisor saw it stalled, s.
    pub stalled_s: Vec<f64>,
    /// Yields begun, by kind ([`Yield`] as index - 1).
    pub yields: Vec<[u32; Yield::ALL.len()]>,
    /// Its supervisor flags at the last update it navigated in.
    last: Vec<(bool, Option<(Yield, Vec2)>)>,
}

/// Less than this over a period counts as standing still, m.
pub const STILL_M: f64 = 0.01;

impl Tracker {
    pub fn new(n: usize) -> Self {
        Tracker {
            stood_still_s: vec![0.0; n],
            stalled_s: vec![0.0; n],
            yields: vec![[0; Yield::ALL.len()]; n],
            last: vec![(false, None); n],
        }
    }

    /// One update's supervisor decision for agent `a` over a period of `t_c_s`.
    /// (a yield begins when its kind or its goal changes).
    pub fn decided(
        &mut self,
        a: AgentId,
        stalled: bool,
        yielding: Option<(Yield, Vec2)>,
        t_c_s: f64,
    ) {
        let i = a.index();
        if i >= self.last.len() {
            return;
        }
        if stalled {
            self.stalled_s[i] += t_c_s;
        }
        if let Some((y, _)) = yielding {
            if self.last[i].1 != yielding {
                self.yields[i][y as usize - 1] += 1;
            }
        }
        self.last[i] = (stalled, yielding);
    }

    /// What agent `a` executed over `[from_s, to_s]`: `moved_m` from start to end.
    pub fn executed(&mut self, a: AgentId, moved_m: f64, from_s: f64, to_s: f64) {
        if let Some(s) = self.stood_still_s.get_mut(a.index()) {
            if moved_m < STILL_M {
                *s += (to_s - from_s).max(0.0);
            }
        }
    }

    /// The agent's flags at the last update it navigated in.
    pub fn last(&self, i: usize) -> (bool, Option<Yield>) {
        self.last
            .get(i)
            .map_or((false, None), |&(s, y)| (s, y.map(|(y, _)| y)))
    }
}

/// The liveness part of summary.json.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LivenessSummary {
    /// Yields begun, by why: `deadlock` (the chosen agent of a cycle of
    /// stalled agents), `cascade` (backing towards an agent giving way),
    /// `dead_agent` (stalled before agents at rest only), `stuck` (stalled
    /// with nothing ahead), `passage` (waits for a one-way passage).
    pub yields: std::collections::BTreeMap<&'static str, u32>,
    /// Deadlocks found and resolved: every yield but the cascades and the
    /// passage waits.
    pub deadlocks_resolved: u32,
    /// Agents the supervisor saw stalled at some update.
    pub agents_stalled: usize,
    /// The most time one agent stood still while navigating, s.
    pub stood_still_max_s: f64,
    /// Why the run did not complete (`None`: it did, or it was stopped).
    pub incomplete: Option<Incomplete>,
}

/// Why a run did not complete, and who.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Incomplete {
    /// `deadlock` (agents stalled at the end, waiting for one another or
    /// giving way), `blocked_by_dead_agent` (agents stalled before dead
    /// agents), `livelock` (an agent changing resources more than
    /// [`LIVELOCK_CHANGES`] times), `time_limit` (agents still on their way),
    /// `not_released` (agents never released: their start never cleared),
    /// `impossible` (every agent not done is proven to have no way to any of
    /// its resources past the obstacles and the dead agents).
    pub reason: &'static str,
    /// The agents not done (1-based).
    pub agents: Vec<u16>,
    /// Those of them stalled or giving way at the end (1-based).
    pub stalled: Vec<u16>,
    /// Those of them proven to have no way to any of their resources
    /// (`shared_types::roadmap::Reach::apart`; 1-based).
    pub impossible: Vec<u16>,
    /// One line for people.
    pub text: String,
}

/// Resource changes of one agent past which its not arriving is a livelock.
pub const LIVELOCK_CHANGES: usize = 20;

/// The summary of `t`; `not_done` the agents that did not complete (0-based),
/// `released` whether each was released, `changes` each one's resource
/// changes, `dead_near` whether a dead agent stands within reach of it,
/// `no_way` whether it is proven that no way leads it to any of its resources.
pub fn summarize(
    t: &Tracker,
    not_done: &[usize],
    released: &[bool],
    changes: &[usize],
    dead_near: &dyn Fn(usize) -> bool,
    no_way: &dyn Fn(usize) -> bool,
) -> LivenessSummary {
    let mut yields = std::collections::BTreeMap::new();
    for y in Yield::ALL {
        let n: u32 = t.yields.iter().map(|c| c[y as usize - 1]).sum();
        yields.insert(y.name(), n);
    }
    let deadlocks_resolved = yields
        .iter()
        .filter(|(k, _)| **k != Yield::Cascade.name() && **k != Yield::Passage.name())
        .map(|(_, v)| v)
        .sum();
    let incomplete = (!not_done.is_empty()).then(|| {
        let one = |v: &[usize]| v.iter().map(|&i| i as u16 + 1).collect::<Vec<u16>>();
        let stalled: Vec<usize> = not_done
            .iter()
            .copied()
            .filter(|&i| {
                let (s, y) = t.last(i);
                s || y.is_some()
            })
            .collect();
        let unreleased: Vec<usize> = not_done
            .iter()
            .copied()
            .filter(|&i| !released.get(i).copied().unwrap_or(false))
            .collect();
        let flipping: Vec<usize> = not_done
            .iter()
            .copied()
            .filter(|&i| changes.get(i).copied().unwrap_or(0) > LIVELOCK_CHANGES)
            .collect();
        let by_dead: Vec<usize> = stalled.iter().copied().filter(|&i| dead_near(i)).collect();
        let impossible: Vec<usize> = not_done.iter().copied().filter(|&i| no_way(i)).collect();
        let list = |v: &[usize]| {
            one(v)
                .iter()
                .map(|a| format!("A{a}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let (reason, text) = if impossible.len() == not_done.len() {
            (
                "impossible",
                format!(
                    "impossible: no way past the dead agents keeps the plans' clearances, for {}",
                    list(&impossible)
                ),
            )
        } else if !by_dead.is_empty() {
            (
                "blocked_by_dead_agent",
                format!("blocked by a dead agent: {}", list(&by_dead)),
            )
        } else if stalled.len() >= 2 {
            (
                "deadlock",
                format!(
                    "deadlock: {} stalled, waiting for one another",
                    list(&stalled)
                ),
            )
        } else if !flipping.is_empty() {
            (
                "livelock",
                format!(
                    "livelock: {} changed resources more than {LIVELOCK_CHANGES} times",
                    list(&flipping)
                ),
            )
        } else if !stalled.is_empty() {
            ("deadlock", format!("stalled: {}", list(&stalled)))
        } else if unreleased.len() == not_done.len() {
            (
                "not_released",
                format!("never released (start not clear): {}", list(&unreleased)),
            )
        } else {
            (
                "time_limit",
                format!("still on their way at the time limit: {}", list(not_done)),
            )
        };
        Incomplete {
            reason,
            agents: one(not_done),
            stalled: one(&stalled),
            impossible: one(&impossible),
            text,
        }
    });
    LivenessSummary {
        yields,
        deadlocks_resolved,
        agents_stalled: t.stalled_s.iter().filter(|&&s| s > 0.0).count(),
        stood_still_max_s: t.stood_still_s.iter().copied().fold(0.0, f64::max),
        incomplete,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A yield is counted when it begins, not at every update it lasts;
    /// standing still is the time of the periods without motion.
    #[test]
    fn yields_count_once_and_stillness_adds_up() {
        let mut t = Tracker::new(2);
        for k in 0..6 {
            let y = (2..5)
                .contains(&k)
                .then_some((Yield::Deadlock, Vec2::new(1.0, 2.0)));
            t.decided(AgentId(0), k >= 1, y, 0.5);
            t.executed(
                AgentId(0),
                if k < 4 { 0.0 } else { 0.7 },
                0.5 * k as f64,
                0.5 * (k + 1) as f64,
            );
        }
        assert_eq!(t.yields[0], [1, 0, 0, 0, 0]);
        assert_eq!(t.stalled_s[0], 2.5);
        assert_eq!(t.stood_still_s[0], 2.0);
        let s = summarize(&t, &[], &[true, true], &[0, 0], &|_| false, &|_| false);
        assert_eq!(
            (s.deadlocks_resolved, s.agents_stalled, s.incomplete),
            (1, 1, None)
        );
    }

    /// The reason names the agents: stalled ones in a deadlock, before a dead
    /// agent, flip-flopping ones, or simply late.
    #[test]
    fn an_incomplete_run_says_why() {
        let mut t = Tracker::new(3);
        for a in 0..2 {
            t.decided(AgentId(a), true, None, 0.5);
        }
        let s = summarize(&t, &[0, 1], &[true; 3], &[0; 3], &|_| false, &|_| false);
        let i = s.incomplete.unwrap_or_else(|| panic!("incomplete"));
        assert_eq!(
            (i.reason, i.agents.clone(), i.stalled.clone()),
            ("deadlock", vec![1, 2], vec![1, 2])
        );
        assert!(i.text.contains("A1, A2"), "{}", i.text);
        let s = summarize(&t, &[0], &[true; 3], &[0; 3], &|i| i == 0, &|_| false);
        assert_eq!(
            s.incomplete.map(|i| i.reason),
            Some("blocked_by_dead_agent")
        );
        let s = summarize(&t, &[2], &[true; 3], &[0, 0, 30], &|_| false, &|_| false);
        assert_eq!(s.incomplete.map(|i| i.reason), Some("livelock"));
        let s = summarize(&t, &[2], &[true; 3], &[0; 3], &|_| false, &|_| false);
        assert_eq!(s.incomplete.map(|i| i.reason), Some("time_limit"));
        let s = summarize(&t, &[2], &[true, true, false], &[0; 3], &|_| false, &|_| {
            false
        });
        assert_eq!(s.incomplete.map(|i| i.reason), Some("not_released"));
        // Proven impossible for every agent not done: said so, whatever else.
        let s = summarize(&t, &[0, 1], &[true; 3], &[0; 3], &|_| true, &|_| true);
        let i = s.incomplete.unwrap_or_else(|| panic!("incomplete"));
        assert_eq!((i.reason, i.impossible), ("impossible", vec![1, 2]));
        // For one of two only: the other's reason stands.
        let s = summarize(&t, &[0, 1], &[true; 3], &[0; 3], &|_| false, &|i| i == 0);
        let i = s.incomplete.unwrap_or_else(|| panic!("incomplete"));
        assert_eq!((i.reason, i.impossible), ("deadlock", vec![1]));
    }
}
