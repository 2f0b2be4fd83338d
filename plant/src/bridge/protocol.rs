//! The device protocol of `sprout-bridge`, version 1 (`docs/bridge.md`,
//! section "Device protocol"): newline-delimited ASCII frames with an
//! NMEA-style XOR checksum.
//!
//! ```text
//! frame = '$' body '*' HH '\n'      ('\r\n' accepted)
//! HH    = XOR of every byte of body, two hex digits (upper case sent)
//! host → device:  $H,1                          hello (on every connect)
//!                 $U,<seq>,<u_s>,<u_θ>,<u_φ>     command, held until the next
//! device → host:  $H,1,<name>                   hello answer
//!                 $Q,<ack>,<s>,<θ>,<φ>,<u_s>,<u_θ>,<u_φ>[,<x>,<y>,<z>]
//!                 $E,<text>                     a device message to log
//! ```
//!
//! Pure: no I/O, no clock. [`Decoder`] turns any byte stream — including
//! garbage, partial lines, overlong lines and invalid UTF-8 — into frames and
//! counted rejects; it never panics and holds at most [`MAX_LINE`] bytes.

use std::fmt::Write as _;

/// Protocol version carried in the hello frames.
pub const VERSION: u32 = 1;
/// Longest frame, terminator included (bytes). Longer lines are discarded.
pub const MAX_LINE: usize = 128;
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
/// rad/s): with it and an `ack` below 10^12 the longest `Q` frame, 11
/// fields and `\r\n`, is [`MAX_LINE`] bytes.
pub const MEASUREMENT_LIMIT: f64 = 100.0;

/// One decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    /// `$H,<version>[,<name>]`.
    Hello { version: u32, name: String },
    /// `$U,<seq>,<u_s>,<u_θ>,<u_φ>`: hold this input.
    Command { seq: u64, u: [f64; 3] },
    /// `$Q,…`: the device's measurement.
    Measurement(Measurement),
    /// `$E,<text>`: a message from the device, for the log.
    DeviceError(String),
}

/// What a device reports in a `Q` frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// `seq` of the newest `U` frame the device applies (0: none, or its
    /// watchdog fired and it applies u = 0).
    pub ack: u64,
    /// Measured configuration `[s, θ, φ]` (m, rad, rad).
    pub q: [f64; 3],
    /// Input the device actually applies `[ṡ, θ̇, φ̇]` after its own limits.
    pub u_applied: [f64; 3],
    /// Measured tip position (m), if the device has a tip sensor.
    pub p: Option<[f64; 3]>,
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

/// The host's hello frame.
pub fn encode_host_hello() -> String {
    wrap(&format!("H,{VERSION}"))
}

/// A device's hello answer (`name` is cut to 32 characters of
/// `[A-Za-z0-9_.-]`).
pub fn encode_device_hello(name: &str) -> String {
    encode_device_hello_version(VERSION, name)
}

/// A hello answer claiming protocol `version` (tests of the version check).
pub fn encode_device_hello_version(version: u32, name: &str) -> String {
    let name: String = name
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || "_.-".contains(*c))
        .take(32)
        .collect();
    wrap(&format!("H,{version},{name}"))
}

/// A command frame; non-finite inputs are sent as 0, values are clamped to
/// ±[`INPUT_LIMIT`] and written with [`INPUT_DECIMALS`] decimals.
pub fn encode_command(seq: u64, u: &[f64; 3]) -> String {
    let d = INPUT_DECIMALS;
    wrap(&format!(
        "U,{seq},{:.d$},{:.d$},{:.d$}",
        fmt_input(u[0]),
        fmt_input(u[1]),
        fmt_input(u[2])
    ))
}

/// A measurement frame (devices; the fake device uses it): every number
/// with [`MEASUREMENT_DECIMALS`] decimals, clamped to ±[`MEASUREMENT_LIMIT`]
/// (non-finite values, which a device must never send, as 0).
pub fn encode_measurement(m: &Measurement) -> String {
    let d = MEASUREMENT_DECIMALS;
    let mut body = format!("Q,{}", m.ack);
    for &v in
        m.q.iter()
            .chain(m.u_applied.iter())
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

fn three(fields: &[&str]) -> Result<[f64; 3], Reject> {
    Ok([num(fields[0])?, num(fields[1])?, num(fields[2])?])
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
        ("H", 2 | 3) => Ok(Frame::Hello {
            version: u32::try_from(int(fields[1])?).map_err(|_| Reject::BadFields)?,
            name: fields.get(2).unwrap_or(&"").to_string(),
        }),
        ("U", 5) => Ok(Frame::Command {
            seq: int(fields[1])?,
            u: three(&fields[2..5])?,
        }),
        ("Q", 8 | 11) => Ok(Frame::Measurement(Measurement {
            ack: int(fields[1])?,
            q: three(&fields[2..5])?,
            u_applied: three(&fields[5..8])?,
            p: if fields.len() == 11 {
                Some(three(&fields[8..11])?)
            } else {
                None
            },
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
mod tests {
    use super::*;

    fn decode_all(bytes: &[u8]) -> Vec<Result<Frame, Reject>> {
        let mut d = Decoder::new();
        let mut v = Vec::new();
        d.feed(bytes, &mut |r| v.push(r));
        v
    }

    #[test]
    fn command_round_trips() {
        let line = encode_command(7, &[0.05, -0.25, 0.125]);
        assert!(line.starts_with("$U,7,0.050000,-0.250000,0.125000*"));
        assert!(line.ends_with('\n'));
        let f = decode_all(line.as_bytes());
        assert_eq!(
            f,
            vec![Ok(Frame::Command {
                seq: 7,
                u: [0.05, -0.25, 0.125]
            })]
        );
    }

    #[test]
    fn non_finite_and_huge_inputs_are_safe() {
        let line = encode_command(1, &[f64::NAN, f64::INFINITY, -1e300]);
        let f = decode_all(line.as_bytes());
        assert_eq!(
            f,
            vec![Ok(Frame::Command {
                seq: 1,
                u: [0.0, 0.0, -INPUT_LIMIT]
            })]
        );
        assert!(line.len() <= MAX_LINE);
    }

    #[test]
    fn worst_case_frames_fit_the_line_limit() {
        let big = -MEASUREMENT_LIMIT;
        let m = Measurement {
            ack: 999_999_999_999, // the largest ack below 10^12
            q: [big; 3],
            u_applied: [big; 3],
            p: Some([big; 3]),
        };
        // The device may end lines with \r\n: one byte more.
        assert_eq!(encode_measurement(&m).len() + 1, MAX_LINE);
        let u = encode_command(u64::MAX, &[-INPUT_LIMIT; 3]);
        assert!(u.len() < MAX_LINE, "{u} (+ a \\r must fit)");
    }

    #[test]
    fn measurement_with_and_without_tip() {
        for p in [None, Some([0.1, -0.2, 0.3])] {
            let m = Measurement {
                ack: 42,
                q: [0.5, 0.25, -1.5],
                u_applied: [0.1, 0.0, -0.3],
                p,
            };
            let line = encode_measurement(&m);
            assert!(line.len() <= MAX_LINE, "{line}");
            assert_eq!(decode_all(line.as_bytes()), vec![Ok(Frame::Measurement(m))]);
        }
    }

    #[test]
    fn hello_and_error() {
        let h = encode_host_hello();
        assert_eq!(h, "$H,1*55\n");
        assert_eq!(
            decode_all(encode_device_hello("fake dev!").as_bytes()),
            vec![Ok(Frame::Hello {
                version: 1,
                name: "fakedev".into()
            })]
        );
        assert_eq!(
            decode_all(encode_device_error("motor hot, stop").as_bytes()),
            vec![Ok(Frame::DeviceError("motor hot stop".into()))]
        );
    }

    #[test]
    fn crlf_and_lower_case_checksum_accepted() {
        let line = encode_command(3, &[0.0, 0.0, 0.0]);
        let lower = line.trim_end().to_lowercase().replace("$u", "$U") + "\r\n";
        assert!(matches!(
            decode_all(lower.as_bytes())[..],
            [Ok(Frame::Command { seq: 3, .. })]
        ));
    }

    #[test]
    fn rejects_are_classified() {
        let good = encode_command(9, &[0.1, 0.2, 0.3]);
        let mut bad_sum = good.clone().into_bytes();
        bad_sum[3] = b'8'; // seq 9 → 8, checksum unchanged
        assert_eq!(decode_all(&bad_sum), vec![Err(Reject::Checksum)]);
        assert_eq!(decode_all(b"hello world\n"), vec![Err(Reject::Malformed)]);
        assert_eq!(decode_all(b"$U,1,2,3*\n"), vec![Err(Reject::Malformed)]);
        assert_eq!(decode_all(b"\xff\xfe\x00\n"), vec![Err(Reject::Malformed)]);
        let nan = wrap("Q,1,nan,0,0,0,0,0");
        assert_eq!(decode_all(nan.as_bytes()), vec![Err(Reject::BadFields)]);
        let short = wrap("Q,1,0,0");
        assert_eq!(decode_all(short.as_bytes()), vec![Err(Reject::BadFields)]);
        let unknown = wrap("Z,1");
        assert_eq!(decode_all(unknown.as_bytes()), vec![Err(Reject::BadFields)]);
    }

    #[test]
    fn garbage_between_frames_does_not_lose_frames() {
        let mut stream = Vec::new();
        stream.extend_from_slice(b"\x00\x01garbage\xff");
        stream.extend_from_slice(vec![b'x'; 1000].as_slice()); // overlong
        stream.push(b'\n');
        stream.extend_from_slice(encode_command(1, &[0.1, 0.0, 0.0]).as_bytes());
        stream.extend_from_slice(b"\n\n$$$*\n");
        stream.extend_from_slice(encode_command(2, &[0.2, 0.0, 0.0]).as_bytes());
        let out = decode_all(&stream);
        let ok: Vec<u64> = out
            .iter()
            .filter_map(|r| match r {
                Ok(Frame::Command { seq, .. }) => Some(*seq),
                _ => None,
            })
            .collect();
        assert_eq!(ok, vec![1, 2]);
        assert!(out.contains(&Err(Reject::TooLong)));
        assert_eq!(out.iter().filter(|r| r.is_err()).count(), 2, "{out:?}");
    }

    #[test]
    fn split_feeds_reassemble() {
        let line = encode_command(5, &[0.01, 0.02, 0.03]);
        let mut d = Decoder::new();
        let mut v = Vec::new();
        for b in line.as_bytes() {
            d.feed(std::slice::from_ref(b), &mut |r| v.push(r));
        }
        assert_eq!(v.len(), 1);
        assert!(v[0].is_ok());
    }
}
