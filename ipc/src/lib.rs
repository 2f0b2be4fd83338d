//! Sprout's wire: the messages the processes exchange ([`msg`]: fixed-size
//! `#[repr(C)]` types with pinned layouts, their service names, the shared
//! monotonic clock) and the thin iceoryx2 wrapper every process uses
//! ([`link`]). The only crate that names iceoryx2; the math crates never
//! depend on it.

#![warn(missing_docs)]

pub mod link;
pub mod msg;
