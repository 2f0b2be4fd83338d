//! The scenario's `[planner]` table: whether a growth planner looks past
//! the NMPC's horizon, and how long and how carefully it may plan.
//!
//! ```toml
//! [planner]
//! enabled = "auto"      # "auto" (on with obstacles and avoid = "body"), true or false
//! time_budget_ms = 20   # wall-clock limit of one plan (ms)
//! margin = 0.005        # clearance the plan keeps beyond the body radius (m)
//! replan_distance = 0.1   # re-plan when the tip is this far from the plan (m)
//! lookahead = "auto"    # how far ahead of the robot the tip reference runs on the plan (s)
//! ```

use serde::{Deserialize, Serialize};

/// `planner.enabled`: `"auto"`, `true` or `false`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlannerEnabled {
    /// On when the scenario has obstacles and keeps the whole body out of
    /// them (`avoid = "body"`): without obstacles the straight goal
    /// reference has nothing to plan around, and `avoid = "tip"` runs
    /// reproduce the report's formulation, which has no planner.
    #[default]
    Auto,
    /// Always on.
    On,
    /// Never: the reference goes straight to the NMPC.
    Off,
}

impl Serialize for PlannerEnabled {
    fn serialize<S: serde::Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        match self {
            PlannerEnabled::Auto => ser.serialize_str("auto"),
            PlannerEnabled::On => ser.serialize_bool(true),
            PlannerEnabled::Off => ser.serialize_bool(false),
        }
    }
}

impl<'de> Deserialize<'de> for PlannerEnabled {
    fn deserialize<D: serde::Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = PlannerEnabled;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(r#""auto", true or false"#)
            }
            fn visit_bool<E: serde::de::Error>(self, v: bool) -> Result<PlannerEnabled, E> {
                Ok(if v {
                    PlannerEnabled::On
                } else {
                    PlannerEnabled::Off
                })
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<PlannerEnabled, E> {
                match v {
                    "auto" => Ok(PlannerEnabled::Auto),
                    _ => Err(E::invalid_value(serde::de::Unexpected::Str(v), &self)),
                }
            }
        }
        de.deserialize_any(Visitor)
    }
}

/// `planner.lookahead`: `"auto"` or a time along the plan (s, ≥ 0).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Lookahead {
    /// [`Lookahead::ONE_SECTION`] for a one-section robot,
    /// [`Lookahead::SEVERAL_SECTIONS`] for several.
    #[default]
    Auto,
    /// This far ahead (s of the plan's timing).
    Seconds(f64),
}

impl Lookahead {
    /// What "auto" gives one section (s): the reference runs three
    /// horizons' worth ahead, so the NMPC heads for where the plan goes
    /// instead of trailing its rate-timed tip, and stays in its basin.
    pub const ONE_SECTION: f64 = 3.0;
    /// What "auto" gives several sections (s). They follow the tip with a
    /// body of their own, which a reference far ahead of the plan lets cut
    /// past the plan's detour; half a horizon ahead still keeps the body on
    /// the plan's side.
    pub const SEVERAL_SECTIONS: f64 = 0.5;

    /// The lookahead for a robot of `sections` sections (s).
    pub fn seconds(&self, sections: usize) -> f64 {
        match *self {
            Lookahead::Auto if sections == 1 => Self::ONE_SECTION,
            Lookahead::Auto => Self::SEVERAL_SECTIONS,
            Lookahead::Seconds(s) => s,
        }
    }
}

impl Serialize for Lookahead {
    fn serialize<S: serde::Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        match self {
            Lookahead::Auto => ser.serialize_str("auto"),
            Lookahead::Seconds(s) => ser.serialize_f64(*s),
        }
    }
}

impl<'de> Deserialize<'de> for Lookahead {
    fn deserialize<D: serde::Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = Lookahead;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(r#""auto" or a time in seconds"#)
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Lookahead, E> {
                Ok(Lookahead::Seconds(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Lookahead, E> {
                Ok(Lookahead::Seconds(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Lookahead, E> {
                Ok(Lookahead::Seconds(v as f64))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Lookahead, E> {
                match v {
                    "auto" => Ok(Lookahead::Auto),
                    _ => Err(E::invalid_value(serde::de::Unexpected::Str(v), &self)),
                }
            }
        }
        de.deserialize_any(Visitor)
    }
}

/// The `[planner]` table (every key optional).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Whether the reference follows a plan.
    pub enabled: PlannerEnabled,
    /// Wall-clock limit of one plan (ms).
    pub time_budget_ms: f64,
    /// Clearance every point of the plan keeps from every obstacle, beyond
    /// the body and tip radii (m): room for the NMPC's tracking error.
    pub margin: f64,
    /// Distance of the measured tip from the plan's tip (m) beyond which
    /// the plan no longer describes the robot and is made again.
    pub replan_distance: f64,
    /// How far ahead of the robot's progress along the plan its tip
    /// reference runs (s of the plan's timing).
    pub lookahead: Lookahead,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            enabled: PlannerEnabled::Auto,
            time_budget_ms: 20.0,
            margin: 0.005,
            replan_distance: 0.1,
            lookahead: Lookahead::Auto,
        }
    }
}

impl PlannerConfig {
    /// Whether a scenario plans; `body_obstacles`: it has obstacles and
    /// `avoid = "body"` (what "auto" asks for).
    pub fn active(&self, body_obstacles: bool) -> bool {
        match self.enabled {
            PlannerEnabled::Auto => body_obstacles,
            PlannerEnabled::On => true,
            PlannerEnabled::Off => false,
        }
    }

    /// The default table (left out when a scenario is written back).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// Check the values: `Err((key, problem))` names the offending key.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let positive = |key: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err((format!("planner.{key}"), format!("must be > 0, got {v}")))
            }
        };
        positive("time_budget_ms", self.time_budget_ms)?;
        positive("replan_distance", self.replan_distance)?;
        if !(self.margin.is_finite() && self.margin >= 0.0) {
            return Err((
                "planner.margin".into(),
                format!("must be ≥ 0 (m), got {}", self.margin),
            ));
        }
        if let Lookahead::Seconds(v) = self.lookahead
            && !(v.is_finite() && v >= 0.0)
        {
            return Err((
                "planner.lookahead".into(),
                format!(r#"must be "auto" or ≥ 0 (s), got {v}"#),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<PlannerConfig, String> {
        #[derive(Deserialize)]
        struct Doc {
            planner: PlannerConfig,
        }
        toml::from_str::<Doc>(text)
            .map(|d| d.planner)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn enabled_takes_auto_true_or_false() {
        assert_eq!(parse("[planner]\n").unwrap(), PlannerConfig::default());
        let on = parse("[planner]\nenabled = true\n").unwrap();
        assert_eq!(on.enabled, PlannerEnabled::On);
        assert!(on.active(false));
        let off = parse("[planner]\nenabled = false\n").unwrap();
        assert!(!off.active(true));
        let auto = parse("[planner]\nenabled = \"auto\"\n").unwrap();
        assert!(auto.active(true) && !auto.active(false));
        assert!(parse("[planner]\nenabled = \"yes\"\n").is_err());
        assert!(parse("[planner]\nenabled = 1\n").is_err());
    }

    #[test]
    fn lookahead_takes_auto_or_seconds() {
        let auto = parse("[planner]\n").unwrap().lookahead;
        assert_eq!(auto, Lookahead::Auto);
        assert_eq!(auto.seconds(1), Lookahead::ONE_SECTION);
        assert_eq!(auto.seconds(2), Lookahead::SEVERAL_SECTIONS);
        for (text, s) in [("lookahead = 1.5", 1.5), ("lookahead = 2", 2.0)] {
            let l = parse(&format!("[planner]\n{text}\n")).unwrap().lookahead;
            assert_eq!((l.seconds(1), l.seconds(3)), (s, s), "{text}");
        }
        assert!(parse("[planner]\nlookahead = \"far\"\n").is_err());
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let err = parse("[planner]\nbudget = 3\n").unwrap_err();
        assert!(err.contains("budget"), "{err}");
    }

    #[test]
    fn values_are_checked_by_key() {
        let p = parse("[planner]\ntime_budget_ms = 5\nmargin = 0.01\n").unwrap();
        assert_eq!((p.time_budget_ms, p.margin), (5.0, 0.01));
        assert_eq!(p.validate(), Ok(()));
        for (text, key) in [
            ("time_budget_ms = 0", "planner.time_budget_ms"),
            ("time_budget_ms = -1", "planner.time_budget_ms"),
            ("time_budget_ms = nan", "planner.time_budget_ms"),
            ("margin = -0.001", "planner.margin"),
            ("margin = inf", "planner.margin"),
            ("replan_distance = 0", "planner.replan_distance"),
            ("lookahead = -1", "planner.lookahead"),
            ("lookahead = nan", "planner.lookahead"),
        ] {
            let p = parse(&format!("[planner]\n{text}\n")).unwrap();
            assert_eq!(p.validate().unwrap_err().0, key, "{text}");
        }
    }

    #[test]
    fn a_scenario_names_the_planner_key() {
        let mut s = crate::Scenario::load("obstacle-avoidance").unwrap();
        assert!(s.planner.active(true));
        s.planner.time_budget_ms = 0.0;
        let err = s.validate("test").unwrap_err().to_string();
        assert!(err.contains("planner.time_budget_ms"), "{err}");
    }

    #[test]
    fn a_planned_start_inside_an_obstacle_is_refused_naming_it() {
        let mut s = crate::Scenario::load("cluttered").unwrap();
        s.initial.s = 0.5;
        s.initial.theta = crate::scenario::PerSection::One(0.9);
        let err = s.validate("test").unwrap_err().to_string();
        assert!(
            err.contains("`obstacles[0]`") && err.contains("[0.211, 0, 0.434]"),
            "{err}"
        );
        s.planner.enabled = PlannerEnabled::Off;
        assert!(s.validate("test").is_ok(), "without the planner it runs");
    }

    #[test]
    fn a_written_table_reads_back() {
        for (enabled, lookahead) in [
            (PlannerEnabled::Auto, Lookahead::Auto),
            (PlannerEnabled::On, Lookahead::Seconds(0.5)),
            (PlannerEnabled::Off, Lookahead::Seconds(0.0)),
        ] {
            let p = PlannerConfig {
                enabled,
                lookahead,
                ..PlannerConfig::default()
            };
            #[derive(Serialize)]
            struct Doc {
                planner: PlannerConfig,
            }
            let text = toml::to_string(&Doc { planner: p }).unwrap();
            assert_eq!(parse(&text).unwrap(), p);
        }
    }
}
