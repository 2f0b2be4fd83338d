//! Finite-difference checks of [`TrackingCost`]: the value against the
//! gradient, the gradient against the Hessian pieces, and the QP's split
//! of the input gradient against the direct one — at seeded random points,
//! a third of the stages (and q̂) with θ = 0 exactly, for both input
//! penalties and both prediction models.

use nalgebra::{DMatrix, Vector3};
use sprout_common::scenario::{InputPenalty, PredictionModel};
use sprout_common::{ReferencePoint, Weights, kinematics};

use super::cost::TrackingCost;
use super::prediction::Prediction;
use crate::sparse::PatternBuilder;

/// SplitMix64: a seeded, dependency-free source of test points.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn chance(&mut self, p: f64) -> bool {
        self.uniform(0.0, 1.0) < p
    }
    /// A configuration; θ = 0 exactly a third of the time.
    fn config(&mut self) -> Vector3<f64> {
        let theta = if self.chance(1.0 / 3.0) {
            0.0
        } else {
            self.uniform(-3.0, 3.0)
        };
        Vector3::new(self.uniform(0.2, 3.0), theta, self.uniform(-3.0, 3.0))
    }
    fn vec3(&mut self, lo: f64, hi: f64) -> Vector3<f64> {
        Vector3::new(
            self.uniform(lo, hi),
            self.uniform(lo, hi),
            self.uniform(lo, hi),
        )
    }
    /// A weight; zero a quarter of the time (so each term is also seen alone).
    fn weight(&mut self, hi: f64) -> f64 {
        if self.chance(0.25) {
            0.0
        } else {
            self.uniform(0.05, hi)
        }
    }
}

/// One random problem instance: cost, prediction workspace and point.
struct Case {
    model: PredictionModel,
    weights: Weights,
    cost: TrackingCost,
    pred: Prediction,
    q_hat: Vector3<f64>,
    u_prev: Vector3<f64>,
    x: Vec<f64>,
}

impl Case {
    fn random(rng: &mut Rng, model: PredictionModel, penalty: InputPenalty, nh: usize) -> Self {
        let ts = [0.1, 0.05, 0.2][(rng.next_u64() % 3) as usize];
        let mut weights = Weights {
            q: [0.0; 6],
            r: [0.0; 3],
        };
        for w in weights.q.iter_mut() {
            *w = rng.weight(10.0);
        }
        for w in weights.r.iter_mut() {
            *w = rng.weight(2.0);
        }
        let mut cost = TrackingCost::new(weights, ts, nh, penalty);
        let window: Vec<ReferencePoint> = (0..nh)
            .map(|_| ReferencePoint {
                p: rng.vec3(-2.0, 2.0),
                q: rng.config(),
            })
            .collect();
        cost.load_window(&window);
        let q_hat = rng.config();
        let mut x = Vec::with_capacity(3 * nh);
        for _ in 0..nh {
            x.extend_from_slice(rng.config().as_slice());
        }
        Self {
            model,
            weights,
            cost,
            pred: Prediction::new(model, nh),
            q_hat,
            u_prev: rng.vec3(-0.5, 0.5),
            x,
        }
    }

    fn value(&mut self, x: &[f64]) -> f64 {
        self.pred.p_hat = kinematics::forward(&self.q_hat);
        self.pred.eval(x, &self.q_hat, false);
        self.cost
            .value(x, &self.q_hat, &self.u_prev, &self.pred.tip)
    }

    fn gradient(&mut self, x: &[f64]) -> Vec<f64> {
        self.pred.p_hat = kinematics::forward(&self.q_hat);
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
        let nh = self.x.len() / 3;
        let x = self.x.clone();
        self.gradient(&x); // tips and Jacobians at x
        let mut blocks = vec![nalgebra::Matrix3::zeros(); nh * nh];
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
                for i in 0..3 {
                    for j in 0..3 {
                        h[(3 * a + i, 3 * b + j)] += blk[(i, j)];
                        if a != b {
                            h[(3 * b + j, 3 * a + i)] += blk[(i, j)];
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

    /// Central differences of the predicted tips: `∂p_k/∂q_m`, dense 3N×3N.
    fn fd_tip_jacobian(&mut self, h: f64) -> DMatrix<f64> {
        let n = self.x.len();
        let mut out = DMatrix::zeros(n, n);
        let mut xp = self.x.clone();
        self.pred.p_hat = kinematics::forward(&self.q_hat);
        for j in 0..n {
            let xj = self.x[j];
            xp[j] = xj + h;
            self.pred.eval(&xp, &self.q_hat, false);
            let tp = self.pred.tip.clone();
            xp[j] = xj - h;
            self.pred.eval(&xp, &self.q_hat, false);
            xp[j] = xj;
            for k in 1..=n / 3 {
                for i in 0..3 {
                    out[(3 * (k - 1) + i, j)] = (tp[k][i] - self.pred.tip[k][i]) / (2.0 * h);
                }
            }
        }
        out
    }
}

fn max_abs(v: impl IntoIterator<Item = f64>) -> f64 {
    v.into_iter().fold(0.0, |a, b| a.max(b.abs()))
}

const CASES: u64 = 40;
const MODELS: [PredictionModel; 2] = [PredictionModel::Exact, PredictionModel::Euler6];
const PENALTIES: [InputPenalty; 2] = [InputPenalty::DeltaU, InputPenalty::U];

/// Every (model, penalty) pair over `CASES` seeded points, horizons 1..=5.
fn for_each_case(mut f: impl FnMut(&str, &mut Case)) {
    let mut straight = 0; // configurations (q̂ or a stage) with θ = 0 exactly
    for (mi, &model) in MODELS.iter().enumerate() {
        for (pi, &penalty) in PENALTIES.iter().enumerate() {
            let mut rng = Rng(0x5eed_0000 + 16 * mi as u64 + pi as u64);
            for seed in 0..CASES {
                let nh = 1 + (seed % 5) as usize;
                let mut case = Case::random(&mut rng, model, penalty, nh);
                straight += usize::from(case.q_hat[1] == 0.0);
                straight += case.x.chunks(3).filter(|q| q[1] == 0.0).count();
                let name = format!("{model:?}/{penalty:?} case {seed} (N = {nh})");
                f(&name, &mut case);
            }
        }
    }
    assert!(straight >= 100, "only {straight} configurations with θ = 0");
}

/// The gradient is the derivative of the value: ‖∇f − ∇_FD f‖∞ ≤ 1e-6‖∇f‖∞.
#[test]
fn cost_gradient_matches_central_differences_of_the_value() {
    let mut worst: f64 = 0.0;
    for_each_case(|name, case| {
        let x = case.x.clone();
        let g = case.gradient(&x);
        let fd = case.fd_gradient(1e-5);
        let scale = max_abs(g.iter().copied()).max(1e-6);
        let err = max_abs(g.iter().zip(&fd).map(|(a, b)| a - b)) / scale;
        worst = worst.max(err);
        assert!(err <= 1e-6, "{name}: relative gradient error {err:.3e}");
    });
    eprintln!("worst relative gradient error {worst:.3e}");
}

/// Exact model: Gauss-Newton blocks + tip curvature + 2DᵀRD is the Hessian
/// (the derivative of the gradient). Euler6's exact Hessian needs third
/// derivatives of fk and the QP uses Gauss-Newton: there the blocks must
/// be `2JᵀQ_pJ + 2Q_q` with J the central-difference Jacobian of the
/// Euler-propagated tips, which also checks that Jacobian.
#[test]
fn cost_hessian_pieces_match_central_differences() {
    let (mut worst_h, mut worst_gn): (f64, f64) = (0.0, 0.0);
    for_each_case(|name, case| {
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
                let mut qp = DMatrix::zeros(n, n);
                let mut qq = DMatrix::zeros(n, n);
                for i in 0..n {
                    qp[(i, i)] = w.q[i % 3];
                    qq[(i, i)] = w.q[3 + i % 3];
                }
                let gn = 2.0 * j.transpose() * qp * &j + 2.0 * qq + case.input_hessian();
                let scale = max_abs(h.iter().copied()).max(1e-6);
                let err = max_abs((&h - &gn).iter().copied()) / scale;
                worst_gn = worst_gn.max(err);
                assert!(err <= 1e-6, "{name}: relative Gauss-Newton error {err:.3e}");
            }
        }
    });
    eprintln!("worst relative Hessian error {worst_h:.3e}, Gauss-Newton {worst_gn:.3e}");
}

/// The QP writes the input gradient as `2DᵀRD·x + 2DᵀR e` (P_input x plus
/// the affine part the feedback phase updates); it must equal the direct
/// `2DᵀR(Dx + e)` of [`TrackingCost::gradient`] up to roundoff.
#[test]
fn qp_split_of_the_input_gradient_matches_the_gradient() {
    for_each_case(|name, case| {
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
            .add_input_gradient_affine(&case.q_hat, &case.u_prev, 1.0, &mut split);
        let scale = max_abs(g.iter().copied()).max(1e-6);
        let err = max_abs(g.iter().zip(&split).map(|(a, b)| a - b)) / scale;
        assert!(err <= 1e-12, "{name}: relative split error {err:.3e}");
    });
}

/// The body-distance row of SPEC §6: `d(q) = min_σ ‖b(σ; q) − c‖` is exact
/// (no sample of the arc is nearer), its gradient (Danskin) matches central
/// differences of `d`, and its Hessian (with the envelope term for an
/// interior σ*) matches central differences of the gradient — at seeded
/// random configurations (θ = 0 a third of the time) and obstacle centres
/// near the arc, away from the switches between minimisers.
#[test]
fn body_distance_is_exact_and_its_derivatives_match_finite_differences() {
    use super::constraints::{body_distance_gradient, body_distance_hessian};
    use sprout_common::Obstacle;
    let mut rng = Rng(0x0b57_ac1e);
    let (mut interior, mut checked) = (0, 0);
    for _ in 0..400 {
        let q = rng.config();
        let sigma0 = rng.uniform(0.0, 1.0);
        let c = kinematics::body_point(&q, sigma0)
            + Vector3::new(
                rng.uniform(-0.5, 0.5),
                rng.uniform(-0.5, 0.5),
                rng.uniform(-0.5, 0.5),
            );
        let o = Obstacle {
            center: [c.x, c.y, c.z],
            radius: 0.0,
        };
        let cl = kinematics::closest_body_point(&q, &c);
        // Exact: no point of a dense grid is nearer (to rounding).
        let dense = (0..=20_000)
            .map(|i| (kinematics::body_point(&q, i as f64 / 20_000.0) - c).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(cl.distance <= dense + 1e-12, "q {q:?} c {c:?}");
        assert!(dense - cl.distance < 1e-6, "q {q:?} c {c:?}");
        // Skip points near a switch of the minimiser (d is only C¹ there)
        // and near the base (gradient 0).
        let d = |q: &Vector3<f64>| kinematics::closest_body_point(q, &c).distance;
        let near_switch = {
            let e = 1e-4;
            (0..3).any(|i| {
                let mut dq = Vector3::zeros();
                dq[i] = e;
                let (a, b) = (
                    kinematics::closest_body_point(&(q + dq), &c),
                    kinematics::closest_body_point(&(q - dq), &c),
                );
                let moved = |s: f64| (s == 0.0 || s == 1.0) != (cl.sigma == 0.0 || cl.sigma == 1.0);
                moved(a.sigma) || moved(b.sigma) || (a.sigma - b.sigma).abs() > 0.2
            })
        };
        if near_switch || cl.sigma < 0.05 || cl.distance < 1e-3 {
            continue;
        }
        checked += 1;
        if cl.sigma > 0.0 && cl.sigma < 1.0 {
            interior += 1;
        }
        let g = body_distance_gradient(&q, &o);
        let h = body_distance_hessian(&q, &o);
        let e = 1e-6;
        for i in 0..3 {
            let mut dq = Vector3::zeros();
            dq[i] = e;
            let fd = (d(&(q + dq)) - d(&(q - dq))) / (2.0 * e);
            assert!(
                (fd - g[i]).abs() < 1e-6 * (1.0 + g[i].abs()),
                "grad {i}: {fd} vs {}",
                g[i]
            );
            let e2 = 1e-5;
            dq[i] = e2;
            let fd_h = (body_distance_gradient(&(q + dq), &o)
                - body_distance_gradient(&(q - dq), &o))
                / (2.0 * e2);
            for r in 0..3 {
                assert!(
                    (fd_h[r] - h[(r, i)]).abs() < 1e-5 * (1.0 + h[(r, i)].abs()),
                    "hess ({r},{i}) q {q:?} σ* {}: fd {} vs {}",
                    cl.sigma,
                    fd_h[r],
                    h[(r, i)]
                );
            }
        }
    }
    assert!(
        checked > 100 && interior > 50,
        "checked {checked}, interior {interior}"
    );
}
