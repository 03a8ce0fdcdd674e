//! SVG plots of experiment results (plotters, SVG backend: no fonts or system libraries).

use std::path::Path;

use anyhow::{anyhow, Result};
use plotters::prelude::*;

/// One line series.
#[derive(Debug)]
pub struct Series<'a> {
    /// Legend text.
    pub label: &'a str,
    /// X values, in the panel's x unit (paired with `y`; the shorter sets the length).
    pub x: &'a [f64],
    /// Y values, in the panel's y unit.
    pub y: &'a [f64],
    /// Line or point colour (one of the palette constants).
    pub color: RGBColor,
    /// Draw as points instead of a line.
    pub points: bool,
}

/// One panel of a figure.
#[derive(Debug)]
pub struct Panel<'a> {
    /// Caption above the panel.
    pub title: &'a str,
    /// X axis label, with its unit.
    pub x_label: &'a str,
    /// Y axis label, with its unit.
    pub y_label: &'a str,
    /// The series drawn, in legend order; the axes span all of them.
    pub series: Vec<Series<'a>>,
}

// Palette used by the experiments: matplotlib's tab10 colours, so figures look familiar.
/// tab10 blue.
pub const BLUE: RGBColor = RGBColor(31, 119, 180);
/// tab10 orange.
pub const ORANGE: RGBColor = RGBColor(255, 127, 14);
/// tab10 green.
pub const GREEN: RGBColor = RGBColor(44, 160, 44);
/// tab10 red.
pub const RED: RGBColor = RGBColor(214, 39, 40);
/// tab10 purple.
pub const PURPLE: RGBColor = RGBColor(148, 103, 189);
/// A dark grey (darker than tab10's), for the sensor and reference lines.
pub const GREY: RGBColor = RGBColor(90, 90, 90);
/// Black (the standstill estimate).
pub const BLACK: RGBColor = RGBColor(0, 0, 0);

fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        return (lo - 1.0, hi + 1.0);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// At most `max` points of a series, evenly decimated (keeps SVGs small).
fn decimate<'a>(x: &'a [f64], y: &'a [f64], max: usize) -> impl Iterator<Item = (f64, f64)> + 'a {
    let n = x.len().min(y.len());
    let step = n.div_ceil(max.max(1)).max(1);
    (0..n).step_by(step).map(move |i| (x[i], y[i]))
}

/// Draws panels stacked vertically into an SVG file.
pub fn figure(path: &Path, width: u32, panel_height: u32, panels: &[Panel<'_>]) -> Result<()> {
    figure_with_legend(
        path,
        width,
        panel_height,
        panels,
        SeriesLabelPosition::UpperLeft,
    )
}

/// [`figure`] with the legend at `legend`.
pub fn figure_with_legend(
    path: &Path,
    width: u32,
    panel_height: u32,
    panels: &[Panel<'_>],
    legend: SeriesLabelPosition,
) -> Result<()> {
    let height = panel_height * panels.len().max(1) as u32;
    let root = SVGBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("plot: {e}"))?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    for (area, p) in areas.iter().zip(panels) {
        let (x0, x1) = range(p.series.iter().flat_map(|s| s.x.iter().copied()));
        let (y0, y1) = range(p.series.iter().flat_map(|s| s.y.iter().copied()));
        let mut chart = ChartBuilder::on(area)
            .caption(p.title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| anyhow!("plot: {e}"))?;
        chart
            .configure_mesh()
            .x_desc(p.x_label)
            .y_desc(p.y_label)
            .draw()
            .map_err(|e| anyhow!("plot: {e}"))?;
        for s in &p.series {
            let color = s.color;
            if s.points {
                chart
                    .draw_series(
                        decimate(s.x, s.y, 4000)
                            .map(|(x, y)| Circle::new((x, y), 3, color.filled())),
                    )
                    .map_err(|e| anyhow!("plot: {e}"))?
                    .label(s.label)
                    .legend(move |(x, y)| Circle::new((x + 10, y), 3, color.filled()));
            } else {
                chart
                    .draw_series(LineSeries::new(
                        decimate(s.x, s.y, 4000),
                        color.stroke_width(1),
                    ))
                    .map_err(|e| anyhow!("plot: {e}"))?
                    .label(s.label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(legend.clone())
            .draw()
            .map_err(|e| anyhow!("plot: {e}"))?;
    }
    root.present().map_err(|e| anyhow!("plot: {e}"))?;
    Ok(())
}
