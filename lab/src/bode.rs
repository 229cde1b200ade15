//! Bode plot of impedance profiles (the paper's Fig. 3): the frequency
//! response of the difference equation the impedance service runs
//! ([`discrete_response`]), as CSV rows and as a two-panel PNG.

use std::io::{self, Write};
use std::path::{Path, PathBuf};

use clap::Args;
use plotters::prelude::*;
use tandem_config::Config;
use tandem_control::DT_CONTROL_S;
use tandem_control::impedance::{ImpedanceParams, discrete_response};

/// Lowest frequency of the default sweep, Hz (Fig. 3 starts at 0.01 Hz).
pub const DEFAULT_F_MIN_HZ: f64 = 0.01;

/// Points of the default sweep.
pub const DEFAULT_POINTS: usize = 400;

/// Magnitudes below this are drawn at it, dB re 1 Nm/rad: 1e-3 Nm/rad is no
/// stiffness to speak of, and a low-pass profile's magnitude is exactly 0
/// (−∞ dB) at the Nyquist frequency.
pub const MAG_FLOOR_DB: f64 = -60.0;

/// One profile to draw.
#[derive(Debug, Clone, PartialEq)]
pub struct BodeCurve {
    /// Legend label and CSV `profile` column, e.g. `Z1`.
    pub name: String,
    pub params: ImpedanceParams,
}

/// One point of one profile's response.
#[derive(Debug, Clone, PartialEq)]
pub struct BodeRow {
    /// [`BodeCurve::name`] of the profile.
    pub profile: String,
    /// Frequency, Hz.
    pub freq_hz: f64,
    /// |Z|, Nm/rad.
    pub mag: f64,
    /// ∠Z, degrees (negative = torque lags the tracking error).
    pub phase_deg: f64,
}

/// `n` frequencies (Hz) spaced evenly on a log axis from `f_min` to `f_max`,
/// both included. Needs finite 0 < f_min ≤ f_max; otherwise, or for n = 0,
/// the result is empty. n = 1 gives `[f_min]`.
pub fn log_frequencies(f_min: f64, f_max: f64, n: usize) -> Vec<f64> {
    if !(f_min.is_finite() && f_max.is_finite() && f_min > 0.0 && f_max >= f_min) || n == 0 {
        return Vec::new();
    }
    if n == 1 {
        return vec![f_min];
    }
    let ratio = f_max / f_min;
    let mut f: Vec<f64> = (0..n)
        .map(|i| f_min * ratio.powf(i as f64 / (n - 1) as f64))
        .collect();
    f[n - 1] = f_max;
    f
}

/// The default sweep for a loop of period `dt_s` (s): [`DEFAULT_F_MIN_HZ`] to
/// 95 % of the Nyquist frequency, [`DEFAULT_POINTS`] points.
pub fn default_frequencies(dt_s: f64) -> Vec<f64> {
    log_frequencies(DEFAULT_F_MIN_HZ, 0.95 * 0.5 / dt_s, DEFAULT_POINTS)
}

/// Response of each curve at each frequency (Hz), for the controller running
/// at period `dt_s` (s); grouped by curve, in the order given.
pub fn bode_rows(curves: &[BodeCurve], freqs: &[f64], dt_s: f64) -> Vec<BodeRow> {
    let mut rows = Vec::with_capacity(curves.len() * freqs.len());
    for c in curves {
        for &f in freqs {
            let (mag, phase_deg) = discrete_response(c.params, f, dt_s);
            rows.push(BodeRow {
                profile: c.name.clone(),
                freq_hz: f,
                mag,
                phase_deg,
            });
        }
    }
    rows
}

/// A CSV field, quoted when it holds a comma, a quote or a line break.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Writes `profile,freq_hz,mag,phase_deg` (Hz, Nm/rad, degrees) and one line per row.
pub fn write_csv(rows: &[BodeRow], w: &mut impl Write) -> io::Result<()> {
    writeln!(w, "profile,freq_hz,mag,phase_deg")?;
    for r in rows {
        writeln!(
            w,
            "{},{},{},{}",
            csv_field(&r.profile),
            r.freq_hz,
            r.mag,
            r.phase_deg
        )?;
    }
    Ok(())
}

fn mag_db(mag: f64) -> f64 {
    if mag > 0.0 {
        (20.0 * mag.log10()).max(MAG_FLOOR_DB)
    } else {
        MAG_FLOOR_DB
    }
}

/// Padded (min, max) of the finite values, with a span of at least `min_span`.
fn axis_range(values: impl Iterator<Item = f64>, min_span: f64) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !(lo.is_finite() && hi.is_finite()) {
        return (-min_span / 2.0, min_span / 2.0);
    }
    let mid = 0.5 * (lo + hi);
    let half = 0.5 * (hi - lo).max(min_span) * 1.1;
    (mid - half, mid + half)
}

/// Draws Fig. 3 to `path` (PNG, 1000×800): magnitude in dB re 1 Nm/rad (top)
/// and phase in degrees (bottom) over a log frequency axis, one coloured line
/// per curve with a legend. `rows` are matched to `curves` by name.
pub fn plot_png(curves: &[BodeCurve], rows: &[BodeRow], path: &Path) -> Result<(), String> {
    plot_on(
        BitMapBackend::new(path, (1000, 800)).into_drawing_area(),
        curves,
        rows,
        path,
    )
}

/// [`plot_png`] as SVG (same layout), for `experiment all`'s Fig. 3.
pub fn plot_svg(curves: &[BodeCurve], rows: &[BodeRow], path: &Path) -> Result<(), String> {
    plot_on(
        SVGBackend::new(path, (1000, 800)).into_drawing_area(),
        curves,
        rows,
        path,
    )
}

fn plot_on<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    curves: &[BodeCurve],
    rows: &[BodeRow],
    path: &Path,
) -> Result<(), String> {
    if rows.is_empty() || curves.is_empty() {
        return Err("nothing to plot: no curves or no frequencies; give at least one profile and a frequency range".into());
    }
    let bad = |e: &dyn std::fmt::Display| format!("cannot draw {}: {e}", path.display());
    let (f_lo, f_hi) = rows
        .iter()
        .map(|r| r.freq_hz)
        .filter(|f| f.is_finite() && *f > 0.0)
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), f| {
            (lo.min(f), hi.max(f))
        });
    if !(f_lo.is_finite() && f_hi > 0.0) {
        return Err(
            "nothing to plot: no positive frequency in the rows; use frequencies > 0 Hz".into(),
        );
    }
    let f_hi = if f_hi > f_lo { f_hi } else { f_lo * 10.0 };
    let (m_lo, m_hi) = axis_range(rows.iter().map(|r| mag_db(r.mag)), 6.0);
    let (p_lo, p_hi) = axis_range(rows.iter().map(|r| r.phase_deg), 20.0);

    root.fill(&WHITE).map_err(|e| bad(&e))?;
    let (top, bottom) = root.split_vertically(400);

    let mut mag_chart = ChartBuilder::on(&top)
        .caption("Virtual impedance Z (discrete, as run)", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d((f_lo..f_hi).log_scale(), m_lo..m_hi)
        .map_err(|e| bad(&e))?;
    mag_chart
        .configure_mesh()
        .x_desc("frequency (Hz)")
        .y_desc("|Z| (dB re 1 Nm/rad)")
        .draw()
        .map_err(|e| bad(&e))?;

    let mut phase_chart = ChartBuilder::on(&bottom)
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d((f_lo..f_hi).log_scale(), p_lo..p_hi)
        .map_err(|e| bad(&e))?;
    phase_chart
        .configure_mesh()
        .x_desc("frequency (Hz)")
        .y_desc("phase of Z (deg)")
        .draw()
        .map_err(|e| bad(&e))?;

    for (i, c) in curves.iter().enumerate() {
        let color = Palette99::pick(i).mix(1.0);
        let style = color.stroke_width(2);
        let mine = || {
            rows.iter()
                .filter(move |r| r.profile == c.name && r.freq_hz > 0.0 && r.freq_hz.is_finite())
        };
        mag_chart
            .draw_series(LineSeries::new(
                mine().map(|r| (r.freq_hz, mag_db(r.mag))),
                style,
            ))
            .map_err(|e| bad(&e))?
            .label(format!(
                "{}: k_low {} k_high {} Nm/rad, f_cut {} Hz",
                c.name, c.params.k_low_nm_per_rad, c.params.k_high_nm_per_rad, c.params.f_cut_hz
            ))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        phase_chart
            .draw_series(LineSeries::new(
                mine()
                    .filter(|r| r.phase_deg.is_finite())
                    .map(|r| (r.freq_hz, r.phase_deg)),
                style,
            ))
            .map_err(|e| bad(&e))?;
    }
    mag_chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| bad(&e))?;
    root.present().map_err(|e| bad(&e))?;
    Ok(())
}

#[derive(Args)]
pub struct BodeArgs {
    /// Profiles from the config, comma-separated (default: Z1..Z6 when no
    /// --k-low is given).
    #[arg(long, value_delimiter = ',', conflicts_with = "k_low")]
    pub profile: Vec<String>,
    /// Stiffness at low frequency, Nm/rad.
    #[arg(long, requires_all = ["k_high", "f_cut"])]
    pub k_low: Option<f64>,
    /// Stiffness at high frequency, Nm/rad; several make a family.
    #[arg(long, value_delimiter = ',', requires = "k_low")]
    pub k_high: Vec<f64>,
    /// Transition frequency, Hz.
    #[arg(long, requires = "k_low")]
    pub f_cut: Option<f64>,
    /// Lowest frequency, Hz (default 0.01).
    #[arg(long)]
    pub f_min: Option<f64>,
    /// Highest frequency, Hz (default 95 % of the 50 Hz Nyquist frequency).
    #[arg(long)]
    pub f_max: Option<f64>,
    /// Points per curve, log-spaced (default 400).
    #[arg(long)]
    pub points: Option<usize>,
    /// Write the CSV here instead of stdout.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Also draw the plot as a PNG.
    #[arg(long)]
    pub png: Option<PathBuf>,
}

/// `tandem bode`: the curves of `--k-low/--k-high/--f-cut`, else of the
/// config's profiles (`load_config` is called only then), as CSV and PNG.
pub fn run(
    load_config: impl FnOnce() -> Result<Config, String>,
    a: &BodeArgs,
) -> Result<(), String> {
    let freqs = if a.f_min.is_none() && a.f_max.is_none() && a.points.is_none() {
        default_frequencies(DT_CONTROL_S)
    } else {
        let f_min = a.f_min.unwrap_or(DEFAULT_F_MIN_HZ);
        let f_max = a.f_max.unwrap_or(0.95 * 0.5 / DT_CONTROL_S);
        let points = a.points.unwrap_or(DEFAULT_POINTS);
        if !(f_min > 0.0 && f_min < f_max && f_max <= 0.5 / DT_CONTROL_S) {
            return Err(format!(
                "--f-min {f_min} / --f-max {f_max}: need 0 < f-min < f-max <= 50 Hz (Nyquist of the 100 Hz loop)"
            ));
        }
        if points < 2 {
            return Err(format!("--points {points}: need at least 2"));
        }
        log_frequencies(f_min, f_max, points)
    };
    let mut curves = Vec::new();
    if let Some(k_low) = a.k_low {
        let f_cut = a.f_cut.expect("clap requires --f-cut with --k-low");
        for (i, &k_high) in a.k_high.iter().enumerate() {
            curves.push(BodeCurve {
                name: if a.k_high.len() == 1 {
                    format!("k_high={k_high}")
                } else {
                    format!("Z{}", i + 1)
                },
                params: crate::filter::impedance_params(k_low, k_high, f_cut)?,
            });
        }
    } else {
        let config = load_config()?;
        let names: Vec<String> = if a.profile.is_empty() {
            (1..=6).map(|i| format!("Z{i}")).collect()
        } else {
            a.profile.clone()
        };
        for name in names {
            let p = config.profile(&name)?;
            curves.push(BodeCurve {
                name,
                params: crate::filter::impedance_params(p.k_low, p.k_high, p.f_cut_hz)?,
            });
        }
    }
    let rows = bode_rows(&curves, &freqs, DT_CONTROL_S);
    match &a.csv {
        Some(path) => {
            let mut f = std::io::BufWriter::new(
                std::fs::File::create(path)
                    .map_err(|e| format!("cannot write {}: {e}", path.display()))?,
            );
            write_csv(&rows, &mut f).map_err(|e| format!("{}: {e}", path.display()))?;
        }
        None => {
            let stdout = std::io::stdout();
            write_csv(&rows, &mut stdout.lock()).map_err(|e| format!("stdout: {e}"))?;
        }
    }
    if let Some(png) = &a.png {
        plot_png(&curves, &rows, png)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_control::DT_CONTROL_S;

    fn fig3_curves() -> Vec<BodeCurve> {
        [150.0, 100.0, 50.0, 30.0, 15.0, 0.0]
            .iter()
            .enumerate()
            .map(|(i, &kh)| BodeCurve {
                name: format!("Z{}", i + 1),
                params: ImpedanceParams {
                    k_low_nm_per_rad: 150.0,
                    k_high_nm_per_rad: kh,
                    f_cut_hz: 1.0,
                },
            })
            .collect()
    }

    #[test]
    fn log_frequencies_are_geometric_and_inclusive() {
        let f = log_frequencies(0.01, 10.0, 4);
        assert_eq!(f.len(), 4);
        assert_eq!(f[0], 0.01);
        assert_eq!(f[3], 10.0);
        for w in f.windows(2) {
            assert!((w[1] / w[0] - 10.0).abs() < 1e-9);
        }
        assert_eq!(log_frequencies(1.0, 5.0, 1), vec![1.0]);
        assert!(log_frequencies(0.0, 5.0, 10).is_empty());
        assert!(log_frequencies(5.0, 1.0, 10).is_empty());
        assert!(log_frequencies(1.0, f64::NAN, 10).is_empty());
        let d = default_frequencies(DT_CONTROL_S);
        assert_eq!(d.len(), DEFAULT_POINTS);
        assert!(*d.last().unwrap() < 50.0);
    }

    #[test]
    fn csv_has_header_and_one_row_per_curve_and_frequency() {
        let curves = fig3_curves();
        let freqs = log_frequencies(0.01, 45.0, 50);
        let rows = bode_rows(&curves, &freqs, DT_CONTROL_S);
        assert_eq!(rows.len(), 6 * 50);
        let mut out = Vec::new();
        write_csv(&rows, &mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "profile,freq_hz,mag,phase_deg");
        assert_eq!(lines.len(), 1 + 6 * 50);
        // Z1 is the constant stiffness: 150 Nm/rad and 0° everywhere.
        for l in &lines[1..51] {
            let cols: Vec<&str> = l.split(',').collect();
            assert_eq!(cols[0], "Z1");
            assert!((cols[2].parse::<f64>().unwrap() - 150.0).abs() < 1e-9);
            assert!(cols[3].parse::<f64>().unwrap().abs() < 1e-9);
        }
        // Z6 (low-pass) is last and falls with frequency.
        let z6: Vec<f64> = lines[251..]
            .iter()
            .map(|l| l.split(',').nth(2).unwrap().parse().unwrap())
            .collect();
        assert!(lines[251].starts_with("Z6,"));
        assert!(z6.windows(2).all(|w| w[1] < w[0]));
    }

    #[test]
    fn csv_quotes_names_with_commas() {
        let row = BodeRow {
            profile: "soft, left".into(),
            freq_hz: 1.0,
            mag: 2.0,
            phase_deg: -3.0,
        };
        let mut out = Vec::new();
        write_csv(&[row], &mut out).unwrap();
        assert!(
            String::from_utf8(out)
                .unwrap()
                .ends_with("\"soft, left\",1,2,-3\n")
        );
    }

    #[test]
    fn png_is_written() {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos();
        let dir = std::env::temp_dir().join(format!("tandem-bode-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("fig3.png");
        let curves = fig3_curves();
        let rows = bode_rows(&curves, &default_frequencies(DT_CONTROL_S), DT_CONTROL_S);
        let result = plot_png(&curves, &rows, &path);
        let bytes = std::fs::read(&path);
        std::fs::remove_dir_all(&dir).unwrap();
        result.unwrap();
        let bytes = bytes.unwrap();
        assert!(bytes.len() > 1000);
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");

        let err = plot_png(&curves, &[], &path).unwrap_err();
        assert!(err.starts_with("nothing to plot"), "{err}");
    }
}
