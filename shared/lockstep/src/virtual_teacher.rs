//! How a virtual teacher is made from a recording: the average transparent
//! gait of a run's CSV, segmented at the heel strikes (the file format it is
//! written in is `tandem_control::virtual_teacher`).
use tandem_analysis::{HEEL_OFF, HEEL_ON, heel_strikes, normalize, strides};
use tandem_contract::{Joint, N_JOINTS};
use tandem_control::selector::{CYCLE_POINTS, VirtualTeacher};

use crate::csv::Table;

/// The average transparent gait of a recording (the run's CSV), skipping
/// the first `skip_s` seconds (standing and settling).
pub fn from_table(t: &Table, skip_s: f64) -> Result<VirtualTeacher, String> {
    let time = t.col("t_s")?;
    let dt = if time.len() > 1 {
        time[1] - time[0]
    } else {
        tandem_contract::timing::CYCLE_S
    };
    let first = time.iter().position(|&x| x >= skip_s).unwrap_or(time.len());
    let mut cycle = [[0.0; CYCLE_POINTS]; N_JOINTS];
    let mut stride_sum = 0.0;
    let mut stride_n = 0usize;
    for (leg, suffix) in [(0usize, "r"), (1, "l")] {
        let heel = t.col(&format!("heel_{suffix}"))?;
        let strikes: Vec<usize> = heel_strikes(&heel[first..], HEEL_ON, HEEL_OFF)
            .into_iter()
            .map(|i| i + first)
            .collect();
        let st = strides(&strikes);
        if st.len() < 2 {
            return Err(format!(
                "the recording has {} complete {} strides after {skip_s} s; record longer (at least 3 strides) in transparent mode",
                st.len(),
                if leg == 0 { "right" } else { "left" }
            ));
        }
        for j in &Joint::ALL[leg * 3..leg * 3 + 3] {
            let signal = t.col(&format!("theta_act_rad_{}", j.abbreviation()))?;
            let mut sum = [0.0; CYCLE_POINTS];
            for &(a, b) in &st {
                for (s, v) in sum.iter_mut().zip(normalize(&signal, a, b)) {
                    *s += v;
                }
            }
            cycle[j.index()] = sum.map(|s| s / st.len() as f64);
        }
        stride_sum += st.iter().map(|&(a, b)| (b - a) as f64 * dt).sum::<f64>();
        stride_n += st.len();
    }
    VirtualTeacher::new(cycle, stride_sum / stride_n as f64)
        .and_then(|v| v.with_left_phase_offset(0.5))
        .map_err(|e| e.to_string())
}
