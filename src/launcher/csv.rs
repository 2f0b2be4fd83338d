//! `states.csv`, `inputs.csv`, `windows.csv`, `plans.csv` and
//! `growth_plans.csv`: every message a run recorded, one row per message.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use anyhow::{Context, Result};
use sprout_common::sections::SectionLayout;
use sprout_controller::StepStatus;
use sprout_ipc::msg::{ControlInput, GrowthPlan, PlantState, PredictedPath, ReferenceWindow};

use super::Recording;
use crate::report::dof_columns;

/// `states.csv`'s header of a one-section robot (see [`states_header`]).
#[cfg(test)]
const STATES_HEADER: &str = "seq,stamp_ns,sim_time,s,theta,phi,x,y,z,u_s_applied,u_theta_applied,u_phi_applied,input_seq,input_received_ns,flags";
/// `inputs.csv`'s header of a one-section robot (see [`inputs_header`]).
#[cfg(test)]
const INPUTS_HEADER: &str = "seq,stamp_ns,state_seq,state_stamp_ns,state_received_ns,sim_time,u_s,u_theta,u_phi,solve_us,kkt_residual,status,sqp_iterations,qp_iterations";
pub const WINDOWS_HEADER: &str =
    "seq,stamp_ns,t0,dt,len,x_first,y_first,z_first,x_last,y_last,z_last";
pub const PLANS_HEADER: &str =
    "seq,stamp_ns,state_seq,sim_time,dt,len,x_first,y_first,z_first,x_last,y_last,z_last";
pub const GROWTH_PLANS_HEADER: &str = "seq,stamp_ns,window_seq,made_at,status,detail,reason,planning_ms,duration,knots,len,x_first,y_first,z_first,x_last,y_last,z_last";

/// `states.csv`'s header for a robot of `sections` sections:
/// [`STATES_HEADER`] for one section,
/// `theta_2, phi_2, …` after `phi` and `u_theta_2_applied, …` after
/// `u_phi_applied` for more.
pub fn states_header(sections: usize) -> String {
    format!(
        "seq,stamp_ns,sim_time,{},x,y,z,{},input_seq,input_received_ns,flags",
        dof_columns(sections, "", "").join(","),
        dof_columns(sections, "u_", "_applied").join(",")
    )
}

/// `inputs.csv`'s header for `sections` sections (`u_theta_2, u_phi_2, …` after
/// `u_phi` for more than one section).
pub fn inputs_header(sections: usize) -> String {
    format!(
        "seq,stamp_ns,state_seq,state_stamp_ns,state_received_ns,sim_time,{},solve_us,kkt_residual,status,sqp_iterations,qp_iterations",
        dof_columns(sections, "u_", "").join(",")
    )
}

/// The CSV files of a recording, written a row at a time.
pub struct CsvWriters {
    dof: usize,
    states: BufWriter<File>,
    inputs: BufWriter<File>,
    windows: BufWriter<File>,
    plans: BufWriter<File>,
    growth_plans: BufWriter<File>,
}

fn create(dir: &Path, name: &str, header: &str) -> Result<BufWriter<File>> {
    let path = dir.join(name);
    let mut out = BufWriter::new(
        File::create(&path).with_context(|| format!("cannot create {}", path.display()))?,
    );
    writeln!(out, "{header}")?;
    Ok(out)
}

impl CsvWriters {
    /// Create `states.csv`, `inputs.csv`, `windows.csv`, `plans.csv` and
    /// `growth_plans.csv` in `dir`, with one column per entry of q and u of
    /// a robot of `sections` sections.
    pub fn create(dir: &Path, sections: usize) -> Result<Self> {
        Ok(Self {
            dof: 2 * sections + 1,
            states: create(dir, "states.csv", &states_header(sections))?,
            inputs: create(dir, "inputs.csv", &inputs_header(sections))?,
            windows: create(dir, "windows.csv", WINDOWS_HEADER)?,
            plans: create(dir, "plans.csv", PLANS_HEADER)?,
            growth_plans: create(dir, "growth_plans.csv", GROWTH_PLANS_HEADER)?,
        })
    }

    /// One growth-planning attempt: its status, timing and first and last
    /// planned tip (the whole path is in `run.mcap`'s
    /// `/reference/growth_plan`).
    pub fn growth_plan(&mut self, m: &GrowthPlan) -> Result<()> {
        let n = m.points();
        let (first, last) = if n == 0 {
            ([f64::NAN; 3], [f64::NAN; 3])
        } else {
            (m.tips[0], m.tips[n - 1])
        };
        write!(
            self.growth_plans,
            "{},{},{},{},{},{},\"{}\",{},{},{},{}",
            m.seq,
            m.stamp_ns,
            m.window_seq,
            m.made_at,
            m.status().name(),
            m.detail,
            m.reason().replace('"', "\"\""),
            m.planning_time * 1e3,
            m.duration,
            m.knots,
            n
        )?;
        first_and_last(&mut self.growth_plans, &first, &last)
    }

    /// One predicted path: its timing and first and last predicted tip
    /// (the whole path is in `run.mcap`'s `/controller/plan`).
    pub fn plan(&mut self, m: &PredictedPath) -> Result<()> {
        let n = (m.len as usize).min(m.tips.len());
        let (first, last) = if n == 0 {
            ([f64::NAN; 3], [f64::NAN; 3])
        } else {
            (m.tips[0], m.tips[n - 1])
        };
        write!(
            self.plans,
            "{},{},{},{},{},{}",
            m.seq, m.stamp_ns, m.state_seq, m.sim_time, m.dt, n
        )?;
        first_and_last(&mut self.plans, &first, &last)
    }

    /// One row of `states.csv`.
    pub fn state(&mut self, m: &PlantState) -> Result<()> {
        let out = &mut self.states;
        write!(out, "{},{},{}", m.seq, m.stamp_ns, m.sim_time)?;
        for v in &m.q[..self.dof] {
            write!(out, ",{v}")?;
        }
        write!(out, ",{},{},{}", m.p[0], m.p[1], m.p[2])?;
        for v in &m.u_applied[..self.dof] {
            write!(out, ",{v}")?;
        }
        writeln!(out, ",{},{},{}", m.input_seq, m.input_received_ns, m.flags)?;
        Ok(())
    }

    /// One row of `inputs.csv`.
    pub fn input(&mut self, m: &ControlInput) -> Result<()> {
        let out = &mut self.inputs;
        write!(
            out,
            "{},{},{},{},{},{}",
            m.seq, m.stamp_ns, m.state_seq, m.state_stamp_ns, m.state_received_ns, m.sim_time
        )?;
        for v in &m.u[..self.dof] {
            write!(out, ",{v}")?;
        }
        writeln!(
            out,
            ",{},{},{},{},{}",
            m.solve_time_us,
            m.kkt_residual,
            StepStatus::from_code(m.status).name(),
            m.sqp_iterations,
            m.qp_iterations
        )?;
        Ok(())
    }

    /// One row of `windows.csv` per window sample.
    pub fn window(&mut self, m: &ReferenceWindow) -> Result<()> {
        let n = m.len();
        let first = m.samples[0];
        let last = m.samples[n.saturating_sub(1)];
        write!(
            self.windows,
            "{},{},{},{},{}",
            m.seq, m.stamp_ns, m.t0, m.dt, n
        )?;
        first_and_last(&mut self.windows, &first, &last)
    }

    /// Flush everything to disk.
    pub fn flush(&mut self) -> Result<()> {
        self.states.flush()?;
        self.inputs.flush()?;
        self.windows.flush()?;
        self.plans.flush()?;
        self.growth_plans.flush()?;
        Ok(())
    }
}

/// Every recorded message, one file per topic: `states.csv` (every plant
/// state, 1 kHz in realtime), `inputs.csv` (every controller answer),
/// `windows.csv` (every reference window: its timing, first and last
/// sample), `plans.csv` (every predicted path: its timing, first and
/// last tip) and `growth_plans.csv` (every growth-planning attempt).
pub fn write_messages_csv(dir: &Path, rec: &Recording, layout: &SectionLayout) -> Result<()> {
    let mut out = CsvWriters::create(dir, layout.sections())?;
    for m in &rec.states {
        out.state(m)?;
    }
    for m in &rec.inputs {
        out.input(m)?;
    }
    for m in &rec.windows {
        out.window(m)?;
    }
    for m in &rec.plans {
        out.plan(m)?;
    }
    for m in &rec.growth_plans {
        out.growth_plan(m)?;
    }
    out.flush()
}

/// The row's end: `,x,y,z` of its first point and of its last (the first
/// three entries of each), newline.
fn first_and_last(out: &mut impl Write, first: &[f64], last: &[f64]) -> Result<()> {
    writeln!(
        out,
        ",{},{},{},{},{},{}",
        first[0], first[1], first[2], last[0], last[1], last[2]
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_section_headers_are_unchanged_and_more_sections_add_columns() {
        assert_eq!(states_header(1), STATES_HEADER);
        assert_eq!(inputs_header(1), INPUTS_HEADER);
        assert!(
            states_header(2)
                .contains(",s,theta,phi,theta_2,phi_2,x,y,z,u_s_applied,u_theta_applied,u_phi_applied,u_theta_2_applied,u_phi_2_applied,")
        );
        assert!(inputs_header(2).contains(",u_s,u_theta,u_phi,u_theta_2,u_phi_2,solve_us,"));
    }
}
