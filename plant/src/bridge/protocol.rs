//! The device protocol of `sprout-bridge`, version 2 (`docs/bridge.md`,
//! section "Device protocol"): newline-delimited ASCII frames with an
//! NMEA-style XOR checksum, one field per entry of q and u — a robot of n
//! sections (docs/model.md §7) has `d = 2n + 1` of them.
//!
//! ```text
//! frame = '$' body '*' HH '\n'      ('\r\n' accepted)
//! HH    = XOR of every byte of body, two hex digits (upper case sent)
//! host → device:  $H,2,<n>                           hello (on every connect)
//!                 $U,<seq>,<u_s>,<u_θ1>,<u_φ1>,…      command (d inputs), held until the next
//! device → host:  $H,2,<n>,<name>                    hello answer
//!                 $Q,<ack>,<s>,<θ1>,<φ1>,…,<u_s>,<u_θ1>,<u_φ1>,…[,<x>,<y>,<z>]
//!                 $T,<age_us>,<x>,<y>,<z>            a tip position from a tracker
//!                 $M,<age_us>,<i>,<x>,<y>,<z>        section i's distal end (i < n − 1) from a tracker
//!                 $L,<age_us>,<s>                    an everted length from an encoder
//!                 $E,<text>                          a device message to log
//! ```
//!
//! A device that cannot measure q sends `T` (and `L`) frames instead of
//! `Q`: raw sensor data, each with its age — the time from capture to
//! sending on the device's own clock, so no clock needs synchronising —
//! for the bridge's estimator (a scenario with `[plant.sensors]`).
//!
//! The number of sections is in the hello (a device of another n is
//! refused) and follows from every frame's field count (`U`: 2 + d, `Q`:
//! 2 + 2d, + 3 with a tip), so frames decode without context. Version 1
//! (`$H,1,<name>`, one section, no section count) has v2's frames for
//! n = 1: the bridge accepts it for a one-section robot and refuses it,
//! naming both versions, for more sections.
//!
//! Pure: no I/O, no clock. [`Decoder`] turns any byte stream — including
//! garbage, partial lines, overlong lines and invalid UTF-8 — into frames and
//! counted rejects; it never panics and holds at most [`MAX_LINE`] bytes.

use std::fmt::Write as _;

use sprout_common::sections::{MAX_DOF, MAX_SECTIONS, SectionLayout, Shape};

/// Protocol version carried in the hello frames.
pub const VERSION: u32 = 2;
/// Longest frame, terminator included (bytes). Longer lines are discarded.
pub const MAX_LINE: usize = 272;
/// The device stops (applies u = 0) when no valid `U` frame arrived for this
/// long (ms): the device-side watchdog every device must implement.
pub const DEVICE_WATCHDOG_MS: u64 = 100;
/// The host sends a `U` frame whenever the command changes and at least this
/// often (ms) otherwise (keep-alive for the device watchdog).
pub const KEEPALIVE_MS: u64 = 20;
/// The bridge schedules its keep-alives on a deadline grid of this period
/// (ms), so that a wake-up up to `KEEPALIVE_MS − KEEPALIVE_SEND_MS` late
/// still keeps the [`KEEPALIVE_MS`] promise.
pub const KEEPALIVE_SEND_MS: u64 = 15;
/// Decimal places of the inputs in a `U` frame (resolution 1e-6 m/s, rad/s).
pub const INPUT_DECIMALS: usize = 6;
/// Largest magnitude sent in a `U` frame (keeps frames short); inputs are
/// bounded far below this by the controller anyway.
pub const INPUT_LIMIT: f64 = 1.0e3;
/// Decimal places of every number of a `Q` frame (q in m and rad, u in m/s
/// and rad/s, p in m: resolution 1 µm, 1 µrad), the same as `U`.
pub const MEASUREMENT_DECIMALS: usize = 6;
/// Largest magnitude a `Q` number is written with (clamped; m, rad, m/s,
/// rad/s): with it and an `ack` below 10^12 the longest `Q` frame
/// ([`MAX_SECTIONS`] sections, 23 fields and `\r\n`) is [`MAX_LINE`] bytes.
pub const MEASUREMENT_LIMIT: f64 = 100.0;

/// One decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    /// `$H,<version>,…`: for version 2 `$H,2,<sections>[,<name>]`; for
    /// version 1 `$H,1[,<name>]` (`sections` None); other versions carry
    /// only the number.
    Hello {
        /// The protocol version spoken.
        version: u32,
        /// The robot's number of sections (version 2).
        sections: Option<u32>,
        /// The device's name, for the log.
        name: String,
    },
    /// `$U,<seq>,<u_s>,<u_θ1>,<u_φ1>,…`: hold this input (`sections`
    /// sections, zero past `2n + 1`).
    Command {
        /// Numbered by the host; the device acknowledges it in `Q`.
        seq: u64,
        /// From the field count.
        sections: usize,
        /// The input.
        u: Shape,
    },
    /// `$Q,…`: the device's measurement.
    Measurement(Measurement),
    /// `$T,…` or `$L,…`: a raw sensor reading.
    Sensor(SensorFrame),
    /// `$E,<text>`: a message from the device, for the log.
    DeviceError(String),
}

/// A raw sensor reading of a device that does not measure q.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorFrame {
    /// Time from capture to sending (µs, the device's clock).
    pub age_us: u64,
    /// What was measured.
    pub reading: SensorReading,
}

/// The value of a [`SensorFrame`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SensorReading {
    /// Tip position (m) from a tracker.
    Tip([f64; 3]),
    /// The distal end of section `section` (0-based, not the last), from a
    /// tracker (m).
    Marker {
        /// Which section's end.
        section: usize,
        /// Its position (m).
        p: [f64; 3],
    },
    /// Everted length `s` (m) from an encoder.
    Length(f64),
}

/// What a device reports in a `Q` frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// `seq` of the newest `U` frame the device applies (0: none, or its
    /// watchdog fired and it applies u = 0).
    pub ack: u64,
    /// Number of sections n of the robot (1..=[`MAX_SECTIONS`]).
    pub sections: usize,
    /// Measured configuration `[s, θ_1, φ_1, …]` (m, rad, …; zero past
    /// `2n + 1`).
    pub q: Shape,
    /// Input the device actually applies `[ṡ, θ̇_1, φ̇_1, …]` after its own
    /// limits.
    pub u_applied: Shape,
    /// Measured tip position (m), if the device has a tip sensor.
    pub p: Option<[f64; 3]>,
}

impl Measurement {
    /// A measurement of a robot of `layout`.
    pub fn new(layout: &SectionLayout, ack: u64, q: Shape, u_applied: Shape) -> Self {
        Self {
            ack,
            sections: layout.sections(),
            q,
            u_applied,
            p: None,
        }
    }
}

/// Why a line was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    /// Longer than [`MAX_LINE`].
    TooLong,
    /// No leading `$` or no `*HH` trailer, or not UTF-8.
    Malformed,
    /// Checksum does not match.
    Checksum,
    /// Unknown frame type, wrong field count, or a field that does not parse
    /// (numbers must be finite).
    BadFields,
}

impl Reject {
    /// For the log.
    pub fn as_str(self) -> &'static str {
        match self {
            Reject::TooLong => "line too long",
            Reject::Malformed => "malformed line",
            Reject::Checksum => "bad checksum",
            Reject::BadFields => "bad fields",
        }
    }
}

/// XOR of the bytes of `body`.
pub fn checksum(body: &[u8]) -> u8 {
    body.iter().fold(0, |a, b| a ^ b)
}

/// `$body*HH\n`.
fn wrap(body: &str) -> String {
    let mut s = String::with_capacity(body.len() + 5);
    s.push('$');
    s.push_str(body);
    let _ = writeln!(s, "*{:02X}", checksum(body.as_bytes()));
    s
}

fn fmt_input(v: f64) -> f64 {
    if v.is_finite() {
        v.clamp(-INPUT_LIMIT, INPUT_LIMIT)
    } else {
        0.0
    }
}

/// The host's hello frame for a robot of `sections` sections.
pub fn encode_host_hello(sections: usize) -> String {
    wrap(&format!("H,{VERSION},{sections}"))
}

/// A device's hello answer (`name` is cut to 32 characters of
/// `[A-Za-z0-9_.-]`).
pub fn encode_device_hello(sections: usize, name: &str) -> String {
    encode_device_hello_version(VERSION, sections, name)
}

/// A hello answer claiming protocol `version` (tests of the version check;
/// version 1 has no section count).
pub fn encode_device_hello_version(version: u32, sections: usize, name: &str) -> String {
    let name: String = name
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || "_.-".contains(*c))
        .take(32)
        .collect();
    if version == 1 {
        wrap(&format!("H,1,{name}"))
    } else {
        wrap(&format!("H,{version},{sections},{name}"))
    }
}

/// A command frame for `sections` sections (the first `2n + 1` entries of
/// `u`); non-finite inputs are sent as 0, values are clamped to
/// ±[`INPUT_LIMIT`] and written with [`INPUT_DECIMALS`] decimals.
pub fn encode_command(seq: u64, sections: usize, u: &Shape) -> String {
    let d = INPUT_DECIMALS;
    let mut body = format!("U,{seq}");
    for &v in u.iter().take(dof(sections)) {
        let _ = write!(body, ",{:.d$}", fmt_input(v));
    }
    wrap(&body)
}

/// A measurement frame (devices; the fake device uses it): every number
/// with [`MEASUREMENT_DECIMALS`] decimals, clamped to ±[`MEASUREMENT_LIMIT`]
/// (non-finite values, which a device must never send, as 0).
pub fn encode_measurement(m: &Measurement) -> String {
    let d = MEASUREMENT_DECIMALS;
    let n = dof(m.sections);
    let mut body = format!("Q,{}", m.ack);
    for &v in
        m.q.iter()
            .take(n)
            .chain(m.u_applied.iter().take(n))
            .chain(m.p.iter().flatten())
    {
        let v = if v.is_finite() {
            v.clamp(-MEASUREMENT_LIMIT, MEASUREMENT_LIMIT)
        } else {
            0.0
        };
        let _ = write!(body, ",{v:.d$}");
    }
    wrap(&body)
}

/// A sensor frame (devices; the fake device uses it), numbers as in `Q`.
pub fn encode_sensor(f: &SensorFrame) -> String {
    let d = MEASUREMENT_DECIMALS;
    let clamp = |v: f64| {
        if v.is_finite() {
            v.clamp(-MEASUREMENT_LIMIT, MEASUREMENT_LIMIT)
        } else {
            0.0
        }
    };
    match f.reading {
        SensorReading::Tip(p) => wrap(&format!(
            "T,{},{:.d$},{:.d$},{:.d$}",
            f.age_us,
            clamp(p[0]),
            clamp(p[1]),
            clamp(p[2])
        )),
        SensorReading::Marker { section, p } => wrap(&format!(
            "M,{},{section},{:.d$},{:.d$},{:.d$}",
            f.age_us,
            clamp(p[0]),
            clamp(p[1]),
            clamp(p[2])
        )),
        SensorReading::Length(s) => wrap(&format!("L,{},{:.d$}", f.age_us, clamp(s))),
    }
}

/// `2n + 1`, with n clamped to `1..=MAX_SECTIONS`.
fn dof(sections: usize) -> usize {
    2 * sections.clamp(1, MAX_SECTIONS) + 1
}

/// A device message frame (commas and non-printable characters dropped).
pub fn encode_device_error(text: &str) -> String {
    let text: String = text
        .chars()
        .filter(|c| c.is_ascii_graphic() && *c != ',' && *c != '*' && *c != '$' || *c == ' ')
        .take(MAX_LINE - 12)
        .collect();
    wrap(&format!("E,{text}"))
}

fn num(field: &str) -> Result<f64, Reject> {
    match field.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(Reject::BadFields),
    }
}

fn int(field: &str) -> Result<u64, Reject> {
    field.trim().parse::<u64>().map_err(|_| Reject::BadFields)
}

/// `fields` as the first entries of a [`Shape`] (at most [`MAX_DOF`]).
fn shape(fields: &[&str]) -> Result<Shape, Reject> {
    let mut out = Shape::zeros();
    for (i, f) in fields.iter().enumerate().take(MAX_DOF) {
        out[i] = num(f)?;
    }
    Ok(out)
}

/// The sections of a frame with `d` = 2n + 1 numbers per vector.
fn sections_of_dof(d: usize) -> Option<usize> {
    (d % 2 == 1 && (3..=MAX_DOF).contains(&d)).then_some((d - 1) / 2)
}

/// Decode one line (without its `\n`; a trailing `\r` is ignored).
pub fn decode_line(line: &[u8]) -> Result<Frame, Reject> {
    let line = line.strip_suffix(b"\r").unwrap_or(line);
    if line.len() + 1 > MAX_LINE {
        return Err(Reject::TooLong);
    }
    let line = std::str::from_utf8(line).map_err(|_| Reject::Malformed)?;
    let rest = line.strip_prefix('$').ok_or(Reject::Malformed)?;
    let (body, sum) = rest.rsplit_once('*').ok_or(Reject::Malformed)?;
    if sum.len() != 2 {
        return Err(Reject::Malformed);
    }
    let sum = u8::from_str_radix(sum, 16).map_err(|_| Reject::Malformed)?;
    if sum != checksum(body.as_bytes()) {
        return Err(Reject::Checksum);
    }
    let fields: Vec<&str> = body.split(',').collect();
    match (fields[0], fields.len()) {
        ("H", 2..=4) => {
            let version = u32::try_from(int(fields[1])?).map_err(|_| Reject::BadFields)?;
            let (sections, name) = match version {
                1 if fields.len() <= 3 => (None, fields.get(2)),
                1 => return Err(Reject::BadFields),
                2 => {
                    let n = fields
                        .get(2)
                        .ok_or(Reject::BadFields)
                        .and_then(|f| int(f))?;
                    if !(1..=MAX_SECTIONS as u64).contains(&n) {
                        return Err(Reject::BadFields);
                    }
                    (Some(n as u32), fields.get(3))
                }
                // Another version: only its number is understood.
                _ => (None, None),
            };
            Ok(Frame::Hello {
                version,
                sections,
                name: name.unwrap_or(&"").to_string(),
            })
        }
        ("U", len) => {
            let sections = len
                .checked_sub(2)
                .and_then(sections_of_dof)
                .ok_or(Reject::BadFields)?;
            Ok(Frame::Command {
                seq: int(fields[1])?,
                sections,
                u: shape(&fields[2..])?,
            })
        }
        ("Q", len) => {
            // 2 + 2d fields without a tip, 2 + 2d + 3 with one; d odd.
            let (numbers, tip) = match len.checked_sub(2) {
                Some(k) if k % 4 == 2 => (k, false),
                Some(k) if k >= 3 && (k - 3) % 4 == 2 => (k - 3, true),
                _ => return Err(Reject::BadFields),
            };
            let d = numbers / 2;
            let sections = sections_of_dof(d).ok_or(Reject::BadFields)?;
            Ok(Frame::Measurement(Measurement {
                ack: int(fields[1])?,
                sections,
                q: shape(&fields[2..2 + d])?,
                u_applied: shape(&fields[2 + d..2 + 2 * d])?,
                p: if tip {
                    let p = &fields[2 + 2 * d..];
                    Some([num(p[0])?, num(p[1])?, num(p[2])?])
                } else {
                    None
                },
            }))
        }
        ("T", 5) => Ok(Frame::Sensor(SensorFrame {
            age_us: int(fields[1])?,
            reading: SensorReading::Tip([num(fields[2])?, num(fields[3])?, num(fields[4])?]),
        })),
        ("M", 6) => {
            let section = usize::try_from(int(fields[2])?).map_err(|_| Reject::BadFields)?;
            if section + 1 >= MAX_SECTIONS {
                return Err(Reject::BadFields);
            }
            Ok(Frame::Sensor(SensorFrame {
                age_us: int(fields[1])?,
                reading: SensorReading::Marker {
                    section,
                    p: [num(fields[3])?, num(fields[4])?, num(fields[5])?],
                },
            }))
        }
        ("L", 3) => Ok(Frame::Sensor(SensorFrame {
            age_us: int(fields[1])?,
            reading: SensorReading::Length(num(fields[2])?),
        })),
        ("E", _) => Ok(Frame::DeviceError(fields[1..].join(","))),
        _ => Err(Reject::BadFields),
    }
}

/// Splits a byte stream into lines and decodes them. Bounded memory: a line
/// longer than [`MAX_LINE`] is dropped up to its newline.
#[derive(Debug, Default)]
pub struct Decoder {
    buf: Vec<u8>,
    /// Inside an overlong line: drop bytes until the next `\n`.
    skipping: bool,
}

impl Decoder {
    /// With room for one whole line, so feeding never reallocates.
    pub fn new() -> Self {
        Self {
            buf: Vec::with_capacity(MAX_LINE),
            skipping: false,
        }
    }

    /// Forget any partial line (after a reconnect).
    pub fn reset(&mut self) {
        self.buf.clear();
        self.skipping = false;
    }

    /// Feed bytes; `out` gets every complete line's result, in order.
    pub fn feed(&mut self, bytes: &[u8], out: &mut impl FnMut(Result<Frame, Reject>)) {
        for &b in bytes {
            if b == b'\n' {
                if self.skipping {
                    self.skipping = false;
                } else if !self.buf.is_empty() {
                    out(decode_line(&self.buf));
                }
                self.buf.clear();
            } else if !self.skipping {
                if self.buf.len() + 1 >= MAX_LINE {
                    self.buf.clear();
                    self.skipping = true;
                    out(Err(Reject::TooLong));
                } else {
                    self.buf.push(b);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
