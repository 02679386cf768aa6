//! A shift's configuration (algorithm.md §10 \[extension\]): products whose
//! routings are sequences of operations, their release process, load and
//! unload stations, parking places and resource breakdowns; read raw, then
//! validated with every problem's path, like the rest of the config.

use serde::Deserialize;

use shared_types::{PlanningParams, ResourceId, ResourceSite, Vec2};
use shared_types::{MAX_AGENTS, MAX_CANDIDATES, MAX_RESOURCES};

use crate::check::{Check, MAX_TIME_S};

// ---------------------------------------------------------------- raw layer

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawShift {
    /// Products are released over this long, s; the run then drains.
    pub duration_s: f64,
    pub agents: u32,
    /// Parking places `[x, y]`, one per agent at least: where available
    /// agents wait.
    pub parking: Vec<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawProduct {
    pub name: String,
    /// Load stations it enters at (in turn); default: every load station.
    #[serde(default)]
    pub load: Vec<String>,
    /// Unload stations it may leave by; default: every unload station.
    #[serde(default)]
    pub unload: Vec<String>,
    /// Due date = release + this, s.
    pub due_allowance_s: f64,
    /// Random arrivals (a Poisson process seeded by the run seed), per hour.
    pub rate_per_h: Option<f64>,
    /// Or a fixed schedule of release times, s.
    pub schedule_s: Option<Vec<f64>>,
    pub operations: Vec<RawOperation>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawOperation {
    pub candidates: Vec<String>,
    /// Processing time per candidate (same order); default: each resource's.
    pub opt_s: Option<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawBreakdown {
    pub resource: String,
    pub at_s: f64,
    pub for_s: f64,
}

// ---------------------------------------------------------------- validated

/// What a resource is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ResourceKind {
    Machine,
    /// Where products enter: an agent loads one there.
    Load,
    /// Where products leave: an agent unloads its product there.
    Unload,
    /// A parking place (input = output): no queue, an agent rests there.
    Parking,
}

/// Resource `resource` is down over `[at_s, at_s + for_s)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Breakdown {
    pub resource: ResourceId,
    pub at_s: f64,
    pub for_s: f64,
}

impl Breakdown {
    pub fn is_down(&self, t: f64) -> bool {
        self.at_s <= t && t < self.at_s + self.for_s
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Operation {
    pub candidates: Vec<ResourceId>,
    pub opt_s: Vec<f64>,
}

impl Operation {
    /// The shortest processing time over the candidates, s.
    pub fn min_opt_s(&self) -> f64 {
        self.opt_s.iter().copied().fold(f64::INFINITY, f64::min)
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum Arrivals {
    Schedule(Vec<f64>),
    Rate { per_h: f64 },
}

#[derive(Debug, Clone, PartialEq)]
pub struct ProductType {
    pub name: String,
    pub load: Vec<ResourceId>,
    pub operations: Vec<Operation>,
    pub unload: Vec<ResourceId>,
    pub due_allowance_s: f64,
    pub arrivals: Arrivals,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Shift {
    pub duration_s: f64,
    /// The parking places (resources of kind parking), agent `i` starts at `i`.
    pub parking: Vec<ResourceId>,
    pub products: Vec<ProductType>,
    /// Each resource's load or unload time (its `opt_s`), by resource id, s;
    /// 0 for machines and parking places.
    pub station_s: Vec<f64>,
}

// ---------------------------------------------------------------- checks

/// Each `[[resources]]`' kind.
pub(crate) fn kinds<'a>(
    raw: impl Iterator<Item = Option<&'a str>>,
    c: &mut Check,
) -> Vec<ResourceKind> {
    raw.enumerate()
        .map(|(k, kind)| match kind {
            None | Some("machine") => ResourceKind::Machine,
            Some("load") => ResourceKind::Load,
            Some("unload") => ResourceKind::Unload,
            Some(other) => {
                c.err(
                    format!("resources[{k}].kind"),
                    format!("{other:?} is not one of \"machine\", \"load\", \"unload\""),
                );
                ResourceKind::Machine
            }
        })
        .collect()
}

/// Without `[shift]`, `[[products]]` mean nothing: refused.
pub(crate) fn no_shift(products: &[RawProduct], c: &mut Check) {
    if !products.is_empty() {
        c.err("products", "[[products]] need a [shift] section");
    }
}

/// The resource table a shift extends with its parking places.
pub(crate) struct Places<'a> {
    pub names: &'a mut Vec<String>,
    pub sites: &'a mut Vec<ResourceSite>,
    pub wait_s: &'a mut Vec<f64>,
    pub opt_s: &'a mut Vec<Option<f64>>,
    pub kinds: &'a mut Vec<ResourceKind>,
}

/// `[shift]`'s duration, fleet and parking places against the limits, with
/// `resources` machines and stations before the parking places.
fn check_sizes(raw: &RawShift, resources: usize, c: &mut Check) {
    c.positive("shift.duration_s", raw.duration_s);
    c.at_most("shift.duration_s", raw.duration_s, MAX_TIME_S, "s");
    if raw.agents == 0 || raw.agents as usize > MAX_AGENTS {
        c.err(
            "shift.agents",
            format!("must be in 1..={MAX_AGENTS}, got {}", raw.agents),
        );
    }
    if raw.parking.len() < raw.agents as usize {
        c.err(
            "shift.parking",
            format!(
                "{} places for {} agents: every agent needs its own place",
                raw.parking.len(),
                raw.agents
            ),
        );
    }
    if resources + raw.parking.len() > MAX_RESOURCES {
        c.err(
            "shift.parking",
            format!(
                "{} resources and {} parking places exceed {MAX_RESOURCES} (message capacity)",
                resources,
                raw.parking.len()
            ),
        );
    }
}

/// Checks `[shift]` and `[[products]]`; appends the parking places to the
/// resources (named P1, P2, ...).
pub(crate) fn shift(
    raw: &RawShift,
    products: &[RawProduct],
    places: &mut Places<'_>,
    obstacles: &[shared_types::Obstacle],
    params: &PlanningParams,
    c: &mut Check,
) -> Shift {
    check_sizes(raw, places.sites.len(), c);
    // A parked agent is a body every plan keeps d_safe from: it must leave
    // room at every input and output, and between places.
    let room = 2.0 * params.d_safe_m + params.xi_m;
    let stations: Vec<(String, Vec2)> = places
        .sites
        .iter()
        .zip(places.names.iter())
        .flat_map(|(s, n)| {
            [
                (format!("{n}.input"), s.input),
                (format!("{n}.output"), s.output),
            ]
        })
        .collect();
    let mut parking = Vec::new();
    let mut spots: Vec<Vec2> = Vec::new();
    for (k, p) in raw.parking.iter().enumerate() {
        let path = format!("shift.parking[{k}]");
        let [x, y] = p[..] else {
            c.err(&path, format!("must be [x, y], got {} numbers", p.len()));
            continue;
        };
        let q = c.body_point(&path, [x, y], params);
        for (name, at) in &stations {
            if q.dist(*at) < room {
                c.err(
                    &path,
                    format!(
                        "[{x}, {y}] is {:.2} m from {name}: a parked agent would block it (at least 2 d_safe + xi = {room} m)",
                        q.dist(*at)
                    ),
                );
            }
        }
        if let Some(j) = spots.iter().position(|s| s.dist(q) < room) {
            c.err(&path, format!("closer than {room} m to shift.parking[{j}]"));
        }
        for (j, o) in obstacles.iter().enumerate() {
            let gap = q.dist(o.center) - o.radius_m;
            if gap < params.d_safe_m / 2.0 + params.xi_m {
                c.err(
                    &path,
                    format!("{gap:.2} m from obstacles[{j}]: closer than d_safe / 2 + xi"),
                );
            }
        }
        spots.push(q);
        let id = places.sites.len();
        places.sites.push(ResourceSite {
            reserved: [0; 7],
            id: ResourceId(id.min(255) as u8),
            input: q,
            output: q,
        });
        let name = format!("P{}", k + 1);
        if let Some(j) = places.names.iter().position(|n| *n == name) {
            c.err(
                format!("resources[{j}].name"),
                format!("{name:?} is the name of parking place shift.parking[{k}]: each name names one place"),
            );
        }
        places.names.push(name);
        places.wait_s.push(0.0);
        places.opt_s.push(None);
        places.kinds.push(ResourceKind::Parking);
        parking.push(ResourceId(id.min(255) as u8));
    }
    if products.is_empty() {
        c.err("products", "a shift needs at least one [[products]] entry");
    }
    for (k, p) in products.iter().enumerate() {
        if let Some(j) = products[..k].iter().position(|q| q.name == p.name) {
            c.err(
                format!("products[{k}].name"),
                format!(
                    "{:?} is also products[{j}]'s: each product type has a name of its own",
                    p.name
                ),
            );
        }
    }
    let of_kind = |kind: ResourceKind| -> Vec<ResourceId> {
        (0..places.kinds.len())
            .filter(|&b| places.kinds[b] == kind)
            .map(|b| ResourceId(b as u8))
            .collect()
    };
    let (all_load, all_unload) = (of_kind(ResourceKind::Load), of_kind(ResourceKind::Unload));
    let lookup = Lookup {
        names: places.names,
        kinds: places.kinds,
        opt_s: places.opt_s,
    };
    let products = products
        .iter()
        .enumerate()
        .map(|(k, p)| product(k, p, &lookup, &all_load, &all_unload, raw.duration_s, c))
        .collect();
    let station_s = (0..places.kinds.len())
        .map(|b| match places.kinds[b] {
            ResourceKind::Load | ResourceKind::Unload => places.opt_s[b].unwrap_or(0.0),
            _ => 0.0,
        })
        .collect();
    Shift {
        duration_s: raw.duration_s,
        parking,
        products,
        station_s,
    }
}

struct Lookup<'a> {
    names: &'a [String],
    kinds: &'a [ResourceKind],
    opt_s: &'a [Option<f64>],
}

impl Lookup<'_> {
    /// Resource `name` of one of `kinds`, and its default processing time.
    fn find(
        &self,
        path: &str,
        name: &str,
        kinds: &[ResourceKind],
        c: &mut Check,
    ) -> Option<(ResourceId, Option<f64>)> {
        let Some(b) = self.names.iter().position(|n| n == name) else {
            c.err(path, format!("unknown resource {name:?}"));
            return None;
        };
        if !kinds.contains(&self.kinds[b]) {
            c.err(
                path,
                format!(
                    "{name:?} is a {:?} resource, not one of {kinds:?}",
                    self.kinds[b]
                ),
            );
            return None;
        }
        Some((ResourceId(b as u8), self.opt_s[b]))
    }

    /// Stations of `kind` named in `names` (default: `all`); each needs a
    /// processing time (its load or unload time).
    fn stations(
        &self,
        path: &str,
        names: &[String],
        kind: ResourceKind,
        all: &[ResourceId],
        c: &mut Check,
    ) -> Vec<ResourceId> {
        let list: Vec<ResourceId> = if names.is_empty() {
            all.to_vec()
        } else {
            names
                .iter()
                .enumerate()
                .filter_map(|(j, n)| {
                    self.find(&format!("{path}[{j}]"), n, &[kind], c)
                        .map(|(b, _)| b)
                })
                .collect()
        };
        if list.is_empty() {
            c.err(
                path,
                format!("no {kind:?} station: give a resource of that kind"),
            );
        }
        if list.len() > MAX_CANDIDATES {
            c.err(
                path,
                format!("{} stations exceed {MAX_CANDIDATES} candidates", list.len()),
            );
        }
        for &b in &list {
            if self.opt_s[b.index()].is_none() {
                c.err(
                    path,
                    format!(
                        "station {:?} needs opt_s (its {} time)",
                        self.names[b.index()],
                        if kind == ResourceKind::Load {
                            "load"
                        } else {
                            "unload"
                        }
                    ),
                );
            }
        }
        list
    }
}

fn product(
    k: usize,
    p: &RawProduct,
    lookup: &Lookup<'_>,
    all_load: &[ResourceId],
    all_unload: &[ResourceId],
    duration_s: f64,
    c: &mut Check,
) -> ProductType {
    let path = format!("products[{k}]");
    if p.name.trim().is_empty() {
        c.err(format!("{path}.name"), "must not be empty");
    }
    let load = lookup.stations(
        &format!("{path}.load"),
        &p.load,
        ResourceKind::Load,
        all_load,
        c,
    );
    let unload = lookup.stations(
        &format!("{path}.unload"),
        &p.unload,
        ResourceKind::Unload,
        all_unload,
        c,
    );
    c.positive(&format!("{path}.due_allowance_s"), p.due_allowance_s);
    c.at_most(
        &format!("{path}.due_allowance_s"),
        p.due_allowance_s,
        MAX_TIME_S,
        "s",
    );
    let arrivals = match (&p.rate_per_h, &p.schedule_s) {
        (Some(r), None) => {
            c.positive(&format!("{path}.rate_per_h"), *r);
            c.at_most(&format!("{path}.rate_per_h"), *r, 3600.0, "one a second");
            Arrivals::Rate { per_h: *r }
        }
        (None, Some(list)) => {
            for (j, &t) in list.iter().enumerate() {
                let q = format!("{path}.schedule_s[{j}]");
                c.non_negative(&q, t);
                if t.is_finite() && t >= duration_s {
                    c.err(
                        &q,
                        format!("{t} is not within the shift (duration_s {duration_s})"),
                    );
                }
            }
            Arrivals::Schedule(list.clone())
        }
        _ => {
            c.err(
                &path,
                "give exactly one of rate_per_h (random arrivals) or schedule_s (release times)",
            );
            Arrivals::Schedule(Vec::new())
        }
    };
    if p.operations.is_empty() {
        c.err(
            format!("{path}.operations"),
            "a routing needs at least one operation",
        );
    }
    let operations = p
        .operations
        .iter()
        .enumerate()
        .map(|(j, o)| operation(&format!("{path}.operations[{j}]"), o, lookup, c))
        .collect();
    ProductType {
        name: p.name.clone(),
        load,
        operations,
        unload,
        due_allowance_s: p.due_allowance_s,
        arrivals,
    }
}

fn operation(path: &str, o: &RawOperation, lookup: &Lookup<'_>, c: &mut Check) -> Operation {
    if o.candidates.is_empty() || o.candidates.len() > MAX_CANDIDATES {
        c.err(
            format!("{path}.candidates"),
            format!(
                "needs 1..={MAX_CANDIDATES} machines, got {}",
                o.candidates.len()
            ),
        );
    }
    if let Some(list) = &o.opt_s {
        if list.len() != o.candidates.len() {
            c.err(
                format!("{path}.opt_s"),
                format!("{} times for {} candidates", list.len(), o.candidates.len()),
            );
        }
    }
    let mut op = Operation {
        candidates: Vec::new(),
        opt_s: Vec::new(),
    };
    for (j, name) in o.candidates.iter().enumerate() {
        let q = format!("{path}.candidates[{j}]");
        let Some((b, default)) = lookup.find(&q, name, &[ResourceKind::Machine], c) else {
            continue;
        };
        if op.candidates.contains(&b) {
            c.err(&q, format!("{name:?} is listed twice"));
        }
        let t = o.opt_s.as_ref().and_then(|l| l.get(j).copied()).or(default);
        match t {
            Some(t) => {
                c.positive(&format!("{path}.opt_s[{j}]"), t);
                c.at_most(&format!("{path}.opt_s[{j}]"), t, MAX_TIME_S, "s");
                op.candidates.push(b);
                op.opt_s.push(t);
            }
            None => c.err(
                format!("{path}.opt_s"),
                format!("no processing time for {name:?}: give opt_s here or on the resource"),
            ),
        }
    }
    op
}

/// Checks `[[breakdowns]]`: a known machine or station, a time, a duration.
pub(crate) fn breakdowns(
    raw: &[RawBreakdown],
    names: &[String],
    kinds: &[ResourceKind],
    queue_mode: &str,
    c: &mut Check,
) -> Vec<Breakdown> {
    if !raw.is_empty() && queue_mode != "fifo" {
        c.err(
            "breakdowns",
            format!("need queue.mode = \"fifo\" (a breakdown delays a queue), got {queue_mode:?}"),
        );
    }
    raw.iter()
        .enumerate()
        .filter_map(|(k, b)| {
            breakdown(
                &format!("breakdowns[{k}]"),
                &b.resource,
                b.at_s,
                b.for_s,
                names,
                kinds,
                c,
            )
        })
        .collect()
}

/// One breakdown, checked (also `--inject breakdown:...`).
pub(crate) fn breakdown(
    path: &str,
    resource: &str,
    at_s: f64,
    for_s: f64,
    names: &[String],
    kinds: &[ResourceKind],
    c: &mut Check,
) -> Option<Breakdown> {
    c.non_negative(&format!("{path}.at_s"), at_s);
    c.at_most(&format!("{path}.at_s"), at_s, MAX_TIME_S, "s");
    c.positive(&format!("{path}.for_s"), for_s);
    c.at_most(&format!("{path}.for_s"), for_s, MAX_TIME_S, "s");
    let Some(b) = names.iter().position(|n| n == resource) else {
        c.err(
            format!("{path}.resource"),
            format!("unknown resource {resource:?}"),
        );
        return None;
    };
    if kinds.get(b) == Some(&ResourceKind::Parking) {
        c.err(
            format!("{path}.resource"),
            format!("{resource:?} is a parking place: it cannot break down"),
        );
        return None;
    }
    (at_s.is_finite() && for_s.is_finite() && for_s > 0.0 && at_s >= 0.0).then_some(Breakdown {
        resource: ResourceId(b as u8),
        at_s,
        for_s,
    })
}
