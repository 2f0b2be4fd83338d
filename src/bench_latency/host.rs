//! The machine the bench runs on: what it is, what it takes from the
//! measured processes (steal time, kdamond) and the scheduling policy.

use serde::Serialize;

#[derive(Debug, Serialize)]
/// The machine the bench ran on: the figures mean little without it.
pub struct Machine {
    /// Online CPUs.
    pub nproc: usize,
    /// `model name` from /proc/cpuinfo.
    pub cpu_model: String,
    /// `uname -r`.
    pub kernel: String,
    /// The kernel's clock source, which sets what a `now_ns()` costs.
    pub clocksource: String,
    /// Under a hypervisor, whose steal time shows in the tails.
    pub virtualised: bool,
    /// The bench's scheduling policy (SCHED_FIFO or the default).
    pub scheduling: String,
    /// /proc/loadavg when the bench started and when it ended (the machine
    /// is shared: other work on it shows up in the tails).
    pub loadavg_start: String,
    /// /proc/loadavg when the bench ended.
    pub loadavg_end: String,
}

pub(super) fn read_trim(path: &str) -> String {
    std::fs::read_to_string(path)
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

/// CPU time the machine took from the measured processes during a test:
/// the hypervisor's steal time and the kernel's DAMON memory monitor
/// (`kdamond`, which runs for milliseconds at a time on some VMs). Where
/// the tails of a run come from, in numbers.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Interference {
    /// Steal time over all CPUs (ms, 10 ms resolution).
    pub steal_ms: f64,
    /// CPU time of kdamond threads (ms; 0 when DAMON is off).
    pub kdamond_ms: f64,
}

/// A reading of the counters behind [`Interference`].
#[derive(Debug, Clone, Copy)]
pub struct InterferenceMark {
    steal_ticks: Option<u64>,
    kdamond_ns: u64,
}

impl InterferenceMark {
    /// Host steal and kdamond CPU time so far, to subtract from a later mark.
    pub fn now() -> Self {
        let steal_ticks = std::fs::read_to_string("/proc/stat").ok().and_then(|s| {
            let line = s.lines().find(|l| l.starts_with("cpu "))?;
            // cpu user nice system idle iowait irq softirq steal …
            line.split_whitespace().nth(8)?.parse().ok()
        });
        let mut kdamond_ns = 0;
        if let Ok(dir) = std::fs::read_dir("/proc") {
            for e in dir.flatten() {
                let path = e.path();
                let is_kdamond = std::fs::read_to_string(path.join("comm"))
                    .is_ok_and(|c| c.starts_with("kdamond"));
                if is_kdamond {
                    // schedstat: time on CPU (ns), wait time, timeslices
                    kdamond_ns += std::fs::read_to_string(path.join("schedstat"))
                        .ok()
                        .and_then(|s| s.split_whitespace().next()?.parse::<u64>().ok())
                        .unwrap_or(0);
                }
            }
        }
        InterferenceMark {
            steal_ticks,
            kdamond_ns,
        }
    }

    /// What the host and kdamond took since `start`.
    pub fn since(&self, start: &InterferenceMark) -> Interference {
        // SAFETY: sysconf has no memory effects.
        let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
        let steal = match (start.steal_ticks, self.steal_ticks) {
            (Some(a), Some(b)) => b.saturating_sub(a) as f64 * 1000.0 / hz,
            _ => f64::NAN,
        };
        Interference {
            steal_ms: steal,
            kdamond_ms: self.kdamond_ns.saturating_sub(start.kdamond_ns) as f64 * 1e-6,
        }
    }
}

/// Describe this machine, with the `scheduling` the bench runs at.
pub fn machine(scheduling: String) -> Machine {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let cpu_model = cpuinfo
        .lines()
        .find_map(|l| {
            l.strip_prefix("model name")
                .and_then(|r| r.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let virtualised = cpuinfo
        .lines()
        .any(|l| l.starts_with("flags") && l.split_whitespace().any(|f| f == "hypervisor"));
    Machine {
        nproc: std::thread::available_parallelism().map_or(1, |n| n.get()),
        cpu_model,
        kernel: read_trim("/proc/sys/kernel/osrelease"),
        clocksource: read_trim("/sys/devices/system/clocksource/clocksource0/current_clocksource"),
        virtualised,
        scheduling,
        loadavg_start: read_trim("/proc/loadavg"),
        loadavg_end: String::new(),
    }
}

/// Switch this process between SCHED_FIFO 50 and SCHED_OTHER (best effort;
/// children started afterwards inherit it).
pub(super) fn set_fifo(on: bool) {
    let (policy, prio) = if on {
        (libc::SCHED_FIFO, 50)
    } else {
        (libc::SCHED_OTHER, 0)
    };
    let param = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: plain syscall on this process with a valid parameter.
    unsafe {
        libc::sched_setscheduler(0, policy, &param);
    }
}

/// Try SCHED_FIFO for this process (inherited by its children).
pub(super) fn try_sched_fifo() -> String {
    let param = libc::sched_param { sched_priority: 50 };
    // SAFETY: plain syscall on this process with a valid parameter.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        "SCHED_FIFO priority 50 (every process; busy-poll receivers at SCHED_OTHER)".into()
    } else {
        format!(
            "SCHED_OTHER (SCHED_FIFO refused: {})",
            std::io::Error::last_os_error()
        )
    }
}
