//! Development harness: closed loop with an ideal plant (q += Ts u), printing
//! SPEC §5 cost and RMSE. The full recorder lives in the `sprout` CLI.
use nalgebra::Vector3;
use sprout_common::scenario::{ReferenceSpec, SolveMode};
use sprout_common::{ReferencePoint, Scenario, kinematics};
use sprout_controller::{StepInput, from_scenario};

fn reference(spec: &ReferenceSpec, t: f64) -> Vector3<f64> {
    match spec {
        ReferenceSpec::Goal { position } => Vector3::from(*position),
        ReferenceSpec::Setpoints { points } | ReferenceSpec::Path { points } => {
            let mut p = points[0].position;
            for pt in points {
                if pt.t <= t + 1e-12 {
                    p = pt.position;
                }
            }
            Vector3::from(p)
        }
        ReferenceSpec::Helix {
            radius,
            omega,
            center,
            z0,
            vz,
        } => Vector3::new(
            center[0] + radius * (omega * t).cos(),
            center[1] + radius * (omega * t).sin(),
            z0 + vz * t,
        ),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut s = Scenario::load(&args[1]).unwrap();
    if args.len() > 2 {
        s.controller.mode = if args[2] == "rti" {
            SolveMode::Rti
        } else {
            SolveMode::Sqp
        };
    }
    if args.len() > 3 && args[3] == "euler6" {
        s.controller.model = sprout_common::scenario::PredictionModel::Euler6;
    }
    let mut c: Box<dyn sprout_controller::GrowthController> =
        if let Ok(tol) = std::env::var("QP_TOL") {
            let mut cfg = sprout_controller::NmpcConfig::from_scenario(&s);
            cfg.qp_tolerance = tol.parse().unwrap();
            Box::new(sprout_controller::Nmpc::new(cfg).unwrap())
        } else {
            from_scenario(&s).unwrap()
        };
    let b = s.effective_bounds();
    let mut q = s.initial.to_vector();
    let mut u_prev = Vector3::zeros();
    let n = s.controller.horizon;
    let w = s.controller.weights;
    let (mut cost, mut se, mut samples) = (0.0, 0.0, 0);
    let mut times = vec![];
    let mut its = 0u64;
    let mut sqp = 0u64;
    let mut statuses = std::collections::BTreeMap::new();
    let mut maxviol: f64 = 0.0;
    let mut maxkkt: f64 = 0.0;
    let k_max = s.steps();
    let mut window = vec![ReferencePoint::default(); n];
    for k in 0..=k_max {
        let t = k as f64 * s.ts;
        let p = kinematics::forward(&q);
        let pr = reference(&s.reference, t);
        let e = p - pr;
        se += e.norm_squared();
        samples += 1;
        maxviol = maxviol.max(s.bounds.state_violation(&q, &p));
        if k > 0 {
            for i in 0..3 {
                cost += w.q[i] * e[i] * e[i];
            }
        }
        if k == k_max || (s.stop_at_goal && e.norm() < s.goal_tolerance) {
            println!("stop k={k} t={t:.1} err={:.4}", e.norm());
            break;
        }
        if [240, 490, 599].contains(&k) {
            println!("t={t:.1} err={:.4} p={:?}", e.norm(), p.as_slice());
        }
        for (i, r) in window.iter_mut().enumerate() {
            let pp = reference(&s.reference, t + (i + 1) as f64 * s.ts);
            *r = ReferencePoint {
                p: pp,
                q: kinematics::inverse(&pp),
            };
        }
        let rep = c.step(&StepInput {
            t,
            q,
            u_prev,
            window: &window,
        });
        times.push(rep.solve_time * 1e6);
        its += rep.qp_iterations as u64;
        sqp += rep.sqp_iterations as u64;
        if rep.kkt_residual.is_finite() {
            maxkkt = maxkkt.max(rep.kkt_residual);
        }
        *statuses.entry(rep.status.name()).or_insert(0) += 1;
        if std::env::var_os("SHOW_FAIL").is_some() && rep.status.name() != "converged" {
            println!(
                "t={t:.1} {} kkt {:.2e} q={:?} u={:?}",
                rep.status.name(),
                rep.kkt_residual,
                q.as_slice(),
                rep.u.as_slice()
            );
        }
        let du = rep.u - u_prev;
        for i in 0..3 {
            cost += w.r[i] * du[i] * du[i];
        }
        maxviol = maxviol.max(b.input_violation(&rep.u));
        q += s.ts * rep.u;
        u_prev = rep.u;
    }
    times.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let pct = |f: f64| times[((times.len() - 1) as f64 * f) as usize];
    println!(
        "{}: cost {cost:.4} rmse {:.4} viol {maxviol:.2e} steps {} p50 {:.0}us p99 {:.0}us max {:.0}us qp_it/step {:.1} sqp/step {:.2} maxkkt {maxkkt:.2e} {:?}",
        s.name,
        (se / samples as f64).sqrt(),
        times.len(),
        pct(0.5),
        pct(0.99),
        pct(1.0),
        its as f64 / times.len() as f64,
        sqp as f64 / times.len() as f64,
        statuses
    );
}
