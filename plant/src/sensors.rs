//! Simulated lab sensors (`[plant.sensors]`): a tip tracker that captures
//! the true tip at its frame rate and delivers each frame `latency` later,
//! with Gaussian noise, lost frames and wrong blobs; a length encoder on
//! `s`. Seeded (ChaCha8), so a run is reproducible. No allocation after
//! construction: frames in flight wait in a fixed ring.

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal, StandardUniform};
use sprout_common::scenario::SensorSpec;
use sprout_common::sections::{SectionLayout, Shape, shape_body_point, shape_tip};

/// One raw measurement, stamped with its capture time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Measurement {
    /// A tip position from the tracker (m), captured at `captured` (s).
    Tip {
        /// Capture time (s, the run's clock).
        captured: f64,
        /// Measured tip position (m).
        p: Vector3<f64>,
    },
    /// The distal end of section `section` (not the last) from the
    /// tracker (m).
    Marker {
        /// Capture time (s).
        captured: f64,
        /// Which section's end (0 = the most proximal).
        section: usize,
        /// Measured position (m).
        p: Vector3<f64>,
    },
    /// The everted length from the encoder (m).
    Length {
        /// Capture time (s).
        captured: f64,
        /// Measured `s` (m).
        s: f64,
    },
}

impl Measurement {
    /// When it was captured (s).
    pub fn captured(&self) -> f64 {
        match *self {
            Measurement::Tip { captured, .. }
            | Measurement::Marker { captured, .. }
            | Measurement::Length { captured, .. } => captured,
        }
    }
}

/// Frames that may be in flight at once (a 120 Hz tracker 2 s late plus a
/// 1 kHz encoder fits many times over).
const IN_FLIGHT: usize = 4096;

/// What the sensors did, for the run's summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SensorCounts {
    /// Tip frames delivered (wrong blobs included).
    pub tip_frames: u64,
    /// Tip frames lost (dropouts).
    pub tip_lost: u64,
    /// Wrong blobs delivered.
    pub outliers: u64,
    /// Encoder readings delivered.
    pub lengths: u64,
}

/// The simulated tracker and encoder of one robot.
#[derive(Debug, Clone)]
pub struct Sensors {
    spec: SensorSpec,
    layout: SectionLayout,
    rng: ChaCha8Rng,
    /// Index of the next tracker frame (captured at k / rate) and encoder
    /// reading.
    next_frame: u64,
    next_reading: u64,
    /// The next scripted wrong blob's index (at k · outlier_every).
    next_outlier: u64,
    /// (arrival time, measurement), in arrival order.
    flight: Box<[(f64, Measurement)]>,
    head: usize,
    len: usize,
    counts: SensorCounts,
}

impl Sensors {
    /// The sensors of `spec` on a robot of `layout`; the first frame and
    /// reading are captured at t = 0.
    pub fn new(spec: &SensorSpec, layout: SectionLayout) -> Self {
        let filler = (
            0.0,
            Measurement::Length {
                captured: 0.0,
                s: 0.0,
            },
        );
        Self {
            spec: spec.clone(),
            layout,
            rng: ChaCha8Rng::seed_from_u64(spec.seed),
            next_frame: 0,
            next_reading: 0,
            next_outlier: 1,
            flight: vec![filler; IN_FLIGHT].into_boxed_slice(),
            head: 0,
            len: 0,
            counts: SensorCounts::default(),
        }
    }

    /// What was delivered and lost so far.
    pub fn counts(&self) -> SensorCounts {
        self.counts
    }

    /// The next time (s) a frame or reading is due, so a simulation can
    /// stop there.
    pub fn next_capture(&self) -> f64 {
        let frame = self.next_frame as f64 / self.spec.tracker.rate_hz;
        match &self.spec.encoder {
            Some(e) => frame.min(self.next_reading as f64 / e.rate_hz),
            None => frame,
        }
    }

    /// Capture every frame and reading due by `t` (s) from the true
    /// configuration `q` at `t` (call at least once per frame period).
    pub fn capture(&mut self, t: f64, q: &Shape) {
        let eps = 1e-9;
        let rate = self.spec.tracker.rate_hz;
        while self.next_frame as f64 / rate <= t + eps {
            self.next_frame += 1;
            let tr = &self.spec.tracker;
            let (noise, size, every, latency) =
                (tr.noise, tr.outlier_size, tr.outlier_every, tr.latency);
            let (p_lost, p_blob) = (tr.dropout_probability, tr.outlier_probability);
            let occluded = tr.dropouts.iter().any(|w| (w[0]..=w[1]).contains(&t));
            let lost = occluded || (p_lost > 0.0 && self.uniform() < p_lost);
            // Every draw is made for every frame, lost or not, so neither a
            // lost frame nor a wrong blob shifts the noise of the frames
            // after it: a run that loses frames sees the others as one
            // that does not.
            let mut p = shape_tip(&self.layout, q) + self.normal3() * noise;
            let blob = self.normal3().normalize() * size;
            let scripted = every > 0.0 && t + eps >= self.next_outlier as f64 * every;
            if scripted {
                self.next_outlier = ((t + eps) / every).floor() as u64 + 1;
            }
            let random = p_blob > 0.0 && self.uniform() < p_blob;
            let markers = if self.spec.tracker.markers {
                self.layout.sections() - 1
            } else {
                0
            };
            if lost {
                self.counts.tip_lost += 1;
                for _ in 0..markers {
                    self.normal3();
                }
                continue;
            }
            if scripted || random {
                p += blob;
                self.counts.outliers += 1;
            }
            self.counts.tip_frames += 1;
            self.send(t + latency, Measurement::Tip { captured: t, p });
            for section in 0..markers {
                let at = shape_body_point(&self.layout, q, section, 1.0);
                let p = at + self.normal3() * noise;
                self.send(
                    t + latency,
                    Measurement::Marker {
                        captured: t,
                        section,
                        p,
                    },
                );
            }
        }
        if let Some(e) = self.spec.encoder {
            while self.next_reading as f64 / e.rate_hz <= t + eps {
                self.next_reading += 1;
                let s = q[0] + self.normal() * e.noise;
                self.counts.lengths += 1;
                self.send(t + e.latency, Measurement::Length { captured: t, s });
            }
        }
    }

    /// The next measurement that has arrived by `t` (s), in arrival order.
    pub fn deliver(&mut self, t: f64) -> Option<Measurement> {
        // Each sensor's frames arrive in order, but two sensors of
        // different latency interleave: take the earliest arrival.
        let mut best = None;
        for i in 0..self.len {
            let slot = (self.head + i) % IN_FLIGHT;
            let (arrival, _) = self.flight[slot];
            if arrival <= t + 1e-9 && best.is_none_or(|(a, _)| arrival < a) {
                best = Some((arrival, i));
            }
        }
        let (_, i) = best?;
        let slot = (self.head + i) % IN_FLIGHT;
        let m = self.flight[slot].1;
        // Close the gap: move the older entries up by one.
        for j in (0..i).rev() {
            let from = (self.head + j) % IN_FLIGHT;
            let to = (self.head + j + 1) % IN_FLIGHT;
            self.flight[to] = self.flight[from];
        }
        self.head = (self.head + 1) % IN_FLIGHT;
        self.len -= 1;
        Some(m)
    }

    fn send(&mut self, arrival: f64, m: Measurement) {
        if self.len == IN_FLIGHT {
            // Far beyond any rate × latency a scenario allows: the oldest
            // frame is lost rather than the ring growing.
            self.head = (self.head + 1) % IN_FLIGHT;
            self.len -= 1;
        }
        let slot = (self.head + self.len) % IN_FLIGHT;
        self.flight[slot] = (arrival, m);
        self.len += 1;
    }

    fn uniform(&mut self) -> f64 {
        StandardUniform.sample(&mut self.rng)
    }
    fn normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }
    fn normal3(&mut self) -> Vector3<f64> {
        Vector3::new(self.normal(), self.normal(), self.normal())
    }
}
