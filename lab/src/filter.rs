//! Offline run of the impedance filter on a recorded tracking error: CSV
//! `t,theta_e` (s, rad) in, `t,theta_e,tau` (s, rad, Nm) out, through the same
//! [`JointImpedance`] the impedance service steps at 100 Hz.
//!
//! The filter advances one period `dt_s` per row; `t` is carried through
//! unchanged, so rows should be sampled at that period.

use std::fmt;
use std::io::{self, BufRead, BufWriter, Write};

use clap::Args;
use tandem_control::DT_CONTROL_S;
use tandem_control::impedance::{
    ImpedanceError, ImpedanceParams, JointImpedance, MAX_TRACKING_ERROR_RAD,
    is_valid_tracking_error,
};

/// Why a filter run stopped.
#[derive(Debug)]
pub enum FilterError {
    /// The impedance parameters or the period were refused.
    Params(ImpedanceError),
    /// Reading (with the line number) or writing failed.
    Io {
        line: Option<usize>,
        source: io::Error,
    },
    /// A line is not two comma-separated numbers.
    Parse { line: usize, got: String },
    /// A value is NaN or infinite.
    NonFinite {
        line: usize,
        column: &'static str,
        value: f64,
    },
    /// `t` did not increase.
    NonMonotonic { line: usize, t: f64, prev_t: f64 },
    /// |θ_e| beyond what the controller accepts.
    OutOfRange { line: usize, theta_e: f64 },
}

impl fmt::Display for FilterError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FilterError::Params(e) => write!(f, "impedance parameters: {e}"),
            FilterError::Io {
                line: Some(line),
                source,
            } => write!(f, "line {line}: cannot read: {source}; give UTF-8 CSV text"),
            FilterError::Io { line: None, source } => {
                write!(
                    f,
                    "cannot write the output: {source}; check the output path and disk"
                )
            }
            FilterError::Parse { line, got } => write!(
                f,
                "line {line}: expected 2 comma-separated numbers `t,theta_e`, got `{got}`"
            ),
            FilterError::NonFinite {
                line,
                column,
                value,
            } => write!(
                f,
                "line {line}: {column} = {value} is not a finite number; fix or remove the row"
            ),
            FilterError::NonMonotonic { line, t, prev_t } => write!(
                f,
                "line {line}: t = {t} s does not increase (previous row t = {prev_t} s); \
                 sort the rows by time and remove duplicates"
            ),
            FilterError::OutOfRange { line, theta_e } => write!(
                f,
                "line {line}: theta_e = {theta_e} rad is beyond ±{MAX_TRACKING_ERROR_RAD:.5} rad, \
                 which the controller rejects as a sensor fault; give the error in rad, not degrees"
            ),
        }
    }
}

impl std::error::Error for FilterError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            FilterError::Params(e) => Some(e),
            FilterError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

fn is_header(line: &str) -> bool {
    let cols: Vec<&str> = line.split(',').map(str::trim).collect();
    cols == ["t", "theta_e"]
}

/// Filters `input` (CSV `t,theta_e`, optional header line `t,theta_e`, blank
/// lines skipped) with Z(params) at period `dt_s` (s) and writes
/// `t,theta_e,tau` with a header. Returns the number of data rows. Stops at
/// the first bad line with an error naming its number (1-based).
pub fn run_filter(
    params: ImpedanceParams,
    dt_s: f64,
    input: impl BufRead,
    output: &mut impl Write,
) -> Result<usize, FilterError> {
    let mut z = JointImpedance::new(params, dt_s).map_err(FilterError::Params)?;
    let write_err = |source| FilterError::Io { line: None, source };
    let mut out = BufWriter::new(output);
    writeln!(out, "t,theta_e,tau").map_err(write_err)?;
    let mut rows = 0usize;
    let mut prev_t: Option<f64> = None;
    let mut seen_content = false;
    for (i, text) in input.lines().enumerate() {
        let line = i + 1;
        let text = text.map_err(|source| FilterError::Io {
            line: Some(line),
            source,
        })?;
        let text = text.trim();
        if text.is_empty() {
            continue;
        }
        let first = !seen_content;
        seen_content = true;
        if first && is_header(text) {
            continue;
        }
        let parse_error = || FilterError::Parse {
            line,
            got: text.to_string(),
        };
        let mut cols = text.split(',');
        let (Some(a), Some(b), None) = (cols.next(), cols.next(), cols.next()) else {
            return Err(parse_error());
        };
        let t: f64 = a.trim().parse().map_err(|_| parse_error())?;
        let theta_e: f64 = b.trim().parse().map_err(|_| parse_error())?;
        for (column, value) in [("t", t), ("theta_e", theta_e)] {
            if !value.is_finite() {
                return Err(FilterError::NonFinite {
                    line,
                    column,
                    value,
                });
            }
        }
        if let Some(prev_t) = prev_t.filter(|&p| t <= p) {
            return Err(FilterError::NonMonotonic { line, t, prev_t });
        }
        prev_t = Some(t);
        if !is_valid_tracking_error(theta_e) {
            return Err(FilterError::OutOfRange { line, theta_e });
        }
        let tau = z.step(theta_e);
        writeln!(out, "{t},{theta_e},{tau}").map_err(write_err)?;
        rows += 1;
    }
    out.flush().map_err(write_err)?;
    Ok(rows)
}

#[derive(Args)]
pub struct ImpedanceArgs {
    /// Stiffness at low frequency, Nm/rad.
    #[arg(long)]
    pub k_low: f64,
    /// Stiffness at high frequency, Nm/rad.
    #[arg(long)]
    pub k_high: f64,
    /// Transition frequency, Hz.
    #[arg(long)]
    pub f_cut: f64,
}

/// Validated Z(s) parameters from the command line's numbers.
pub fn impedance_params(k_low: f64, k_high: f64, f_cut: f64) -> Result<ImpedanceParams, String> {
    let p = ImpedanceParams {
        k_low_nm_per_rad: k_low,
        k_high_nm_per_rad: k_high,
        f_cut_hz: f_cut,
    };
    p.validate().map_err(|e| e.to_string())?;
    Ok(p)
}

/// `tandem filter`: Z(z) over stdin's CSV onto stdout.
pub fn run(a: &ImpedanceArgs) -> Result<(), String> {
    let p = impedance_params(a.k_low, a.k_high, a.f_cut)?;
    let stdin = std::io::stdin();
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    run_filter(p, DT_CONTROL_S, stdin.lock(), &mut out).map_err(|e| e.to_string())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_control::DT_CONTROL_S;

    fn soft() -> ImpedanceParams {
        ImpedanceParams {
            k_low_nm_per_rad: 100.0,
            k_high_nm_per_rad: 50.0,
            f_cut_hz: 1.0,
        }
    }

    fn run(text: &str) -> Result<(usize, String), FilterError> {
        let mut out = Vec::new();
        let n = run_filter(soft(), DT_CONTROL_S, text.as_bytes(), &mut out)?;
        Ok((n, String::from_utf8(out).unwrap()))
    }

    fn err(text: &str) -> String {
        run(text).unwrap_err().to_string()
    }

    #[test]
    fn filters_a_step_like_the_controller() {
        let mut input = String::from("t,theta_e\n");
        for n in 0..300 {
            input.push_str(&format!("{},{}\n", n as f64 * DT_CONTROL_S, 0.1));
        }
        let (rows, text) = run(&input).unwrap();
        assert_eq!(rows, 300);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "t,theta_e,tau");
        assert_eq!(lines.len(), 301);
        let mut reference = JointImpedance::new(soft(), DT_CONTROL_S).unwrap();
        for l in &lines[1..] {
            let cols: Vec<f64> = l.split(',').map(|c| c.parse().unwrap()).collect();
            assert_eq!(cols[1], 0.1);
            assert_eq!(cols[2], reference.step(0.1));
        }
        // Settles to k_low·θ_e.
        let last: f64 = lines[300].split(',').nth(2).unwrap().parse().unwrap();
        assert!((last - 10.0).abs() < 1e-3);
    }

    #[test]
    fn header_is_optional_and_blank_lines_are_skipped() {
        let (rows, text) = run("0,0.1\n\n0.01, 0.2\r\n").unwrap();
        assert_eq!(rows, 2);
        assert_eq!(text.lines().count(), 3);
        let (rows, _) = run("").unwrap();
        assert_eq!(rows, 0);
    }

    #[test]
    fn malformed_lines_are_named() {
        assert_eq!(
            err("t,theta_e\n0,0\n0.01,0\n0.02,0\n0.03,0\n0.04,0\nabc\n"),
            "line 7: expected 2 comma-separated numbers `t,theta_e`, got `abc`"
        );
        assert_eq!(
            err("0,0,1\n"),
            "line 1: expected 2 comma-separated numbers `t,theta_e`, got `0,0,1`"
        );
        assert_eq!(
            err("0,0\n0.01,x\n"),
            "line 2: expected 2 comma-separated numbers `t,theta_e`, got `0.01,x`"
        );
        // A header is only accepted as the first line.
        assert!(err("0,0\nt,theta_e\n").starts_with("line 2: expected"));
    }

    #[test]
    fn non_finite_values_are_errors() {
        assert_eq!(
            err("0,0\n0.01,NaN\n"),
            "line 2: theta_e = NaN is not a finite number; fix or remove the row"
        );
        assert_eq!(
            err("inf,0\n"),
            "line 1: t = inf is not a finite number; fix or remove the row"
        );
    }

    #[test]
    fn time_must_increase() {
        assert_eq!(
            err("0,0\n0.02,0\n0.01,0\n"),
            "line 3: t = 0.01 s does not increase (previous row t = 0.02 s); \
             sort the rows by time and remove duplicates"
        );
        assert!(err("0,0\n0,0\n").starts_with("line 2: t = 0 s does not increase"));
    }

    #[test]
    fn degrees_by_mistake_are_refused() {
        let msg = err("0,0\n0.01,30\n");
        assert!(
            msg.starts_with("line 2: theta_e = 30 rad is beyond ±3.14159 rad"),
            "{msg}"
        );
        assert!(msg.ends_with("give the error in rad, not degrees"));
    }

    #[test]
    fn bad_parameters_are_reported() {
        let mut p = soft();
        p.f_cut_hz = 80.0;
        let mut out = Vec::new();
        let msg = run_filter(p, DT_CONTROL_S, "0,0\n".as_bytes(), &mut out)
            .unwrap_err()
            .to_string();
        assert!(
            msg.starts_with("impedance parameters: f_cut_hz = 80 Hz"),
            "{msg}"
        );
        assert!(out.is_empty());
    }

    #[test]
    fn invalid_utf8_names_the_line() {
        let input: &[u8] = b"0,0\n\xff\xfe\n";
        let mut out = Vec::new();
        let msg = run_filter(soft(), DT_CONTROL_S, input, &mut out)
            .unwrap_err()
            .to_string();
        assert!(msg.starts_with("line 2: cannot read"), "{msg}");
    }
}
