//! The virtual teacher file: the average gait cycle per joint that the
//! selector plays back (paper: "the average of the trajectories recorded by
//! the student while walking in transparent mode"). The trajectory service
//! reads it at start; `tandem virtual-teacher` makes one from a recording
//! (`tandem_lockstep::virtual_teacher::from_table`) and writes it here.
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

use crate::selector::{CYCLE_POINTS, VirtualTeacher};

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
