//! The realtime sampling instant: the preparation phase before it and the
//! plant state it takes.

use std::time::{Duration, Instant};

use anyhow::Result;
use sprout_common::PlantFlags;
use sprout_ipc::msg::{PlantState, now_ns, window_at};
use sprout_node::time::{sim_now, sleep_until, stamp_at};
use sprout_node::wait::{spin_for, wait_matching};

use super::{ControllerLoop, window_problem};
use crate::StepInput;

/// How long the realtime controller busy-polls for the first state after
/// its sampling instant (a bit more than one 1 kHz plant tick).
const FRESH_SPIN: Duration = Duration::from_micros(1500);

/// How early the realtime controller wakes before its sampling instant: a
/// timer wake-up of an idle virtual CPU is now and then several hundred µs
/// late.
const PRE_WAKE: Duration = Duration::from_micros(1000);

impl ControllerLoop<'_> {
    /// The state of the next sampling instant; None when the plant is
    /// silent (nothing is published this period). The plant's last state
    /// is passed on as it is (FINAL).
    pub(super) fn next_realtime_state(&mut self) -> Result<Option<PlantState>> {
        // Wake a little before the sampling instant and busy-poll across
        // it: a timer wake-up of a virtual CPU is late by tens of µs,
        // sometimes far more, which would otherwise delay taking the
        // instant's state (or miss it and take the next tick's).
        let epoch = self.epoch;
        let t_k = self.k as f64 * self.ts;
        let instant_ns = stamp_at(epoch, t_k);
        let wake_at = t_k - PRE_WAKE.as_secs_f64();
        sleep_until(epoch, wake_at);
        self.phases.woke(stamp_at(epoch, wake_at), t_k);
        self.k += 1;
        self.prepare(t_k)?;
        self.phases.prepared();
        let newest = self.ports.states.latest()?;
        if newest.is_some_and(|s| s.has(PlantFlags::FINAL)) {
            return Ok(newest);
        }
        let candidate = self.take_state(newest, instant_ns)?;
        let t_now = sim_now(epoch);
        let ep = &mut self.episodes;
        match candidate {
            Some(s) => {
                if ep.plant_silent.set(false, t_now, String::new) {
                    // The plant came back (maybe a new one): plan afresh.
                    self.controller.reset();
                }
                Ok(Some(s))
            }
            None => {
                ep.plant_silent
                    .set(true, t_now, || "no plant state newer than 0.5·Ts".into());
                // A plant restarted after a crash is not always seen by
                // subscribers that knew the dead one: subscribe afresh once
                // a second while it is silent.
                let ports = &mut self.ports;
                if ports.resubscribed.elapsed() > Duration::from_secs(1) {
                    ports.states = self.link.subscriber::<PlantState>()?;
                    ports.resubscribed = Instant::now();
                }
                Ok(None)
            }
        }
    }

    /// Preparation phase: everything that does not need the state — the
    /// input's shared-memory slot, the newest reference window and RTI's
    /// preparation on the predicted state — before the instant `t_k`, off
    /// the state → input path.
    fn prepare(&mut self, t_k: f64) -> Result<()> {
        let inputs = self.ports.inputs;
        self.loan = Some(inputs.loan()?);
        if let Some(w) = self.ports.windows.latest()? {
            self.reference.set(w);
        }
        self.prepared = false;
        let (ts, reference) = (self.ts, &mut self.reference);
        if let Some(q) = self.q_last.filter(|_| self.rti && reference.have)
            && window_problem(&reference.window).is_none()
            && reference.ends_at() >= t_k
            && window_at(&reference.window, t_k, ts, &mut reference.points).is_ok()
        {
            self.controller.prepare(&StepInput {
                t: t_k,
                q: q + ts * self.u_prev,
                u_prev: self.u_prev,
                window: &reference.points,
            });
            self.prepared = true;
        }
        Ok(())
    }

    /// The plant publishes every tick: the first state published at or
    /// after the sampling instant (already here if this process woke late),
    /// or the newest if none comes; None when that is not new or is stale.
    fn take_state(
        &self,
        newest: Option<PlantState>,
        instant_ns: u64,
    ) -> Result<Option<PlantState>> {
        let states = &self.ports.states;
        let at_instant = |s: &PlantState| s.stamp_ns >= instant_ns || s.has(PlantFlags::FINAL);
        let newest_seq = newest.map_or(self.last_state_seq, |s| s.seq);
        let fresh = match newest.filter(at_instant) {
            Some(s) => Some(s),
            // Due within one plant tick: busy-poll for it (≤ PRE_WAKE +
            // FRESH_SPIN per Ts) instead of an event wake-up on the state →
            // controller path, then fall back to sleeping on the event.
            None => match spin_for(states, PRE_WAKE + FRESH_SPIN, at_instant)? {
                Some(s) => Some(s),
                None => {
                    wait_matching(states, Duration::from_millis(20), &|| self.refresh(), |s| {
                        s.seq > newest_seq || s.has(PlantFlags::FINAL)
                    })?
                }
            },
        };
        let (last, stale_after_ns) = (self.last_state_seq, self.stale_after_ns);
        Ok(fresh
            .or(newest)
            .filter(|s| s.seq != last && now_ns().saturating_sub(s.stamp_ns) <= stale_after_ns))
    }
}
