//! The time-series figures: `tip.png`, `configuration.png` and
//! `inputs.png`, each three stacked panels over a shared time axis with a
//! legend column on the right.

use std::ops::Range;
use std::path::Path;

use plotters::prelude::*;
use sprout_common::Scenario;
use sprout_common::sections::{SectionLayout, Shape};

use super::TIME_PLOT_SIZE;
use super::axes::{BoundPlace, extent, fmt_tick, fmt_value, padded, y_extent};
use super::style::{
    AXIS_COLOURS, Area, C_DARK, C_GREY, C_RED, DESC_SIZE, Mark, TICK_SIZE, TITLE_SIZE, err, font,
    legend_column, shaped,
};
use crate::sim::Sample;

/// Width of the legend column right of each time-series panel.
const LEGEND_W: u32 = 250;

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
    /// Legend name of the bounds ("bounds"; "θ bounds" on a section panel
    /// of a multi-section robot, whose φ is drawn without them).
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

    bound_legend(panel, &bounds, &places, &mut entries);
    legend_column(legend, (4, 26), &entries)
}

/// The legend entries of a panel's bounds: their values, a note when one
/// lies off the scale, "no bounds" when constraints are off.
fn bound_legend(
    panel: &Panel,
    bounds: &[f64; 2],
    places: &[Option<BoundPlace>; 2],
    entries: &mut Vec<(String, Mark)>,
) {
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

pub(super) fn tip_figure(
    path: &Path,
    scenario: &Scenario,
    samples: &[Sample],
) -> anyhow::Result<()> {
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

/// The panels of `configuration.png` / `inputs.png`: for one section the
/// three panels s, θ, φ (each with its bounds); for n sections a panel for
/// s and one per section with its θ_i and φ_i (and θ_i's bounds).
/// `value(sample, i)` is entry i of q or u, or `None` where there is none.
#[allow(clippy::too_many_arguments)]
fn dof_panels(
    scenario: &Scenario,
    samples: &[Sample],
    names: [&str; 3],
    units: [&'static str; 3],
    bounds: (&Shape, &Shape),
    held_over: Option<f64>,
    label: &dyn Fn(&str) -> String,
    value: &dyn Fn(&Sample, usize) -> Option<f64>,
) -> Vec<Panel> {
    let layout = scenario.layout();
    let points = |i: usize| -> Vec<(f64, f64)> {
        match held_over {
            // Zero-order hold: u_k over [t_k, t_k + Ts).
            Some(ts) => samples
                .iter()
                .filter_map(|s| value(s, i).map(|v| [(s.t, v), (s.t + ts, v)]))
                .flatten()
                .collect(),
            None => samples
                .iter()
                .filter_map(|s| value(s, i).map(|v| (s.t, v)))
                .collect(),
        }
    };
    let trace = |i: usize, name: String, colour: RGBColor| Trace {
        label: label(&name),
        points: points(i),
        colour,
        dashed: false,
    };
    if layout.sections() == 1 {
        return (0..3)
            .map(|i| Panel {
                y_desc: format!("{} ({})", names[i], units[i]),
                traces: vec![trace(i, names[i].to_string(), AXIS_COLOURS[i])],
                bounds: Some([bounds.0[i], bounds.1[i]]),
                bound_name: "bounds",
                unit: units[i],
            })
            .collect();
    }
    let mut panels = vec![Panel {
        y_desc: format!("{} ({})", names[0], units[0]),
        traces: vec![trace(0, names[0].to_string(), AXIS_COLOURS[0])],
        bounds: Some([bounds.0[0], bounds.1[0]]),
        bound_name: "bounds",
        unit: units[0],
    }];
    for k in 0..layout.sections() {
        let (it, ip) = (SectionLayout::theta_index(k), SectionLayout::phi_index(k));
        let n = k + 1;
        panels.push(Panel {
            y_desc: format!("section {n}: {}, {} ({})", names[1], names[2], units[1]),
            traces: vec![
                trace(it, format!("{}{}", names[1], subscript(n)), AXIS_COLOURS[1]),
                trace(ip, format!("{}{}", names[2], subscript(n)), AXIS_COLOURS[2]),
            ],
            bounds: Some([bounds.0[it], bounds.1[it]]),
            bound_name: "θ bounds",
            unit: units[1],
        });
    }
    panels
}

/// `n` as Unicode subscript digits.
fn subscript(n: usize) -> String {
    n.to_string()
        .chars()
        .map(|c| char::from_u32(0x2080 + c.to_digit(10).unwrap_or(0)).unwrap_or(c))
        .collect()
}

pub(super) fn configuration_figure(
    path: &Path,
    scenario: &Scenario,
    samples: &[Sample],
) -> anyhow::Result<()> {
    let b = scenario.shape_bounds();
    let panels = dof_panels(
        scenario,
        samples,
        ["s", "θ", "φ"],
        ["m", "rad", "rad"],
        (&b.q_min, &b.q_max),
        None,
        &|name| name.to_string(),
        &|s, i| Some(s.q[i]),
    );
    let title = if scenario.layout().sections() == 1 {
        format!("{}: configuration q = [s, θ, φ]", scenario.name)
    } else {
        format!(
            "{}: configuration q = [s, θ₁, φ₁, …, θ{n}, φ{n}]",
            scenario.name,
            n = subscript(scenario.layout().sections())
        )
    };
    time_figure(path, &title, t_end(scenario, samples), &panels)
}

pub(super) fn inputs_figure(
    path: &Path,
    scenario: &Scenario,
    samples: &[Sample],
) -> anyhow::Result<()> {
    let b = scenario.shape_bounds();
    let panels = dof_panels(
        scenario,
        samples,
        ["ṡ", "θ\u{307}", "φ\u{307}"],
        ["m/s", "rad/s", "rad/s"],
        (&b.u_min, &b.u_max),
        Some(scenario.ts),
        &|name| format!("{name} (held over Tₛ)"),
        &|s, i| s.step.as_ref().map(|step| step.u[i]),
    );
    let title = format!(
        "{}: inputs u = [ṡ, θ\u{307}, φ\u{307}] (zero-order hold)",
        scenario.name
    );
    time_figure(path, &title, t_end(scenario, samples), &panels)
}
