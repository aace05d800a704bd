//! PNGs fit to print: a figure drawn by the same code as its SVG, at [`SCALE`] × its size
//! in pixels (a backend that scales every coordinate, stroke width and font size), and
//! encoded with [`DPI`] in its `pHYs` chunk. A 1100 px wide figure becomes 2200 px: 7.3 in
//! (a page's width) at 300 dpi, its 14 px tick labels 6.7 pt.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{FontDesc, TextStyle};
use plotters_backend::{BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingErrorKind};

/// Pixels of the PNG per pixel of the figure's layout (and of its SVG).
pub const SCALE: u32 = 2;

/// The resolution a PNG states in its `pHYs` chunk, dots per inch.
pub const DPI: u32 = 300;

/// [`DPI`] in pixels per metre, as `pHYs` states it (300 dpi: 11811).
pub const PIXELS_PER_METRE: u32 = (DPI as f64 / 0.0254 + 0.5) as u32;

/// Draw a figure of `size` layout pixels with `draw` and write it to `path` as an RGB PNG of
/// [`SCALE`] × `size` pixels at [`DPI`]; `draw`'s result is returned.
pub fn write_png<T>(
    path: &Path,
    size: (u32, u32),
    draw: impl for<'b> FnOnce(DrawingArea<Scaled<BitMapBackend<'b>>, Shift>) -> Result<T, String>,
) -> Result<T, String> {
    let (w, h) = (size.0 * SCALE, size.1 * SCALE);
    let mut pixels = vec![0u8; 3 * w as usize * h as usize];
    let result = draw(Scaled(BitMapBackend::with_buffer(&mut pixels, (w, h))).into_drawing_area())?;
    let file = std::fs::File::create(path).map_err(|e| e.to_string())?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let ppm = PIXELS_PER_METRE;
    encoder.set_pixel_dims(Some(png::PixelDimensions { xppu: ppm, yppu: ppm, unit: png::Unit::Meter }));
    let mut writer = encoder.write_header().map_err(|e| e.to_string())?;
    writer.write_image_data(&pixels).map_err(|e| e.to_string())?;
    writer.finish().map_err(|e| e.to_string())?;
    Ok(result)
}

/// A backend of layout pixels over one of [`SCALE`] × as many.
pub struct Scaled<B>(B);

const K: i32 = SCALE as i32;

fn up((x, y): BackendCoord) -> BackendCoord {
    (x * K, y * K)
}

/// A line style [`SCALE`] × as wide.
struct Wide<'a, S>(&'a S);

impl<S: BackendStyle> BackendStyle for Wide<'_, S> {
    fn color(&self) -> BackendColor {
        self.0.color()
    }
    fn stroke_width(&self) -> u32 {
        self.0.stroke_width() * SCALE
    }
}

/// `style` with its font [`SCALE`] × as large, in `color`.
fn text_style<'a, S: BackendTextStyle>(style: &'a S, color: &'a RGBAColor) -> TextStyle<'a> {
    let font = FontDesc::new(style.family(), style.size() * SCALE as f64, style.style());
    TextStyle::from(font).transform(style.transform()).pos(style.anchor()).color(color)
}

fn rgba(c: BackendColor) -> RGBAColor {
    RGBAColor(c.rgb.0, c.rgb.1, c.rgb.2, c.alpha)
}

impl<B: DrawingBackend> DrawingBackend for Scaled<B> {
    type ErrorType = B::ErrorType;

    fn get_size(&self) -> (u32, u32) {
        let (w, h) = self.0.get_size();
        (w / SCALE, h / SCALE)
    }

    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<B::ErrorType>> {
        self.0.ensure_prepared()
    }

    fn present(&mut self) -> Result<(), DrawingErrorKind<B::ErrorType>> {
        self.0.present()
    }

    fn draw_pixel(&mut self, p: BackendCoord, color: BackendColor) -> Result<(), DrawingErrorKind<B::ErrorType>> {
        let (x, y) = up(p);
        self.0.draw_rect((x, y), (x + K - 1, y + K - 1), &color, true)
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<B::ErrorType>> {
        self.0.draw_line(up(from), up(to), &Wide(style))
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<B::ErrorType>> {
        let (x, y) = up(bottom_right);
        let bottom_right = if fill { (x + K - 1, y + K - 1) } else { (x, y) };
        self.0.draw_rect(up(upper_left), bottom_right, &Wide(style), fill)
    }

    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<B::ErrorType>> {
        self.0.draw_path(path.into_iter().map(up), &Wide(style))
    }

    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<B::ErrorType>> {
        self.0.draw_circle(up(center), radius * SCALE, &Wide(style), fill)
    }

    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<B::ErrorType>> {
        self.0.fill_polygon(vert.into_iter().map(up), &Wide(style))
    }

    fn draw_text<S: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &S,
        pos: BackendCoord,
    ) -> Result<(), DrawingErrorKind<B::ErrorType>> {
        let color = rgba(style.color());
        self.0.draw_text(text, &text_style(style, &color), up(pos))
    }

    fn estimate_text_size<S: BackendTextStyle>(
        &self,
        text: &str,
        style: &S,
    ) -> Result<(u32, u32), DrawingErrorKind<B::ErrorType>> {
        let color = rgba(style.color());
        let (w, h) = self.0.estimate_text_size(text, &text_style(style, &color))?;
        Ok((w.div_ceil(SCALE), h.div_ceil(SCALE)))
    }
}
