//! Operating a live system from outside: `sprout record` (every message to
//! MCAP and CSV), `sprout echo` (one topic as JSON lines) and `sprout
//! monitor` (a live terminal view) attach to a running instance as
//! listeners only — they publish nothing and claim no role, so they can
//! come and go without disturbing the loop. `sprout goal` publishes one
//! message, on the goal topic the reference reads.

pub mod echo;
pub mod goal;
pub mod monitor;
pub mod record;
