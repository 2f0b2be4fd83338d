//! What can matter in a step's QP: row groups and obstacles out of reach of
//! every plan within the input bounds over the horizon leave it, since a
//! row that can never be active only costs solve time.

use std::ops::BitOr;

use sprout_common::Obstacle;
use sprout_common::scenario::{AvoidMode, SweptRule};
use sprout_common::sections::SectionLayout;

use super::NmpcConfig;
use super::constraints::axis_kind;
use super::prediction::Q;
use super::swept;

/// A set of row groups that can be left out of a step's QP when no plan
/// within the input bounds can reach them (see [`required_groups`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct RowGroups(u8);

impl RowGroups {
    /// No group: the rows every QP holds.
    pub const NONE: Self = Self(0);
    /// The tip's bounds.
    pub const TIP: Self = Self(1);
    /// The bending angles' bounds.
    pub const THETA: Self = Self(2);
    /// The bending planes' bounds.
    pub const PHI: Self = Self(4);
    /// The length's upper bound.
    pub const S_UPPER: Self = Self(8);
    /// Every group.
    pub const ALL: Self = Self(15);
    /// Each group on its own.
    pub const EACH: [Self; 4] = [Self::TIP, Self::THETA, Self::PHI, Self::S_UPPER];
    /// How many sets there are ([`Self::index`] is below this).
    pub const COUNT: usize = 16;

    /// Whether every group of `g` is in the set (true for [`Self::NONE`]).
    pub fn includes(self, g: Self) -> bool {
        self.0 & g.0 == g.0
    }

    /// The set without the groups of `g`.
    pub fn without(self, g: Self) -> Self {
        Self(self.0 & !g.0)
    }

    /// The groups in both sets.
    pub fn within(self, g: Self) -> Self {
        Self(self.0 & g.0)
    }

    /// A dense index of the set, below [`Self::COUNT`].
    pub fn index(self) -> usize {
        self.0 as usize
    }

    /// Every set, by index.
    pub fn every() -> impl Iterator<Item = Self> {
        (0..Self::COUNT as u8).map(Self)
    }
}

impl BitOr for RowGroups {
    type Output = Self;
    fn bitor(self, g: Self) -> Self {
        Self(self.0 | g.0)
    }
}

/// The largest distance from the base any body point can have when the
/// distal length is within `s_abs`: the robot's length (chord ≤ arc), the
/// fixed proximal lengths plus `s_abs`.
fn length_bound(layout: &SectionLayout, s_abs: f64) -> f64 {
    if layout.sections() == 1 {
        s_abs
    } else {
        layout.proximal().iter().sum::<f64>() + s_abs
    }
}

/// An obstacle `o` is out of reach over the horizon from `q_hat` when
/// `‖c_o‖ − r_o` (its [`obstacle_key`]) exceeds this: every body point (and
/// the tip) lies within the robot's length of the base (chord ≤ arc; the
/// proximal lengths plus `|s|`), and `s` moves at most `N·Ts·u_max` — the
/// reasoning of the tip-bound rows — plus the largest tube radius. In body
/// mode with swept rows they ask `g(q_{k−1}) + g(q_k) ≥ M`, so the clearance
/// beyond the reach must also cover half of the largest M of a step
/// ([`swept::step_motion_bound`]); with the interior points' rows, the
/// stage rows' margin. NaN when nothing is provably out of reach.
pub(super) fn reach_threshold<const NQ: usize>(cfg: &NmpcConfig, q_hat: &Q<NQ>) -> f64 {
    let b = &cfg.bounds;
    let reach = cfg.horizon as f64 * cfg.ts;
    let hi = q_hat[0] + reach * b.u_max[0].max(0.0);
    let lo = q_hat[0] + reach * b.u_min[0].min(0.0);
    let s_abs = length_bound(&cfg.layout, hi.abs().max(lo.abs()));
    let r = match cfg.avoid {
        AvoidMode::Tip => cfg.tip_radius,
        AvoidMode::Body => {
            let r = cfg.tip_radius.max(cfg.body_radius);
            r + match cfg.swept_rows {
                SweptRule::Bound => 0.5 * swept::step_motion_bound(cfg, q_hat),
                // The margin shrinks as the radius grows: the body's radius
                // alone (an obstacle of radius 0) bounds every row's.
                SweptRule::Points => {
                    swept::STAGE_MARGIN_RATIO
                        * swept::between_margin(
                            cfg.body_radius,
                            swept::step_motion_bound(cfg, q_hat),
                            swept::step_acceleration_bound(cfg, q_hat),
                        )
                }
                SweptRule::Off => 0.0,
            }
        }
    };
    s_abs + r
}

/// `‖c_o‖ − r_o`: the distance from the base to the obstacle's surface;
/// −∞ for a non-finite one (then it is always kept).
pub(super) fn obstacle_key(o: &Obstacle) -> f64 {
    let k = o.center_vector().norm() - o.radius;
    if k.is_nan() { f64::NEG_INFINITY } else { k }
}

/// Row groups (within `nonempty`) that some plan within the input bounds
/// could violate over the horizon, starting from q̂. Tip bounds use
/// `|p_i| ≤ ‖p‖ ≤` the robot's length (chord ≤ arc); configuration bounds
/// the reach `N·Ts·u_max` (a group is required when any section's entry
/// can reach its bound).
#[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(a < b)` is true on NaN, on purpose
pub(super) fn required_groups<const NQ: usize>(
    cfg: &NmpcConfig,
    nonempty: RowGroups,
    q_hat: &Q<NQ>,
) -> RowGroups {
    let b = &cfg.bounds;
    let reach = cfg.horizon as f64 * cfg.ts;
    let hi = |i: usize| q_hat[i] + reach * b.u_max[i].max(0.0);
    let lo = |i: usize| q_hat[i] + reach * b.u_min[i].min(0.0);
    let mut mask = RowGroups::NONE;
    let s_abs = length_bound(&cfg.layout, hi(0).abs().max(lo(0).abs()));
    let tip_margin = (0..3)
        .map(|i| b.p_max[i].min(-b.p_min[i]))
        .fold(f64::INFINITY, f64::min);
    // NaN-safe: anything not provably out of reach is required.
    if !(s_abs < tip_margin) {
        mask = mask | RowGroups::TIP;
    }
    for axis in 1..NQ {
        let group = if axis_kind(axis) == 1 {
            RowGroups::THETA
        } else {
            RowGroups::PHI
        };
        if !(hi(axis) < b.q_max[axis] && lo(axis) > b.q_min[axis]) {
            mask = mask | group;
        }
    }
    if !(hi(0) < b.q_max[0]) {
        mask = mask | RowGroups::S_UPPER;
    }
    mask.within(nonempty)
}

/// The obstacles behind a step's obstacle slots. The obstacles are sorted
/// once by [`obstacle_key`], so those that can matter are always a prefix
/// of that order: a step finds them by binary search (O(log n), no
/// allocation) and maps the active shape's slots to them.
pub(super) struct ObstacleSlots {
    /// The obstacles of the slots (the active shape's obstacle rows) and
    /// their indices in the configuration.
    slots: Vec<Obstacle>,
    ids: Vec<usize>,
    /// Every obstacle by ascending key, and the keys.
    order: Vec<usize>,
    keys: Vec<f64>,
}

impl ObstacleSlots {
    /// Every obstacle in a slot (the full shape's mapping).
    pub fn new(obstacles: &[Obstacle]) -> Self {
        let mut order: Vec<usize> = (0..obstacles.len()).collect();
        order.sort_by(|&a, &b| obstacle_key(&obstacles[a]).total_cmp(&obstacle_key(&obstacles[b])));
        let keys = order.iter().map(|&j| obstacle_key(&obstacles[j])).collect();
        Self {
            slots: obstacles.to_vec(),
            ids: (0..obstacles.len()).collect(),
            order,
            keys,
        }
    }

    /// The obstacles of the slots.
    pub fn slots(&self) -> &[Obstacle] {
        &self.slots
    }

    /// How many obstacles can matter with reach threshold `thr`
    /// ([`reach_threshold`]): the first ones of the order.
    pub fn relevant(&self, thr: f64) -> usize {
        // NaN-safe: `!(k > thr)` keeps everything when thr is NaN.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        self.keys.partition_point(|&k| !(k > thr))
    }

    /// Map `n_slots` slots to the first obstacles of the order (the
    /// relevant ones, padded with the nearest obstacles out of reach, whose
    /// rows cannot be active). Returns whether the mapping changed.
    pub fn fill(&mut self, n_slots: usize, obstacles: &[Obstacle]) -> bool {
        let changed = self.ids.len() != n_slots || self.ids[..] != self.order[..n_slots];
        if changed {
            self.ids.clear();
            self.ids.extend_from_slice(&self.order[..n_slots]);
            self.slots.clear();
            for &j in &self.ids {
                self.slots.push(obstacles[j]);
            }
        }
        changed
    }
}
