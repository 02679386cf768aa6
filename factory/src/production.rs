//! M.O.R.M. over a shift (algorithm.md §10 \[extension\]): products enter at load
//! stations by the config's release process, wait first come first served for
//! the nearest parked agent, which carries each through its routing (a load
//! leg, one leg per operation, an unload leg, each planned by the paper's
//! method unchanged) and then parks at the nearest free place. Also the
//! production record: every leg and every product, and the metrics.

use std::collections::VecDeque;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use shared_types::{AgentId, FixedVec, JobSpec, ResourceId, ResourceSite, Vec2, MAX_CANDIDATES};

use scenario::config::Scenario;
use scenario::shift::{Arrivals, Shift};

/// A parking leg's due date is this far after its ideal arrival, s: parking
/// is never urgent, so it yields in the priority order (4).
pub const PARK_SLACK_S: f64 = 600.0;

/// What a leg is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LegKind {
    /// To the product's load station, to load it.
    Load,
    /// To one of an operation's machines.
    Operation,
    /// To an unload station, to deliver the product.
    Unload,
    /// To a parking place.
    Park,
}

/// One leg as it happened: one job of the paper's kind (one trip to one of
/// some candidates, processing there).
#[derive(Debug, Clone, Serialize)]
pub struct Leg {
    /// Numbered from 1, as in every report.
    pub agent: u16,
    /// Index into [`Production::products`].
    pub product: Option<usize>,
    pub kind: LegKind,
    /// The operation's index in the routing (`Operation` legs), from 0.
    pub operation: usize,
    /// When the leg could start (`T_init`: its previous leg's completion), s.
    pub ready_s: f64,
    pub released_s: Option<f64>,
    /// The operation due date `odd` of the leg, s.
    pub due_s: f64,
    /// The ideal completion `ct_bar` (25), computed at release, s.
    pub ideal_s: Option<f64>,
    /// Where the agent arrived.
    pub resource: Option<String>,
    pub arrival_s: Option<f64>,
    /// When its processing began (after the queue), s.
    pub start_s: Option<f64>,
    pub completion_s: Option<f64>,
    /// Its processing time, s.
    pub opt_s: f64,
}

impl Leg {
    /// (25) for this leg.
    pub fn p_percent(&self) -> Option<f64> {
        p_percent(self.due_s, self.completion_s?, self.ideal_s?)
    }
}

/// (25): `100 (odd - ct) / |odd - ct_bar|`, `None` when the ideal meets the
/// due date exactly.
pub fn p_percent(due: f64, ct: f64, ideal: f64) -> Option<f64> {
    ((due - ideal).abs() > 1e-12).then(|| 100.0 * (due - ct) / (due - ideal).abs())
}

/// One product as it happened.
#[derive(Debug, Clone, Serialize)]
pub struct Product {
    /// Its product type's index.
    pub kind: usize,
    pub released_s: f64,
    /// The load station it entered at.
    #[serde(skip)]
    pub load: ResourceId,
    pub due_s: f64,
    /// Its ideal delivery: a straight drive at `v_max` between the stations of
    /// least drive-plus-processing time, no queue, no wait for an agent, s.
    pub ideal_s: f64,
    pub agent: Option<u16>,
    pub assigned_s: Option<f64>,
    pub delivered_s: Option<f64>,
    /// Its agent died with it: it is never delivered.
    pub lost: bool,
}

/// What an agent is doing.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Job {
    Parked {
        place: usize,
    },
    ToPark {
        place: usize,
    },
    /// Carrying `product` at `step`: 0 load, 1..=ops operations, ops + 1 unload.
    Carrying {
        product: usize,
        step: usize,
    },
    Dead,
}

#[derive(Debug, Clone)]
pub struct Production {
    shift: Shift,
    sites: Vec<ResourceSite>,
    names: Vec<String>,
    /// Load or unload time per resource id, s (0 elsewhere).
    station_s: Vec<f64>,
    v_max: f64,
    pub products: Vec<Product>,
    /// `products[..entered]` have been released.
    entered: usize,
    waiting: VecDeque<usize>,
    pub legs: Vec<Leg>,
    job: Vec<Job>,
    leg_of: Vec<Option<usize>>,
    /// The agent holding each parking place (parked there or heading there).
    holder: Vec<Option<usize>>,
}

impl Production {
    pub fn new(sc: &Scenario, shift: &Shift, n: usize, seed: u64) -> Self {
        let mut p = Self {
            shift: shift.clone(),
            sites: sc.resources.clone(),
            names: sc.resource_names.clone(),
            station_s: shift.station_s.clone(),
            v_max: sc.params.v_max_mps,
            products: Vec::new(),
            entered: 0,
            waiting: VecDeque::new(),
            legs: Vec::new(),
            job: (0..n).map(|i| Job::Parked { place: i }).collect(),
            leg_of: vec![None; n],
            holder: (0..shift.parking.len())
                .map(|k| (k < n).then_some(k))
                .collect(),
        };
        p.products = p.releases(seed);
        p
    }

    /// Every product of the shift, in release order: the schedules, and each
    /// rate as a Poisson process seeded by the run seed; each type's arrivals
    /// take its load stations in turn.
    fn releases(&self, seed: u64) -> Vec<Product> {
        let mut list: Vec<(f64, usize, usize)> = Vec::new();
        for (k, t) in self.shift.products.iter().enumerate() {
            let times: Vec<f64> = match &t.arrivals {
                Arrivals::Schedule(v) => v.clone(),
                Arrivals::Rate { per_h } => {
                    let mut rng =
                        ChaCha8Rng::seed_from_u64(agent::mix_seed(&[seed, 0x5817, k as u64]));
                    let mut at = 0.0;
                    let mut v = Vec::new();
                    loop {
                        let u: f64 = rng.random_range(f64::EPSILON..1.0);
                        at += -u.ln() * 3600.0 / per_h;
                        if at >= self.shift.duration_s {
                            break v;
                        }
                        v.push(at);
                    }
                }
            };
            list.extend(times.iter().enumerate().map(|(j, &at)| (at, k, j)));
        }
        list.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        list.into_iter()
            .map(|(at, k, j)| {
                let t = &self.shift.products[k];
                let load = t.load[j % t.load.len().max(1)];
                Product {
                    kind: k,
                    released_s: at,
                    load,
                    due_s: at + t.due_allowance_s,
                    ideal_s: self.ideal_delivery(k, load, at),
                    agent: None,
                    assigned_s: None,
                    delivered_s: None,
                    lost: false,
                }
            })
            .collect()
    }

    /// A product's ideal delivery (see [`Product::ideal_s`]).
    fn ideal_delivery(&self, kind: usize, load: ResourceId, at: f64) -> f64 {
        let t = &self.shift.products[kind];
        let mut now = at + self.station_s[load.index()];
        let mut pos = self.sites[load.index()].output;
        let step = |cands: &[(ResourceId, f64)], now: &mut f64, pos: &mut Vec2| {
            let best = cands
                .iter()
                .map(|&(b, o)| {
                    let s = &self.sites[b.index()];
                    (*now + pos.dist(s.input) / self.v_max + o, s.output)
                })
                .min_by(|a, b| a.0.total_cmp(&b.0));
            if let Some((t, out)) = best {
                *now = t;
                *pos = out;
            }
        };
        for op in &t.operations {
            let c: Vec<_> = op
                .candidates
                .iter()
                .copied()
                .zip(op.opt_s.iter().copied())
                .collect();
            step(&c, &mut now, &mut pos);
        }
        let c: Vec<_> = t
            .unload
            .iter()
            .map(|&b| (b, self.station_s[b.index()]))
            .collect();
        step(&c, &mut now, &mut pos);
        now
    }

    /// The candidates and processing times of `product`'s `step`.
    fn step_of(&self, product: usize, step: usize) -> (LegKind, usize, Vec<(ResourceId, f64)>) {
        let p = &self.products[product];
        let t = &self.shift.products[p.kind];
        let ops = t.operations.len();
        if step == 0 {
            (
                LegKind::Load,
                0,
                vec![(p.load, self.station_s[p.load.index()])],
            )
        } else if step <= ops {
            let op = &t.operations[step - 1];
            let c = op.candidates.iter().copied().zip(op.opt_s.iter().copied());
            (LegKind::Operation, step - 1, c.collect())
        } else {
            let c = t.unload.iter().map(|&b| (b, self.station_s[b.index()]));
            (LegKind::Unload, 0, c.collect())
        }
    }

    /// The operation due date of `product`'s `step`: its due date less the
    /// least processing still to come after that step (backward scheduling;
    /// travel not counted).
    fn step_due(&self, product: usize, step: usize) -> f64 {
        let t = &self.shift.products[self.products[product].kind];
        let least = |c: &[(ResourceId, f64)]| c.iter().map(|x| x.1).fold(f64::INFINITY, f64::min);
        let after: f64 = (step + 1..=t.operations.len() + 1)
            .map(|s| least(&self.step_of(product, s).2))
            .sum();
        self.products[product].due_s - after
    }

    /// Starts a new leg for agent `i` from `start` at `t`; returns its spec.
    fn leg(&mut self, i: usize, job: Job, start: Vec2, t: f64) -> JobSpec {
        let (kind, operation, cands, due, product) = match job {
            Job::Carrying { product, step } => {
                let (kind, op, c) = self.step_of(product, step);
                (kind, op, c, self.step_due(product, step), Some(product))
            }
            Job::ToPark { place } | Job::Parked { place } => {
                let b = self.shift.parking[place];
                let drive = start.dist(self.sites[b.index()].input) / self.v_max;
                (
                    LegKind::Park,
                    0,
                    vec![(b, 0.0)],
                    t + drive + PARK_SLACK_S,
                    None,
                )
            }
            Job::Dead => (LegKind::Park, 0, Vec::new(), t, None),
        };
        self.job[i] = job;
        let mut spec = JobSpec {
            reserved: [0; 6],
            reserved_2: [0; 4],
            agent: AgentId(i as u16),
            start,
            t_init_s: t,
            due_s: due,
            candidates: FixedVec::new(),
            opt_s: [0.0; MAX_CANDIDATES],
        };
        for (k, &(b, o)) in cands.iter().take(MAX_CANDIDATES).enumerate() {
            spec.candidates.push(b);
            spec.opt_s[k] = o;
        }
        self.leg_of[i] = Some(self.legs.len());
        self.legs.push(Leg {
            agent: i as u16 + 1,
            product,
            kind,
            operation,
            ready_s: t,
            released_s: None,
            due_s: due,
            ideal_s: None,
            resource: None,
            arrival_s: None,
            start_s: None,
            completion_s: None,
            opt_s: 0.0,
        });
        spec
    }

    /// Products whose release time has come join the queue (first come,
    /// first served).
    pub fn enter(&mut self, tau: f64) {
        while self
            .products
            .get(self.entered)
            .is_some_and(|p| p.released_s <= tau + 1e-9)
        {
            self.waiting.push_back(self.entered);
            self.entered += 1;
        }
    }

    /// Agent `i` came out of resource `b` at `t` (its processing done): the
    /// spec of its next leg.
    pub fn leave(&mut self, i: usize, b: ResourceId, t: f64) -> Option<JobSpec> {
        let out = self.sites.get(b.index())?.output;
        match self.job[i] {
            Job::Carrying { product, step } => {
                let last = self.shift.products[self.products[product].kind]
                    .operations
                    .len()
                    + 1;
                if step < last {
                    return Some(self.leg(
                        i,
                        Job::Carrying {
                            product,
                            step: step + 1,
                        },
                        out,
                        t,
                    ));
                }
                self.products[product].delivered_s = Some(t);
                Some(self.free(i, out, t))
            }
            _ => None,
        }
    }

    /// A free agent at `at`: the first waiting product, or the nearest free
    /// parking place.
    fn free(&mut self, i: usize, at: Vec2, t: f64) -> JobSpec {
        if let Some(p) = self.waiting.pop_front() {
            self.products[p].agent = Some(i as u16 + 1);
            self.products[p].assigned_s = Some(t);
            return self.leg(
                i,
                Job::Carrying {
                    product: p,
                    step: 0,
                },
                at,
                t,
            );
        }
        let place = (0..self.holder.len())
            .filter(|&k| self.holder[k].is_none())
            .min_by(|&a, &b| {
                let d = |k: usize| at.dist(self.sites[self.shift.parking[k].index()].input);
                d(a).total_cmp(&d(b)).then(a.cmp(&b))
            });
        match place {
            Some(k) => {
                self.holder[k] = Some(i);
                self.leg(i, Job::ToPark { place: k }, at, t)
            }
            // Every place is held (more agents than places cannot happen:
            // validated); stay out of the way at the agent's own.
            None => self.leg(i, Job::ToPark { place: i }, at, t),
        }
    }

    /// Waiting products go, first come first served, to the nearest parked
    /// agent (ties: the lowest id); returns the agents' new legs.
    pub fn assign_parked(&mut self, tau: f64, at: impl Fn(usize) -> Vec2) -> Vec<JobSpec> {
        let mut out = Vec::new();
        while let Some(&p) = self.waiting.front() {
            let load = self.sites[self.products[p].load.index()].input;
            let best = (0..self.job.len())
                .filter(|&i| matches!(self.job[i], Job::Parked { .. }))
                .min_by(|&a, &b| {
                    at(a)
                        .dist(load)
                        .total_cmp(&at(b).dist(load))
                        .then(a.cmp(&b))
                });
            let Some(i) = best else { break };
            self.waiting.pop_front();
            self.products[p].agent = Some(i as u16 + 1);
            self.products[p].assigned_s = Some(tau);
            out.push(self.leg(
                i,
                Job::Carrying {
                    product: p,
                    step: 0,
                },
                at(i),
                tau,
            ));
        }
        out
    }

    /// Agent `i`'s leg went onto the floor at `tau`, with ideal completion
    /// `ideal`; it no longer holds a parking place it leaves.
    pub fn released(&mut self, i: usize, tau: f64, ideal: f64) {
        if let Some(l) = self.leg_of[i] {
            self.legs[l].released_s = Some(tau);
            self.legs[l].ideal_s = Some(ideal);
        }
        if !matches!(self.job[i], Job::ToPark { .. }) {
            for h in &mut self.holder {
                if *h == Some(i) {
                    *h = None;
                }
            }
        }
    }

    /// Whether resource `b` is a parking place.
    pub fn is_parking(&self, b: ResourceId) -> bool {
        self.shift.parking.contains(&b)
    }

    /// Agent `i` arrived at parking place `b`: it rests there.
    pub fn parked(&mut self, i: usize, b: ResourceId, ta: f64) {
        if let Job::ToPark { place } = self.job[i] {
            self.job[i] = Job::Parked { place };
        }
        self.arrived(i, b, ta, ta, ta, 0.0);
    }

    /// Agent `i` arrived at `b` at `ta`; its processing runs `[start, ct]`.
    pub fn arrived(&mut self, i: usize, b: ResourceId, ta: f64, start: f64, ct: f64, opt: f64) {
        if let Some(l) = self.leg_of[i] {
            let leg = &mut self.legs[l];
            leg.resource = self.names.get(b.index()).cloned();
            leg.arrival_s = Some(ta);
            leg.start_s = Some(start);
            leg.completion_s = Some(ct);
            leg.opt_s = opt;
        }
    }

    /// A breakdown moved agent `i`'s completion to `ct`.
    pub fn delayed(&mut self, i: usize, ct: f64) {
        if let Some(l) = self.leg_of[i] {
            self.legs[l].completion_s = Some(ct);
        }
    }

    /// Agent `i` died: the product it carried is lost.
    pub fn failed(&mut self, i: usize) {
        if let Job::Carrying { product, .. } = self.job[i] {
            self.products[product].lost = true;
        }
        self.job[i] = Job::Dead;
    }

    /// Products delivered, and all of the shift's.
    pub fn delivered(&self) -> (usize, usize) {
        let d = self
            .products
            .iter()
            .filter(|p| p.delivered_s.is_some())
            .count();
        (d, self.products.len())
    }

    /// The shift is over and every product that entered left (or was lost).
    pub fn done(&self, tau: f64) -> bool {
        tau >= self.shift.duration_s
            && self.entered == self.products.len()
            && self
                .products
                .iter()
                .all(|p| p.delivered_s.is_some() || p.lost)
    }

    pub fn shift(&self) -> &Shift {
        &self.shift
    }
}

// ---------------------------------------------------------------- metrics

/// One product type's production metrics.
#[derive(Debug, Clone, Serialize)]
pub struct TypeSummary {
    pub name: String,
    pub released: usize,
    pub delivered: usize,
    /// Flow time: delivery less release, over the delivered products, s.
    pub flow_mean_s: Option<f64>,
    pub flow_max_s: Option<f64>,
    /// Tardiness `max(0, delivery - due)` and earliness `max(0, due -
    /// delivery)`, means over the delivered products, s.
    pub tardiness_mean_s: Option<f64>,
    pub tardiness_max_s: Option<f64>,
    pub earliness_mean_s: Option<f64>,
    pub late: usize,
    /// (25) per product: `100 (due - delivery) / |due - ideal delivery|`.
    pub p_percent_mean: Option<f64>,
}

/// One resource's use over the run.
#[derive(Debug, Clone, Serialize)]
pub struct ResourceUse {
    pub name: String,
    pub kind: scenario::shift::ResourceKind,
    pub operations: usize,
    /// Processing time, s (a breakdown's repair not included).
    pub busy_s: f64,
    pub down_s: f64,
    /// `busy_s` over the simulated time.
    pub utilization: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct BreakdownSummary {
    pub resource: String,
    pub at_s: f64,
    pub for_s: f64,
}

/// A shift's production metrics (summary.json `production`).
#[derive(Debug, Clone, Serialize)]
pub struct ProductionSummary {
    pub shift_s: f64,
    pub simulated_s: f64,
    pub released: usize,
    pub delivered: usize,
    /// Delivered before the shift's end (throughput counts these).
    pub delivered_in_shift: usize,
    /// Lost with an agent that died.
    pub lost: usize,
    /// Products per hour of shift.
    pub throughput_per_h: f64,
    pub per_type: Vec<TypeSummary>,
    /// (25) per operation leg (load, operations, unload), over those done.
    pub p_percent_operations_mean: Option<f64>,
    pub p_percent_operations_min: Option<f64>,
    pub legs: usize,
    pub late_legs: usize,
    pub utilization: Vec<ResourceUse>,
    /// Work in progress (released, not delivered), sampled every minute:
    /// `[t_s, products]`.
    pub wip: Vec<[f64; 2]>,
    pub wip_max: usize,
    pub wip_mean: f64,
    pub breakdowns: Vec<BreakdownSummary>,
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn max(v: &[f64]) -> Option<f64> {
    v.iter().copied().reduce(f64::max)
}

/// Work in progress at `t`: released at or before it, not yet delivered.
pub fn wip_at(products: &[Product], t: f64) -> usize {
    products.iter().filter(|p| p.in_progress_at(t)).count()
}

impl Product {
    /// Released at or before `t`, not yet delivered: work in progress.
    pub fn in_progress_at(&self, t: f64) -> bool {
        self.released_s <= t && self.delivered_s.is_none_or(|d| d > t)
    }
}

/// The flow, tardiness and P% of the released products of type `k`.
fn type_summary(name: &str, k: usize, released: &[&Product]) -> TypeSummary {
    let of: Vec<&&Product> = released.iter().filter(|p| p.kind == k).collect();
    let done: Vec<(&Product, f64)> = of
        .iter()
        .filter_map(|p| p.delivered_s.map(|d| (**p, d)))
        .collect();
    let flow: Vec<f64> = done.iter().map(|(p, d)| d - p.released_s).collect();
    let tard: Vec<f64> = done.iter().map(|(p, d)| (d - p.due_s).max(0.0)).collect();
    let early: Vec<f64> = done.iter().map(|(p, d)| (p.due_s - d).max(0.0)).collect();
    let pp: Vec<f64> = done
        .iter()
        .filter_map(|(p, d)| p_percent(p.due_s, *d, p.ideal_s))
        .collect();
    TypeSummary {
        name: name.to_string(),
        released: of.len(),
        delivered: done.len(),
        flow_mean_s: mean(&flow),
        flow_max_s: max(&flow),
        tardiness_mean_s: mean(&tard),
        tardiness_max_s: max(&tard),
        earliness_mean_s: mean(&early),
        late: tard.iter().filter(|&&x| x > 0.0).count(),
        p_percent_mean: mean(&pp),
    }
}

impl Production {
    /// The metrics of the run, `simulated_s` long, with its breakdowns.
    pub fn summary(
        &self,
        sc: &Scenario,
        simulated_s: f64,
        breakdowns: &[scenario::shift::Breakdown],
    ) -> ProductionSummary {
        let shift_s = self.shift.duration_s;
        let released: Vec<&Product> = self
            .products
            .iter()
            .filter(|p| p.released_s <= simulated_s)
            .collect();
        let per_type = self
            .shift
            .products
            .iter()
            .enumerate()
            .map(|(k, t)| type_summary(&t.name, k, &released))
            .collect();
        let work: Vec<&Leg> = self
            .legs
            .iter()
            .filter(|l| l.kind != LegKind::Park && l.completion_s.is_some_and(|c| c <= simulated_s))
            .collect();
        let pl: Vec<f64> = work.iter().filter_map(|l| l.p_percent()).collect();
        let utilization = (0..sc.resources.len())
            .filter(|&b| sc.kinds.get(b) != Some(&scenario::shift::ResourceKind::Parking))
            .map(|b| {
                let name = sc.resource_name(ResourceId(b as u8)).to_string();
                let here: Vec<&&Leg> = work
                    .iter()
                    .filter(|l| l.resource.as_deref() == Some(&name))
                    .collect();
                let busy: f64 = here.iter().map(|l| l.opt_s).sum();
                let down: f64 = breakdowns
                    .iter()
                    .filter(|x| x.resource.index() == b)
                    .map(|x| (x.at_s + x.for_s).min(simulated_s) - x.at_s.min(simulated_s))
                    .sum();
                ResourceUse {
                    name,
                    kind: sc
                        .kinds
                        .get(b)
                        .copied()
                        .unwrap_or(scenario::shift::ResourceKind::Machine),
                    operations: here.len(),
                    busy_s: busy,
                    down_s: down,
                    utilization: if simulated_s > 0.0 {
                        busy / simulated_s
                    } else {
                        0.0
                    },
                }
            })
            .collect();
        let minutes = (simulated_s / 60.0).floor() as usize;
        let wip: Vec<[f64; 2]> = (0..=minutes)
            .map(|m| {
                let t = m as f64 * 60.0;
                [t, wip_at(&self.products, t) as f64]
            })
            .collect();
        let delivered = released.iter().filter(|p| p.delivered_s.is_some()).count();
        let in_shift = released
            .iter()
            .filter(|p| p.delivered_s.is_some_and(|d| d <= shift_s))
            .count();
        ProductionSummary {
            shift_s,
            simulated_s,
            released: released.len(),
            delivered,
            delivered_in_shift: in_shift,
            lost: released.iter().filter(|p| p.lost).count(),
            throughput_per_h: in_shift as f64 / (shift_s / 3600.0),
            per_type,
            p_percent_operations_mean: mean(&pl),
            p_percent_operations_min: pl.iter().copied().reduce(f64::min),
            legs: work.len(),
            late_legs: work
                .iter()
                .filter(|l| l.completion_s.is_some_and(|c| c > l.due_s))
                .count(),
            utilization,
            wip_max: wip.iter().map(|w| w[1] as usize).max().unwrap_or(0),
            wip_mean: mean(&wip.iter().map(|w| w[1]).collect::<Vec<_>>()).unwrap_or(0.0),
            wip,
            breakdowns: breakdowns
                .iter()
                .map(|b| BreakdownSummary {
                    resource: sc.resource_name(b.resource).to_string(),
                    at_s: b.at_s,
                    for_s: b.for_s,
                })
                .collect(),
        }
    }

    /// `products.csv` and `legs.csv` into `dir`.
    pub fn write_csvs(&self, dir: &std::path::Path) -> anyhow::Result<()> {
        use anyhow::Context as _;
        let f = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v:.3}"));
        let mut products = csv_writer(dir, "products.csv")?;
        products.write_record([
            "product",
            "type",
            "released_s",
            "load",
            "due_s",
            "ideal_s",
            "agent",
            "assigned_s",
            "delivered_s",
            "flow_s",
            "lost",
        ])?;
        for (k, p) in self.products.iter().enumerate() {
            products.write_record([
                (k + 1).to_string(),
                text_cell(&self.shift.products[p.kind].name),
                format!("{:.3}", p.released_s),
                text_cell(self.names.get(p.load.index()).map_or("?", |s| s.as_str())),
                format!("{:.3}", p.due_s),
                format!("{:.3}", p.ideal_s),
                p.agent.map_or(String::new(), |a| a.to_string()),
                f(p.assigned_s),
                f(p.delivered_s),
                f(p.delivered_s.map(|d| d - p.released_s)),
                (p.lost as u8).to_string(),
            ])?;
        }
        products.flush().context("writing products.csv")?;
        let mut legs = csv_writer(dir, "legs.csv")?;
        legs.write_record([
            "agent",
            "product",
            "kind",
            "operation",
            "ready_s",
            "released_s",
            "due_s",
            "ideal_s",
            "resource",
            "arrival_s",
            "start_s",
            "completion_s",
            "opt_s",
            "p_percent",
        ])?;
        for l in &self.legs {
            let kind = serde_json::to_value(l.kind)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default();
            legs.write_record([
                l.agent.to_string(),
                l.product.map_or(String::new(), |p| (p + 1).to_string()),
                kind,
                (l.operation + 1).to_string(),
                format!("{:.3}", l.ready_s),
                f(l.released_s),
                format!("{:.3}", l.due_s),
                f(l.ideal_s),
                text_cell(l.resource.as_deref().unwrap_or("")),
                f(l.arrival_s),
                f(l.start_s),
                f(l.completion_s),
                format!("{:.3}", l.opt_s),
                f(l.p_percent()),
            ])?;
        }
        legs.flush().context("writing legs.csv")?;
        Ok(())
    }
}

/// A CSV file of `dir` (quoted as RFC 4180 wants where a field needs it).
fn csv_writer(dir: &std::path::Path, name: &str) -> anyhow::Result<csv::Writer<std::fs::File>> {
    use anyhow::Context as _;
    csv::Writer::from_path(dir.join(name)).with_context(|| format!("creating {name}"))
}

/// A name as a CSV cell: a spreadsheet reads a cell that starts with `=`,
/// `+`, `-`, `@` (or a tab or carriage return) as a formula, so such a name
/// gets a leading `'` (OWASP's advice for CSV injection).
pub fn text_cell(name: &str) -> String {
    match name.starts_with(['=', '+', '-', '@', '\t', '\r']) {
        true => format!("'{name}"),
        false => name.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_name_that_a_spreadsheet_would_run_is_written_as_text() {
        assert_eq!(text_cell("housing"), "housing");
        assert_eq!(text_cell("=HYPERLINK(\"x\")"), "'=HYPERLINK(\"x\")");
        for f in ["+1", "-1", "@SUM(A1)", "\tx", "\rx"] {
            assert!(text_cell(f).starts_with('\''), "{f:?}");
        }
    }
}
