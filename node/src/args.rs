//! The flags every Sprout process takes, and how processes keep time.

use std::time::Duration;

use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use sprout_common::Scenario;
use sprout_common::scenario::SolveMode;
use sprout_ipc::msg::{Instance, now_ns};

/// How the processes keep time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Default)]
pub enum Clock {
    /// Plant advances one period per answered state: deterministic, fast.
    #[default]
    Lockstep,
    /// Wall clock, as on hardware.
    Realtime,
}

impl Clock {
    /// The command line's spelling, for logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Clock::Lockstep => "lockstep",
            Clock::Realtime => "realtime",
        }
    }
}

/// Flags every live process takes.
#[derive(Debug, Clone, Args)]
pub struct ProcessArgs {
    /// Instance name: every service lives under `sprout/<instance>/…`, so
    /// several systems can run side by side.
    #[arg(long, default_value = "default")]
    pub instance: String,
    /// Built-in scenario name or path to a scenario .toml file.
    #[arg(long)]
    pub scenario: String,
    /// lockstep (deterministic, as fast as possible) or realtime (wall clock).
    #[arg(long, value_enum, default_value_t = Clock::Lockstep)]
    pub clock: Clock,
    /// Realtime: CLOCK_MONOTONIC (ns) of simulated time 0, shared by the
    /// three processes (the launcher passes it; default: now).
    #[arg(long)]
    pub epoch_ns: Option<u64>,
    /// Give up when a peer has been silent this long (s).
    #[arg(long, default_value_t = 10.0)]
    pub peer_timeout: f64,
    /// Override the controller horizon N (all processes must agree).
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Override the NMPC solve mode (sqp | rti).
    #[arg(long)]
    pub mode: Option<String>,
    /// Pin this process to one CPU (0-based). Plant and controller on CPUs
    /// of their own keep their busy-polls from ever sharing a core; see
    /// `sprout run --pin`.
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,
    /// Lower this process's priority (nice value, 0–19): for the processes
    /// around the loop that should never preempt it (`sprout run --pin`
    /// runs the reference at 10).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(i32).range(0..=19))]
    pub nice: Option<i32>,
    /// Run at real-time priority SCHED_FIFO N (1–99; needs root or
    /// CAP_SYS_NICE): no ordinary task, kernel threads included, can then
    /// preempt this process (`sprout run --rt` runs the controller at 50).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(i32).range(1..=99))]
    pub fifo: Option<i32>,
}

impl ProcessArgs {
    /// The scenario with overrides applied and validated.
    pub fn load_scenario(&self) -> Result<Scenario> {
        let mut s = Scenario::load(&self.scenario)?;
        if let Some(n) = self.horizon {
            s.controller.horizon = n;
        }
        if let Some(m) = &self.mode {
            s.controller.mode = parse_mode(m)?;
        }
        s.validate(&self.scenario)?;
        Ok(s)
    }

    /// `--instance`, checked.
    pub fn instance(&self) -> Result<Instance> {
        Ok(Instance::new(&self.instance)?)
    }

    /// `--peer-timeout` as a wait bound (at least 1 ms).
    pub fn timeout(&self) -> Duration {
        Duration::from_secs_f64(self.peer_timeout.max(0.001))
    }

    /// CLOCK_MONOTONIC (ns) of simulated time 0: the launcher's, so every
    /// process shares it, else now.
    pub fn epoch(&self) -> u64 {
        self.epoch_ns.unwrap_or_else(now_ns)
    }
}

/// `--mode`: the solve mode, with a hint for the clock names people mix
/// it up with.
pub fn parse_mode(m: &str) -> Result<SolveMode> {
    match m {
        "sqp" => Ok(SolveMode::Sqp),
        "rti" => Ok(SolveMode::Rti),
        clock @ ("lockstep" | "realtime") => {
            bail!("`--mode` is the solve mode (sqp | rti); the clock is `--clock {clock}`")
        }
        other => bail!("unknown solve mode `{other}` (sqp | rti)"),
    }
}
