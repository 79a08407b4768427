//! `latency.png`: round latency against payload size, lbcs against the copy baseline, on
//! log axes (median solid, p99 dashed).

use std::path::Path;

use lbcs::error::Failure;
use plotters::prelude::*;
use plotters::style::FontStyle;

use super::common::PayloadPoint;

const FONT: &str = "sans-serif";

/// Name, colour, solid (median) or dashed (p99), and the value it plots.
type Series = (&'static str, RGBColor, bool, fn(&PayloadPoint) -> f64);

pub fn latency_png(path: &Path, points: &[PayloadPoint]) -> Result<(), Failure> {
    // The font ships inside the binary: the plot never depends on the machine's fonts.
    let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    let fail = |e: &dyn std::fmt::Display| {
        Failure::runtime(format!("bench: cannot draw `{}`: {e}", path.display()))
    };
    if points.is_empty() {
        return Err(fail(&"no payload points"));
    }
    let xs: Vec<f64> = points
        .iter()
        .map(|p| p.individuals_per_swarm as f64)
        .collect();
    let ys: Vec<f64> = points
        .iter()
        .flat_map(|p| {
            [
                p.over.lbcs.median_us,
                p.over.lbcs.p99_us,
                p.over.uds.median_us,
                p.over.uds.p99_us,
            ]
        })
        .collect();
    let (x0, x1) = (xs[0].min(8.0), xs[xs.len() - 1].max(65_536.0) * 1.2);
    let y0 = ys.iter().copied().fold(f64::INFINITY, f64::min) / 2.0;
    let y1 = ys.iter().copied().fold(0.0, f64::max) * 2.0;
    let root = BitMapBackend::new(path, (1000, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Lockstep round latency, K = 2 (lower is better)",
            (FONT, 26),
        )
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d((x0..x1).log_scale(), (y0.max(1e-3)..y1).log_scale())
        .map_err(|e| fail(&e))?;
    chart
        .configure_mesh()
        .x_desc("individuals per swarm")
        .y_desc("round latency (µs)")
        .label_style((FONT, 16))
        .draw()
        .map_err(|e| fail(&e))?;
    let blue = RGBColor(31, 119, 180);
    let orange = RGBColor(255, 127, 14);
    let series: [Series; 4] = [
        ("lbcs (shared memory) median", blue, true, |p| {
            p.over.lbcs.median_us
        }),
        ("lbcs p99", blue, false, |p| p.over.lbcs.p99_us),
        ("Unix socket + serialisation median", orange, true, |p| {
            p.over.uds.median_us
        }),
        ("Unix socket p99", orange, false, |p| p.over.uds.p99_us),
    ];
    for (name, color, solid, value) in series {
        let data: Vec<(f64, f64)> = points
            .iter()
            .map(|p| (p.individuals_per_swarm as f64, value(p)))
            .collect();
        let style = color.stroke_width(if solid { 3 } else { 1 });
        let drawn = if solid {
            chart.draw_series(LineSeries::new(data.clone(), style))
        } else {
            chart.draw_series(DashedLineSeries::new(data.clone(), 6, 4, style))
        }
        .map_err(|e| fail(&e))?;
        drawn
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        chart
            .draw_series(
                data.iter()
                    .map(|&(x, y)| Circle::new((x, y), 3, color.filled())),
            )
            .map_err(|e| fail(&e))?;
    }
    chart
        .configure_series_labels()
        .label_font((FONT, 16))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|e| fail(&e))?;
    root.present().map_err(|e| fail(&e))?;
    Ok(())
}
