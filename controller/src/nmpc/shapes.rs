//! The QP shapes of one controller: a Clarabel workspace and a banded
//! solver per obstacle-slot level and set of row groups, all built at
//! construction; a step switches between them by moving, never allocating.

use clarabel::algebra::CscMatrix;
use clarabel::solver::DefaultInfo;

use super::qp::QpShape;
use super::reach::RowGroups;
use super::{NmpcConfig, NmpcError};

/// Obstacle-slot counts with their own QP shapes: 0 to 8, then steps of
/// ×1.5 up to [`EVERY_GROUP_SET_UP_TO`], then doubling, below the number
/// of obstacles, and that number. A step pads its relevant obstacles up to
/// the next level with rows that cannot be active: none for up to 8 near
/// obstacles, at most half above (powers of two would pad a few near
/// obstacles by as many again, and padded rows cost solve time).
pub(super) fn slot_levels(n_obstacles: usize) -> Vec<usize> {
    let mut levels = vec![0];
    let mut l = 1;
    while l < n_obstacles {
        levels.push(l);
        l = match l {
            0..8 => l + 1,
            8..EVERY_GROUP_SET_UP_TO => l + l.div_ceil(2),
            // Large shapes (only the full row groups): few.
            _ => 2 * l,
        };
    }
    if n_obstacles > 0 {
        levels.push(n_obstacles);
    }
    levels
}

/// Slot levels above this get only the full row-group shape (fewer large
/// Clarabel workspaces; extra rows are always safe).
const EVERY_GROUP_SET_UP_TO: usize = 64;

/// Which QP shape: an obstacle-slot level (index into
/// [`SpareShapes::levels`]) and the row groups it holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct ShapeKey {
    pub level: usize,
    pub groups: RowGroups,
}

impl ShapeKey {
    /// Index of the shape's parking place.
    fn slot(self) -> usize {
        self.level * RowGroups::COUNT + self.groups.index()
    }
}

/// The QP shapes not in use (the active one's place is `None`).
pub(super) struct SpareShapes<const NQ: usize> {
    parked: Vec<Option<QpShape<NQ>>>,
    pub levels: Vec<usize>,
    /// The shape in use.
    active: ShapeKey,
    /// Row groups that have rows at all (others are never needed).
    pub nonempty: RowGroups,
}

impl<const NQ: usize> SpareShapes<NQ> {
    /// Every shape; returns the full one (every obstacle, every group; in
    /// use) and the others.
    pub fn build<F: FnMut(&DefaultInfo<f64>) -> bool + Send + Sync + 'static>(
        cfg: &NmpcConfig,
        nonempty: RowGroups,
        p_init: &CscMatrix<f64>,
        stop: &dyn Fn() -> F,
    ) -> Result<(QpShape<NQ>, Self), NmpcError> {
        let levels = slot_levels(cfg.obstacles.len());
        let mut parked: Vec<Option<QpShape<NQ>>> =
            (0..RowGroups::COUNT * levels.len()).map(|_| None).collect();
        for (li, &level) in levels.iter().enumerate() {
            for groups in RowGroups::every() {
                let wanted = nonempty.includes(groups)
                    && (level <= EVERY_GROUP_SET_UP_TO || groups == nonempty);
                if wanted {
                    let key = ShapeKey { level: li, groups };
                    parked[key.slot()] = Some(QpShape::new(cfg, groups, level, p_init, stop())?);
                }
            }
        }
        let active = ShapeKey {
            level: levels.len() - 1,
            groups: nonempty,
        };
        let qp = parked[active.slot()].take().expect("full shape built");
        Ok((
            qp,
            Self {
                parked,
                levels,
                active,
                nonempty,
            },
        ))
    }

    /// The shape to use for `relevant` obstacles and the row groups
    /// `groups`: the least level that holds them, and the full groups where
    /// that level has no shape for `groups`.
    pub fn pick(&self, relevant: usize, groups: RowGroups) -> ShapeKey {
        let level = self
            .levels
            .iter()
            .position(|&l| l >= relevant)
            .unwrap_or(self.levels.len() - 1);
        let key = ShapeKey { level, groups };
        if key == self.active || self.parked[key.slot()].is_some() {
            key
        } else {
            ShapeKey {
                level,
                groups: self.nonempty,
            }
        }
    }

    /// Obstacle slots of the shape in use.
    pub fn active_slots(&self) -> usize {
        self.levels[self.active.level]
    }

    /// Make the shape `key` the active `qp` (moves, no allocation). The
    /// multipliers of the incoming shape are stale: zero them.
    pub fn swap_in(&mut self, qp: &mut QpShape<NQ>, key: ShapeKey) {
        if key == self.active {
            return;
        }
        let incoming = self.parked[key.slot()]
            .take()
            .expect("every shape is built at construction");
        let outgoing = std::mem::replace(qp, incoming);
        self.parked[self.active.slot()] = Some(outgoing);
        self.active = key;
        qp.z.fill(0.0);
    }
}
