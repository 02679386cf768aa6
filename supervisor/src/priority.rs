//! Individual performance `IP_i` (4), the priority order and neighbour sets.

use shared_types::{AgentState, JobSpec, PlanningParams, ResourceSite, Vec2};

/// Individual performance (4): the share of the allowed transport time already
/// used up (elapsed time plus straight-line time left to the current resource),
/// or 1 (highest) when the spec can no longer be met or the ratio is undefined.
pub fn individual_performance(
    tau_s: f64,
    state: &AgentState,
    spec: &JobSpec,
    resource_input: Vec2,
    wait_s: f64,
    params: &PlanningParams,
) -> f64 {
    let opt = spec.opt_at(state.resource).unwrap_or(0.0);
    let num = tau_s - spec.t_init_s + state.position.dist(resource_input) / params.v_max_mps;
    let den = spec.due_s - spec.t_init_s - opt - wait_s;
    if den <= 0.0 {
        return 1.0;
    }
    let ind = num / den;
    if (0.0..=1.0).contains(&ind) {
        ind
    } else {
        1.0
    }
}

/// `true` when `a` has priority over `b` (5), read as: larger `IP` first, ties by
/// smaller agent id. A strict total order, identical wherever it is computed.
#[inline]
pub fn outranks(ip_a: f64, id_a: u16, ip_b: f64, id_b: u16) -> bool {
    ip_a > ip_b || (ip_a == ip_b && id_a < id_b)
}

/// Active agent indices sorted from highest to lowest priority.
pub fn priority_order(ips: &[f64], active: &[bool]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..ips.len()).filter(|&i| active[i]).collect();
    order.sort_by(|&a, &b| {
        if outranks(ips[a], a as u16, ips[b], b as u16) {
            std::cmp::Ordering::Less
        } else if a == b {
            std::cmp::Ordering::Equal
        } else {
            std::cmp::Ordering::Greater
        }
    });
    order
}

/// The priority order with hysteresis: starting from the previous order (agents
/// new to it placed by [`outranks`]), an agent moves ahead of another only when its
/// `IP` exceeds the other's by more than `hysteresis`. With `hysteresis = 0` and no
/// previous order this is exactly [`priority_order`]. The result is a permutation of
/// the active agents, computed once by the supervisor, so every agent sees the same
/// order.
pub fn priority_order_with_hysteresis(
    ips: &[f64],
    active: &[bool],
    previous: &[usize],
    hysteresis: f64,
) -> Vec<usize> {
    priority_order_locked(ips, active, previous, hysteresis, |_, _| false)
}

/// As [`priority_order_with_hysteresis`], and an agent never overtakes one it is
/// `locked` behind (e.g. a neighbour heading to the same resource: the arrival
/// order, once set, is kept).
pub fn priority_order_locked(
    ips: &[f64],
    active: &[bool],
    previous: &[usize],
    hysteresis: f64,
    locked: impl Fn(usize, usize) -> bool,
) -> Vec<usize> {
    let n = ips.len();
    let mut was = vec![usize::MAX; n];
    for (k, &i) in previous.iter().enumerate() {
        if i < n {
            was[i] = k;
        }
    }
    // Previous order first (still active ones), then newcomers by IP.
    let mut seq: Vec<usize> = previous
        .iter()
        .copied()
        .filter(|&i| i < n && active[i])
        .collect();
    let newcomers = priority_order(
        ips,
        &(0..n)
            .map(|i| active[i] && was[i] == usize::MAX)
            .collect::<Vec<_>>(),
    );
    seq.extend(newcomers);
    let beats = |x: usize, y: usize| {
        if was[x] != usize::MAX && was[y] != usize::MAX {
            if was[x] < was[y] {
                ips[x] >= ips[y] - hysteresis || locked(x, y)
            } else {
                ips[x] > ips[y] + hysteresis && !locked(x, y)
            }
        } else {
            outranks(ips[x], x as u16, ips[y], y as u16)
        }
    };
    let mut order: Vec<usize> = Vec::with_capacity(seq.len());
    for x in seq {
        let mut pos = order.len();
        while pos > 0 && beats(x, order[pos - 1]) {
            pos -= 1;
        }
        order.insert(pos, x);
    }
    order
}

/// Neighbours (3): `|p_i - p_j| < R_com`.
#[inline]
pub fn are_neighbours(a: &AgentState, b: &AgentState, params: &PlanningParams) -> bool {
    a.position.dist(b.position) < params.r_com_m
}

/// The input point of `r`.
pub fn input_of(resources: &[ResourceSite], r: shared_types::ResourceId) -> Vec2 {
    resources
        .get(r.index())
        .map(|s| s.input)
        .unwrap_or(Vec2::ZERO)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn priority_order_is_total_and_permutation_invariant(
            ips in proptest::collection::vec(prop_oneof![Just(0.5f64), Just(1.0f64), 0.0f64..1.0], 1..40)
        ) {
            let n = ips.len();
            // Strict total order: exactly one of a>b, b>a for a != b; transitive.
            for a in 0..n {
                prop_assert!(!outranks(ips[a], a as u16, ips[a], a as u16));
                for b in 0..n {
                    if a != b {
                        prop_assert!(outranks(ips[a], a as u16, ips[b], b as u16) ^ outranks(ips[b], b as u16, ips[a], a as u16));
                    }
                    for c in 0..n {
                        if outranks(ips[a], a as u16, ips[b], b as u16) && outranks(ips[b], b as u16, ips[c], c as u16) {
                            prop_assert!(outranks(ips[a], a as u16, ips[c], c as u16));
                        }
                    }
                }
            }
            // Every agent computing the order from the same values gets the same one,
            // whatever order it lists the agents in.
            let order = priority_order(&ips, &vec![true; n]);
            let mut rev: Vec<usize> = (0..n).rev().collect();
            rev.sort_by(|&a, &b| order.iter().position(|&x| x == a).cmp(&order.iter().position(|&x| x == b)));
            prop_assert_eq!(&rev, &order);
            for w in order.windows(2) {
                prop_assert!(outranks(ips[w[0]], w[0] as u16, ips[w[1]], w[1] as u16));
            }
        }
    }

    proptest! {
        #[test]
        fn hysteresis_order_is_a_permutation_respecting_clear_differences(
            ips in proptest::collection::vec(0.0f64..1.0, 1..30),
            prev_seed in 0u64..1000,
        ) {
            let n = ips.len();
            let active = vec![true; n];
            // Some previous order: a rotation of the ids, missing the last one.
            let prev: Vec<usize> = (0..n.saturating_sub(1)).map(|k| (k + prev_seed as usize) % n).collect();
            let order = priority_order_with_hysteresis(&ips, &active, &prev, 0.05);
            let mut sorted = order.clone();
            sorted.sort_unstable();
            prop_assert_eq!(sorted, (0..n).collect::<Vec<_>>());
            // Without hysteresis and history it is the plain order.
            prop_assert_eq!(priority_order_with_hysteresis(&ips, &active, &[], 0.0), priority_order(&ips, &active));
            // Adjacent agents are never out of order by more than the hysteresis.
            for w in order.windows(2) {
                prop_assert!(ips[w[0]] >= ips[w[1]] - 0.05 - 1e-12);
            }
        }
    }

    #[test]
    fn hysteresis_keeps_the_previous_order_for_close_values() {
        let ips = [0.50, 0.52];
        let active = [true, true];
        // 0 was ahead: 1 does not overtake by 0.02 < 0.05.
        assert_eq!(
            priority_order_with_hysteresis(&ips, &active, &[0, 1], 0.05),
            vec![0, 1]
        );
        // By 0.1 it does.
        let ips = [0.50, 0.60];
        assert_eq!(
            priority_order_with_hysteresis(&ips, &active, &[0, 1], 0.05),
            vec![1, 0]
        );
    }

    #[test]
    fn locked_agents_keep_their_order() {
        let ips = [0.2, 0.3, 0.9];
        let active = [true; 3];
        // 1 would overtake 0 (by more than 0.05) but is locked behind it; 2 is free.
        let order = priority_order_locked(&ips, &active, &[0, 1, 2], 0.05, |a, b| {
            (a == 1 && b == 0) || (a == 0 && b == 1)
        });
        assert_eq!(order, vec![2, 0, 1]);
    }

    #[test]
    fn ip_saturates_when_spec_cannot_be_met() {
        let params = PlanningParams::default();
        let mut spec = JobSpec {
            due_s: 20.0,
            ..Default::default()
        };
        spec.candidates.push(shared_types::ResourceId(0));
        spec.opt_s[0] = 1.0;
        let st = AgentState {
            position: Vec2::new(0.0, 0.0),
            ..Default::default()
        };
        // 15 m at 1.5 m/s = 10 s of 20 - 1 - 4 = 15 s allowed.
        let ip = individual_performance(0.0, &st, &spec, Vec2::new(15.0, 0.0), 4.0, &params);
        assert!((ip - 10.0 / 15.0).abs() < 1e-12);
        // Far away: cannot be met.
        let ip = individual_performance(0.0, &st, &spec, Vec2::new(100.0, 0.0), 4.0, &params);
        assert_eq!(ip, 1.0);
        // Non-positive denominator.
        let ip = individual_performance(0.0, &st, &spec, Vec2::new(1.0, 0.0), 30.0, &params);
        assert_eq!(ip, 1.0);
    }
}
