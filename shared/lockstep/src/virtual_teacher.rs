//! The virtual teacher file: the average gait cycle per joint that the
//! selector plays back (paper: "the average of the trajectories recorded by
//! the student while walking in transparent mode"), and how one is made
//! from a recording.
//!
//! Format (CSV, SI units):
//! ```text
//! # tandem virtual teacher v1
//! # stride_s=2.613
//! # left_phase_offset=0.5
//! gait_pct,RH_rad,RK_rad,RA_rad,LH_rad,LK_rad,LA_rad
//! 0,0.41,0.03,-0.06,...
//! ...            (101 rows, 0..100 % of the gait cycle)
//! ```
//! Each leg's columns start at that leg's own heel strike, hence the left
//! leg's phase offset of half a cycle.
use std::io::{self, Write};

use tandem_contract::{Joint, N_JOINTS};
use tandem_control::selector::{CYCLE_POINTS, VirtualTeacher};

use crate::csv::Table;

/// Heel pressure (normalized) that marks a heel strike on its way up, and
/// the level it must fall below before the next one.
pub const HEEL_ON: f64 = 0.3;
pub const HEEL_OFF: f64 = 0.1;

/// Indices where `heel` rises through `on` after having been below `off`.
pub fn heel_strikes(heel: &[f64], on: f64, off: f64) -> Vec<usize> {
    let mut out = Vec::new();
    let mut armed = false;
    for (i, &p) in heel.iter().enumerate() {
        if p < off {
            armed = true;
        } else if armed && p > on {
            out.push(i);
            armed = false;
        }
    }
    out
}

/// Strides between consecutive strikes whose length is within 0.6..1.6 of
/// the median (a missed or doubled strike is not a stride).
pub fn strides(strikes: &[usize]) -> Vec<(usize, usize)> {
    let mut lens: Vec<usize> = strikes.windows(2).map(|w| w[1] - w[0]).collect();
    if lens.is_empty() {
        return Vec::new();
    }
    lens.sort_unstable();
    let median = lens[lens.len() / 2] as f64;
    strikes
        .windows(2)
        .filter(|w| {
            let l = (w[1] - w[0]) as f64;
            l >= 0.6 * median && l <= 1.6 * median
        })
        .map(|w| (w[0], w[1]))
        .collect()
}

/// `signal[a..=b]` resampled to 101 points of gait cycle (linear).
pub fn normalize(signal: &[f64], a: usize, b: usize) -> [f64; CYCLE_POINTS] {
    let mut out = [0.0; CYCLE_POINTS];
    let span = (b - a) as f64;
    for (k, o) in out.iter_mut().enumerate() {
        let x = a as f64 + span * k as f64 / (CYCLE_POINTS - 1) as f64;
        let i = (x.floor() as usize).min(b.saturating_sub(1)).max(a);
        let f = x - i as f64;
        *o = signal[i] * (1.0 - f) + signal[(i + 1).min(b)] * f;
    }
    out
}

/// The average transparent gait of a recording (the run's CSV), skipping
/// the first `skip_s` seconds (standing and settling).
pub fn from_table(t: &Table, skip_s: f64) -> Result<VirtualTeacher, String> {
    let time = t.col("t_s")?;
    let dt = if time.len() > 1 {
        time[1] - time[0]
    } else {
        0.01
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

/// Writes the file format above.
pub fn write(vt: &VirtualTeacher, w: &mut impl Write) -> io::Result<()> {
    writeln!(w, "# tandem virtual teacher v1")?;
    writeln!(w, "# stride_s={}", vt.stride_s())?;
    writeln!(w, "# left_phase_offset={}", vt.left_phase_offset())?;
    write!(w, "gait_pct")?;
    for j in Joint::ALL {
        write!(w, ",{}_rad", j.abbreviation())?;
    }
    writeln!(w)?;
    for k in 0..CYCLE_POINTS {
        write!(w, "{k}")?;
        for j in Joint::ALL {
            write!(w, ",{}", vt.cycle_rad()[j.index()][k])?;
        }
        writeln!(w)?;
    }
    Ok(())
}

/// Reads the file format above; errors name the line and the fix.
pub fn read(text: &str) -> Result<VirtualTeacher, String> {
    let mut stride = None;
    let mut offset = 0.0;
    let mut cycle = [[0.0; CYCLE_POINTS]; N_JOINTS];
    let mut rows = 0;
    let mut header_seen = false;
    for (i, line) in text.lines().enumerate() {
        let n = i + 1;
        let line = line.trim();
        if let Some(meta) = line.strip_prefix('#') {
            if let Some((k, v)) = meta.trim().split_once('=') {
                let v: f64 = v
                    .trim()
                    .parse()
                    .map_err(|_| format!("line {n}: `{}` is not a number", v.trim()))?;
                match k.trim() {
                    "stride_s" => stride = Some(v),
                    "left_phase_offset" => offset = v,
                    other => {
                        return Err(format!(
                            "line {n}: unknown setting `{other}`; expected stride_s or left_phase_offset"
                        ));
                    }
                }
            }
            continue;
        }
        if line.is_empty() {
            continue;
        }
        if !header_seen {
            if !line.starts_with("gait_pct") {
                return Err(format!(
                    "line {n}: expected the header `gait_pct,RH_rad,...,LA_rad`"
                ));
            }
            header_seen = true;
            continue;
        }
        let v: Vec<f64> = line
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("line {n}: expected 7 numbers `gait_pct,RH..LA` in rad"))?;
        if v.len() != 1 + N_JOINTS || v[0] != rows as f64 || rows >= CYCLE_POINTS {
            return Err(format!(
                "line {n}: expected gait_pct {rows} followed by 6 angles in rad"
            ));
        }
        for j in 0..N_JOINTS {
            cycle[j][rows] = v[1 + j];
        }
        rows += 1;
    }
    if rows != CYCLE_POINTS {
        return Err(format!(
            "{rows} rows of gait cycle, expected 101 (0..100 %)"
        ));
    }
    let stride = stride.ok_or("missing `# stride_s=...` line; add the stride time in s")?;
    VirtualTeacher::new(cycle, stride)
        .and_then(|v| v.with_left_phase_offset(offset))
        .map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heel_strikes_need_the_heel_to_lift_between_them() {
        let heel = [0.0, 0.5, 0.6, 0.2, 0.35, 0.05, 0.4, 0.0];
        // 0.35 at index 4 follows 0.2 (not below 0.1): no new strike.
        assert_eq!(heel_strikes(&heel, 0.3, 0.1), vec![1, 6]);
    }

    #[test]
    fn strides_drop_outliers() {
        assert_eq!(
            strides(&[0, 100, 200, 230, 330, 430]),
            vec![(0, 100), (100, 200), (230, 330), (330, 430)]
        );
    }

    #[test]
    fn normalize_keeps_ends_and_interpolates() {
        let s: Vec<f64> = (0..=50).map(|i| i as f64).collect();
        let n = normalize(&s, 10, 30);
        assert_eq!(n[0], 10.0);
        assert_eq!(n[100], 30.0);
        assert!((n[50] - 20.0).abs() < 1e-12);
    }

    #[test]
    fn file_round_trips_and_refuses_bad_lines() {
        let mut cycle = [[0.0; CYCLE_POINTS]; N_JOINTS];
        for (j, c) in cycle.iter_mut().enumerate() {
            for (k, v) in c.iter_mut().enumerate() {
                *v = 0.01 * j as f64 + 0.001 * k as f64;
            }
        }
        let vt = VirtualTeacher::new(cycle, 2.5)
            .unwrap()
            .with_left_phase_offset(0.5)
            .unwrap();
        let mut buf = Vec::new();
        write(&vt, &mut buf).unwrap();
        let text = String::from_utf8(buf).unwrap();
        let back = read(&text).unwrap();
        assert_eq!(back.cycle_rad(), vt.cycle_rad());
        assert_eq!(back.stride_s(), 2.5);
        assert_eq!(back.left_phase_offset(), 0.5);

        let e = read(&text.replace("# stride_s=2.5\n", "")).unwrap_err();
        assert!(e.contains("stride_s"), "{e}");
        let e = read(&text.replacen("\n50,", "\n50,x", 1)).unwrap_err();
        assert!(e.contains("line 55"), "{e}");
        let short: String = text.lines().take(60).map(|l| format!("{l}\n")).collect();
        assert!(read(&short).unwrap_err().contains("expected 101"));
    }
}
