//! [`Scenario::validate`]: every value checked, the offending key named.
//!
//! One function per scenario table, called in a fixed order from
//! [`Scenario::validate`]: a scenario with several bad values reports the
//! first of them, so the order is part of the behaviour. A new table adds
//! one function here and one line in `validate`.

use super::*;

impl Scenario {
    /// Check every value of a parsed scenario; the error names the key
    /// (`source_name` labels it).
    pub fn validate(&self, source_name: &str) -> Result<(), ScenarioError> {
        let check = Check { source_name };
        run(self, &check)?;
        let layout = geometry(self, &check)?;
        initial(&self.initial, &layout, &check)?;
        section_bounds(&self.section_bounds, &layout, &check)?;
        obstacles(self, &check)?;
        bounds(self, &layout, &check)?;
        controller(&self.controller, &layout, &check)?;
        planner(&self.planner, &check)?;
        planned_start(self, &layout, &check)?;
        plant(&self.plant, &check)?;
        actuators(&self.plant.actuators, layout.dof(), &check)?;
        reference(&self.reference, &check)?;
        stop_at_goal(self, &check)?;
        robustness(self.robustness.as_ref(), &check)?;
        Ok(())
    }
}

/// Builds the errors of one scenario: every check names only its key and
/// the problem, the source name is added here.
struct Check<'a> {
    source_name: &'a str,
}

impl Check<'_> {
    fn bad(&self, key: &str, problem: impl Into<String>) -> ScenarioError {
        ScenarioError::Invalid {
            source_name: self.source_name.to_string(),
            key: key.to_string(),
            problem: problem.into(),
        }
    }

    fn finite_pos(&self, key: &str, v: f64) -> Result<(), ScenarioError> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(self.bad(key, format!("must be a finite number > 0, got {v}")))
        }
    }
}

/// How the section count was given, for messages about per-section arrays.
fn sections_note(n: usize) -> String {
    if n == 1 {
        "no proximal_lengths: one section".to_string()
    } else {
        format!("proximal_lengths has {} entries", n - 1)
    }
}

/// `ts`, `duration`, `goal_tolerance`: the run's clock and its stop rule.
fn run(s: &Scenario, check: &Check) -> Result<(), ScenarioError> {
    check.finite_pos("ts", s.ts)?;
    check.finite_pos("duration", s.duration)?;
    let steps = s.duration / s.ts;
    if steps > MAX_STEPS as f64 {
        return Err(check.bad(
            "duration",
            format!(
                "{} s at ts = {} s is {steps:.3e} controller steps, more than {MAX_STEPS} \
                 (a run's samples are kept in memory)",
                s.duration, s.ts
            ),
        ));
    }
    check.finite_pos("goal_tolerance", s.goal_tolerance)
}

/// `tip_radius`, `body_radius`, `proximal_lengths`: the robot's geometry,
/// returned as its layout for the per-section checks that follow.
fn geometry(s: &Scenario, check: &Check) -> Result<SectionLayout, ScenarioError> {
    if !(s.tip_radius.is_finite() && s.tip_radius >= 0.0) {
        return Err(check.bad("tip_radius", format!("must be ≥ 0, got {}", s.tip_radius)));
    }
    if let Some(rb) = s.body_radius
        && !(rb.is_finite() && rb >= 0.0)
    {
        return Err(check.bad("body_radius", format!("must be ≥ 0, got {rb}")));
    }
    SectionLayout::new(&s.proximal_lengths).map_err(|e| match e {
        crate::sections::LayoutError::TooManySections { given } => check.bad(
            "proximal_lengths",
            format!(
                "{given} entries make {} sections, more than the {MAX_SECTIONS} supported",
                given + 1
            ),
        ),
        crate::sections::LayoutError::BadLength { index, value } => check.bad(
            &format!("proximal_lengths[{index}]"),
            format!("must be a finite length > 0 (m), got {value}"),
        ),
    })
}

/// `initial`: one value per section, every value finite.
fn initial(
    initial: &InitialShape,
    layout: &SectionLayout,
    check: &Check,
) -> Result<(), ScenarioError> {
    let n = layout.sections();
    let angles = [
        ("initial.theta", &initial.theta),
        ("initial.phi", &initial.phi),
    ];
    for (key, values) in angles {
        match values {
            PerSection::One(_) if n > 1 => {
                return Err(check.bad(
                    key,
                    format!(
                        "a single number is accepted for one section only; give an array \
                         of {n} values ({})",
                        sections_note(n)
                    ),
                ));
            }
            PerSection::Each(v) if v.len() != n => {
                return Err(check.bad(
                    key,
                    format!(
                        "{} value{} for {n} section{} ({})",
                        v.len(),
                        if v.len() == 1 { "" } else { "s" },
                        if n == 1 { "" } else { "s" },
                        sections_note(n)
                    ),
                ));
            }
            _ => {}
        }
    }
    if !initial.s.is_finite() {
        return Err(check.bad("initial.s", "must be finite"));
    }
    for (key, values) in angles {
        if values.values().iter().any(|v| !v.is_finite()) {
            return Err(check.bad(key, "must be finite"));
        }
    }
    Ok(())
}

/// `[[section_bounds]]`: none, or one ordered table per section of a
/// multi-section robot.
fn section_bounds(
    section_bounds: &[SectionBounds],
    layout: &SectionLayout,
    check: &Check,
) -> Result<(), ScenarioError> {
    if section_bounds.is_empty() {
        return Ok(());
    }
    let n = layout.sections();
    if n == 1 {
        return Err(check.bad(
            "section_bounds",
            "is for multi-section robots (proximal_lengths); one section's \
             bounds are `bounds`",
        ));
    }
    if section_bounds.len() != n {
        return Err(check.bad(
            "section_bounds",
            format!(
                "{} entries for {n} sections ({}); give one per section or none",
                section_bounds.len(),
                sections_note(n)
            ),
        ));
    }
    for (i, sb) in section_bounds.iter().enumerate() {
        for (name, pair) in [
            ("theta", sb.theta),
            ("phi", sb.phi),
            ("theta_rate", sb.theta_rate),
            ("phi_rate", sb.phi_rate),
        ] {
            if let Some([lo, hi]) = pair
                && (lo.is_nan() || hi.is_nan() || lo > hi)
            {
                return Err(check.bad(
                    &format!("section_bounds[{i}].{name}"),
                    format!("min {lo} > max {hi}"),
                ));
            }
        }
    }
    Ok(())
}

/// `[[obstacles]]`: finite spheres, and (whole-body avoidance with
/// constraints) none containing the fixed base, where the OCP would be
/// infeasible from the first sample.
fn obstacles(s: &Scenario, check: &Check) -> Result<(), ScenarioError> {
    for (i, o) in s.obstacles.iter().enumerate() {
        if !(o.radius.is_finite() && o.radius >= 0.0) {
            return Err(check.bad(
                &format!("obstacles[{i}].radius"),
                format!("must be ≥ 0, got {}", o.radius),
            ));
        }
        if o.center.iter().any(|c| !c.is_finite()) {
            return Err(check.bad(&format!("obstacles[{i}].center"), "must be finite"));
        }
    }
    if s.avoid == AvoidMode::Body && s.controller.constraints {
        let rb = s.body_radius();
        for (i, o) in s.obstacles.iter().enumerate() {
            let d = o.center_vector().norm();
            if d < o.radius + rb {
                return Err(check.bad(
                    &format!("obstacles[{i}]"),
                    format!(
                        "contains the robot's fixed base: its centre is {d:.6} m from the \
                         base, less than radius {} + body_radius {rb}; whole-body \
                         avoidance (avoid = \"body\", docs/model.md §6) is infeasible from \
                         the start",
                        o.radius
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// `[bounds]`: ordered pairs; with constraints on, the initial shape inside
/// the bounds in use and `ṡ ≥ 0`.
fn bounds(s: &Scenario, layout: &SectionLayout, check: &Check) -> Result<(), ScenarioError> {
    let b = &s.bounds;
    for (name, lo, hi) in [
        ("u", b.u_min, b.u_max),
        ("q", b.q_min, b.q_max),
        ("p", b.p_min, b.p_max),
    ] {
        for i in 0..3 {
            if lo[i].is_nan() || hi[i].is_nan() || lo[i] > hi[i] {
                return Err(check.bad(
                    &format!("bounds.{name}_min[{i}]"),
                    format!("min {} > max {}", lo[i], hi[i]),
                ));
            }
        }
    }
    if !s.controller.constraints {
        return Ok(());
    }
    initial_inside_bounds(s, layout, check)?;
    if b.u_min[0] < 0.0 {
        return Err(check.bad(
            "bounds.u_min[0]",
            format!(
                "ṡ ≥ 0 always (the robot cannot retract), got {}",
                b.u_min[0]
            ),
        ));
    }
    Ok(())
}

/// Every entry of `q_0` inside the bounds the controller will use; the
/// error names the initial entry and where its bounds came from.
fn initial_inside_bounds(
    s: &Scenario,
    layout: &SectionLayout,
    check: &Check,
) -> Result<(), ScenarioError> {
    let n = layout.sections();
    let q0 = s.initial_shape();
    let qb = s.shape_bounds();
    for k in 0..layout.dof() {
        // Section i's entries are keyed `initial.theta[i]` (n > 1).
        let (key, i, which) = match k {
            0 => ("initial.s".to_string(), 0, 0),
            k => {
                let (i, which) = ((k - 1) / 2, 2 - k % 2);
                let name = if which == 1 { "theta" } else { "phi" };
                let key = if n == 1 {
                    format!("initial.{name}")
                } else {
                    format!("initial.{name}[{i}]")
                };
                (key, i, which)
            }
        };
        let (lo, hi) = (qb.q_min[k], qb.q_max[k]);
        if !(lo <= q0[k] && q0[k] <= hi) {
            let source = if k > 0 && !s.section_bounds.is_empty() {
                let name = if which == 1 { "theta" } else { "phi" };
                format!(
                    "section_bounds[{i}].{name}, else bounds.q_min[{which}], \
                     bounds.q_max[{which}]"
                )
            } else {
                format!("bounds.q_min[{which}], bounds.q_max[{which}]")
            };
            return Err(check.bad(
                &key,
                format!(
                    "{} is outside its bounds [{lo}, {hi}] ({source}); the robot \
                     cannot start there",
                    q0[k]
                ),
            ));
        }
    }
    Ok(())
}

/// `[controller]`: a horizon that fits a reference window, a solver that
/// can stop, and weights that keep the QP strictly convex.
fn controller(
    c: &ControllerSpec,
    layout: &SectionLayout,
    check: &Check,
) -> Result<(), ScenarioError> {
    if c.horizon == 0 {
        return Err(check.bad("controller.horizon", "must be ≥ 1"));
    }
    if c.horizon > MAX_HORIZON {
        return Err(check.bad(
            "controller.horizon",
            format!(
                "{} exceeds the largest reference window ({MAX_HORIZON})",
                c.horizon
            ),
        ));
    }
    if c.max_sqp_iterations == 0 {
        return Err(check.bad("controller.max_sqp_iterations", "must be ≥ 1"));
    }
    check.finite_pos("controller.kkt_tolerance", c.kkt_tolerance)?;
    if !(c.time_budget.is_finite() && c.time_budget >= 0.0) {
        return Err(check.bad("controller.time_budget", "must be ≥ 0"));
    }
    for (i, w) in c.weights.q.iter().enumerate() {
        if !(w.is_finite() && *w >= 0.0) {
            return Err(check.bad(&format!("controller.weights.q[{i}]"), "must be ≥ 0"));
        }
    }
    let n = layout.sections();
    if n > 1 {
        for i in 3..6 {
            if c.weights.q[i] != 0.0 {
                return Err(check.bad(
                    &format!("controller.weights.q[{i}]"),
                    format!(
                        "must be 0 for a robot of {n} sections: a configuration \
                         reference [s, θ, φ] exists only for one section, got {}",
                        c.weights.q[i]
                    ),
                ));
            }
        }
    }
    for (i, w) in c.weights.r.iter().enumerate() {
        if !(w.is_finite() && *w > 0.0) {
            return Err(check.bad(
                &format!("controller.weights.r[{i}]"),
                "must be > 0 (keeps the QP strictly convex)",
            ));
        }
    }
    Ok(())
}

/// `[planner]`.
fn planner(p: &planner::PlannerConfig, check: &Check) -> Result<(), ScenarioError> {
    p.validate()
        .map_err(|(key, problem)| check.bad(&key, problem))
}

/// With the planner on, the start configuration clear of every obstacle
/// (dense body clearance ≥ 0, docs/model.md §6): a growth path cannot
/// begin inside a sphere, and the robot cannot retract out of it.
fn planned_start(s: &Scenario, layout: &SectionLayout, check: &Check) -> Result<(), ScenarioError> {
    if !s.plans() {
        return Ok(());
    }
    let q0 = s.initial_shape();
    for (i, o) in s.obstacles.iter().enumerate() {
        let c = crate::sections::shape_body_clearance(
            layout,
            &q0,
            std::slice::from_ref(o),
            s.body_radius(),
            s.tip_radius,
        );
        if let Some(c) = c
            && c < 0.0
        {
            let [x, y, z] = o.center;
            return Err(check.bad(
                &format!("obstacles[{i}]"),
                format!(
                    "the start configuration (initial) is inside this obstacle (centre \
                     [{x}, {y}, {z}], radius {}): body clearance {c:.6} m; the growth \
                     planner (planner.enabled, docs/planner.md) cannot plan out of it, \
                     since the robot cannot retract",
                    o.radius
                ),
            ));
        }
    }
    Ok(())
}

/// `[plant]`: a positive rate and watchdog, a disturbance with σ ≥ 0.
fn plant(p: &PlantSpec, check: &Check) -> Result<(), ScenarioError> {
    check.finite_pos("plant.rate_hz", p.rate_hz)?;
    check.finite_pos("plant.watchdog_periods", p.watchdog_periods)?;
    if let Some(d) = &p.disturbance {
        if d.sigma.iter().any(|s| !(s.is_finite() && *s >= 0.0)) {
            return Err(check.bad("plant.disturbance.sigma", "must be ≥ 0"));
        }
        if d.bias.iter().any(|s| !s.is_finite()) {
            return Err(check.bad("plant.disturbance.bias", "must be finite"));
        }
    }
    if let Some(sensors) = &p.sensors {
        sensors
            .validate()
            .map_err(|(key, problem)| check.bad(&key, problem))?;
        // Frames are captured at plant ticks: a faster sensor would stamp
        // two frames with one time.
        let rates = [
            (
                "plant.sensors.tracker.rate_hz",
                Some(sensors.tracker.rate_hz),
            ),
            (
                "plant.sensors.encoder.rate_hz",
                sensors.encoder.map(|e| e.rate_hz),
            ),
        ];
        for (key, rate) in rates {
            if let Some(r) = rate
                && r > p.rate_hz
            {
                return Err(check.bad(
                    key,
                    format!(
                        "{r} Hz is faster than the plant's {} Hz (plant.rate_hz)",
                        p.rate_hz
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// `[plant.actuators]`: lags ≥ 0, one or one per input; a delay in
/// `[0, MAX_ACTUATOR_DELAY]`.
fn actuators(a: &ActuatorSpec, dof: usize, check: &Check) -> Result<(), ScenarioError> {
    if !(a.lag.len() <= 1 || a.lag.len() == dof) {
        return Err(check.bad(
            "plant.actuators.lag",
            format!(
                "give one time constant for every input or one per input ({dof}), got {}",
                a.lag.len()
            ),
        ));
    }
    if let Some(t) = a.lag.iter().find(|t| !(t.is_finite() && **t >= 0.0)) {
        return Err(check.bad(
            "plant.actuators.lag",
            format!("must be finite numbers ≥ 0 s, got {t}"),
        ));
    }
    if !(a.delay.is_finite() && (0.0..=MAX_ACTUATOR_DELAY).contains(&a.delay)) {
        return Err(check.bad(
            "plant.actuators.delay",
            format!("must be 0–{MAX_ACTUATOR_DELAY} s, got {}", a.delay),
        ));
    }
    Ok(())
}

/// `[reference]`: finite values, points in increasing time.
fn reference(r: &ReferenceSpec, check: &Check) -> Result<(), ScenarioError> {
    match r {
        ReferenceSpec::Setpoints { points } | ReferenceSpec::Path { points } => {
            if points.is_empty() {
                return Err(check.bad("reference.points", "needs at least one point"));
            }
            for (i, w) in points.windows(2).enumerate() {
                // `partial_cmp` so NaN times fail too.
                if w[1].t.partial_cmp(&w[0].t) != Some(std::cmp::Ordering::Greater) {
                    return Err(check.bad(
                        &format!("reference.points[{}].t", i + 1),
                        "times must increase",
                    ));
                }
            }
            for (i, p) in points.iter().enumerate() {
                if !p.t.is_finite() || p.position.iter().any(|v| !v.is_finite()) {
                    return Err(check.bad(&format!("reference.points[{i}]"), "must be finite"));
                }
            }
        }
        ReferenceSpec::Goal { position } => {
            if position.iter().any(|v| !v.is_finite()) {
                return Err(check.bad("reference.position", "must be finite"));
            }
        }
        ReferenceSpec::Helix {
            radius,
            omega,
            center,
            z0,
            vz,
        } => {
            if [*radius, *omega, center[0], center[1], *z0, *vz]
                .iter()
                .any(|v| !v.is_finite())
            {
                return Err(check.bad("reference", "helix parameters must be finite"));
            }
        }
    }
    Ok(())
}

/// `stop_at_goal`: only a goal reference has a goal to stop at.
fn stop_at_goal(s: &Scenario, check: &Check) -> Result<(), ScenarioError> {
    if s.stop_at_goal && !matches!(s.reference, ReferenceSpec::Goal { .. }) {
        return Err(check.bad("stop_at_goal", "needs a `goal` reference"));
    }
    Ok(())
}

/// `[robustness]`: a study needs at least one seed and one grid point.
fn robustness(r: Option<&RobustnessSpec>, check: &Check) -> Result<(), ScenarioError> {
    if let Some(r) = r
        && (r.seeds.is_empty() || r.grid.is_empty())
    {
        return Err(check.bad("robustness", "needs seeds and grid points"));
    }
    Ok(())
}
