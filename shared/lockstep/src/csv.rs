//! The run's CSV: one row per 100 Hz cycle, every signal, SI units in the
//! column names. Joint columns end in the device abbreviation (RH … LA),
//! foot columns in `_r` / `_l`.
use std::io::{self, Write};

use tandem_contract::Joint;

use crate::Row;

/// Column groups in order: (name, width) with width 1, 2 (feet) or 6 (joints).
const COLUMNS: &[(&str, usize)] = &[
    ("t_s", 1),
    ("cycle", 1),
    ("theta_act_rad", 6),
    ("omega_rad_s", 6),
    ("tau_joint_nm", 6),
    ("tau_cuff_nm", 6),
    ("theta_des_rad", 6),
    ("theta_e_rad", 6),
    ("tau_des_nm", 6),
    ("tau_interaction_nm", 6),
    ("tau_gravity_nm", 6),
    ("duty_pct", 6),
    ("gain", 1),
    ("source", 1),
    ("active", 1),
    ("stance", 1),
    ("heel", 2),
    ("toe", 2),
    ("teacher_imu_rad", 6),
    ("teacher_true_rad", 6),
    ("student_rad", 6),
    ("student_intended_rad", 6),
    ("student_foot_m", 2),
    ("teacher_foot_m", 2),
    ("student_phase", 2),
    ("teacher_phase", 2),
    ("student_heel_strike", 1),
    ("teacher_heel_strike", 1),
    ("teacher_obstacle", 1),
    ("safe", 1),
];

/// The header line (no newline).
pub fn header() -> String {
    let mut names = Vec::new();
    for &(name, width) in COLUMNS {
        match width {
            6 => names.extend(
                Joint::ALL
                    .iter()
                    .map(|j| format!("{name}_{}", j.abbreviation())),
            ),
            2 => {
                names.push(format!("{name}_r"));
                names.push(format!("{name}_l"));
            }
            _ => names.push(name.to_string()),
        }
    }
    names.join(",")
}

/// Index of a column in [`header`], for readers.
pub fn column(name: &str) -> Option<usize> {
    header().split(',').position(|c| c == name)
}

/// Writes one row (with newline). Floats in shortest round-trip form, so a
/// reader gets the exact bits back (determinism is checked on the file).
pub fn write_row(w: &mut impl Write, r: &Row) -> io::Result<()> {
    let mut first = true;
    let mut put = |w: &mut dyn Write, v: &dyn core::fmt::Display| -> io::Result<()> {
        if !first {
            w.write_all(b",")?;
        }
        first = false;
        write!(w, "{v}")
    };
    macro_rules! all {
        ($($x:expr),*) => {{ $( for v in $x.iter() { put(w, v)?; } )* }};
    }
    put(w, &r.t_s)?;
    put(w, &r.cycle)?;
    all!(
        r.theta_act_rad,
        r.omega_rad_s,
        r.tau_joint_nm,
        r.tau_cuff_nm,
        r.theta_des_rad,
        r.theta_e_rad,
        r.tau_des_nm,
        r.tau_interaction_nm,
        r.tau_gravity_nm,
        r.duty_pct
    );
    put(w, &r.gain)?;
    put(w, &r.source)?;
    put(w, &r.active)?;
    put(w, &r.stance)?;
    all!(
        r.heel,
        r.toe,
        r.teacher_imu_rad,
        r.teacher_true_rad,
        r.student_rad,
        r.student_intended_rad,
        r.student_foot_m,
        r.teacher_foot_m,
        r.student_phase,
        r.teacher_phase
    );
    put(w, &r.student_heel_strike)?;
    put(w, &r.teacher_heel_strike)?;
    put(w, &r.teacher_obstacle)?;
    put(w, &r.safe)?;
    w.write_all(b"\n")
}

/// A CSV read back: header names and rows of numbers.
pub struct Table {
    pub names: Vec<String>,
    pub rows: Vec<Vec<f64>>,
}

impl Table {
    /// Parses a run's CSV; errors name the line.
    pub fn parse(text: &str) -> Result<Table, String> {
        let mut lines = text.lines();
        let names: Vec<String> = lines
            .next()
            .ok_or("empty file: expected a header line")?
            .split(',')
            .map(str::to_string)
            .collect();
        let mut rows = Vec::new();
        for (i, line) in lines.enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let row: Vec<f64> = line
                .split(',')
                .map(|v| v.parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|e| format!("line {}: {e}", i + 2))?;
            if row.len() != names.len() {
                return Err(format!(
                    "line {}: {} values for {} columns",
                    i + 2,
                    row.len(),
                    names.len()
                ));
            }
            rows.push(row);
        }
        Ok(Table { names, rows })
    }

    pub fn col(&self, name: &str) -> Result<Vec<f64>, String> {
        let i = self
            .names
            .iter()
            .position(|n| n == name)
            .ok_or_else(|| format!("column `{name}` is missing"))?;
        Ok(self.rows.iter().map(|r| r[i]).collect())
    }
}
