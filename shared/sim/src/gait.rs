//! The normative gait cycle the simulated student and teacher walk with.
//!
//! Data: Fukuchi, Fukuchi & Duarte (2018), PeerJ 6:e4640,
//! doi:10.6084/m9.figshare.5722711, CC BY 4.0 — mean sagittal angles of 5
//! young adults on a treadmill at 0.41 m/s, right leg, 0–100 % of the gait
//! cycle from heel strike (see `data/gait/README.md`).
use core::f64::consts::PI;

/// Points per cycle in the data (0..=100 %).
pub const POINTS: usize = 101;

const CSV: &str = include_str!("../../../data/gait/fukuchi2018_treadmill_slow_mean_right.csv");

/// One leg's mean gait cycle, rad, flexion / dorsiflexion positive.
#[derive(Debug, Clone, PartialEq)]
pub struct GaitCycle {
    pub hip_rad: [f64; POINTS],
    pub knee_rad: [f64; POINTS],
    pub ankle_rad: [f64; POINTS],
    /// Between-subject SD per point, rad (hip, knee, ankle).
    pub sd_rad: [[f64; POINTS]; 3],
}

impl GaitCycle {
    /// The embedded normative cycle.
    pub fn normative() -> GaitCycle {
        parse(CSV).expect("the embedded gait table is well formed (tested)")
    }

    /// Angles (hip, knee, ankle) at `phase` in [0, 1) of the cycle, rad,
    /// linearly interpolated; the small gap between the 100 % and 0 % rows
    /// (a mean of strides does not close exactly) is spread over the cycle
    /// so that the curve is periodic and continuous.
    pub fn sample(&self, phase: f64) -> [f64; 3] {
        let p = phase.rem_euclid(1.0);
        let x = p * (POINTS - 1) as f64;
        let i = (x.floor() as usize).min(POINTS - 2);
        let f = x - i as f64;
        let mut out = [0.0; 3];
        for (k, table) in [&self.hip_rad, &self.knee_rad, &self.ankle_rad]
            .into_iter()
            .enumerate()
        {
            let gap = table[POINTS - 1] - table[0];
            let v = table[i] * (1.0 - f) + table[i + 1] * f;
            out[k] = v - gap * p;
        }
        out
    }

    /// Angular rate d/dphase of [`GaitCycle::sample`], rad per cycle.
    pub fn sample_rate(&self, phase: f64) -> [f64; 3] {
        let h = 1e-3;
        let a = self.sample(phase - h);
        let b = self.sample(phase + h);
        [0, 1, 2].map(|k| (b[k] - a[k]) / (2.0 * h))
    }
}

fn parse(text: &str) -> Result<GaitCycle, String> {
    let mut c = GaitCycle {
        hip_rad: [0.0; POINTS],
        knee_rad: [0.0; POINTS],
        ankle_rad: [0.0; POINTS],
        sd_rad: [[0.0; POINTS]; 3],
    };
    let mut rows = 0;
    for (n, line) in text.lines().enumerate().skip(1) {
        if line.trim().is_empty() {
            continue;
        }
        let v: Vec<f64> = line
            .split(',')
            .take(7)
            .map(|s| {
                s.trim()
                    .parse::<f64>()
                    .map_err(|e| format!("line {}: {e}", n + 1))
            })
            .collect::<Result<_, _>>()?;
        if v.len() != 7 || v[0] != rows as f64 {
            return Err(format!(
                "line {}: expected gait_pct {rows} and 6 angles",
                n + 1
            ));
        }
        let d = PI / 180.0;
        c.hip_rad[rows] = v[1] * d;
        c.knee_rad[rows] = v[2] * d;
        c.ankle_rad[rows] = v[3] * d;
        for k in 0..3 {
            c.sd_rad[k][rows] = v[4 + k] * d;
        }
        rows += 1;
        if rows > POINTS {
            return Err("more than 101 rows".into());
        }
    }
    if rows != POINTS {
        return Err(format!("{rows} rows, expected {POINTS}"));
    }
    Ok(c)
}

/// Stride time at treadmill speed `v` (m/s): the power law fitted to
/// 1130 very slow strides, f_stride ≈ 0.812·v^0.62 Hz (reference page),
/// about 3.4 s at 0.7 km/h, 2.6 s at 1.1 km/h, 2.1 s at 1.5 km/h.
pub fn stride_time_s(speed_m_s: f64) -> f64 {
    1.0 / (0.812 * speed_m_s.max(0.05).powf(0.62))
}

/// km/h → m/s.
pub fn kmh_to_m_s(kmh: f64) -> f64 {
    kmh / 3.6
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_table_parses_with_the_known_shape_of_gait() {
        let g = GaitCycle::normative();
        // First row of the file: hip 24.795°, knee 1.964°, ankle -3.824°.
        assert!((g.hip_rad[0] - 24.795f64.to_radians()).abs() < 1e-12);
        assert!((g.knee_rad[0] - 1.964f64.to_radians()).abs() < 1e-12);
        // Slow walking: swing-phase knee flexion peaks near 45° late in the cycle.
        let (imax, kmax) = g
            .knee_rad
            .iter()
            .enumerate()
            .fold((0, f64::MIN), |a, (i, &v)| if v > a.1 { (i, v) } else { a });
        assert!(
            kmax.to_degrees() > 40.0 && (65..=80).contains(&imax),
            "{imax} {kmax}"
        );
    }

    #[test]
    fn sample_is_periodic_and_continuous() {
        let g = GaitCycle::normative();
        let a = g.sample(0.0);
        let b = g.sample(1.0 - 1e-12);
        for k in 0..3 {
            assert!(
                (a[k] - b[k]).abs() < 1e-6,
                "joint {k}: {} vs {}",
                a[k],
                b[k]
            );
        }
        let mut prev = g.sample(0.0);
        for i in 1..=10_000 {
            let s = g.sample(i as f64 / 10_000.0);
            for k in 0..3 {
                assert!((s[k] - prev[k]).abs() < 0.01, "jump at {i}");
            }
            prev = s;
        }
    }

    #[test]
    fn malformed_tables_are_refused() {
        assert!(parse("h\n0,1,2,3,4,5,6\n").unwrap_err().contains("rows"));
        assert!(parse("h\n0,1,x,3,4,5,6\n").unwrap_err().contains("line 2"));
        assert!(
            parse("h\n5,1,2,3,4,5,6\n")
                .unwrap_err()
                .contains("gait_pct 0")
        );
    }

    #[test]
    fn stride_times_match_the_reference_fit() {
        for (kmh, s) in [(0.7, 3.4), (1.1, 2.6), (1.5, 2.1)] {
            let t = stride_time_s(kmh_to_m_s(kmh));
            assert!((t - s).abs() < 0.1, "{kmh} km/h: {t}");
        }
    }
}
