//! The one clock every process stamps messages with.

/// `CLOCK_MONOTONIC` in nanoseconds.
///
/// One clock for every process on the machine (unlike `std::time::Instant`,
/// whose value cannot be sent), so `now_ns() - msg.stamp_ns` measured in the
/// receiving process is the message's latency. Monotonic, not wall time: it
/// does not jump with NTP and starts at an arbitrary point (boot).
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC is always
    // available on Linux, so the call cannot fail.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    debug_assert_eq!(rc, 0, "clock_gettime(CLOCK_MONOTONIC) failed");
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

/// Nanoseconds elapsed since a `now_ns()` stamp taken in any process on this
/// machine (0 if the stamp lies in the future, e.g. an unset stamp of 0 gives
/// the time since boot).
pub fn elapsed_since_ns(stamp_ns: u64) -> u64 {
    now_ns().saturating_sub(stamp_ns)
}

/// A random nonzero 64-bit identity for one run of a sender (std's
/// randomly keyed hasher over the process id and the clock): what tells
/// two controllers, or two goal senders, on one instance apart, since
/// their sequence numbers all start at 1.
pub fn run_identity() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u32(std::process::id());
    h.write_u64(now_ns());
    h.finish().max(1)
}
