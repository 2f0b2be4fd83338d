//! Finite-difference checks of [`TrackingCost`]: the value against the
//! gradient, the gradient against the Hessian pieces, and the QP's split
//! of the input gradient against the direct one — at seeded random points,
//! a third of the bending angles (of q̂ and the stages) θ_i = 0 exactly,
//! for both input penalties and both prediction models (one section), and
//! for 2 and 3 sections (NQ = 5, 7; exact model); half the inputs lag.

use nalgebra::{DMatrix, Vector3};
use sprout_common::rng::SplitMix64;
use sprout_common::scenario::{InputPenalty, PredictionModel};
use sprout_common::sections::{self, SectionLayout};
use sprout_common::{ReferencePoint, Weights};

use super::cost::TrackingCost;
use super::lag::InputMap;
use super::prediction::{Block, Prediction, Q};
use crate::num::nan_max;
use crate::sparse::PatternBuilder;

/// A one-section configuration; θ = 0 exactly a third of the time.
fn config(rng: &mut SplitMix64) -> Vector3<f64> {
    let theta = if rng.chance(1.0 / 3.0) {
        0.0
    } else {
        rng.uniform(-3.0, 3.0)
    };
    Vector3::new(rng.uniform(0.2, 3.0), theta, rng.uniform(-3.0, 3.0))
}

/// A configuration of NQ entries; each θ_i = 0 exactly a third of the
/// time (for NQ = 3 the draws of [`config`]).
fn config_n<const NQ: usize>(rng: &mut SplitMix64) -> Q<NQ> {
    if NQ == 3 {
        let c = config(rng);
        return Q::<NQ>::from_fn(|i, _| c[i]);
    }
    let mut q = Q::<NQ>::zeros();
    q[0] = rng.uniform(0.2, 3.0);
    for i in 0..(NQ - 1) / 2 {
        q[SectionLayout::theta_index(i)] = if rng.chance(1.0 / 3.0) {
            0.0
        } else {
            rng.uniform(-3.0, 3.0)
        };
        q[SectionLayout::phi_index(i)] = rng.uniform(-3.0, 3.0);
    }
    q
}

/// A layout of `(NQ − 1)/2` sections with proximal lengths in [0.2, 1.5).
fn layout<const NQ: usize>(rng: &mut SplitMix64) -> SectionLayout {
    let lengths: Vec<f64> = (1..(NQ - 1) / 2).map(|_| rng.uniform(0.2, 1.5)).collect();
    SectionLayout::new(&lengths).unwrap()
}

fn vec3(rng: &mut SplitMix64, lo: f64, hi: f64) -> Vector3<f64> {
    Vector3::new(
        rng.uniform(lo, hi),
        rng.uniform(lo, hi),
        rng.uniform(lo, hi),
    )
}

/// A weight; zero a quarter of the time (so each term is also seen alone).
fn weight(rng: &mut SplitMix64, hi: f64) -> f64 {
    if rng.chance(0.25) {
        0.0
    } else {
        rng.uniform(0.05, hi)
    }
}

/// One random problem instance: cost, prediction workspace and point.
struct Case<const NQ: usize> {
    layout: SectionLayout,
    model: PredictionModel,
    weights: Weights,
    cost: TrackingCost<NQ>,
    pred: Prediction<NQ>,
    q_hat: Q<NQ>,
    u_prev: Q<NQ>,
    lag: Q<NQ>,
    x: Vec<f64>,
}

impl<const NQ: usize> Case<NQ> {
    fn random(
        rng: &mut SplitMix64,
        model: PredictionModel,
        penalty: InputPenalty,
        nh: usize,
    ) -> Self {
        let layout = layout::<NQ>(rng);
        let ts = [0.1, 0.05, 0.2][(rng.next_u64() % 3) as usize];
        let q = std::array::from_fn(|_| weight(rng, 10.0));
        let mut weights = Weights {
            q,
            r: std::array::from_fn(|_| weight(rng, 2.0)),
        };
        if NQ > 3 {
            // No configuration reference for n > 1 (NmpcConfig::validate).
            weights.q[3..6].fill(0.0);
        }
        // Half the inputs lag (the command map of `lag`), from a random state.
        let tau: [f64; NQ] = std::array::from_fn(|_| rng.uniform(-0.5, 0.5).max(0.0));
        let mut cost =
            TrackingCost::new(layout, weights, &InputMap::new(ts, nh, &tau), nh, penalty);
        let lag = Q::<NQ>::from_fn(|_, _| rng.uniform(-0.5, 0.5));
        cost.set_lag_state(&lag);
        let window: Vec<ReferencePoint> = (0..nh)
            .map(|_| ReferencePoint {
                p: vec3(rng, -2.0, 2.0),
                q: config(rng),
            })
            .collect();
        cost.load_window(&window);
        let q_hat = config_n::<NQ>(rng);
        let mut x = Vec::with_capacity(NQ * nh);
        for _ in 0..nh {
            x.extend_from_slice(config_n::<NQ>(rng).as_slice());
        }
        let u_prev = Q::<NQ>::from_fn(|_, _| rng.uniform(-0.5, 0.5));
        Self {
            layout,
            model,
            weights,
            cost,
            pred: Prediction::new(layout, model, nh),
            q_hat,
            u_prev,
            lag,
            x,
        }
    }

    /// fk(q̂), where the euler6 tips start.
    fn p_hat(&self) -> Vector3<f64> {
        sections::tip(&self.layout, &self.q_hat)
    }

    fn value(&mut self, x: &[f64]) -> f64 {
        self.pred.p_hat = self.p_hat();
        self.pred.eval(x, &self.q_hat, false);
        self.cost
            .value(x, &self.q_hat, &self.u_prev, &self.pred.tip)
    }

    fn gradient(&mut self, x: &[f64]) -> Vec<f64> {
        self.pred.p_hat = self.p_hat();
        self.pred.eval(x, &self.q_hat, true);
        let mut g = vec![0.0; x.len()];
        self.cost
            .gradient(x, &self.q_hat, &self.u_prev, &self.pred, &mut g);
        g
    }

    /// The constant input Hessian `2DᵀRD`, dense.
    fn input_hessian(&self) -> DMatrix<f64> {
        let n = self.x.len();
        let mut pb = PatternBuilder::default();
        self.cost.add_input_pattern(&mut pb);
        let p = pb.build(n, n);
        let vals = self.cost.input_hessian(&p);
        let mut h = DMatrix::zeros(n, n);
        for (k, (&r, &c)) in p.matrix.rowval.iter().zip(&p.cols).enumerate() {
            h[(r, c)] += vals[k];
            if r != c {
                h[(c, r)] += vals[k];
            }
        }
        h
    }

    /// The Hessian the cost's pieces give at `self.x`: Gauss-Newton blocks,
    /// with `curvature` the tip-curvature term (exact model), plus `2DᵀRD`.
    fn hessian(&mut self, curvature: bool) -> DMatrix<f64> {
        let nh = self.x.len() / NQ;
        let x = self.x.clone();
        self.gradient(&x); // tips and Jacobians at x
        let mut blocks = vec![Block::<NQ>::zeros(); nh * nh];
        self.cost.gauss_newton_blocks(&self.pred, &mut blocks);
        if curvature {
            let mut w = vec![Vector3::zeros(); nh];
            self.cost.tip_weights(&self.pred.tip, &mut w);
            self.cost
                .add_tip_curvature(&w, &self.x, &self.q_hat, &mut blocks);
        }
        let mut h = self.input_hessian();
        for a in 0..nh {
            for b in a..nh {
                let blk = blocks[a * nh + b];
                for i in 0..NQ {
                    for j in 0..NQ {
                        h[(NQ * a + i, NQ * b + j)] += blk[(i, j)];
                        if a != b {
                            h[(NQ * b + j, NQ * a + i)] += blk[(i, j)];
                        }
                    }
                }
            }
        }
        h
    }

    /// Central differences of `f` along every coordinate.
    fn fd_gradient(&mut self, h: f64) -> Vec<f64> {
        let mut xp = self.x.clone();
        (0..self.x.len())
            .map(|i| {
                let xi = self.x[i];
                xp[i] = xi + h;
                let fp = self.value(&xp);
                xp[i] = xi - h;
                let fm = self.value(&xp);
                xp[i] = xi;
                (fp - fm) / (2.0 * h)
            })
            .collect()
    }

    /// Central differences of the analytic gradient (column j = ∂∇f/∂x_j).
    fn fd_hessian(&mut self, h: f64) -> DMatrix<f64> {
        let n = self.x.len();
        let mut out = DMatrix::zeros(n, n);
        let mut xp = self.x.clone();
        for j in 0..n {
            let xj = self.x[j];
            xp[j] = xj + h;
            let gp = self.gradient(&xp);
            xp[j] = xj - h;
            let gm = self.gradient(&xp);
            xp[j] = xj;
            for i in 0..n {
                out[(i, j)] = (gp[i] - gm[i]) / (2.0 * h);
            }
        }
        out
    }

    /// Central differences of the predicted tips: `∂p_k/∂q_m`, dense 3N×NQ·N.
    fn fd_tip_jacobian(&mut self, h: f64) -> DMatrix<f64> {
        let n = self.x.len();
        let nh = n / NQ;
        let mut out = DMatrix::zeros(3 * nh, n);
        let mut xp = self.x.clone();
        self.pred.p_hat = self.p_hat();
        for j in 0..n {
            let xj = self.x[j];
            xp[j] = xj + h;
            self.pred.eval(&xp, &self.q_hat, false);
            let tp = self.pred.tip.clone();
            xp[j] = xj - h;
            self.pred.eval(&xp, &self.q_hat, false);
            xp[j] = xj;
            for k in 1..=nh {
                for i in 0..3 {
                    out[(3 * (k - 1) + i, j)] = (tp[k][i] - self.pred.tip[k][i]) / (2.0 * h);
                }
            }
        }
        out
    }
}

/// A plan `[q̂, q_1, …, q_N]` reached from `q_hat` by random inputs within
/// the bounds, half of them on a bound.
pub(super) fn random_rate_plan<const NQ: usize>(
    rng: &mut SplitMix64,
    cfg: &super::NmpcConfig,
    q_hat: &Q<NQ>,
) -> Vec<Q<NQ>> {
    let b = &cfg.bounds;
    let mut plan = vec![*q_hat; cfg.horizon + 1];
    for k in 1..=cfg.horizon {
        let u = Q::<NQ>::from_fn(|i, _| {
            if rng.chance(0.5) {
                if rng.chance(0.5) {
                    b.u_min[i]
                } else {
                    b.u_max[i]
                }
            } else {
                rng.uniform(b.u_min[i], b.u_max[i])
            }
        });
        plan[k] = plan[k - 1] + cfg.ts * u;
    }
    plan
}

fn max_abs(v: impl IntoIterator<Item = f64>) -> f64 {
    v.into_iter().fold(0.0, |a, b| nan_max(a, b.abs()))
}

const CASES: u64 = 40;
const MODELS: [PredictionModel; 2] = [PredictionModel::Exact, PredictionModel::Euler6];
const PENALTIES: [InputPenalty; 2] = [InputPenalty::DeltaU, InputPenalty::U];

/// Every (model, penalty) pair over `CASES` seeded points, horizons 1..=5
/// (for n > 1 sections the exact model only: euler6 is one-section).
fn for_each_case<const NQ: usize>(mut f: impl FnMut(&str, &mut Case<NQ>)) {
    let mut straight = 0; // bending angles (of q̂ or a stage) θ_i = 0 exactly
    let models: &[PredictionModel] = if NQ == 3 { &MODELS } else { &MODELS[..1] };
    for (mi, &model) in models.iter().enumerate() {
        for (pi, &penalty) in PENALTIES.iter().enumerate() {
            let mut rng =
                SplitMix64::new(0x5eed_0000 + 16 * mi as u64 + pi as u64 + 256 * NQ as u64);
            for seed in 0..CASES {
                let nh = 1 + (seed % 5) as usize;
                let mut case = Case::<NQ>::random(&mut rng, model, penalty, nh);
                let thetas = |q: &[f64]| (1..NQ).step_by(2).filter(|&i| q[i] == 0.0).count();
                straight += thetas(case.q_hat.as_slice());
                straight += case.x.chunks(NQ).map(thetas).sum::<usize>();
                let name = format!("NQ = {NQ} {model:?}/{penalty:?} case {seed} (N = {nh})");
                f(&name, &mut case);
            }
        }
    }
    let want = if NQ == 3 { 100 } else { 50 };
    assert!(
        straight >= want,
        "only {straight} bending angles with θ = 0"
    );
}

/// The gradient is the derivative of the value: ‖∇f − ∇_FD f‖∞ ≤ 1e-6‖∇f‖∞.
fn gradient_check<const NQ: usize>() -> f64 {
    let mut worst: f64 = 0.0;
    for_each_case::<NQ>(|name, case| {
        let x = case.x.clone();
        let g = case.gradient(&x);
        let fd = case.fd_gradient(1e-5);
        let scale = max_abs(g.iter().copied()).max(1e-6);
        let err = max_abs(g.iter().zip(&fd).map(|(a, b)| a - b)) / scale;
        worst = worst.max(err);
        assert!(err <= 1e-6, "{name}: relative gradient error {err:.3e}");
    });
    worst
}

#[test]
fn cost_gradient_matches_central_differences_of_the_value() {
    let w = [
        gradient_check::<3>(),
        gradient_check::<5>(),
        gradient_check::<7>(),
    ];
    eprintln!("worst relative gradient error (NQ = 3, 5, 7) {w:?}");
}

/// Exact model: Gauss-Newton blocks + tip curvature + 2DᵀRD is the Hessian
/// (the derivative of the gradient). Euler6's exact Hessian needs third
/// derivatives of fk and the QP uses Gauss-Newton: there the blocks must
/// be `2JᵀQ_pJ + 2Q_q` with J the central-difference Jacobian of the
/// Euler-propagated tips, which also checks that Jacobian.
fn hessian_check<const NQ: usize>() -> (f64, f64) {
    let (mut worst_h, mut worst_gn): (f64, f64) = (0.0, 0.0);
    for_each_case::<NQ>(|name, case| {
        let n = case.x.len();
        match case.model {
            PredictionModel::Exact => {
                let h = case.hessian(true);
                let fd = case.fd_hessian(1e-5);
                let scale = max_abs(h.iter().copied()).max(1e-6);
                let err = max_abs((&h - &fd).iter().copied()) / scale;
                worst_h = worst_h.max(err);
                assert!(err <= 1e-6, "{name}: relative Hessian error {err:.3e}");
            }
            PredictionModel::Euler6 => {
                let h = case.hessian(false);
                let j = case.fd_tip_jacobian(1e-5);
                let w = case.weights;
                let nh = n / NQ;
                let mut qp = DMatrix::zeros(3 * nh, 3 * nh);
                let mut qq = DMatrix::zeros(n, n);
                for i in 0..3 * nh {
                    qp[(i, i)] = w.q[i % 3];
                }
                for i in 0..n {
                    if i % NQ < 3 {
                        qq[(i, i)] = w.q[3 + i % NQ];
                    }
                }
                let gn = 2.0 * j.transpose() * qp * &j + 2.0 * qq + case.input_hessian();
                let scale = max_abs(h.iter().copied()).max(1e-6);
                let err = max_abs((&h - &gn).iter().copied()) / scale;
                worst_gn = worst_gn.max(err);
                assert!(err <= 1e-6, "{name}: relative Gauss-Newton error {err:.3e}");
            }
        }
    });
    (worst_h, worst_gn)
}

#[test]
fn cost_hessian_pieces_match_central_differences() {
    let w = [
        hessian_check::<3>(),
        hessian_check::<5>(),
        hessian_check::<7>(),
    ];
    eprintln!("worst relative (Hessian, Gauss-Newton) error (NQ = 3, 5, 7) {w:?}");
}

/// The QP writes the input gradient as `2DᵀRD·x + 2DᵀR e` (P_input x plus
/// the affine part the feedback phase updates); it must equal the direct
/// `2DᵀR(Dx + e)` of [`TrackingCost::gradient`] up to roundoff.
fn split_check<const NQ: usize>() {
    for_each_case::<NQ>(|name, case| {
        let x = case.x.clone();
        let g = case.gradient(&x);
        let mut split = vec![0.0; x.len()];
        case.cost
            .tracking_gradient(&x, &case.q_hat, &case.pred, &mut split);
        let hx = case.input_hessian() * nalgebra::DVector::from_column_slice(&x);
        for (s, v) in split.iter_mut().zip(hx.iter()) {
            *s += v;
        }
        case.cost
            .add_input_gradient_affine(&case.q_hat, &case.u_prev, &case.lag, 1.0, &mut split);
        let scale = max_abs(g.iter().copied()).max(1e-6);
        let err = max_abs(g.iter().zip(&split).map(|(a, b)| a - b)) / scale;
        assert!(err <= 1e-12, "{name}: relative split error {err:.3e}");
    });
}

#[test]
fn qp_split_of_the_input_gradient_matches_the_gradient() {
    split_check::<3>();
    split_check::<5>();
    split_check::<7>();
}

/// The body-distance row of docs/model.md §6 over every section (docs/model.md §7):
/// `d(q) = min_{i,σ} ‖b_i(σ; q) − c‖` is exact (no sample of any section's
/// arc is nearer), its gradient (Danskin) matches central differences of
/// `d`, and its Hessian (with the envelope term for an interior σ*)
/// matches central differences of the gradient — at seeded random
/// configurations (each θ_i = 0 a third of the time) and obstacle centres
/// near the body, away from the switches between minimisers.
fn body_distance_check<const NQ: usize>(seed: u64) {
    use super::constraints::{body_distance_gradient, body_distance_hessian};
    use sprout_common::Obstacle;
    let mut rng = SplitMix64::new(seed);
    let (mut interior, mut checked) = (0, 0);
    for _ in 0..400 {
        let layout = layout::<NQ>(&mut rng);
        let n = layout.sections();
        let q = config_n::<NQ>(&mut rng);
        let section0 = (rng.next_u64() % n as u64) as usize;
        let sigma0 = rng.uniform(0.0, 1.0);
        let c = sections::body_point(&layout, &q, section0, sigma0)
            + Vector3::new(
                rng.uniform(-0.5, 0.5),
                rng.uniform(-0.5, 0.5),
                rng.uniform(-0.5, 0.5),
            );
        let o = Obstacle {
            center: [c.x, c.y, c.z],
            radius: 0.0,
        };
        let cl = sections::closest_body_point(&layout, &q, &c);
        // Exact: no point of a dense grid (every section) is nearer (to rounding).
        let dense = (0..n)
            .flat_map(|i| (0..=20_000).map(move |j| (i, j as f64 / 20_000.0)))
            .map(|(i, sg)| (sections::body_point(&layout, &q, i, sg) - c).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(cl.distance <= dense + 1e-12, "q {q:?} c {c:?}");
        assert!(dense - cl.distance < 1e-6, "q {q:?} c {c:?}");
        // Skip points near a switch of the minimiser (d is only C¹ there)
        // and near the base (gradient 0).
        let d = |q: &Q<NQ>| sections::closest_body_point(&layout, q, &c).distance;
        let at_end = |s: f64| s == 0.0 || s == 1.0;
        let near_switch = {
            let e = 1e-4;
            (0..NQ).any(|i| {
                let mut dq = Q::<NQ>::zeros();
                dq[i] = e;
                let (a, b) = (
                    sections::closest_body_point(&layout, &(q + dq), &c),
                    sections::closest_body_point(&layout, &(q - dq), &c),
                );
                let moved = |x: &sections::SectionClosest| {
                    at_end(x.sigma) != at_end(cl.sigma) || x.section != cl.section
                };
                moved(&a) || moved(&b) || (a.sigma - b.sigma).abs() > 0.2
            })
        };
        if near_switch || (cl.section == 0 && cl.sigma < 0.05) || cl.distance < 1e-3 {
            continue;
        }
        checked += 1;
        if cl.sigma > 0.0 && cl.sigma < 1.0 {
            interior += 1;
        }
        let g = body_distance_gradient(&layout, &q, &o);
        let h = body_distance_hessian(&layout, &q, &o);
        let e = 1e-6;
        for i in 0..NQ {
            let mut dq = Q::<NQ>::zeros();
            dq[i] = e;
            let fd = (d(&(q + dq)) - d(&(q - dq))) / (2.0 * e);
            assert!(
                (fd - g[i]).abs() < 1e-6 * (1.0 + g[i].abs()),
                "NQ = {NQ} grad {i}: {fd} vs {}",
                g[i]
            );
            let e2 = 1e-5;
            dq[i] = e2;
            let fd_h = (body_distance_gradient(&layout, &(q + dq), &o)
                - body_distance_gradient(&layout, &(q - dq), &o))
                / (2.0 * e2);
            for r in 0..NQ {
                assert!(
                    (fd_h[r] - h[(r, i)]).abs() < 1e-5 * (1.0 + h[(r, i)].abs()),
                    "NQ = {NQ} hess ({r},{i}) q {q:?} section {} σ* {}: fd {} vs {}",
                    cl.section,
                    cl.sigma,
                    fd_h[r],
                    h[(r, i)]
                );
            }
        }
    }
    assert!(
        checked > 100 && interior > 50,
        "NQ = {NQ}: checked {checked}, interior {interior}"
    );
}

#[test]
fn body_distance_is_exact_and_its_derivatives_match_finite_differences() {
    body_distance_check::<3>(0x0b57_ac1e);
}

#[test]
fn body_distance_over_sections_is_exact_and_its_derivatives_match_finite_differences() {
    body_distance_check::<5>(0x0b57_ac1f);
    body_distance_check::<7>(0x0b57_ac20);
}

/// A configuration-bound row the step leaves out of the banded QP is one
/// no plan within the input bounds can reach (`Constraints::reachable_rows`): walk random input
/// sequences (at their bounds half the time) from random q̂ near the
/// bounds and check every row left out stays strictly satisfied.
#[test]
fn a_configuration_row_left_out_cannot_bind() {
    use super::NmpcConfig;
    use super::constraints::{Constraints, Row};
    use super::reach::RowGroups;
    use sprout_common::Scenario;
    let cfg = NmpcConfig::from_scenario(&Scenario::load("tracking").unwrap());
    let b = cfg.bounds;
    let (con, b_rows) = Constraints::<3>::new(&cfg, RowGroups::ALL, 0);
    let mut keep = vec![true; con.len()];
    let mut rng = SplitMix64::new(11);
    let (mut left_out, mut kept) = (0usize, 0usize);
    for _ in 0..300 {
        let q_hat = Q::<3>::from_fn(|i, _| {
            let (lo, hi) = (b.q_min[i], b.q_max[i].min(5.0));
            if rng.chance(0.5) {
                // Near a bound, either side.
                if rng.chance(0.5) {
                    lo + rng.uniform(0.0, 0.5)
                } else {
                    hi - rng.uniform(0.0, 0.5)
                }
            } else {
                rng.uniform(lo, hi)
            }
        });
        let plan = random_rate_plan(&mut rng, &cfg, &q_hat);
        con.reachable_rows(&cfg, &q_hat, &b_rows, &mut keep);
        for (row, &kept_row) in con.rows.iter().zip(&keep) {
            let Row::State {
                k,
                axis,
                sign,
                bound,
            } = *row
            else {
                continue;
            };
            if kept_row {
                kept += 1;
            } else {
                left_out += 1;
                assert!(
                    sign * plan[k][axis] < sign * bound,
                    "row {row:?} left out at q̂ {q_hat:?} but reached: {}",
                    plan[k][axis]
                );
            }
        }
    }
    assert!(
        left_out > 1000 && kept > 1000,
        "left out {left_out}, kept {kept}"
    );
}
