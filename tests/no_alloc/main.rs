//! The control loop allocates nothing after warm-up.
//!
//! A counting `#[global_allocator]` wraps `System`. Counting is per thread
//! and only while a thread-local flag is on, so the other tests of this
//! binary (running on their own threads) cannot pollute a count. The
//! allocator is global to the test binary, so every allocation test of the
//! root package lives here:
//!
//! - [`control_loop`]: each built-in case closed through the plant;
//! - [`whole_body`]: the whole-body obstacle rows of the two-obstacle scene.
//!
//! Clarabel 0.11.1 as published allocates once per QP solve in its solve
//! timers (`InnerTimer::reset` drops and re-creates the "IP iteration"
//! sub-timer map); the workspace uses a copy patched to reset them in place
//! (`vendor/clarabel/SPROUT-PATCH.md`). Without that patch the NMPC cases
//! here fail with exactly one allocation per QP solve.
//!
//! Set `SPROUT_ALLOC_BACKTRACE=n` to print the backtraces of the first `n`
//! counted allocations of each case, and `SPROUT_ALLOC_BACKTRACE_SKIP=text`
//! to leave out those containing `text` (e.g. `start_as_current`).

mod control_loop;
mod whole_body;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ENABLED: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
    static REALLOCS: Cell<u64> = const { Cell::new(0) };
    static DEALLOCS: Cell<u64> = const { Cell::new(0) };
    /// Backtraces still to print.
    static BACKTRACES: Cell<u32> = const { Cell::new(0) };
}

/// Count one event on this thread if counting is on there; print the
/// backtrace of an allocation while `BACKTRACES` is not used up.
fn record(counter: &'static std::thread::LocalKey<Cell<u64>>, trace: bool) {
    // `try_with`: the allocator also runs while thread locals are torn down.
    if !ENABLED.try_with(Cell::get).unwrap_or(false) {
        return;
    }
    let _ = counter.try_with(|c| c.set(c.get() + 1));
    if trace && BACKTRACES.try_with(Cell::get).unwrap_or(0) > 0 {
        paused(|| {
            let bt = std::backtrace::Backtrace::force_capture().to_string();
            let skip = std::env::var("SPROUT_ALLOC_BACKTRACE_SKIP").ok();
            if !skip.is_some_and(|s| bt.contains(&s)) {
                BACKTRACES.with(|b| b.set(b.get() - 1));
                eprintln!("counted allocation:\n{bt}");
            }
        });
    }
}

/// Run `f` with counting off on this thread (for diagnostics that allocate).
fn paused(f: impl FnOnce()) {
    let was = ENABLED.with(|e| e.replace(false));
    f();
    ENABLED.with(|e| e.set(was));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        record(&ALLOCS, true);
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        record(&ALLOCS, true);
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        record(&REALLOCS, true);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        record(&DEALLOCS, false);
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocator events on this thread while counting was on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Counts {
    allocs: u64,
    reallocs: u64,
    deallocs: u64,
}

/// Run `f` with counting on (this thread only) and return its events.
fn counted<T>(f: impl FnOnce() -> T) -> (T, Counts) {
    let backtraces = std::env::var("SPROUT_ALLOC_BACKTRACE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    for c in [&ALLOCS, &REALLOCS, &DEALLOCS] {
        c.with(|c| c.set(0));
    }
    BACKTRACES.with(|b| b.set(backtraces));
    ENABLED.with(|e| e.set(true));
    let out = f();
    ENABLED.with(|e| e.set(false));
    let counts = Counts {
        allocs: ALLOCS.with(Cell::get),
        reallocs: REALLOCS.with(Cell::get),
        deallocs: DEALLOCS.with(Cell::get),
    };
    (out, counts)
}
