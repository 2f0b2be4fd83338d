//! Operating a live system from outside: `sprout record` (every message to
//! MCAP and CSV), `sprout echo` (one topic as JSON lines) and `sprout
//! monitor` (a live terminal view). Each attaches to a running instance as
//! a listener only — it publishes nothing and claims no role, so it can
//! come and go without disturbing the loop.

pub mod echo;
pub mod monitor;
pub mod record;
