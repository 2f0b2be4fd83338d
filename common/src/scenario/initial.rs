//! The scenario's `initial` table: the robot's starting configuration,
//! one angle per section.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// `initial.theta` / `initial.phi`: one number (one section only) or an
/// array with one value per section.
#[derive(Debug, Clone, PartialEq)]
pub enum PerSection {
    /// One number, for a one-section robot.
    One(f64),
    /// One value per section, base to tip.
    Each(Vec<f64>),
}

impl PerSection {
    /// The values as given.
    pub fn values(&self) -> &[f64] {
        match self {
            PerSection::One(v) => std::slice::from_ref(v),
            PerSection::Each(v) => v,
        }
    }
}

impl From<f64> for PerSection {
    fn from(v: f64) -> Self {
        PerSection::One(v)
    }
}

impl Serialize for PerSection {
    fn serialize<S: serde::Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        match self {
            PerSection::One(v) => ser.serialize_f64(*v),
            PerSection::Each(v) => v.serialize(ser),
        }
    }
}

impl<'de> Deserialize<'de> for PerSection {
    fn deserialize<D: serde::Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = PerSection;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a number or an array of numbers (one per section)")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<PerSection, E> {
                Ok(PerSection::One(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<PerSection, E> {
                Ok(PerSection::One(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<PerSection, E> {
                Ok(PerSection::One(v as f64))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<PerSection, A::Error> {
                let mut out = Vec::new();
                while let Some(v) = seq.next_element::<f64>()? {
                    out.push(v);
                }
                Ok(PerSection::Each(out))
            }
        }
        de.deserialize_any(Visitor)
    }
}

/// The scenario's `initial = { s, theta, phi }`: arc length of the distal
/// (growing) section and every section's bending angles (docs/model.md §7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialShape {
    /// Distal arc length `s` (m).
    pub s: f64,
    /// `θ_1 … θ_n` (rad).
    pub theta: PerSection,
    /// `φ_1 … φ_n` (rad).
    pub phi: PerSection,
}

impl InitialShape {
    /// One section's `[s, θ, φ]`; for several sections the first section's
    /// angles — use [`Scenario::initial_shape`](super::Scenario::initial_shape)
    /// there.
    pub fn to_vector(&self) -> Vector3<f64> {
        Vector3::new(self.s, self.theta.values()[0], self.phi.values()[0])
    }
}
