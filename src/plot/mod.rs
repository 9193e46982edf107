//! Figures with an embedded font (no system fonts), each written twice: a PNG for a quick
//! look and an SVG for a paper (vector lines, real text a journal's tools can restyle).
//!
//! plotters draws both from one description; the PNG's text goes through `glyphs`.

mod glyphs;

use std::path::{Path, PathBuf};

use plotters::chart::MeshStyle;
use plotters::coord::Shift;
use plotters::coord::ranged1d::Ranged;
use plotters::data::float::pretty_print_float;
use plotters::element::{Drawable, PointCollection};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, register_font};
use plotters_backend::{BackendCoord, DrawingErrorKind};

use crate::base::atomic_file;
use glyphs::Glyphs;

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
    /// The legend's entry; empty for none.
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub colour: RGBColor,
    pub dashed: bool,
    pub band: Vec<(f64, f64, f64)>,
    /// Thin (one of many individual traces; only one of them carries a label).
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

/// `text` with a minus sign (U+2212) for each hyphen that stands before a digit at the
/// start of a number ("-0.6 D", "(-1.4)"), the hyphen in words left alone.
pub fn with_minus_signs(text: &str) -> String {
    let chars: Vec<char> = text.chars().collect();
    chars
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            let before_digit = chars
                .get(i + 1)
                .is_some_and(|n| n.is_ascii_digit() || *n == '.');
            let starts_number = i == 0 || !chars[i - 1].is_alphanumeric();
            if c == '-' && before_digit && starts_number {
                '\u{2212}'
            } else {
                c
            }
        })
        .collect()
}

/// A tick label: plotters' shortest form, with a minus sign.
fn tick_label(value: f64) -> String {
    with_minus_signs(&pretty_print_float(value, false))
}

/// Coverage (0 = none, 255 = full) of `lines` of text drawn centred in a `width` ×
/// `height` field at `size_px`, row-major: a mask for messages on the stimulus screen.
pub fn text_coverage(width: usize, height: usize, lines: &[&str], size_px: f64) -> Vec<u8> {
    register_fonts();
    let mut rgb = vec![0u8; width * height * 3];
    {
        let root = Glyphs(BitMapBackend::with_buffer(
            &mut rgb,
            (width as u32, height as u32),
        ))
        .into_drawing_area();
        let style = TextStyle::from(("sans-serif", size_px).into_font())
            .color(&WHITE)
            .pos(Pos::new(HPos::Center, VPos::Center));
        let line_px = size_px * 1.4;
        let top = height as f64 / 2.0 - line_px * (lines.len() as f64 - 1.0) / 2.0;
        for (i, line) in lines.iter().enumerate() {
            let y = (top + i as f64 * line_px).round() as i32;
            // Drawing into a buffer cannot fail; the screen would then show no message
            // rather than a broken one.
            let _ = root.draw_text(line, &style, ((width / 2) as i32, y));
        }
        let _ = root.present();
    }
    rgb.chunks(3).map(|p| p[0]).collect()
}

/// A figure plotters can draw on any backend.
trait Figure {
    /// Width and height in pixels (the SVG's user units).
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>;
}

fn message(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// Writes `figure` to `path` (a `.png`) and beside it as `.svg`, each atomically; returns
/// both paths.
fn save(path: &Path, figure: &impl Figure) -> Result<Vec<PathBuf>, PlotError> {
    register_fonts();
    let error = |message: String| PlotError {
        path: path.to_path_buf(),
        message,
    };
    let (width, height) = figure.size();
    let mut rgb = vec![255u8; (width * height * 3) as usize];
    {
        let root =
            Glyphs(BitMapBackend::with_buffer(&mut rgb, (width, height))).into_drawing_area();
        figure.draw(&root).map_err(error)?;
        root.present().map_err(|e| error(message(e)))?;
    }
    let mut png = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut png),
        &rgb,
        width,
        height,
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|e| error(message(e)))?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (width, height)).into_drawing_area();
        figure.draw(&root).map_err(error)?;
        root.present().map_err(|e| error(message(e)))?;
    }
    let svg_path = path.with_extension("svg");
    atomic_file::write(path, &png).map_err(|e| error(message(e)))?;
    atomic_file::write(&svg_path, svg.as_bytes()).map_err(|e| error(message(e)))?;
    Ok(vec![path.to_path_buf(), svg_path])
}

/// Draws panels side by side with shared axis labels; writes a PNG and an SVG.
pub fn line_panels(
    path: &Path,
    panels: &[Panel],
    x_label: &str,
    y_label: &str,
    y_max: f64,
) -> Result<Vec<PathBuf>, PlotError> {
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

/// Draws panels in rows of `columns`, all on the same axes; writes a PNG and an SVG.
pub fn grid_panels(
    path: &Path,
    panels: &[Panel],
    columns: usize,
    x_label: &str,
    y_label: &str,
    y_range: (f64, f64),
    x_scale: XScale,
) -> Result<Vec<PathBuf>, PlotError> {
    save(
        path,
        &Grid {
            panels,
            columns: columns.max(1),
            x_label,
            y_label,
            y_range,
            x_scale,
        },
    )
}

struct Grid<'a> {
    panels: &'a [Panel],
    columns: usize,
    x_label: &'a str,
    y_label: &'a str,
    y_range: (f64, f64),
    x_scale: XScale,
}

/// The axes' grid: major lines light grey, minor ones barely there.
const MAJOR_GRID: RGBColor = RGBColor(215, 215, 215);
const MINOR_GRID: RGBColor = RGBColor(242, 242, 242);

/// What every figure's axes share: the y label and its ticks with minus signs, the grid,
/// the tick font.
fn house_mesh<'m, 'a, 'b, X, Y, DB>(
    mesh: &'m mut MeshStyle<'a, 'b, X, Y, DB>,
    y_label: &str,
    format_y: &'b dyn Fn(&f64) -> String,
) -> &'m mut MeshStyle<'a, 'b, X, Y, DB>
where
    X: Ranged,
    Y: Ranged<ValueType = f64>,
    DB: DrawingBackend,
{
    mesh.y_desc(with_minus_signs(y_label))
        .y_label_formatter(format_y)
        .bold_line_style(MAJOR_GRID)
        .light_line_style(MINOR_GRID)
        .label_style(("sans-serif", 15))
}

impl Grid<'_> {
    fn to_x(&self, x: f64) -> f64 {
        match self.x_scale {
            XScale::Linear => x,
            XScale::Log2 => x.log2(),
        }
    }

    fn rows(&self) -> usize {
        self.panels.len().div_ceil(self.columns).max(1)
    }

    /// The x range over every panel's points, with room for markers on a log axis.
    fn x_range(&self) -> (f64, f64) {
        let (lo, hi) = self
            .panels
            .iter()
            .flat_map(|p| {
                p.series
                    .iter()
                    .flat_map(|s| s.points.iter().map(|q| self.to_x(q.0)))
            })
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(x), b.max(x))
            });
        match (lo < hi, self.x_scale) {
            (false, _) if lo.is_finite() => (lo - 0.5, lo + 0.5),
            (false, _) => (0.0, 1.0),
            (true, XScale::Log2) => (lo - 0.3, hi + 0.3),
            (true, XScale::Linear) => (lo, hi),
        }
    }

    /// The legend's corner: the one with the fewest data points under it.
    fn legend_corner(&self, panel: &Panel, x_range: (f64, f64)) -> SeriesLabelPosition {
        let (xw, yw) = (x_range.1 - x_range.0, self.y_range.1 - self.y_range.0);
        let in_corner = |right: bool, top: bool| {
            panel
                .series
                .iter()
                .flat_map(|s| s.points.iter())
                .filter(|&&(x, y)| {
                    let fx = (self.to_x(x) - x_range.0) / xw;
                    let fy = (y - self.y_range.0) / yw;
                    (if right { fx > 0.55 } else { fx < 0.45 })
                        && (if top { fy > 0.6 } else { fy < 0.4 })
                })
                .count()
        };
        [
            (SeriesLabelPosition::UpperRight, in_corner(true, true)),
            (SeriesLabelPosition::LowerRight, in_corner(true, false)),
            (SeriesLabelPosition::UpperLeft, in_corner(false, true)),
            (SeriesLabelPosition::LowerLeft, in_corner(false, false)),
        ]
        .into_iter()
        .min_by_key(|c| c.1)
        .map_or(SeriesLabelPosition::UpperRight, |c| c.0)
    }
}

/// What a legend entry's sample shows of its series.
#[derive(Clone, Copy)]
struct Sample {
    style: ShapeStyle,
    colour: RGBColor,
    dashed: bool,
    band: bool,
    markers: bool,
}

impl Sample {
    fn of(s: &Series, style: ShapeStyle) -> Self {
        Sample {
            style,
            colour: s.colour,
            dashed: s.dashed,
            band: !s.band.is_empty(),
            markers: s.markers,
        }
    }
}

/// A legend entry's sample, drawn at one point: the line as drawn (dashed if dashed), on
/// a shaded patch when the series has a band, with a marker and error bar when it has
/// markers.
struct LegendSample {
    at: BackendCoord,
    sample: Sample,
}

impl<'b> PointCollection<'b, BackendCoord> for &'b LegendSample {
    type Point = &'b BackendCoord;
    type IntoIter = std::iter::Once<&'b BackendCoord>;
    fn point_iter(self) -> Self::IntoIter {
        std::iter::once(&self.at)
    }
}

impl<DB: DrawingBackend> Drawable<DB> for LegendSample {
    fn draw<I: Iterator<Item = BackendCoord>>(
        &self,
        mut points: I,
        backend: &mut DB,
        _: (u32, u32),
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        let Some((x, y)) = points.next() else {
            return Ok(());
        };
        let Sample { style, colour, .. } = self.sample;
        if self.sample.band && !self.sample.markers {
            backend.draw_rect((x, y - 6), (x + 20, y + 6), &colour.mix(0.2).filled(), true)?;
        }
        if self.sample.dashed {
            backend.draw_path([(x, y), (x + 8, y)], &style)?;
            backend.draw_path([(x + 13, y), (x + 20, y)], &style)?;
        } else {
            backend.draw_path([(x, y), (x + 20, y)], &style)?;
        }
        if self.sample.markers {
            backend.draw_path([(x + 10, y - 7), (x + 10, y + 7)], &style)?;
            backend.draw_circle((x + 10, y), 4, &colour.filled(), true)?;
        }
        Ok(())
    }
}

impl Figure for Grid<'_> {
    fn size(&self) -> (u32, u32) {
        (520 * self.columns as u32, 440 * self.rows() as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(message)?;
        let areas = root.split_evenly((self.rows(), self.columns));
        let x_range = self.x_range();
        let y_range = self.y_range;
        // On a log axis, one tick per power of two.
        let x_ticks = match self.x_scale {
            XScale::Linear => 10,
            XScale::Log2 => (x_range.1.floor() - x_range.0.ceil()) as usize + 1,
        };
        let format_x = |v: &f64| match self.x_scale {
            XScale::Linear => tick_label(*v),
            XScale::Log2 => tick_label((2f64.powf(*v) * 10.0).round() / 10.0),
        };
        let format_y = |v: &f64| tick_label(*v);
        for (area, panel) in areas.iter().zip(self.panels) {
            let mut chart = ChartBuilder::on(area)
                .caption(with_minus_signs(&panel.title), ("sans-serif", 22))
                .margin(12)
                .x_label_area_size(44)
                .y_label_area_size(60)
                .build_cartesian_2d(x_range.0..x_range.1, y_range.0..y_range.1)
                .map_err(message)?;
            house_mesh(&mut chart.configure_mesh(), self.y_label, &format_y)
                .x_desc(with_minus_signs(self.x_label))
                .x_labels(x_ticks)
                .x_label_formatter(&format_x)
                .draw()
                .map_err(message)?;
            let mut labelled = false;
            for s in &panel.series {
                let points: Vec<(f64, f64)> =
                    s.points.iter().map(|&(x, y)| (self.to_x(x), y)).collect();
                if s.markers {
                    for &(x, lo, hi) in &s.band {
                        let x = self.to_x(x);
                        chart
                            .draw_series(std::iter::once(PathElement::new(
                                vec![(x, lo), (x, hi)],
                                ShapeStyle::from(&s.colour).stroke_width(2),
                            )))
                            .map_err(message)?;
                    }
                    chart
                        .draw_series(points.iter().map(|&p| Circle::new(p, 5, s.colour.filled())))
                        .map_err(message)?;
                } else if !s.band.is_empty() {
                    let outline: Vec<(f64, f64)> = s
                        .band
                        .iter()
                        .map(|b| (self.to_x(b.0), b.2))
                        .chain(s.band.iter().rev().map(|b| (self.to_x(b.0), b.1)))
                        .collect();
                    chart
                        .draw_series(std::iter::once(Polygon::new(
                            outline,
                            s.colour.mix(0.2).filled(),
                        )))
                        .map_err(message)?;
                }
                let style = ShapeStyle::from(&s.colour).stroke_width(if s.thin { 1 } else { 2 });
                let drawn = if s.dashed {
                    chart
                        .draw_series(DashedLineSeries::new(points.iter().cloned(), 8, 5, style))
                        .map_err(message)?
                } else {
                    chart
                        .draw_series(LineSeries::new(points.iter().cloned(), style))
                        .map_err(message)?
                };
                if !s.label.is_empty() {
                    labelled = true;
                    drawn.label(with_minus_signs(&s.label)).legend({
                        let sample = Sample::of(s, style);
                        move |at| LegendSample { at, sample }
                    });
                }
            }
            if labelled {
                chart
                    .configure_series_labels()
                    .position(self.legend_corner(panel, x_range))
                    .background_style(WHITE.mix(0.85))
                    .border_style(RGBColor(160, 160, 160))
                    .label_font(("sans-serif", 15))
                    .draw()
                    .map_err(message)?;
            }
        }
        Ok(())
    }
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

/// A bar chart with error bars and an optional dashed reference level; writes a PNG and
/// an SVG.
pub fn bar_chart(
    path: &Path,
    title: &str,
    bars: &[Bar],
    y_label: &str,
    y_range: (f64, f64),
    reference: Option<f64>,
) -> Result<Vec<PathBuf>, PlotError> {
    save(
        path,
        &BarChart {
            title,
            bars,
            y_label,
            y_range,
            reference,
        },
    )
}

struct BarChart<'a> {
    title: &'a str,
    bars: &'a [Bar],
    y_label: &'a str,
    y_range: (f64, f64),
    reference: Option<f64>,
}

impl Figure for BarChart<'_> {
    fn size(&self) -> (u32, u32) {
        ((200 * self.bars.len().max(2)) as u32 + 120, 480)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let (bars, y_range) = (self.bars, self.y_range);
        root.fill(&WHITE).map_err(message)?;
        let n = bars.len().max(1) as f64;
        let mut chart = ChartBuilder::on(root)
            .caption(with_minus_signs(self.title), ("sans-serif", 22))
            .margin(14)
            .x_label_area_size(50)
            .y_label_area_size(64)
            .build_cartesian_2d(-0.5..n - 0.5, y_range.0..y_range.1)
            .map_err(message)?;
        let label_of = |v: &f64| {
            let i = v.round();
            if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < bars.len() {
                with_minus_signs(&bars[i as usize].label)
            } else {
                String::new()
            }
        };
        let format_y = |v: &f64| tick_label(*v);
        house_mesh(&mut chart.configure_mesh(), self.y_label, &format_y)
            .disable_x_mesh()
            .x_labels(bars.len().max(1))
            .x_label_formatter(&label_of)
            .draw()
            .map_err(message)?;
        let colour = RGBColor(70, 110, 170);
        for (i, bar) in bars.iter().enumerate() {
            let x = i as f64;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.3, y_range.0), (x + 0.3, bar.value)],
                    colour.mix(0.8).filled(),
                )))
                .map_err(message)?;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x, bar.low), (x, bar.high)],
                    ShapeStyle::from(&BLACK).stroke_width(2),
                )))
                .map_err(message)?;
            if bar.marked {
                let y = bar.high + (y_range.1 - y_range.0) * 0.04;
                chart
                    .draw_series(std::iter::once(Text::new(
                        "*",
                        (x - 0.03, y),
                        ("sans-serif", 28).into_font(),
                    )))
                    .map_err(message)?;
            }
        }
        if let Some(level) = self.reference {
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(-0.5, level), (n - 0.5, level)],
                    8,
                    5,
                    ShapeStyle::from(&BLACK).stroke_width(1),
                ))
                .map_err(message)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
