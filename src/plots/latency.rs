//! `latency.png` of `sprout bench latency`: the distributions as CDFs over a
//! logarithmic latency axis, raw transports on the left, the live run on the
//! right. Text is drawn with the figures' embedded font (`super::style`:
//! the DejaVu Sans subset of `assets/fonts/`, no system font libraries
//! needed).

use std::path::Path;

use anyhow::{Result, anyhow};
use plotters::prelude::*;

use super::style::{FONT_NAME, ensure_font};
use crate::bench_latency::{Machine, Series};

/// (latency µs, cumulative fraction) steps of a histogram.
fn cdf(s: &Series) -> Vec<(f64, f64)> {
    s.hist
        .iter_recorded()
        .map(|v| {
            (
                (v.value_iterated_to() as f64 * 1e-3).max(1e-2),
                v.quantile(),
            )
        })
        .collect()
}

fn color(i: usize) -> RGBColor {
    const C: [RGBColor; 12] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
        RGBColor(0, 0, 0),
        RGBColor(120, 60, 160),
    ];
    C[i % C.len()]
}

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    series: &[&Series],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let curves: Vec<(String, Vec<(f64, f64)>)> =
        series.iter().map(|s| (s.label.clone(), cdf(s))).collect();
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for (_, c) in &curves {
        for &(x, _) in c {
            lo = lo.min(x);
            hi = hi.max(x);
        }
    }
    if !lo.is_finite() {
        (lo, hi) = (0.1, 10.0);
    }
    let lo = 10f64.powf(lo.log10().floor());
    let hi = 10f64.powf(hi.log10().ceil()).max(lo * 10.0);
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("plot: {e:?}");
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT_NAME, 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d((lo..hi).log_scale(), 0.0..1.0)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("latency (µs, log scale)")
        .y_desc("cumulative fraction")
        .x_label_formatter(&|v| {
            if *v >= 1.0 {
                format!("{v:.0}")
            } else {
                format!("{v}")
            }
        })
        .label_style((FONT_NAME, 14))
        .draw()
        .map_err(err)?;
    for (i, (label, c)) in curves.into_iter().enumerate() {
        let col = color(i);
        chart
            .draw_series(LineSeries::new(c, col.stroke_width(2)))
            .map_err(err)?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT_NAME, 12))
        .draw()
        .map_err(err)?;
    Ok(())
}

/// Draw every series into `path` (PNG).
pub fn render(path: &Path, series: &[Series], machine: &Machine) -> Result<()> {
    ensure_font()?;
    let root = BitMapBackend::new(path, (1800, 800)).into_drawing_area();
    let err = |e: DrawingAreaErrorKind<_>| anyhow!("plot {}: {e:?}", path.display());
    root.fill(&WHITE).map_err(err)?;
    let title = format!(
        "sprout bench latency — {} × {}, kernel {}",
        machine.nproc, machine.cpu_model, machine.kernel
    );
    let root = root.titled(&title, (FONT_NAME, 24)).map_err(err)?;
    let (left, right) = root.split_horizontally(900);
    let raw: Vec<&Series> = series.iter().filter(|s| s.group != "live").collect();
    let live: Vec<&Series> = series.iter().filter(|s| s.group == "live").collect();
    panel(&left, "one-way latency, separate processes", &raw)?;
    if !live.is_empty() {
        panel(
            &right,
            "live realtime runs, default and pinned (plant 1 kHz, controller Ts)",
            &live,
        )?;
    }
    root.present().map_err(err)?;
    Ok(())
}
