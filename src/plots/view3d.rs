//! The 3-D panel of `path.png`: a fixed oblique view, z up, obstacles as
//! shaded wire spheres.

use std::f64::consts::PI;
use std::ops::Range;

use nalgebra::Vector3;
use plotters::coord::ranged3d::Cartesian3d;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::axes::fmt_tick;
use super::path::{PathData, circle3, draw_bodies, draw_tip_marks};
use super::style::{Area, C_GREY, C_RED, CAPTION_SIZE, DESC_SIZE, TICK_SIZE, err, font};

/// View angles of the 3-D panel (rad).
const YAW: f64 = 0.65;
const PITCH: f64 = 0.35;

/// A 3-D chart over world (x, z, −y) on a bitmap.
type Chart3d<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian3d<RangedCoordf64, RangedCoordf64, RangedCoordf64>,
>;

/// plotters' 3-D Y axis is vertical: draw (x, z, −y) so z is up and the
/// frame stays right-handed (plotters' Z axis points toward the viewer at
/// yaw 0, so world y is −Z).
fn to(p: &Vector3<f64>) -> (f64, f64, f64) {
    (p[0], p[2], -p[1])
}

pub(super) fn draw_3d(area: &Area, d: &PathData) -> anyhow::Result<()> {
    let [rx, ry, rz] = view_ranges(d);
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
    draw_axes(&mut chart, &rx, &ry, &rz)?;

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
        draw_obstacle(&mut chart, *c, *r, *rt, right, up)?;
    }
    draw_bodies(&mut chart, d, to, right, up)?;
    draw_tip_marks(&mut chart, d, to)
}

/// The world ranges of x, y, z: one common span for all three axes (true
/// proportions, round spheres) unless that would flatten one axis to under
/// a third.
fn view_ranges(d: &PathData) -> [Range<f64>; 3] {
    let ext: [(f64, f64); 3] = std::array::from_fn(|i| d.extent(i));
    let max_span = ext
        .iter()
        .map(|(lo, hi)| hi - lo)
        .fold(0.0, f64::max)
        .max(1e-3);
    let cubic = is_cubic(&ext);
    ext.map(|(lo, hi)| {
        let span = if cubic {
            max_span
        } else {
            (hi - lo).max(max_span / 3.0)
        };
        let mid = 0.5 * (lo + hi);
        let half = 0.5 * span * 1.05;
        (mid - half)..(mid + half)
    })
}

/// Grid, ticks and the axis names.
fn draw_axes(
    chart: &mut Chart3d,
    rx: &Range<f64>,
    ry: &Range<f64>,
    rz: &Range<f64>,
) -> anyhow::Result<()> {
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
    Ok(())
}

/// A shaded wire sphere of radius `r` with its outline in the view plane
/// (`right`, `up`), and the dashed outline of `rt` (r + tip radius).
fn draw_obstacle(
    chart: &mut Chart3d,
    c: Vector3<f64>,
    r: f64,
    rt: f64,
    right: Vector3<f64>,
    up: Vector3<f64>,
) -> anyhow::Result<()> {
    let (ex, ey, ez) = (Vector3::x(), Vector3::y(), Vector3::z());
    let outline = circle3(c, r, right, up);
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
        circle3(c, r, ex * a.cos() + ey * a.sin(), ez)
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
    let outer = circle3(c, rt, right, up);
    chart
        .draw_series(DashedLineSeries::new(
            outer.iter().map(to),
            8,
            6,
            C_RED.stroke_width(2),
        ))
        .map_err(err)?;
    Ok(())
}

/// Whether one common span for all axes keeps each at least a third full.
fn is_cubic(ext: &[(f64, f64); 3]) -> bool {
    let spans: Vec<f64> = ext.iter().map(|(lo, hi)| hi - lo).collect();
    let max = spans.iter().copied().fold(0.0, f64::max);
    let min = spans.iter().copied().fold(f64::INFINITY, f64::min);
    max <= 3.0 * min.max(1e-9)
}
