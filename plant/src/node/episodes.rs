//! The plant's safety episodes, logged once when each begins and once when
//! it ends (never per tick): waiting for the first input, the watchdog's
//! safe input, a new controller taking over, rejected inputs, a device
//! without a current measurement.

use sprout_common::PlantFlags;
use sprout_common::sections::Shape;
use sprout_ipc::msg::ControlInput;
use sprout_node::log::{info, set_sim_time, warn};

/// What the loop has told the log so far.
pub(super) struct Episodes {
    watchdog_s: f64,
    /// Sim time the safe input began (watchdog), if active.
    safe_since: Option<f64>,
    device_since: Option<f64>,
    rejecting: bool,
    last_input_seq: Option<u64>,
    /// An input was taken during the current tick (whose flags then still
    /// show the stale part before it).
    input_this_tick: bool,
}

impl Episodes {
    /// Logs "waiting for the first input" once.
    pub(super) fn new(watchdog_s: f64) -> Self {
        info!("waiting for the first input (safe input u = 0 until then)");
        Self {
            watchdog_s,
            safe_since: None,
            device_since: None,
            rejecting: false,
            last_input_seq: None,
            input_this_tick: false,
        }
    }

    /// An input taken at sim time `t`; `u` is what it commands a plant of
    /// `sections` sections (non-finite when it is for another robot).
    pub(super) fn input(&mut self, input: &ControlInput, u: &Shape, sections: usize, t: f64) {
        match self.last_input_seq {
            None => info!("first input taken (input seq {})", input.seq),
            // A controller restarted on the instance counts from 1 again.
            Some(last) if input.seq <= last && self.safe_since.is_none() => info!(
                "a new controller took over (input seq restarted at {} after {last})",
                input.seq
            ),
            _ => {}
        }
        let invalid = !sprout_common::valid_shape_input(u);
        if invalid && !self.rejecting {
            if input.sections() != sections {
                warn!(
                    "rejected input {} (for a robot of {} section(s), this plant has {sections}): safe input u = 0 until a valid one",
                    input.seq,
                    input.sections()
                );
            } else {
                warn!(
                    "rejected input {} (not finite): safe input u = 0 until a valid one",
                    input.seq
                );
            }
        } else if !invalid && self.rejecting {
            info!(
                "valid input again (input seq {}) at t = {t:.3} s",
                input.seq
            );
        }
        self.rejecting = invalid;
        if let Some(since) = self.safe_since.take() {
            let restarted = self.last_input_seq.is_some_and(|l| input.seq <= l);
            info!(
                "watchdog cleared after {:.3} s of safe input: {} took over (input seq {})",
                t - since,
                if restarted {
                    "a new controller"
                } else {
                    "the controller"
                },
                input.seq
            );
        }
        self.last_input_seq = Some(input.seq);
        self.input_this_tick = true;
    }

    /// The flags of the tick that ended at sim time `t`.
    pub(super) fn tick(&mut self, flags: PlantFlags, t: f64) {
        set_sim_time(t);
        let fed = std::mem::take(&mut self.input_this_tick);
        if flags.contains(PlantFlags::STALE_INPUT) && !fed && self.safe_since.is_none() {
            self.safe_since = Some(t);
            warn!(
                "watchdog: no fresh input for {:.3} s, safe input u = 0 (last input seq {})",
                self.watchdog_s,
                self.last_input_seq.unwrap_or(0)
            );
        }
    }

    /// Whether the robot (a bridge's device) has a current measurement.
    pub(super) fn device(&mut self, stale: bool, t: f64) {
        match (stale, self.device_since) {
            (true, None) => {
                self.device_since = Some(t);
                warn!("device stale: no current measurement, states flagged DEVICE_STALE, u = 0");
            }
            (false, Some(since)) => {
                self.device_since = None;
                info!("device measurement current again after {:.3} s", t - since);
            }
            _ => {}
        }
    }
}
