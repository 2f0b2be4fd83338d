//! The protocol's round trips, limits and rejects.

use super::*;

fn decode_all(bytes: &[u8]) -> Vec<Result<Frame, Reject>> {
    let mut d = Decoder::new();
    let mut v = Vec::new();
    d.feed(bytes, &mut |r| v.push(r));
    v
}

fn sh(v: &[f64]) -> Shape {
    let mut s = Shape::zeros();
    s.as_mut_slice()[..v.len()].copy_from_slice(v);
    s
}

fn command(seq: u64, u: &[f64]) -> String {
    encode_command(seq, (u.len() - 1) / 2, &sh(u))
}

#[test]
fn command_round_trips() {
    let line = command(7, &[0.05, -0.25, 0.125]);
    assert!(line.starts_with("$U,7,0.050000,-0.250000,0.125000*"));
    assert!(line.ends_with('\n'));
    let f = decode_all(line.as_bytes());
    assert_eq!(
        f,
        vec![Ok(Frame::Command {
            seq: 7,
            sections: 1,
            u: sh(&[0.05, -0.25, 0.125])
        })]
    );
}

#[test]
fn every_section_count_round_trips() {
    for n in 1..=MAX_SECTIONS {
        let d = 2 * n + 1;
        let u: Vec<f64> = (0..d).map(|i| (i as f64 - 2.0) / 64.0).collect();
        let line = command(3, &u);
        assert_eq!(line.matches(',').count(), 1 + d, "{line}");
        assert_eq!(
            decode_all(line.as_bytes()),
            vec![Ok(Frame::Command {
                seq: 3,
                sections: n,
                u: sh(&u)
            })]
        );
        for p in [None, Some([0.1, -0.2, 0.3])] {
            let q: Vec<f64> = (0..d).map(|i| i as f64 / 8.0).collect();
            let m = Measurement {
                ack: 42,
                sections: n,
                q: sh(&q),
                u_applied: sh(&u),
                p,
            };
            let line = encode_measurement(&m);
            assert!(line.len() < MAX_LINE, "{line}");
            assert_eq!(decode_all(line.as_bytes()), vec![Ok(Frame::Measurement(m))]);
        }
    }
    // Only the robot's entries go on the wire.
    let mut u = sh(&[0.1, 0.2, 0.3]);
    u[5] = 7.0;
    assert_eq!(
        encode_command(1, 1, &u),
        encode_command(1, 1, &sh(&[0.1, 0.2, 0.3]))
    );
}

#[test]
fn non_finite_and_huge_inputs_are_safe() {
    let line = command(1, &[f64::NAN, f64::INFINITY, -1e300]);
    let f = decode_all(line.as_bytes());
    assert_eq!(
        f,
        vec![Ok(Frame::Command {
            seq: 1,
            sections: 1,
            u: sh(&[0.0, 0.0, -INPUT_LIMIT])
        })]
    );
    assert!(line.len() <= MAX_LINE);
}

#[test]
fn worst_case_frames_fit_the_line_limit() {
    let big = -MEASUREMENT_LIMIT;
    let m = Measurement {
        ack: 999_999_999_999, // the largest ack below 10^12
        sections: MAX_SECTIONS,
        q: Shape::repeat(big),
        u_applied: Shape::repeat(big),
        p: Some([big; 3]),
    };
    // The device may end lines with \r\n: one byte more.
    assert_eq!(encode_measurement(&m).len() + 1, MAX_LINE);
    let u = encode_command(u64::MAX, MAX_SECTIONS, &Shape::repeat(-INPUT_LIMIT));
    assert!(u.len() < MAX_LINE, "{u} (+ a \\r must fit)");
}

#[test]
fn hello_and_error() {
    let h = encode_host_hello(1);
    assert_eq!(h, "$H,2,1*4B\n");
    assert_eq!(
        decode_all(encode_device_hello(2, "fake dev!").as_bytes()),
        vec![Ok(Frame::Hello {
            version: 2,
            sections: Some(2),
            name: "fakedev".into()
        })]
    );
    // A version-1 device's answer still decodes, so the bridge can name it.
    assert_eq!(
        decode_all(encode_device_hello_version(1, 1, "old").as_bytes()),
        vec![Ok(Frame::Hello {
            version: 1,
            sections: None,
            name: "old".into()
        })]
    );
    assert_eq!(decode_all(b"$H,1*55\n").len(), 1);
    assert!(matches!(
        decode_all(b"$H,1*55\n")[0],
        Ok(Frame::Hello { version: 1, .. })
    ));
    // Bad section counts are bad fields.
    for bad in ["H,2,0,x", "H,2,5,x", "H,2"] {
        assert_eq!(
            decode_all(wrap(bad).as_bytes()),
            vec![Err(Reject::BadFields)]
        );
    }
    assert_eq!(
        decode_all(encode_device_error("motor hot, stop").as_bytes()),
        vec![Ok(Frame::DeviceError("motor hot stop".into()))]
    );
}

#[test]
fn crlf_and_lower_case_checksum_accepted() {
    let line = command(3, &[0.0, 0.0, 0.0]);
    let lower = line.trim_end().to_lowercase().replace("$u", "$U") + "\r\n";
    assert!(matches!(
        decode_all(lower.as_bytes())[..],
        [Ok(Frame::Command { seq: 3, .. })]
    ));
}

#[test]
fn rejects_are_classified() {
    let good = command(9, &[0.1, 0.2, 0.3]);
    let mut bad_sum = good.clone().into_bytes();
    bad_sum[3] = b'8'; // seq 9 → 8, checksum unchanged
    assert_eq!(decode_all(&bad_sum), vec![Err(Reject::Checksum)]);
    assert_eq!(decode_all(b"hello world\n"), vec![Err(Reject::Malformed)]);
    assert_eq!(decode_all(b"$U,1,2,3*\n"), vec![Err(Reject::Malformed)]);
    assert_eq!(decode_all(b"\xff\xfe\x00\n"), vec![Err(Reject::Malformed)]);
    let nan = wrap("Q,1,nan,0,0,0,0,0");
    assert_eq!(decode_all(nan.as_bytes()), vec![Err(Reject::BadFields)]);
    for bad in [
        "Q,1,0,0",             // too short
        "Q,1,0,0,0,0,0,0,0,0", // 10 fields: no d fits
        "U,1,0,0,0,0",         // 4 inputs: even
        "U,1,0",               // 1 input
        "U",
        "Q",
        "Z,1",
    ] {
        assert_eq!(
            decode_all(wrap(bad).as_bytes()),
            vec![Err(Reject::BadFields)],
            "{bad}"
        );
    }
    // More than MAX_SECTIONS sections: 11 inputs.
    let eleven = format!("U,1{}", ",0".repeat(11));
    assert_eq!(
        decode_all(wrap(&eleven).as_bytes()),
        vec![Err(Reject::BadFields)]
    );
}

#[test]
fn garbage_between_frames_does_not_lose_frames() {
    let mut stream = Vec::new();
    stream.extend_from_slice(b"\x00\x01garbage\xff");
    stream.extend_from_slice(vec![b'x'; 1000].as_slice()); // overlong
    stream.push(b'\n');
    stream.extend_from_slice(command(1, &[0.1, 0.0, 0.0]).as_bytes());
    stream.extend_from_slice(b"\n\n$$$*\n");
    stream.extend_from_slice(command(2, &[0.2, 0.0, 0.0]).as_bytes());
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
    let line = command(5, &[0.01, 0.02, 0.03]);
    let mut d = Decoder::new();
    let mut v = Vec::new();
    for b in line.as_bytes() {
        d.feed(std::slice::from_ref(b), &mut |r| v.push(r));
    }
    assert_eq!(v.len(), 1);
    assert!(v[0].is_ok());
}

#[test]
fn sensor_frames_round_trip_and_bad_ones_are_rejected() {
    let tip = SensorFrame {
        age_us: 48_250,
        reading: SensorReading::Tip([0.5, -0.25, 1.125]),
    };
    let length = SensorFrame {
        age_us: 0,
        reading: SensorReading::Length(0.875),
    };
    let (a, b) = (encode_sensor(&tip), encode_sensor(&length));
    assert!(
        a.starts_with("$T,48250,0.500000,-0.250000,1.125000*"),
        "{a}"
    );
    assert!(b.starts_with("$L,0,0.875000*"), "{b}");
    let all = format!("{a}{b}");
    assert_eq!(
        decode_all(all.as_bytes()),
        vec![Ok(Frame::Sensor(tip)), Ok(Frame::Sensor(length))]
    );
    // A missing coordinate, a negative age, NaN.
    for body in ["T,10,0.5,0.5", "T,-1,0.5,0.5,0.5", "L,10,nan", "L,10"] {
        let line = wrap(body);
        assert_eq!(
            decode_all(line.as_bytes()),
            vec![Err(Reject::BadFields)],
            "{body}"
        );
    }
}
