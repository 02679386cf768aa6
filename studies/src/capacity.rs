//! `orchestrator capacity`: the largest fleet this machine plans for inside
//! `T_c` ("how many robots can this PC plan for?"). A fleet size fits when every
//! seed's realtime run of it has no deadline miss (no update over `T_c`, no agent
//! step past its deadline), cycle p99 below `margin x T_c`, no collision and no
//! lost process. The search doubles the size from `--min` until a size does not
//! fit (or `--max`), then bisects between the last that fit and the first that
//! did not, down to `--resolution` agents. It assumes that a fleet that does not
//! fit does not fit with more agents; every probe is in the table, so a
//! non-monotone answer shows. A run stops at its first miss (the size already
//! does not fit), and a size stops at its first seed that does not fit. Every
//! run's summary, CSVs and trace are kept under `probes/n<agents>-s<seed>/`.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;
use serde::Serialize;

use record::plot::{color, plot_err};

/// How a probe releases its agents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Release {
    /// Every agent at 0 s, each from its own spot on the floor
    /// ([`factory::specs::released_at_once`]): the fleet's full load at once.
    All,
    /// The scenario's own release times (a random scenario: `release_gap_s`
    /// apart at each resource output): the load of the scenario's flow.
    Flow,
}

/// What the search asks of a probe beyond its timing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Target {
    /// Processes: a probe fits on its timing alone, whatever its load.
    Processes,
    /// AGVs moving at once: a probe fits only if every one of its agents was
    /// navigating in some update (full load) too.
    Moving,
}

/// One realtime run of `agents` with `seed`.
#[derive(Debug, Clone, Serialize)]
pub struct Probe {
    pub agents: usize,
    pub seed: u64,
    pub cycles: usize,
    pub cycle_p50_ms: f64,
    pub cycle_p99_ms: f64,
    pub cycle_max_ms: f64,
    /// Updates longer than `T_c`.
    pub updates_over_t_c: u64,
    /// Agent steps past their deadline.
    pub step_deadline_misses: u64,
    pub collisions: usize,
    pub failed_agents: usize,
    /// The load the probe carried (from its run's own record).
    pub navigating_peak: u32,
    pub navigating_p50: u32,
    pub searching_step1_peak: u32,
    pub searching_step2_peak: u32,
    /// Every agent of the probe navigated at once in some update.
    pub full_load: bool,
    /// The run was stopped at its first miss.
    pub stopped_early: bool,
    pub fits: bool,
    /// Why not, when it does not fit.
    pub why: String,
}

impl Probe {
    fn unstarted(agents: usize, seed: u64, why: String) -> Self {
        Probe {
            agents,
            seed,
            cycles: 0,
            cycle_p50_ms: 0.0,
            cycle_p99_ms: 0.0,
            cycle_max_ms: 0.0,
            updates_over_t_c: 0,
            step_deadline_misses: 0,
            collisions: 0,
            failed_agents: 0,
            navigating_peak: 0,
            navigating_p50: 0,
            searching_step1_peak: 0,
            searching_step2_peak: 0,
            full_load: false,
            stopped_early: false,
            fits: false,
            why,
        }
    }
}

/// The answer and every probe behind it.
#[derive(Debug, Clone, Serialize)]
pub struct Capacity {
    pub scenario: String,
    pub solver: String,
    pub t_c_ms: f64,
    pub margin: f64,
    pub seeds: u64,
    pub duration_s: f64,
    pub placement: String,
    /// How the probes' agents were released: `all` (every agent at 0 s, each
    /// from its own spot: full load from the first update) or `flow` (the
    /// scenario's own release times).
    pub release: Release,
    /// What a probe must reach to fit: `processes` (the timing alone) or
    /// `moving` (the timing, and every agent navigating at once).
    pub target: Target,
    /// The largest fleet that fit (`None`: not even `--min`).
    pub largest_fitting: Option<usize>,
    /// The smallest fleet that did not fit (`None`: `--max` fit).
    pub smallest_not_fitting: Option<usize>,
    /// The largest fleet that fit with every probe of it at full load: the
    /// answer for AGVs moving at once.
    pub largest_fitting_full_load: Option<usize>,
    /// The most agents navigating at once in a probe that fit.
    pub most_navigating_fitting: Option<u32>,
    /// Probes that did not reach full load (and the answer they weaken).
    pub warnings: Vec<String>,
    pub probes: Vec<Probe>,
    pub provenance: record::provenance::Provenance,
}

/// The bisection, on any `fits` (the runs, or a test's rule): returns the
/// largest size that fit and the smallest that did not, the last within
/// `resolution` of the first.
pub fn search(
    min: usize,
    max: usize,
    resolution: usize,
    fits: &mut dyn FnMut(usize) -> anyhow::Result<bool>,
) -> anyhow::Result<(Option<usize>, Option<usize>)> {
    let resolution = resolution.max(1);
    if !fits(min)? {
        return Ok((None, Some(min)));
    }
    let (mut lo, mut hi) = (min, None);
    while lo < max {
        let next = (lo * 2).min(max);
        if fits(next)? {
            lo = next;
        } else {
            hi = Some(next);
            break;
        }
    }
    let Some(mut h) = hi else {
        return Ok((Some(lo), None));
    };
    while h - lo > resolution {
        let mid = lo + (h - lo) / 2;
        if fits(mid)? {
            lo = mid;
        } else {
            h = mid;
        }
    }
    Ok((Some(lo), Some(h)))
}

/// Whether `s`, one run's summary, fits: no miss, p99 below `margin x T_c`,
/// no collision, nothing lost; and why not.
pub fn judge(s: &record::report::Summary, margin: f64) -> (bool, String) {
    let limit_ms = margin * s.t_c_ms;
    let mut why = Vec::new();
    if s.collisions > 0 {
        why.push(format!("{} collisions", s.collisions));
    }
    if !s.failed_agents.is_empty() {
        why.push(format!("{} processes lost", s.failed_agents.len()));
    }
    let over = s.deadline_misses.saturating_sub(s.step_deadline_misses);
    if over > 0 {
        why.push(format!("{over} updates over T_c"));
    }
    if s.step_deadline_misses > 0 {
        why.push(format!(
            "{} steps past their deadline",
            s.step_deadline_misses
        ));
    }
    if s.cycle_ms.p99 >= limit_ms {
        why.push(format!(
            "cycle p99 {:.1} ms >= {margin} x T_c = {limit_ms:.1} ms",
            s.cycle_ms.p99
        ));
    }
    (why.is_empty(), why.join(", "))
}

/// The probe of one run.
pub fn probe_of(s: &record::report::Summary, margin: f64, stopped_early: bool) -> Probe {
    let (fits, why) = judge(s, margin);
    Probe {
        agents: s.agents,
        seed: s.seed,
        cycles: s.cycles,
        cycle_p50_ms: s.cycle_ms.p50,
        cycle_p99_ms: s.cycle_ms.p99,
        cycle_max_ms: s.cycle_ms.max,
        updates_over_t_c: s.deadline_misses.saturating_sub(s.step_deadline_misses),
        step_deadline_misses: s.step_deadline_misses,
        collisions: s.collisions,
        failed_agents: s.failed_agents.len(),
        navigating_peak: s.load.navigating_peak,
        navigating_p50: s.load.navigating_p50,
        searching_step1_peak: s.load.searching_step1_peak,
        searching_step2_peak: s.load.searching_step2_peak,
        full_load: s.load.navigating_peak as usize >= s.agents,
        stopped_early,
        fits: fits && !stopped_early,
        why: match (stopped_early, why.is_empty()) {
            (true, true) => "stopped at its first miss".into(),
            (true, false) => format!("{why}; stopped at its first miss"),
            _ => why,
        },
    }
}

/// What the probes say of full load: the largest size whose every seed fit
/// with every agent navigating at once (`seeds` probes of it), the most agents
/// navigating at once in a probe that fit, and a warning per probe that fit
/// without reaching full load (its "fits" is about fewer AGVs than its size).
pub fn full_load(probes: &[Probe], seeds: u64) -> (Option<usize>, Option<u32>, Vec<String>) {
    let largest = largest_where(probes, seeds, |p| p.fits && p.full_load);
    let most = probes
        .iter()
        .filter(|p| p.fits)
        .map(|p| p.navigating_peak)
        .max();
    let warnings = probes
        .iter()
        .filter(|p| p.fits && !p.full_load)
        .map(|p| {
            format!(
                "{} agents, seed {}: not at full load, at most {} navigating at once (median {}): it fits for {} moving AGVs, not {}",
                p.agents, p.seed, p.navigating_peak, p.navigating_p50, p.navigating_peak, p.agents
            )
        })
        .collect();
    (largest, most, warnings)
}

/// The largest size all `seeds` of whose probes were run and satisfy `ok`.
fn largest_where(probes: &[Probe], seeds: u64, ok: impl Fn(&Probe) -> bool) -> Option<usize> {
    let whole = |n: usize| {
        let of_n: Vec<&Probe> = probes.iter().filter(|p| p.agents == n).collect();
        of_n.len() as u64 == seeds && of_n.iter().all(|p| ok(p))
    };
    probes.iter().map(|p| p.agents).filter(|&n| whole(n)).max()
}

/// The answer in the load it measured, as printed and in `capacity.md`.
pub fn answer(c: &Capacity) -> String {
    let mut o = String::new();
    let of = |n: usize| c.probes.iter().filter(move |p| p.agents == n && p.fits);
    let load = |n: usize| {
        let peak = of(n).map(|p| p.navigating_peak).max().unwrap_or(0);
        let s1 = of(n).map(|p| p.searching_step1_peak).max().unwrap_or(0);
        let s2 = of(n).map(|p| p.searching_step2_peak).max().unwrap_or(0);
        format!("at most {peak} navigating at once, {s1} searching in step 1, {s2} in step 2")
    };
    let _ = match (c.largest_fitting, c.smallest_not_fitting) {
        (Some(n), Some(m)) => writeln!(
            o,
            "largest fleet that fits here: {n} agents ({}; {m} did not)",
            load(n)
        ),
        (Some(n), None) => writeln!(
            o,
            "largest fleet that fits here: {n} agents ({}; the largest tried: --max)",
            load(n)
        ),
        (None, Some(m)) => writeln!(o, "no fleet fits here: {m} agents (--min) did not"),
        (None, None) => writeln!(o, "nothing was tried"),
    };
    let _ = match (c.largest_fitting_full_load, c.most_navigating_fitting) {
        (Some(n), _) => writeln!(
            o,
            "at full load (every agent navigating at once): {n} agents fit"
        ),
        (None, Some(m)) => writeln!(
            o,
            "warning: no size fit at full load; at most {m} agents navigated at once in a probe that fit"
        ),
        (None, None) => Ok(()),
    };
    for w in &c.warnings {
        let _ = writeln!(o, "warning: {w}");
    }
    o
}

/// The table printed and written as `capacity.md`.
pub fn table(c: &Capacity) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "capacity of {} ({}, T_c {} ms, margin {} -> cycle p99 < {:.0} ms, {} seeds, {} s each, release {}, target {}{})",
        c.scenario,
        c.solver,
        c.t_c_ms,
        c.margin,
        c.margin * c.t_c_ms,
        c.seeds,
        c.duration_s,
        match c.release {
            Release::All => "all at 0 s",
            Release::Flow => "the scenario's flow",
        },
        match c.target {
            Target::Processes => "processes",
            Target::Moving => "agents moving at once",
        },
        if c.placement.is_empty() {
            String::new()
        } else {
            format!("; {}", c.placement)
        }
    );
    let _ = writeln!(o);
    let _ = writeln!(
        o,
        "| agents | seed | cycles | navigating peak (p50) | searching peak step 1, step 2 | cycle p50 ms | cycle p99 ms | cycle max ms | misses (updates over T_c, steps past deadline) | fits | why not |"
    );
    let _ = writeln!(o, "|---|---|---|---|---|---|---|---|---|---|---|");
    for p in &c.probes {
        let _ = writeln!(
            o,
            "| {} | {} | {} | {} ({}){} | {}, {} | {:.1} | {:.1} | {:.1} | {}, {} | {} | {} |",
            p.agents,
            p.seed,
            p.cycles,
            p.navigating_peak,
            p.navigating_p50,
            if p.full_load { "" } else { " not full" },
            p.searching_step1_peak,
            p.searching_step2_peak,
            p.cycle_p50_ms,
            p.cycle_p99_ms,
            p.cycle_max_ms,
            p.updates_over_t_c,
            p.step_deadline_misses,
            if p.fits { "yes" } else { "no" },
            p.why
        );
    }
    let _ = writeln!(o);
    o + &answer(c)
}

/// Writes `capacity.json`, `capacity.md` and `capacity.svg` into `dir`.
pub fn write(dir: &Path, c: &Capacity) -> anyhow::Result<()> {
    let json = serde_json::to_string_pretty(c).context("serializing the capacity")?;
    std::fs::write(dir.join("capacity.json"), json + "\n")
        .with_context(|| format!("writing {}", dir.join("capacity.json").display()))?;
    std::fs::write(dir.join("capacity.md"), table(c))
        .with_context(|| format!("writing {}", dir.join("capacity.md").display()))?;
    figure(&dir.join("capacity.svg"), c)
}

/// `capacity.svg`: cycle p50 and p99 of every probe against the fleet size,
/// with `T_c` and `margin x T_c`; green: the size fit, red: it did not.
fn figure(path: &Path, c: &Capacity) -> anyhow::Result<()> {
    let x_max = c.probes.iter().map(|p| p.agents).max().unwrap_or(1) as f64 * 1.05 + 1.0;
    let y_max = c
        .probes
        .iter()
        .map(|p| p.cycle_p99_ms)
        .fold(c.t_c_ms * 1.2, f64::max)
        * 1.1;
    let root = SVGBackend::new(path, (800, 450)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let title = format!(
        "{}: cycle time against fleet size ({}, realtime, release {})",
        c.scenario,
        c.solver,
        match c.release {
            Release::All => "all at 0 s",
            Release::Flow => "flow",
        }
    );
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 16))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..x_max, 0.0..y_max)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc("agents")
        .y_desc("cycle time, ms")
        .draw()
        .map_err(plot_err)?;
    let (ok, bad) = (RGBColor(44, 160, 44), RGBColor(214, 39, 40));
    let hline = |y: f64| vec![(0.0, y), (x_max, y)];
    chart
        .draw_series(LineSeries::new(hline(c.t_c_ms), BLACK.stroke_width(2)))
        .map_err(plot_err)?
        .label(format!("T_c = {} ms", c.t_c_ms))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK.stroke_width(2)));
    let limit = c.margin * c.t_c_ms;
    chart
        .draw_series(LineSeries::new(hline(limit), color(1).stroke_width(2)))
        .map_err(plot_err)?
        .label(format!("{} x T_c: the p99 limit", c.margin))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color(1).stroke_width(2)));
    let colour = |fits: bool| if fits { ok } else { bad };
    chart
        .draw_series(c.probes.iter().map(|p| {
            TriangleMarker::new(
                (p.agents as f64, p.cycle_p99_ms),
                6,
                colour(p.fits).filled(),
            )
        }))
        .map_err(plot_err)?
        .label("cycle p99 (triangle), p50 (circle); green fits, red does not")
        .legend(move |(x, y)| TriangleMarker::new((x + 8, y), 5, ok.filled()));
    chart
        .draw_series(c.probes.iter().map(|p| {
            Circle::new(
                (p.agents as f64, p.cycle_p50_ms),
                4,
                colour(p.fits).filled(),
            )
        }))
        .map_err(plot_err)?;
    // Where the load really was: the most agents navigating at once.
    chart
        .draw_series(c.probes.iter().filter(|p| !p.full_load).map(|p| {
            Cross::new(
                (p.navigating_peak as f64, p.cycle_p99_ms),
                5,
                colour(p.fits).stroke_width(2),
            )
        }))
        .map_err(plot_err)?
        .label("a probe not at full load: its p99 at its peak navigating count (cross)")
        .legend(move |(x, y)| Cross::new((x + 8, y), 4, ok.stroke_width(2)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// With a monotone rule (a threshold), the search finds the threshold
        /// to within the resolution, with few probes, never outside [min, max].
        #[test]
        fn search_finds_a_threshold(min in 1usize..10, span in 0usize..300, t in 0usize..400, res in 1usize..5) {
            let max = min + span;
            let mut tried = Vec::new();
            let (lo, hi) = search(min, max, res, &mut |n| {
                tried.push(n);
                Ok(n <= t)
            }).unwrap_or((None, None));
            prop_assert!(tried.iter().all(|&n| (min..=max).contains(&n)));
            prop_assert!(tried.len() <= 2 * (usize::BITS - max.leading_zeros()) as usize + 2);
            match (lo, hi) {
                (None, Some(h)) => prop_assert!(t < min && h == min),
                (Some(l), None) => prop_assert!(t >= max && l == max),
                (Some(l), Some(h)) => {
                    prop_assert!(l <= t && t < h && h - l <= res);
                }
                (None, None) => prop_assert!(false),
            }
        }
    }
}

/// How a capacity search runs.
#[derive(Debug, Clone)]
pub struct Plan {
    pub release: Release,
    pub target: Target,
    pub min: usize,
    pub max: usize,
    pub resolution: usize,
    pub seeds: u64,
    pub margin: f64,
}

/// Stops a run at its first miss: the size does not fit whatever follows.
struct FailFast<'a> {
    run_stop: &'a std::sync::atomic::AtomicBool,
    user_stop: &'a std::sync::atomic::AtomicBool,
}

impl record::run::Progress for FailFast<'_> {
    fn update(&mut self, s: &record::run::Status) {
        use std::sync::atomic::Ordering::Relaxed;
        if s.misses > 0 || self.user_stop.load(Relaxed) {
            self.run_stop.store(true, Relaxed);
        }
    }
}

/// Runs the search on `base` (a realtime process fleet per probe, from
/// `make_engine`), telling `on_probe` of each run. `user_stop` (Ctrl-C) ends
/// it early, with what was found so far.
pub fn run(
    base: &scenario::config::Scenario,
    plan: &Plan,
    make_engine: &crate::sweep::EngineFactory<'_>,
    user_stop: &std::sync::atomic::AtomicBool,
    probes_dir: &Path,
    on_probe: &mut dyn FnMut(&Probe),
) -> anyhow::Result<(Option<usize>, Option<usize>, Vec<Probe>)> {
    use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
    let mut probes = Vec::new();
    let mut fits = |n: usize| -> anyhow::Result<bool> {
        for seed in 1..=plan.seeds {
            if user_stop.load(Relaxed) {
                anyhow::bail!("interrupted");
            }
            let sc = base
                .clone()
                .with_agents(n)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let fleet = match plan.release {
                Release::All => {
                    factory::specs::released_at_once(&sc, &factory::specs::fleet(&sc, seed))
                        .map_err(|e| anyhow::anyhow!("{}", e.trim_end()))?
                }
                Release::Flow => factory::specs::fleet(&sc, seed),
            };
            // A fleet that cannot start here (the start-up timeout) does not fit.
            let mut eng = match make_engine(&sc, &fleet, seed) {
                Ok(e) => e,
                Err(e) if !user_stop.load(Relaxed) => {
                    let p = Probe::unstarted(n, seed, format!("did not start: {e:#}"));
                    on_probe(&p);
                    probes.push(p);
                    return Ok(false);
                }
                Err(e) => return Err(e),
            };
            let run_stop = AtomicBool::new(false);
            let mut ff = FailFast {
                run_stop: &run_stop,
                user_stop,
            };
            let rec = record::run::play(&sc, &fleet, eng.as_mut(), &run_stop, &mut ff)?;
            let s = record::report::summarize(&sc, &rec, eng.name(), "realtime", seed, 0);
            // Every probe's report and trace, to see where a size failed.
            let dir = probes_dir.join(format!("n{n}-s{seed}"));
            record::report::write_all(&dir, &s, &rec)?;
            record::trace::write(&dir.join("trace.json"), &rec, &[], eng.name())?;
            let early = run_stop.load(Relaxed) && !user_stop.load(Relaxed);
            let mut p = probe_of(&s, plan.margin, early);
            if plan.target == Target::Moving && p.fits && !p.full_load {
                p.fits = false;
                p.why = format!(
                    "not at full load: at most {} of {n} navigating at once",
                    p.navigating_peak
                );
            }
            on_probe(&p);
            let ok = p.fits;
            probes.push(p);
            if user_stop.load(Relaxed) {
                anyhow::bail!("interrupted");
            }
            if !ok {
                return Ok(false);
            }
        }
        Ok(true)
    };
    let found = search(plan.min, plan.max, plan.resolution, &mut fits);
    match found {
        Ok((lo, hi)) => Ok((lo, hi, probes)),
        // Interrupted: what the finished probes say.
        Err(_) if user_stop.load(Relaxed) => {
            let lo = largest_where(&probes, plan.seeds, |p| p.fits);
            let hi = probes.iter().filter(|p| !p.fits).map(|p| p.agents).min();
            Ok((lo, hi, probes))
        }
        Err(e) => Err(e),
    }
}
