//! Supervisor properties on random floors.

use super::*;
use proptest::prelude::*;
use shared_types::{FixedVec, Vec2};

fn resources() -> Vec<ResourceSite> {
    [
        (13.0, 30.0),
        (3.0, 16.0),
        (27.0, 16.0),
        (3.0, 3.0),
        (27.0, 4.0),
    ]
    .iter()
    .enumerate()
    .map(|(k, &(x, y))| ResourceSite {
        reserved: [0; 7],
        id: ResourceId(k as u8),
        input: Vec2::new(x, y),
        output: Vec2::new(x, y + 3.0),
    })
    .collect()
}

fn spec(i: usize, start: Vec2, due: f64, cands: &[u8]) -> JobSpec {
    let mut s = JobSpec {
        reserved: [0; 6],
        reserved_2: [0; 4],
        agent: AgentId(i as u16),
        start,
        t_init_s: 0.0,
        due_s: due,
        candidates: FixedVec::new(),
        opt_s: [3.0; shared_types::MAX_CANDIDATES],
    };
    for &c in cands {
        s.candidates.push(ResourceId(c));
    }
    s
}

fn state(i: usize, p: Vec2, r: u8) -> AgentState {
    AgentState {
        agent: AgentId(i as u16),
        active: 1,
        resource: ResourceId(r),
        position: p,
        ..Default::default()
    }
}

type Fleet = (Vec<AgentState>, Vec<JobSpec>);

fn fleet_strategy() -> impl Strategy<Value = Fleet> {
    proptest::collection::vec(
        (1.0f64..29.0, 1.0f64..32.0, 20.0f64..80.0, 0u8..5, 0u8..5),
        2..14,
    )
    .prop_map(|v| {
        let mut states = Vec::new();
        let mut specs = Vec::new();
        for (i, (x, y, due, a, b)) in v.into_iter().enumerate() {
            let cands: Vec<u8> = if a == b { vec![a] } else { vec![a, b] };
            states.push(state(i, Vec2::new(x, y), a));
            specs.push(spec(i, Vec2::new(x, y), due, &cands));
        }
        (states, specs)
    })
}

fn run(states: &[AgentState], specs: &[JobSpec]) -> Vec<Directive> {
    let params = PlanningParams::default();
    let mut sup = Supervisor::new(params, &resources(), states.len());
    let mut out = Vec::new();
    // Two updates: agents may schedule from their second update on.
    sup.update(
        0,
        0.0,
        states,
        specs,
        Published::waits(&[1.0; 5]),
        &[],
        &mut out,
    );
    sup.update(
        1,
        0.0,
        states,
        specs,
        Published::waits(&[1.0; 5]),
        &[],
        &mut out,
    );
    out
}

proptest! {
    #[test]
    fn scheduling_permissions_never_go_to_two_neighbours((states, specs) in fleet_strategy()) {
        let out = run(&states, &specs);
        let p = PlanningParams::default();
        for a in 0..out.len() {
            for b in a + 1..out.len() {
                if out[a].sch == 1 && out[b].sch == 1 {
                    prop_assert!(states[a].position.dist(states[b].position) >= p.r_com_m);
                }
            }
        }
        // Only agents with a choice get it, and one of them always does.
        for (d, s) in out.iter().zip(&specs) {
            prop_assert!(d.sch == 0 || s.candidates.len() > 1);
        }
        if specs.iter().any(|s| s.candidates.len() > 1) {
            prop_assert!(out.iter().any(|d| d.sch == 1));
        }
    }

    #[test]
    fn ranks_are_a_permutation_and_hp_is_higher_ranked((states, specs) in fleet_strategy()) {
        let out = run(&states, &specs);
        let mut ranks: Vec<u16> = out.iter().map(|d| d.rank).collect();
        ranks.sort();
        prop_assert_eq!(ranks, (0..out.len() as u16).collect::<Vec<_>>());
        for d in &out {
            for h in d.hp.iter() {
                prop_assert!(out[h.agent.index()].rank < d.rank);
            }
        }
    }

    /// Every time the guesses of an agent (to its presumed resource) and of a
    /// higher-priority agent come closer than d_safe, a conflict covers it, and
    /// every conflict is real: matches a brute-force dense check.
    #[test]
    fn conflicts_match_dense_check((states, specs) in fleet_strategy()) {
        let p = PlanningParams::default();
        let out = run(&states, &specs);
        let res = resources();
        let guess = |i: usize| {
            let d = &out[i];
            let k = specs[i].candidates.iter().position(|&c| c == d.presumed_resource).unwrap();
            StraightLine::fastest(states[i].position, res[d.presumed_resource.index()].input, 0.0, p.v_max_mps)
                .with_duration(d.guess_duration_s[k])
        };
        for i in 0..out.len() {
            let gi = guess(i);
            for j in 0..out.len() {
                if out[j].rank >= out[i].rank {
                    continue;
                }
                let gj = guess(j);
                let until = gi.t_end().min(gj.t_end());
                let mine: Vec<&Conflict> = out[i].conflicts.iter()
                    .filter(|c| c.other.index() == j && c.resource == out[i].presumed_resource)
                    .collect();
                prop_assert_eq!(out[i].conflicts_dropped, 0);
                for k in 0..=2000 {
                    let t = until * k as f64 / 2000.0;
                    let close = gi.position(t).dist(gj.position(t)) < p.d_safe_m;
                    let covered = mine.iter().any(|c| t >= c.from_s - 1e-7 && t <= c.to_s + 1e-7);
                    let near_edge = mine.iter().any(|c| (t - c.from_s).abs() < 1e-6 || (t - c.to_s).abs() < 1e-6);
                    if !near_edge {
                        prop_assert_eq!(close, covered, "agents {} {} t {}", i, j, t);
                    }
                }
                for c in &mine {
                    prop_assert_eq!(c.guess, gj);
                    prop_assert!(c.degree >= 1);
                }
            }
        }
    }
}

/// Two agents crossing: whichever has the higher priority, the other one gets the
/// same conflict interval (detection is symmetric).
#[test]
fn conflict_detection_is_symmetric_in_priority() {
    let a = Vec2::new(3.0, 10.0);
    let b = Vec2::new(11.09, 3.21);
    // A0 goes right to R3 (27,16), A1 up to R1 (13,30): both reach (11.7, 12.2) at 6 s.
    let states = vec![state(0, a, 2), state(1, b, 0)];
    let specs_a_first = vec![spec(0, a, 20.0, &[2]), spec(1, b, 200.0, &[0])];
    let specs_b_first = vec![spec(0, a, 200.0, &[2]), spec(1, b, 20.0, &[0])];
    let out1 = run(&states, &specs_a_first);
    let out2 = run(&states, &specs_b_first);
    assert!(out1[0].rank == 0 && out2[1].rank == 0);
    assert_eq!(out1[0].conflicts.len(), 0);
    assert_eq!(out2[1].conflicts.len(), 0);
    let c1 = out1[1].conflicts.as_slice();
    let c2 = out2[0].conflicts.as_slice();
    assert_eq!(c1.len(), 1, "crossing agents must conflict");
    assert_eq!(c2.len(), 1);
    assert!((c1[0].from_s - c2[0].from_s).abs() < 1e-9);
    assert!((c1[0].to_s - c2[0].to_s).abs() < 1e-9);
}

/// A new agent keeps the resource chosen at release for its first update.
#[test]
fn no_scheduling_at_the_first_update() {
    let p0 = Vec2::new(10.0, 10.0);
    let states = vec![state(0, p0, 0)];
    let specs = vec![spec(0, p0, 60.0, &[0, 1])];
    let mut sup = Supervisor::new(PlanningParams::default(), &resources(), 1);
    let mut out = Vec::new();
    sup.update(
        0,
        0.0,
        &states,
        &specs,
        Published::waits(&[1.0; 5]),
        &[],
        &mut out,
    );
    assert_eq!(out[0].sch, 0);
    sup.update(
        1,
        0.5,
        &states,
        &specs,
        Published::waits(&[1.0; 5]),
        &[],
        &mut out,
    );
    assert_eq!(out[0].sch, 1);
}

/// Deadlock rule (10): a lower-priority neighbour presumed at the same resource is
/// made to arrive at least d_safe / v_max later.
#[test]
fn deadlock_rule_orders_arrivals() {
    let p = PlanningParams::default();
    let s0 = Vec2::new(24.0, 16.0);
    let s1 = Vec2::new(24.5, 17.0);
    let states = vec![state(0, s0, 2), state(1, s1, 2)];
    let specs = vec![spec(0, s0, 10.0, &[2]), spec(1, s1, 100.0, &[2])];
    let out = run(&states, &specs);
    assert_eq!(out[0].rank, 0);
    let t0 = out[0].guess_duration_s[0];
    let t1 = out[1].guess_duration_s[0];
    assert!(t1 >= t0 + p.deadlock_gap_s() - 1e-12);
}

proptest! {
    /// Every other agent on the floor within stopping reach, and every resting
    /// (dead) one, is a body of each directive, nearest first.
    #[test]
    fn bodies_are_every_agent_within_stopping_reach(
        (states, specs) in fleet_strategy(),
        resting in proptest::collection::vec((1.0f64..29.0, 1.0f64..32.0), 0..3),
    ) {
        let params = PlanningParams::default();
        let resting: Vec<Vec2> = resting.into_iter().map(|(x, y)| Vec2::new(x, y)).collect();
        let mut sup = Supervisor::new(params, &resources(), states.len());
        let mut out = Vec::new();
        sup.update(0, 0.0, &states, &specs, Published::waits(&[1.0; 5]), &resting, &mut out);
        let reach = params.stop_reach_m();
        for (i, d) in out.iter().enumerate() {
            let me = states[i].position;
            let mut want: Vec<Vec2> = states
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, s)| s.position)
                .chain(resting.iter().copied())
                .filter(|q| me.dist(*q) <= reach)
                .collect();
            want.sort_by(|a, b| me.dist(*a).total_cmp(&me.dist(*b)));
            prop_assert_eq!(d.bodies.len(), want.len());
            for (got, w) in d.bodies.iter().zip(&want) {
                prop_assert!((me.dist(*got) - me.dist(*w)).abs() < 1e-12);
            }
            prop_assert_eq!(d.bodies_dropped, 0);
        }
    }
}

/// More higher-priority neighbours than fit: the nearest are kept, in priority
/// order, and the nearest dropped one is reported.
#[test]
fn hp_overflow_keeps_the_nearest() {
    let params = PlanningParams {
        r_com_m: 100.0,
        ..PlanningParams::default()
    };
    let n = shared_types::MAX_NEIGHBOURS + 7;
    // Agent 0 last in priority (latest due date), the others on a line.
    let mut states = Vec::new();
    let mut specs = Vec::new();
    for i in 0..n {
        let p = Vec2::new(2.0 + 1.5 * i as f64 / 2.0, 10.0 + (i % 2) as f64 * 3.0);
        states.push(state(i, p, 0));
        let due = if i == 0 { 500.0 } else { 30.0 };
        specs.push(spec(i, p, due, &[0]));
    }
    let mut sup = Supervisor::new(params, &resources(), n);
    let mut out = Vec::new();
    let stats = sup.update(
        0,
        0.0,
        &states,
        &specs,
        Published::waits(&[1.0; 5]),
        &[],
        &mut out,
    );
    let d = &out[0];
    assert_eq!(d.rank as usize, n - 1);
    assert_eq!(d.hp.len(), shared_types::MAX_NEIGHBOURS);
    assert_eq!(d.hp_dropped, 6);
    assert!(stats.neighbours_dropped >= 6);
    let me = states[0].position;
    let farthest_kept =
        d.hp.iter()
            .map(|h| me.dist(states[h.agent.index()].position))
            .fold(0.0, f64::max);
    assert!(farthest_kept <= d.hp_dropped_nearest_m);
    assert!(d
        .hp
        .as_slice()
        .windows(2)
        .all(|w| out[w[0].agent.index()].rank < out[w[1].agent.index()].rank));
}
