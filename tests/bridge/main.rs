//! `sprout-bridge` and the devices behind it: the fake device of
//! `sprout_plant::bridge::fake` (end to end and seen from the device), the
//! C firmware of `examples/firmware/`, the Python plant of
//! `examples/python/`, and `docs/bridge.md` checked against the code.
//!
//! The realtime runs of every module take [`serial`] so one runs at a time
//! and timing stays realistic on 2 cores.

#[path = "../support/mod.rs"]
mod support;

mod device_view;
mod doc;
mod fake_device;
mod firmware;
mod python_plant;

use std::sync::{Mutex, MutexGuard};

static SERIAL: Mutex<()> = Mutex::new(());

/// The one realtime run of this binary at a time (a failed run's poisoned
/// lock is taken over: its guard dropped, its children are gone).
fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}
