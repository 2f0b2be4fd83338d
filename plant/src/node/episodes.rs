//! The plant's safety episodes, logged once when each begins and once when
//! it ends (never per tick or per message): waiting for the first input,
//! the watchdog's safe input, a new controller taking over, inputs the
//! takeover rule drops (`takeover`), rejected inputs, a device without a
//! current measurement.

use sprout_common::PlantFlags;
use sprout_common::sections::Shape;
use sprout_ipc::msg::ControlInput;
use sprout_node::log::{info, set_sim_time, warn};

use sprout_common::takeover::{Admission, Dropped};

/// An episode of inputs dropped by the takeover rule ends after this long
/// (s) without one.
const DROP_QUIET_S: f64 = 1.0;

/// What the loop has told the log so far.
pub(super) struct Episodes {
    watchdog_s: f64,
    /// Sim time the safe input began (watchdog), if active.
    safe_since: Option<f64>,
    device_since: Option<f64>,
    rejecting: bool,
    last_input_seq: Option<u64>,
    /// Inputs dropped by the takeover rule in the current episode, when
    /// the first and the last of them came.
    dropping: Option<(u64, f64, f64)>,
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
            dropping: None,
            input_this_tick: false,
        }
    }

    /// An input the takeover rule dropped, at sim time `t`: logged when an
    /// episode of dropped inputs begins (it ends after [`DROP_QUIET_S`]
    /// without one).
    pub(super) fn dropped(&mut self, input: &ControlInput, why: Dropped, t: f64) {
        match &mut self.dropping {
            Some((n, _, last)) => {
                *n += 1;
                *last = t;
            }
            None => {
                self.dropping = Some((1, t, t));
                match why {
                    Dropped::NotNewer { last } => warn!(
                        "dropping inputs: input seq {} of controller {:016x} is not newer than {last} (counted, one line per episode)",
                        input.seq, input.controller_id
                    ),
                    Dropped::OtherController { current, silent_s } => warn!(
                        "dropping inputs of controller {:016x}: controller {current:016x} commands the robot (silent {silent_s:.3} s; another takes over after {:.3} s of silence)",
                        input.controller_id, self.watchdog_s
                    ),
                }
            }
        }
    }

    /// An input taken at sim time `t` (how, by the takeover rule); `u` is
    /// what it commands a plant of `sections` sections (non-finite when it
    /// is for another robot).
    pub(super) fn input(
        &mut self,
        input: &ControlInput,
        how: Admission,
        u: &Shape,
        sections: usize,
        t: f64,
    ) {
        if let Some((n, since, last)) = self.dropping
            && t - last >= DROP_QUIET_S
        {
            self.dropping = None;
            info!(
                "{n} input(s) dropped over {:.3} s; none since {:.3} s (the takeover rule, input seq {} of controller {:016x} taken)",
                last - since,
                t - last,
                input.seq,
                input.controller_id
            );
        }
        match how {
            Admission::First => info!(
                "first input taken (input seq {}, controller {:016x})",
                input.seq, input.controller_id
            ),
            Admission::Takeover { from, silent_s } if self.safe_since.is_none() => info!(
                "controller {:016x} took over from {from:016x} after {silent_s:.3} s of silence (input seq {})",
                input.controller_id, input.seq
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
            let restarted = matches!(how, Admission::Takeover { .. });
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
