//! `docs/bridge.md` cannot drift from the code: its layout tables match the
//! real `#[repr(C)]` structs (`offset_of!`, `size_of`, the field types), its
//! headings the iceoryx2 type names, sizes and alignments, its flag table
//! `PlantFlags`, its service names `Topic::service_name`, its example
//! frames the codec — and the Python ctypes mirrors list the same fields.

use std::mem::{align_of, offset_of, size_of};

use iceoryx2::prelude::ZeroCopySend;
use sprout_ipc::msg::{ControlInput, Instance, PlantFlags, PlantState, Topic};
use sprout_plant::bridge::protocol;

const DOC: &str = include_str!("../../docs/bridge.md");
const PLANT_PY: &str = include_str!("../../examples/python/plant.py");
const README: &str = include_str!("../../README.md");

/// (field, offset, size, type) of a real struct.
type Layout = Vec<(&'static str, usize, usize, &'static str)>;

fn field<S, T>(_: impl Fn(&S) -> &T) -> (usize, &'static str) {
    (size_of::<T>(), std::any::type_name::<T>())
}

macro_rules! layout {
    ($t:ty; $($f:ident),* $(,)?) => {
        vec![$({
            let (size, ty) = field(|s: &$t| &s.$f);
            (stringify!($f), offset_of!($t, $f), size, ty)
        }),*]
    };
}

fn plant_state() -> Layout {
    layout!(PlantState; seq, stamp_ns, sim_time, q, p, u_applied, input_seq,
        input_received_ns, flags, sections)
}

fn control_input() -> Layout {
    layout!(ControlInput; seq, stamp_ns, state_seq, state_stamp_ns, state_received_ns,
        sim_time, u, solve_time_us, kkt_residual, status, sqp_iterations, qp_iterations,
        sections, controller_id)
}

fn cells(line: &str) -> Vec<String> {
    line.trim()
        .trim_matches('|')
        .split('|')
        .map(|c| c.trim().trim_matches('`').to_string())
        .collect()
}

/// The heading line of `### <name> (…)` and the table rows after it.
fn section(name: &str) -> (String, Vec<Vec<String>>) {
    let mut lines = DOC.lines();
    let heading = lines
        .by_ref()
        .find(|l| l.starts_with(&format!("### {name} (")))
        .unwrap_or_else(|| panic!("docs/bridge.md has no `### {name} (` heading"))
        .to_string();
    let rows = lines
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
        .skip(2) // header + separator
        .map(cells)
        .collect();
    (heading, rows)
}

fn check_struct<T: ZeroCopySend>(name: &str, real: Layout) {
    let (heading, rows) = section(name);
    // SAFETY: reading the type name is fine; only implementing is unsafe.
    let type_name = unsafe { <T as ZeroCopySend>::type_name() };
    let want = format!(
        "### {name} (`{type_name}`, {} bytes, align {})",
        size_of::<T>(),
        align_of::<T>()
    );
    assert_eq!(heading, want, "heading of {name}");
    let doc: Vec<(String, usize, usize, String)> = rows
        .iter()
        .map(|r| {
            assert_eq!(r.len(), 4, "row {r:?}");
            (
                r[1].clone(),
                r[0].parse().unwrap_or_else(|_| panic!("offset in {r:?}")),
                r[3].parse().unwrap_or_else(|_| panic!("size in {r:?}")),
                r[2].clone(),
            )
        })
        .collect();
    let real: Vec<(String, usize, usize, String)> = real
        .into_iter()
        .map(|(f, o, s, t)| (f.to_string(), o, s, t.to_string()))
        .collect();
    assert_eq!(
        doc, real,
        "{name}: documented layout (field, offset, size, type)"
    );
    let (_, last_off, last_size, _) = doc.last().unwrap();
    assert_eq!(
        last_off + last_size,
        size_of::<T>(),
        "{name}: fields cover the struct"
    );
}

#[test]
fn plant_state_table_matches_the_struct() {
    check_struct::<PlantState>("PlantState", plant_state());
}

#[test]
fn control_input_table_matches_the_struct() {
    check_struct::<ControlInput>("ControlInput", control_input());
}

#[test]
fn flag_table_matches_plant_flags() {
    let real = [
        ("SAFE_INPUT", PlantFlags::SAFE_INPUT),
        ("STALE_INPUT", PlantFlags::STALE_INPUT),
        ("NO_INPUT_YET", PlantFlags::NO_INPUT_YET),
        ("INPUT_SATURATED", PlantFlags::INPUT_SATURATED),
        ("DISTURBED", PlantFlags::DISTURBED),
        ("FINAL", PlantFlags::FINAL),
        ("DEVICE_STALE", PlantFlags::DEVICE_STALE),
        ("ESTIMATED", PlantFlags::ESTIMATED),
        ("ESTIMATE_UNCERTAIN", PlantFlags::ESTIMATE_UNCERTAIN),
    ];
    let rows: Vec<Vec<String>> = DOC
        .lines()
        .skip_while(|l| !l.starts_with("| bit | value | name |"))
        .take_while(|l| l.starts_with('|'))
        .skip(2)
        .map(cells)
        .filter(|row| row[2] != "(reserved)")
        .collect();
    assert_eq!(rows.len(), real.len(), "one row per flag");
    let mut all = 0;
    for (row, (name, value)) in rows.iter().zip(real) {
        assert_eq!(row[2], name);
        assert_eq!(row[1].parse::<u32>().unwrap(), value.bits(), "{name}");
        assert_eq!(
            1u32 << row[0].parse::<u32>().unwrap(),
            value.bits(),
            "{name}"
        );
        all |= value.bits();
    }
    assert_eq!(all, PlantFlags::KNOWN.bits(), "every known bit documented");
}

#[test]
fn service_names_match() {
    let inst = Instance::new("INST").unwrap();
    for t in [Topic::State, Topic::Input] {
        for name in [t.service_name(&inst), t.event_service_name(&inst)] {
            let doc = format!("`{}`", name.replace("INST", "<instance>"));
            assert!(DOC.contains(&doc), "docs/bridge.md does not name {doc}");
        }
    }
}

#[test]
fn example_frames_decode() {
    let frames: Vec<&str> = DOC
        .lines()
        .filter_map(|l| l.strip_prefix("    $").map(|_| l.trim()))
        .collect();
    assert!(frames.len() >= 3);
    for f in frames {
        let r = protocol::decode_line(f.as_bytes());
        assert!(r.is_ok(), "example frame {f}: {r:?}");
    }
    assert!(DOC.contains(&format!("`{}`", protocol::encode_host_hello(1).trim_end())));
    assert!(DOC.contains(&format!("for {} ms", protocol::DEVICE_WATCHDOG_MS)));
    assert!(DOC.contains(&format!("every\n  {} ms", protocol::KEEPALIVE_MS)));
}

/// The field counts the doc states (after TYPE: `1 + d` for `U`, `1 + 2d`
/// for `Q`, `+ 3` with a tip) are the codec's, for 1 to 4 sections.
#[test]
fn field_counts_are_the_codecs() {
    use sprout_common::sections::{MAX_SECTIONS, Shape};
    assert!(DOC.contains("`U` frame has `1 + d` fields (seq, then u) and a `Q` frame `1 + 2d`"));
    assert!(DOC.contains("one section gives 4 and 7 (10 with a\ntip)"));
    // Fields after TYPE: commas in the body (before `*HH`).
    let fields = |frame: &str| frame[..frame.find('*').unwrap()].matches(',').count();
    for n in 1..=MAX_SECTIONS {
        let d = 2 * n + 1;
        let u = protocol::encode_command(7, n, &Shape::zeros());
        assert_eq!(fields(&u), 1 + d, "{u}");
        for (tip, extra) in [(None, 0), (Some([0.1, 0.2, 0.3]), 3)] {
            let m = protocol::Measurement {
                ack: 7,
                sections: n,
                q: Shape::zeros(),
                u_applied: Shape::zeros(),
                p: tip,
            };
            let q = protocol::encode_measurement(&m);
            assert_eq!(fields(&q), 1 + 2 * d + extra, "{q}");
        }
    }
}

/// The ctypes Structures of the Python plant list the fields in order.
#[test]
fn python_mirrors_match() {
    for (class, real) in [
        ("PlantState", plant_state()),
        ("ControlInput", control_input()),
    ] {
        let start = PLANT_PY
            .find(&format!("class {class}(ctypes.Structure)"))
            .unwrap_or_else(|| panic!("plant.py has no class {class}"));
        let rest = &PLANT_PY[start..];
        let split = rest.find("@staticmethod").unwrap();
        let body = &rest[..split];
        let type_name_fn = &rest[split
            ..rest[split..]
                .find("\nclass ")
                .map_or(rest.len(), |i| split + i)];
        let names: Vec<&str> = body
            .split("(\"")
            .skip(1)
            .map(|s| &s[..s.find('"').unwrap()])
            .collect();
        let want: Vec<&str> = real.iter().map(|f| f.0).collect();
        assert_eq!(names, want, "plant.py {class} fields");
        // SAFETY: reading the type name only.
        let tn = match class {
            "PlantState" => unsafe { <PlantState as ZeroCopySend>::type_name() },
            _ => unsafe { <ControlInput as ZeroCopySend>::type_name() },
        };
        assert!(
            type_name_fn.contains(&format!("return \"{tn}\"")),
            "plant.py {class}.type_name() must return {tn}"
        );
    }
}

#[test]
fn readme_links_the_bridge_doc() {
    assert!(
        README.contains("(docs/bridge.md)"),
        "README must link docs/bridge.md"
    );
}

/// The "Frames and baud rates" table is what the encoders write: worst-case
/// lengths from `protocol::encode_*` for 1, 2 and 4 sections, rates from
/// the keep-alive schedule, and the smallest baud rate at which the worst
/// case uses ≤ 90 %.
#[test]
fn frame_length_and_baud_table_is_true() {
    use protocol::{Measurement, encode_command, encode_measurement};
    use sprout_common::sections::{MAX_SECTIONS, Shape};
    let ack = 999_999_999_999u64; // 12 digits
    let v = -protocol::MEASUREMENT_LIMIT;
    let q = |sections: usize, p: Option<[f64; 3]>| {
        // + 1: a device may end its lines with \r\n.
        encode_measurement(&Measurement {
            ack,
            sections,
            q: Shape::repeat(v),
            u_applied: Shape::repeat(v),
            p,
        })
        .len()
            + 1
    };
    let u_len = |n| encode_command(ack, n, &Shape::repeat(-protocol::INPUT_LIMIT)).len();
    for n in 1..=MAX_SECTIONS {
        assert!(u_len(n) <= protocol::MAX_LINE && q(n, None) <= protocol::MAX_LINE);
    }
    assert_eq!(
        q(MAX_SECTIONS, Some([v; 3])),
        protocol::MAX_LINE,
        "the longest Q is exactly the limit"
    );
    let u_rate = 1000.0 / protocol::KEEPALIVE_SEND_MS as f64 + 10.0;
    let mut want = vec![
        ("U, 1 section".to_string(), u_rate, u_len(1)),
        ("U, 4 sections".to_string(), u_rate, u_len(4)),
    ];
    for (name, len) in [
        ("Q, 1 section", q(1, None)),
        ("Q, 1 section + tip", q(1, Some([v; 3]))),
        ("Q, 2 sections + tip", q(2, Some([v; 3]))),
        ("Q, 4 sections + tip", q(4, Some([v; 3]))),
    ] {
        for hz in [50.0, 100.0, 200.0] {
            want.push((name.to_string(), hz, len));
        }
    }
    let baud_of = |bps: f64| {
        sprout_plant::bridge::BAUD_RATES
            .iter()
            .copied()
            .find(|b| bps * 10.0 <= 0.9 * f64::from(*b))
            .expect("some baud rate fits")
    };
    // The table as it should read (printed to fix the doc).
    let table: Vec<String> = want
        .iter()
        .map(|(name, rate, len)| {
            let bps = rate * *len as f64;
            format!(
                "| {name} | {rate:.1} | {len} | {} | {} |",
                bps.round(),
                baud_of(bps)
            )
        })
        .collect();
    let rows: Vec<Vec<String>> = DOC
        .lines()
        .skip_while(|l| !l.starts_with("| frames | per second | bytes (worst) |"))
        .take_while(|l| l.starts_with('|'))
        .skip(2)
        .map(cells)
        .collect();
    assert_eq!(
        rows.len(),
        want.len(),
        "{rows:?}\nshould be:\n{}",
        table.join("\n")
    );
    for (row, (name, rate, len)) in rows.iter().zip(want) {
        let bps = rate * len as f64;
        let got = (
            row[0].as_str(),
            row[1].parse::<f64>().unwrap(),
            row[2].parse::<usize>().unwrap(),
            row[3].parse::<f64>().unwrap(),
            row[4].parse::<u32>().unwrap(),
        );
        let hint = table.join("\n");
        assert_eq!(got.0, name, "should be:\n{hint}");
        assert!((got.1 - rate).abs() < 0.05, "{row:?}: rate {rate}\n{hint}");
        assert_eq!(got.2, len, "{row:?}\n{hint}");
        assert_eq!(got.3, bps.round(), "{row:?}: {bps} B/s\n{hint}");
        assert_eq!(got.4, baud_of(bps), "{row:?}\n{hint}");
    }
}

/// The doc's frame examples, including `-0.000000`, decode to what they say.
#[test]
fn negative_zero_parses_as_zero() {
    assert!(DOC.contains("`-0.000000` occurs"));
    let line = DOC
        .lines()
        .map(str::trim)
        .find(|l| l.starts_with("$U,8,"))
        .expect("the -0.000000 example");
    match protocol::decode_line(line.as_bytes()) {
        Ok(protocol::Frame::Command {
            seq: 8,
            sections: 1,
            u,
        }) => assert_eq!(u.as_slice()[..3], [0.1, 0.0, 0.0]),
        other => panic!("{line}: {other:?}"),
    }
}
