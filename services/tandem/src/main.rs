//! `tandem`: the one user-facing binary — supervisor, operator commands and
//! the lab's tools.
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use tandem_config::Config;
use tandem_contract::codes::CommandKind;
use tandem_control::DT_CONTROL_S;
use tandem_control::impedance::ImpedanceParams;

mod analyze;
mod audit;
mod bode;
mod doctor;
mod experiment;
mod figures;
mod filter;
mod gravity;
mod ops;
mod paper;
mod record;
mod run;

#[derive(Parser)]
#[command(
    name = "tandem",
    version,
    about = "Realtime teacher-student gait training on the Exo-H3"
)]
struct Cli {
    /// Configuration file (default: the embedded deploy/config/tandem.toml).
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Magnitude and phase of the discrete Z(z) tandem runs (the paper's Fig. 3).
    Bode(BodeArgs),
    /// Runs Z(z) over a CSV `t,theta_e` (s, rad, 100 Hz) on stdin; writes `t,theta_e,tau`.
    Filter(ImpedanceArgs),
    /// The gravity torques the WECC would add, one line of JSON.
    Gravity(gravity::GravityArgs),
    /// Runs one of the paper's protocols (or `all`) in lockstep simulation; records and analyses it.
    Experiment(experiment::ExperimentArgs),
    /// The paper's analysis of a recording (MCAP): metrics.json, report.md, cycles.csv.
    Analyze(analyze::AnalyzeArgs),
    /// Recordings: `tandem record recover IN.mcap OUT.mcap` saves a file cut short by a crash.
    #[command(subcommand)]
    Record(record::RecordCommand),
    /// Makes a virtual teacher (average gait cycle) from a transparent run's CSV.
    VirtualTeacher(experiment::VirtualTeacherArgs),
    /// Starts the services, shows their status, stops them in the safe order.
    Run(run::RunArgs),
    /// Status of every running service (same TANDEM_IPC_PREFIX).
    Status,
    /// Changes mode, profile, impedance or controller of the running services.
    #[command(subcommand)]
    Set(ops::SetCommand),
    /// Operator e-stop: can-io to its safe state, latched until `tandem resume`.
    Estop,
    /// Clears can-io's e-stop / safe-state latch.
    Resume,
    /// Safe state latched as `service_died` (for systemd's ExecStopPost).
    SafeStop,
    /// Latency audit: the pipeline, cyclictest and the baselines side by side; writes histograms and a report.
    Audit(audit::AuditArgs),
    /// Checks this host for realtime use (kernel, limits, CPUs, CAN buses).
    Doctor,
}

#[derive(Args)]
struct ImpedanceArgs {
    /// Stiffness at low frequency, Nm/rad.
    #[arg(long)]
    k_low: f64,
    /// Stiffness at high frequency, Nm/rad.
    #[arg(long)]
    k_high: f64,
    /// Transition frequency, Hz.
    #[arg(long)]
    f_cut: f64,
}

#[derive(Args)]
struct BodeArgs {
    /// Profiles from the config, comma-separated (default: Z1..Z6 when no
    /// --k-low is given).
    #[arg(long, value_delimiter = ',', conflicts_with = "k_low")]
    profile: Vec<String>,
    /// Stiffness at low frequency, Nm/rad.
    #[arg(long, requires_all = ["k_high", "f_cut"])]
    k_low: Option<f64>,
    /// Stiffness at high frequency, Nm/rad; several make a family.
    #[arg(long, value_delimiter = ',', requires = "k_low")]
    k_high: Vec<f64>,
    /// Transition frequency, Hz.
    #[arg(long, requires = "k_low")]
    f_cut: Option<f64>,
    /// Lowest frequency, Hz (default 0.01).
    #[arg(long)]
    f_min: Option<f64>,
    /// Highest frequency, Hz (default 95 % of the 50 Hz Nyquist frequency).
    #[arg(long)]
    f_max: Option<f64>,
    /// Points per curve, log-spaced (default 400).
    #[arg(long)]
    points: Option<usize>,
    /// Write the CSV here instead of stdout.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Also draw the plot as a PNG.
    #[arg(long)]
    png: Option<PathBuf>,
}

fn load_config(path: &Option<PathBuf>) -> Result<Config, String> {
    match path {
        Some(p) => Config::load(p).map_err(|e| e.to_string()),
        None => Ok(Config::embedded()),
    }
}

fn impedance_params(k_low: f64, k_high: f64, f_cut: f64) -> Result<ImpedanceParams, String> {
    let p = ImpedanceParams {
        k_low_nm_per_rad: k_low,
        k_high_nm_per_rad: k_high,
        f_cut_hz: f_cut,
    };
    p.validate().map_err(|e| e.to_string())?;
    Ok(p)
}

fn run_bode(cli_config: &Option<PathBuf>, a: &BodeArgs) -> Result<(), String> {
    let freqs = if a.f_min.is_none() && a.f_max.is_none() && a.points.is_none() {
        bode::default_frequencies(DT_CONTROL_S)
    } else {
        let f_min = a.f_min.unwrap_or(bode::DEFAULT_F_MIN_HZ);
        let f_max = a.f_max.unwrap_or(0.95 * 0.5 / DT_CONTROL_S);
        let points = a.points.unwrap_or(bode::DEFAULT_POINTS);
        if !(f_min > 0.0 && f_min < f_max && f_max <= 0.5 / DT_CONTROL_S) {
            return Err(format!(
                "--f-min {f_min} / --f-max {f_max}: need 0 < f-min < f-max <= 50 Hz (Nyquist of the 100 Hz loop)"
            ));
        }
        if points < 2 {
            return Err(format!("--points {points}: need at least 2"));
        }
        bode::log_frequencies(f_min, f_max, points)
    };
    let mut curves = Vec::new();
    if let Some(k_low) = a.k_low {
        let f_cut = a.f_cut.expect("clap requires --f-cut with --k-low");
        for (i, &k_high) in a.k_high.iter().enumerate() {
            curves.push(bode::BodeCurve {
                name: if a.k_high.len() == 1 {
                    format!("k_high={k_high}")
                } else {
                    format!("Z{}", i + 1)
                },
                params: impedance_params(k_low, k_high, f_cut)?,
            });
        }
    } else {
        let config = load_config(cli_config)?;
        let names: Vec<String> = if a.profile.is_empty() {
            (1..=6).map(|i| format!("Z{i}")).collect()
        } else {
            a.profile.clone()
        };
        for name in names {
            let p = config.profile(&name)?;
            curves.push(bode::BodeCurve {
                name,
                params: impedance_params(p.k_low, p.k_high, p.f_cut_hz)?,
            });
        }
    }
    let rows = bode::bode_rows(&curves, &freqs, DT_CONTROL_S);
    match &a.csv {
        Some(path) => {
            let mut f = std::io::BufWriter::new(
                std::fs::File::create(path)
                    .map_err(|e| format!("cannot write {}: {e}", path.display()))?,
            );
            bode::write_csv(&rows, &mut f).map_err(|e| format!("{}: {e}", path.display()))?;
        }
        None => {
            let stdout = std::io::stdout();
            bode::write_csv(&rows, &mut stdout.lock()).map_err(|e| format!("stdout: {e}"))?;
        }
    }
    if let Some(png) = &a.png {
        bode::plot_png(&curves, &rows, png)?;
    }
    Ok(())
}

fn run_filter(a: &ImpedanceArgs) -> Result<(), String> {
    let p = impedance_params(a.k_low, a.k_high, a.f_cut)?;
    let stdin = std::io::stdin();
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    filter::run_filter(p, DT_CONTROL_S, stdin.lock(), &mut out).map_err(|e| e.to_string())?;
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Bode(a) => run_bode(&cli.config, a),
        Command::Filter(a) => run_filter(a),
        Command::Gravity(a) => load_config(&cli.config).and_then(|c| gravity::run(&c, a)),
        Command::Experiment(a) => load_config(&cli.config).and_then(|c| experiment::run(&c, a)),
        Command::Analyze(a) => load_config(&cli.config).and_then(|c| analyze::run(&c, a)),
        Command::Record(c) => record::run(c),
        Command::VirtualTeacher(a) => experiment::make_virtual_teacher(a),
        Command::Run(a) => {
            load_config(&cli.config).and_then(|c| run::run(cli.config.as_deref(), &c, a))
        }
        Command::Status => ops::status(),
        Command::Set(s) => load_config(&cli.config).and_then(|c| ops::set(&c, s)),
        Command::Estop => ops::estop(CommandKind::EStop),
        Command::Resume => ops::resume(),
        Command::SafeStop => ops::estop(CommandKind::SafeStop),
        Command::Audit(a) => {
            load_config(&cli.config).and_then(|c| audit::run(cli.config.as_deref(), &c, a))
        }
        Command::Doctor => load_config(&cli.config).and_then(|c| doctor::run(&c)),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(msg) => {
            eprintln!("tandem: {msg}");
            ExitCode::FAILURE
        }
    }
}
