//! PNG figures of a run, in the style of the source report's figures:
//! `tip.png`, `configuration.png`, `inputs.png` and `path.png`.
//!
//! Drawn with plotters' bitmap backend. Text uses plotters' `ab_glyph`
//! backend with a subset of DejaVu Sans embedded in the binary
//! (`assets/fonts/`), so nothing (fontconfig, freetype, an installed font)
//! is needed to build or to run.
//!
//! - `style`: the font and its registration, colours, text sizes, legends
//!   and their marks;
//! - `axes`: data extents, where bound lines go, tick and value labels;
//! - `time`: the time-series figures (tip, configuration, inputs);
//! - `path` and `view3d`: the path figure with its top view, and its 3-D
//!   view;
//! - [`latency`]: `latency.png` of `sprout bench latency`, in the same font.

mod axes;
pub mod latency;
mod path;
mod style;
mod time;
mod view3d;

use std::path::{Path, PathBuf};

use anyhow::Context;
use sprout_common::Scenario;
use sprout_ipc::msg::GrowthPlan;

use self::path::path_figure;
use self::style::ensure_font;
use self::time::{configuration_figure, inputs_figure, tip_figure};
use crate::sim::Sample;

/// Pixel size of `tip.png`, `configuration.png` and `inputs.png`.
pub const TIME_PLOT_SIZE: (u32, u32) = (1200, 900);
/// Pixel size of `path.png` (3-D view and top view side by side).
pub const PATH_PLOT_SIZE: (u32, u32) = (1600, 820);
/// File names [`render_all`] writes, in order.
pub const PLOT_FILES: [&str; 4] = ["tip.png", "configuration.png", "inputs.png", "path.png"];

/// What the figures of one run draw.
#[derive(Debug, Clone, Copy)]
pub struct Figures<'a> {
    /// The run's samples.
    pub samples: &'a [Sample],
    /// Its growth-planning attempts (`path.png` draws each plan found);
    /// `sprout sim` and `sprout run` give the same ones.
    pub growth_plans: &'a [GrowthPlan],
}

/// Render every figure of a run without growth plans: [`render_run`].
pub fn render_all(
    dir: &Path,
    scenario: &Scenario,
    samples: &[Sample],
) -> anyhow::Result<Vec<PathBuf>> {
    let run = Figures {
        samples,
        growth_plans: &[],
    };
    render_run(dir, scenario, &run)
}

/// Render every figure of a run into `dir` (which must exist) and return
/// the paths written, in the order of [`PLOT_FILES`].
pub fn render_run(
    dir: &Path,
    scenario: &Scenario,
    run: &Figures<'_>,
) -> anyhow::Result<Vec<PathBuf>> {
    let samples = run.samples;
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
    wrap(
        &paths[3],
        path_figure(&paths[3], scenario, samples, run.growth_plans),
    )?;
    Ok(paths)
}
