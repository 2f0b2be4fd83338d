//! `path.png`: the tip path, reference, growth plans, robot body and
//! obstacles, as a 3-D view ([`super::view3d`]) beside a top view, over one
//! legend row.

use std::f64::consts::PI;
use std::path::Path;

use nalgebra::Vector3;
use plotters::prelude::*;
use sprout_common::Scenario;
use sprout_common::sections::{self, SectionLayout, Shape};
use sprout_ipc::msg::{GrowthPlan, PlannerStatus};

use super::PATH_PLOT_SIZE;
use super::axes::{extent, fmt_tick, fmt_value};
use super::style::{
    Area, C_BLUE, C_DARK, C_GREEN, C_GREY, C_MAGENTA, C_ORANGE, C_PURPLE, C_RED, CAPTION_SIZE,
    DESC_SIZE, Mark, SECTION_COLOURS, TICK_SIZE, TITLE_SIZE, err, font, legend_row,
};
use super::view3d::draw_3d;
use crate::sim::Sample;

/// Points of a circle of radius `r` about `c` in the plane spanned by the
/// unit vectors `a`, `b`.
pub(super) fn circle3(
    c: Vector3<f64>,
    r: f64,
    a: Vector3<f64>,
    b: Vector3<f64>,
) -> Vec<Vector3<f64>> {
    (0..=72)
        .map(|k| {
            let t = 2.0 * PI * k as f64 / 72.0;
            c + r * (t.cos() * a + t.sin() * b)
        })
        .collect()
}

/// The backbone of each section of configuration `q` (base at the
/// origin), 41 points per section.
fn backbones(layout: &SectionLayout, q: &Shape) -> Vec<Vec<Vector3<f64>>> {
    crate::recording::scene::section_backbones(layout, q, 40)
}

/// Everything the path figure draws, in metres.
pub(super) struct PathData {
    pub(super) tip: Vec<Vector3<f64>>,
    pub(super) reference: Vec<Vector3<f64>>,
    /// The reference is one point (a goal) rather than a path.
    pub(super) goal: Option<Vector3<f64>>,
    /// The robot at start and end, one centreline per section (base to
    /// tip), each drawn in its section's colour.
    pub(super) body_start: Vec<Vec<Vector3<f64>>>,
    pub(super) body_end: Vec<Vec<Vector3<f64>>>,
    /// `(centre, r, r + tip radius)`.
    pub(super) obstacles: Vec<(Vector3<f64>, f64, f64)>,
    /// Per obstacle, the body centreline at the sample of its smallest
    /// dense body clearance (docs/model.md §6), drawn as a tube of `body_radius`.
    pub(super) near_bodies: Vec<Vec<Vector3<f64>>>,
    pub(super) body_radius: f64,
    /// The tip path of every growth plan found, in the order made (from
    /// the tip where it was made to the goal).
    pub(super) growth: Vec<Vec<Vector3<f64>>>,
    /// Failed planning attempts.
    pub(super) growth_failures: usize,
}

/// Cross-sections of the body tube along a centreline: circles of radius
/// `r` in the plane spanned by `a` and `b`, at every other backbone point.
fn tube_rings(
    centreline: &[Vector3<f64>],
    r: f64,
    a: Vector3<f64>,
    b: Vector3<f64>,
) -> Vec<Vec<Vector3<f64>>> {
    centreline
        .iter()
        .step_by(2)
        .map(|p| circle3(*p, r, a, b))
        .collect()
}

impl PathData {
    fn new(scenario: &Scenario, samples: &[Sample], growth_plans: &[GrowthPlan]) -> Self {
        let tip: Vec<_> = samples.iter().map(|s| s.p).collect();
        let reference: Vec<_> = samples.iter().map(|s| s.p_ref).collect();
        let goal = match (reference.first(), reference.last()) {
            (Some(a), Some(_)) if reference.iter().all(|r| (r - a).norm() < 1e-9) => Some(*a),
            _ => None,
        };
        let layout = scenario.layout();
        let q0 = samples.first().map_or(scenario.initial_shape(), |s| s.q);
        let q1 = samples.last().map_or(q0, |s| s.q);
        let body_radius = scenario.body_radius();
        let near_bodies = scenario
            .obstacles
            .iter()
            .filter_map(|o| {
                samples
                    .iter()
                    .map(|s| {
                        let c = sections::shape_body_clearance(
                            &layout,
                            &s.q,
                            std::slice::from_ref(o),
                            body_radius,
                            scenario.tip_radius,
                        );
                        (c.unwrap_or(f64::INFINITY), s.q)
                    })
                    .min_by(|a, b| a.0.total_cmp(&b.0))
                    .map(|(_, q)| backbones(&layout, &q).concat())
            })
            .collect();
        Self {
            tip,
            reference,
            goal,
            body_start: backbones(&layout, &q0),
            body_end: backbones(&layout, &q1),
            obstacles: scenario
                .obstacles
                .iter()
                .map(|o| (o.center_vector(), o.radius, o.radius + scenario.tip_radius))
                .collect(),
            near_bodies,
            body_radius,
            growth: growth_plans
                .iter()
                .filter(|m| m.status() == PlannerStatus::Found && m.points() > 0)
                .map(|m| m.tips().collect())
                .collect(),
            growth_failures: growth_plans
                .iter()
                .filter(|m| m.status() != PlannerStatus::Found)
                .count(),
        }
    }

    /// Extent of axis `i` over everything drawn.
    pub(super) fn extent(&self, i: usize) -> (f64, f64) {
        let pts = self
            .tip
            .iter()
            .chain(&self.reference)
            .chain(self.growth.iter().flatten())
            .chain(self.body_start.iter().flatten())
            .chain(self.body_end.iter().flatten())
            .map(|p| p[i]);
        let obs = self
            .obstacles
            .iter()
            .flat_map(|(c, _, r)| [c[i] - r, c[i] + r]);
        extent(pts.chain(obs).chain([0.0])).unwrap_or((-1.0, 1.0))
    }
}

pub(super) fn path_figure(
    path: &Path,
    scenario: &Scenario,
    samples: &[Sample],
    growth_plans: &[GrowthPlan],
) -> anyhow::Result<()> {
    let data = PathData::new(scenario, samples, growth_plans);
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
    ];
    if !data.growth.is_empty() || data.growth_failures > 0 {
        let n = data.growth.len();
        let mut label = format!("growth plan{}", if n == 1 { "" } else { "s" });
        if n != 1 || data.growth_failures > 0 {
            label.push_str(&format!(" ({n} made"));
            if data.growth_failures > 0 {
                label.push_str(&format!(", {} failed", data.growth_failures));
            }
            label.push(')');
        }
        entries.push((label, Mark::Dashed(C_MAGENTA, 3)));
    }
    if data.body_start.len() == 1 {
        entries.push(("robot at start / end".to_string(), Mark::Line(C_GREY, 4)));
    } else {
        for (i, colour) in SECTION_COLOURS
            .iter()
            .enumerate()
            .take(data.body_start.len())
        {
            entries.push((format!("section {}", i + 1), Mark::Line(*colour, 4)));
        }
    }
    if !data.obstacles.is_empty() {
        entries.push(("obstacle (radius r)".to_string(), Mark::Disc(C_RED)));
        entries.push((
            format!("r + tip radius ({} m)", fmt_value(scenario.tip_radius)),
            Mark::Dashed(C_RED, 2),
        ));
        entries.push((
            format!("body nearest ({})", scenario.avoid.name()),
            Mark::Line(C_PURPLE, 2),
        ));
    }
    legend_row(&legend, &entries)?;
    root.present().map_err(err)?;
    Ok(())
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
    draw_bodies(&mut chart, d, flat, Vector3::x(), Vector3::y())?;
    draw_tip_marks(&mut chart, d, flat)
}

/// The goal (a cross) or else the reference (dashed), the tip's path, the
/// growth plans (dashed) and the tip's first and last point: the same marks
/// in the top view and the 3-D view,
/// `to` mapping a world point into the chart's coordinates.
pub(super) fn draw_tip_marks<'a, DB, CT, C>(
    chart: &mut ChartContext<'a, DB, CT>,
    d: &PathData,
    to: impl Fn(&Vector3<f64>) -> C,
) -> anyhow::Result<()>
where
    DB: DrawingBackend + 'a,
    CT: CoordTranslate<From = C>,
    C: Clone + 'static,
{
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
                    d.reference.iter().map(&to),
                    9,
                    6,
                    C_DARK.stroke_width(2),
                ))
                .map_err(err)?;
        }
    }
    chart
        .draw_series(LineSeries::new(
            d.tip.iter().map(&to),
            C_BLUE.stroke_width(3),
        ))
        .map_err(err)?;
    // Growth plans over the tip path (which follows them closely): earlier
    // (replaced) plans faint, the last one full.
    let plans = d.growth.len();
    for (i, plan) in d.growth.iter().enumerate() {
        let colour = if i + 1 == plans {
            C_MAGENTA.mix(1.0)
        } else {
            C_MAGENTA.mix(0.35)
        };
        chart
            .draw_series(DashedLineSeries::new(
                plan.iter().map(&to),
                10,
                5,
                colour.stroke_width(2),
            ))
            .map_err(err)?;
    }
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

/// The robot at start and end, one line per section in its colour, and
/// each obstacle's nearest body as a tube of rings in the plane of `a`,
/// `b`: the same in the top view and the 3-D view.
pub(super) fn draw_bodies<'a, DB, CT, C>(
    chart: &mut ChartContext<'a, DB, CT>,
    d: &PathData,
    to: impl Fn(&Vector3<f64>) -> C,
    a: Vector3<f64>,
    b: Vector3<f64>,
) -> anyhow::Result<()>
where
    DB: DrawingBackend + 'a,
    CT: CoordTranslate<From = C>,
    C: Clone + 'static,
{
    for body in [&d.body_start, &d.body_end] {
        for (section, colour) in body.iter().zip(SECTION_COLOURS) {
            chart
                .draw_series(LineSeries::new(
                    section.iter().map(&to),
                    colour.stroke_width(4),
                ))
                .map_err(err)?;
        }
    }
    for body in &d.near_bodies {
        for ring in tube_rings(body, d.body_radius, a, b) {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    ring.iter().map(&to).collect::<Vec<_>>(),
                    C_PURPLE.mix(0.45).stroke_width(1),
                )))
                .map_err(err)?;
        }
        chart
            .draw_series(LineSeries::new(
                body.iter().map(&to),
                C_PURPLE.stroke_width(2),
            ))
            .map_err(err)?;
    }
    Ok(())
}
