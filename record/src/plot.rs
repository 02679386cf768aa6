//! Figures (SVG, plotters): the trajectories of a run with resources, obstacles,
//! starts and the straight-line guesses (the paper's Fig. 6 and 7), the per-agent
//! step times against `T_c`, and `P%` against the agent count of a sweep.

use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;

use shared_types::Vec2;

use crate::run::RunRecord;
use scenario::config::Scenario;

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

pub fn color(i: usize) -> RGBColor {
    COLORS[i % COLORS.len()]
}

/// The colour of agent `i` of `n`: the ten-colour palette up to ten agents;
/// beyond, `ceil(n / 4)` evenly spaced hues at four lightnesses, each
/// lightness using every hue once, consecutive agents far apart in hue. At 50
/// agents no two colours are closer than 40 in RGB (the palette's closest
/// pair: 63); beyond the colours, every agent is labelled on its path.
fn agent_color(i: usize, n: usize) -> RGBColor {
    if n <= COLORS.len() {
        return color(i);
    }
    const LIGHTNESS: [f64; 4] = [0.25, 0.4, 0.55, 0.7];
    let hues = n.div_ceil(LIGHTNESS.len());
    let gcd = |mut a: usize, mut b: usize| {
        while b != 0 {
            (a, b) = (b, a % b);
        }
        a
    };
    let step = [7, 5, 11, 3, 13, 1]
        .into_iter()
        .find(|&s| gcd(s, hues) == 1)
        .unwrap_or(1);
    let hue = ((i / LIGHTNESS.len()) * step) % hues;
    hsl(
        hue as f64 / hues as f64,
        1.0,
        LIGHTNESS[i % LIGHTNESS.len()],
    )
}

/// HSL (all in [0, 1]) to RGB.
fn hsl(h: f64, s: f64, l: f64) -> RGBColor {
    let c = (1.0 - (2.0 * l - 1.0).abs()) * s;
    let hp = h * 6.0;
    let x = c * (1.0 - (hp % 2.0 - 1.0).abs());
    let (r, g, b) = match hp as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = l - c / 2.0;
    let byte = |v: f64| ((v + m).clamp(0.0, 1.0) * 255.0).round() as u8;
    RGBColor(byte(r), byte(g), byte(b))
}

/// Text labels placed in pixels where they overlap no other and stay inside
/// the plotting area (greedy, in the order asked: the first asked win).
struct Labels {
    area: (std::ops::Range<i32>, std::ops::Range<i32>),
    placed: Vec<[i32; 4]>,
    omitted: usize,
}

impl Labels {
    fn new(area: (std::ops::Range<i32>, std::ops::Range<i32>)) -> Self {
        Self {
            area,
            placed: Vec::new(),
            omitted: 0,
        }
    }

    /// The top-left corner for `text` of font `size` px near pixel `at`, if
    /// some spot around it is free.
    fn place(&mut self, at: (i32, i32), text: &str, size: i32) -> Option<(i32, i32)> {
        let w = (text.chars().count() as f64 * size as f64 * 0.62).ceil() as i32 + 2;
        let h = size + 3;
        let offsets = [
            (6, -h - 2),
            (6, 4),
            (-w - 6, -h - 2),
            (-w - 6, 4),
            (-w / 2, -h - 8),
            (-w / 2, 8),
            (6, -2 * h - 4),
            (6, h + 6),
            (-w - 6, -2 * h - 4),
            (-w - 6, h + 6),
        ];
        for (dx, dy) in offsets {
            let r = [at.0 + dx, at.1 + dy, at.0 + dx + w, at.1 + dy + h];
            let inside = r[0] >= self.area.0.start
                && r[2] <= self.area.0.end
                && r[1] >= self.area.1.start
                && r[3] <= self.area.1.end;
            let free = self
                .placed
                .iter()
                .all(|q| r[2] <= q[0] || q[2] <= r[0] || r[3] <= q[1] || q[3] <= r[1]);
            if inside && free {
                self.placed.push(r);
                return Some((r[0], r[1]));
            }
        }
        self.omitted += 1;
        None
    }
}

pub fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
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
    let h = ((w as f64) * (hi.y - lo.y) / (hi.x - lo.x)).clamp(300.0, 1400.0) as u32 + 80;
    let whole = SVGBackend::new(path, (w, h)).into_drawing_area();
    whole.fill(&WHITE).map_err(plot_err)?;
    // The plot, and a line below it for what could not be labelled.
    let (root, note) = whole.split_vertically(h - 20);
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
    let n = paths.len();
    let mut texts = Vec::new();
    for (i, path) in paths.iter().enumerate() {
        draw_agent(&mut chart, sc, rec, i, path, &mut texts)?;
    }
    // Labels, resource names first: every agent by its name on its path
    // (beyond the legend's 12), then the resource changes.
    let mut labels = Labels::new(chart.plotting_area().get_pixel_range());
    let mut draw = |text: &str, at: Vec2, size: i32, c: RGBColor| -> anyhow::Result<()> {
        let px = chart.backend_coord(&(at.x, at.y));
        if let Some(corner) = labels.place(px, text, size) {
            // A light backing, so that a label over a path stays readable.
            if let Some(r) = labels.placed.last() {
                root.draw(&Rectangle::new(
                    [(r[0], r[1]), (r[2], r[3])],
                    WHITE.mix(0.75).filled(),
                ))
                .map_err(plot_err)?;
            }
            root.draw(&Text::new(
                text.to_string(),
                corner,
                ("sans-serif", size).into_font().color(&c),
            ))
            .map_err(plot_err)?;
        }
        Ok(())
    };
    for (k, r) in sc.resources.iter().enumerate() {
        let name = sc.resource_name(shared_types::ResourceId(k as u8));
        draw(name, r.input, 14, BLACK)?;
    }
    if n > 12 {
        for (i, path) in paths.iter().enumerate() {
            if let Some(q) = path.get(path.len() * 2 / 5) {
                draw(&format!("A{}", i + 1), *q, 11, agent_color(i, n))?;
            }
        }
    }
    for (text, at, c) in &texts {
        draw(text, *at, 11, *c)?;
    }
    if labels.omitted > 0 {
        note.draw(&Text::new(
            format!(
                "{} labels left out where they would overlap (every resource change is in summary.json, per_agent)",
                labels.omitted
            ),
            (10, 2),
            ("sans-serif", 11).into_font().color(&BLACK.mix(0.7)),
        ))
        .map_err(plot_err)?;
    }
    if n <= 12 {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(plot_err)?;
    }
    whole
        .present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

type Floor<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The floor: obstacles (grey discs) and resources (input square, output
/// dot; their names are labels).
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
    for r in &sc.resources {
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
    }
    Ok(())
}

/// A label to place: text, where (floor coordinates), colour.
type Label = (String, Vec2, RGBColor);

/// Agent `i`: its straight-line guess to its first resource, its executed
/// path, its start, and a cross where it changed its resource (its label
/// goes to `texts`).
fn draw_agent(
    chart: &mut Floor<'_, '_>,
    sc: &Scenario,
    rec: &RunRecord,
    i: usize,
    path: &[Vec2],
    texts: &mut Vec<Label>,
) -> anyhow::Result<()> {
    let s = &rec.fleet.specs[i];
    let c = agent_color(i, rec.fleet.specs.len());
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
            texts.push((label, q, c));
        }
    }
    Ok(())
}

/// `step_times.svg`: histogram of the per-agent compute time of step 1 + step 2 in
/// each update where the agent searched (OPT1 or OPT2), with `T_c` marked; the
/// updates without search are counted in the caption.
pub fn step_times(path: &Path, sc: &Scenario, rec: &RunRecord) -> anyhow::Result<()> {
    let times: Vec<f64> = rec
        .tally
        .steps_us
        .iter()
        .map(|&us| us as f64 / 1e3)
        .collect();
    let idle = rec.tally.agent_updates as usize - times.len();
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

/// A shift's Gantt chart (`gantt.svg`): one row per machine and station, a bar
/// per operation from its start to its completion coloured by product type
/// (the queue before it in grey, from arrival to start), breakdowns in red.
pub fn gantt(
    path: &Path,
    sc: &Scenario,
    p: &factory::production::Production,
    breakdowns: &[scenario::shift::Breakdown],
    end_s: f64,
) -> anyhow::Result<()> {
    use scenario::shift::ResourceKind;
    let rows: Vec<usize> = (0..sc.resources.len())
        .filter(|&b| sc.kinds.get(b) != Some(&ResourceKind::Parking))
        .collect();
    let name = |b: usize| {
        sc.resource_name(shared_types::ResourceId(b as u8))
            .to_string()
    };
    let names: Vec<String> = rows.iter().map(|&b| name(b)).collect();
    let row_of = |r: &str| names.iter().position(|n| n == r);
    let n_rows = rows.len().max(1);
    let root = SVGBackend::new(path, (1200, 120 + 28 * n_rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{}: operations per resource (grey: queued; red: down)",
                sc.name
            ),
            ("sans-serif", 16),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..end_s.max(1.0), -0.5..n_rows as f64 - 0.5)
        .map_err(plot_err)?;
    let labels = names.clone();
    // Row k (from the top) is centred on y = n_rows - 1 - k: a label per integer.
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_labels(n_rows)
        .y_label_formatter(&move |y: &f64| {
            let k = y.round();
            if (y - k).abs() < 1e-6 && k >= 0.0 && (k as usize) < n_rows {
                labels[n_rows - 1 - k as usize].clone()
            } else {
                String::new()
            }
        })
        .disable_y_mesh()
        .draw()
        .map_err(plot_err)?;
    let y_of = |k: usize| (n_rows - 1 - k) as f64;
    let bar = |k: usize, a: f64, b: f64, c: RGBAColor| {
        let y = y_of(k);
        Rectangle::new([(a, y - 0.35), (b, y + 0.35)], c.filled())
    };
    let mut bars = Vec::new();
    for l in &p.legs {
        let (Some(r), Some(ta), Some(st), Some(ct)) = (
            l.resource.as_deref(),
            l.arrival_s,
            l.start_s,
            l.completion_s,
        ) else {
            continue;
        };
        let Some(k) = row_of(r) else { continue };
        let kind = l.product.map_or(0, |pi| p.products[pi].kind);
        if st > ta {
            bars.push(bar(k, ta, st, RGBColor(190, 190, 190).mix(0.8)));
        }
        bars.push(bar(k, st, ct, color(kind).mix(0.85)));
    }
    for b in breakdowns {
        if let Some(k) = rows.iter().position(|&r| r == b.resource.index()) {
            bars.push(bar(k, b.at_s, b.at_s + b.for_s, RED.mix(0.45)));
        }
    }
    chart.draw_series(bars).map_err(plot_err)?;
    for (k, t) in p.shift().products.iter().enumerate() {
        chart
            .draw_series(std::iter::empty::<Rectangle<(f64, f64)>>())
            .map_err(plot_err)?
            .label(t.name.clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], color(k).filled()));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}

/// A shift's work in progress over time (`wip.svg`): products released and
/// not yet delivered, per type and in all, with the shift's end.
pub fn wip(
    path: &Path,
    sc: &Scenario,
    p: &factory::production::Production,
    end_s: f64,
) -> anyhow::Result<()> {
    let step = 10.0;
    let times: Vec<f64> = (0..=((end_s / step).ceil() as usize))
        .map(|k| k as f64 * step)
        .collect();
    let count = |t: f64, kind: Option<usize>| {
        p.products
            .iter()
            .filter(|x| kind.is_none_or(|k| x.kind == k) && x.in_progress_at(t))
            .count() as f64
    };
    let total: Vec<(f64, f64)> = times.iter().map(|&t| (t, count(t, None))).collect();
    let y_max = total.iter().map(|x| x.1).fold(1.0, f64::max) * 1.15;
    let root = SVGBackend::new(path, (900, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{}: work in progress", sc.name), ("sans-serif", 16))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..end_s.max(1.0), 0.0..y_max)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("products in the system")
        .draw()
        .map_err(plot_err)?;
    for (k, t) in p.shift().products.iter().enumerate() {
        let line: Vec<(f64, f64)> = times.iter().map(|&x| (x, count(x, Some(k)))).collect();
        chart
            .draw_series(LineSeries::new(line, color(k).stroke_width(1)))
            .map_err(plot_err)?
            .label(t.name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color(k)));
    }
    chart
        .draw_series(LineSeries::new(total, BLACK.stroke_width(2)))
        .map_err(plot_err)?
        .label("all")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK.stroke_width(2)));
    let shift_end = p.shift().duration_s;
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(shift_end, 0.0), (shift_end, y_max)],
            RED.stroke_width(1),
        )))
        .map_err(plot_err)?
        .label("end of shift")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fifty agents get fifty colours, no two closer than 40 in RGB (the
    /// ten-colour palette's closest pair: 63).
    #[test]
    fn fifty_agents_have_fifty_colours() {
        let n = 50;
        let cs: Vec<RGBColor> = (0..n).map(|i| agent_color(i, n)).collect();
        let d = |a: &RGBColor, b: &RGBColor| {
            let sq = |x: u8, y: u8| (x as f64 - y as f64).powi(2);
            (sq(a.0, b.0) + sq(a.1, b.1) + sq(a.2, b.2)).sqrt()
        };
        for i in 0..n {
            for j in 0..i {
                assert!(
                    d(&cs[i], &cs[j]) >= 40.0,
                    "A{} and A{}: {:?} {:?}",
                    i + 1,
                    j + 1,
                    cs[i],
                    cs[j]
                );
            }
        }
    }

    /// Labels never overlap, never leave the area; one that cannot be placed
    /// is counted.
    #[test]
    fn labels_neither_overlap_nor_leave_the_area() {
        let mut l = Labels::new((0..300, 0..200));
        let mut got = Vec::new();
        for k in 0..200 {
            let at = ((k * 37) % 300, (k * 53) % 200);
            if let Some(c) = l.place(at, "A12 R1->R3 at 12.5 s", 11) {
                got.push(c);
            }
        }
        assert_eq!(got.len() + l.omitted, 200);
        assert!(l.omitted > 0 && !got.is_empty());
        for (i, a) in l.placed.iter().enumerate() {
            assert!(
                a[0] >= 0 && a[2] <= 300 && a[1] >= 0 && a[3] <= 200,
                "{a:?}"
            );
            for b in &l.placed[..i] {
                assert!(a[2] <= b[0] || b[2] <= a[0] || a[3] <= b[1] || b[3] <= a[1]);
            }
        }
    }
}
