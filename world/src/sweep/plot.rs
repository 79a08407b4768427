//! `sweep.png`, drawn from `sweep.json` and `sweep.csv` alone: with one swept key (or only
//! seeds), L_final and the smallest clearance against its value; with two, a heat map of the
//! smallest clearance over both, failed runs crossed out. More keys have no picture: which two
//! to show is the user's choice (`sweep.csv` has every column).

use std::path::Path;

use lbcs::error::Failure;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::manifest::Manifest;
use super::table::Table;

pub const SWEEP_PNG: &str = "sweep.png";
const FONT: &str = "sans-serif";
const OK_COLOUR: RGBColor = RGBColor(31, 119, 180);
const FAILED: RGBColor = RGBColor(200, 0, 0);

fn plot_err(e: impl std::fmt::Display) -> Failure {
    Failure::runtime(format!("cannot draw {SWEEP_PNG}: {e}"))
}

/// A panel: its metric's name, whether on a log axis, and the metric of a run.
type Series = (&'static str, bool, fn(&Cell) -> Option<f64>);

/// A swept dimension: its column and its values in plan order.
struct Axis {
    column: String,
    values: Vec<String>,
}

/// One row as the plot sees it.
struct Cell {
    coords: Vec<usize>,
    l_final: f64,
    clearance: Option<f64>,
    ok: bool,
}

/// Draws `sweep.png` into `dir`, or says why there is none.
pub fn draw(dir: &Path, m: &Manifest, t: &Table) -> Result<(), Failure> {
    let mut axes: Vec<Axis> = m
        .keys
        .iter()
        .filter(|k| k.values.len() > 1)
        .map(|k| Axis {
            column: k.key.clone(),
            values: k.values.clone(),
        })
        .collect();
    if let Some(seeds) = m.seeds.as_ref().filter(|s| s.len() > 1) {
        axes.push(Axis {
            column: "seed".into(),
            values: seeds.iter().map(u64::to_string).collect(),
        });
    }
    if !(1..=2).contains(&axes.len()) {
        return Err(Failure::runtime(format!(
            "{} swept keys; {SWEEP_PNG} shows one or two",
            axes.len()
        )));
    }
    let cells = cells(t, &axes);
    if cells.is_empty() {
        return Err(Failure::runtime("no finished run to show yet"));
    }
    let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    let path = dir.join(SWEEP_PNG);
    let root = BitMapBackend::new(&path, (1000, 760)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    match axes.len() {
        1 => against_value(&root, &axes[0], &cells)?,
        _ => heat_map(&root, &axes, &cells)?,
    }
    root.present().map_err(plot_err)
}

fn cells(t: &Table, axes: &[Axis]) -> Vec<Cell> {
    let number = |row: &[String], col: &str| t.field(row, col).parse::<f64>().ok();
    t.rows
        .values()
        .filter_map(|row| {
            let coords = axes
                .iter()
                .map(|a| a.values.iter().position(|v| v == t.field(row, &a.column)))
                .collect::<Option<Vec<usize>>>()?;
            let clearance = [
                "clearance.within_swarm",
                "clearance.between_swarms",
                "clearance.obstacle",
            ]
            .iter()
            .filter_map(|c| number(row, c))
            .reduce(f64::min);
            Some(Cell {
                coords,
                l_final: number(row, "L_final").unwrap_or(f64::NAN),
                clearance,
                ok: t.row_ok(row),
            })
        })
        .collect()
}

/// The range of `vs` with a margin, never empty.
fn span(vs: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (lo, hi) = vs
        .filter(|v| v.is_finite() && (!log || *v > 0.0))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return if log { (1e-3, 1.0) } else { (0.0, 1.0) };
    }
    match log {
        true => (lo / 2.0, hi * 2.0),
        false => {
            let pad = ((hi - lo) * 0.1).max(lo.abs() * 0.05).max(1e-9);
            (lo - pad, hi + pad)
        }
    }
}

/// One key: L_final (log axis) above, the smallest clearance below, one point per run.
fn against_value(
    root: &DrawingArea<BitMapBackend, Shift>,
    axis: &Axis,
    cells: &[Cell],
) -> Result<(), Failure> {
    let numeric: Option<Vec<f64>> = axis.values.iter().map(|v| v.parse::<f64>().ok()).collect();
    let xs: Vec<f64> = numeric
        .clone()
        .unwrap_or_else(|| (0..axis.values.len()).map(|i| i as f64).collect());
    let (x0, x1) = span(xs.iter().copied(), false);
    let labels = axis.values.clone();
    let categorical = numeric.is_none();
    let x_label = move |x: &f64| match categorical {
        false => format!("{x}"),
        true => {
            let i = x.round();
            match (x - i).abs() < 1e-6 && i >= 0.0 {
                true => labels.get(i as usize).cloned().unwrap_or_default(),
                false => String::new(),
            }
        }
    };
    let panels = root.split_evenly((2, 1));
    let caption = format!("sweep over {} (✕ failed)", axis.column);
    let series: [Series; 2] = [
        ("L_final", true, |c| Some(c.l_final)),
        ("smallest clearance (edge gap)", false, |c| c.clearance),
    ];
    for (panel, (name, log, value)) in panels.iter().zip(series) {
        let points: Vec<(f64, f64, bool)> = cells
            .iter()
            .filter_map(|c| Some((xs[c.coords[0]], value(c)?, c.ok)))
            .filter(|(_, y, _)| y.is_finite() && (!log || *y > 0.0))
            .collect();
        let (y0, y1) = span(points.iter().map(|p| p.1), log);
        let mut b = ChartBuilder::on(panel);
        b.margin(15).x_label_area_size(45).y_label_area_size(90);
        if name == "L_final" {
            b.caption(&caption, (FONT, 24));
        }
        if log {
            let mut chart = b
                .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
                .map_err(plot_err)?;
            chart
                .configure_mesh()
                .x_desc(&axis.column)
                .y_desc(name)
                .x_label_formatter(&x_label)
                .y_label_formatter(&|v: &f64| format!("{v:.0e}"))
                .label_style((FONT, 15))
                .draw()
                .map_err(plot_err)?;
            scatter(&mut chart, &points)?;
        } else {
            let mut chart = b.build_cartesian_2d(x0..x1, y0..y1).map_err(plot_err)?;
            chart
                .configure_mesh()
                .x_desc(&axis.column)
                .y_desc(name)
                .x_label_formatter(&x_label)
                .label_style((FONT, 15))
                .draw()
                .map_err(plot_err)?;
            scatter(&mut chart, &points)?;
        }
    }
    Ok(())
}

/// The runs' points: a filled circle for one that succeeded, a red cross for one that failed.
fn scatter<X, Y>(
    chart: &mut ChartContext<BitMapBackend, Cartesian2d<X, Y>>,
    points: &[(f64, f64, bool)],
) -> Result<(), Failure>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let ok = points.iter().filter(|p| p.2);
    chart
        .draw_series(ok.map(|&(x, y, _)| Circle::new((x, y), 5, OK_COLOUR.filled())))
        .map_err(plot_err)?;
    let failed = points.iter().filter(|p| !p.2);
    chart
        .draw_series(failed.map(|&(x, y, _)| Cross::new((x, y), 7, FAILED.stroke_width(3))))
        .map_err(plot_err)?;
    Ok(())
}

/// Two keys: a cell per pair of values, coloured by the smallest clearance over its runs
/// (every seed), with the value written in; a cell with a failed run is crossed out.
fn heat_map(
    root: &DrawingArea<BitMapBackend, Shift>,
    axes: &[Axis],
    cells: &[Cell],
) -> Result<(), Failure> {
    let (nx, ny) = (axes[0].values.len(), axes[1].values.len());
    let mut grid: Vec<Vec<(Option<f64>, bool, bool)>> = vec![vec![(None, true, false); ny]; nx];
    for c in cells {
        let g = &mut grid[c.coords[0]][c.coords[1]];
        g.0 = match (g.0, c.clearance) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        g.1 &= c.ok;
        g.2 = true;
    }
    let values = grid.iter().flatten().filter_map(|g| g.0);
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    let (chart_area, bar_area) = root.split_horizontally(860);
    let mut chart = ChartBuilder::on(&chart_area)
        .caption(
            format!(
                "smallest clearance (edge gap) over {} × {}; ✕ failed",
                axes[0].column, axes[1].column
            ),
            (FONT, 19),
        )
        .margin(15)
        .x_label_area_size(50)
        .y_label_area_size(90)
        .build_cartesian_2d(0.0..nx as f64, 0.0..ny as f64)
        .map_err(plot_err)?;
    let label = |values: Vec<String>| {
        move |v: &f64| {
            let i = v - 0.5;
            match (i - i.round()).abs() < 1e-6 && i >= 0.0 {
                true => values.get(i.round() as usize).cloned().unwrap_or_default(),
                false => String::new(),
            }
        }
    };
    let (xl, yl) = (label(axes[0].values.clone()), label(axes[1].values.clone()));
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(&axes[0].column)
        .y_desc(&axes[1].column)
        .x_labels(nx * 2 + 1)
        .y_labels(ny * 2 + 1)
        .x_label_formatter(&xl)
        .y_label_formatter(&yl)
        .label_style((FONT, 15))
        .draw()
        .map_err(plot_err)?;
    let text = TextStyle::from((FONT, 16).into_font()).pos(Pos::new(HPos::Center, VPos::Center));
    for (i, column) in grid.iter().enumerate() {
        for (j, &(value, ok, ran)) in column.iter().enumerate() {
            let (x, y) = (i as f64, j as f64);
            let fill = match value {
                Some(v) => shade((v - lo) / (hi - lo).max(f64::MIN_POSITIVE)),
                None => RGBColor(230, 230, 230),
            };
            chart
                .draw_series([Rectangle::new([(x, y), (x + 1.0, y + 1.0)], fill.filled())])
                .map_err(plot_err)?;
            let words = match (ran, value) {
                (false, _) => "not run".to_string(),
                (true, Some(v)) if ok => format!("{v:.4}"),
                (true, Some(v)) => format!("{v:.4} (failed)"),
                (true, None) => "—".to_string(),
            };
            // Dark cells get white words.
            let dark = value.is_some_and(|v| (v - lo) / (hi - lo).max(f64::MIN_POSITIVE) < 0.5);
            let style = text.clone().color(if dark { &WHITE } else { &BLACK });
            chart
                .draw_series([Text::new(words, (x + 0.5, y + 0.5), style)])
                .map_err(plot_err)?;
            if ran && !ok {
                let cross = FAILED.mix(0.7).stroke_width(2);
                let (a, b) = (0.15, 0.85);
                chart
                    .draw_series([
                        PathElement::new([(x + a, y + a), (x + b, y + b)], cross),
                        PathElement::new([(x + a, y + b), (x + b, y + a)], cross),
                    ])
                    .map_err(plot_err)?;
            }
        }
    }
    colour_bar(&bar_area, lo, hi)
}

/// From dark blue (smallest) to yellow (largest): a clearance near 0 stands out.
fn shade(f: f64) -> RGBColor {
    let stops = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let f = if f.is_finite() {
        f.clamp(0.0, 1.0)
    } else {
        0.5
    };
    let at = f * (stops.len() - 1) as f64;
    let (k, r) = (
        (at.floor() as usize).min(stops.len() - 2),
        at - at.floor().min((stops.len() - 2) as f64),
    );
    let mix = |a: f64, b: f64| (a + (b - a) * r).round() as u8;
    let (a, b) = (stops[k], stops[k + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

fn colour_bar(area: &DrawingArea<BitMapBackend, Shift>, lo: f64, hi: f64) -> Result<(), Failure> {
    let (lo, hi) = if lo.is_finite() {
        (lo, hi.max(lo + 1e-12))
    } else {
        (0.0, 1.0)
    };
    let mut chart = ChartBuilder::on(area)
        .margin_top(60)
        .margin_bottom(65)
        .margin_right(10)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0..1.0, lo..hi)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_labels(6)
        .y_label_formatter(&|v: &f64| format!("{v:.4}"))
        .label_style((FONT, 13))
        .draw()
        .map_err(plot_err)?;
    let steps = 100;
    chart
        .draw_series((0..steps).map(|s| {
            let (a, b) = (s as f64 / steps as f64, (s + 1) as f64 / steps as f64);
            let y = |f: f64| lo + (hi - lo) * f;
            Rectangle::new([(0.0, y(a)), (1.0, y(b))], shade(a).filled())
        }))
        .map_err(plot_err)?;
    Ok(())
}
