//! Simulated time on the shared `CLOCK_MONOTONIC` epoch of a realtime run.

use std::thread;
use std::time::Duration;

use sprout_ipc::msg::now_ns;

/// Simulated time since `epoch_ns` (s).
pub fn sim_now(epoch_ns: u64) -> f64 {
    sim_time_at(now_ns(), epoch_ns)
}

/// CLOCK_MONOTONIC (ns) of simulated time `t` (s, clamped to ≥ 0).
pub fn stamp_at(epoch_ns: u64, t: f64) -> u64 {
    epoch_ns + (t.max(0.0) * 1e9) as u64
}

/// Simulated time (s) at CLOCK_MONOTONIC `stamp_ns`.
pub fn sim_time_at(stamp_ns: u64, epoch_ns: u64) -> f64 {
    stamp_ns.saturating_sub(epoch_ns) as f64 * 1e-9
}

/// Sleep until simulated time `t` (s) since `epoch_ns`.
pub fn sleep_until(epoch_ns: u64, t: f64) {
    let target = stamp_at(epoch_ns, t);
    let now = now_ns();
    if target > now {
        thread::sleep(Duration::from_nanos(target - now));
    }
}

/// Let timed sleeps of this thread overrun by at most 1 µs instead of the
/// default 50 µs (no privilege needed); SCHED_FIFO threads have none anyway.
pub fn tight_timer_slack() {
    // SAFETY: prctl(PR_SET_TIMERSLACK) only changes this thread's timer slack.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1000 as libc::c_ulong, 0, 0, 0);
    }
}
