//! Job specs: explicit from the config, or drawn from its random rules with the
//! run seed (the paper's rules are unpublished; ours are algorithm.md §7's reading,
//! documented in `configs/performance.toml`).

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use shared_types::{AgentId, FixedVec, JobSpec, ResourceId, MAX_CANDIDATES};

use crate::config::{AgentsSpec, Scenario};
use crate::morm::Morm;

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
