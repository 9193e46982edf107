//! Line plots to PNG with an embedded font (no system fonts): plotters draws into a
//! buffer and `image` writes it.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

/// What went wrong drawing or saving a plot.
#[derive(Debug, thiserror::Error)]
#[error("cannot draw plot {}: {message}", path.display())]
pub struct PlotError {
    pub path: PathBuf,
    pub message: String,
}

/// One curve.
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub colour: RGBColor,
    pub dashed: bool,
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

/// Draws panels side by side with shared axis labels and writes a PNG.
pub fn line_panels(
    path: &Path,
    panels: &[Panel],
    x_label: &str,
    y_label: &str,
    y_max: f64,
) -> Result<(), PlotError> {
    register_fonts();
    let (panel_w, height) = (520u32, 440u32);
    let width = panel_w * panels.len().max(1) as u32;
    let mut buffer = vec![255u8; (width * height * 3) as usize];
    let error = |e: String| PlotError {
        path: path.to_path_buf(),
        message: e,
    };
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| error(e.to_string()))?;
        let areas = root.split_evenly((1, panels.len().max(1)));
        let x_range = panels
            .iter()
            .flat_map(|p| p.series.iter().flat_map(|s| s.points.iter().map(|q| q.0)))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(x), b.max(x))
            });
        for (area, panel) in areas.iter().zip(panels) {
            let mut chart = ChartBuilder::on(area)
                .caption(&panel.title, ("sans-serif", 22))
                .margin(12)
                .x_label_area_size(44)
                .y_label_area_size(60)
                .build_cartesian_2d(x_range.0..x_range.1, 0.0..y_max)
                .map_err(|e| error(e.to_string()))?;
            chart
                .configure_mesh()
                .x_desc(x_label)
                .y_desc(y_label)
                .label_style(("sans-serif", 15))
                .draw()
                .map_err(|e| error(e.to_string()))?;
            for s in &panel.series {
                let style = ShapeStyle::from(&s.colour).stroke_width(2);
                if s.dashed {
                    chart
                        .draw_series(DashedLineSeries::new(s.points.iter().cloned(), 8, 5, style))
                        .map_err(|e| error(e.to_string()))?
                        .label(&s.label)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
                } else {
                    chart
                        .draw_series(LineSeries::new(s.points.iter().cloned(), style))
                        .map_err(|e| error(e.to_string()))?
                        .label(&s.label)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
                }
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 15))
                .draw()
                .map_err(|e| error(e.to_string()))?;
        }
        root.present().map_err(|e| error(e.to_string()))?;
    }
    image::RgbImage::from_raw(width, height, buffer)
        .ok_or_else(|| error("buffer size mismatch".into()))?
        .save(path)
        .map_err(|e| error(e.to_string()))
}
