//! The look shared by every figure: the embedded font and its registration,
//! colours, text sizes, legends and their marks.

use std::sync::OnceLock;

use anyhow::anyhow;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

/// DejaVu Sans, subset (see `assets/fonts/README.md` for the licence and
/// how it was made).
static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans-subset.ttf");
pub(super) const FONT_NAME: &str = "sans-serif";

pub(super) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

// Matplotlib's "tab10" colours: readable on white and when printed grey.
pub(super) const C_BLUE: RGBColor = RGBColor(31, 119, 180);
pub(super) const C_ORANGE: RGBColor = RGBColor(255, 127, 14);
pub(super) const C_GREEN: RGBColor = RGBColor(44, 160, 44);
pub(super) const C_RED: RGBColor = RGBColor(214, 39, 40);
pub(super) const C_GREY: RGBColor = RGBColor(110, 110, 110);
pub(super) const C_DARK: RGBColor = RGBColor(30, 30, 30);
/// The body tube near obstacles.
pub(super) const C_PURPLE: RGBColor = RGBColor(148, 103, 189);
/// The growth plan's tip path (the 3-D scene's colour for it too).
pub(super) const C_MAGENTA: RGBColor = RGBColor(204, 38, 191);
pub(super) const AXIS_COLOURS: [RGBColor; 3] = [C_BLUE, C_ORANGE, C_GREEN];
/// The robot's sections in `path.png`, base to tip (one section: grey, as
/// ever).
pub(super) const SECTION_COLOURS: [RGBColor; 4] = [
    C_GREY,
    RGBColor(23, 190, 207),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
];

pub(super) const TITLE_SIZE: f64 = 28.0;
pub(super) const CAPTION_SIZE: f64 = 22.0;
pub(super) const DESC_SIZE: f64 = 20.0;
pub(super) const TICK_SIZE: f64 = 16.0;
pub(super) const LEGEND_SIZE: f64 = 18.0;

/// Register the embedded font as [`FONT_NAME`], once per process. Every
/// figure calls this before drawing (`latency.png` too), so all of them
/// are drawn with this one font.
pub(super) fn ensure_font() -> anyhow::Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| register_font(FONT_NAME, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(anyhow!("the embedded plot font does not parse"))
    }
}

/// plotters' errors are generic over the backend's; keep their text.
pub(super) fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("{e}")
}

/// Text as the embedded font draws it: θ̇ and φ̇ (letter + U+0307) become
/// the font's precomposed private-use glyphs U+E000 and U+E001, since the
/// `ab_glyph` backend cannot position a combining mark
/// (`assets/fonts/make_font.py`).
pub(super) fn shaped(text: &str) -> String {
    text.replace("θ\u{307}", "\u{E000}")
        .replace("φ\u{307}", "\u{E001}")
}

pub(super) fn font(size: f64) -> TextStyle<'static> {
    (FONT_NAME, size).into_font().color(&C_DARK)
}

#[derive(Clone, Copy)]
pub(super) enum Mark {
    Line(RGBColor, u32),
    Dashed(RGBColor, u32),
    Dot(RGBColor),
    Cross(RGBColor),
    Disc(RGBColor),
}

fn draw_mark(area: &Area, (x, y): (i32, i32), mark: Mark) -> anyhow::Result<()> {
    match mark {
        Mark::Line(c, w) => area
            .draw(&PathElement::new(
                vec![(x, y), (x + 36, y)],
                c.stroke_width(w),
            ))
            .map_err(err),
        Mark::Dashed(c, w) => area
            .draw(&DashedPathElement::new(
                vec![(x, y), (x + 36, y)],
                7,
                5,
                c.stroke_width(w),
            ))
            .map_err(err),
        Mark::Dot(c) => area
            .draw(&Circle::new((x + 18, y), 6, c.filled()))
            .map_err(err),
        Mark::Cross(c) => area
            .draw(&Cross::new((x + 18, y), 7, c.stroke_width(3)))
            .map_err(err),
        Mark::Disc(c) => {
            area.draw(&Circle::new((x + 18, y), 9, c.mix(0.25).filled()))
                .map_err(err)?;
            area.draw(&Circle::new((x + 18, y), 9, c.stroke_width(2)))
                .map_err(err)
        }
    }
}

/// A vertical legend at `(x, y)` (pixels of `area`).
pub(super) fn legend_column(
    area: &Area,
    (x, y): (i32, i32),
    entries: &[(String, Mark)],
) -> anyhow::Result<()> {
    let style = font(LEGEND_SIZE);
    for (i, (label, mark)) in entries.iter().enumerate() {
        let yy = y + 28 * i as i32;
        draw_mark(area, (x, yy), *mark)?;
        area.draw_text(
            &shaped(label),
            &style.clone().pos(text_anchor_left()),
            (x + 46, yy),
        )
        .map_err(err)?;
    }
    Ok(())
}

/// A horizontal legend centred in `area`.
pub(super) fn legend_row(area: &Area, entries: &[(String, Mark)]) -> anyhow::Result<()> {
    let style = font(LEGEND_SIZE);
    let widths: Vec<i32> = entries
        .iter()
        .map(|(label, _)| {
            let (w, _) = area
                .estimate_text_size(&shaped(label), &style)
                .unwrap_or((100, 0));
            46 + w as i32
        })
        .collect();
    let (w, h) = area.dim_in_pixel();
    // 34 px between entries, less when a long legend would not fit.
    let labels: i32 = widths.iter().sum();
    let n = entries.len().max(1) as i32;
    let gap = ((w as i32 - 20 - labels) / n).clamp(8, 34);
    let widths: Vec<i32> = widths.iter().map(|x| x + gap).collect();
    let total: i32 = widths.iter().sum();
    let mut x = ((w as i32 - total) / 2).max(10);
    let y = h as i32 / 2;
    for ((label, mark), width) in entries.iter().zip(widths) {
        draw_mark(area, (x, y), *mark)?;
        area.draw_text(
            &shaped(label),
            &style.clone().pos(text_anchor_left()),
            (x + 46, y),
        )
        .map_err(err)?;
        x += width;
    }
    Ok(())
}

fn text_anchor_left() -> plotters::style::text_anchor::Pos {
    use plotters::style::text_anchor::{HPos, Pos, VPos};
    Pos::new(HPos::Left, VPos::Center)
}
