//! Job specs: explicit from the config, or drawn from its random rules with the
//! run seed (the paper's rules are unpublished; ours are algorithm.md §7's reading,
//! documented in `configs/performance.toml`).

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use shared_types::{AgentId, FixedVec, JobSpec, ResourceId, MAX_CANDIDATES};

use crate::morm::Morm;
use scenario::config::{AgentsSpec, Scenario};

/// The specs of every agent, and the initial waiting time of every resource.
#[derive(Debug, Clone, PartialEq)]
pub struct Fleet {
    pub specs: Vec<JobSpec>,
    pub initial_wait_s: Vec<f64>,
    /// The run seed the fleet was drawn with (a shift's arrivals draw from it).
    pub seed: u64,
}

pub fn fleet(sc: &Scenario, seed: u64) -> Fleet {
    match &sc.agents {
        AgentsSpec::Explicit(list) => Fleet {
            specs: list
                .iter()
                .enumerate()
                .map(|(i, a)| {
                    let mut s = JobSpec {
                        reserved: [0; 6],
                        reserved_2: [0; 4],
                        agent: AgentId(i as u16),
                        start: a.start,
                        t_init_s: a.t_init_s,
                        due_s: a.due_s,
                        candidates: FixedVec::new(),
                        opt_s: [0.0; MAX_CANDIDATES],
                    };
                    for (k, (&c, &o)) in a.candidates.iter().zip(&a.opt_s).enumerate() {
                        s.candidates.push(c);
                        s.opt_s[k] = o;
                    }
                    s
                })
                .collect(),
            initial_wait_s: sc.wait_s.clone(),
            seed,
        },
        // A shift: every agent parked at its place at first (its spec only
        // says where; M.O.R.M. gives it its legs).
        AgentsSpec::Shift(n) => Fleet {
            specs: (0..*n)
                .map(|i| {
                    let place = sc.shift.as_ref().and_then(|s| s.parking.get(i)).copied();
                    let mut s = JobSpec {
                        reserved: [0; 6],
                        reserved_2: [0; 4],
                        agent: AgentId(i as u16),
                        start: place
                            .and_then(|b| sc.resources.get(b.index()))
                            .map_or(shared_types::Vec2::ZERO, |r| r.input),
                        t_init_s: 0.0,
                        due_s: crate::production::PARK_SLACK_S,
                        candidates: FixedVec::new(),
                        opt_s: [0.0; MAX_CANDIDATES],
                    };
                    if let Some(b) = place {
                        s.candidates.push(b);
                    }
                    s
                })
                .collect(),
            initial_wait_s: sc.wait_s.clone(),
            seed,
        },
        AgentsSpec::Random(r) => {
            let mut rng = ChaCha8Rng::seed_from_u64(agent::mix_seed(&[seed, 0x5bec]));
            let nres = sc.resources.len();
            let initial_wait_s: Vec<f64> = (0..nres)
                .map(|_| uniform(&mut rng, r.initial_wait_s))
                .collect();
            let v = sc.params.v_max_mps;
            let morm = Morm::new(sc.queue, &initial_wait_s);
            let mut released_at = vec![0usize; nres];
            let specs = (0..r.agents)
                .map(|i| {
                    let home = rng.random_range(0..nres);
                    let t_init = released_at[home] as f64 * r.release_gap_s;
                    released_at[home] += 1;
                    let start = sc.resources[home].output;
                    let mut others: Vec<usize> = (0..nres).filter(|&b| b != home).collect();
                    others.shuffle(&mut rng);
                    let count = rng.random_range(r.candidates.0..=r.candidates.1);
                    let mut chosen: Vec<usize> = others[..count].to_vec();
                    chosen.sort_unstable();
                    let opt = uniform(&mut rng, r.opt_s);
                    // Ideal completion with the initial queues (what M.O.R.M. knows
                    // when it writes the spec), plus a random slack.
                    let ct_bar = chosen
                        .iter()
                        .map(|&b| {
                            let t_a = t_init + start.dist(sc.resources[b].input) / v;
                            morm.completion_if_arriving(b, t_a, opt)
                        })
                        .fold(f64::INFINITY, f64::min);
                    let due = ct_bar + uniform(&mut rng, r.due_slack_s);
                    let mut s = JobSpec {
                        reserved: [0; 6],
                        reserved_2: [0; 4],
                        agent: AgentId(i as u16),
                        start,
                        t_init_s: t_init,
                        due_s: due,
                        candidates: FixedVec::new(),
                        opt_s: [0.0; MAX_CANDIDATES],
                    };
                    for (k, &b) in chosen.iter().enumerate() {
                        s.candidates.push(ResourceId(b as u8));
                        s.opt_s[k] = opt;
                    }
                    s
                })
                .collect();
            Fleet {
                specs,
                initial_wait_s,
                seed,
            }
        }
    }
}

fn uniform(rng: &mut ChaCha8Rng, (lo, hi): (f64, f64)) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// Ideal completion `ct_bar` (25) of `s`: a straight drive at `v_max` from
/// `T_init` into the queue `morm` has now, at the best candidate.
pub fn ideal_completion_s(sc: &Scenario, morm: &Morm, s: &JobSpec) -> f64 {
    let v = sc.params.v_max_mps;
    s.candidates
        .iter()
        .enumerate()
        .map(|(k, &b)| {
            let t_a = s.t_init_s + s.start.dist(sc.resources[b.index()].input) / v;
            morm.completion_if_arriving(b.index(), t_a, s.opt_s[k])
        })
        .fold(f64::INFINITY, f64::min)
}

/// The fleet at full load from the first update (`capacity --release all`):
/// every agent released at 0 s from its own start, a spot of a grid over the
/// floor `1.2 (d_safe + xi)` apart, clear of the floor's edge and of every
/// obstacle by `d_safe / 2 + xi` and of every resource input and output by
/// `d_safe + xi`, the spots drawn with the seed. Each agent keeps its drawn
/// candidates and processing times; its due date keeps its slack over its
/// ideal completion (25). An error when the floor has too few spots.
pub fn released_at_once(sc: &Scenario, fleet: &Fleet) -> Result<Fleet, String> {
    let p = sc.params;
    let room = p.d_safe_m + p.xi_m;
    let gap = 1.2 * room;
    let (lo, hi) = (p.floor_min, p.floor_max);
    let edge = p.d_safe_m / 2.0 + p.xi_m;
    let sites = sc.resources.iter().flat_map(|r| [r.input, r.output]);
    let clear = |q: shared_types::Vec2| {
        q.x >= lo.x + edge
            && q.x <= hi.x - edge
            && q.y >= lo.y + edge
            && q.y <= hi.y - edge
            && sc
                .obstacles
                .iter()
                .all(|o| q.dist(o.center) >= o.radius_m + edge)
            && sites.clone().all(|s| q.dist(s) >= room)
    };
    let (cols, rows) = (
        ((hi.x - lo.x) / gap).floor() as usize,
        ((hi.y - lo.y) / gap).floor() as usize,
    );
    let mut spots: Vec<shared_types::Vec2> = (0..rows)
        .flat_map(|r| (0..cols).map(move |c| (c, r)))
        .map(|(c, r)| {
            shared_types::Vec2::new(lo.x + gap * (c as f64 + 0.5), lo.y + gap * (r as f64 + 0.5))
        })
        .filter(|&q| clear(q))
        .collect();
    let n = fleet.specs.len();
    if spots.len() < n {
        return Err(format!(
            "error: --release all: the floor holds {} starts {gap:.2} m apart, clear of its edge, obstacles and resources; {n} agents asked\n",
            spots.len()
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(agent::mix_seed(&[fleet.seed, 0xa11]));
    spots.shuffle(&mut rng);
    let morm = Morm::new(sc.queue, &fleet.initial_wait_s);
    let ideal = |s: &JobSpec| ideal_completion_s(sc, &morm, s);
    let specs = fleet
        .specs
        .iter()
        .zip(spots)
        .map(|(s, start)| {
            let slack = s.due_s - ideal(s);
            let moved = JobSpec {
                start,
                t_init_s: 0.0,
                ..*s
            };
            JobSpec {
                due_s: ideal(&moved) + slack,
                ..moved
            }
        })
        .collect();
    Ok(Fleet {
        specs,
        ..fleet.clone()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(name: &str, text: &str, agents: usize) -> Scenario {
        let sc = scenario::config::parse(text, name).unwrap_or_else(|e| panic!("{e}"));
        sc.with_agents(agents).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Every agent at once: released at 0 s, each on its own spot, every two
    /// farther apart than the release rule's `d_safe + xi`, all on the floor
    /// and clear of the obstacles; the drawn jobs are kept.
    #[test]
    fn released_at_once_spreads_the_fleet_over_the_floor() {
        let text = include_str!("../../configs/obstacles.toml");
        let sc = scenario("obstacles.toml", text, 150);
        let drawn = fleet(&sc, 3);
        let all = released_at_once(&sc, &drawn).unwrap_or_else(|e| panic!("{e}"));
        let p = sc.params;
        for (a, d) in all.specs.iter().zip(&drawn.specs) {
            assert_eq!(a.t_init_s, 0.0);
            assert_eq!((a.candidates, a.opt_s), (d.candidates, d.opt_s));
            assert!(a.start.x > p.floor_min.x && a.start.y < p.floor_max.y);
            for o in &sc.obstacles {
                assert!(a.start.dist(o.center) >= o.radius_m + p.d_safe_m / 2.0);
            }
            for b in &all.specs {
                if b.agent != a.agent {
                    assert!(a.start.dist(b.start) > p.d_safe_m + p.xi_m);
                }
            }
        }
        assert_eq!(
            all,
            released_at_once(&sc, &drawn).unwrap_or_else(|e| panic!("{e}"))
        );
        // 3.9 m apart, the floor holds fewer than 150.
        let mut crowd = sc.clone();
        crowd.params.d_safe_m = 3.0;
        let err = released_at_once(&crowd, &drawn).err().unwrap_or_default();
        assert!(err.contains("150 agents asked"), "{err}");
    }
}
