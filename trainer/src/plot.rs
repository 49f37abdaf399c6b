//! Training curves as SVG (plotters): MAE (log scale) and NLL against step.

use anyhow::Result;
use plotters::prelude::*;

/// One curve: a label and (step, value) points.
pub struct Curve {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

/// The series colours of every Paddock plot (matplotlib's tab10).
pub const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    curves: &[Curve],
    log: bool,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let pts = curves
        .iter()
        .flat_map(|c| c.points.iter())
        .filter(|p| p.1.is_finite());
    let (mut x1, mut y0, mut y1) = (1.0f64, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in pts {
        x1 = x1.max(x);
        if !log || y > 0.0 {
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if !y0.is_finite() {
        (y0, y1) = (if log { 1e-3 } else { 0.0 }, 1.0);
    }
    if y1 <= y0 {
        y1 = y0 + 1e-3_f64.max(y0.abs() * 0.1);
    }
    let mut b = ChartBuilder::on(area);
    b.caption(title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(60);
    macro_rules! draw {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc("step")
                .light_line_style(WHITE.mix(0.0))
                .draw()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            for (i, c) in curves.iter().enumerate() {
                let color = COLORS[i % COLORS.len()];
                let pts: Vec<(f64, f64)> = c
                    .points
                    .iter()
                    .copied()
                    .filter(|p| p.1.is_finite() && (!log || p.1 > 0.0))
                    .collect();
                chart
                    .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                    .map_err(|e| anyhow::anyhow!("{e:?}"))?
                    .label(c.label.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2))
                    });
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        }};
    }
    if log {
        draw!(b
            .build_cartesian_2d(0f64..x1, (y0 * 0.8..y1 * 1.25).log_scale())
            .map_err(|e| anyhow::anyhow!("{e:?}"))?);
    } else {
        let pad = (y1 - y0) * 0.05;
        draw!(b
            .build_cartesian_2d(0f64..x1, y0 - pad..y1 + pad)
            .map_err(|e| anyhow::anyhow!("{e:?}"))?);
    }
    Ok(())
}

/// MAE and NLL side by side, as an SVG document.
pub fn curves_svg(title: &str, mae: &[Curve], nll: &[Curve]) -> Result<String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (960, 360)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let (l, r) = root.split_horizontally(480);
        panel(&l, &format!("{title}: MAE (rad)"), mae, true)?;
        panel(&r, &format!("{title}: NLL"), nll, false)?;
        root.present().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    }
    Ok(svg)
}
