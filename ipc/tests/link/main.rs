//! Tests of the wire messages and the iceoryx2 link, one test binary:
//!
//! - [`layout`]: the pinned message layouts, flags and conversions;
//! - [`one_process`]: publishers and subscribers within this process;
//! - [`processes`]: this binary re-executed as a child process.
//!
//! Every test uses its own instance name (pid + test name + clock bits), so
//! tests run in parallel with each other and with other users of iceoryx2 on
//! the machine; nothing here deletes iceoryx2 state except through the
//! dead-node API. Multi-process tests re-execute this test binary with
//! `SPROUT_LINK_CHILD_ROLE` set, which turns the `processes::child_role`
//! test into the child; every child is killed and reaped by a guard, every
//! wait is bounded.

mod layout;
mod one_process;
mod processes;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Duration;

use nalgebra::Vector3;
use sprout_common::sections::{Shape, shape_from3};
use sprout_ipc::msg::{Instance, PlantFlags, PlantState, now_ns};

// ---------------------------------------------------------------------------
// Allocation counter (per thread) for the no-allocation test
// ---------------------------------------------------------------------------

struct CountingAlloc;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

fn count_alloc() {
    let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
}

fn allocs_on_this_thread() -> u64 {
    ALLOCS.with(|c| c.get())
}

unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_alloc();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count_alloc();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_alloc();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

// ---------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------

const CHILD_ROLE_ENV: &str = "SPROUT_LINK_CHILD_ROLE";
const CHILD_INSTANCE_ENV: &str = "SPROUT_LINK_CHILD_INSTANCE";
const CHILD_TAG: &str = "SPROUT-CHILD ";

/// A fresh instance name for one test.
fn instance(test: &str) -> Instance {
    let name = format!(
        "t{}-{}-{:x}",
        std::process::id(),
        test,
        now_ns() & 0xff_ffff
    );
    Instance::new(&name).expect("test instance name")
}

fn percentile(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i]
}

fn summary(name: &str, mut ns: Vec<u64>) -> String {
    ns.sort_unstable();
    format!(
        "{name}: n={} p50={:.1}us p99={:.1}us max={:.1}us",
        ns.len(),
        percentile(&ns, 0.5) as f64 / 1e3,
        percentile(&ns, 0.99) as f64 / 1e3,
        ns.last().copied().unwrap_or(0) as f64 / 1e3
    )
}

fn state(seq: u64, flags: PlantFlags) -> PlantState {
    let q = Vector3::new(0.1 * seq as f64, 0.2, -0.3);
    let p = Vector3::new(1.0, 2.0, seq as f64);
    PlantState::new(
        seq,
        seq as f64 * 0.001,
        1,
        &shape_from3(&q),
        &p,
        &Shape::zeros(),
        flags,
    )
}

const SHORT: Duration = Duration::from_secs(5);
