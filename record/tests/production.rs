//! A shift played to its end on the in-process engine: each product's legs,
//! and the shift's metrics against the hand-computed ones.

use std::sync::atomic::AtomicBool;

use factory::production::{wip_at, Leg, LegKind, Production};
use record::run::{play, Ending, RunRecord, Silent};
use scenario::config::Scenario;

/// Two agents, one product type of two operations, two products.
const SMALL: &str = r#"
[scenario]
name = "small-shift"
seed = 3
time_limit_s = 300.0

[planning]
t_c_s = 0.5
t_p_s = 1.0
v_max_mps = 1.0
d_safe_m = 1.0
xi_m = 0.25
r_com_m = 5.0
control_points = 10
anticipation = true

[floor]
min = [0.0, 0.0]
max = [20.0, 12.0]

[shift]
duration_s = 60.0
agents = 2
parking = [[6.0, 10.5], [10.0, 10.5]]

[[resources]]
name = "L1"
kind = "load"
input = [2.0, 6.0]
output = [4.0, 6.0]
opt_s = 2.0

[[resources]]
name = "M1"
input = [8.0, 6.0]
output = [10.0, 6.0]
opt_s = 5.0

[[resources]]
name = "M2"
input = [14.0, 6.0]
output = [16.0, 6.0]
opt_s = 4.0

[[resources]]
name = "U1"
kind = "unload"
input = [18.0, 6.0]
output = [18.0, 3.0]
opt_s = 3.0

[[products]]
name = "P"
schedule_s = [0.0, 1.0]
due_allowance_s = 60.0
[[products.operations]]
candidates = ["M1"]
[[products.operations]]
candidates = ["M2"]
"#;

fn small_run() -> (Scenario, RunRecord) {
    let sc = scenario::config::parse(SMALL, "small").unwrap_or_else(|e| panic!("{e}"));
    let fleet = factory::specs::fleet(&sc, sc.seed);
    let mut eng = engines::inprocess::InProcess::new(&sc, &fleet, sc.seed);
    let rec = play(&sc, &fleet, &mut eng, &AtomicBool::new(false), &mut Silent)
        .unwrap_or_else(|e| panic!("{e}"));
    (sc, rec)
}

#[test]
fn each_product_goes_load_operations_unload_then_its_agent_parks() {
    let (_, rec) = small_run();
    let p = rec.production.as_ref().expect("a shift");
    assert_eq!(rec.ending, Ending::Done);
    assert!(rec.collisions.is_empty(), "{:?}", rec.collisions);
    assert_eq!(p.products.len(), 2);
    for (k, prod) in p.products.iter().enumerate() {
        let legs: Vec<&Leg> = p.legs.iter().filter(|l| l.product == Some(k)).collect();
        let route: Vec<(LegKind, Option<&str>)> = legs
            .iter()
            .map(|l| (l.kind, l.resource.as_deref()))
            .collect();
        assert_eq!(
            route,
            vec![
                (LegKind::Load, Some("L1")),
                (LegKind::Operation, Some("M1")),
                (LegKind::Operation, Some("M2")),
                (LegKind::Unload, Some("U1")),
            ],
            "product {k}"
        );
        // Each leg starts when the one before it is done, and runs its
        // processing after its arrival and its queue.
        for w in legs.windows(2) {
            assert_eq!(Some(w[1].ready_s), w[0].completion_s);
        }
        for l in &legs {
            let (ta, st, ct) = (
                l.arrival_s.unwrap(),
                l.start_s.unwrap(),
                l.completion_s.unwrap(),
            );
            assert!(l.released_s.unwrap() >= l.ready_s && ta > l.released_s.unwrap());
            assert!(st >= ta && (ct - st - l.opt_s).abs() < 1e-9);
        }
        assert_eq!(prod.delivered_s, legs[3].completion_s);
        assert_eq!(
            legs.iter().map(|l| l.opt_s).collect::<Vec<_>>(),
            vec![2.0, 5.0, 4.0, 3.0]
        );
        // Its agent then parked at a free place.
        let agent = legs[0].agent;
        let after = p.legs.iter().rfind(|l| l.agent == agent).unwrap();
        assert_eq!(after.kind, LegKind::Park);
        assert!(after
            .resource
            .as_deref()
            .is_some_and(|r| r.starts_with('P')));
        assert!(after.arrival_s.unwrap() >= prod.delivered_s.unwrap());
    }
    // FIFO at each machine: the second product's operation starts when
    // the first one's is done, if it arrived before.
    for m in ["M1", "M2"] {
        let at: Vec<&Leg> = p
            .legs
            .iter()
            .filter(|l| l.resource.as_deref() == Some(m))
            .collect();
        assert_eq!(at.len(), 2);
        let (a, b) = if at[0].arrival_s <= at[1].arrival_s {
            (at[0], at[1])
        } else {
            (at[1], at[0])
        };
        let free = a.completion_s.unwrap();
        assert!((b.start_s.unwrap() - b.arrival_s.unwrap().max(free)).abs() < 1e-9);
    }
    // The first product went to the agent parked nearest L1's input.
    assert_eq!(p.products[0].agent, Some(1));
    assert_eq!(p.products[1].agent, Some(2));
}

#[test]
fn the_shift_metrics_are_the_hand_computed_ones() {
    let (sc, rec) = small_run();
    let p = rec.production.as_ref().expect("a shift");
    let end = rec.tally.updates as f64 * 0.5;
    let s = p.summary(&sc, end, &rec.breakdowns);
    // Ideal delivery: load 2 s, 4 m to M1, 5 s, 4 m to M2, 4 s, 2 m to
    // U1, 3 s, at 1 m/s: 24 s after release.
    assert!((p.products[0].ideal_s - 24.0).abs() < 1e-9);
    assert!((p.products[1].ideal_s - 25.0).abs() < 1e-9);
    let d: Vec<f64> = p.products.iter().map(|x| x.delivered_s.unwrap()).collect();
    let flow = [d[0] - 0.0, d[1] - 1.0];
    let t = &s.per_type[0];
    assert_eq!((t.released, t.delivered), (2, 2));
    assert!((t.flow_mean_s.unwrap() - (flow[0] + flow[1]) / 2.0).abs() < 1e-9);
    assert!((t.flow_max_s.unwrap() - flow[0].max(flow[1])).abs() < 1e-9);
    let tard = |i: usize| (d[i] - (i as f64 + 60.0)).max(0.0);
    let early = |i: usize| (i as f64 + 60.0 - d[i]).max(0.0);
    assert!((t.tardiness_mean_s.unwrap() - (tard(0) + tard(1)) / 2.0).abs() < 1e-9);
    assert!((t.earliness_mean_s.unwrap() - (early(0) + early(1)) / 2.0).abs() < 1e-9);
    let pp = |i: usize| 100.0 * (i as f64 + 60.0 - d[i]) / (60.0 - 24.0);
    assert!((t.p_percent_mean.unwrap() - (pp(0) + pp(1)) / 2.0).abs() < 1e-9);
    // Both delivered inside the 60 s shift: 2 per minute is 120 per hour.
    assert!(d.iter().all(|&x| x <= 60.0), "{d:?}");
    assert!((s.throughput_per_h - 120.0).abs() < 1e-9);
    // M1 processed two 5 s operations over the run.
    let m1 = s.utilization.iter().find(|u| u.name == "M1").unwrap();
    assert_eq!(m1.operations, 2);
    assert!((m1.utilization - 10.0 / end).abs() < 1e-12);
    // WIP: one product at 0.5 s, two at 1.5 s, none after both left.
    assert_eq!(wip_at(&p.products, 0.5), 1);
    assert_eq!(wip_at(&p.products, 1.5), 2);
    assert_eq!(wip_at(&p.products, d[0].max(d[1]) + 0.1), 0);
    assert_eq!(s.wip[0], [0.0, 1.0]);
    // P% per operation (25) from each leg's due date and ideal.
    let legs: Vec<&Leg> = p.legs.iter().filter(|l| l.kind != LegKind::Park).collect();
    let want: Vec<f64> = legs
        .iter()
        .map(|l| 100.0 * (l.due_s - l.completion_s.unwrap()) / (l.due_s - l.ideal_s.unwrap()).abs())
        .collect();
    let mean = want.iter().sum::<f64>() / want.len() as f64;
    assert!((s.p_percent_operations_mean.unwrap() - mean).abs() < 1e-9);
    // Operation due dates: the product's less the least processing after.
    let first: Vec<f64> = legs
        .iter()
        .filter(|l| l.product == Some(0))
        .map(|l| l.due_s)
        .collect();
    assert_eq!(first, vec![60.0 - 12.0, 60.0 - 7.0, 60.0 - 3.0, 60.0]);
}

#[test]
fn random_arrivals_are_seeded_and_within_the_shift() {
    let text = SMALL.replace("schedule_s = [0.0, 1.0]", "rate_per_h = 600.0");
    let sc = scenario::config::parse(&text, "small").unwrap_or_else(|e| panic!("{e}"));
    let sh = sc.shift.as_ref().unwrap();
    let a = Production::new(&sc, sh, 2, 1);
    let b = Production::new(&sc, sh, 2, 1);
    let c = Production::new(&sc, sh, 2, 2);
    let times = |p: &Production| p.products.iter().map(|x| x.released_s).collect::<Vec<_>>();
    assert_eq!(times(&a), times(&b));
    assert_ne!(times(&a), times(&c));
    assert!(times(&a).windows(2).all(|w| w[0] <= w[1]));
    assert!(times(&a).iter().all(|&t| (0.0..60.0).contains(&t)));
    // 600 per hour over a minute: about 10.
    assert!((3..=20).contains(&a.products.len()), "{}", a.products.len());
}
