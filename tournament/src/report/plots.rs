//! The report's plots as inline SVG (plotters): grouped bars with error
//! bars, lines, and the track with each entrant's driven line.

use anyhow::Result;
use plotters::prelude::*;
use race::log::Points;
use trainer::plot::COLORS;

/// A bar series: name, one value per group, optional error bars.
pub type Bars<'a> = (&'a str, Vec<f64>, Option<Vec<f64>>);
/// An entrant's driven line and its collision points.
pub type Driven = (String, Points, Points);

fn perr<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plot: {e:?}")
}

/// Grouped bars: one group per label, one bar per series, optional error bars.
pub fn bars_svg(title: &str, y_label: &str, labels: &[String], series: &[Bars]) -> Result<String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (720, 320)).into_drawing_area();
        root.fill(&WHITE).map_err(perr)?;
        let top = series
            .iter()
            .flat_map(|(_, v, e)| {
                v.iter()
                    .enumerate()
                    .map(move |(i, x)| x + e.as_ref().map(|e| e[i]).unwrap_or(0.0))
            })
            .filter(|x| x.is_finite())
            .fold(0.0f64, f64::max);
        let top = if top > 0.0 { top * 1.15 } else { 1.0 };
        let n = labels.len().max(1);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..n as f64, 0f64..top)
            .map_err(perr)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_desc(y_label)
            .draw()
            .map_err(perr)?;
        // Group names along the top of the plot area, one per group.
        chart
            .draw_series(labels.iter().enumerate().map(|(i, l)| {
                Text::new(
                    l.clone(),
                    (i as f64 + 0.1, top * 0.985),
                    ("sans-serif", 11).into_font().color(&BLACK),
                )
            }))
            .map_err(perr)?;
        let k = series.len().max(1) as f64;
        let w = 0.8 / k;
        for (si, (name, vals, errs)) in series.iter().enumerate() {
            let color = COLORS[si % COLORS.len()];
            let x0 = |i: usize| i as f64 + 0.1 + si as f64 * w;
            chart
                .draw_series(vals.iter().enumerate().filter(|(_, v)| v.is_finite()).map(
                    |(i, &v)| Rectangle::new([(x0(i), 0.0), (x0(i) + w * 0.9, v)], color.filled()),
                ))
                .map_err(perr)?
                .label(*name)
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 10, y + 5)], color.filled())
                });
            if let Some(errs) = errs {
                chart
                    .draw_series(
                        vals.iter()
                            .zip(errs)
                            .enumerate()
                            .filter(|(_, (v, e))| v.is_finite() && e.is_finite())
                            .map(|(i, (&v, &e))| {
                                let xc = x0(i) + w * 0.45;
                                PathElement::new(
                                    vec![(xc, (v - e).max(0.0)), (xc, v + e)],
                                    BLACK.stroke_width(2),
                                )
                            }),
                    )
                    .map_err(perr)?;
            }
        }
        if series.len() > 1 {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(perr)?;
        }
        root.present().map_err(perr)?;
    }
    Ok(svg)
}

/// Lines of (x, y) points, one per series.
pub fn lines_svg(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (720, 320)).into_drawing_area();
        root.fill(&WHITE).map_err(perr)?;
        let pts = series
            .iter()
            .flat_map(|(_, p)| p.iter())
            .filter(|p| p.1.is_finite());
        let (mut x1, mut y0, mut y1) = (1.0f64, f64::INFINITY, f64::NEG_INFINITY);
        for &(x, y) in pts {
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !y0.is_finite() {
            (y0, y1) = (0.0, 1.0);
        }
        let pad = ((y1 - y0) * 0.1).max(0.5);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(0.5f64..x1 + 0.5, y0 - pad..y1 + pad)
            .map_err(perr)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .draw()
            .map_err(perr)?;
        for (i, (name, p)) in series.iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            chart
                .draw_series(LineSeries::new(p.clone(), color.stroke_width(2)))
                .map_err(perr)?
                .label(name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 14, y)], color.stroke_width(2))
                });
            chart
                .draw_series(
                    p.iter()
                        .map(|&(x, y)| Circle::new((x, y), 3, color.filled())),
                )
                .map_err(perr)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(perr)?;
        root.present().map_err(perr)?;
    }
    Ok(svg)
}

/// The track (centerline edges) with each entrant's driven line.
pub fn track_svg(track: &str, lines: &[Driven]) -> Result<String> {
    let t = arena::resolve_track(track)?;
    let cl = &t.centerline.points;
    let n = cl.len();
    let edge = |side: f64| -> Vec<(f64, f64)> {
        (0..=n)
            .map(|k| {
                let (i, j) = (k % n, (k + 1) % n);
                let (dx, dy) = (cl[j].x - cl[i].x, cl[j].y - cl[i].y);
                let l = (dx * dx + dy * dy).sqrt().max(1e-9);
                let (nx, ny) = (-dy / l, dx / l);
                let w = if side > 0.0 {
                    cl[i].w_left
                } else {
                    -cl[i].w_right
                };
                (cl[i].x + nx * w, cl[i].y + ny * w)
            })
            .collect()
    };
    let (left, right) = (edge(1.0), edge(-1.0));
    let all = left.iter().chain(&right);
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let (w, h) = (x1 - x0 + 2.0, y1 - y0 + 2.0);
    let px = 640.0;
    let py = (px * h / w).clamp(200.0, 900.0);
    let mut svg = String::new();
    {
        let root =
            SVGBackend::with_string(&mut svg, (px as u32, py as u32 + 40)).into_drawing_area();
        root.fill(&WHITE).map_err(perr)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(format!("driven lines on {}", t.name), ("sans-serif", 18))
            .margin(10)
            .build_cartesian_2d(x0 - 1.0..x1 + 1.0, y0 - 1.0..y1 + 1.0)
            .map_err(perr)?;
        for e in [left, right] {
            chart
                .draw_series(LineSeries::new(e, BLACK.stroke_width(1)))
                .map_err(perr)?;
        }
        for (i, (name, line, hits)) in lines.iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            chart
                .draw_series(LineSeries::new(line.clone(), color.stroke_width(1)))
                .map_err(perr)?
                .label(format!("{name} ({} collisions)", hits.len()))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 14, y)], color.stroke_width(2))
                });
            chart
                .draw_series(hits.iter().map(|&p| Cross::new(p, 6, RED.stroke_width(2))))
                .map_err(perr)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(perr)?;
        root.present().map_err(perr)?;
    }
    Ok(svg)
}
