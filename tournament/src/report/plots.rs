//! The report's plots as inline SVG (plotters): one row per entrant (its
//! name on the y axis, so names never overlap) for lap times (every lap a
//! dot, on an axis fitted to the laps) and for bars; lines; and the track
//! with each entrant's driven line, its legend beside the map.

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

/// Width of the per-entrant plots (px; the page is at most 1200 px wide).
const WIDTH: u32 = 960;

/// The plot height for `rows` entrant rows (the names are the y axis,
/// one per row, so they never overlap).
fn rows_height(rows: usize) -> u32 {
    (90 + 26 * rows as u32).max(200)
}

/// Width of the name column: the longest name at about 6.5 px a character.
fn names_width(names: &[String]) -> u32 {
    names.iter().map(|n| n.chars().count()).max().unwrap_or(4) as u32 * 7 + 16
}

/// The y range of one row per name (row k at y = k, the first name on top).
fn row_axis(n: usize) -> std::ops::Range<f64> {
    -0.6f64..n as f64 - 0.4
}

/// Writes each name left of its row, in the chart's label area.
fn row_names<DB: DrawingBackend, X: Ranged<ValueType = f64>>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    chart: &ChartContext<DB, Cartesian2d<X, plotters::coord::types::RangedCoordf64>>,
    x: f64,
    names: &[String],
) -> Result<()> {
    let n = names.len();
    for (i, name) in names.iter().enumerate() {
        let (_, py) = chart.backend_coord(&(x, (n - 1 - i) as f64));
        area.draw(&Text::new(
            name.clone(),
            (8, py - 7),
            ("sans-serif", 13).into_font().color(&BLACK),
        ))
        .map_err(|e| anyhow::anyhow!("plot: {e:?}"))?;
    }
    Ok(())
}

/// Horizontal bars from zero: one row per name, one bar per series in it;
/// the legend is below the plot, outside the bars.
pub fn hbars_svg(title: &str, x_label: &str, names: &[String], series: &[Bars]) -> Result<String> {
    let mut svg = String::new();
    {
        let n = names.len().max(1);
        let legend_h = if series.len() > 1 { 24 } else { 0 };
        let root = SVGBackend::with_string(&mut svg, (WIDTH, rows_height(n) + legend_h))
            .into_drawing_area();
        root.fill(&WHITE).map_err(perr)?;
        let (plot_area, legend_area) = root.split_vertically(rows_height(n));
        let top = series
            .iter()
            .flat_map(|(_, v, e)| {
                v.iter()
                    .enumerate()
                    .map(move |(i, x)| x + e.as_ref().map(|e| e[i]).unwrap_or(0.0))
            })
            .filter(|x| x.is_finite())
            .fold(0.0f64, f64::max);
        let top = if top > 0.0 { top * 1.12 } else { 1.0 };
        let mut chart = ChartBuilder::on(&plot_area)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(names_width(names))
            .build_cartesian_2d(0f64..top, row_axis(n))
            .map_err(perr)?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            .y_labels(0)
            .x_desc(x_label)
            .draw()
            .map_err(perr)?;
        row_names(&plot_area, &chart, 0.0, names)?;
        let k = series.len().max(1) as f64;
        let h = 0.8 / k;
        for (si, (_, vals, errs)) in series.iter().enumerate() {
            let color = COLORS[si % COLORS.len()];
            // Row of name i: n - 1 - i (the first name on top).
            let y0 = |i: usize| (n - 1 - i) as f64 + 0.4 - (si as f64 + 1.0) * h;
            chart
                .draw_series(vals.iter().enumerate().filter(|(_, v)| v.is_finite()).map(
                    |(i, &v)| Rectangle::new([(0.0, y0(i)), (v, y0(i) + h * 0.9)], color.filled()),
                ))
                .map_err(perr)?;
            if let Some(errs) = errs {
                chart
                    .draw_series(
                        vals.iter()
                            .zip(errs)
                            .enumerate()
                            .filter(|(_, (v, e))| v.is_finite() && e.is_finite())
                            .map(|(i, (&v, &e))| {
                                let yc = y0(i) + h * 0.45;
                                PathElement::new(
                                    vec![((v - e).max(0.0), yc), (v + e, yc)],
                                    BLACK.stroke_width(2),
                                )
                            }),
                    )
                    .map_err(perr)?;
            }
        }
        if series.len() > 1 {
            legend_row(&legend_area, series.iter().map(|s| s.0))?;
        }
        root.present().map_err(perr)?;
    }
    Ok(svg)
}

/// A legend as one row of swatches and names, in its own area.
fn legend_row<'a>(
    area: &DrawingArea<SVGBackend, plotters::coord::Shift>,
    names: impl Iterator<Item = &'a str>,
) -> Result<()> {
    let mut x = 20;
    for (i, name) in names.enumerate() {
        let color = COLORS[i % COLORS.len()];
        area.draw(&Rectangle::new([(x, 6), (x + 12, 18)], color.filled()))
            .map_err(perr)?;
        area.draw(&Text::new(
            name.to_string(),
            (x + 18, 6),
            ("sans-serif", 13).into_font().color(&BLACK),
        ))
        .map_err(perr)?;
        x += 40 + 7 * name.chars().count() as i32;
    }
    Ok(())
}

/// Every lap as a dot, one row per name, on an axis fitted to the laps (not
/// from zero, so that differences of 1 % show); the mean as a bar with
/// ± one standard deviation, and its value at the right.
pub fn laps_svg(title: &str, names: &[String], laps: &[Vec<f64>]) -> Result<String> {
    let mut svg = String::new();
    {
        let n = names.len().max(1);
        let root = SVGBackend::with_string(&mut svg, (WIDTH, rows_height(n))).into_drawing_area();
        root.fill(&WHITE).map_err(perr)?;
        let all = laps.iter().flatten().copied().filter(|x| x.is_finite());
        let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
        let pad = ((hi - lo) * 0.08).max(0.05 * hi.abs().max(1.0) * 0.02);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .margin_right(70)
            .x_label_area_size(36)
            .y_label_area_size(names_width(names))
            .build_cartesian_2d(lo - pad..hi + pad, row_axis(n))
            .map_err(perr)?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            .y_labels(0)
            .x_desc("lap time (s)")
            .draw()
            .map_err(perr)?;
        row_names(&root, &chart, lo - pad, names)?;
        for (i, l) in laps.iter().enumerate() {
            let y = (n - 1 - i) as f64;
            let color = COLORS[i % COLORS.len()];
            let l: Vec<f64> = l.iter().copied().filter(|x| x.is_finite()).collect();
            if l.is_empty() {
                chart
                    .draw_series(std::iter::once(Text::new(
                        "no lap",
                        (lo - pad * 0.8, y + 0.15),
                        ("sans-serif", 12).into_font().color(&RED),
                    )))
                    .map_err(perr)?;
                continue;
            }
            // Spread the dots a little across the row, so that equal laps show.
            chart
                .draw_series(l.iter().enumerate().map(|(k, &t)| {
                    let jitter = ((k % 5) as f64 - 2.0) * 0.06;
                    Circle::new((t, y + jitter), 3, color.mix(0.55).filled())
                }))
                .map_err(perr)?;
            let (m, sd) = (wire::stats::mean(&l), wire::stats::std_dev(&l));
            chart
                .draw_series([
                    PathElement::new(vec![(m - sd, y), (m + sd, y)], BLACK.stroke_width(2)),
                    PathElement::new(vec![(m, y - 0.3), (m, y + 0.3)], BLACK.stroke_width(3)),
                ])
                .map_err(perr)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("{m:.2}"),
                    (hi + pad, y + 0.15),
                    ("sans-serif", 12).into_font().color(&BLACK),
                )))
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
    // The legend in a column of its own right of the map: it never covers it.
    let legend_w = 40
        + 7 * lines
            .iter()
            .map(|(n, _, hits)| n.chars().count() + format!(" ({} collisions)", hits.len()).len())
            .max()
            .unwrap_or(10) as u32;
    let height = (py as u32 + 40).max(30 + 22 * lines.len() as u32);
    let mut svg = String::new();
    {
        let root =
            SVGBackend::with_string(&mut svg, (px as u32 + legend_w, height)).into_drawing_area();
        root.fill(&WHITE).map_err(perr)?;
        let (map_area, legend_area) = root.split_horizontally(px as u32);
        let mut chart = ChartBuilder::on(&map_area)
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
                .map_err(perr)?;
            chart
                .draw_series(hits.iter().map(|&p| Cross::new(p, 6, RED.stroke_width(2))))
                .map_err(perr)?;
            let y = 40 + 22 * i as i32;
            legend_area
                .draw(&PathElement::new(
                    vec![(8, y + 7), (26, y + 7)],
                    color.stroke_width(3),
                ))
                .map_err(perr)?;
            legend_area
                .draw(&Text::new(
                    format!("{name} ({} collisions)", hits.len()),
                    (32, y),
                    ("sans-serif", 13).into_font().color(&BLACK),
                ))
                .map_err(perr)?;
        }
        root.present().map_err(perr)?;
    }
    Ok(svg)
}
