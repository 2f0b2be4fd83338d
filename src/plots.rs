//! PNG figures of a run, in the style of the source report's figures:
//! `tip.png`, `configuration.png`, `inputs.png` and `path.png`.
//!
//! Drawn with plotters' bitmap backend. Text uses plotters' `ab_glyph`
//! backend with a subset of DejaVu Sans embedded in the binary
//! (`assets/fonts/`), so nothing (fontconfig, freetype, an installed font)
//! is needed to build or to run.

use std::f64::consts::PI;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{Context, anyhow};
use nalgebra::Vector3;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};
use sprout_common::{Scenario, kinematics};

use crate::sim::Sample;

/// Pixel size of `tip.png`, `configuration.png` and `inputs.png`.
pub const TIME_PLOT_SIZE: (u32, u32) = (1200, 900);
/// Pixel size of `path.png` (3-D view and top view side by side).
pub const PATH_PLOT_SIZE: (u32, u32) = (1600, 820);
/// File names [`render_all`] writes, in order.
pub const PLOT_FILES: [&str; 4] = ["tip.png", "configuration.png", "inputs.png", "path.png"];

/// DejaVu Sans, subset (see `assets/fonts/README.md` for the licence and
/// how it was made).
static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans-subset.ttf");
const FONT_NAME: &str = "sans-serif";

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

// Matplotlib's "tab10" colours: readable on white and when printed grey.
const C_BLUE: RGBColor = RGBColor(31, 119, 180);
const C_ORANGE: RGBColor = RGBColor(255, 127, 14);
const C_GREEN: RGBColor = RGBColor(44, 160, 44);
const C_RED: RGBColor = RGBColor(214, 39, 40);
const C_GREY: RGBColor = RGBColor(110, 110, 110);
const C_DARK: RGBColor = RGBColor(30, 30, 30);
const AXIS_COLOURS: [RGBColor; 3] = [C_BLUE, C_ORANGE, C_GREEN];

const TITLE_SIZE: f64 = 28.0;
const CAPTION_SIZE: f64 = 22.0;
const DESC_SIZE: f64 = 20.0;
const TICK_SIZE: f64 = 16.0;
const LEGEND_SIZE: f64 = 18.0;
/// Width of the legend column right of each time-series panel.
const LEGEND_W: u32 = 250;

/// Render every figure of a run into `dir` (which must exist) and return
/// the paths written, in the order of [`PLOT_FILES`].
pub fn render_all(
    dir: &Path,
    scenario: &Scenario,
    samples: &[Sample],
) -> anyhow::Result<Vec<PathBuf>> {
    ensure_font()?;
    let paths: Vec<PathBuf> = PLOT_FILES.iter().map(|f| dir.join(f)).collect();
    let wrap =
        |p: &Path, r: anyhow::Result<()>| r.with_context(|| format!("cannot draw {}", p.display()));
    wrap(&paths[0], tip_figure(&paths[0], scenario, samples))?;
    wrap(
        &paths[1],
        configuration_figure(&paths[1], scenario, samples),
    )?;
    wrap(&paths[2], inputs_figure(&paths[2], scenario, samples))?;
    wrap(&paths[3], path_figure(&paths[3], scenario, samples))?;
    Ok(paths)
}

fn ensure_font() -> anyhow::Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| register_font(FONT_NAME, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(anyhow!("the embedded plot font does not parse"))
    }
}

/// plotters' errors are generic over the backend's; keep their text.
fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("{e}")
}

/// Text as the embedded font draws it: θ̇ and φ̇ (letter + U+0307) become
/// the font's precomposed private-use glyphs U+E000 and U+E001, since the
/// `ab_glyph` backend cannot position a combining mark
/// (`assets/fonts/make_font.py`).
fn shaped(text: &str) -> String {
    text.replace("θ\u{307}", "\u{E000}")
        .replace("φ\u{307}", "\u{E001}")
}

fn font(size: f64) -> TextStyle<'static> {
    (FONT_NAME, size).into_font().color(&C_DARK)
}

// ---------------------------------------------------------------- ranges

/// Smallest and largest finite value, if any.
fn extent(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// `[lo, hi]` padded by `frac` of its span; a flat or empty extent gets a
/// span of its own so the axis never degenerates.
fn padded((lo, hi): (f64, f64), frac: f64) -> Range<f64> {
    let span = hi - lo;
    if span > 1e-12 * (1.0 + lo.abs().max(hi.abs())) {
        (lo - frac * span)..(hi + frac * span)
    } else {
        let half = (0.1 * lo.abs()).max(1e-3);
        (lo - half)..(hi + half)
    }
}

/// Where a bound line sits relative to the plotted y-range.
#[derive(Clone, Copy, PartialEq)]
enum BoundPlace {
    Shown,
    Above,
    Below,
}

/// Widest axis (in data spans) that still shows both bounds with the data.
const BOTH_BOUNDS_MAX_ZOOM: f64 = 5.0;
/// Widest axis (in data spans) that shows one bound with the data.
const ONE_BOUND_MAX_ZOOM: f64 = 3.0;

/// The y-extent of a panel: the data, widened to its finite bounds unless
/// that would squash the data (then a bound is reported as off scale
/// instead of drawn). Both bounds are shown if the axis stays within
/// [`BOTH_BOUNDS_MAX_ZOOM`] data spans, else the nearer one if it alone
/// stays within [`ONE_BOUND_MAX_ZOOM`]; flat data always shows them.
fn y_extent(data: Option<(f64, f64)>, bounds: [f64; 2]) -> ((f64, f64), [Option<BoundPlace>; 2]) {
    let finite = extent(bounds);
    let Some((dlo, dhi)) = data.or(finite) else {
        return ((-1.0, 1.0), [None, None]);
    };
    let span = dhi - dlo;
    let widened = |b: f64| (dhi.max(b) - dlo.min(b)) / span;
    let off = |b: f64| {
        if b > dhi {
            BoundPlace::Above
        } else {
            BoundPlace::Below
        }
    };
    let mut places = bounds.map(|b| b.is_finite().then(|| off(b)));
    let show_all = match finite {
        None => false,
        Some((flo, fhi)) => {
            span < 1e-9 || (dhi.max(fhi) - dlo.min(flo)) <= BOTH_BOUNDS_MAX_ZOOM * span
        }
    };
    if show_all {
        places = bounds.map(|b| b.is_finite().then_some(BoundPlace::Shown));
    } else {
        // The nearer finite bound, if it alone fits.
        let nearer = (0..2)
            .filter(|&i| bounds[i].is_finite())
            .min_by(|&i, &j| widened(bounds[i]).total_cmp(&widened(bounds[j])));
        if let Some(i) = nearer.filter(|&i| widened(bounds[i]) <= ONE_BOUND_MAX_ZOOM) {
            places[i] = Some(BoundPlace::Shown);
        }
    }
    let (mut lo, mut hi) = (dlo, dhi);
    for (b, place) in bounds.iter().zip(places) {
        if place == Some(BoundPlace::Shown) {
            lo = lo.min(*b);
            hi = hi.max(*b);
        }
    }
    ((lo, hi), places)
}

/// A tick label: the shortest form of `v` to 1e-9, a true minus sign and
/// no negative zero.
fn fmt_tick(v: &f64) -> String {
    let r = (v * 1e9).round() / 1e9;
    let r = if r == 0.0 { 0.0 } else { r };
    format!("{r}").replace('-', "−")
}

/// Three significant digits, no trailing zeros, and `π/n` where it is one.
fn fmt_value(v: f64) -> String {
    for n in [1.0, 2.0, 4.0, 5.0, 10.0, 20.0] {
        if (v.abs() - PI / n).abs() < 1e-9 {
            let sign = if v < 0.0 { "−" } else { "" };
            return if n == 1.0 {
                format!("{sign}π")
            } else {
                format!("{sign}π/{n}")
            };
        }
    }
    let s = format!("{:.3}", v);
    let s = s.trim_end_matches('0').trim_end_matches('.');
    let s = if s == "-0" { "0" } else { s };
    s.replace('-', "−")
}

// ---------------------------------------------------------------- legends

#[derive(Clone, Copy)]
enum Mark {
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
fn legend_column(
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
fn legend_row(area: &Area, entries: &[(String, Mark)]) -> anyhow::Result<()> {
    let style = font(LEGEND_SIZE);
    let widths: Vec<i32> = entries
        .iter()
        .map(|(label, _)| {
            let (w, _) = area
                .estimate_text_size(&shaped(label), &style)
                .unwrap_or((100, 0));
            46 + w as i32 + 34
        })
        .collect();
    let total: i32 = widths.iter().sum();
    let (w, h) = area.dim_in_pixel();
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

// ---------------------------------------------------------------- time series

struct Trace {
    label: String,
    points: Vec<(f64, f64)>,
    colour: RGBColor,
    dashed: bool,
}

struct Panel {
    /// Axis description, e.g. `x (m)`.
    y_desc: String,
    traces: Vec<Trace>,
    /// Lower/upper bound (±∞ when there is none); `None` when bounds are
    /// not part of the figure.
    bounds: Option<[f64; 2]>,
    /// Legend name of the bounds.
    bound_name: &'static str,
    unit: &'static str,
}

/// A figure of stacked panels sharing the time axis.
fn time_figure(path: &Path, title: &str, t_end: f64, panels: &[Panel]) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, TIME_PLOT_SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    // The top margin keeps tall glyphs clear of the edge (ab_glyph puts the
    // baseline only half a font size below the anchor).
    let body = root
        .margin(12, 0, 0, 0)
        .titled(&shaped(title), font(TITLE_SIZE))
        .map_err(err)?;
    let rows = body.split_evenly((panels.len(), 1));
    let t_range = 0.0..t_end;
    for (i, (panel, area)) in panels.iter().zip(&rows).enumerate() {
        let last = i + 1 == panels.len();
        let (w, _) = area.dim_in_pixel();
        let (plot_area, legend_area) = area.split_horizontally(w - LEGEND_W);
        draw_panel(&plot_area, &legend_area, t_range.clone(), panel, last)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

fn draw_panel(
    area: &Area,
    legend: &Area,
    t_range: Range<f64>,
    panel: &Panel,
    with_t_desc: bool,
) -> anyhow::Result<()> {
    let data = extent(
        panel
            .traces
            .iter()
            .flat_map(|t| t.points.iter().map(|p| p.1)),
    );
    let bounds = panel.bounds.unwrap_or([f64::NEG_INFINITY, f64::INFINITY]);
    let (ext, places) = y_extent(data, bounds);
    let y_range = padded(ext, 0.08);

    let mut chart = ChartBuilder::on(area)
        .margin_top(8)
        .margin_bottom(4)
        .margin_left(10)
        .margin_right(14)
        .x_label_area_size(if with_t_desc { 52 } else { 30 })
        .y_label_area_size(92)
        .build_cartesian_2d(t_range.clone(), y_range)
        .map_err(err)?;
    let mut mesh = chart.configure_mesh();
    mesh.y_desc(shaped(&panel.y_desc))
        .axis_desc_style(font(DESC_SIZE))
        .label_style(font(TICK_SIZE))
        .light_line_style(C_GREY.mix(0.08))
        .bold_line_style(C_GREY.mix(0.25))
        .x_labels(10)
        .y_labels(6)
        .x_label_formatter(&fmt_tick)
        .y_label_formatter(&fmt_tick);
    if with_t_desc {
        mesh.x_desc("t (s)");
    }
    mesh.draw().map_err(err)?;

    // Bounds first, so a trace running along its bound stays visible.
    let shown: Vec<f64> = (0..2)
        .filter(|&i| places[i] == Some(BoundPlace::Shown))
        .map(|i| bounds[i])
        .collect();
    for &b in &shown {
        chart
            .draw_series(DashedLineSeries::new(
                [(t_range.start, b), (t_range.end, b)],
                12,
                6,
                C_RED.mix(0.8).stroke_width(2),
            ))
            .map_err(err)?;
    }
    let mut entries: Vec<(String, Mark)> = Vec::new();
    for trace in &panel.traces {
        if trace.dashed {
            chart
                .draw_series(DashedLineSeries::new(
                    trace.points.iter().copied(),
                    9,
                    6,
                    trace.colour.stroke_width(2),
                ))
                .map_err(err)?;
            entries.push((trace.label.clone(), Mark::Dashed(trace.colour, 2)));
        } else {
            chart
                .draw_series(LineSeries::new(
                    trace.points.iter().copied(),
                    trace.colour.stroke_width(2),
                ))
                .map_err(err)?;
            entries.push((trace.label.clone(), Mark::Line(trace.colour, 2)));
        }
    }

    let finite: Vec<f64> = bounds.iter().copied().filter(|b| b.is_finite()).collect();
    if panel.bounds.is_none() {
        // Not part of this figure.
    } else if !finite.is_empty() {
        let values = match (bounds[0].is_finite(), bounds[1].is_finite()) {
            (true, true) if (bounds[0] + bounds[1]).abs() < 1e-12 => {
                format!("±{}", fmt_value(bounds[1]))
            }
            (true, true) => format!("[{}, {}]", fmt_value(bounds[0]), fmt_value(bounds[1])),
            (true, false) => format!("≥ {}", fmt_value(bounds[0])),
            _ => format!("≤ {}", fmt_value(bounds[1])),
        };
        entries.push((
            format!("{} {values} {}", panel.bound_name, panel.unit),
            Mark::Dashed(C_RED, 2),
        ));
        let off: Vec<&str> = places
            .iter()
            .zip(["min", "max"])
            .filter(|(p, _)| matches!(p, Some(BoundPlace::Above | BoundPlace::Below)))
            .map(|(_, which)| which)
            .collect();
        let note = match off.as_slice() {
            [] => None,
            [which] => Some(format!("  ({which} off scale)")),
            _ => Some("  (both off scale)".to_string()),
        };
        if let Some(note) = note {
            entries.push((note, Mark::Line(WHITE, 1)));
        }
    } else if panel.bound_name == "bounds" {
        // Configuration and input bounds are all ±∞ only with constraints off.
        entries.push(("no bounds".to_string(), Mark::Line(WHITE, 1)));
    }
    legend_column(legend, (4, 26), &entries)
}

/// `(t_k, value_k)` for every sample.
fn series(samples: &[Sample], f: impl Fn(&Sample) -> f64) -> Vec<(f64, f64)> {
    samples.iter().map(|s| (s.t, f(s))).collect()
}

/// End of the time axis: the last sample, or one period for a run that
/// has none after the first.
fn t_end(scenario: &Scenario, samples: &[Sample]) -> f64 {
    let end = samples.last().map_or(scenario.duration, |s| s.t);
    if end > 0.0 {
        end
    } else {
        scenario.ts.max(1e-3)
    }
}

/// `bounds` with each one the values never come near (within 0.1 % of the
/// bound interval) replaced by ±∞.
fn active_bounds(values: impl Iterator<Item = f64>, [lo, hi]: [f64; 2]) -> [f64; 2] {
    let tol = if (hi - lo).is_finite() {
        1e-3 * (hi - lo)
    } else {
        1e-6
    };
    let (vlo, vhi) = extent(values).unwrap_or((f64::INFINITY, f64::NEG_INFINITY));
    [
        if vlo <= lo + tol {
            lo
        } else {
            f64::NEG_INFINITY
        },
        if vhi >= hi - tol { hi } else { f64::INFINITY },
    ]
}

fn tip_figure(path: &Path, scenario: &Scenario, samples: &[Sample]) -> anyhow::Result<()> {
    let names = ["x", "y", "z"];
    let panels: Vec<Panel> = (0..3)
        .map(|i| Panel {
            y_desc: format!("{} (m)", names[i]),
            traces: vec![
                Trace {
                    label: format!("{} tip", names[i]),
                    points: series(samples, |s| s.p[i]),
                    colour: AXIS_COLOURS[i],
                    dashed: false,
                },
                Trace {
                    label: format!("{} reference", names[i]),
                    points: series(samples, |s| s.p_ref[i]),
                    colour: C_DARK,
                    dashed: true,
                },
            ],
            // The workspace box only where the tip reaches it (it is wide:
            // drawn always, it would flatten the traces).
            bounds: Some(active_bounds(
                samples.iter().map(|s| s.p[i]),
                [
                    scenario.effective_bounds().p_min[i],
                    scenario.effective_bounds().p_max[i],
                ],
            )),
            bound_name: "workspace",
            unit: "m",
        })
        .collect();
    let title = format!(
        "{}: tip position p = [x, y, z] and reference",
        scenario.name
    );
    time_figure(path, &title, t_end(scenario, samples), &panels)
}

fn configuration_figure(
    path: &Path,
    scenario: &Scenario,
    samples: &[Sample],
) -> anyhow::Result<()> {
    let b = scenario.effective_bounds();
    let names = ["s", "θ", "φ"];
    let units = ["m", "rad", "rad"];
    let panels: Vec<Panel> = (0..3)
        .map(|i| Panel {
            y_desc: format!("{} ({})", names[i], units[i]),
            traces: vec![Trace {
                label: names[i].to_string(),
                points: series(samples, |s| s.q[i]),
                colour: AXIS_COLOURS[i],
                dashed: false,
            }],
            bounds: Some([b.q_min[i], b.q_max[i]]),
            bound_name: "bounds",
            unit: units[i],
        })
        .collect();
    let title = format!("{}: configuration q = [s, θ, φ]", scenario.name);
    time_figure(path, &title, t_end(scenario, samples), &panels)
}

fn inputs_figure(path: &Path, scenario: &Scenario, samples: &[Sample]) -> anyhow::Result<()> {
    let b = scenario.effective_bounds();
    let names = ["ṡ", "θ\u{307}", "φ\u{307}"];
    let units = ["m/s", "rad/s", "rad/s"];
    let ts = scenario.ts;
    let panels: Vec<Panel> = (0..3)
        .map(|i| {
            // Zero-order hold: u_k over [t_k, t_k + Ts).
            let mut points = Vec::with_capacity(2 * samples.len());
            for s in samples {
                if let Some(step) = &s.step {
                    points.push((s.t, step.u[i]));
                    points.push((s.t + ts, step.u[i]));
                }
            }
            Panel {
                y_desc: format!("{} ({})", names[i], units[i]),
                traces: vec![Trace {
                    label: format!("{} (held over Tₛ)", names[i]),
                    points,
                    colour: AXIS_COLOURS[i],
                    dashed: false,
                }],
                bounds: Some([b.u_min[i], b.u_max[i]]),
                bound_name: "bounds",
                unit: units[i],
            }
        })
        .collect();
    let title = format!(
        "{}: inputs u = [ṡ, θ\u{307}, φ\u{307}] (zero-order hold)",
        scenario.name
    );
    time_figure(path, &title, t_end(scenario, samples), &panels)
}

// ---------------------------------------------------------------- path

/// Points of a circle of radius `r` about `c` in the plane spanned by the
/// unit vectors `a`, `b`.
fn circle3(c: Vector3<f64>, r: f64, a: Vector3<f64>, b: Vector3<f64>) -> Vec<Vector3<f64>> {
    (0..=72)
        .map(|k| {
            let t = 2.0 * PI * k as f64 / 72.0;
            c + r * (t.cos() * a + t.sin() * b)
        })
        .collect()
}

/// The backbone of configuration `q` (base at the origin), as points.
fn backbone(q: &Vector3<f64>) -> Vec<Vector3<f64>> {
    (0..=40)
        .map(|k| {
            let f = k as f64 / 40.0;
            kinematics::forward(&Vector3::new(f * q[0], f * q[1], q[2]))
        })
        .collect()
}

/// Everything the path figure draws, in metres.
struct PathData {
    tip: Vec<Vector3<f64>>,
    reference: Vec<Vector3<f64>>,
    /// The reference is one point (a goal) rather than a path.
    goal: Option<Vector3<f64>>,
    body_start: Vec<Vector3<f64>>,
    body_end: Vec<Vector3<f64>>,
    /// `(centre, r, r + tip radius)`.
    obstacles: Vec<(Vector3<f64>, f64, f64)>,
}

impl PathData {
    fn new(scenario: &Scenario, samples: &[Sample]) -> Self {
        let tip: Vec<_> = samples.iter().map(|s| s.p).collect();
        let reference: Vec<_> = samples.iter().map(|s| s.p_ref).collect();
        let goal = match (reference.first(), reference.last()) {
            (Some(a), Some(_)) if reference.iter().all(|r| (r - a).norm() < 1e-9) => Some(*a),
            _ => None,
        };
        let q0 = samples
            .first()
            .map_or(scenario.initial.to_vector(), |s| s.q);
        let q1 = samples.last().map_or(q0, |s| s.q);
        Self {
            tip,
            reference,
            goal,
            body_start: backbone(&q0),
            body_end: backbone(&q1),
            obstacles: scenario
                .obstacles
                .iter()
                .map(|o| (o.center_vector(), o.radius, o.radius + scenario.tip_radius))
                .collect(),
        }
    }

    /// Extent of axis `i` over everything drawn.
    fn extent(&self, i: usize) -> (f64, f64) {
        let pts = self
            .tip
            .iter()
            .chain(&self.reference)
            .chain(&self.body_start)
            .chain(&self.body_end)
            .map(|p| p[i]);
        let obs = self
            .obstacles
            .iter()
            .flat_map(|(c, _, r)| [c[i] - r, c[i] + r]);
        extent(pts.chain(obs).chain([0.0])).unwrap_or((-1.0, 1.0))
    }
}

fn path_figure(path: &Path, scenario: &Scenario, samples: &[Sample]) -> anyhow::Result<()> {
    let data = PathData::new(scenario, samples);
    let root = BitMapBackend::new(path, PATH_PLOT_SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let title = if data.obstacles.is_empty() {
        format!("{}: tip path and reference", scenario.name)
    } else {
        format!("{}: tip path, reference and obstacles", scenario.name)
    };
    let body = root
        .margin(12, 0, 0, 0)
        .titled(&title, font(TITLE_SIZE))
        .map_err(err)?;
    let (_, h) = body.dim_in_pixel();
    let (main, legend) = body.split_vertically(h - 56);
    let (w, _) = main.dim_in_pixel();
    let (left, right) = main.split_horizontally(w / 2);
    draw_3d(&left, &data)?;
    draw_top(&right, &data)?;

    let mut entries = vec![
        ("tip path".to_string(), Mark::Line(C_BLUE, 3)),
        (
            if data.goal.is_some() {
                "goal"
            } else {
                "reference"
            }
            .to_string(),
            if data.goal.is_some() {
                Mark::Cross(C_DARK)
            } else {
                Mark::Dashed(C_DARK, 2)
            },
        ),
        ("start".to_string(), Mark::Dot(C_GREEN)),
        ("end".to_string(), Mark::Dot(C_ORANGE)),
        ("robot at start / end".to_string(), Mark::Line(C_GREY, 4)),
    ];
    if !data.obstacles.is_empty() {
        entries.push(("obstacle (radius r)".to_string(), Mark::Disc(C_RED)));
        entries.push((
            format!("r + tip radius ({} m)", fmt_value(scenario.tip_radius)),
            Mark::Dashed(C_RED, 2),
        ));
    }
    legend_row(&legend, &entries)?;
    root.present().map_err(err)?;
    Ok(())
}

/// View angles of the 3-D panel (rad).
const YAW: f64 = 0.65;
const PITCH: f64 = 0.35;

fn draw_3d(area: &Area, d: &PathData) -> anyhow::Result<()> {
    // One common span for all three axes (true proportions, round
    // spheres) unless that would flatten one axis to under a third.
    let ext: Vec<(f64, f64)> = (0..3).map(|i| d.extent(i)).collect();
    let max_span = ext
        .iter()
        .map(|(lo, hi)| hi - lo)
        .fold(0.0, f64::max)
        .max(1e-3);
    let cubic = is_cubic(&ext);
    let ranges: Vec<Range<f64>> = ext
        .iter()
        .map(|&(lo, hi)| {
            let span = if cubic {
                max_span
            } else {
                (hi - lo).max(max_span / 3.0)
            };
            let mid = 0.5 * (lo + hi);
            let half = 0.5 * span * 1.05;
            (mid - half)..(mid + half)
        })
        .collect();

    // plotters' 3-D Y axis is vertical: draw (x, z, −y) so z is up and the
    // frame stays right-handed (plotters' Z axis points toward the viewer
    // at yaw 0, so world y is −Z).
    let (rx, ry, rz) = (ranges[0].clone(), ranges[1].clone(), ranges[2].clone());
    let to = |p: &Vector3<f64>| (p[0], p[2], -p[1]);
    let area = area
        .titled("3-D view (z up)", font(CAPTION_SIZE))
        .map_err(err)?;
    let mut chart = ChartBuilder::on(&area)
        .margin(16)
        .build_cartesian_3d(rx.clone(), rz.clone(), (-ry.end)..(-ry.start))
        .map_err(err)?;
    chart.with_projection(|mut pb| {
        pb.yaw = YAW;
        pb.pitch = PITCH;
        pb.scale = 0.82;
        pb.into_matrix()
    });
    let neg = |v: &f64| fmt_tick(&-*v);
    let plain = |v: &f64| fmt_tick(v);
    chart
        .configure_axes()
        .label_style(font(TICK_SIZE))
        .light_grid_style(C_GREY.mix(0.12))
        .bold_grid_style(C_GREY.mix(0.3))
        .axis_panel_style(C_GREY.mix(0.05))
        .max_light_lines(2)
        .x_labels(5)
        .y_labels(5)
        .z_labels(5)
        .x_formatter(&plain)
        .y_formatter(&plain)
        .z_formatter(&neg)
        .draw()
        .map_err(err)?;

    // Axis names beside the middle of the edges plotters puts the ticks on
    // at this view: x along y = min, y along x = max (both at the floor),
    // z up the (x min, y min) edge.
    let desc = font(DESC_SIZE);
    let (x0, y0, z0) = (rx.start, ry.start, rz.start);
    let (sx, sy, sz) = (rx.end - rx.start, ry.end - ry.start, rz.end - rz.start);
    for (label, p) in [
        ("x (m)", Vector3::new(x0 + 0.5 * sx, y0 - 0.28 * sy, z0)),
        ("y (m)", Vector3::new(rx.end + 0.22 * sx, y0 + 0.5 * sy, z0)),
        ("z (m)", Vector3::new(x0, y0, rz.end + 0.06 * sz)),
    ] {
        chart
            .draw_series(std::iter::once(Text::new(label, to(&p), desc.clone())))
            .map_err(err)?;
    }

    // The view plane (screen right, screen up) in world axes, from the
    // projection above: a sphere's outline is the circle in this plane.
    let (right, up) = (
        Vector3::new(YAW.cos(), YAW.sin(), 0.0),
        Vector3::new(
            -PITCH.sin() * YAW.sin(),
            PITCH.sin() * YAW.cos(),
            PITCH.cos(),
        ),
    );
    for (c, r, rt) in &d.obstacles {
        let (ex, ey, ez) = (Vector3::x(), Vector3::y(), Vector3::z());
        let outline = circle3(*c, *r, right, up);
        chart
            .draw_series(std::iter::once(Polygon::new(
                outline.iter().map(to).collect::<Vec<_>>(),
                C_RED.mix(0.16),
            )))
            .map_err(err)?;
        // A light wire sphere (parallels and meridians) for depth.
        let mut rings: Vec<Vec<Vector3<f64>>> = [-60.0f64, -30.0, 0.0, 30.0, 60.0]
            .iter()
            .map(|lat| {
                let lat = lat.to_radians();
                circle3(c + ez * (r * lat.sin()), r * lat.cos(), ex, ey)
            })
            .collect();
        rings.extend((0..6).map(|lon| {
            let a = f64::from(lon) * PI / 6.0;
            circle3(*c, *r, ex * a.cos() + ey * a.sin(), ez)
        }));
        for ring in rings {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    ring.iter().map(to).collect::<Vec<_>>(),
                    C_RED.mix(0.35).stroke_width(1),
                )))
                .map_err(err)?;
        }
        chart
            .draw_series(std::iter::once(PathElement::new(
                outline.iter().map(to).collect::<Vec<_>>(),
                C_RED.stroke_width(2),
            )))
            .map_err(err)?;
        // r + tip radius: its outline, dashed.
        let outer = circle3(*c, *rt, right, up);
        chart
            .draw_series(DashedLineSeries::new(
                outer.iter().map(to),
                8,
                6,
                C_RED.stroke_width(2),
            ))
            .map_err(err)?;
    }

    for body in [&d.body_start, &d.body_end] {
        chart
            .draw_series(LineSeries::new(body.iter().map(to), C_GREY.stroke_width(4)))
            .map_err(err)?;
    }
    match d.goal {
        Some(g) => {
            chart
                .draw_series(std::iter::once(Cross::new(
                    to(&g),
                    8,
                    C_DARK.stroke_width(3),
                )))
                .map_err(err)?;
        }
        None => {
            chart
                .draw_series(DashedLineSeries::new(
                    d.reference.iter().map(to),
                    9,
                    6,
                    C_DARK.stroke_width(2),
                ))
                .map_err(err)?;
        }
    }
    chart
        .draw_series(LineSeries::new(
            d.tip.iter().map(to),
            C_BLUE.stroke_width(3),
        ))
        .map_err(err)?;
    if let (Some(a), Some(b)) = (d.tip.first(), d.tip.last()) {
        chart
            .draw_series(std::iter::once(Circle::new(to(a), 6, C_GREEN.filled())))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(Circle::new(to(b), 6, C_ORANGE.filled())))
            .map_err(err)?;
    }
    Ok(())
}

/// Whether one common span for all axes keeps each at least a third full.
fn is_cubic(ext: &[(f64, f64)]) -> bool {
    let spans: Vec<f64> = ext.iter().map(|(lo, hi)| hi - lo).collect();
    let max = spans.iter().copied().fold(0.0, f64::max);
    let min = spans.iter().copied().fold(f64::INFINITY, f64::min);
    max <= 3.0 * min.max(1e-9)
}

fn draw_top(area: &Area, d: &PathData) -> anyhow::Result<()> {
    const X_LABEL: u32 = 56;
    const Y_LABEL: u32 = 84;
    const MARGIN: u32 = 16;
    let area = area
        .titled("top view (x–y)", font(CAPTION_SIZE))
        .map_err(err)?;
    let (w, h) = area.dim_in_pixel();
    let pw = f64::from(w.saturating_sub(Y_LABEL + 2 * MARGIN).max(10));
    let ph = f64::from(h.saturating_sub(X_LABEL + 2 * MARGIN).max(10));

    // Equal metres per pixel on both axes: widen the shorter extent.
    let (x_lo, x_hi) = d.extent(0);
    let (y_lo, y_hi) = d.extent(1);
    let scale = ((x_hi - x_lo) / pw).max((y_hi - y_lo) / ph).max(1e-6) * 1.1;
    let (xm, ym) = (0.5 * (x_lo + x_hi), 0.5 * (y_lo + y_hi));
    let xr = (xm - 0.5 * scale * pw)..(xm + 0.5 * scale * pw);
    let yr = (ym - 0.5 * scale * ph)..(ym + 0.5 * scale * ph);

    let mut chart = ChartBuilder::on(&area)
        .margin(MARGIN)
        .x_label_area_size(X_LABEL)
        .y_label_area_size(Y_LABEL)
        .build_cartesian_2d(xr, yr)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .x_label_formatter(&fmt_tick)
        .y_label_formatter(&fmt_tick)
        .axis_desc_style(font(DESC_SIZE))
        .label_style(font(TICK_SIZE))
        .light_line_style(C_GREY.mix(0.08))
        .bold_line_style(C_GREY.mix(0.25))
        .draw()
        .map_err(err)?;

    let flat = |p: &Vector3<f64>| (p[0], p[1]);
    for (c, r, rt) in &d.obstacles {
        let disc: Vec<(f64, f64)> = circle3(*c, *r, Vector3::x(), Vector3::y())
            .iter()
            .map(flat)
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(disc.clone(), C_RED.mix(0.22))))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                disc,
                C_RED.stroke_width(2),
            )))
            .map_err(err)?;
        let outer = circle3(*c, *rt, Vector3::x(), Vector3::y());
        chart
            .draw_series(DashedLineSeries::new(
                outer.iter().map(flat),
                8,
                6,
                C_RED.stroke_width(2),
            ))
            .map_err(err)?;
    }
    for body in [&d.body_start, &d.body_end] {
        chart
            .draw_series(LineSeries::new(
                body.iter().map(flat),
                C_GREY.stroke_width(4),
            ))
            .map_err(err)?;
    }
    match d.goal {
        Some(g) => {
            chart
                .draw_series(std::iter::once(Cross::new(
                    flat(&g),
                    8,
                    C_DARK.stroke_width(3),
                )))
                .map_err(err)?;
        }
        None => {
            chart
                .draw_series(DashedLineSeries::new(
                    d.reference.iter().map(flat),
                    9,
                    6,
                    C_DARK.stroke_width(2),
                ))
                .map_err(err)?;
        }
    }
    chart
        .draw_series(LineSeries::new(
            d.tip.iter().map(flat),
            C_BLUE.stroke_width(3),
        ))
        .map_err(err)?;
    if let (Some(a), Some(b)) = (d.tip.first(), d.tip.last()) {
        chart
            .draw_series(std::iter::once(Circle::new(flat(a), 6, C_GREEN.filled())))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(Circle::new(flat(b), 6, C_ORANGE.filled())))
            .map_err(err)?;
    }
    Ok(())
}
