//! The pictures of a run directory, drawn from its files alone (`scenario.toml` and the CSV
//! logs), so `lbcs-monitor plot RUN_DIR` can redraw them any time:
//! `lyapunov.png` (paper Fig. 4), `velocities.png` (Fig. 5), `positions.png` (Figs. 3, 6),
//! each also as SVG for papers and slides.

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::Path;

use lbcs::error::Failure;
use lbcs::rundir::files::{EVENTS_JSONL, LYAPUNOV_CSV, SCENARIO_TOML, TRAJECTORY_CSV};
use lbcs::scenario::{self, Overrides, Resolved};
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::run_files::{field, read_csv};

const SWARM_COLOURS: [RGBColor; 8] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(23, 190, 207),
    RGBColor(227, 119, 194),
    RGBColor(140, 86, 75),
];
const VIOLATION: RGBColor = RGBColor(200, 0, 0);
const FONT: &str = "sans-serif";

/// Swarm k's colour, in every picture of a run (the plots and the MCAP export's scene).
pub fn colour(k: usize) -> RGBColor {
    SWARM_COLOURS[k % SWARM_COLOURS.len()]
}

fn plot_err(what: &str, e: impl std::fmt::Display) -> Failure {
    Failure::runtime(format!("cannot draw {what}: {e}"))
}

/// One logged trajectory step: its time and, per swarm, (x, y, speed) of each individual.
type Snapshot = (f64, Vec<Vec<(f64, f64, f64)>>);

/// A violation from `events.jsonl`: step, t and the individuals as (swarm index, id).
struct Violation {
    step: u64,
    t: f64,
    who: Vec<(usize, usize)>,
}

/// The run's data as the plots need it.
struct RunData {
    resolved: Resolved,
    names: Vec<String>,
    /// (t, L) per logged step.
    lyapunov: Vec<(f64, f64)>,
    trajectory: BTreeMap<u64, Snapshot>,
    violations: Vec<Violation>,
}

fn load(dir: &Path) -> Result<RunData, Failure> {
    let scenario_path = dir.join(SCENARIO_TOML);
    let resolved = scenario::load(Some(&scenario_path), &Overrides::default())?;
    let names: Vec<String> = resolved
        .scenario
        .swarm
        .iter()
        .map(|s| s.name.clone())
        .collect();
    let index = |n: &str| names.iter().position(|x| x == n);
    let mut lyapunov = Vec::new();
    for rec in read_csv(dir, LYAPUNOV_CSV)? {
        lyapunov.push((field(&rec, 1, LYAPUNOV_CSV)?, field(&rec, 2, LYAPUNOV_CSV)?));
    }
    let mut trajectory: BTreeMap<u64, Snapshot> = BTreeMap::new();
    for rec in read_csv(dir, TRAJECTORY_CSV)? {
        let step: u64 = field(&rec, 0, TRAJECTORY_CSV)?;
        let t: f64 = field(&rec, 1, TRAJECTORY_CSV)?;
        let k = rec.get(2).and_then(index).ok_or_else(|| {
            Failure::bad_input(format!(
                "error: `trajectory.csv` names an unknown swarm in {rec:?}"
            ))
        })?;
        let (x, y, vx, vy): (f64, f64, f64, f64) = (
            field(&rec, 4, TRAJECTORY_CSV)?,
            field(&rec, 5, TRAJECTORY_CSV)?,
            field(&rec, 6, TRAJECTORY_CSV)?,
            field(&rec, 7, TRAJECTORY_CSV)?,
        );
        let entry = trajectory
            .entry(step)
            .or_insert_with(|| (t, vec![Vec::new(); names.len()]));
        entry.1[k].push((x, y, vx.hypot(vy)));
    }
    let mut violations = Vec::new();
    if let Ok(text) = std::fs::read_to_string(dir.join(EVENTS_JSONL)) {
        for line in text.lines() {
            let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
                continue;
            };
            if v["kind"] != "violation" {
                continue;
            }
            let who = v["individuals"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|i| {
                            Some((index(i["swarm"].as_str()?)?, i["id"].as_u64()? as usize))
                        })
                        .collect()
                })
                .unwrap_or_default();
            violations.push(Violation {
                step: v["step"].as_u64().unwrap_or(0),
                t: v["t"].as_f64().unwrap_or(0.0),
                who,
            });
        }
    }
    Ok(RunData {
        resolved,
        names,
        lyapunov,
        trajectory,
        violations,
    })
}

fn register_font() {
    // Registering twice is harmless; the font ships inside the binary, so plots never depend
    // on what fonts a machine has.
    let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    let _ = plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold());
}

/// Draws the three plots of the run directory `dir`, as PNG and as SVG.
pub fn render(dir: &Path) -> Result<Vec<String>, Failure> {
    register_font();
    let data = load(dir)?;
    let snapshots = snapshot_steps(&data);
    let cols = if snapshots.len() > 2 {
        2
    } else {
        snapshots.len().max(1)
    };
    let rows = snapshots.len().div_ceil(cols).max(1);
    let positions_size = (700 * cols as u32, 700 * rows as u32);
    let mut written = Vec::new();
    let mut draw = |name: &str,
                    size: (u32, u32),
                    png: &dyn Fn(&DrawingArea<BitMapBackend, Shift>) -> DrawResult,
                    svg: &dyn Fn(&DrawingArea<SVGBackend, Shift>) -> DrawResult|
     -> Result<(), Failure> {
        let file = format!("{name}.png");
        let path = dir.join(&file);
        let root = BitMapBackend::new(&path, size).into_drawing_area();
        png(&root)
            .and_then(|()| Ok(root.present()?))
            .map_err(|e| plot_err(&file, e))?;
        written.push(file);
        let file = format!("{name}.svg");
        let path = dir.join(&file);
        let root = SVGBackend::new(&path, size).into_drawing_area();
        svg(&root)
            .and_then(|()| Ok(root.present()?))
            .map_err(|e| plot_err(&file, e))?;
        written.push(file);
        Ok(())
    };
    draw(
        "lyapunov",
        (1200, 900),
        &|root| lyapunov_plot(root, &data),
        &|root| lyapunov_plot(root, &data),
    )?;
    draw(
        "velocities",
        (1200, 650),
        &|root| velocity_plot(root, &data),
        &|root| velocity_plot(root, &data),
    )?;
    draw(
        "positions",
        positions_size,
        &|root| positions_plot(root, &data, &snapshots, cols),
        &|root| positions_plot(root, &data, &snapshots, cols),
    )?;
    Ok(written)
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;

fn lyapunov_plot<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, d: &RunData) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let (upper, lower) = root.split_vertically(450);
    let t_max = d.lyapunov.last().map_or(1.0, |p| p.0).max(1e-9);
    let l_max = d
        .lyapunov
        .iter()
        .map(|p| p.1)
        .filter(|l| l.is_finite())
        .fold(0.0, f64::max)
        * 1.05;
    let positive: Vec<f64> = d
        .lyapunov
        .iter()
        .map(|p| p.1)
        .filter(|l| l.is_finite() && *l > 0.0)
        .collect();
    let l_min_pos = positive.iter().copied().fold(f64::INFINITY, f64::min);
    let title = format!("Lyapunov function L(t) — {}", d.resolved.scenario.name);

    let mut lin = ChartBuilder::on(&upper)
        .caption(format!("{title} (linear)"), (FONT, 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(90)
        .build_cartesian_2d(0.0..t_max, 0.0..l_max.max(1e-12))?;
    lin.configure_mesh()
        .x_desc("t")
        .y_desc("L(x)")
        .y_label_formatter(&|v| format!("{v:.2e}"))
        .label_style((FONT, 16))
        .draw()?;
    let finite: Vec<(f64, f64)> = d
        .lyapunov
        .iter()
        .copied()
        .filter(|p| p.1.is_finite())
        .collect();
    lin.draw_series(LineSeries::new(
        finite.iter().copied(),
        BLUE.stroke_width(2),
    ))?
    .label("L(x(t))")
    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    draw_violation_lines(&mut lin, d, 0.0, l_max)?;
    draw_legend(&mut lin)?;

    if positive.is_empty() {
        return Ok(());
    }
    let (lo, hi) = (l_min_pos * 0.5, l_max.max(l_min_pos * 2.0));
    let mut log = ChartBuilder::on(&lower)
        .caption(format!("{title} (log scale)"), (FONT, 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(90)
        .build_cartesian_2d(0.0..t_max, (lo..hi).log_scale())?;
    log.configure_mesh()
        .x_desc("t")
        .y_desc("L(x)")
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .label_style((FONT, 16))
        .draw()?;
    log.draw_series(LineSeries::new(
        finite.iter().copied().filter(|p| p.1 > 0.0),
        BLUE.stroke_width(2),
    ))?
    .label("L(x(t))")
    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    draw_violation_lines(&mut log, d, lo, hi)?;
    draw_legend(&mut log)?;
    Ok(())
}

/// The legend of a chart of the lyapunov and velocity plots.
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font((FONT, 16))
        .draw()?;
    Ok(())
}

fn draw_violation_lines<'a, DB: DrawingBackend + 'a, Y>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<plotters::coord::types::RangedCoordf64, Y>>,
    d: &RunData,
    lo: f64,
    hi: f64,
) -> DrawResult
where
    Y: Ranged<ValueType = f64>,
    DB::ErrorType: 'static,
{
    let mut first = true;
    for Violation { t, .. } in &d.violations {
        let series = chart.draw_series(std::iter::once(PathElement::new(
            vec![(*t, lo), (*t, hi)],
            VIOLATION.stroke_width(2),
        )))?;
        if first {
            series
                .label(format!("violation (first at t = {t})"))
                .legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], VIOLATION.stroke_width(2))
                });
            first = false;
        }
    }
    Ok(())
}

fn velocity_plot<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, d: &RunData) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let t_max = d.trajectory.values().last().map_or(1.0, |v| v.0).max(1e-9);
    let v_max = d
        .trajectory
        .values()
        .flat_map(|(_, sw)| sw.iter().flatten().map(|p| p.2))
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max)
        .max(1e-12)
        * 1.05;
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!("Speed of every individual — {}", d.resolved.scenario.name),
            (FONT, 24),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0..t_max, 0.0..v_max)?;
    chart
        .configure_mesh()
        .x_desc("t")
        .y_desc("|v| = sqrt(vx² + vy²)")
        .label_style((FONT, 16))
        .draw()?;
    for (k, name) in d.names.iter().enumerate() {
        let c = colour(k);
        let n = d.resolved.scenario.swarm[k].count;
        for i in 0..n {
            let pts = d
                .trajectory
                .values()
                .filter_map(|(t, sw)| sw[k].get(i).map(|p| (*t, p.2)))
                .filter(|p| p.1.is_finite());
            let s = chart.draw_series(LineSeries::new(pts, c.mix(0.8).stroke_width(1)))?;
            if i == 0 {
                s.label(format!("swarm {name} ({n})"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3))
                    });
            }
        }
    }
    draw_violation_lines(&mut chart, d, 0.0, v_max)?;
    draw_legend(&mut chart)?;
    Ok(())
}

/// Trajectory steps nearest to the snapshot times (`[monitor] snapshots`). A run that ended
/// early shows its last state for the times it did not reach.
fn snapshot_steps(d: &RunData) -> Vec<u64> {
    let t_last = d.trajectory.values().last().map_or(0.0, |v| v.0);
    let sc = &d.resolved.scenario;
    let wanted = sc
        .monitor
        .snapshots
        .clone()
        .unwrap_or_else(|| scenario::default_snapshots(sc.time.t_end));
    let mut steps: Vec<u64> = Vec::new();
    for t in wanted {
        let t = t.min(t_last);
        let best = d
            .trajectory
            .iter()
            .min_by(|a, b| (a.1.0 - t).abs().total_cmp(&(b.1.0 - t).abs()))
            .map(|(s, _)| *s);
        if let Some(s) = best
            && !steps.contains(&s)
        {
            steps.push(s);
        }
    }
    steps
}

fn disk(cx: f64, cy: f64, r: f64) -> Vec<(f64, f64)> {
    (0..32)
        .map(|i| {
            let a = i as f64 / 32.0 * std::f64::consts::TAU;
            (cx + r * a.cos(), cy + r * a.sin())
        })
        .collect()
}

/// The one square view of every panel, so sizes and distances compare across them: every
/// logged position, target and obstacle, with a margin.
fn square_view(d: &RunData) -> (Range<f64>, Range<f64>) {
    let sc = &d.resolved.scenario;
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    let mut grow = |x: f64, y: f64, r: f64| {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(x - r);
            x1 = x1.max(x + r);
            y0 = y0.min(y - r);
            y1 = y1.max(y + r);
        }
    };
    for (_, sw) in d.trajectory.values() {
        for p in sw.iter().flatten() {
            grow(p.0, p.1, 0.5);
        }
    }
    for s in &sc.swarm {
        grow(s.target.center[0], s.target.center[1], s.target.radius);
    }
    for o in &sc.obstacle {
        grow(o.center[0], o.center[1], o.radius);
    }
    let half = ((x1 - x0).max(y1 - y0) / 2.0 + 2.0).max(1.0);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    ((cx - half)..(cx + half), (cy - half)..(cy + half))
}

fn positions_plot<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    d: &RunData,
    steps: &[u64],
    cols: usize,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let view = square_view(d);
    let rows = steps.len().div_ceil(cols).max(1);
    let panels = root.split_evenly((rows, cols));
    for (panel, step) in panels.iter().zip(steps) {
        let mut chart = panel_chart(panel, d, *step, &view)?;
        draw_obstacles(&mut chart, d)?;
        for k in 0..d.resolved.scenario.swarm.len() {
            draw_swarm(&mut chart, d, k, *step)?;
        }
        draw_first_violation(&mut chart, d, *step)?;
        chart
            .draw_series(std::iter::once(TriangleMarker::new(
                (f64::NAN, f64::NAN),
                0,
                BLACK.filled(),
            )))?
            .label("centroid")
            .legend(|(x, y)| TriangleMarker::new((x + 7, y), 6, BLACK.filled()));
        // One legend, on the first panel, above the middle where starts and targets are not.
        if step == &steps[0] {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperMiddle)
                .background_style(WHITE.mix(0.6))
                .border_style(BLACK)
                .label_font((FONT, 14))
                .draw()?;
        }
    }
    root.present()?;
    Ok(())
}

/// A panel of the positions plot: the chart of `view`, named by the step's time.
type PanelChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

fn panel_chart<'a, DB: DrawingBackend>(
    panel: &'a DrawingArea<DB, Shift>,
    d: &RunData,
    step: u64,
    (xr, yr): &(Range<f64>, Range<f64>),
) -> Result<PanelChart<'a, DB>, Box<dyn std::error::Error>>
where
    DB::ErrorType: 'static,
{
    let (t, _) = &d.trajectory[&step];
    let mut chart = ChartBuilder::on(panel)
        .caption(
            format!("{} at t = {t}", d.resolved.scenario.name),
            (FONT, 22),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(xr.clone(), yr.clone())?;
    chart
        .configure_mesh()
        .x_desc("x")
        .y_desc("y")
        .label_style((FONT, 14))
        .draw()?;
    Ok(chart)
}

fn draw_obstacles<DB: DrawingBackend>(chart: &mut PanelChart<'_, DB>, d: &RunData) -> DrawResult
where
    DB::ErrorType: 'static,
{
    for (o, ob) in d.resolved.scenario.obstacle.iter().enumerate() {
        let s = chart.draw_series(std::iter::once(Polygon::new(
            disk(ob.center[0], ob.center[1], ob.radius),
            RGBColor(120, 120, 120).filled(),
        )))?;
        if o == 0 {
            s.label("obstacle").legend(|(x, y)| {
                Rectangle::new(
                    [(x, y - 5), (x + 14, y + 5)],
                    RGBColor(120, 120, 120).filled(),
                )
            });
        }
    }
    Ok(())
}

/// Swarm k at `step`: the paths so far, the target, the individuals and their centroid.
fn draw_swarm<DB: DrawingBackend>(
    chart: &mut PanelChart<'_, DB>,
    d: &RunData,
    k: usize,
    step: u64,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let sw = &d.resolved.scenario.swarm[k];
    let c = colour(k);
    // Paths so far.
    for i in 0..sw.count {
        let path = d
            .trajectory
            .range(..=step)
            .filter_map(|(_, (_, s))| s[k].get(i).map(|p| (p.0, p.1)));
        chart.draw_series(LineSeries::new(path, c.mix(0.35).stroke_width(1)))?;
    }
    // Target disk and its centre.
    let (gx, gy) = (sw.target.center[0], sw.target.center[1]);
    chart.draw_series(std::iter::once(Polygon::new(
        disk(gx, gy, sw.target.radius),
        c.mix(0.15).filled(),
    )))?;
    chart.draw_series(std::iter::once(Cross::new((gx, gy), 7, c.stroke_width(2))))?;
    // Individuals as disks of their true radius, and the centroid.
    let now = &d.trajectory[&step].1[k];
    let series = chart.draw_series(
        now.iter()
            .map(|p| Polygon::new(disk(p.0, p.1, sw.radius), c.filled())),
    )?;
    series
        .label(format!("swarm {} (target ✕)", sw.name))
        .legend(move |(x, y)| Circle::new((x + 7, y), 5, c.filled()));
    if !now.is_empty() {
        let n = now.len() as f64;
        let (mx, my) = (
            now.iter().map(|p| p.0).sum::<f64>() / n,
            now.iter().map(|p| p.1).sum::<f64>() / n,
        );
        chart.draw_series(std::iter::once(TriangleMarker::new(
            (mx, my),
            7,
            BLACK.filled(),
        )))?;
    }
    Ok(())
}

/// The individuals of the run's first violation, on the panel of its step.
fn draw_first_violation<DB: DrawingBackend>(
    chart: &mut PanelChart<'_, DB>,
    d: &RunData,
    step: u64,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let Some(v) = d.violations.first() else {
        return Ok(());
    };
    if v.step != step {
        return Ok(());
    }
    let vt = v.t;
    let pts: Vec<(f64, f64)> = v
        .who
        .iter()
        .filter_map(|(k, i)| d.trajectory[&step].1.get(*k)?.get(*i).map(|p| (p.0, p.1)))
        .collect();
    chart
        .draw_series(
            pts.into_iter()
                .map(|p| Cross::new(p, 12, VIOLATION.stroke_width(3))),
        )?
        .label(format!("violation at t = {vt}"))
        .legend(|(x, y)| Cross::new((x + 7, y), 6, VIOLATION.stroke_width(2)));
    Ok(())
}
