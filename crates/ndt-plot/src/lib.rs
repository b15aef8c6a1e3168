//! Plot text for the crates that draw figures with plotters (`ndt-eval`'s recall curves and
//! retrieval maps, `ndt-net`'s training plot, the synthetic city figure).
//!
//! It owns two things:
//!
//! - **The one font loader** ([`font`]): the first of [`FONT_CANDIDATES`] that exists is read
//!   once per process and registered with plotters as [`FAMILY`]; without one, figures are drawn
//!   without text.
//! - **Text with correct glyph spacing** ([`draw_text`], [`draw_legend`]). plotters 0.3's
//!   `ab_glyph` renderer puts every glyph's ink at the pen position, dropping the glyph's left
//!   side bearing, so letters with different bearings drift apart: in DejaVu Sans
//!   "NDT-Transformer" reads "ND T-Transformer" (`D` has a bearing of 0.1 em, `T` none). On
//!   bitmaps ([`TextLayout::PerGlyph`]) each glyph is drawn on its own at the position the
//!   font's metrics give (advance, kerning, bearing); in SVG ([`TextLayout::Whole`]) the string
//!   stays one `<text>` element, laid out by the viewer.
//!
//! ```no_run
//! use ndt_plot::{LegendEntry, Marker, TextLayout, draw_legend};
//! use plotters::prelude::*;
//!
//! let root = BitMapBackend::new("legend.png", (300, 120)).into_drawing_area();
//! root.fill(&WHITE)?;
//! let entries = [LegendEntry { label: "NDT-Transformer", color: RED, marker: Marker::Line }];
//! draw_legend(&root, &entries, (10, 10), 16.0, TextLayout::PerGlyph)?;
//! root.present()?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

use std::sync::OnceLock;

use ab_glyph::{Font, FontRef, ScaleFont};
use plotters::coord::Shift;
use plotters::prelude::*;

/// Fonts tried, in order: DejaVu Sans (Debian/Ubuntu, Arch, Fedora), Liberation Sans, Arial
/// (macOS, Windows).
pub const FONT_CANDIDATES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/System/Library/Fonts/Supplemental/Arial.ttf",
    "C:\\Windows\\Fonts\\arial.ttf",
];

/// The family name the font is registered under with plotters.
pub const FAMILY: &str = "sans-serif";

/// The plot font: the first of [`FONT_CANDIDATES`] that loads, registered with plotters as
/// [`FAMILY`] (read once per process); `None` when there is none (figures without text).
pub fn font() -> Option<&'static FontRef<'static>> {
    static FONT: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    FONT.get_or_init(|| {
        FONT_CANDIDATES.iter().find_map(|path| {
            let bytes: &'static [u8] = Box::leak(std::fs::read(path).ok()?.into_boxed_slice());
            let font = FontRef::try_from_slice(bytes).ok()?;
            plotters::style::register_font(FAMILY, FontStyle::Normal, bytes).ok()?;
            Some(font)
        })
    })
    .as_ref()
}

/// Whether the plots can have text (a font was found).
pub fn has_font() -> bool {
    font().is_some()
}

/// How [`draw_text`] lays a string out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TextLayout {
    /// Bitmap backends: each glyph drawn at the position from the font's metrics.
    PerGlyph,
    /// Vector backends (SVG): the string as one text element; the viewer lays it out.
    Whole,
}

/// The left edge of each glyph's ink (pixels from the text origin) of `text` at `size` pixels:
/// pen positions from the advances and kerning, plus each glyph's left side bearing. `None` for
/// glyphs without ink (spaces). Empty without a font.
pub fn glyph_positions(text: &str, size: f64) -> Vec<(char, Option<f32>)> {
    let Some(font) = font() else {
        return Vec::new();
    };
    let scaled = font.as_scaled(size as f32);
    let mut pen = 0f32;
    let mut previous = None;
    let mut out = Vec::new();
    for c in text.chars() {
        let id = scaled.glyph_id(c);
        if let Some(p) = previous {
            pen += scaled.kern(p, id);
        }
        let ink = scaled
            .outline_glyph(scaled.scaled_glyph(c))
            .map(|g| pen + g.px_bounds().min.x);
        out.push((c, ink));
        pen += scaled.h_advance(id);
        previous = Some(id);
    }
    out
}

/// Width of `text` at `size` pixels (sum of advances and kerning); 0 without a font.
pub fn text_width(text: &str, size: f64) -> i32 {
    let Some(font) = font() else {
        return 0;
    };
    let scaled = font.as_scaled(size as f32);
    let mut width = 0f32;
    let mut previous = None;
    for c in text.chars() {
        let id = scaled.glyph_id(c);
        if let Some(p) = previous {
            width += scaled.kern(p, id);
        }
        width += scaled.h_advance(id);
        previous = Some(id);
    }
    width.ceil() as i32
}

/// The errors of drawing on `DB`.
pub type DrawError<DB> = DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>;

/// Draws `text` with its top-left corner at `pos` (pixels in `area`), `size` pixels high. Does
/// nothing without a font.
pub fn draw_text<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    text: &str,
    pos: (i32, i32),
    size: f64,
    color: &RGBColor,
    layout: TextLayout,
) -> Result<(), DrawError<DB>> {
    if !has_font() {
        return Ok(());
    }
    let style = (FAMILY, size).into_font().color(color);
    match layout {
        TextLayout::Whole => area.draw(&Text::new(text.to_string(), pos, style)),
        TextLayout::PerGlyph => {
            // plotters draws a one-glyph string with its ink starting at the given x.
            for (c, ink) in glyph_positions(text, size) {
                if let Some(x) = ink {
                    let at = (pos.0 + x.round() as i32, pos.1);
                    area.draw(&Text::new(c.to_string(), at, style.clone()))?;
                }
            }
            Ok(())
        }
    }
}

/// The mark beside a legend label.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Marker {
    /// A short line (a curve).
    Line,
    /// A filled dot (scattered points).
    Dot,
}

/// One line of a legend.
#[derive(Debug, Clone, Copy)]
pub struct LegendEntry<'a> {
    /// The text.
    pub label: &'a str,
    /// The marker's colour.
    pub color: RGBColor,
    /// The marker.
    pub marker: Marker,
}

/// Width and height in pixels of the legend [`draw_legend`] draws.
pub fn legend_size(entries: &[LegendEntry<'_>], size: f64) -> (i32, i32) {
    let widest = entries
        .iter()
        .map(|e| text_width(e.label, size))
        .max()
        .unwrap_or(0);
    let line = line_height(size);
    (widest + 46, line * entries.len() as i32 + 12)
}

fn line_height(size: f64) -> i32 {
    (size * 1.5).ceil() as i32
}

/// Draws a framed legend with its top-left corner at `pos`: one marker and label per entry.
/// Place it outside the data (e.g. in its own area) so that it covers nothing. Returns its size.
pub fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry<'_>],
    pos: (i32, i32),
    size: f64,
    layout: TextLayout,
) -> Result<(i32, i32), DrawError<DB>> {
    let (w, h) = legend_size(entries, size);
    let (x, y) = pos;
    area.draw(&Rectangle::new([(x, y), (x + w, y + h)], WHITE.filled()))?;
    area.draw(&Rectangle::new([(x, y), (x + w, y + h)], BLACK))?;
    let line = line_height(size);
    for (i, e) in entries.iter().enumerate() {
        let top = y + 6 + i as i32 * line;
        let mid = top + line / 2;
        match e.marker {
            Marker::Line => area.draw(&PathElement::new(
                vec![(x + 8, mid), (x + 32, mid)],
                e.color.stroke_width(2),
            ))?,
            Marker::Dot => area.draw(&Circle::new((x + 20, mid), 5, e.color.filled()))?,
        }
        let text_top = mid - (size / 2.0).round() as i32;
        draw_text(area, e.label, (x + 40, text_top), size, &BLACK, layout)?;
    }
    Ok((w, h))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The columns of a rendered strip that hold ink (any non-white pixel).
    fn ink_columns(text: &str, layout: TextLayout) -> Vec<bool> {
        let (w, h) = (400u32, 40u32);
        let mut buf = vec![255u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            draw_text(&root, text, (10, 8), 24.0, &BLACK, layout).expect("draws");
            root.present().expect("presents");
        }
        (0..w as usize)
            .map(|x| (0..h as usize).any(|y| buf[3 * (y * w as usize + x)] < 128))
            .collect()
    }

    /// Ink runs (first, last column) from left to right.
    fn runs(columns: &[bool]) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        let mut start = None;
        for (x, &ink) in columns.iter().chain([false].iter()).enumerate() {
            match (ink, start) {
                (true, None) => start = Some(x),
                (false, Some(s)) => {
                    out.push((s, x - 1));
                    start = None;
                }
                _ => {}
            }
        }
        out
    }

    #[test]
    fn glyphs_land_where_the_fonts_metrics_put_them() {
        if !has_font() {
            eprintln!("skipped: no font of FONT_CANDIDATES on this machine");
            return;
        }
        // "NDT": three separate glyphs; each one's ink starts where the metrics (advances plus
        // side bearing, from ab_glyph directly) say, to a pixel of rounding and antialiasing.
        let expected: Vec<f32> = glyph_positions("NDT", 24.0)
            .into_iter()
            .map(|(_, ink)| ink.expect("ink") + 10.0)
            .collect();
        let got = runs(&ink_columns("NDT", TextLayout::PerGlyph));
        assert_eq!(got.len(), 3, "{got:?}");
        for ((start, _), want) in got.iter().zip(&expected) {
            assert!(
                (*start as f32 - want).abs() <= 1.5,
                "{got:?} vs expected starts {expected:?}"
            );
        }
        // plotters' own renderer of the whole string drops the bearings: its glyphs start a
        // pixel or more away from where the metrics put them (the bug this crate works around;
        // the test above would catch it).
        let whole = runs(&ink_columns("NDT", TextLayout::Whole));
        assert_eq!(whole.len(), 3, "{whole:?}");
        assert!(
            whole
                .iter()
                .zip(&expected)
                .any(|(run, want)| (run.0 as f32 - want).abs() >= 1.0),
            "plotters now places glyphs as the metrics say: {whole:?} vs {expected:?}"
        );
    }

    #[test]
    fn legends_are_as_large_as_their_longest_label() {
        let entries = [
            LegendEntry {
                label: "a",
                color: RED,
                marker: Marker::Dot,
            },
            LegendEntry {
                label: "NDT-Transformer small (synthetic)",
                color: BLUE,
                marker: Marker::Line,
            },
        ];
        let (w, h) = legend_size(&entries, 16.0);
        assert_eq!(h, 2 * 24 + 12);
        assert_eq!(w, text_width(entries[1].label, 16.0) + 46);
        if has_font() {
            assert!(w > 200, "{w}");
        }
    }
}
