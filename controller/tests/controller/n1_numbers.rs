//! One-section numbers must not move when the controller changes inside:
//! closed loops of the built-in scenarios (and a few variants) through the
//! pure API, with an exact-integrator plant, digested bit for bit and
//! compared with `n1_baseline.txt`. A change meant to move them (how the
//! QPs are linearised or warm-started) re-records the table:
//! `SPROUT_RECORD=1` prints the current one instead of comparing, and the
//! commit that replaces it says how far the rows moved.

use nalgebra::Vector3;
use sprout_common::scenario::{AvoidMode, ControllerKind, PredictionModel, QpSolver, SolveMode};
use sprout_common::sections::{Shape, shape_from3, shape_head3};
use sprout_common::{ReferencePoint, Scenario, builtin, kinematics};
use sprout_controller::{StepInput, from_scenario};
use sprout_reference::Reference;

/// The scenarios and variants checked, with a label each.
fn cases() -> Vec<(String, Scenario)> {
    let mut out = Vec::new();
    for name in builtin::NAMES {
        let base = Scenario::load(name).unwrap();
        if base.layout().sections() > 1 {
            continue; // the multi-section built-ins have no one-section baseline
        }
        if base.plant.sensors.is_some() {
            // The camera built-ins are other built-ins seen through sensors;
            // this loop's plant measures exactly.
            continue;
        }
        if base.plans() {
            // A scene built for the growth planner is a trap for the
            // controller alone, at a fork where solver round-off picks the
            // branch: not one loop two QP solvers can be held to.
            continue;
        }
        let modes: &[SolveMode] = if base.controller.kind == ControllerKind::Jacobian {
            &[SolveMode::Sqp]
        } else {
            &[SolveMode::Sqp, SolveMode::Rti]
        };
        for &mode in modes {
            let mut s = base.clone();
            s.controller.mode = mode;
            out.push((format!("{name}/{mode:?}"), s));
        }
    }
    for mode in [SolveMode::Sqp, SolveMode::Rti] {
        let mut s = Scenario::load("obstacle-avoidance").unwrap();
        s.avoid = AvoidMode::Body;
        s.controller.mode = mode;
        out.push((format!("obstacle-avoidance-body/{mode:?}"), s));
        let mut s = Scenario::load("obstacle-avoidance-high").unwrap();
        s.avoid = AvoidMode::Body;
        s.controller.mode = mode;
        out.push((format!("obstacle-avoidance-high-body/{mode:?}"), s));
    }
    let mut s = Scenario::load("point-stabilization").unwrap();
    s.controller.model = PredictionModel::Euler6;
    out.push(("point-stabilization-euler6/Sqp".into(), s));
    out
}

struct Fnv(u64);
impl Fnv {
    fn add(&mut self, bits: u64) {
        for b in bits.to_le_bytes() {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x100_0000_01b3);
        }
    }
}

/// What a closed loop did.
struct Loop {
    /// Digest of every input, status and iteration count.
    digest: u64,
    final_q: [f64; 3],
    sum_u: f64,
    steps: usize,
    /// Σ‖p − r‖² of the tip against the reference at every sample.
    tracking_error: f64,
    /// RTI QPs stopped at their iteration cap.
    capped: u32,
}

/// Closed loop of `s` through the pure API, every input inside its bounds.
fn run(s: &Scenario) -> Loop {
    let mut c = from_scenario(s).unwrap();
    let reference = Reference::from_spec(&s.reference);
    let bounds = s.effective_bounds();
    let mut q = s.initial.to_vector();
    let mut u_prev = Vector3::zeros();
    let mut window = vec![ReferencePoint::default(); s.controller.horizon.max(1)];
    let mut h = Fnv(0xcbf2_9ce4_8422_2325);
    let (mut sum_u, mut tracking_error, mut capped) = (0.0, 0.0, 0);
    let goal = s.stop_goal();
    let mut steps = 0;
    for k in 0..s.steps() {
        if s.stop_at_goal
            && goal.is_some_and(|g| (kinematics::forward(&q) - g).norm() < s.goal_tolerance)
        {
            break;
        }
        let t = k as f64 * s.ts;
        reference.window_into(t, s.ts, &mut window);
        let r = c.step(&input(t, &q, &u_prev, &window));
        capped += r.tally.map_or(0, |t| t.capped_qps);
        let u = output(&r.u);
        for v in u.iter() {
            h.add(v.to_bits());
            sum_u += v.abs();
        }
        for i in 0..3 {
            assert!(
                (bounds.u_min[i]..=bounds.u_max[i]).contains(&u[i]),
                "t = {t}: u = {u:?} outside its bounds"
            );
        }
        h.add(u64::from(r.status.code()));
        h.add(u64::from(r.qp_iterations));
        q += s.ts * u;
        q[0] = q[0].clamp(bounds.q_min[0], bounds.q_max[0]);
        tracking_error += (kinematics::forward(&q) - reference.position(t + s.ts)).norm_squared();
        u_prev = u;
        steps += 1;
    }
    Loop {
        digest: h.0,
        final_q: [q[0], q[1], q[2]],
        sum_u,
        steps,
        tracking_error,
        capped,
    }
}

fn input<'a>(
    t: f64,
    q: &Vector3<f64>,
    u_prev: &Vector3<f64>,
    window: &'a [ReferencePoint],
) -> StepInput<'a> {
    StepInput {
        t,
        q: shape_from3(q),
        u_prev: shape_from3(u_prev),
        window,
    }
}

fn output(u: &Shape) -> Vector3<f64> {
    shape_head3(u)
}

#[test]
fn one_section_numbers_match_the_recorded_baseline() {
    let baseline = include_str!("n1_baseline.txt");
    let record = std::env::var_os("SPROUT_RECORD").is_some();
    let mut failures = Vec::new();
    for (label, mut s) in cases() {
        // The baseline holds Clarabel's loops: the one-section path
        // through it must not move a bit.
        s.controller.qp_solver = QpSolver::Clarabel;
        let Loop {
            digest: hash,
            final_q: q,
            sum_u,
            steps,
            ..
        } = run(&s);
        let line = format!(
            "{label} {hash:016x} {steps} {:?} {:?} {:?} {:?}",
            q[0], q[1], q[2], sum_u
        );
        if record {
            println!("{line}");
            continue;
        }
        let Some(want) = baseline
            .lines()
            .find(|l| l.split(' ').next() == Some(&label))
        else {
            failures.push(format!("{label}: not in the baseline"));
            continue;
        };
        if want != line {
            let w: Vec<&str> = want.split(' ').collect();
            let qd: f64 = (0..3)
                .map(|i| (w[3 + i].parse::<f64>().unwrap() - q[i]).abs())
                .fold(0.0, f64::max);
            failures.push(format!(
                "{label}: moved (final q differs by {qd:.3e}, Σ|u| {} -> {sum_u:?})\n  want {want}\n  got  {line}",
                w[6]
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The banded QP solver (the default) closes the same loops as Clarabel to
/// the SQP's own tolerance: same step count, final configuration and Σ|u|
/// (relative) within `10 × kkt_tolerance` = 1e-5. Two QP solvers stop at
/// different points inside their tolerances, so each SQP step may end
/// anywhere inside KKT ≤ 1e-6, and 600 such steps carry that forward.
/// Bitwise equality is not expected.
#[test]
fn the_banded_qp_solver_closes_the_recorded_loops() {
    let baseline = include_str!("n1_baseline.txt");
    let mut failures = Vec::new();
    let mut worst_q = 0.0f64;
    let mut worst_u = 0.0f64;
    for (label, mut s) in cases() {
        s.controller.qp_solver = QpSolver::Banded;
        // Both solvers to their tolerance: RTI's iteration cap stops the
        // banded solver early by design (Clarabel has no cap), and the
        // loops carry that forward (`rti_cap_keeps_the_loops_close`).
        s.controller.rti_qp_iterations = 0;
        let Loop {
            final_q: q,
            sum_u,
            steps,
            ..
        } = run(&s);
        let want = baseline
            .lines()
            .find(|l| l.split(' ').next() == Some(&label))
            .unwrap_or_else(|| panic!("{label}: not in the baseline"));
        let w: Vec<&str> = want.split(' ').collect();
        let want_steps: usize = w[2].parse().unwrap();
        let qd: f64 = (0..3)
            .map(|i| (w[3 + i].parse::<f64>().unwrap() - q[i]).abs())
            .fold(0.0, f64::max);
        let want_u: f64 = w[6].parse().unwrap();
        let ud = (want_u - sum_u).abs() / want_u.abs().max(1.0);
        worst_q = worst_q.max(qd);
        worst_u = worst_u.max(ud);
        let bound = 10.0 * s.controller.kkt_tolerance;
        if steps != want_steps || qd > bound || ud > bound {
            failures.push(format!(
                "{label}: {steps} steps (want {want_steps}), final q off by {qd:.3e}, Σ|u| off by {ud:.3e} (relative)"
            ));
        }
    }
    eprintln!("banded vs Clarabel baseline: worst final q {worst_q:.3e}, worst Σ|u| {worst_u:.3e}");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// RTI's iteration cap (the default) stops QPs early on the tracking
/// scenarios, and the loops track about as well as with every QP solved
/// to its tolerance (measured: +0.004 % and +0.06 % of Σ‖p − r‖²).
#[test]
fn rti_cap_keeps_the_loops_close() {
    for name in ["tracking", "robustness"] {
        let mut s = Scenario::load(name).unwrap();
        s.controller.mode = SolveMode::Rti;
        assert!(s.controller.rti_qp_iterations > 0, "the cap is the default");
        let capped = run(&s);
        s.controller.rti_qp_iterations = 0;
        let full = run(&s);
        let (capped_err, capped, full_err, none) = (
            capped.tracking_error,
            capped.capped,
            full.tracking_error,
            full.capped,
        );
        assert_eq!(none, 0, "{name}: no cap, no capped QP");
        assert!(capped > 10, "{name}: the cap engaged on {capped} QPs only");
        let rel = capped_err / full_err - 1.0;
        eprintln!("{name}: {capped} capped QPs, tracking error {rel:+.3e} relative");
        assert!(
            rel.abs() < 0.01,
            "{name}: tracking error moved by {rel:+.3e}"
        );
    }
}
