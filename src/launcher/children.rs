//! The three child processes: how each is started (flags, CPUs,
//! priorities), the set that kills them on drop, and their memory.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde::Serialize;

use sprout_node::Clock;

use super::RunRequest;

/// Children, killed and reaped on drop whatever happened.
pub(super) struct Children(pub(super) Vec<(&'static str, Child)>);

/// A process's resident memory (KiB) from /proc: the whole set, its
/// private anonymous part (heap and stacks: where a leak shows) and the
/// shared memory it has touched.
fn rss_kib(pid: u32) -> Option<[u64; 3]> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |key: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .and_then(|v| v.split_whitespace().next()?.parse().ok())
    };
    Some([field("VmRSS:")?, field("RssAnon:")?, field("RssShmem:")?])
}

/// A child's resident memory early in the run and near its end (KiB).
///
/// The whole set is not what a leak test should compare: iceoryx2's
/// sample pools are shared memory the kernel maps on first touch, so a
/// process's set grows while its publishers and subscribers reach pool
/// chunks they had not used yet (by up to the pools' size, more when a
/// loaded machine keeps more samples in flight). The private anonymous
/// part grows only by what the process allocates.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ResidentMemory {
    /// The child's binary name.
    pub process: &'static str,
    /// The whole resident set at 10 % of the run (after warm-up).
    pub start_kib: Option<u64>,
    /// The whole resident set at 99 % of the run (before the processes exit).
    pub end_kib: Option<u64>,
    /// Its private anonymous memory at 10 %.
    pub anon_start_kib: Option<u64>,
    /// Its private anonymous memory at 99 %.
    pub anon_end_kib: Option<u64>,
    /// The shared memory it had touched at 10 %.
    pub shmem_start_kib: Option<u64>,
    /// The shared memory it had touched at 99 %.
    pub shmem_end_kib: Option<u64>,
}

impl Children {
    pub(super) fn sample_rss(&self, into: &mut Vec<ResidentMemory>, end: bool) {
        for (name, child) in &self.0 {
            let v = rss_kib(child.id());
            let i = match into.iter().position(|m| m.process == *name) {
                Some(i) => i,
                None => {
                    into.push(ResidentMemory {
                        process: name,
                        ..Default::default()
                    });
                    into.len() - 1
                }
            };
            let m = &mut into[i];
            let [whole, anon, shmem] = v.map_or([None; 3], |a| a.map(Some));
            if end {
                (m.end_kib, m.anon_end_kib, m.shmem_end_kib) = (whole, anon, shmem);
            } else if m.start_kib.is_none() {
                (m.start_kib, m.anon_start_kib, m.shmem_start_kib) = (whole, anon, shmem);
            }
        }
    }

    /// The first child that exited with failure, if any; forgets children
    /// that exited successfully.
    pub(super) fn failed(&mut self) -> Option<String> {
        for (name, child) in &mut self.0 {
            if let Ok(Some(status)) = child.try_wait()
                && !status.success()
            {
                return Some(format!("{name} exited with {status}"));
            }
        }
        None
    }

    pub(super) fn all_exited(&mut self) -> bool {
        self.0
            .iter_mut()
            .all(|(_, c)| matches!(c.try_wait(), Ok(Some(_))))
    }

    /// Wait up to `timeout` for every child to exit; kill stragglers.
    pub(super) fn finish(&mut self, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while !self.all_exited() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        self.kill();
    }

    fn terminate(&mut self) {
        for (_, child) in &mut self.0 {
            if let Ok(None) = child.try_wait() {
                // SIGTERM first so children can leave iceoryx2 cleanly.
                unsafe {
                    libc::kill(child.id() as i32, libc::SIGTERM);
                }
            }
        }
    }

    fn kill(&mut self) {
        for (_, child) in &mut self.0 {
            if let Ok(None) = child.try_wait() {
                let _ = child.kill();
            }
            let _ = child.wait();
        }
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.terminate();
        let deadline = Instant::now() + Duration::from_millis(500);
        while !self.all_exited() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        self.kill();
    }
}

/// Niceness of the realtime recorder (an observer) and, with `--pin`, of
/// the reference (its windows are needed only by the next sampling
/// instant): both yield the cores to the control loop (no privilege needed
/// to lower one's own priority).
pub(super) const BACKGROUND_NICE: i32 = 10;

/// SCHED_FIFO priority of the controller with `--rt`.
pub const RT_PRIORITY: i32 = 50;

/// CPUs of `--pin`: the plant alone on the last, the controller on the one
/// before (with the reference and the recorder at a lower priority when
/// there are only two).
pub struct PinnedCpus {
    /// The plant's CPU (the last).
    pub plant: usize,
    /// The controller's CPU (the one before).
    pub controller: usize,
}

/// Which CPU is whose for `--pin`; fails on a machine with one CPU.
pub fn pinned_cpus() -> Result<PinnedCpus> {
    let n = std::thread::available_parallelism().map_or(1, |n| n.get());
    if n < 2 {
        anyhow::bail!("--pin needs at least 2 CPUs, this machine has {n}");
    }
    Ok(PinnedCpus {
        plant: n - 1,
        controller: n - 2,
    })
}

impl PinnedCpus {
    /// Every CPU but the plant's: for the recorder.
    pub fn all_but_plant(&self) -> Vec<usize> {
        (0..self.plant).collect()
    }
}

/// Where a realtime run's controller writes its periods' phases.
pub(super) const PHASES_CSV: &str = "controller-phases.csv";

pub(super) fn spawn(
    req: &RunRequest,
    cpus: Option<&PinnedCpus>,
    instance: &str,
    epoch: u64,
    name: &'static str,
) -> Result<Child> {
    let path = req.bin_dir.join(name);
    let mut cmd = Command::new(&path);
    cmd.arg("--instance")
        .arg(instance)
        .arg("--scenario")
        .arg(&req.scenario_arg)
        .arg("--clock")
        .arg(req.clock.as_str())
        .arg("--epoch-ns")
        .arg(epoch.to_string())
        .arg("--peer-timeout")
        .arg(req.peer_timeout.to_string());
    if let Some(n) = req.horizon {
        cmd.arg("--horizon").arg(n.to_string());
    }
    if let Some(m) = &req.solve_mode {
        cmd.arg("--mode").arg(m);
    }
    // The controller only: the pinned plant busy-polls its whole core, and
    // at SCHED_FIFO it must rest 10 % of each tick (FIFO_REST in live.rs),
    // which measured worse (tick jitter p99 80–88 µs, controller → plant
    // p99 110–130 µs) than busy-polling at SCHED_OTHER.
    if req.rt && name == "sprout-controller" {
        cmd.arg("--fifo").arg(RT_PRIORITY.to_string());
    }
    if let Some(cpus) = cpus {
        match name {
            "sprout-plant" => cmd.arg("--cpu").arg(cpus.plant.to_string()),
            "sprout-controller" => cmd.arg("--cpu").arg(cpus.controller.to_string()),
            // Off the plant's core, and never preempting the controller.
            _ => cmd
                .arg("--cpu")
                .arg(cpus.controller.to_string())
                .arg("--nice")
                .arg(BACKGROUND_NICE.to_string()),
        };
    }
    match name {
        "sprout-plant" => {
            if let Some(r) = req.plant_rate_hz {
                cmd.arg("--rate-hz").arg(r.to_string());
            }
            if req.plant_spin {
                cmd.arg("--spin");
            }
        }
        "sprout-reference" => {
            cmd.arg("--rate-hz").arg(req.reference_rate_hz.to_string());
        }
        "sprout-controller" if req.clock == Clock::Realtime => {
            cmd.arg("--phases").arg(req.out.join(PHASES_CSV));
        }
        _ => {}
    }
    // The children share this terminal with the progress bar: warnings
    // (every fault episode) unless RUST_LOG asks for more.
    if std::env::var_os("RUST_LOG").is_none() {
        cmd.env("RUST_LOG", "warn");
    }
    cmd.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit());
    cmd.spawn().with_context(|| {
        format!(
            "cannot start {} (build it with `cargo build --release`)",
            path.display()
        )
    })
}
