//! `states.csv` and `inputs.csv`: every message a run recorded.

use std::path::Path;

use anyhow::{Context, Result};
use sprout_controller::StepStatus;

use super::Recording;

/// Every recorded message, one file per topic: `states.csv` (every plant
/// state, 1 kHz in realtime) and `inputs.csv` (every controller answer).
pub fn write_messages_csv(dir: &Path, rec: &Recording) -> Result<()> {
    use std::io::Write;
    let path = dir.join("states.csv");
    let mut out = std::io::BufWriter::new(
        std::fs::File::create(&path)
            .with_context(|| format!("cannot create {}", path.display()))?,
    );
    writeln!(
        out,
        "seq,stamp_ns,sim_time,s,theta,phi,x,y,z,u_s_applied,u_theta_applied,u_phi_applied,input_seq,input_received_ns,flags"
    )?;
    for m in &rec.states {
        writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            m.seq,
            m.stamp_ns,
            m.sim_time,
            m.q[0],
            m.q[1],
            m.q[2],
            m.p[0],
            m.p[1],
            m.p[2],
            m.u_applied[0],
            m.u_applied[1],
            m.u_applied[2],
            m.input_seq,
            m.input_received_ns,
            m.flags
        )?;
    }
    out.flush()?;
    let path = dir.join("inputs.csv");
    let mut out = std::io::BufWriter::new(
        std::fs::File::create(&path)
            .with_context(|| format!("cannot create {}", path.display()))?,
    );
    writeln!(
        out,
        "seq,stamp_ns,state_seq,state_stamp_ns,state_received_ns,sim_time,u_s,u_theta,u_phi,solve_us,kkt_residual,status,sqp_iterations,qp_iterations"
    )?;
    for m in &rec.inputs {
        writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            m.seq,
            m.stamp_ns,
            m.state_seq,
            m.state_stamp_ns,
            m.state_received_ns,
            m.sim_time,
            m.u[0],
            m.u[1],
            m.u[2],
            m.solve_time_us,
            m.kkt_residual,
            StepStatus::from_code(m.status).name(),
            m.sqp_iterations,
            m.qp_iterations
        )?;
    }
    out.flush()?;
    Ok(())
}
