//! What crosses the network: one zenoh sample per message, a small header
//! and the message's pinned `#[repr(C)]` bytes.
//!
//! ```text
//! offset size  field
//!      0    4  magic  b"SPGW"
//!      4    2  header version (1), little-endian
//!      6    2  length n of the type name
//!      8    4  size of the message (bytes)
//!     12    4  alignment of the message
//!     16    8  age (ns) of the message when the sending gateway sent it
//!     24    8  CLOCK_REALTIME (ns since 1970) when it was sent
//!     32    n  type name, UTF-8 (e.g. `sprout::PlantState2`)
//!   32+n size  the message bytes, native (little-endian) layout
//! ```
//!
//! The receiving gateway compares name, size and alignment with its own
//! build's type and refuses a mismatch with the link's own
//! [`LinkError::LayoutMismatch`] message, the one a local peer gets from
//! iceoryx2.

use serde_json::{Value, json};
use sprout_ipc::link::LinkError;
use sprout_ipc::msg::{
    self, ControlInput, Goal, GrowthPlan, Message, PlantFlags, PlantState, PredictedPath,
    ReferenceWindow, StateEstimate,
};

/// First bytes of every sample: what is not a gateway sample is refused.
pub const MAGIC: [u8; 4] = *b"SPGW";
/// Version of this header; another version is refused.
pub const VERSION: u16 = 1;
/// Bytes before the type name.
pub const FIXED_HEADER: usize = 32;

/// A message type the gateway forwards.
///
/// # Safety
/// Every bit pattern of `size_of::<Self>()` bytes must be a valid value
/// (only integers, floats and arrays of them), so a received byte string of
/// the right size can be read as `Self`.
pub unsafe trait Wire: Message {
    /// The message as JSON, for the `--json` mirror.
    fn to_json(&self) -> Value;
    /// Move the `CLOCK_MONOTONIC` fields other than `stamp_ns` by
    /// `offset_ns` into the receiving machine's clock (0 = "none" stays 0).
    fn shift_clock(&mut self, offset_ns: i128);
    /// `CLOCK_MONOTONIC` (ns) the message's information dates from, by
    /// which the watchdog rule ages inputs: an input is as old as the state
    /// it answers, so an answer published late, or replayed from the
    /// controller's history to a gateway that has just (re)started, is no
    /// fresher than that state.
    fn information_stamp_ns(&self) -> u64 {
        self.stamp_ns()
    }
    /// `(controller_id, seq)` of a message the takeover rule judges (an
    /// input); `None` for every other topic.
    fn command_source(&self) -> Option<(u64, u64)> {
        None
    }
}

fn shift(v: &mut u64, offset_ns: i128) {
    if *v != 0 {
        *v = (*v as i128 + offset_ns).clamp(1, u64::MAX as i128) as u64;
    }
}

/// The names of the known bits set in `f` (`["SAFE_INPUT", "STALE_INPUT"]`).
pub fn flag_names(f: PlantFlags) -> Vec<&'static str> {
    [
        (PlantFlags::SAFE_INPUT, "SAFE_INPUT"),
        (PlantFlags::STALE_INPUT, "STALE_INPUT"),
        (PlantFlags::NO_INPUT_YET, "NO_INPUT_YET"),
        (PlantFlags::INPUT_SATURATED, "INPUT_SATURATED"),
        (PlantFlags::DISTURBED, "DISTURBED"),
        (PlantFlags::FINAL, "FINAL"),
        (PlantFlags::DEVICE_STALE, "DEVICE_STALE"),
    ]
    .into_iter()
    .filter(|(bit, _)| f.contains(*bit))
    .map(|(_, name)| name)
    .collect()
}

// SAFETY: u64, f64, u32 fields and arrays of them only (pinned in sprout-ipc).
unsafe impl Wire for PlantState {
    fn to_json(&self) -> Value {
        json!({
            "seq": self.seq,
            "stamp_ns": self.stamp_ns,
            "sim_time": self.sim_time,
            "sections": self.sections,
            "q": &self.q[..self.dof()],
            "p": self.p,
            "u_applied": &self.u_applied[..self.dof()],
            "input_seq": self.input_seq,
            "input_received_ns": self.input_received_ns,
            "flags": self.flags,
            "flag_names": flag_names(self.flags()),
        })
    }
    fn shift_clock(&mut self, offset_ns: i128) {
        shift(&mut self.input_received_ns, offset_ns);
    }
}

// SAFETY: as above.
unsafe impl Wire for ControlInput {
    fn to_json(&self) -> Value {
        json!({
            "seq": self.seq,
            "stamp_ns": self.stamp_ns,
            "state_seq": self.state_seq,
            "state_stamp_ns": self.state_stamp_ns,
            "state_received_ns": self.state_received_ns,
            "sim_time": self.sim_time,
            "sections": self.sections,
            "u": &self.u[..(2 * self.sections() + 1).min(self.u.len())],
            "solve_time_us": self.solve_time_us,
            // NaN is not JSON: null when not computed.
            "kkt_residual": self.kkt_residual.is_finite().then_some(self.kkt_residual),
            "status": self.status,
            "sqp_iterations": self.sqp_iterations,
            "qp_iterations": self.qp_iterations,
            "controller_id": format!("{:016x}", self.controller_id),
        })
    }
    fn shift_clock(&mut self, offset_ns: i128) {
        shift(&mut self.state_stamp_ns, offset_ns);
        shift(&mut self.state_received_ns, offset_ns);
    }
    fn command_source(&self) -> Option<(u64, u64)> {
        Some((self.controller_id, self.seq))
    }
    fn information_stamp_ns(&self) -> u64 {
        match self.state_stamp_ns {
            0 => self.stamp_ns,
            s => s.min(self.stamp_ns),
        }
    }
}

// SAFETY: as above.
unsafe impl Wire for PredictedPath {
    fn to_json(&self) -> Value {
        json!({
            "seq": self.seq,
            "stamp_ns": self.stamp_ns,
            "state_seq": self.state_seq,
            "sim_time": self.sim_time,
            "dt": self.dt,
            "len": self.len,
            "tips": &self.tips[..(self.len as usize).min(self.tips.len())],
        })
    }
    fn shift_clock(&mut self, _offset_ns: i128) {}
}

// SAFETY: as above (the status and reason are plain integers and bytes;
// readers decode them and tolerate unknown codes).
unsafe impl Wire for GrowthPlan {
    fn to_json(&self) -> Value {
        let n = self.points();
        json!({
            "seq": self.seq,
            "stamp_ns": self.stamp_ns,
            "window_seq": self.window_seq,
            "made_at": self.made_at,
            "planning_time": self.planning_time,
            "duration": self.duration,
            "status": self.status().name(),
            "detail": self.detail,
            "reason": self.reason(),
            "len": self.len,
            "times": &self.times[..n],
            "tips": &self.tips[..n],
        })
    }
    fn shift_clock(&mut self, _offset_ns: i128) {}
}

// SAFETY: as above.
unsafe impl Wire for StateEstimate {
    fn to_json(&self) -> Value {
        let dof = (2 * self.sections as usize + 1).min(self.q_true.len());
        // NaN is not JSON: no truth is null.
        let truth = self.truth().map(|q| q.as_slice()[..dof].to_vec());
        json!({
            "seq": self.seq,
            "stamp_ns": self.stamp_ns,
            "sim_time": self.sim_time,
            "sections": self.sections,
            "q_true": truth,
            "covariance": &self.covariance[..],
            "tip_sigma": self.tip_sigma,
            "fix_age": self.fix_age,
            "tips_fused": self.tips_fused,
            "lengths_fused": self.lengths_fused,
            "rejected": self.rejected,
            "dropped": self.dropped,
        })
    }
    fn shift_clock(&mut self, _offset_ns: i128) {}
}

// SAFETY: as above.
unsafe impl Wire for Goal {
    fn to_json(&self) -> Value {
        json!({
            "seq": self.seq,
            "stamp_ns": self.stamp_ns,
            "position": self.position,
            "sender_id": self.sender_id,
        })
    }
    fn shift_clock(&mut self, _offset_ns: i128) {}
}

// SAFETY: as above.
unsafe impl Wire for ReferenceWindow {
    fn to_json(&self) -> Value {
        json!({
            "seq": self.seq,
            "stamp_ns": self.stamp_ns,
            "t0": self.t0,
            "dt": self.dt,
            "len": self.len,
            "samples": &self.samples[..self.len()],
        })
    }
    fn shift_clock(&mut self, _offset_ns: i128) {}
}

/// The header fields of a received sample.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header<'a> {
    /// The iceoryx2 type name of the payload.
    pub type_name: &'a str,
    /// Payload size (bytes), checked against the local type.
    pub size: usize,
    /// Payload alignment, checked against the local type.
    pub align: usize,
    /// Age of the message when it was sent (ns).
    pub age_ns: u64,
    /// `CLOCK_REALTIME` (ns since 1970) when it was sent.
    pub sent_unix_ns: u64,
}

/// Why a received sample was refused.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// Not a gateway sample of this version.
    #[error("malformed gateway sample on {key}: {why}")]
    Malformed {
        /// The zenoh key it came on.
        key: String,
        /// What is wrong with it.
        why: &'static str,
    },
    /// Another message layout: the link's own `LayoutMismatch` message.
    #[error(transparent)]
    Layout(#[from] LinkError),
}

/// `CLOCK_REALTIME` in ns since 1970 (0 if the clock is before 1970).
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Header + bytes of `m`, into `out` (cleared first; reused, so a steady
/// stream does not allocate once `out` has grown).
pub fn encode<M: Wire>(m: &M, age_ns: u64, sent_unix_ns: u64, out: &mut Vec<u8>) {
    let name = msg::type_name::<M>();
    out.clear();
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&(name.len() as u16).to_le_bytes());
    out.extend_from_slice(&(size_of::<M>() as u32).to_le_bytes());
    out.extend_from_slice(&(align_of::<M>() as u32).to_le_bytes());
    out.extend_from_slice(&age_ns.to_le_bytes());
    out.extend_from_slice(&sent_unix_ns.to_le_bytes());
    out.extend_from_slice(name.as_bytes());
    // SAFETY: `m` is a valid `M` of `size_of::<M>()` bytes; reading them as
    // bytes is fine (repr(C), explicit padding fields, no implicit padding
    // in the pinned layouts).
    let bytes = unsafe { std::slice::from_raw_parts((m as *const M).cast::<u8>(), size_of::<M>()) };
    out.extend_from_slice(bytes);
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}
fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}
fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

/// Read the header of `bytes` (received on `key`).
pub fn header<'a>(key: &str, bytes: &'a [u8]) -> Result<(Header<'a>, &'a [u8]), DecodeError> {
    let bad = |why| DecodeError::Malformed {
        key: key.to_string(),
        why,
    };
    if bytes.len() < FIXED_HEADER {
        return Err(bad("shorter than the header"));
    }
    if bytes[..4] != MAGIC {
        return Err(bad("not a Sprout gateway sample (bad magic)"));
    }
    if u16_at(bytes, 4) != VERSION {
        return Err(bad("unknown header version"));
    }
    let n = usize::from(u16_at(bytes, 6));
    let rest = &bytes[FIXED_HEADER..];
    if rest.len() < n {
        return Err(bad("type name cut short"));
    }
    let type_name = std::str::from_utf8(&rest[..n]).map_err(|_| bad("type name not UTF-8"))?;
    Ok((
        Header {
            type_name,
            size: u32_at(bytes, 8) as usize,
            align: u32_at(bytes, 12) as usize,
            age_ns: u64_at(bytes, 16),
            sent_unix_ns: u64_at(bytes, 24),
        },
        &rest[n..],
    ))
}

/// The message in `bytes` (received on `key`), with its header; a type
/// name, size or alignment other than this build's `M` is refused with
/// [`LinkError::LayoutMismatch`], as iceoryx2 refuses a local peer.
pub fn decode<'a, M: Wire>(key: &str, bytes: &'a [u8]) -> Result<(M, Header<'a>), DecodeError> {
    let (h, body) = header(key, bytes)?;
    if h.type_name != msg::type_name::<M>()
        || h.size != size_of::<M>()
        || h.align != align_of::<M>()
    {
        let version = match msg::wire_version(h.type_name) {
            Some(v) => format!(" of wire v{v}"),
            None => " (not a Sprout message)".to_string(),
        };
        return Err(LinkError::LayoutMismatch {
            service: key.to_string(),
            type_name: msg::type_name::<M>(),
            size: size_of::<M>(),
            align: align_of::<M>(),
            version: msg::WIRE_VERSION,
            found: format!(
                "{} (size {}, align {}){version}",
                h.type_name, h.size, h.align
            ),
        }
        .into());
    }
    if body.len() != size_of::<M>() {
        return Err(DecodeError::Malformed {
            key: key.to_string(),
            why: "payload length differs from the size in the header",
        });
    }
    // SAFETY: `body` holds exactly size_of::<M>() bytes, and `M: Wire`
    // promises every bit pattern is valid; read_unaligned needs no alignment.
    let m = unsafe { std::ptr::read_unaligned(body.as_ptr().cast::<M>()) };
    Ok((m, h))
}

/// Age (ns) of a received message now: its age when sent plus the time in
/// transit, measured between the two machines' `CLOCK_REALTIME` (exact on
/// one host; across machines as good as their clock sync — a receiver
/// clock behind the sender's counts as no transit time).
pub fn age_now(h: &Header<'_>, now_unix_ns: u64) -> u64 {
    h.age_ns
        .saturating_add(now_unix_ns.saturating_sub(h.sent_unix_ns))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_refusals() {
        let mut s = PlantState::ZERO;
        s.seq = 7;
        s.p = [0.1, 0.2, 0.3];
        s.flags = 3;
        let mut buf = Vec::new();
        encode(&s, 1_000, 5_000, &mut buf);
        assert_eq!(buf.len(), FIXED_HEADER + "sprout::PlantState2".len() + 216);
        let (back, h) = decode::<PlantState>("k", &buf).unwrap();
        assert_eq!(back, s);
        assert_eq!((h.age_ns, h.sent_unix_ns), (1_000, 5_000));
        assert_eq!(age_now(&h, 7_000), 3_000);
        assert_eq!(age_now(&h, 4_000), 1_000);

        // Another type on the key: the link's layout-mismatch message.
        let e = decode::<ControlInput>("sprout/x/input", &buf).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("message layout mismatch on sprout/x/input")
                && text.contains("speaks wire v3 (sprout::ControlInput3, size 160, align 8)")
                && text.contains("holds sprout::PlantState2 (size 216, align 8) of wire v3"),
            "{text}"
        );
        // Same name, other size (an older build).
        let mut other = buf.clone();
        other[8..12].copy_from_slice(&112u32.to_le_bytes());
        assert!(matches!(
            decode::<PlantState>("k", &other),
            Err(DecodeError::Layout(LinkError::LayoutMismatch { .. }))
        ));
        // Garbage and truncation.
        assert!(matches!(
            decode::<PlantState>("k", b"hello"),
            Err(DecodeError::Malformed { .. })
        ));
        assert!(matches!(
            decode::<PlantState>("k", &buf[..buf.len() - 1]),
            Err(DecodeError::Malformed { .. })
        ));
    }

    #[test]
    fn json_has_the_fields() {
        let mut i = ControlInput::ZERO;
        i.kkt_residual = f64::NAN;
        i.u[..3].copy_from_slice(&[1.0, 2.0, 3.0]);
        let j = i.to_json();
        assert!(j["kkt_residual"].is_null());
        assert_eq!(j["u"][2], 3.0);
        assert_eq!(
            j["u"].as_array().unwrap().len(),
            3,
            "one section: 3 entries"
        );
        let w = ReferenceWindow::EMPTY.to_json();
        assert_eq!(w["samples"].as_array().unwrap().len(), 0);
        let mut s = PlantState::ZERO;
        s.p = [0.25, 0.15, 0.75];
        assert_eq!(s.to_json()["p"][0], 0.25);
    }

    #[test]
    fn an_input_is_as_old_as_the_state_it_answers() {
        let mut i = ControlInput::ZERO;
        i.stamp_ns = 5_000_000_000;
        // Published now for a state stamped 400 ms earlier (a late answer,
        // or a history replay after a link loss): aged from the state.
        i.state_stamp_ns = 4_600_000_000;
        assert_eq!(i.information_stamp_ns(), 4_600_000_000);
        // The shift into another clock moves both stamps alike.
        i.set_stamp_ns(9_000_000_000);
        i.shift_clock(4_000_000_000);
        assert_eq!(i.information_stamp_ns(), 8_600_000_000);
        // No state stamp (0 = none): its own stamp.
        i.state_stamp_ns = 0;
        assert_eq!(i.information_stamp_ns(), 9_000_000_000);
        // Other messages: their own stamp.
        let mut s = PlantState::ZERO;
        s.stamp_ns = 123;
        assert_eq!(s.information_stamp_ns(), 123);
    }
}
