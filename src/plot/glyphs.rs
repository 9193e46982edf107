//! Text for the raster figures, laid out glyph by glyph with each glyph's own bounds.
//!
//! plotters' ab_glyph text drops every glyph's left side bearing when it rasterises
//! ("n earer", "1 .0"); [`Glyphs`] wraps a backend, passes every shape through, and draws
//! text itself from the same font with bearings and kerning kept.

use std::sync::OnceLock;

use ab_glyph::{Font, FontRef, ScaleFont, point};
use plotters::prelude::DrawingBackend;
use plotters_backend::text_anchor::{HPos, VPos};
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingErrorKind,
};

/// The embedded DejaVu Sans (the font the figures register with plotters too).
fn font() -> &'static FontRef<'static> {
    static FONT: OnceLock<FontRef<'static>> = OnceLock::new();
    FONT.get_or_init(|| {
        // The font is compiled in and well formed.
        FontRef::try_from_slice(dejavu::sans::regular()).expect("the embedded DejaVu Sans parses")
    })
}

/// A line of text placed at the origin: each glyph's outline, and the line's advance
/// width and height (ascent − descent) in pixels.
struct Line {
    glyphs: Vec<ab_glyph::OutlinedGlyph>,
    width_px: f32,
    height_px: f32,
}

/// Lays `text` out at `size_px` (plotters' size: the line height), baseline at the ascent.
fn lay_out(text: &str, size_px: f64) -> Line {
    let font = font().as_scaled(size_px as f32);
    let mut caret = 0.0f32;
    let mut previous = None;
    let mut glyphs = Vec::new();
    for c in text.chars() {
        let id = font.glyph_id(c);
        if let Some(p) = previous {
            caret += font.kern(p, id);
        }
        let glyph = id.with_scale_and_position(font.scale(), point(caret, font.ascent()));
        glyphs.extend(font.outline_glyph(glyph));
        caret += font.h_advance(id);
        previous = Some(id);
    }
    Line {
        glyphs,
        width_px: caret,
        height_px: font.ascent() - font.descent(),
    }
}

/// The advance width and height in pixels of `text` at `size_px`, as [`Glyphs`] draws it.
pub(crate) fn text_size_px(text: &str, size_px: f64) -> (f32, f32) {
    let line = lay_out(text, size_px);
    (line.width_px, line.height_px)
}

/// A drawing backend whose text is laid out from glyph bounds; everything else goes to
/// the wrapped backend unchanged.
pub(super) struct Glyphs<B>(pub B);

impl<B: DrawingBackend> DrawingBackend for Glyphs<B> {
    type ErrorType = B::ErrorType;

    fn get_size(&self) -> (u32, u32) {
        self.0.get_size()
    }

    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.ensure_prepared()
    }

    fn present(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.present()
    }

    fn draw_pixel(
        &mut self,
        point: BackendCoord,
        color: BackendColor,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_pixel(point, color)
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_line(from, to, style)
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_rect(upper_left, bottom_right, style, fill)
    }

    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_path(path, style)
    }

    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_circle(center, radius, style, fill)
    }

    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.fill_polygon(vert, style)
    }

    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.blit_bitmap(pos, size, src)
    }

    fn estimate_text_size<S: BackendTextStyle>(
        &self,
        text: &str,
        style: &S,
    ) -> Result<(u32, u32), DrawingErrorKind<Self::ErrorType>> {
        let (w, h) = text_size_px(text, style.size());
        Ok((w.ceil() as u32, h.ceil() as u32))
    }

    fn draw_text<S: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &S,
        pos: BackendCoord,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        let color = style.color();
        if color.alpha == 0.0 {
            return Ok(());
        }
        let line = lay_out(text, style.size());
        // Whole-pixel shifts: the glyphs' sub-pixel positions are in their rasters
        // already, and rounding each pixel instead would skip a row where the shifted
        // coordinate crosses zero.
        let dx = match style.anchor().h_pos {
            HPos::Left => 0.0,
            HPos::Center => -line.width_px / 2.0,
            HPos::Right => -line.width_px,
        }
        .round() as i32;
        let dy = match style.anchor().v_pos {
            VPos::Top => 0.0,
            VPos::Center => -line.height_px / 2.0,
            VPos::Bottom => -line.height_px,
        }
        .round() as i32;
        let transform = style.transform();
        let mut result = Ok(());
        for glyph in &line.glyphs {
            let bounds = glyph.px_bounds();
            glyph.draw(|x, y, coverage| {
                if result.is_err() || coverage <= 0.0 {
                    return;
                }
                // px_bounds are whole pixels.
                let local_x = bounds.min.x as i32 + x as i32 + dx;
                let local_y = bounds.min.y as i32 + y as i32 + dy;
                let (tx, ty) = transform.transform(local_x, local_y);
                result = self.0.draw_pixel(
                    (pos.0 + tx, pos.1 + ty),
                    BackendColor {
                        alpha: color.alpha * f64::from(coverage.min(1.0)),
                        rgb: color.rgb,
                    },
                );
            });
        }
        result
    }
}
