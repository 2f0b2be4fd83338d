//! Where each realtime period's time goes, from the wake-up to the input
//! sent: how late the process woke for its sampling instant, the
//! preparation phase, the wait for the instant's state, the feedback (the
//! controller's step) and the publish. One row per answered state, kept
//! in memory sized at the start (no allocation in the loop) and written as
//! CSV when the run ends (`--phases FILE`).

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};
use sprout_ipc::msg::now_ns;

/// The CSV's header; every duration in µs.
pub const HEADER: &str = "t,wake_late_us,prepare_us,wait_us,feedback_us,publish_us";

/// The phases of the periods so far.
pub(super) struct PhaseLog {
    rows: Vec<[f64; 6]>,
    /// This period's marks (CLOCK_MONOTONIC ns) and its instant (s).
    target_ns: u64,
    woke_ns: u64,
    prepared_ns: u64,
    t: f64,
}

impl PhaseLog {
    /// Room for `periods` rows; later periods are not logged.
    pub fn new(periods: usize) -> Self {
        Self {
            rows: Vec::with_capacity(periods),
            target_ns: 0,
            woke_ns: 0,
            prepared_ns: 0,
            t: 0.0,
        }
    }

    /// The process woke for the instant `t` (s); it meant to at `target_ns`.
    pub fn woke(&mut self, target_ns: u64, t: f64) {
        self.woke_ns = now_ns();
        self.target_ns = target_ns;
        self.t = t;
        self.prepared_ns = self.woke_ns;
    }

    /// The preparation phase ended.
    pub fn prepared(&mut self) {
        self.prepared_ns = now_ns();
    }

    /// The period's state was taken at `received_ns`, its input computed at
    /// `computed_ns` and sent at `published_ns`.
    pub fn answered(&mut self, received_ns: u64, computed_ns: u64, published_ns: u64) {
        if self.rows.len() == self.rows.capacity() {
            return;
        }
        let us = |a: u64, b: u64| b.saturating_sub(a) as f64 * 1e-3;
        self.rows.push([
            self.t,
            us(self.target_ns, self.woke_ns),
            us(self.woke_ns, self.prepared_ns),
            us(self.prepared_ns, received_ns),
            us(received_ns, computed_ns),
            us(computed_ns, published_ns),
        ]);
    }

    /// Write the rows to `path` (its directory created if need be).
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
        }
        let mut out = std::io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("cannot write {}", path.display()))?,
        );
        writeln!(out, "{HEADER}")?;
        for r in &self.rows {
            writeln!(
                out,
                "{:.6},{:.3},{:.3},{:.3},{:.3},{:.3}",
                r[0], r[1], r[2], r[3], r[4], r[5]
            )?;
        }
        out.flush()?;
        Ok(())
    }
}
