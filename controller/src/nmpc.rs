//! Nonlinear MPC of SPEC §3 as sequential quadratic programming on Clarabel.
//!
//! # Formulation
//! The configuration dynamics are pure integrators, so the inputs are
//! eliminated instead of the states: the decision vector is
//! `x = [q_1, …, q_N]` (3N) and `u_k = (q_{k+1} − q_k)/Ts` with `q_0 = q̂`.
//! There are no equality constraints; input bounds become two-entry rows,
//! the Δu penalty a banded quadratic. Only `fk` (cost, tip bounds, obstacle
//! distance) is nonlinear; it is linearised at the current iterate each SQP
//! iteration. This halves the QP size of the usual multiple-shooting form
//! and keeps its sparsity (no dense condensing).
//!
//! # Hessian
//! `exact` model: the Lagrangian Hessian of every stage — Gauss-Newton part
//! `2JᵀQJ` plus the fk curvature weighted by residuals and constraint
//! multipliers — projected onto the PSD cone per 3×3 stage block (the Δu
//! part is positive definite on its own, so P stays PD). Plain Gauss-Newton
//! 2-cycles when the reference is out of reach; this does not.
//! `euler6` (the report's model, tip propagated by explicit Euler) uses
//! Gauss-Newton: its exact Hessian needs third derivatives of fk.
//! A backtracking line search on an ℓ1 merit function globalises both.
//!
//! # Real time
//! [`Nmpc::prepare`] linearises and builds the QP around the shifted previous
//! plan; [`Nmpc::feedback`] inserts the measured q̂ and u₋₁ (they enter the
//! exact-model QP linearly: only `q` and `b` change) and solves. RTI does one
//! prepare + feedback per sample; SQP iterates until the KKT residual of the
//! NLP (stationarity, primal feasibility, complementarity; ∞-norm) is below
//! the tolerance.
//!
//! # Allocation
//! Everything is sized at construction, where every QP shape is also solved
//! once. After that a step allocates nothing itself; Clarabel 0.11.1 makes
//! exactly one allocation per QP solve (its timer tree re-creates the
//! "IP iteration" subtimer map, with no setting to avoid it). The
//! root-package test `tests/no_alloc.rs` checks both and documents where.

use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT,
    SolverStatus, SupportedConeT,
};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use sprout_common::scenario::{InputPenalty, PredictionModel, SolveMode};
use sprout_common::{Bounds, Obstacle, ReferencePoint, Scenario, Weights, kinematics};

use crate::sparse::{Pattern, PatternBuilder};
use crate::{GrowthController, StepInput, StepReport, StepStatus};

/// Hessian used in the QP.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HessianApprox {
    /// Exact Lagrangian Hessian, PSD-projected per stage (exact model only).
    Exact,
    /// Gauss-Newton `2JᵀQJ`.
    GaussNewton,
}

/// Everything the NMPC needs, decoupled from the scenario file.
#[derive(Debug, Clone)]
pub struct NmpcConfig {
    pub horizon: usize,
    /// Sample time (s).
    pub ts: f64,
    pub model: PredictionModel,
    pub penalty: InputPenalty,
    pub weights: Weights,
    /// Bounds the OCP enforces (use [`Bounds::unbounded`] for none).
    pub bounds: Bounds,
    pub obstacles: Vec<Obstacle>,
    pub tip_radius: f64,
    pub mode: SolveMode,
    pub hessian: HessianApprox,
    pub max_sqp_iterations: usize,
    pub kkt_tolerance: f64,
    /// Wall-time budget per step (s); 0 = none.
    pub time_budget: f64,
    /// Clarabel gap / feasibility tolerance.
    pub qp_tolerance: f64,
    pub qp_max_iterations: u32,
}

impl NmpcConfig {
    pub fn from_scenario(s: &Scenario) -> Self {
        let c = &s.controller;
        Self {
            horizon: c.horizon,
            ts: s.ts,
            model: c.model,
            penalty: c.penalty,
            weights: c.weights,
            bounds: s.effective_bounds(),
            obstacles: if c.constraints {
                s.obstacles.clone()
            } else {
                Vec::new()
            },
            tip_radius: s.tip_radius,
            mode: c.mode,
            hessian: match c.model {
                PredictionModel::Exact => HessianApprox::Exact,
                PredictionModel::Euler6 => HessianApprox::GaussNewton,
            },
            max_sqp_iterations: c.max_sqp_iterations,
            kkt_tolerance: c.kkt_tolerance,
            time_budget: c.time_budget,
            qp_tolerance: 1e-11,
            qp_max_iterations: 100,
        }
    }
}

/// Why the NMPC could not be built.
#[derive(Debug, thiserror::Error)]
pub enum NmpcError {
    #[error("horizon must be ≥ 1")]
    ZeroHorizon,
    #[error("sample time must be > 0, got {0}")]
    BadSampleTime(f64),
    #[error(
        "the exact Hessian needs third derivatives of fk with the euler6 model; use Gauss-Newton"
    )]
    ExactHessianEuler6,
    #[error("Clarabel rejected the QP set-up: {0}")]
    Solver(String),
}

/// One inequality row `a(x) ≤ b` of the QP, in the order of `A`'s rows.
#[derive(Debug, Clone, Copy)]
enum Row {
    /// `sign·(q_{k+1} − q_k)[axis] ≤ bound·Ts` (k = 0..N−1, q_0 = q̂).
    Input {
        k: usize,
        axis: usize,
        sign: f64,
        bound: f64,
    },
    /// `sign·q_k[axis] ≤ sign·bound` (k = 1..N).
    State {
        k: usize,
        axis: usize,
        sign: f64,
        bound: f64,
    },
    /// `sign·p_k[axis] ≤ sign·bound`.
    Tip {
        k: usize,
        axis: usize,
        sign: f64,
        bound: f64,
    },
    /// `‖p_k − c_j‖ ≥ r_j + r_tip`, linearised to a half-space.
    Obstacle { k: usize, j: usize },
}

/// Row groups that can be left out of a step's QP when no plan within the
/// input bounds can reach them (see [`Nmpc::required_groups`]).
mod groups {
    pub const TIP: u8 = 1;
    pub const THETA: u8 = 2;
    pub const PHI: u8 = 4;
    pub const S_UPPER: u8 = 8;
    pub const ALL: u8 = 15;
}

/// The QP rows for the row groups in `mask`, in a fixed order: input rows
/// for k = 0..N−1 first, then per stage k = 1..N state, tip, obstacle rows.
fn build_rows(cfg: &NmpcConfig, mask: u8) -> Vec<Row> {
    let nh = cfg.horizon;
    let bnd = cfg.bounds;
    let mut rows = Vec::new();
    for k in 0..nh {
        for axis in 0..3 {
            if bnd.u_max[axis].is_finite() {
                rows.push(Row::Input {
                    k,
                    axis,
                    sign: 1.0,
                    bound: bnd.u_max[axis],
                });
            }
            if bnd.u_min[axis].is_finite() {
                rows.push(Row::Input {
                    k,
                    axis,
                    sign: -1.0,
                    bound: bnd.u_min[axis],
                });
            }
        }
    }
    for k in 1..=nh {
        for axis in 0..3 {
            let group = [groups::S_UPPER, groups::THETA, groups::PHI][axis];
            if bnd.q_max[axis].is_finite() && mask & group != 0 {
                rows.push(Row::State {
                    k,
                    axis,
                    sign: 1.0,
                    bound: bnd.q_max[axis],
                });
            }
            // s ≥ s_min is implied when the robot only grows (ṡ_min ≥ 0)
            // and q̂ satisfies it (the plant guarantees that): a row that
            // can never be active only costs solve time.
            let implied = axis == 0 && bnd.u_min[0] >= 0.0;
            let group = [0, groups::THETA, groups::PHI][axis];
            if bnd.q_min[axis].is_finite() && !implied && (group == 0 || mask & group != 0) {
                rows.push(Row::State {
                    k,
                    axis,
                    sign: -1.0,
                    bound: bnd.q_min[axis],
                });
            }
        }
        for axis in 0..3 {
            if bnd.p_max[axis].is_finite() && mask & groups::TIP != 0 {
                rows.push(Row::Tip {
                    k,
                    axis,
                    sign: 1.0,
                    bound: bnd.p_max[axis],
                });
            }
            if bnd.p_min[axis].is_finite() && mask & groups::TIP != 0 {
                rows.push(Row::Tip {
                    k,
                    axis,
                    sign: -1.0,
                    bound: bnd.p_min[axis],
                });
            }
        }
        for j in 0..cfg.obstacles.len() {
            rows.push(Row::Obstacle { k, j });
        }
    }
    rows
}

/// One QP shape: the rows of a set of row groups, with its own Clarabel
/// workspace (fixed pattern, built once).
struct QpShape {
    rows: Vec<Row>,
    a: Pattern,
    b: Vec<f64>,
    z: Vec<f64>,
    g: Vec<f64>,
    work_m: Vec<f64>,
    /// A positions of nonlinear rows: for row r, `row_pos[row_start[r]..]`
    /// holds positions for columns of q_m, m in deps(k), 3 per m.
    row_start: Vec<usize>,
    row_pos: Vec<usize>,
    /// Input rows come first, `input_rows_per_stage` per stage; then
    /// `stage_rows` rows per stage k = 1..N (for shifting multipliers).
    input_rows_per_stage: usize,
    stage_rows: usize,
    solver: DefaultSolver<f64>,
}

impl QpShape {
    fn new(cfg: &NmpcConfig, mask: u8, p_init: &CscMatrix<f64>) -> Result<Self, NmpcError> {
        let nh = cfg.horizon;
        let n = 3 * nh;
        let rows = build_rows(cfg, mask);
        let m = rows.len();
        let n_input = rows
            .iter()
            .filter(|r| matches!(r, Row::Input { .. }))
            .count();
        let input_rows_per_stage = n_input / nh;
        let stage_rows = (m - n_input) / nh;

        let deps = |k: usize| stage_deps(cfg.model, k);

        // A pattern.
        let mut ab = PatternBuilder::default();
        for (r, row) in rows.iter().enumerate() {
            match *row {
                Row::Input { k, axis, .. } => {
                    ab.add(r, 3 * k + axis); // q_{k+1}
                    if k >= 1 {
                        ab.add(r, 3 * (k - 1) + axis); // q_k
                    }
                }
                Row::State { k, axis, .. } => ab.add(r, 3 * (k - 1) + axis),
                Row::Tip { k, .. } | Row::Obstacle { k, .. } => {
                    for mstage in deps(k) {
                        for col in 0..3 {
                            ab.add(r, 3 * (mstage - 1) + col);
                        }
                    }
                }
            }
        }
        let mut a = ab.build(m, n);
        let mut row_start = vec![0usize; m + 1];
        let mut row_pos = Vec::new();
        let mut b = vec![0.0; m];
        for (r, row) in rows.iter().enumerate() {
            row_start[r] = row_pos.len();
            match *row {
                Row::Input {
                    k,
                    axis,
                    sign,
                    bound,
                } => {
                    let pos = a.pos(r, 3 * k + axis);
                    a.values_mut()[pos] = sign;
                    if k >= 1 {
                        let pos = a.pos(r, 3 * (k - 1) + axis);
                        a.values_mut()[pos] = -sign;
                    }
                    b[r] = sign * bound * cfg.ts;
                }
                Row::State {
                    k,
                    axis,
                    sign,
                    bound,
                } => {
                    let pos = a.pos(r, 3 * (k - 1) + axis);
                    a.values_mut()[pos] = sign;
                    b[r] = sign * bound;
                }
                Row::Tip { k, .. } | Row::Obstacle { k, .. } => {
                    for mstage in deps(k) {
                        for col in 0..3 {
                            row_pos.push(a.pos(r, 3 * (mstage - 1) + col));
                        }
                    }
                }
            }
        }
        row_start[m] = row_pos.len();

        let cones: Vec<SupportedConeT<f64>> = if m > 0 {
            vec![NonnegativeConeT(m)]
        } else {
            Vec::new()
        };
        let c = vec![0.0; n];
        let mut solver = DefaultSolver::new(p_init, &c, &a.matrix, &b, &cones, qp_settings(cfg))
            .map_err(|e| NmpcError::Solver(e.to_string()))?;
        // Solve the set-up QP once so Clarabel's first-solve allocations
        // (its timer tree gains the "solve" subtree) happen here, not in
        // the first control step that switches to this shape. Clarabel
        // starts every solve from scratch (`default_start`; presolve and
        // equilibration off), so this does not change any later solution.
        solver.solve();
        Ok(Self {
            rows,
            a,
            b,
            z: vec![0.0; m],
            g: vec![0.0; m],
            work_m: vec![0.0; m],
            row_start,
            row_pos,
            input_rows_per_stage,
            stage_rows,
            solver,
        })
    }
}

/// The NMPC controller with its Clarabel workspace, built once.
pub struct Nmpc {
    cfg: NmpcConfig,
    n: usize,
    /// The QP shape in use this step, and the others (the active slot is
    /// `None`; switching moves, never allocates).
    qp: QpShape,
    qp_mask: u8,
    shapes: Vec<Option<QpShape>>,
    /// Row groups that have rows at all (others are never needed).
    nonempty_groups: u8,
    // QP data (fixed patterns).
    p: Pattern,
    c: Vec<f64>,
    /// Constant Δu/u-penalty part of P (same pattern as `p`).
    p_input: Pattern,
    /// P positions of each stage-pair block: `block_pos[(a,b)]`, 9 entries
    /// row-major (usize::MAX where below the diagonal).
    block_pos: Vec<[usize; 9]>,
    /// Dense input-difference operator rows: d = D x + e, per axis
    /// separable; `d_coef[k]` lists (stage m ≥ 1, coefficient).
    d_coef: Vec<Vec<(usize, f64)>>,
    /// e_k = alpha_k q̂ + beta_k u₋₁.
    d_alpha: Vec<f64>,
    d_beta: Vec<f64>,
    // Iterate.
    x: Vec<f64>,
    has_plan: bool,
    // Linearisation workspace.
    tip: Vec<Vector3<f64>>,
    /// ∂p_k/∂q_m, flat by `jac_index(k, m)`.
    tip_jac: Vec<Matrix3<f64>>,
    hess_blocks: Vec<Matrix3<f64>>,
    grad: Vec<f64>,
    work_n: Vec<f64>,
    work_n2: Vec<f64>,
    x_trial: Vec<f64>,
    stage_weight: Vec<Vector3<f64>>,
    /// P positions of the diagonal; dense n×n Cholesky buffer.
    diag_pos: Vec<usize>,
    dense: Vec<f64>,
    window: Vec<ReferencePoint>,
    /// (q̂, u₋₁) the current c and b were built with.
    built_for: (Vector3<f64>, Vector3<f64>),
    p_hat: Vector3<f64>,
    merit_penalty: f64,
    /// Print SQP iteration traces to stderr (env `SPROUT_TRACE`, read once).
    trace: bool,
}

/// Result of one QP solve.
struct QpOutcome {
    ok: bool,
    iterations: u32,
}

impl Nmpc {
    pub fn new(cfg: NmpcConfig) -> Result<Self, NmpcError> {
        if cfg.horizon == 0 {
            return Err(NmpcError::ZeroHorizon);
        }
        if !(cfg.ts.is_finite() && cfg.ts > 0.0) {
            return Err(NmpcError::BadSampleTime(cfg.ts));
        }
        if cfg.model == PredictionModel::Euler6 && cfg.hessian == HessianApprox::Exact {
            return Err(NmpcError::ExactHessianEuler6);
        }
        let nh = cfg.horizon;
        let n = 3 * nh;

        // Input-difference operator d = D x + e.
        let ts = cfg.ts;
        let mut d_coef: Vec<Vec<(usize, f64)>> = Vec::with_capacity(nh);
        let mut d_alpha = vec![0.0; nh];
        let mut d_beta = vec![0.0; nh];
        #[allow(clippy::needless_range_loop)] // k is the stage, not just an index
        for k in 0..nh {
            // u_k = (q_{k+1} − q_k)/Ts, q_0 = q̂.
            let mut terms: Vec<(usize, f64)> = Vec::new();
            let mut add = |stage: usize, coef: f64, alpha: &mut f64| {
                if stage == 0 {
                    *alpha += coef;
                } else {
                    terms.push((stage, coef));
                }
            };
            let mut alpha = 0.0;
            add(k + 1, 1.0 / ts, &mut alpha);
            add(k, -1.0 / ts, &mut alpha);
            if cfg.penalty == InputPenalty::DeltaU {
                if k == 0 {
                    d_beta[0] = -1.0;
                } else {
                    add(k, -1.0 / ts, &mut alpha);
                    add(k - 1, 1.0 / ts, &mut alpha);
                }
            }
            // merge duplicates
            terms.sort_by_key(|t| t.0);
            let mut merged: Vec<(usize, f64)> = Vec::new();
            for (s, c) in terms {
                match merged.last_mut() {
                    Some(last) if last.0 == s => last.1 += c,
                    _ => merged.push((s, c)),
                }
            }
            d_alpha[k] = alpha;
            d_coef.push(merged);
        }

        // P pattern: input part (per axis) + stage blocks.
        let mut pb = PatternBuilder::default();
        let mut block_pairs = Vec::new();
        for ka in 1..=nh {
            for kb in ka..=nh {
                let coupled = match cfg.model {
                    PredictionModel::Exact => ka == kb,
                    PredictionModel::Euler6 => true,
                };
                if coupled {
                    block_pairs.push((ka, kb));
                    for i in 0..3 {
                        for j in 0..3 {
                            let (r, c) = (3 * (ka - 1) + i, 3 * (kb - 1) + j);
                            if r <= c {
                                pb.add(r, c);
                            }
                        }
                    }
                }
            }
        }
        let r_w = cfg.weights.r;
        for terms in &d_coef {
            for &(sa, _) in terms {
                for &(sb, _) in terms {
                    for axis in 0..3 {
                        let (r, c) = (3 * (sa - 1) + axis, 3 * (sb - 1) + axis);
                        if r <= c {
                            pb.add(r, c);
                        }
                    }
                }
            }
        }
        let p = pb.build(n, n);
        let mut p_input = vec![0.0; p.matrix.nzval.len()];
        for terms in &d_coef {
            for &(sa, ca) in terms {
                for &(sb, cb) in terms {
                    for (axis, rw) in r_w.iter().enumerate() {
                        let (r, c) = (3 * (sa - 1) + axis, 3 * (sb - 1) + axis);
                        if r <= c {
                            p_input[p.pos(r, c)] += 2.0 * rw * ca * cb;
                        }
                    }
                }
            }
        }
        let mut block_pos = vec![[usize::MAX; 9]; nh * nh];
        for &(ka, kb) in &block_pairs {
            let mut posv = [usize::MAX; 9];
            for i in 0..3 {
                for j in 0..3 {
                    let (r, c) = (3 * (ka - 1) + i, 3 * (kb - 1) + j);
                    if r <= c {
                        posv[3 * i + j] = p.pos(r, c);
                    }
                }
            }
            block_pos[(ka - 1) * nh + (kb - 1)] = posv;
        }

        let diag_pos: Vec<usize> = (0..n).map(|i| p.pos(i, i)).collect();
        let mut p_init = p.matrix.clone();
        p_init.nzval.copy_from_slice(&p_input);
        let mut p_input_pat = p.clone();
        p_input_pat.values_mut().copy_from_slice(&p_input);
        // Make the initial P numerically sane (stage blocks identity-ish).
        for k in 1..=nh {
            let posv = block_pos[(k - 1) * nh + (k - 1)];
            for i in 0..3 {
                p_init.nzval[posv[4 * i]] += 1.0;
            }
        }
        let c = vec![0.0; n];
        // Every combination of row groups, built once.
        let full = build_rows(&cfg, groups::ALL);
        let mut nonempty_groups = 0u8;
        for g in [groups::TIP, groups::THETA, groups::PHI, groups::S_UPPER] {
            if build_rows(&cfg, groups::ALL & !g).len() < full.len() {
                nonempty_groups |= g;
            }
        }
        let mut shapes: Vec<Option<QpShape>> = (0..=groups::ALL).map(|_| None).collect();
        for mask in 0..=groups::ALL {
            if mask & !nonempty_groups == 0 {
                shapes[mask as usize] = Some(QpShape::new(&cfg, mask, &p_init)?);
            }
        }
        let qp_mask = nonempty_groups;
        let qp = shapes[qp_mask as usize].take().expect("full shape built");
        let jac_len = match cfg.model {
            PredictionModel::Exact => nh,
            PredictionModel::Euler6 => nh * nh,
        };
        Ok(Self {
            n,
            qp,
            qp_mask,
            shapes,
            nonempty_groups,
            c,
            p,
            p_input: p_input_pat,
            block_pos,
            d_coef,
            d_alpha,
            d_beta,
            x: vec![0.0; n],
            has_plan: false,
            tip: vec![Vector3::zeros(); nh + 1],
            tip_jac: vec![Matrix3::zeros(); jac_len],
            hess_blocks: vec![Matrix3::zeros(); nh * nh],
            grad: vec![0.0; n],
            work_n: vec![0.0; n],
            work_n2: vec![0.0; n],
            x_trial: vec![0.0; n],
            stage_weight: vec![Vector3::zeros(); nh],
            diag_pos,
            dense: vec![0.0; n * n],
            window: vec![ReferencePoint::default(); nh],
            built_for: (Vector3::zeros(), Vector3::zeros()),
            p_hat: Vector3::zeros(),
            merit_penalty: 0.0,
            trace: std::env::var_os("SPROUT_TRACE").is_some(),
            cfg,
        })
    }

    pub fn config(&self) -> &NmpcConfig {
        &self.cfg
    }

    /// Number of QP inequality rows.
    pub fn constraint_rows(&self) -> usize {
        self.qp.rows.len()
    }

    /// Predicted plan: q_k for k = 1..N (after the last step).
    pub fn planned_configurations(&self) -> impl Iterator<Item = Vector3<f64>> + '_ {
        self.x
            .chunks_exact(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
    }

    /// Row groups that some plan within the input bounds could violate over
    /// the horizon, starting from q̂. Tip bounds use `|p_i| ≤ ‖p‖ ≤ |s|`
    /// (chord ≤ arc); configuration bounds the reach `N·Ts·u_max`.
    #[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(a < b)` is true on NaN, on purpose
    fn required_groups(&self, q_hat: &Vector3<f64>) -> u8 {
        let b = &self.cfg.bounds;
        let reach = self.cfg.horizon as f64 * self.cfg.ts;
        let hi = |i: usize| q_hat[i] + reach * b.u_max[i].max(0.0);
        let lo = |i: usize| q_hat[i] + reach * b.u_min[i].min(0.0);
        let mut mask = 0;
        let s_abs = hi(0).abs().max(lo(0).abs());
        let tip_margin = (0..3)
            .map(|i| b.p_max[i].min(-b.p_min[i]))
            .fold(f64::INFINITY, f64::min);
        // NaN-safe: anything not provably out of reach is required.
        if !(s_abs < tip_margin) {
            mask |= groups::TIP;
        }
        for (axis, group) in [(1, groups::THETA), (2, groups::PHI)] {
            if !(hi(axis) < b.q_max[axis] && lo(axis) > b.q_min[axis]) {
                mask |= group;
            }
        }
        if !(hi(0) < b.q_max[0]) {
            mask |= groups::S_UPPER;
        }
        mask & self.nonempty_groups
    }

    /// Make the QP shape for `mask` the active one (moves, no allocation).
    /// The multipliers of the incoming shape are stale: zero them.
    fn use_shape(&mut self, mask: u8) {
        if mask == self.qp_mask {
            return;
        }
        let incoming = self.shapes[mask as usize]
            .take()
            .expect("every shape is built at construction");
        let outgoing = std::mem::replace(&mut self.qp, incoming);
        self.shapes[self.qp_mask as usize] = Some(outgoing);
        self.qp_mask = mask;
        self.qp.z.fill(0.0);
    }

    /// Rows of the QP in use (they change with the row groups needed).
    pub fn active_constraint_rows(&self) -> usize {
        self.qp.rows.len()
    }

    /// Forget the previous plan (next step starts cold).
    pub fn reset(&mut self) {
        self.has_plan = false;
        self.qp.z.fill(0.0);
    }

    fn nh(&self) -> usize {
        self.cfg.horizon
    }

    fn jac_index(&self, k: usize, m: usize) -> usize {
        jac_index(self.cfg.model, self.nh(), k, m)
    }

    fn q_at(x: &[f64], q_hat: &Vector3<f64>, k: usize) -> Vector3<f64> {
        if k == 0 {
            *q_hat
        } else {
            Vector3::new(x[3 * (k - 1)], x[3 * (k - 1) + 1], x[3 * (k - 1) + 2])
        }
    }

    /// Copy the reference window (holding its last sample) into the workspace.
    fn load_window(&mut self, window: &[ReferencePoint]) {
        let nh = self.nh();
        for k in 0..nh {
            self.window[k] = window[k.min(window.len() - 1)];
        }
    }

    /// Warm start: the previous plan shifted by one stage (last stage
    /// repeated, i.e. zero final input), or q̂ held over the horizon.
    fn warm_start(&mut self, q_hat: &Vector3<f64>) {
        let n = self.n;
        if self.has_plan {
            self.x.copy_within(3..n, 0);
            // Multipliers move with their stage (last stage keeps its own).
            let (ni, ns) = (self.qp.input_rows_per_stage, self.qp.stage_rows);
            let n_input = ni * self.nh();
            self.qp.z.copy_within(ni..n_input, 0);
            let m = self.qp.z.len();
            self.qp.z.copy_within(n_input + ns..m, n_input);
        } else {
            for k in 0..self.nh() {
                self.x[3 * k..3 * k + 3].copy_from_slice(q_hat.as_slice());
            }
            self.qp.z.fill(0.0);
        }
    }

    /// Evaluate tip predictions and their Jacobians at `x` (into the
    /// workspace). For euler6 the tip starts from `p_hat`.
    fn eval_tips(&mut self, x_is_trial: bool, q_hat: &Vector3<f64>, with_jac: bool) {
        let nh = self.nh();
        let x = if x_is_trial { &self.x_trial } else { &self.x };
        match self.cfg.model {
            PredictionModel::Exact => {
                for k in 1..=nh {
                    let q = Self::q_at(x, q_hat, k);
                    if with_jac {
                        let (p, j) = kinematics::forward_jacobian(&q);
                        self.tip[k] = p;
                        self.tip_jac[k - 1] = j;
                    } else {
                        self.tip[k] = kinematics::forward(&q);
                    }
                }
            }
            PredictionModel::Euler6 => {
                // p_k = p̂ + Σ_{j<k} J(q_j)(q_{j+1} − q_j)
                self.tip[0] = self.p_hat;
                let mut prev_j = kinematics::jacobian(q_hat);
                for k in 1..=nh {
                    let q_prev = Self::q_at(x, q_hat, k - 1);
                    let q_k = Self::q_at(x, q_hat, k);
                    let d = q_k - q_prev;
                    self.tip[k] = self.tip[k - 1] + prev_j * d;
                    if with_jac {
                        // ∂p_k/∂q_m = J(q_{m−1}) + [m ≤ k−1](T_m − J(q_m)),
                        // T_m[d](i,l) = Σ_c ∂²p_i/∂q_c∂q_l d_c, d = q_{m+1} − q_m.
                        for m in 1..=k {
                            let j_prev = kinematics::jacobian(&Self::q_at(x, q_hat, m - 1));
                            let mut g = j_prev;
                            if m < k {
                                let qm = Self::q_at(x, q_hat, m);
                                let dm = Self::q_at(x, q_hat, m + 1) - qm;
                                let h = kinematics::hessians(&qm);
                                let jm = kinematics::jacobian(&qm);
                                let mut t = Matrix3::zeros();
                                for i in 0..3 {
                                    let row = h[i] * dm;
                                    for l in 0..3 {
                                        t[(i, l)] = row[l];
                                    }
                                }
                                g += t - jm;
                            }
                            let idx = self.jac_index(k, m);
                            self.tip_jac[idx] = g;
                        }
                    }
                    prev_j = kinematics::jacobian(&q_k);
                }
            }
        }
    }

    /// Objective value at the point whose tips are in the workspace.
    fn objective(&self, x: &[f64], q_hat: &Vector3<f64>, u_prev: &Vector3<f64>) -> f64 {
        let w = &self.cfg.weights;
        let mut f = 0.0;
        for k in 1..=self.nh() {
            let r = &self.window[k - 1];
            let e = self.tip[k] - r.p;
            let q = Self::q_at(x, q_hat, k);
            let eq = q - r.q;
            for i in 0..3 {
                f += w.q[i] * e[i] * e[i] + w.q[3 + i] * eq[i] * eq[i];
            }
        }
        for (k, terms) in self.d_coef.iter().enumerate() {
            for axis in 0..3 {
                let mut d = self.d_alpha[k] * q_hat[axis] + self.d_beta[k] * u_prev[axis];
                for &(s, cf) in terms {
                    d += cf * x[3 * (s - 1) + axis];
                }
                f += w.r[axis] * d * d;
            }
        }
        f
    }

    /// Constraint values g(x) ≤ 0 at the point whose tips are in the
    /// workspace, into `out`.
    fn constraint_values(&self, x: &[f64], q_hat: &Vector3<f64>, out: &mut [f64]) {
        for (r, row) in self.qp.rows.iter().enumerate() {
            out[r] = match *row {
                Row::Input {
                    k,
                    axis,
                    sign,
                    bound,
                } => {
                    let d = Self::q_at(x, q_hat, k + 1)[axis] - Self::q_at(x, q_hat, k)[axis];
                    sign * d - sign * bound * self.cfg.ts
                }
                Row::State {
                    k,
                    axis,
                    sign,
                    bound,
                } => sign * (x[3 * (k - 1) + axis] - bound),
                Row::Tip {
                    k,
                    axis,
                    sign,
                    bound,
                } => sign * (self.tip[k][axis] - bound),
                Row::Obstacle { k, j } => {
                    let o = &self.cfg.obstacles[j];
                    o.radius + self.cfg.tip_radius - (self.tip[k] - o.center_vector()).norm()
                }
            };
        }
    }

    fn merit(&self, f: f64, g: &[f64]) -> f64 {
        f + self.merit_penalty * g.iter().map(|v| v.max(0.0)).sum::<f64>()
    }

    /// Linearise at `self.x` and write the QP's P, A, c, b (for the given q̂
    /// and u₋₁). Tips and Jacobians must be evaluated already.
    fn build_qp(&mut self, q_hat: &Vector3<f64>, u_prev: &Vector3<f64>) {
        let nh = self.nh();
        let w = self.cfg.weights;
        let qp = Matrix3::from_diagonal(&Vector3::new(w.q[0], w.q[1], w.q[2]));
        let qq = Matrix3::from_diagonal(&Vector3::new(w.q[3], w.q[4], w.q[5]));

        // Constraint values and nonlinear row gradients.
        let mut g = std::mem::take(&mut self.qp.g);
        self.constraint_values(&self.x, q_hat, &mut g);
        self.qp.g = g;

        // Stage Hessian blocks and gradient.
        for blk in self.hess_blocks.iter_mut() {
            *blk = Matrix3::zeros();
        }
        self.grad.fill(0.0);
        for k in 1..=nh {
            let r = self.window[k - 1];
            let e = self.tip[k] - r.p;
            let we = 2.0 * (qp * e);
            let q = Self::q_at(&self.x, q_hat, k);
            let gq = 2.0 * (qq * (q - r.q));
            for i in 0..3 {
                self.grad[3 * (k - 1) + i] += gq[i];
            }
            let ms = stage_deps(self.cfg.model, k);
            for ma in ms.clone() {
                let ga = self.tip_jac[self.jac_index(k, ma)];
                let gr = ga.transpose() * we;
                for i in 0..3 {
                    self.grad[3 * (ma - 1) + i] += gr[i];
                }
                for mb in ms.clone() {
                    if mb < ma {
                        continue;
                    }
                    let gb = self.tip_jac[self.jac_index(k, mb)];
                    self.hess_blocks[(ma - 1) * nh + (mb - 1)] += 2.0 * ga.transpose() * qp * gb;
                }
            }
            self.hess_blocks[(k - 1) * nh + (k - 1)] += 2.0 * qq;
        }
        // Curvature of the fk terms (exact model): residual- and
        // multiplier-weighted fk Hessians.
        if self.cfg.hessian == HessianApprox::Exact {
            // Per-stage weights of the fk Hessians: residual terms first.
            let mut weight = std::mem::take(&mut self.stage_weight);
            for k in 1..=nh {
                let r = self.window[k - 1];
                weight[k - 1] = 2.0 * (qp * (self.tip[k] - r.p));
            }
            for (ri, row) in self.qp.rows.iter().enumerate() {
                let zr = self.qp.z[ri];
                if zr == 0.0 {
                    continue;
                }
                match *row {
                    Row::Tip { k, axis, sign, .. } => weight[k - 1][axis] += zr * sign,
                    Row::Obstacle { k, j } => {
                        // g = r − ‖p − c‖: ∇²g = −[Jᵀ(I − nnᵀ)J/h + Σ n_i ∇²p_i]
                        let o = &self.cfg.obstacles[j];
                        let v = self.tip[k] - o.center_vector();
                        let h = v.norm().max(1e-9);
                        let nvec = v / h;
                        let jk = self.tip_jac[k - 1];
                        let proj = Matrix3::identity() - nvec * nvec.transpose();
                        self.hess_blocks[(k - 1) * nh + (k - 1)] -=
                            zr * (jk.transpose() * proj * jk) / h;
                        weight[k - 1] -= zr * nvec;
                    }
                    _ => {}
                }
            }
            for k in 1..=nh {
                let q = Self::q_at(&self.x, q_hat, k);
                let hs = kinematics::hessians(&q);
                let wk = weight[k - 1];
                let blk = &mut self.hess_blocks[(k - 1) * nh + (k - 1)];
                for i in 0..3 {
                    *blk += wk[i] * hs[i];
                }
            }
            self.stage_weight = weight;
        }

        // P values.
        {
            let vals = self.p.values_mut();
            vals.copy_from_slice(&self.p_input.matrix.nzval);
        }
        for ka in 1..=nh {
            for kb in ka..=nh {
                let posv = self.block_pos[(ka - 1) * nh + (kb - 1)];
                if posv[0] == usize::MAX && posv[4] == usize::MAX {
                    continue;
                }
                let blk = self.hess_blocks[(ka - 1) * nh + (kb - 1)];
                let vals = self.p.values_mut();
                for i in 0..3 {
                    for j in 0..3 {
                        let pos = posv[3 * i + j];
                        if pos != usize::MAX {
                            vals[pos] += blk[(i, j)];
                        }
                    }
                }
            }
        }

        if self.cfg.hessian == HessianApprox::Exact {
            self.regularise_p();
        }

        // A values of nonlinear rows and their b = A x̄ − g(x̄).
        self.refresh_nonlinear_rows();
        for (ri, row) in self.qp.rows.iter().enumerate() {
            if !matches!(row, Row::Tip { .. } | Row::Obstacle { .. }) {
                continue;
            }
            let span = self.qp.row_start[ri]..self.qp.row_start[ri + 1];
            let a_x: f64 = self.qp.row_pos[span]
                .iter()
                .map(|&pos| self.qp.a.matrix.nzval[pos] * self.x[self.qp.a.cols[pos]])
                .sum();
            self.qp.b[ri] = a_x - self.qp.g[ri];
        }
        // Linear rows' b (input rows at k = 0 carry q̂).
        for (ri, row) in self.qp.rows.iter().enumerate() {
            match *row {
                Row::Input {
                    k,
                    axis,
                    sign,
                    bound,
                } => {
                    self.qp.b[ri] =
                        sign * bound * self.cfg.ts + if k == 0 { sign * q_hat[axis] } else { 0.0 };
                }
                Row::State { sign, bound, .. } => self.qp.b[ri] = sign * bound,
                _ => {}
            }
        }

        // c = ∇f(x̄) − P x̄. The input penalty's gradient is P_input x̄ + 2DᵀR e,
        // so c = grad_fk − (P − P_input) x̄ + 2DᵀR e.
        self.p.mul_symmetric_upper(&self.x, &mut self.work_n);
        self.p_input.mul_symmetric_upper(&self.x, &mut self.work_n2);
        for i in 0..self.n {
            self.c[i] = self.grad[i] - self.work_n[i] + self.work_n2[i];
        }
        self.add_input_gradient_linear(q_hat, u_prev, 1.0);
        self.built_for = (*q_hat, *u_prev);
    }

    /// Make P positive definite with the least diagonal shift that a dense
    /// Cholesky accepts (0 when the exact Hessian is already PD, as it is
    /// near a strict local minimum): Newton steps where possible, descent
    /// directions elsewhere. Falls back to per-stage PSD projection.
    fn regularise_p(&mut self) {
        let scale = self
            .diag_pos
            .iter()
            .map(|&k| self.p.matrix.nzval[k].abs())
            .fold(0.0f64, f64::max)
            .max(1e-12);
        let mut shift = 0.0;
        for attempt in 0..16 {
            if self.is_positive_definite() {
                if self.trace {
                    eprintln!("   shift {shift:.3e} scale {scale:.3e}");
                }
                return;
            }
            let next = if attempt == 0 {
                1e-8 * scale
            } else {
                shift * 4.0
            };
            for &k in &self.diag_pos {
                self.p.matrix.nzval[k] += next - shift;
            }
            shift = next;
        }
        if self.is_positive_definite() {
            return;
        }
        // Last resort: rebuild P from PSD-projected stage blocks.
        let nh = self.nh();
        self.p
            .values_mut()
            .copy_from_slice(&self.p_input.matrix.nzval);
        for k in 1..=nh {
            let idx = (k - 1) * nh + (k - 1);
            let blk = project_psd(&self.hess_blocks[idx]);
            let posv = self.block_pos[idx];
            for i in 0..3 {
                for j in i..3 {
                    self.p.matrix.nzval[posv[3 * i + j]] += blk[(i, j)];
                }
            }
        }
    }

    /// Dense in-place Cholesky of P (upper CSC) in the preallocated buffer.
    #[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(d > 0.0)` rejects NaN, on purpose
    fn is_positive_definite(&mut self) -> bool {
        let n = self.n;
        let l = &mut self.dense;
        l.fill(0.0);
        for (k, (&r, &c)) in self.p.matrix.rowval.iter().zip(&self.p.cols).enumerate() {
            l[c * n + r] = self.p.matrix.nzval[k]; // lower: (row c, col r)
        }
        for j in 0..n {
            let mut d = l[j * n + j];
            for k in 0..j {
                d -= l[j * n + k] * l[j * n + k];
            }
            if !(d > 0.0) || !d.is_finite() {
                return false;
            }
            let d = d.sqrt();
            l[j * n + j] = d;
            for i in j + 1..n {
                let mut v = l[i * n + j];
                for k in 0..j {
                    v -= l[i * n + k] * l[j * n + k];
                }
                l[i * n + j] = v / d;
            }
        }
        true
    }

    /// c += sign · 2DᵀR e(q̂, u₋₁).
    fn add_input_gradient_linear(
        &mut self,
        q_hat: &Vector3<f64>,
        u_prev: &Vector3<f64>,
        sign: f64,
    ) {
        let r_w = self.cfg.weights.r;
        for (k, terms) in self.d_coef.iter().enumerate() {
            for axis in 0..3 {
                let e = self.d_alpha[k] * q_hat[axis] + self.d_beta[k] * u_prev[axis];
                if e == 0.0 {
                    continue;
                }
                for &(s, cf) in terms {
                    self.c[3 * (s - 1) + axis] += sign * 2.0 * r_w[axis] * cf * e;
                }
            }
        }
    }

    /// Full gradient of the objective at `self.x` (tips evaluated), into
    /// `work_n`.
    fn objective_gradient(&mut self, q_hat: &Vector3<f64>, u_prev: &Vector3<f64>) {
        let nh = self.nh();
        let w = self.cfg.weights;
        let qp = Matrix3::from_diagonal(&Vector3::new(w.q[0], w.q[1], w.q[2]));
        let qq = Matrix3::from_diagonal(&Vector3::new(w.q[3], w.q[4], w.q[5]));
        let grad = &mut self.work_n;
        grad.fill(0.0);
        for k in 1..=nh {
            let r = self.window[k - 1];
            let we = 2.0 * (qp * (self.tip[k] - r.p));
            let q = Self::q_at(&self.x, q_hat, k);
            let gq = 2.0 * (qq * (q - r.q));
            for i in 0..3 {
                grad[3 * (k - 1) + i] += gq[i];
            }
            let ms = stage_deps(self.cfg.model, k);
            for m in ms {
                let idx = jac_index(self.cfg.model, nh, k, m);
                let gr = self.tip_jac[idx].transpose() * we;
                for i in 0..3 {
                    grad[3 * (m - 1) + i] += gr[i];
                }
            }
        }
        let r_w = w.r;
        for (k, terms) in self.d_coef.iter().enumerate() {
            for axis in 0..3 {
                let mut d = self.d_alpha[k] * q_hat[axis] + self.d_beta[k] * u_prev[axis];
                for &(s, cf) in terms {
                    d += cf * self.x[3 * (s - 1) + axis];
                }
                for &(s, cf) in terms {
                    grad[3 * (s - 1) + axis] += 2.0 * r_w[axis] * cf * d;
                }
            }
        }
    }

    /// KKT residual of the NLP at `self.x` with multipliers `self.qp.z`.
    /// Requires tips, Jacobians and A values at `self.x`.
    fn kkt_residual(&mut self, q_hat: &Vector3<f64>, u_prev: &Vector3<f64>) -> f64 {
        self.objective_gradient(q_hat, u_prev);
        // Gradients of nonlinear rows at x: refresh A values.
        self.refresh_nonlinear_rows();
        let mut atz = std::mem::take(&mut self.work_n2);
        self.qp.a.mul_transpose(&self.qp.z, &mut atz);
        let mut stat: f64 = 0.0;
        for (gi, ai) in self.work_n.iter().zip(&atz) {
            stat = stat.max((gi + ai).abs());
        }
        self.work_n2 = atz;
        let mut g = std::mem::take(&mut self.qp.work_m);
        self.constraint_values(&self.x, q_hat, &mut g);
        let mut prim: f64 = 0.0;
        let mut comp: f64 = 0.0;
        for (gi, zi) in g.iter().zip(&self.qp.z) {
            prim = prim.max(gi.max(0.0));
            comp = comp.max((gi * zi).abs());
        }
        self.qp.work_m = g;
        if self.trace {
            eprintln!("   kkt stat {stat:.3e} prim {prim:.3e} comp {comp:.3e}");
        }
        stat.max(prim).max(comp)
    }

    /// Rewrite A's nonlinear rows for the tips/Jacobians in the workspace.
    fn refresh_nonlinear_rows(&mut self) {
        for (ri, row) in self.qp.rows.iter().enumerate() {
            let (k, dir) = match *row {
                Row::Tip { k, axis, sign, .. } => {
                    let mut d = Vector3::zeros();
                    d[axis] = sign;
                    (k, d)
                }
                Row::Obstacle { k, j } => {
                    let o = &self.cfg.obstacles[j];
                    let v = self.tip[k] - o.center_vector();
                    (k, -(v / v.norm().max(1e-12)))
                }
                _ => continue,
            };
            let start = self.qp.row_start[ri];
            let ms = stage_deps(self.cfg.model, k);
            for (idx, m) in ms.enumerate() {
                let gm = self.tip_jac[self.jac_index(k, m)];
                let rowv = gm.transpose() * dir;
                for col in 0..3 {
                    self.qp.a.matrix.nzval[self.qp.row_pos[start + 3 * idx + col]] = rowv[col];
                }
            }
        }
    }

    fn solve_qp(&mut self) -> QpOutcome {
        let upd = self
            .qp
            .solver
            .update_P(&self.p.matrix.nzval)
            .and_then(|_| self.qp.solver.update_A(&self.qp.a.matrix.nzval))
            .and_then(|_| self.qp.solver.update_q(&self.c))
            .and_then(|_| self.qp.solver.update_b(&self.qp.b));
        if upd.is_err() {
            return QpOutcome {
                ok: false,
                iterations: 0,
            };
        }
        self.qp.solver.solve();
        let sol = &self.qp.solver.solution;
        let ok = matches!(
            sol.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) && sol.x.iter().all(|v| v.is_finite());
        QpOutcome {
            ok,
            iterations: sol.iterations,
        }
    }

    /// Preparation phase: warm start, linearise and build the QP, using the
    /// predicted q̂ and u₋₁ (the feedback phase corrects both).
    pub fn prepare(
        &mut self,
        window: &[ReferencePoint],
        q_pred: &Vector3<f64>,
        u_pred: &Vector3<f64>,
    ) {
        self.load_window(window);
        self.warm_start(q_pred);
        self.p_hat = kinematics::forward(q_pred);
        self.eval_tips(false, q_pred, true);
        self.build_qp(q_pred, u_pred);
    }

    /// Feedback phase: plug in the measured q̂ and u₋₁ (exactly, since they
    /// enter the exact-model QP linearly) and solve one QP. Returns whether
    /// the QP solved and its iteration count.
    fn feedback(&mut self, q_hat: &Vector3<f64>, u_prev: &Vector3<f64>) -> QpOutcome {
        let (q_old, u_old) = self.built_for;
        if self.cfg.model == PredictionModel::Euler6 && q_old != *q_hat {
            // q̂ enters the Euler tip propagation nonlinearly: relinearise.
            self.p_hat = kinematics::forward(q_hat);
            self.eval_tips(false, q_hat, true);
            self.build_qp(q_hat, u_prev);
        } else if q_old != *q_hat || u_old != *u_prev {
            self.add_input_gradient_linear(&q_old, &u_old, -1.0);
            self.add_input_gradient_linear(q_hat, u_prev, 1.0);
            for (ri, row) in self.qp.rows.iter().enumerate() {
                if let Row::Input {
                    k: 0,
                    axis,
                    sign,
                    bound,
                } = *row
                {
                    self.qp.b[ri] = sign * bound * self.cfg.ts + sign * q_hat[axis];
                }
            }
            self.built_for = (*q_hat, *u_prev);
        }
        self.solve_qp()
    }

    /// Take the QP solution as a step from the current iterate with a
    /// backtracking line search on the ℓ1 merit function.
    fn take_step(&mut self, q_hat: &Vector3<f64>, u_prev: &Vector3<f64>) {
        let n = self.n;
        let zmax = self
            .qp
            .solver
            .solution
            .z
            .iter()
            .fold(0.0f64, |a, v| a.max(v.abs()));
        self.merit_penalty = self.merit_penalty.max(1.5 * zmax + 1e-3);
        // Merit at the current iterate (tips in workspace are at self.x).
        let f0 = self.objective(&self.x, q_hat, u_prev);
        let mut g0 = std::mem::take(&mut self.qp.work_m);
        self.constraint_values(&self.x, q_hat, &mut g0);
        let phi0 = self.merit(f0, &g0);
        let viol0: f64 = g0.iter().map(|v| v.max(0.0)).sum();
        self.qp.work_m = g0;
        self.objective_gradient(q_hat, u_prev);
        let mut dir_deriv = 0.0;
        for i in 0..n {
            dir_deriv += self.work_n[i] * (self.qp.solver.solution.x[i] - self.x[i]);
        }
        dir_deriv -= self.merit_penalty * viol0;
        let mut alpha = 1.0;
        for _ in 0..12 {
            for i in 0..n {
                self.x_trial[i] = self.x[i] + alpha * (self.qp.solver.solution.x[i] - self.x[i]);
            }
            self.eval_tips(true, q_hat, false);
            let f = self.objective(&self.x_trial, q_hat, u_prev);
            let mut g = std::mem::take(&mut self.qp.work_m);
            self.constraint_values(&self.x_trial, q_hat, &mut g);
            let phi = self.merit(f, &g);
            self.qp.work_m = g;
            if self.trace {
                eprintln!("   ls alpha {alpha} phi {phi:.9e} phi0 {phi0:.9e} dd {dir_deriv:.3e}");
            }
            // Armijo, relaxed by a few ulps of φ so roundoff cannot stall a
            // step whose predicted decrease is below machine precision.
            let slack = 10.0 * f64::EPSILON * phi0.abs();
            if phi <= phi0 + 1e-4 * alpha * dir_deriv.min(0.0) + slack
                || dir_deriv >= 0.0 && alpha == 1.0
            {
                break;
            }
            alpha *= 0.5;
        }
        self.x.copy_from_slice(&self.x_trial);
        self.qp.z.copy_from_slice(&self.qp.solver.solution.z);
    }

    /// One controller sample: returns the input to apply over [t, t + Ts).
    pub fn solve_step(
        &mut self,
        q_hat: &Vector3<f64>,
        u_prev: &Vector3<f64>,
        window: &[ReferencePoint],
    ) -> StepReport {
        let start = Instant::now();
        let bounds = self.cfg.bounds;
        let finite = q_hat.iter().chain(u_prev.iter()).all(|v| v.is_finite())
            && !window.is_empty()
            && window
                .iter()
                .all(|r| r.p.iter().chain(r.q.iter()).all(|v| v.is_finite()));
        if !finite {
            return StepReport {
                u: bounds.saturate_input(&Vector3::zeros()),
                status: StepStatus::RejectedInput,
                solve_time: start.elapsed().as_secs_f64(),
                qp_iterations: 0,
                sqp_iterations: 0,
                kkt_residual: f64::NAN,
            };
        }
        // Fallback candidate: the previous plan's next input.
        let fallback = if self.has_plan && self.nh() >= 2 {
            let q1 = Self::q_at(&self.x, q_hat, 1);
            let q2 = Self::q_at(&self.x, q_hat, 2);
            Some((q2 - q1) / self.cfg.ts)
        } else {
            None
        };
        self.merit_penalty = 0.0;
        let mask = self.required_groups(q_hat);
        self.use_shape(mask);
        self.prepare(window, q_hat, u_prev);
        let mut qp_iterations = 0;
        let mut sqp_iterations = 0;
        let mut status = StepStatus::MaxIterations;
        let mut kkt = f64::NAN;
        // RTI does one QP per sample once it has a plan to track; its very
        // first sample (cold start, no plan) is solved to convergence, as
        // RTI schemes are initialised.
        let rti = self.cfg.mode == SolveMode::Rti && self.has_plan;
        let max_it = if rti { 1 } else { self.cfg.max_sqp_iterations };
        let mut failed = false;
        for it in 0..max_it {
            if it > 0 {
                if self.cfg.time_budget > 0.0
                    && start.elapsed().as_secs_f64() > self.cfg.time_budget
                {
                    status = StepStatus::OutOfTime;
                    break;
                }
                self.build_qp(q_hat, u_prev);
            }
            let out = if it == 0 {
                self.feedback(q_hat, u_prev)
            } else {
                self.solve_qp()
            };
            qp_iterations += out.iterations;
            sqp_iterations += 1;
            if !out.ok {
                failed = it == 0;
                break;
            }
            self.take_step(q_hat, u_prev);
            self.eval_tips(false, q_hat, true);
            kkt = self.kkt_residual(q_hat, u_prev);
            if self.trace {
                eprintln!(
                    "it {it} qp_its {} kkt {kkt:.3e} status {:?}",
                    out.iterations, self.qp.solver.solution.status
                );
            }
            if rti {
                status = StepStatus::Converged;
                break;
            }
            if kkt <= self.cfg.kkt_tolerance {
                status = StepStatus::Converged;
                break;
            }
        }
        let u = if failed {
            let (u, st) = match fallback {
                Some(u) if u.iter().all(|v| v.is_finite()) => (u, StepStatus::FallbackShifted),
                _ => (Vector3::zeros(), StepStatus::FallbackZero),
            };
            status = st;
            // Keep the shifted plan as the next warm start only if it exists.
            self.has_plan = matches!(st, StepStatus::FallbackShifted);
            u
        } else {
            self.has_plan = true;
            (Self::q_at(&self.x, q_hat, 1) - q_hat) / self.cfg.ts
        };
        StepReport {
            u: bounds.saturate_input(&u),
            status,
            solve_time: start.elapsed().as_secs_f64(),
            qp_iterations,
            sqp_iterations,
            kkt_residual: kkt,
        }
    }
}

impl GrowthController for Nmpc {
    fn step(&mut self, input: &StepInput<'_>) -> StepReport {
        self.solve_step(&input.q, &input.u_prev, input.window)
    }
    fn name(&self) -> &'static str {
        "nmpc"
    }
    fn reset(&mut self) {
        Nmpc::reset(self);
    }
}

/// The stages m whose configuration q_m the predicted tip p_k depends on:
/// only k for the exact model, 1..=k for euler6 (Euler-propagated tip).
fn stage_deps(model: PredictionModel, k: usize) -> std::ops::RangeInclusive<usize> {
    match model {
        PredictionModel::Exact => k..=k,
        PredictionModel::Euler6 => 1..=k,
    }
}

/// Where ∂p_k/∂q_m lives in the flat tip-Jacobian workspace.
fn jac_index(model: PredictionModel, nh: usize, k: usize, m: usize) -> usize {
    match model {
        PredictionModel::Exact => k - 1,
        PredictionModel::Euler6 => (k - 1) * nh + (m - 1),
    }
}

/// Nearest PSD matrix (eigenvalues clipped at 0) of a symmetric 3×3 block.
fn project_psd(m: &Matrix3<f64>) -> Matrix3<f64> {
    let sym = 0.5 * (m + m.transpose());
    let eig = SymmetricEigen::new(sym);
    if eig.eigenvalues.iter().all(|&l| l >= 0.0) {
        return sym;
    }
    let clipped = eig.eigenvalues.map(|l| l.max(0.0));
    eig.eigenvectors * Matrix3::from_diagonal(&clipped) * eig.eigenvectors.transpose()
}

fn qp_settings(cfg: &NmpcConfig) -> DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .equilibrate_enable(false)
        .iterative_refinement_enable(false)
        .max_iter(cfg.qp_max_iterations)
        .tol_gap_abs(cfg.qp_tolerance)
        .tol_gap_rel(cfg.qp_tolerance)
        .tol_feas(cfg.qp_tolerance)
        .build()
        .expect("valid Clarabel settings")
}

#[allow(dead_code)]
fn _assert_csc(_: &CscMatrix<f64>) {}
