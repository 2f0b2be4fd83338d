//! Bounded waits for a peer's message.

use std::time::{Duration, Instant};

use anyhow::Result;
use sprout_ipc::link::Subscriber;
use sprout_ipc::msg;

use crate::sched::spin_round_for_peer;

/// Wait for a message matching `accept`, up to `timeout`.
///
/// Every few milliseconds `publishers` get `update_connections()`: iceoryx2
/// hands a late subscriber the history sample only when the publisher looks
/// at its connections, and a process blocked here publishes nothing else.
pub fn wait_matching<M: msg::Message>(
    sub: &Subscriber<M>,
    timeout: Duration,
    publishers: &dyn Fn() -> Result<()>,
    mut accept: impl FnMut(&M) -> bool,
) -> Result<Option<M>> {
    const POLL: Duration = Duration::from_millis(10);
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(m) = first_queued(sub, &mut accept)? {
            return Ok(Some(m));
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(None);
        }
        if let Some(m) = sub.wait_next(left.min(POLL))?
            && accept(&m)
        {
            return Ok(Some(m));
        }
        publishers()?;
    }
}

/// Busy-poll `sub` for a message matching `accept`, up to `limit`.
pub fn spin_for<M: msg::Message>(
    sub: &Subscriber<M>,
    limit: Duration,
    mut accept: impl FnMut(&M) -> bool,
) -> Result<Option<M>> {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(m) = first_queued(sub, &mut accept)? {
            return Ok(Some(m));
        }
        if Instant::now() >= deadline {
            return Ok(None);
        }
        spin_round_for_peer();
    }
}

/// The oldest queued message matching `accept`; the ones before it are
/// consumed, the ones after it stay queued.
fn first_queued<M: msg::Message>(
    sub: &Subscriber<M>,
    accept: &mut impl FnMut(&M) -> bool,
) -> Result<Option<M>> {
    while let Some(m) = sub.next()? {
        if accept(&m) {
            return Ok(Some(m));
        }
    }
    Ok(None)
}
