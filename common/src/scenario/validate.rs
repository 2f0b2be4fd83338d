//! [`Scenario::validate`]: every value checked, the offending key named.

use super::*;

impl Scenario {
    /// Check every value of a parsed scenario; the error names the key
    /// (`source_name` labels it).
    pub fn validate(&self, source_name: &str) -> Result<(), ScenarioError> {
        let bad = |key: &str, problem: String| ScenarioError::Invalid {
            source_name: source_name.to_string(),
            key: key.to_string(),
            problem,
        };
        let finite_pos = |key: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(key, format!("must be a finite number > 0, got {v}")))
            }
        };
        finite_pos("ts", self.ts)?;
        finite_pos("duration", self.duration)?;
        let steps = self.duration / self.ts;
        if steps > MAX_STEPS as f64 {
            return Err(bad(
                "duration",
                format!(
                    "{} s at ts = {} s is {steps:.3e} controller steps, more than {MAX_STEPS} \
                     (a run's samples are kept in memory)",
                    self.duration, self.ts
                ),
            ));
        }
        finite_pos("goal_tolerance", self.goal_tolerance)?;
        if !(self.tip_radius.is_finite() && self.tip_radius >= 0.0) {
            return Err(bad(
                "tip_radius",
                format!("must be ≥ 0, got {}", self.tip_radius),
            ));
        }
        if let Some(rb) = self.body_radius
            && !(rb.is_finite() && rb >= 0.0)
        {
            return Err(bad("body_radius", format!("must be ≥ 0, got {rb}")));
        }
        let layout = match SectionLayout::new(&self.proximal_lengths) {
            Ok(layout) => layout,
            Err(crate::sections::LayoutError::TooManySections { given }) => {
                return Err(bad(
                    "proximal_lengths",
                    format!(
                        "{given} entries make {} sections, more than the {MAX_SECTIONS} supported",
                        given + 1
                    ),
                ));
            }
            Err(crate::sections::LayoutError::BadLength { index, value }) => {
                return Err(bad(
                    &format!("proximal_lengths[{index}]"),
                    format!("must be a finite length > 0 (m), got {value}"),
                ));
            }
        };
        let n = layout.sections();
        let sections_note = if n == 1 {
            "no proximal_lengths: one section".to_string()
        } else {
            format!("proximal_lengths has {} entries", n - 1)
        };
        for (key, values) in [
            ("initial.theta", &self.initial.theta),
            ("initial.phi", &self.initial.phi),
        ] {
            match values {
                PerSection::One(_) if n > 1 => {
                    return Err(bad(
                        key,
                        format!(
                            "a single number is accepted for one section only; give an array \
                             of {n} values ({sections_note})"
                        ),
                    ));
                }
                PerSection::Each(v) if v.len() != n => {
                    return Err(bad(
                        key,
                        format!(
                            "{} value{} for {n} section{} ({sections_note})",
                            v.len(),
                            if v.len() == 1 { "" } else { "s" },
                            if n == 1 { "" } else { "s" },
                        ),
                    ));
                }
                _ => {}
            }
        }
        if !self.initial.s.is_finite() {
            return Err(bad("initial.s", "must be finite".into()));
        }
        for (key, values) in [
            ("initial.theta", &self.initial.theta),
            ("initial.phi", &self.initial.phi),
        ] {
            if values.values().iter().any(|v| !v.is_finite()) {
                return Err(bad(key, "must be finite".into()));
            }
        }
        if !self.section_bounds.is_empty() {
            if n == 1 {
                return Err(bad(
                    "section_bounds",
                    "is for multi-section robots (proximal_lengths); one section's \
                     bounds are `bounds`"
                        .into(),
                ));
            }
            if self.section_bounds.len() != n {
                return Err(bad(
                    "section_bounds",
                    format!(
                        "{} entries for {n} sections ({sections_note}); give one per \
                         section or none",
                        self.section_bounds.len()
                    ),
                ));
            }
            for (i, sb) in self.section_bounds.iter().enumerate() {
                for (name, pair) in [
                    ("theta", sb.theta),
                    ("phi", sb.phi),
                    ("theta_rate", sb.theta_rate),
                    ("phi_rate", sb.phi_rate),
                ] {
                    if let Some([lo, hi]) = pair
                        && (lo.is_nan() || hi.is_nan() || lo > hi)
                    {
                        return Err(bad(
                            &format!("section_bounds[{i}].{name}"),
                            format!("min {lo} > max {hi}"),
                        ));
                    }
                }
            }
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            if !(o.radius.is_finite() && o.radius >= 0.0) {
                return Err(bad(
                    &format!("obstacles[{i}].radius"),
                    format!("must be ≥ 0, got {}", o.radius),
                ));
            }
            if o.center.iter().any(|c| !c.is_finite()) {
                return Err(bad(
                    &format!("obstacles[{i}].center"),
                    "must be finite".into(),
                ));
            }
        }
        if self.avoid == AvoidMode::Body && self.controller.constraints {
            let rb = self.body_radius();
            for (i, o) in self.obstacles.iter().enumerate() {
                let d = o.center_vector().norm();
                if d < o.radius + rb {
                    return Err(bad(
                        &format!("obstacles[{i}]"),
                        format!(
                            "contains the robot's fixed base: its centre is {d:.6} m from the \
                             base, less than radius {} + body_radius {rb}; whole-body \
                             avoidance (avoid = \"body\", SPEC §6) is infeasible from the \
                             start",
                            o.radius
                        ),
                    ));
                }
            }
        }
        let b = &self.bounds;
        for (name, lo, hi) in [
            ("u", b.u_min, b.u_max),
            ("q", b.q_min, b.q_max),
            ("p", b.p_min, b.p_max),
        ] {
            for i in 0..3 {
                if lo[i].is_nan() || hi[i].is_nan() || lo[i] > hi[i] {
                    return Err(bad(
                        &format!("bounds.{name}_min[{i}]"),
                        format!("min {} > max {}", lo[i], hi[i]),
                    ));
                }
            }
        }
        if self.controller.constraints {
            let q0 = self.initial_shape();
            let qb = self.shape_bounds();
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
                    let source = if k > 0 && !self.section_bounds.is_empty() {
                        let name = if which == 1 { "theta" } else { "phi" };
                        format!(
                            "section_bounds[{i}].{name}, else bounds.q_min[{which}], \
                                 bounds.q_max[{which}]"
                        )
                    } else {
                        format!("bounds.q_min[{which}], bounds.q_max[{which}]")
                    };
                    return Err(bad(
                        &key,
                        format!(
                            "{} is outside its bounds [{lo}, {hi}] ({source}); the robot \
                             cannot start there",
                            q0[k]
                        ),
                    ));
                }
            }
        }
        if self.controller.constraints && b.u_min[0] < 0.0 {
            return Err(bad(
                "bounds.u_min[0]",
                format!(
                    "ṡ ≥ 0 always (the robot cannot retract), got {}",
                    b.u_min[0]
                ),
            ));
        }
        let c = &self.controller;
        if c.horizon == 0 {
            return Err(bad("controller.horizon", "must be ≥ 1".into()));
        }
        if c.horizon > MAX_HORIZON {
            return Err(bad(
                "controller.horizon",
                format!(
                    "{} exceeds the largest reference window ({MAX_HORIZON})",
                    c.horizon
                ),
            ));
        }
        if c.max_sqp_iterations == 0 {
            return Err(bad("controller.max_sqp_iterations", "must be ≥ 1".into()));
        }
        finite_pos("controller.kkt_tolerance", c.kkt_tolerance)?;
        if !(c.time_budget.is_finite() && c.time_budget >= 0.0) {
            return Err(bad("controller.time_budget", "must be ≥ 0".into()));
        }
        for (i, w) in c.weights.q.iter().enumerate() {
            if !(w.is_finite() && *w >= 0.0) {
                return Err(bad(
                    &format!("controller.weights.q[{i}]"),
                    "must be ≥ 0".into(),
                ));
            }
        }
        if n > 1 {
            for i in 3..6 {
                if c.weights.q[i] != 0.0 {
                    return Err(bad(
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
                return Err(bad(
                    &format!("controller.weights.r[{i}]"),
                    "must be > 0 (keeps the QP strictly convex)".into(),
                ));
            }
        }
        self.planner
            .validate()
            .map_err(|(key, problem)| bad(&key, problem))?;
        finite_pos("plant.rate_hz", self.plant.rate_hz)?;
        finite_pos("plant.watchdog_periods", self.plant.watchdog_periods)?;
        if let Some(d) = &self.plant.disturbance {
            if d.sigma.iter().any(|s| !(s.is_finite() && *s >= 0.0)) {
                return Err(bad("plant.disturbance.sigma", "must be ≥ 0".into()));
            }
            if d.bias.iter().any(|s| !s.is_finite()) {
                return Err(bad("plant.disturbance.bias", "must be finite".into()));
            }
        }
        match &self.reference {
            ReferenceSpec::Setpoints { points } | ReferenceSpec::Path { points } => {
                if points.is_empty() {
                    return Err(bad("reference.points", "needs at least one point".into()));
                }
                for (i, w) in points.windows(2).enumerate() {
                    // `partial_cmp` so NaN times fail too.
                    if w[1].t.partial_cmp(&w[0].t) != Some(std::cmp::Ordering::Greater) {
                        return Err(bad(
                            &format!("reference.points[{}].t", i + 1),
                            "times must increase".into(),
                        ));
                    }
                }
                for (i, p) in points.iter().enumerate() {
                    if !p.t.is_finite() || p.position.iter().any(|v| !v.is_finite()) {
                        return Err(bad(
                            &format!("reference.points[{i}]"),
                            "must be finite".into(),
                        ));
                    }
                }
            }
            ReferenceSpec::Goal { position } => {
                if position.iter().any(|v| !v.is_finite()) {
                    return Err(bad("reference.position", "must be finite".into()));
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
                    return Err(bad("reference", "helix parameters must be finite".into()));
                }
            }
        }
        if self.stop_at_goal && !matches!(self.reference, ReferenceSpec::Goal { .. }) {
            return Err(bad("stop_at_goal", "needs a `goal` reference".into()));
        }
        if let Some(r) = &self.robustness
            && (r.seeds.is_empty() || r.grid.is_empty())
        {
            return Err(bad("robustness", "needs seeds and grid points".into()));
        }
        Ok(())
    }
}
