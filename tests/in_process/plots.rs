//! The PNG figures: every file is written, decodes, has its size and shows
//! something (many colours, a fair share of non-white pixels).

use std::collections::HashSet;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::time::Duration;

use sprout::plots::{PATH_PLOT_SIZE, PLOT_FILES, TIME_PLOT_SIZE, render_all};
use sprout::{build_controller, simulate};
use sprout_common::Scenario;
use sprout_common::scenario::ControllerKind;

use crate::support::{TempDir, run_ok, tmp};

struct Decoded {
    width: u32,
    height: u32,
    colours: usize,
    non_white: f64,
}

fn decode(path: &Path) -> Decoded {
    let decoder = png::Decoder::new(File::open(path).unwrap());
    let mut reader = decoder
        .read_info()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.bit_depth, png::BitDepth::Eight, "{}", path.display());
    let channels = match info.color_type {
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        other => panic!("{}: colour type {other:?}", path.display()),
    };
    let pixels: Vec<&[u8]> = buf[..info.buffer_size()].chunks_exact(channels).collect();
    let colours: HashSet<[u8; 3]> = pixels.iter().map(|p| [p[0], p[1], p[2]]).collect();
    let non_white = pixels.iter().filter(|p| p[..3] != [255, 255, 255]).count();
    Decoded {
        width: info.width,
        height: info.height,
        colours: colours.len(),
        non_white: non_white as f64 / pixels.len() as f64,
    }
}

fn check_figures(dir: &Path, written: &[PathBuf]) {
    let expected: Vec<PathBuf> = PLOT_FILES.iter().map(|f| dir.join(f)).collect();
    assert_eq!(written, expected.as_slice());
    for path in written {
        assert!(path.is_file(), "{} missing", path.display());
        let d = decode(path);
        let size = if path.ends_with("path.png") {
            PATH_PLOT_SIZE
        } else {
            TIME_PLOT_SIZE
        };
        assert_eq!((d.width, d.height), size, "{}", path.display());
        // Lines, anti-aliased text, grid tints and fills: far more than a
        // blank or text-less picture has.
        assert!(d.colours > 50, "{}: {} colours", path.display(), d.colours);
        assert!(
            d.non_white > 0.02 && d.non_white < 0.9,
            "{}: {:.1} % non-white",
            path.display(),
            100.0 * d.non_white
        );
    }
}

fn run_and_render(scenario: &Scenario, dir_name: &str) -> (TempDir, Vec<PathBuf>) {
    let mut controller = build_controller(scenario).unwrap();
    let run = simulate(scenario, controller.as_mut());
    let dir = tmp(dir_name);
    let written = render_all(&dir, scenario, &run.samples).unwrap();
    (dir, written)
}

#[test]
fn jacobian_figures_are_drawn() {
    let scenario = Scenario::load("jacobian").unwrap();
    let (dir, written) = run_and_render(&scenario, "plots-jacobian");
    check_figures(&dir, &written);
}

#[test]
fn obstacle_figures_are_drawn_with_the_jacobian_controller() {
    let mut scenario = Scenario::load("obstacle-avoidance").unwrap();
    scenario.controller.kind = ControllerKind::Jacobian;
    assert!(!scenario.obstacles.is_empty());
    let (dir, written) = run_and_render(&scenario, "plots-obstacle");
    check_figures(&dir, &written);
}

#[test]
fn unconstrained_and_degenerate_runs_still_draw() {
    // No bounds at all, and a run of a single sample (flat data, no steps).
    let mut scenario = Scenario::load("jacobian-unconstrained").unwrap();
    let mut controller = build_controller(&scenario).unwrap();
    let run = simulate(&scenario, controller.as_mut());
    let dir = tmp("plots-unconstrained");
    let written = render_all(&dir, &scenario, &run.samples).unwrap();
    check_figures(&dir, &written);

    scenario.duration = 0.0;
    let run = simulate(&scenario, controller.as_mut());
    assert_eq!(run.samples.len(), 1);
    let dir = tmp("plots-one-sample");
    let written = render_all(&dir, &scenario, &run.samples).unwrap();
    for path in &written {
        let d = decode(path);
        assert!(d.colours > 20, "{}: {} colours", path.display(), d.colours);
    }
}

#[test]
fn sim_cli_writes_the_figures_unless_told_not_to() {
    let dir = tmp("plots-cli");
    let out = run_ok(
        &dir,
        &["sim", "jacobian", "--out", dir.to_str().unwrap()],
        Duration::from_secs(120),
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    for file in PLOT_FILES {
        let path = dir.join(file);
        assert!(path.is_file(), "{} missing", path.display());
        assert!(stdout.contains(&path.display().to_string()), "{stdout}");
    }

    let dir = tmp("plots-cli-none");
    run_ok(
        &dir,
        &[
            "sim",
            "jacobian",
            "--no-plots",
            "--out",
            dir.to_str().unwrap(),
        ],
        Duration::from_secs(120),
    );
    assert!(dir.join("trajectory.csv").is_file());
    for file in PLOT_FILES {
        assert!(
            !dir.join(file).exists(),
            "{file} written despite --no-plots"
        );
    }
}

/// A histogram of latencies (ns) spread log-uniformly over `[lo, hi]` µs.
fn latency_hist(lo_us: f64, hi_us: f64) -> hdrhistogram::Histogram<u64> {
    let mut h = hdrhistogram::Histogram::new_with_bounds(1, 60_000_000_000, 3).unwrap();
    for k in 0..2000 {
        let f = f64::from(k) / 1999.0;
        let us = lo_us * (hi_us / lo_us).powf(f * f);
        h.record((us * 1e3) as u64).unwrap();
    }
    h
}

#[test]
fn latency_figure_is_drawn() {
    use sprout::bench_latency::{Machine, Series};
    let series = vec![
        Series {
            group: "iox2",
            label: "iceoryx2 spin 64 B".to_string(),
            hist: latency_hist(0.3, 20.0),
        },
        Series {
            group: "uds",
            label: "UDS blocking 64 B".to_string(),
            hist: latency_hist(4.0, 300.0),
        },
        Series {
            group: "live",
            label: "default: state → command".to_string(),
            hist: latency_hist(10.0, 2000.0),
        },
        Series {
            group: "live",
            label: "pinned: state → command".to_string(),
            hist: latency_hist(5.0, 400.0),
        },
    ];
    let machine = Machine {
        nproc: 2,
        cpu_model: "Test CPU @ 2.00GHz".to_string(),
        kernel: "6.1.0-test".to_string(),
        clocksource: "tsc".to_string(),
        virtualised: true,
        scheduling: "other".to_string(),
        loadavg_start: String::new(),
        loadavg_end: String::new(),
    };
    let dir = tmp("plots-latency");
    let png = dir.join("latency.png");
    sprout::latency_plot::render(&png, &series, &machine).unwrap();
    let d = decode(&png);
    assert_eq!((d.width, d.height), (1800, 800));
    assert!(d.colours > 50, "{} colours", d.colours);
    assert!(
        d.non_white > 0.02 && d.non_white < 0.9,
        "{:.1} % non-white",
        100.0 * d.non_white
    );
}
