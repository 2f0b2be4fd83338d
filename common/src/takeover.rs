//! Who commands the robot: the takeover rule for the inputs of a realtime
//! run, applied by the plant roles and by a gateway importing inputs.
//!
//! Every input names the controller run that sent it
//! (`ControlInput::controller_id`). The plant takes the inputs of one
//! controller at a time, each only if its `seq` is newer than the last
//! one taken; another controller's inputs are taken only once the current
//! one has been silent for the watchdog span (it is gone, or stalled long
//! enough that the plant is on its safe input anyway). So a replayed or
//! forged input cannot interleave with the live controller's, and a
//! restarted controller takes over as soon as the watchdog would stop the
//! robot. Pure: the caller passes the time (any clock, in seconds).

/// Why an input was not taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Dropped {
    /// From the current controller, but its `seq` is not newer than the
    /// last one taken.
    NotNewer {
        /// The last `seq` taken.
        last: u64,
    },
    /// From another controller while the current one is alive.
    OtherController {
        /// The current controller's identity.
        current: u64,
        /// How long it has been silent (s).
        silent_s: f64,
    },
}

/// What the rule made of one input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Admission {
    /// The first input of the run.
    First,
    /// The current controller's next input.
    Newer,
    /// Another controller, after the current one was silent for the span.
    Takeover {
        /// The controller replaced.
        from: u64,
        /// How long it had been silent (s).
        silent_s: f64,
    },
    /// Not taken.
    Dropped(Dropped),
}

impl Admission {
    /// Whether the input is taken.
    pub fn taken(&self) -> bool {
        !matches!(self, Admission::Dropped(_))
    }
}

#[derive(Debug, Clone, Copy)]
struct Current {
    id: u64,
    seq: u64,
    at: f64,
}

/// The rule's state over a run.
#[derive(Debug, Clone)]
pub struct InputGate {
    silence_s: f64,
    current: Option<Current>,
    /// Inputs not taken so far.
    pub dropped: u64,
}

impl InputGate {
    /// A controller silent for `silence_s` (the watchdog span) may be
    /// replaced.
    pub fn new(silence_s: f64) -> Self {
        Self {
            silence_s,
            current: None,
            dropped: 0,
        }
    }

    /// Judge the input `seq` of controller `id` arriving at sim time `t`.
    pub fn admit(&mut self, id: u64, seq: u64, t: f64) -> Admission {
        let verdict = match self.current {
            None => Admission::First,
            Some(c) if c.id == id && seq > c.seq => Admission::Newer,
            Some(c) if c.id == id => Admission::Dropped(Dropped::NotNewer { last: c.seq }),
            Some(c) => {
                let silent_s = t - c.at;
                if silent_s >= self.silence_s {
                    Admission::Takeover {
                        from: c.id,
                        silent_s,
                    }
                } else {
                    Admission::Dropped(Dropped::OtherController {
                        current: c.id,
                        silent_s,
                    })
                }
            }
        };
        if verdict.taken() {
            self.current = Some(Current { id, seq, at: t });
        } else {
            self.dropped += 1;
        }
        verdict
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_controller_is_taken_in_order_and_replays_are_dropped() {
        let mut g = InputGate::new(0.3);
        assert_eq!(g.admit(7, 1, 0.0), Admission::First);
        assert_eq!(g.admit(7, 2, 0.1), Admission::Newer);
        assert_eq!(
            g.admit(7, 2, 0.15),
            Admission::Dropped(Dropped::NotNewer { last: 2 })
        );
        assert_eq!(
            g.admit(7, 1, 0.16),
            Admission::Dropped(Dropped::NotNewer { last: 2 })
        );
        assert_eq!(g.admit(7, 3, 0.2), Admission::Newer);
        assert_eq!(g.dropped, 2);
    }

    #[test]
    fn another_controller_waits_for_the_watchdog_span() {
        let mut g = InputGate::new(0.3);
        g.admit(7, 1, 0.0);
        g.admit(7, 2, 0.1);
        // A forger with a far newer seq, while 7 is alive: dropped.
        let d = g.admit(9, 1_000, 0.2);
        assert!(
            matches!(
                d,
                Admission::Dropped(Dropped::OtherController { current: 7, .. })
            ),
            "{d:?}"
        );
        assert_eq!(g.admit(7, 3, 0.25), Admission::Newer);
        // 7 goes silent; 9 takes over at 0.25 + 0.3 and no earlier.
        assert!(!g.admit(9, 1, 0.5).taken());
        let t = g.admit(9, 2, 0.55);
        assert!(
            matches!(t, Admission::Takeover { from: 7, silent_s } if (silent_s - 0.3).abs() < 1e-12),
            "{t:?}"
        );
        // Now 7 is the other one.
        assert!(!g.admit(7, 4, 0.6).taken());
        assert_eq!(g.admit(9, 3, 0.65), Admission::Newer);
        assert_eq!(g.dropped, 3);
    }
}
