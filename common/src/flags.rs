//! The plant's status bits: one layout for the plant's ticks, the
//! `PlantState` message, the recorder and the summary.

/// Status bits of a plant tick and of `PlantState::flags` (a plain `u32` so
/// it fits a message).
///
/// The plant sets them; the controller, the recorder and the summary read
/// them. Unknown bits must be ignored by readers (forward compatible) and are
/// never set by this build (see [`PlantFlags::KNOWN`]). Bit 4 is reserved
/// and never set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct PlantFlags(pub u32);

impl PlantFlags {
    /// No bit set: a plant driven by the controller's input, nothing to report.
    pub const NONE: Self = Self(0);
    /// The plant is applying the safe input `u = 0` instead of a controller
    /// input (watchdog fired, no input received yet, or the last input was
    /// not finite). `u_applied` is then all zeros and `input_seq` still
    /// names the last input received (0 if none).
    pub const SAFE_INPUT: Self = Self(1 << 0);
    /// The watchdog fired: no fresh `ControlInput` arrived within the
    /// watchdog time (docs/model.md §2, default 3 controller periods). Always set
    /// together with [`Self::SAFE_INPUT`]; cleared by the next fresh input.
    pub const STALE_INPUT: Self = Self(1 << 1);
    /// No `ControlInput` has been received since the plant started (set
    /// together with [`Self::SAFE_INPUT`]). Lets a reader tell start-up from
    /// a controller that went silent.
    pub const NO_INPUT_YET: Self = Self(1 << 2);
    /// The robot realised a different input than held: the actuator limits
    /// clipped the commanded input (plus disturbance), or `s` reached the
    /// end of its range.
    pub const INPUT_SATURATED: Self = Self(1 << 3);
    /// An input disturbance `w` (noise or bias) is active in this run.
    pub const DISTURBED: Self = Self(1 << 5);
    /// The last state of the run: the plant stops publishing after it, so
    /// peers can finish cleanly instead of timing out.
    pub const FINAL: Self = Self(1 << 6);
    /// A hardware bridge lost its device (disconnected, or no valid
    /// measurement within its staleness limit): `q` and `p` are the last
    /// measured values, not current ones, and `u_applied` is zero (the device
    /// stops by the protocol's device-side watchdog; the bridge commands
    /// zero while it can). Set together with [`Self::SAFE_INPUT`]; cleared by
    /// the next valid measurement. See `docs/bridge.md`.
    pub const DEVICE_STALE: Self = Self(1 << 7);
    /// `q` and `p` are an estimate from the plant's sensors
    /// (`[plant.sensors]`: tip tracker, length encoder), not the exact
    /// configuration.
    pub const ESTIMATED: Self = Self(1 << 8);
    /// The estimate is too uncertain to act on: the newest accepted tip
    /// frame is older than the estimator's `lost_after`, or the tip's σ
    /// exceeds its `max_tip_sigma`. The controller holds `u = 0` (no
    /// growth, bending held) until it clears. Set with [`Self::ESTIMATED`].
    pub const ESTIMATE_UNCERTAIN: Self = Self(1 << 9);
    /// All bits this build knows.
    pub const KNOWN: Self = Self(
        Self::SAFE_INPUT.0
            | Self::STALE_INPUT.0
            | Self::NO_INPUT_YET.0
            | Self::INPUT_SATURATED.0
            | Self::DISTURBED.0
            | Self::FINAL.0
            | Self::DEVICE_STALE.0
            | Self::ESTIMATED.0
            | Self::ESTIMATE_UNCERTAIN.0,
    );

    /// Every known flag with its name (`SAFE_INPUT`, …), in bit order.
    pub const NAMED: [(Self, &'static str); 9] = [
        (Self::SAFE_INPUT, "SAFE_INPUT"),
        (Self::STALE_INPUT, "STALE_INPUT"),
        (Self::NO_INPUT_YET, "NO_INPUT_YET"),
        (Self::INPUT_SATURATED, "INPUT_SATURATED"),
        (Self::DISTURBED, "DISTURBED"),
        (Self::FINAL, "FINAL"),
        (Self::DEVICE_STALE, "DEVICE_STALE"),
        (Self::ESTIMATED, "ESTIMATED"),
        (Self::ESTIMATE_UNCERTAIN, "ESTIMATE_UNCERTAIN"),
    ];

    /// The names of the known flags that are set.
    pub fn names(self) -> impl Iterator<Item = &'static str> {
        Self::NAMED
            .into_iter()
            .filter(move |(f, _)| self.contains(*f))
            .map(|(_, n)| n)
    }

    /// The raw bits, as a message carries them.
    pub const fn bits(self) -> u32 {
        self.0
    }
    /// True if every bit of `other` is set.
    pub const fn contains(self, other: Self) -> bool {
        self.0 & other.0 == other.0
    }
    /// No bit set.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }
}

impl std::ops::BitOr for PlantFlags {
    type Output = Self;
    fn bitor(self, rhs: Self) -> Self {
        Self(self.0 | rhs.0)
    }
}

impl std::ops::BitOrAssign for PlantFlags {
    fn bitor_assign(&mut self, rhs: Self) {
        self.0 |= rhs.0;
    }
}
