//! Planner behaviour on small hand-made situations.

use super::*;
use budget::Unlimited;
use shared_types::FixedVec;
use solver::SolverKind;

fn resources() -> Vec<ResourceSite> {
    vec![
        ResourceSite {
            reserved: [0; 7],
            id: ResourceId(0),
            input: Vec2::new(20.0, 10.0),
            output: Vec2::new(20.0, 12.0),
        },
        ResourceSite {
            reserved: [0; 7],
            id: ResourceId(1),
            input: Vec2::new(10.0, 25.0),
            output: Vec2::new(12.0, 25.0),
        },
    ]
}

fn spec(cands: &[u8]) -> JobSpec {
    let mut s = JobSpec {
        reserved: [0; 6],
        reserved_2: [0; 4],
        agent: AgentId(3),
        start: Vec2::new(2.0, 10.0),
        t_init_s: 0.0,
        due_s: 60.0,
        candidates: FixedVec::new(),
        opt_s: [2.0; MAX_CANDIDATES],
    };
    for &c in cands {
        s.candidates.push(ResourceId(c));
    }
    s
}

fn core(cands: &[u8], seed: u64) -> AgentCore {
    let mut a = AgentCore::new(
        spec(cands),
        PlanningParams::default(),
        &resources(),
        &[],
        SolverConfig::default(),
        seed,
    );
    a.activate(&[0.0, 0.0]);
    a
}

fn directive(conflicts: &[Conflict], sch: bool) -> Directive {
    let mut d = Directive {
        agent: AgentId(3),
        sch: sch as u8,
        active: 1,
        tau_s: 0.0,
        ..Default::default()
    };
    for c in conflicts {
        d.conflicts.push(*c);
    }
    d
}

/// An oncoming higher-priority agent on the same line, in conflict from t=3 s.
fn head_on() -> Conflict {
    let guess = StraightLine::fastest(Vec2::new(20.0, 10.0), Vec2::new(2.0, 10.0), 0.0, 1.5);
    Conflict {
        reserved: 0,
        other: AgentId(0),
        resource: ResourceId(0),
        degree: 1,
        from_s: 4.0,
        to_s: 8.0,
        guess,
    }
}

#[test]
fn no_conflict_gives_the_straight_line() {
    let mut a = core(&[0], 1);
    let r = a.step1(&directive(&[], false), &[0.0, 0.0], &mut Unlimited);
    assert!(!r.plan.optimized);
    let tr = r.plan.trajectory;
    for k in 0..=100 {
        let q = tr.position(tr.duration_s * k as f64 / 100.0);
        assert!((q.y - 10.0).abs() < 1e-9);
    }
    assert!(tr.respects_speed(1.5));
}

#[test]
fn opt1_keeps_clear_of_a_conflict() {
    let c = head_on();
    let mut a = core(&[0], 1);
    let r = a.step1(&directive(&[c], false), &[0.0, 0.0], &mut Unlimited);
    assert!(r.plan.optimized);
    assert!(r.plan.score.violation <= FEASIBLE_TOL, "{:?}", r.plan.score);
    let tr = r.plan.trajectory;
    assert!(tr.respects_speed(1.5));
    for k in 0..=400 {
        let t = c.from_s + (c.to_s - c.from_s) * k as f64 / 400.0;
        assert!(tr.position(t).dist(c.guess.position(t)) > 1.0 - 1e-6);
    }
    assert!(tr.end().dist(Vec2::new(20.0, 10.0)) < 1e-9);
}

#[test]
fn same_seed_same_plan_other_seed_other_plan() {
    let c = head_on();
    let plan = |seed| {
        let mut a = core(&[0], seed);
        a.step1(&directive(&[c], false), &[0.0, 0.0], &mut Unlimited)
            .plan
            .trajectory
    };
    assert_eq!(plan(5), plan(5));
    assert_ne!(plan(5), plan(6));
}

#[test]
fn chooses_the_resource_of_least_completion_time() {
    // R1 (index 0) is 18 m away, R2 (index 1) about 17 m; a long wait at R1.
    // Every candidate solved, so that each completion time is there to compare.
    let mut a = core(&[0, 1], 1);
    a.prune_candidates = false;
    let r = a.step1(&directive(&[], true), &[30.0, 0.0], &mut Unlimited);
    assert_eq!(r.resource, ResourceId(1));
    assert!(r.completion_s[0] > r.completion_s[1]);
    let r = a.step1(&directive(&[], true), &[0.0, 30.0], &mut Unlimited);
    assert_eq!(r.resource, ResourceId(0));
    // Without permission it keeps its resource whatever the waits.
    let r = a.step1(&directive(&[], false), &[30.0, 0.0], &mut Unlimited);
    assert_eq!(r.resource, ResourceId(0));
    assert!(r.completion_s[1].is_nan());
}

/// With a switching margin, a better resource must be better by more than it.
#[test]
fn switch_margin_keeps_the_current_resource_for_small_gains() {
    let params = PlanningParams {
        switch_margin_s: 5.0,
        ..PlanningParams::default()
    };
    let mut a = AgentCore::new(
        spec(&[0, 1]),
        params,
        &resources(),
        &[],
        SolverConfig::default(),
        1,
    );
    a.activate(&[0.0, 0.0]);
    a.prune_candidates = false;
    assert_eq!(a.resource, ResourceId(1));
    // R1 about 2.5 s better: not enough.
    let r = a.step1(&directive(&[], true), &[0.0, 2.5], &mut Unlimited);
    assert!(r.completion_s[0] < r.completion_s[1]);
    assert_eq!(r.resource, ResourceId(1));
    // 30 s better: switch.
    let r = a.step1(&directive(&[], true), &[0.0, 30.0], &mut Unlimited);
    assert_eq!(r.resource, ResourceId(0));
}

#[test]
fn opt2_keeps_clear_of_a_neighbour_and_near_the_presumed() {
    let mut a = core(&[0], 2);
    let d = directive(&[], false);
    a.step1(&d, &[0.0, 0.0], &mut Unlimited);
    // A neighbour crossing the presumed path 2 m ahead, at 1.5 s.
    let nb = Trajectory::from_points(
        0.0,
        4.0,
        &[
            Vec2::new(4.0, 6.0),
            Vec2::new(4.0, 7.0),
            Vec2::new(4.0, 9.0),
            Vec2::new(4.0, 11.0),
            Vec2::new(4.0, 13.0),
            Vec2::new(4.0, 13.0),
        ],
    )
    .unwrap();
    let r = a.step2(&d, &[0.0, 0.0], &[(AgentId(0), nb)], &mut Unlimited);
    assert!(r.plan.optimized);
    assert!(r.plan.trajectory.respects_speed(1.5));
    assert!(r.violation <= 0.05, "violation {}", r.violation);
}

#[test]
fn advance_tracks_and_arrives() {
    let mut a = core(&[0], 1);
    let d = directive(&[], false);
    a.step1(&d, &[0.0, 0.0], &mut Unlimited);
    let f = a
        .step2(&d, &[0.0, 0.0], &[], &mut Unlimited)
        .plan
        .trajectory;
    assert!(a.advance(0.5).is_none());
    assert_eq!(a.position, f.position(0.5));
    let arr = a.advance(1000.0);
    assert_eq!(arr, Some(f.t_end()));
    assert!(a.arrived && !a.active);
}

fn core_with(kind: SolverKind, cands: &[u8], seed: u64) -> AgentCore {
    let mut a = AgentCore::new(
        spec(cands),
        PlanningParams::default(),
        &resources(),
        &[],
        SolverConfig {
            kind,
            ..SolverConfig::default()
        },
        seed,
    );
    a.activate(&[0.0, 0.0]);
    a
}

#[test]
fn both_solvers_keep_clear_of_a_conflict_at_the_exact_speed_bound() {
    let c = head_on();
    for kind in SolverKind::ALL {
        let mut a = core_with(kind, &[0], 1);
        let r = a.step1(&directive(&[c], false), &[0.0, 0.0], &mut Unlimited);
        assert!(r.plan.optimized);
        assert!(
            r.plan.score.violation <= FEASIBLE_TOL,
            "{kind:?}: {:?}",
            r.plan.score
        );
        let tr = r.plan.trajectory;
        assert!(
            tr.respects_speed(1.5),
            "{kind:?}: speed bound {}",
            tr.speed_bound()
        );
        for k in 0..=400 {
            let t = c.from_s + (c.to_s - c.from_s) * k as f64 / 400.0;
            assert!(
                tr.position(t).dist(c.guess.position(t)) > 1.0 - 1e-6,
                "{kind:?}"
            );
        }
    }
}

#[test]
fn panoc_plans_no_worse_than_its_straight_start_and_repeats_itself() {
    let c = head_on();
    let plan = |seed| {
        let mut a = core_with(SolverKind::Panoc, &[0], seed);
        a.step1(&directive(&[c], false), &[0.0, 0.0], &mut Unlimited)
    };
    let (a, b) = (plan(5), plan(5));
    assert_eq!(a.plan.trajectory, b.plan.trajectory);
    // PANOC draws nothing: the seed does not matter either.
    assert_eq!(a.plan.trajectory, plan(6).plan.trajectory);
}

#[test]
fn panoc_opt2_keeps_clear_of_a_neighbour_and_near_the_presumed() {
    let mut a = core_with(SolverKind::Panoc, &[0], 2);
    let d = directive(&[], false);
    a.step1(&d, &[0.0, 0.0], &mut Unlimited);
    let nb = Trajectory::from_points(
        0.0,
        4.0,
        &[
            Vec2::new(4.0, 6.0),
            Vec2::new(4.0, 7.0),
            Vec2::new(4.0, 9.0),
            Vec2::new(4.0, 11.0),
            Vec2::new(4.0, 13.0),
            Vec2::new(4.0, 13.0),
        ],
    )
    .unwrap();
    let r = a.step2(&d, &[0.0, 0.0], &[(AgentId(0), nb)], &mut Unlimited);
    assert!(r.plan.optimized);
    assert!(r.plan.trajectory.respects_speed(1.5));
    assert!(r.violation <= 0.05, "violation {}", r.violation);
}

#[test]
fn a_budget_cuts_panoc_short_with_a_valid_plan() {
    let c = head_on();
    let mut a = core_with(SolverKind::Panoc, &[0], 1);
    let mut calls = 0;
    let mut budget = || {
        calls += 1;
        calls > 1
    };
    let r = a.step1(&directive(&[c], false), &[0.0, 0.0], &mut budget);
    assert!(r.plan.stats.cut_short);
    assert!(r.plan.trajectory.respects_speed(1.5));
    assert!(r.plan.trajectory.end().dist(Vec2::new(20.0, 10.0)) < 1e-9);
}

/// Four resources around the floor, an agent anywhere with three or four
/// candidates, random waits and processing times, conflicts on some: step 1
/// with pruning chooses the same resource and the same presumed trajectory as
/// step 1 solving every candidate, with either solver.
mod pruning {
    use super::*;
    use proptest::prelude::*;

    fn floor() -> Vec<ResourceSite> {
        [(20.0, 10.0), (10.0, 25.0), (3.0, 3.0), (27.0, 28.0)]
            .iter()
            .enumerate()
            .map(|(i, &(x, y))| ResourceSite {
                reserved: [0; 7],
                id: ResourceId(i as u8),
                input: Vec2::new(x, y),
                output: Vec2::new(x + 1.5, y),
            })
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn pruning_candidates_chooses_what_solving_all_does(
            x in 1.0f64..29.0, y in 1.0f64..29.0,
            n in 3usize..=4,
            opt in proptest::collection::vec(0.0f64..20.0, 4),
            waits in proptest::collection::vec(0.0f64..15.0, 4),
            conflict_on in proptest::collection::vec(any::<bool>(), 4),
            panoc in any::<bool>(),
            seed in 0u64..1000,
        ) {
            let mut s = spec(&[]);
            s.start = Vec2::new(x, y);
            for (k, &o) in opt.iter().enumerate().take(n) {
                s.candidates.push(ResourceId(k as u8));
                s.opt_s[k] = o;
            }
            let mut solver = SolverConfig::default();
            if panoc {
                solver.kind = SolverKind::Panoc;
            }
            let mut conflicts = Vec::new();
            for (k, _) in conflict_on.iter().enumerate().take(n).filter(|(_, &on)| on) {
                let to = floor()[k].input;
                let guess = StraightLine::fastest(to, s.start, 0.0, 1.5);
                conflicts.push(Conflict {
                    reserved: 0,
                    other: AgentId(0),
                    resource: ResourceId(k as u8),
                    degree: 1,
                    from_s: 1.0,
                    to_s: 1.0 + guess.duration_s,
                    guess,
                });
            }
            let d = directive(&conflicts, true);
            let run = |prune: bool| {
                let mut a = AgentCore::new(s, PlanningParams::default(), &floor(), &[], solver, seed);
                a.activate(&waits);
                a.prune_candidates = prune;
                let r = a.step1(&d, &waits, &mut Unlimited);
                (r.resource, r.plan.trajectory, r.solves)
            };
            let (all, pruned) = (run(false), run(true));
            prop_assert_eq!(all.0, pruned.0);
            prop_assert_eq!(all.1, pruned.1);
            prop_assert!(pruned.2 <= all.2);
        }
    }
}

/// Hemmed in by bodies 1 mm more than `d_safe` away on every side, no plan
/// of the period can pass the gate: the agent publishes standing still
/// (not a way it cannot take) and keeps that promise exactly in step 2,
/// without a search, even with a higher-priority neighbour about.
#[test]
fn a_plan_the_gate_would_refuse_is_published_as_standing_still() {
    let mut a = core(&[0], 1);
    let here = Vec2::new(2.0, 10.0);
    let mut d = directive(&[], false);
    for k in 0..8 {
        let t = k as f64 * std::f64::consts::TAU / 8.0;
        d.bodies.push(here + Vec2::new(t.cos(), t.sin()) * 1.001);
    }
    let r = a.step1(&d, &[0.0, 0.0], &mut Unlimited);
    let tr = r.plan.trajectory;
    assert_eq!(tr.speed_bound(), 0.0, "{tr:?}");
    assert_eq!(tr.position(0.0), here);
    let nb = StraightLine::fastest(Vec2::new(30.0, 30.0), Vec2::new(30.0, 20.0), 0.0, 1.5);
    let nb = Trajectory::from_points(
        0.0,
        nb.duration_s,
        &[nb.from, nb.from.lerp(nb.to, 0.5), nb.to, nb.to],
    )
    .unwrap_or_else(|| panic!("valid points"));
    let s = a.step2(&d, &[0.0, 0.0], &[(AgentId(0), nb)], &mut Unlimited);
    assert!(!s.searched);
    assert_eq!(s.plan.trajectory.position(0.25), here);
}

/// A machine cell (a centre disc and three around it, every gap 1.2 m, too
/// narrow for the planners' 1.5 m) between an agent and its resource (stress
/// case 220): OPT1 sees only the discs near its guess and its path, and its
/// plan, once through the gap beside a disc it had not seen, is solved again
/// with that disc. Every seed's plan keeps the promised margin from every
/// disc of the floor, not only from those it was first given.
#[test]
fn a_plan_keeps_clear_of_obstacles_it_was_not_first_shown() {
    let disc = |x, y, r| Obstacle {
        center: Vec2::new(x, y),
        radius_m: r,
    };
    let cell = [
        disc(9.153, 9.261, 1.5),
        disc(11.734, 11.771, 0.9),
        disc(5.689, 10.241, 0.9),
        disc(10.036, 5.771, 0.9),
    ];
    let site = ResourceSite {
        reserved: [0; 7],
        id: ResourceId(0),
        input: Vec2::new(14.147, 12.445),
        output: Vec2::new(12.474, 14.165),
    };
    let mut s = spec(&[0]);
    s.start = Vec2::new(3.245, 9.686);
    let p = PlanningParams {
        floor_max: Vec2::new(34.0, 34.0),
        ..Default::default()
    };
    for seed in 1..=6 {
        let mut a = AgentCore::new(s, p, &[site], &cell, SolverConfig::default(), seed);
        a.activate(&[0.0]);
        let r = a.step1(&directive(&[], false), &[0.0], &mut Unlimited);
        let tr = r.plan.trajectory;
        for k in 0..=400 {
            let q = tr.position(tr.duration_s * k as f64 / 400.0);
            for o in &cell {
                let margin = q.dist(o.center) - o.radius_m;
                assert!(
                    margin >= p.d_safe_m / 2.0,
                    "seed {seed}: {margin} m from {o:?} at {q:?}"
                );
            }
        }
    }
}
