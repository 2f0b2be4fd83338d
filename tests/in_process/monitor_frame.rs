//! `sprout monitor`'s frame, rendered into a ratatui `TestBackend` from a
//! recorded message stream with its own clock (no processes, no timing):
//! 5 s of a 1 kHz plant, a 10 Hz controller and a 20 Hz reference, then
//! the controller goes silent and the watchdog fires.

use nalgebra::Vector3;
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use sprout::ops::monitor::{Monitor, buffer_text, render};
use sprout_common::sections::{Shape, shape_from3};
use sprout_ipc::msg::{ControlInput, PlantFlags, PlantState, PredictedPath, ReferenceWindow};

const MS: u64 = 1_000_000;

fn frame(m: &Monitor, now: u64) -> String {
    let mut term = Terminal::new(TestBackend::new(100, 24)).unwrap();
    term.draw(|f| render(f, m, now)).unwrap();
    buffer_text(term.backend().buffer())
}

/// The rate column of a topic's row (Hz).
fn rate(text: &str, topic: &str) -> f64 {
    let row = text
        .lines()
        .find(|l| l.trim_start_matches('│').trim_start().starts_with(topic))
        .unwrap_or_else(|| panic!("no {topic} row:\n{text}"));
    let hz = row.split(" Hz").next().unwrap();
    hz.split_whitespace().last().unwrap().parse().unwrap()
}

#[test]
fn frame_shows_rates_solve_times_flags_and_the_watchdog_episode() {
    let mut m = Monitor::new("lab1", 5.0);
    let base = 1_000 * MS;
    let p = Vector3::new(0.1, 0.0, 0.5);
    let q = Vector3::new(0.5, 0.1, 0.0);
    let mut input_seq = 0;
    // 5 s: states every 1 ms, windows every 50 ms, inputs every 100 ms.
    for k in 0..5000u64 {
        let now = base + k * MS;
        let t = k as f64 * 1e-3;
        if k % 50 == 0 {
            let pts = vec![
                sprout_common::ReferencePoint {
                    p: p + Vector3::new(0.0, 0.0, 0.002),
                    q
                };
                10
            ];
            let mut w = ReferenceWindow::from_points(k / 50 + 1, t, 0.1, &pts).unwrap();
            w.stamp_ns = now;
            m.window(&w, now);
        }
        let flags = if input_seq == 0 {
            PlantFlags::SAFE_INPUT | PlantFlags::NO_INPUT_YET
        } else {
            PlantFlags::NONE
        };
        let mut s = PlantState::new(k + 1, t, 1, &shape_from3(&q), &p, &Shape::zeros(), flags);
        s.stamp_ns = now;
        s.input_seq = input_seq;
        s.input_received_ns = now;
        m.state(&s, now);
        if k % 100 == 0 {
            input_seq += 1;
            let mut i = ControlInput::answering(input_seq, &s, now + 20_000, &Shape::zeros());
            i.stamp_ns = now + 1_234_000;
            i.solve_time_us = if input_seq % 4 == 0 { 1500.0 } else { 1000.0 };
            m.input(&i, now + 1_234_000);
            let path = PredictedPath {
                seq: input_seq,
                ..PredictedPath::EMPTY
            };
            m.plan(&path, now + 1_240_000);
        }
    }
    let now = base + 5000 * MS;
    let text = frame(&m, now);
    assert!(text.contains("instance lab1"), "{text}");
    let (state, input, reference) = (
        rate(&text, "state"),
        rate(&text, "input"),
        rate(&text, "reference"),
    );
    assert!(
        (995.0..=1005.0).contains(&state),
        "state {state} Hz\n{text}"
    );
    assert!((9.0..=11.0).contains(&input), "input {input} Hz\n{text}");
    let plan = rate(&text, "plan");
    assert!((9.0..=11.0).contains(&plan), "plan {plan} Hz\n{text}");
    assert!(
        (19.0..=21.0).contains(&reference),
        "reference {reference} Hz\n{text}"
    );
    assert!(
        text.contains("solve time p50 1000 µs  p99 1500 µs"),
        "{text}"
    );
    assert!(text.contains("state → controller p50 20 µs"), "{text}");
    assert!(text.contains("tip error 2.0 mm"), "{text}");
    assert!(text.contains("flags none"), "{text}");
    assert!(text.contains("waiting for the first input"), "{text}");
    assert!(text.contains("first input taken"), "{text}");
    // The controller goes silent: 0.5 s of safe-input states.
    for k in 5000..5500u64 {
        let now = base + k * MS;
        let flags = PlantFlags::SAFE_INPUT | PlantFlags::STALE_INPUT;
        let mut s = PlantState::new(
            k + 1,
            k as f64 * 1e-3,
            1,
            &shape_from3(&q),
            &p,
            &Shape::zeros(),
            flags,
        );
        s.stamp_ns = now;
        s.input_seq = input_seq;
        m.state(&s, now);
    }
    let now = base + 5500 * MS;
    m.tick(now);
    let text = frame(&m, now);
    assert!(
        text.contains("t =     5.000 s  watchdog: safe input u = 0"),
        "{text}"
    );
    assert!(text.contains("flags SAFE_INPUT | STALE_INPUT"), "{text}");
    // The input's last message is 0.6 s old (last at 4.9 s + 1.234 ms).
    assert!(text.contains("0.599 s"), "{text}");
    assert_eq!(text.matches("watchdog: safe input").count(), 1, "{text}");
}
