//! Line plots to PNG with an embedded font (no system fonts): plotters draws into a
//! buffer and `image` writes it.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, register_font};

/// What went wrong drawing or saving a plot.
#[derive(Debug, thiserror::Error)]
#[error("cannot draw plot {}: {message}", path.display())]
pub struct PlotError {
    pub path: PathBuf,
    pub message: String,
}

/// One curve, with an optional band (x, low, high) drawn shaded behind it (or, for a
/// series of markers, drawn as error bars).
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub colour: RGBColor,
    pub dashed: bool,
    pub band: Vec<(f64, f64, f64)>,
    /// Thin, unlabelled (one of many individual traces).
    pub thin: bool,
    /// Points drawn as markers joined by a line, the band as error bars.
    pub markers: bool,
}

impl Series {
    pub fn line(label: impl Into<String>, points: Vec<(f64, f64)>, colour: RGBColor) -> Self {
        Series {
            label: label.into(),
            points,
            colour,
            dashed: false,
            band: Vec::new(),
            thin: false,
            markers: false,
        }
    }
}

/// How x values map onto the horizontal axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum XScale {
    Linear,
    /// Logarithmic, base 2, ticks at powers of two labelled with the value.
    Log2,
}

/// A panel of a figure.
pub struct Panel {
    pub title: String,
    pub series: Vec<Series>,
}

fn register_fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is compiled in; registration fails only on malformed data.
        let _ = register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
    });
}

/// Coverage (0 = none, 255 = full) of `lines` of text drawn centred in a `width` ×
/// `height` field at `size_px`, row-major: a mask for messages on the stimulus screen.
pub fn text_coverage(width: usize, height: usize, lines: &[&str], size_px: f64) -> Vec<u8> {
    register_fonts();
    let mut rgb = vec![0u8; width * height * 3];
    {
        let root =
            BitMapBackend::with_buffer(&mut rgb, (width as u32, height as u32)).into_drawing_area();
        let style = TextStyle::from(("sans-serif", size_px).into_font())
            .color(&WHITE)
            .pos(Pos::new(HPos::Center, VPos::Center));
        let line_px = size_px * 1.4;
        let top = height as f64 / 2.0 - line_px * (lines.len() as f64 - 1.0) / 2.0;
        for (i, line) in lines.iter().enumerate() {
            let y = (top + i as f64 * line_px).round() as i32;
            // Drawing into a buffer fails only for a text the font cannot shape; the
            // screen then shows no message, not a broken one.
            let _ = root.draw_text(line, &style, ((width / 2) as i32, y));
        }
        let _ = root.present();
    }
    rgb.chunks(3).map(|p| p[0]).collect()
}

/// Draws panels side by side with shared axis labels and writes a PNG.
pub fn line_panels(
    path: &Path,
    panels: &[Panel],
    x_label: &str,
    y_label: &str,
    y_max: f64,
) -> Result<(), PlotError> {
    grid_panels(
        path,
        panels,
        panels.len().max(1),
        x_label,
        y_label,
        (0.0, y_max),
        XScale::Linear,
    )
}

/// Draws panels in rows of `columns`, all on the same axes, and writes a PNG.
pub fn grid_panels(
    path: &Path,
    panels: &[Panel],
    columns: usize,
    x_label: &str,
    y_label: &str,
    y_range: (f64, f64),
    x_scale: XScale,
) -> Result<(), PlotError> {
    register_fonts();
    let to_x = |x: f64| match x_scale {
        XScale::Linear => x,
        XScale::Log2 => x.log2(),
    };
    let columns = columns.max(1);
    let rows = panels.len().div_ceil(columns).max(1);
    let (panel_w, panel_h) = (520u32, 440u32);
    let (width, height) = (panel_w * columns as u32, panel_h * rows as u32);
    let mut buffer = vec![255u8; (width * height * 3) as usize];
    let error = |e: String| PlotError {
        path: path.to_path_buf(),
        message: e,
    };
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| error(e.to_string()))?;
        let areas = root.split_evenly((rows, columns));
        let x_range = panels
            .iter()
            .flat_map(|p| {
                p.series
                    .iter()
                    .flat_map(|s| s.points.iter().map(|q| to_x(q.0)))
            })
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(x), b.max(x))
            });
        let x_range = match (x_range.0 < x_range.1, x_scale) {
            (false, _) => (x_range.0 - 0.5, x_range.0 + 0.5),
            // Room for the end markers.
            (true, XScale::Log2) => (x_range.0 - 0.3, x_range.1 + 0.3),
            (true, XScale::Linear) => x_range,
        };
        let x_range = if x_range.0.is_finite() {
            x_range
        } else {
            (0.0, 1.0)
        };
        // On a log axis, one tick per power of two.
        let x_ticks = match x_scale {
            XScale::Linear => 10,
            XScale::Log2 => (x_range.1.floor() - x_range.0.ceil()) as usize + 1,
        };
        let format_x = |v: &f64| match x_scale {
            XScale::Linear => format!("{v}"),
            XScale::Log2 => format!("{}", (2f64.powf(*v) * 10.0).round() / 10.0),
        };
        for (area, panel) in areas.iter().zip(panels) {
            let mut chart = ChartBuilder::on(area)
                .caption(&panel.title, ("sans-serif", 22))
                .margin(12)
                .x_label_area_size(44)
                .y_label_area_size(60)
                .build_cartesian_2d(x_range.0..x_range.1, y_range.0..y_range.1)
                .map_err(|e| error(e.to_string()))?;
            chart
                .configure_mesh()
                .x_desc(x_label)
                .x_labels(x_ticks)
                .x_label_formatter(&format_x)
                .y_desc(y_label)
                .label_style(("sans-serif", 15))
                .draw()
                .map_err(|e| error(e.to_string()))?;
            let mut labelled = false;
            for s in &panel.series {
                let points: Vec<(f64, f64)> = s.points.iter().map(|&(x, y)| (to_x(x), y)).collect();
                if s.markers {
                    for &(x, lo, hi) in &s.band {
                        let x = to_x(x);
                        chart
                            .draw_series(std::iter::once(PathElement::new(
                                vec![(x, lo), (x, hi)],
                                ShapeStyle::from(&s.colour).stroke_width(2),
                            )))
                            .map_err(|e| error(e.to_string()))?;
                    }
                    chart
                        .draw_series(points.iter().map(|&p| Circle::new(p, 5, s.colour.filled())))
                        .map_err(|e| error(e.to_string()))?;
                } else if !s.band.is_empty() {
                    let outline: Vec<(f64, f64)> = s
                        .band
                        .iter()
                        .map(|b| (to_x(b.0), b.2))
                        .chain(s.band.iter().rev().map(|b| (to_x(b.0), b.1)))
                        .collect();
                    chart
                        .draw_series(std::iter::once(Polygon::new(
                            outline,
                            s.colour.mix(0.2).filled(),
                        )))
                        .map_err(|e| error(e.to_string()))?;
                }
                let style = ShapeStyle::from(&s.colour).stroke_width(if s.thin { 1 } else { 2 });
                let drawn = if s.dashed {
                    chart
                        .draw_series(DashedLineSeries::new(points.iter().cloned(), 8, 5, style))
                        .map_err(|e| error(e.to_string()))?
                } else {
                    chart
                        .draw_series(LineSeries::new(points.iter().cloned(), style))
                        .map_err(|e| error(e.to_string()))?
                };
                if !s.thin && !s.label.is_empty() {
                    labelled = true;
                    drawn
                        .label(&s.label)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
                }
            }
            if labelled {
                // The legend goes in the corner with the fewest data points under it.
                let in_corner = |right: bool, top: bool| {
                    let (xw, yw) = (x_range.1 - x_range.0, y_range.1 - y_range.0);
                    panel
                        .series
                        .iter()
                        .flat_map(|s| s.points.iter())
                        .filter(|&&(x, y)| {
                            let fx = (to_x(x) - x_range.0) / xw;
                            let fy = (y - y_range.0) / yw;
                            (if right { fx > 0.55 } else { fx < 0.45 })
                                && (if top { fy > 0.6 } else { fy < 0.4 })
                        })
                        .count()
                };
                let corner = [
                    (SeriesLabelPosition::UpperRight, in_corner(true, true)),
                    (SeriesLabelPosition::LowerRight, in_corner(true, false)),
                    (SeriesLabelPosition::UpperLeft, in_corner(false, true)),
                    (SeriesLabelPosition::LowerLeft, in_corner(false, false)),
                ]
                .into_iter()
                .min_by_key(|c| c.1)
                .map_or(SeriesLabelPosition::UpperRight, |c| c.0);
                chart
                    .configure_series_labels()
                    .position(corner)
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .label_font(("sans-serif", 15))
                    .draw()
                    .map_err(|e| error(e.to_string()))?;
            }
        }
        root.present().map_err(|e| error(e.to_string()))?;
    }
    image::RgbImage::from_raw(width, height, buffer)
        .ok_or_else(|| error("buffer size mismatch".into()))?
        .save(path)
        .map_err(|e| error(e.to_string()))
}

/// One bar: its label under the axis, its value, an error bar (low, high), and whether it
/// is marked (an asterisk above it, e.g. a significant test).
pub struct Bar {
    pub label: String,
    pub value: f64,
    pub low: f64,
    pub high: f64,
    pub marked: bool,
}

/// A bar chart with error bars and an optional dashed reference level, written as a PNG.
pub fn bar_chart(
    path: &Path,
    title: &str,
    bars: &[Bar],
    y_label: &str,
    y_range: (f64, f64),
    reference: Option<f64>,
) -> Result<(), PlotError> {
    register_fonts();
    let (width, height) = ((200 * bars.len().max(2)) as u32 + 120, 480u32);
    let mut buffer = vec![255u8; (width * height * 3) as usize];
    let error = |e: String| PlotError {
        path: path.to_path_buf(),
        message: e,
    };
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| error(e.to_string()))?;
        let n = bars.len().max(1) as f64;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(14)
            .x_label_area_size(50)
            .y_label_area_size(64)
            .build_cartesian_2d(-0.5..n - 0.5, y_range.0..y_range.1)
            .map_err(|e| error(e.to_string()))?;
        let label_of = |v: &f64| {
            let i = v.round();
            if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < bars.len() {
                bars[i as usize].label.clone()
            } else {
                String::new()
            }
        };
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(bars.len().max(1))
            .x_label_formatter(&label_of)
            .y_desc(y_label)
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|e| error(e.to_string()))?;
        let colour = RGBColor(70, 110, 170);
        for (i, bar) in bars.iter().enumerate() {
            let x = i as f64;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.3, y_range.0), (x + 0.3, bar.value)],
                    colour.mix(0.8).filled(),
                )))
                .map_err(|e| error(e.to_string()))?;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x, bar.low), (x, bar.high)],
                    ShapeStyle::from(&BLACK).stroke_width(2),
                )))
                .map_err(|e| error(e.to_string()))?;
            if bar.marked {
                let y = bar.high + (y_range.1 - y_range.0) * 0.04;
                chart
                    .draw_series(std::iter::once(Text::new(
                        "*",
                        (x - 0.03, y),
                        ("sans-serif", 28).into_font(),
                    )))
                    .map_err(|e| error(e.to_string()))?;
            }
        }
        if let Some(level) = reference {
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(-0.5, level), (n - 0.5, level)],
                    8,
                    5,
                    ShapeStyle::from(&BLACK).stroke_width(1),
                ))
                .map_err(|e| error(e.to_string()))?;
        }
        root.present().map_err(|e| error(e.to_string()))?;
    }
    image::RgbImage::from_raw(width, height, buffer)
        .ok_or_else(|| error("buffer size mismatch".into()))?
        .save(path)
        .map_err(|e| error(e.to_string()))
}
