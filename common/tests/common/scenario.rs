//! Scenario schema: built-ins load, unknown keys and bad values are rejected
//! with an error that names the key.

use sprout_common::Scenario;
use sprout_common::builtin;
use sprout_common::scenario::{MAX_HORIZON, ScenarioError};

/// A minimal valid document: `top` goes before the first table, `tables`
/// after `[reference]`.
fn doc(top: &str, tables: &str) -> String {
    format!(
        r#"name = "t"
duration = 1.0
initial = {{ s = 0.4, theta = 0.0, phi = 0.0 }}
{top}

[reference]
kind = "goal"
position = [1.0, 1.0, 1.0]

{tables}
"#
    )
}

fn parse(top: &str, tables: &str) -> Result<Scenario, ScenarioError> {
    Scenario::from_toml(&doc(top, tables), "test.toml")
}

/// Expect an `Invalid` error for `key`, with the key in the message.
fn assert_invalid(top: &str, tables: &str, key: &str) {
    match parse(top, tables) {
        Err(e @ ScenarioError::Invalid { .. }) => {
            let ScenarioError::Invalid { key: k, .. } = &e else {
                unreachable!()
            };
            assert_eq!(k, key, "wrong key in {e}");
            let text = e.to_string();
            assert!(text.contains(key), "`{text}` does not name `{key}`");
            assert!(
                text.contains("test.toml"),
                "`{text}` does not name the source"
            );
        }
        other => panic!(
            "expected Invalid({key}) for\n{}\ngot {other:?}",
            doc(top, tables)
        ),
    }
}

/// Expect a `Parse` error whose message names `key`.
fn assert_unknown_key(top: &str, tables: &str, key: &str) {
    match parse(top, tables) {
        Err(e @ ScenarioError::Parse { .. }) => {
            let text = e.to_string();
            assert!(text.contains(key), "`{text}` does not name `{key}`");
            assert!(text.contains("unknown field"), "`{text}`");
        }
        other => panic!("expected a parse error naming `{key}`, got {other:?}"),
    }
}

#[test]
fn minimal_document_is_valid() {
    let s = parse("", "").unwrap();
    assert_eq!(s.name, "t");
    assert_eq!(s.ts, 0.1);
}

#[test]
fn every_builtin_parses_and_validates() {
    assert!(!builtin::NAMES.is_empty());
    for (i, name) in builtin::NAMES.iter().enumerate() {
        assert!(
            !builtin::NAMES[..i].contains(name),
            "duplicate built-in {name}"
        );
        let text = builtin::get(name).unwrap_or_else(|| panic!("get({name}) is None"));
        let s = Scenario::from_toml(text, name).unwrap_or_else(|e| panic!("{name}: {e}"));
        s.validate(name).unwrap();
        assert_eq!(
            &s.name, name,
            "built-in `{name}` declares name `{}`",
            s.name
        );
        assert!(s.steps() > 0, "{name}: no steps");
        // and through the public loader
        let loaded = Scenario::load(name).unwrap_or_else(|e| panic!("load({name}): {e}"));
        assert_eq!(loaded, s);
    }
}

#[test]
fn unknown_top_level_key_is_rejected() {
    assert_unknown_key("horizn = 10", "", "horizn");
}

#[test]
fn unknown_controller_key_is_rejected() {
    assert_unknown_key("", "[controller]\nhorizon = 10\nhorizn = 10", "horizn");
}

#[test]
fn unknown_keys_in_other_tables_are_rejected() {
    assert_unknown_key("", "[plant]\nrate = 100.0", "rate");
    assert_unknown_key("", "[bounds]\nu_mn = [0.0, 0.0, 0.0]", "u_mn");
    assert_unknown_key(
        "",
        "[controller.weights]\nq = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]\nr = [1.0, 1.0, 1.0]\nrr = 1",
        "rr",
    );
    assert_unknown_key("initial2 = 1", "", "initial2");
}

#[test]
fn min_greater_than_max_is_invalid() {
    for (name, lo, hi) in [
        ("u", "[0.0, 0.5, -0.1]", "[0.1, 0.1, 0.1]"),
        ("q", "[0.0, -3.0, 4.0]", "[10.0, 3.0, 3.0]"),
        ("p", "[5.0, -4.0, -4.0]", "[4.0, 4.0, 4.0]"),
    ] {
        let i = if name == "p" {
            0
        } else if name == "u" {
            1
        } else {
            2
        };
        assert_invalid(
            "",
            &format!("[bounds]\n{name}_min = {lo}\n{name}_max = {hi}"),
            &format!("bounds.{name}_min[{i}]"),
        );
    }
}

#[test]
fn horizon_zero_is_invalid() {
    assert_invalid("", "[controller]\nhorizon = 0", "controller.horizon");
}

#[test]
fn horizon_above_max_is_invalid() {
    assert!(parse("", &format!("[controller]\nhorizon = {MAX_HORIZON}")).is_ok());
    assert_invalid(
        "",
        &format!("[controller]\nhorizon = {}", MAX_HORIZON + 1),
        "controller.horizon",
    );
}

#[test]
fn nonpositive_ts_is_invalid() {
    for ts in ["0.0", "-0.0", "-0.1", "nan", "inf"] {
        assert_invalid(&format!("ts = {ts}"), "", "ts");
    }
}

#[test]
fn negative_obstacle_radius_is_invalid() {
    assert!(
        parse(
            "obstacles = [{ center = [0.5, 0.5, 0.5], radius = 0.0 }]",
            ""
        )
        .is_ok()
    );
    assert_invalid(
        "obstacles = [{ center = [0.5, 0.5, 0.5], radius = -0.1 }]",
        "",
        "obstacles[0].radius",
    );
    assert_invalid(
        "obstacles = [{ center = [0.5, 0.5, 0.5], radius = 0.1 }, \
         { center = [0.0, 0.0, 1.0], radius = -1e-9 }]",
        "",
        "obstacles[1].radius",
    );
}

#[test]
fn missing_file_is_an_io_error() {
    let path = "/nonexistent-sprout-dir/no-such-scenario.toml";
    match Scenario::load(path) {
        Err(e @ ScenarioError::Io(..)) => assert!(e.to_string().contains(path), "{e}"),
        other => panic!("expected Io, got {other:?}"),
    }
}

#[test]
fn unknown_name_is_unknown() {
    match Scenario::load("no-such-scenario") {
        Err(e @ ScenarioError::Unknown(..)) => {
            let text = e.to_string();
            assert!(text.contains("no-such-scenario"), "{text}");
            for name in builtin::NAMES {
                assert!(text.contains(name), "`{text}` does not list `{name}`");
            }
        }
        other => panic!("expected Unknown, got {other:?}"),
    }
    assert!(builtin::get("no-such-scenario").is_none());
}

#[test]
fn a_run_of_more_than_max_steps_is_invalid_and_names_duration() {
    // duration = 1 s at ts = 1e-9 s: 1e9 steps (this used to abort the
    // process allocating the trajectory).
    assert_invalid("ts = 1e-9", "", "duration");
    let long = doc("", "").replace("duration = 1.0", "duration = 1e12");
    let e = Scenario::from_toml(&long, "test.toml").unwrap_err();
    assert!(
        matches!(&e, ScenarioError::Invalid { key, .. } if key == "duration"),
        "{e}"
    );
    assert!(e.to_string().contains("1000000"), "{e}");
    // The largest allowed run still validates.
    let ok = doc("ts = 0.1", "").replace(
        "duration = 1.0",
        &format!(
            "duration = {}",
            0.1 * sprout_common::scenario::MAX_STEPS as f64
        ),
    );
    Scenario::from_toml(&ok, "test.toml").expect("MAX_STEPS steps are allowed");
}

#[test]
fn an_initial_configuration_outside_its_bounds_is_invalid() {
    for (initial, key) in [
        ("{ s = -1.0, theta = 0.0, phi = 0.0 }", "initial.s"),
        ("{ s = 0.4, theta = 4.0, phi = 0.0 }", "initial.theta"),
        ("{ s = 0.4, theta = 0.0, phi = -3.5 }", "initial.phi"),
    ] {
        let text = doc("", "").replace(
            "initial = { s = 0.4, theta = 0.0, phi = 0.0 }",
            &format!("initial = {initial}"),
        );
        match Scenario::from_toml(&text, "test.toml") {
            Err(e @ ScenarioError::Invalid { .. }) => {
                let msg = e.to_string();
                assert!(
                    msg.contains(key) && msg.contains("outside its bounds"),
                    "{msg}"
                );
            }
            other => panic!("expected Invalid({key}) for {initial}, got {other:?}"),
        }
    }
    // Without constraints there are no bounds to be outside of.
    let text = doc("", "[controller]\nconstraints = false").replace(
        "initial = { s = 0.4, theta = 0.0, phi = 0.0 }",
        "initial = { s = -1.0, theta = 0.0, phi = 0.0 }",
    );
    Scenario::from_toml(&text, "test.toml").expect("unconstrained: any finite start");
}

/// `avoid` and `body_radius` (`docs/model.md` §6): defaults, spellings,
/// and the values that are rejected with the key named.
#[test]
fn avoid_and_body_radius_keys() {
    use sprout_common::scenario::AvoidMode;
    let base = r#"
name = "keys"
duration = 1.0
initial = { s = 0.4, theta = 0.0, phi = 0.0 }
tip_radius = 0.05
obstacles = [{ center = [0.5, 0.5, 0.5], radius = 0.1 }]
[reference]
kind = "goal"
position = [1.0, 1.0, 1.0]
"#;
    let s = sprout_common::Scenario::from_toml(base, "keys").unwrap();
    assert_eq!((s.avoid, s.body_radius()), (AvoidMode::Body, 0.05));
    let with = |extra: &str| {
        sprout_common::Scenario::from_toml(
            &base.replace("tip_radius = 0.05", &format!("tip_radius = 0.05\n{extra}")),
            "keys",
        )
    };
    let s = with("avoid = \"tip\"\nbody_radius = 0.02").unwrap();
    assert_eq!((s.avoid, s.body_radius()), (AvoidMode::Tip, 0.02));
    let e = with("body_radius = -0.1").unwrap_err().to_string();
    assert!(e.contains("body_radius"), "{e}");
    assert!(with("avoid = \"elbow\"").is_err());
    // A body tube so wide that the sphere reaches the base.
    let e = with("body_radius = 0.8").unwrap_err().to_string();
    assert!(e.contains("obstacles[0]") && e.contains("base"), "{e}");
}

// ---------------------------------------------------------------------------
// Multi-section robots (`docs/model.md` §7): `proximal_lengths`,
// per-section `initial`, `section_bounds`
// ---------------------------------------------------------------------------

/// `doc` with `initial` replaced.
fn with_initial(initial: &str, top: &str, tables: &str) -> String {
    doc(top, tables).replace(
        "initial = { s = 0.4, theta = 0.0, phi = 0.0 }",
        &format!("initial = {initial}"),
    )
}

fn parse_initial(initial: &str, top: &str, tables: &str) -> Result<Scenario, ScenarioError> {
    Scenario::from_toml(&with_initial(initial, top, tables), "test.toml")
}

/// Expect `Invalid(key)` whose message also contains every `words`.
fn assert_invalid_initial(initial: &str, top: &str, tables: &str, key: &str, words: &[&str]) {
    match parse_initial(initial, top, tables) {
        Err(e @ ScenarioError::Invalid { .. }) => {
            let ScenarioError::Invalid { key: k, .. } = &e else {
                unreachable!()
            };
            let text = e.to_string();
            assert_eq!(k, key, "wrong key in {text}");
            assert!(text.contains(key), "`{text}` does not name `{key}`");
            for w in words {
                assert!(text.contains(w), "`{text}` does not say `{w}`");
            }
        }
        other => panic!("expected Invalid({key}) for {initial} / {top} / {tables}, got {other:?}"),
    }
}

#[test]
fn a_file_without_the_section_keys_is_one_section() {
    use sprout_common::sections::{SectionLayout, shape_from3};
    use sprout_common::types::ShapeBounds;
    for text in [
        doc("", ""),
        with_initial("{ s = 0.7, theta = -0.3, phi = 1.2 }", "", ""),
        with_initial("{ s = 0.7, theta = [-0.3], phi = [1.2] }", "", ""),
    ] {
        let s = Scenario::from_toml(&text, "test.toml").unwrap();
        assert_eq!(s.layout(), SectionLayout::SINGLE);
        assert_eq!(s.initial_shape(), shape_from3(&s.initial.to_vector()));
        assert_eq!(
            s.shape_bounds(),
            s.effective_bounds().for_layout(&SectionLayout::SINGLE)
        );
        // Serialises without the section keys and parses back to the same.
        let out = toml::to_string(&s).unwrap();
        assert!(!out.contains("proximal_lengths") && !out.contains("section_bounds"));
        assert_eq!(Scenario::from_toml(&out, "again").unwrap(), s);
    }
    let s = parse_initial("{ s = 0.7, theta = -0.3, phi = 1.2 }", "", "").unwrap();
    assert_eq!(
        s.initial.to_vector(),
        nalgebra::Vector3::new(0.7, -0.3, 1.2)
    );
    let free = Scenario::from_toml(&doc("", "[controller]\nconstraints = false"), "t").unwrap();
    assert_eq!(
        free.shape_bounds(),
        ShapeBounds::unbounded(&SectionLayout::SINGLE)
    );
    // Every built-in of the report is one section (the multi-section
    // built-ins say so in their name).
    for name in builtin::NAMES {
        let want = match *name {
            "two-section-around" | "two-section-cluttered" => 2,
            "three-section-tracking" => 3,
            _ => 1,
        };
        assert_eq!(
            Scenario::load(name).unwrap().layout().sections(),
            want,
            "{name}"
        );
    }
}

#[test]
fn a_three_section_robot() {
    use std::f64::consts::PI;
    let s = parse_initial(
        "{ s = 0.4, theta = [0.1, 0.0, -0.2], phi = [0.0, 1.0, 2.0] }",
        "proximal_lengths = [0.5, 0.3]",
        "[[section_bounds]]\n\
         [[section_bounds]]\ntheta = [-1.0, 1.0]\ntheta_rate = [-0.2, 0.1]\n\
         [[section_bounds]]\nphi = [-2.5, 2.5]\nphi_rate = [-0.05, 0.05]\n",
    )
    .unwrap();
    let layout = s.layout();
    assert_eq!((layout.sections(), layout.proximal()), (3, &[0.5, 0.3][..]));
    let q = s.initial_shape();
    assert_eq!(
        q.as_slice(),
        &[0.4, 0.1, 0.0, 0.0, 1.0, -0.2, 2.0, 0.0, 0.0]
    );
    let b = s.shape_bounds();
    let d = sprout_common::Bounds::default();
    // s, section 0 (defaults), section 1 θ, section 2 φ overridden.
    assert_eq!((b.q_min[0], b.q_max[0]), (d.q_min[0], d.q_max[0]));
    assert_eq!((b.q_min[1], b.q_max[1], b.u_min[1]), (-PI, PI, -PI / 10.0));
    assert_eq!((b.q_min[3], b.q_max[3]), (-1.0, 1.0));
    assert_eq!((b.u_min[3], b.u_max[3]), (-0.2, 0.1));
    assert_eq!((b.q_min[4], b.u_max[4]), (-PI, PI / 10.0));
    assert_eq!((b.q_min[6], b.q_max[6]), (-2.5, 2.5));
    assert_eq!((b.u_min[6], b.u_max[6]), (-0.05, 0.05));
    assert_eq!((b.q_min[7], b.q_max[8], b.u_min[8]), (0.0, 0.0, 0.0));
    assert_eq!(s.bounds_of_section(1)[0], [-1.0, 1.0]);
    // Round trip through TOML keeps every section key.
    let out = toml::to_string(&s).unwrap();
    assert_eq!(Scenario::from_toml(&out, "again").unwrap(), s);
    // Without constraints: no bounds on any of the 7 entries.
    let free = parse_initial(
        "{ s = 0.4, theta = [9.0, 0.0, 0.0], phi = [0.0, 0.0, 0.0] }",
        "proximal_lengths = [0.5, 0.3]",
        "[controller]\nconstraints = false",
    )
    .unwrap();
    let fb = free.shape_bounds();
    assert!(fb.q_max.rows(0, 7).iter().all(|v| *v == f64::INFINITY));
    assert!(fb.q_max.rows(7, 2).iter().all(|v| *v == 0.0));
}

#[test]
fn per_section_initial_values_must_match_the_section_count() {
    let three = "proximal_lengths = [0.5, 0.3]";
    assert_invalid_initial(
        "{ s = 0.4, theta = [0.0, 0.0], phi = [0.0, 0.0, 0.0] }",
        three,
        "",
        "initial.theta",
        &["2 values for 3 sections (proximal_lengths has 2 entries)"],
    );
    assert_invalid_initial(
        "{ s = 0.4, theta = [0.0, 0.0, 0.0], phi = [0.0, 0.0, 0.0, 0.0] }",
        three,
        "",
        "initial.phi",
        &["4 values for 3 sections"],
    );
    assert_invalid_initial(
        "{ s = 0.4, theta = [0.0, 0.0, 0.0], phi = 0.0 }",
        three,
        "",
        "initial.phi",
        &["single number", "one section", "3 values"],
    );
    assert_invalid_initial(
        "{ s = 0.4, theta = [0.0, 0.0], phi = [0.0, 0.0] }",
        "",
        "",
        "initial.theta",
        &["2 values for 1 section"],
    );
    assert_invalid_initial(
        "{ s = 0.4, theta = [], phi = 0.0 }",
        "",
        "",
        "initial.theta",
        &["0 values"],
    );
    assert_invalid_initial(
        "{ s = 0.4, theta = [0.0, nan], phi = [0.0, 0.0] }",
        "proximal_lengths = [0.5]",
        "",
        "initial.theta",
        &["finite"],
    );
    // Not a number or array: a parse error that says what is expected.
    let e = parse_initial("{ s = 0.4, theta = \"x\", phi = 0.0 }", "", "").unwrap_err();
    assert!(
        matches!(e, ScenarioError::Parse { .. }) && e.to_string().contains("array of numbers"),
        "{e}"
    );
}

#[test]
fn proximal_lengths_are_checked() {
    let init = |n: usize| {
        let v = vec!["0.0"; n].join(", ");
        format!("{{ s = 0.4, theta = [{v}], phi = [{v}] }}")
    };
    // Four sections are fine, five are refused.
    assert!(parse_initial(&init(4), "proximal_lengths = [0.1, 0.2, 0.3]", "").is_ok());
    assert_invalid_initial(
        &init(5),
        "proximal_lengths = [0.1, 0.2, 0.3, 0.4]",
        "",
        "proximal_lengths",
        &["5 sections", "4 supported"],
    );
    for bad in ["0.0", "-0.2", "nan", "inf"] {
        assert_invalid_initial(
            &init(3),
            &format!("proximal_lengths = [0.5, {bad}]"),
            "",
            "proximal_lengths[1]",
            &["> 0"],
        );
    }
}

#[test]
fn configuration_weights_need_one_section() {
    let two = "{ s = 0.4, theta = [0.0, 0.0], phi = [0.0, 0.0] }";
    let weights = |q: &str| format!("[controller.weights]\nq = {q}\nr = [0.5, 0.5, 0.5]");
    assert!(
        parse_initial(
            two,
            "proximal_lengths = [0.5]",
            &weights("[1.0, 1.0, 1.0, 0.0, 0.0, 0.0]")
        )
        .is_ok()
    );
    assert_invalid_initial(
        two,
        "proximal_lengths = [0.5]",
        &weights("[1.0, 1.0, 1.0, 0.0, 0.1, 0.0]"),
        "controller.weights.q[4]",
        &["one section"],
    );
    // One section keeps its configuration reference.
    assert!(parse("", &weights("[1.0, 1.0, 1.0, 0.0, 0.1, 0.0]")).is_ok());
}

#[test]
fn initial_must_be_inside_every_sections_bounds() {
    let two = "proximal_lengths = [0.5]";
    assert_invalid_initial(
        "{ s = 0.4, theta = [0.0, 4.0], phi = [0.0, 0.0] }",
        two,
        "",
        "initial.theta[1]",
        &["outside its bounds", "bounds.q_min[1]"],
    );
    assert_invalid_initial(
        "{ s = 0.4, theta = [0.0, 0.0], phi = [-3.5, 0.0] }",
        two,
        "",
        "initial.phi[0]",
        &["outside its bounds"],
    );
    assert_invalid_initial(
        "{ s = 0.4, theta = [0.0, 0.6], phi = [0.0, 0.0] }",
        two,
        "[[section_bounds]]\n[[section_bounds]]\ntheta = [-0.5, 0.5]",
        "initial.theta[1]",
        &["section_bounds[1].theta"],
    );
    assert_invalid_initial(
        "{ s = -0.1, theta = [0.0, 0.0], phi = [0.0, 0.0] }",
        two,
        "",
        "initial.s",
        &["outside its bounds"],
    );
}

#[test]
fn section_bounds_are_checked() {
    let two = "proximal_lengths = [0.5]";
    let init = "{ s = 0.4, theta = [0.0, 0.0], phi = [0.0, 0.0] }";
    assert_invalid_initial(
        init,
        two,
        "[[section_bounds]]\ntheta = [-1.0, 1.0]",
        "section_bounds",
        &["1 entries for 2 sections"],
    );
    assert_invalid_initial(
        init,
        two,
        "[[section_bounds]]\n[[section_bounds]]\nphi_rate = [0.1, -0.1]",
        "section_bounds[1].phi_rate",
        &["min 0.1 > max -0.1"],
    );
    assert_invalid_initial(
        "{ s = 0.4, theta = 0.0, phi = 0.0 }",
        "",
        "[[section_bounds]]\ntheta = [-1.0, 1.0]",
        "section_bounds",
        &["multi-section"],
    );
    assert_unknown_key(
        "proximal_lengths = [0.5]",
        "[[section_bounds]]\nthetta = [-1.0, 1.0]",
        "thetta",
    );
}

#[test]
fn actuator_keys_are_checked_and_named() {
    let a = |body: &str| format!("[plant.actuators]\n{body}");
    assert!(parse("", &a("lag = [0.1]\ndelay = 0.05")).is_ok());
    assert!(parse("", &a("lag = [0.1, 0.2, 0.0]")).is_ok());
    assert_invalid("", &a("lag = [0.1, 0.2]"), "plant.actuators.lag");
    assert_invalid("", &a("lag = [-0.1]"), "plant.actuators.lag");
    assert_invalid("", &a("delay = -0.01"), "plant.actuators.delay");
    assert_invalid("", &a("delay = 2.0"), "plant.actuators.delay");
    assert_unknown_key("", &a("tau = 0.1"), "tau");
    let ideal = parse("", "").unwrap();
    assert!(ideal.plant.actuators.is_ideal());
}
