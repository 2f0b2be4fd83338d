//! The integration tests of `sprout-controller`, one test binary: the NMPC
//! through the pure API (one and several sections), the one-section numbers
//! against their recorded baseline, and, with the `node` feature, the
//! process's command line. (The allocation test has its own binary: it
//! installs a counting global allocator.)

mod n1_numbers;
mod nmpc;
#[cfg(feature = "node")]
mod process;
mod sections;
