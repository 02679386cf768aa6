//! Figures (SVG, plotters): the trajectories of a run with resources, obstacles,
//! starts and the straight-line guesses (the paper's Fig. 6 and 7), the per-agent
//! step times against `T_c`, and `P%` against the agent count of a sweep.

use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;

use shared_types::Vec2;

use crate::config::Scenario;
use crate::run::RunRecord;

const COLORS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn color(i: usize) -> RGBColor {
    COLORS[i % COLORS.len()]
}

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing: {e:?}")
}

/// Executed path of every agent, sampled every 0.1 s.
pub fn executed_paths(rec: &RunRecord) -> Vec<Vec<Vec2>> {
    let n = rec.fleet.specs.len();
    let mut paths = vec![Vec::new(); n];
    for (_, a, q) in rec.samples(0.1) {
        paths[a.agent.index()].push(q);
    }
    paths
}

/// `trajectories.svg`: the floor, resources (input: square, output: circle),
/// obstacles, each agent's start, its straight-line guess to its first resource
/// (dashed) and its executed path; a cross where it switched resource.
pub fn trajectories(path: &Path, sc: &Scenario, rec: &RunRecord, seed: u64) -> anyhow::Result<()> {
    let p = &sc.params;
    let (lo, hi) = (p.floor_min, p.floor_max);
    let w = 900u32;
    let h = ((w as f64) * (hi.y - lo.y) / (hi.x - lo.x)).clamp(300.0, 1400.0) as u32 + 60;
    let root = SVGBackend::new(path, (w, h)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{}: trajectories (seed {seed})", sc.name),
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(lo.x..hi.x, lo.y..hi.y)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(plot_err)?;
    let side = (hi.x - lo.x) / 120.0;
    draw_floor(&mut chart, sc, side)?;
    let paths = executed_paths(rec);
    for (i, path) in paths.iter().enumerate() {
        draw_agent(&mut chart, sc, rec, i, path, side)?;
    }
    if rec.fleet.specs.len() <= 12 {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(plot_err)?;
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

type Floor<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The floor: obstacles (grey discs) and resources (input square, output
/// dot, name).
fn draw_floor(chart: &mut Floor<'_, '_>, sc: &Scenario, side: f64) -> anyhow::Result<()> {
    // Obstacles.
    for o in &sc.obstacles {
        let pts: Vec<(f64, f64)> = (0..=48)
            .map(|k| {
                let a = k as f64 / 48.0 * std::f64::consts::TAU;
                (
                    o.center.x + o.radius_m * a.cos(),
                    o.center.y + o.radius_m * a.sin(),
                )
            })
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(pts, BLACK.mix(0.25).filled())))
            .map_err(plot_err)?;
    }
    // Resources.
    for (k, r) in sc.resources.iter().enumerate() {
        let name = sc
            .resource_name(shared_types::ResourceId(k as u8))
            .to_string();
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [
                    (r.input.x - side, r.input.y - side),
                    (r.input.x + side, r.input.y + side),
                ],
                BLACK.filled(),
            )))
            .map_err(plot_err)?;
        chart
            .draw_series(std::iter::once(Circle::new(
                (r.output.x, r.output.y),
                4,
                BLACK,
            )))
            .map_err(plot_err)?;
        chart
            .draw_series(std::iter::once(Text::new(
                name,
                (r.input.x + 1.5 * side, r.input.y + 1.5 * side),
                ("sans-serif", 14),
            )))
            .map_err(plot_err)?;
    }
    Ok(())
}

/// Agent `i`: its straight-line guess to its first resource, its executed
/// path, its start, and a cross with a label where it changed its resource.
fn draw_agent(
    chart: &mut Floor<'_, '_>,
    sc: &Scenario,
    rec: &RunRecord,
    i: usize,
    path: &[Vec2],
    side: f64,
) -> anyhow::Result<()> {
    let s = &rec.fleet.specs[i];
    let c = color(i);
    // Straight-line guess to the first resource.
    if let Some(first) = rec.first_resource[i] {
        let to = sc.resources[first.index()].input;
        let dash: Vec<(f64, f64)> = (0..=40)
            .map(|k| {
                let q = s.start.lerp(to, k as f64 / 40.0);
                (q.x, q.y)
            })
            .collect();
        chart
            .draw_series(
                dash.chunks(2)
                    .map(|seg| PathElement::new(seg.to_vec(), c.mix(0.5).stroke_width(1))),
            )
            .map_err(plot_err)?;
    }
    chart
        .draw_series(LineSeries::new(
            path.iter().map(|q| (q.x, q.y)),
            c.stroke_width(2),
        ))
        .map_err(plot_err)?
        .label(format!("A{}", i + 1))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2)));
    chart
        .draw_series(std::iter::once(TriangleMarker::new(
            (s.start.x, s.start.y),
            6,
            c.filled(),
        )))
        .map_err(plot_err)?;
    // Resource switches: where the agent was when it changed its mind.
    for ch in &rec.resource_changes[i] {
        let at = rec
            .cycles
            .get(ch.cycle as usize)
            .and_then(|cy| cy.agents.iter().find(|a| a.agent.index() == i))
            .map(|a| a.trajectory.start());
        if let Some(q) = at {
            chart
                .draw_series(std::iter::once(Cross::new(
                    (q.x, q.y),
                    6,
                    c.stroke_width(2),
                )))
                .map_err(plot_err)?;
            let label = format!(
                "A{} {}->{} at {:.1} s",
                i + 1,
                sc.resource_name(shared_types::ResourceId(ch.from)),
                sc.resource_name(shared_types::ResourceId(ch.to)),
                ch.tau_s
            );
            chart
                .draw_series(std::iter::once(Text::new(
                    label,
                    (q.x + side * 1.5, q.y - side * 1.5),
                    ("sans-serif", 13).into_font().color(&c),
                )))
                .map_err(plot_err)?;
        }
    }
    Ok(())
}

/// `step_times.svg`: histogram of the per-agent compute time of step 1 + step 2 in
/// each update where the agent searched (OPT1 or OPT2), with `T_c` marked; the
/// updates without search are counted in the caption.
pub fn step_times(path: &Path, sc: &Scenario, rec: &RunRecord) -> anyhow::Result<()> {
    let rows = || rec.cycles.iter().flat_map(|c| c.agents.iter());
    let searched = |a: &&crate::engine::AgentReport| a.searched_step1 || a.searched_step2;
    let times: Vec<f64> = rows()
        .filter(searched)
        .map(|a| (a.step1_us + a.step2_us) as f64 / 1e3)
        .collect();
    let idle = rows().count() - times.len();
    let t_c_ms = sc.params.t_c_s * 1e3;
    let top = times.iter().copied().fold(0.0, f64::max).max(1e-3);
    let x_max = (top * 1.1).max(t_c_ms * 1.05);
    let bins = 60usize;
    let bw = x_max / bins as f64;
    let mut counts = vec![0u32; bins];
    for t in &times {
        counts[((t / bw) as usize).min(bins - 1)] += 1;
    }
    let y_max = counts.iter().copied().max().unwrap_or(1).max(1) as f64 * 1.1;
    let root = SVGBackend::new(path, (800, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{}: step 1 + step 2 per agent per update that searched (n {}; {} without search)",
                sc.name,
                times.len(),
                idle
            ),
            ("sans-serif", 16),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..x_max, 0.0..y_max)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc("compute time (ms)")
        .y_desc("count")
        .draw()
        .map_err(plot_err)?;
    chart
        .draw_series(counts.iter().enumerate().map(|(k, &c)| {
            Rectangle::new(
                [(k as f64 * bw, 0.0), ((k + 1) as f64 * bw, c as f64)],
                color(0).mix(0.7).filled(),
            )
        }))
        .map_err(plot_err)?;
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(t_c_ms, 0.0), (t_c_ms, y_max)],
            RED.stroke_width(2),
        )))
        .map_err(plot_err)?
        .label(format!("T_c = {t_c_ms:.0} ms"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED.stroke_width(2)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// One series of `P%` by agent count: (agents, min, mean, max).
pub type PSeries = Vec<(usize, f64, f64, f64)>;

/// `p_percent.svg`: mean `P%` (bars: min..max over seeds) against the agent count,
/// for each named series, with the paper's means.
pub fn p_percent(path: &Path, title: &str, series: &[(String, PSeries)]) -> anyhow::Result<()> {
    let paper: [(usize, f64); 5] = [(5, 97.9), (10, 91.3), (15, 81.6), (20, 79.6), (25, 64.2)];
    let all = series.iter().flat_map(|(_, s)| s.iter());
    let x_max = all.clone().map(|r| r.0).max().unwrap_or(25).max(25) as f64 + 2.0;
    let y_min = all.map(|r| r.1).fold(50.0f64, f64::min).min(50.0) - 5.0;
    let root = SVGBackend::new(path, (800, 450)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 16))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..x_max, y_min..105.0)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc("agents")
        .y_desc("P% (mean, min..max over seeds)")
        .draw()
        .map_err(plot_err)?;
    chart
        .draw_series(LineSeries::new(
            paper.iter().map(|&(n, p)| (n as f64, p)),
            BLACK.stroke_width(1),
        ))
        .map_err(plot_err)?
        .label("paper (Table III)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK));
    for (k, (name, s)) in series.iter().enumerate() {
        let c = color(k);
        chart
            .draw_series(LineSeries::new(
                s.iter().map(|r| (r.0 as f64, r.2)),
                c.stroke_width(2),
            ))
            .map_err(plot_err)?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2)));
        chart
            .draw_series(s.iter().map(|r| {
                PathElement::new(
                    vec![(r.0 as f64, r.1), (r.0 as f64, r.3)],
                    c.stroke_width(1),
                )
            }))
            .map_err(plot_err)?;
        chart
            .draw_series(
                s.iter()
                    .map(|r| Circle::new((r.0 as f64, r.2), 3, c.filled())),
            )
            .map_err(plot_err)?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
