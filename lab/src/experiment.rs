//! `tandem experiment` and `tandem virtual-teacher`: the paper's protocols in
//! lockstep simulation, written as a CSV and an MCAP recording of every
//! signal at 100 Hz, then analysed (`tandem analyze`) into the same directory.
//! `tandem experiment all` runs every protocol of the paper and writes one
//! report beside the paper's numbers.
use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};

use clap::Args;
use tandem_config::Config;
use tandem_lockstep::csv::{self, Table};
use tandem_lockstep::{Experiment, Scenario, virtual_teacher};

#[derive(Args)]
pub struct ExperimentArgs {
    /// transparency, playback, coupling, asymmetric, obstacles, or `all`
    /// (every protocol of the paper, one report).
    name: String,
    /// Treadmill speed, km/h (the paper: 0.5, 0.7, 1.1, 1.5).
    #[arg(long, default_value_t = 1.1)]
    speed: f64,
    /// Impedance profile from the config (Z_zero, Z_soft, Z_stiff, Z_constant, Z_designed, Z1..Z6).
    #[arg(long, default_value = "Z_stiff")]
    profile: String,
    /// Simulated duration, s (default 60; 180 for `all`, as in the paper).
    #[arg(long)]
    duration: Option<f64>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory (created).
    #[arg(long)]
    out: PathBuf,
    /// Virtual teacher for playback; without it a transparent run at the
    /// same speed and seed is recorded first and its average cycle is used.
    #[arg(long)]
    virtual_teacher: Option<PathBuf>,
}

/// Seconds of a run skipped when averaging a virtual teacher: the teacher
/// stands for 2 s, the chain engages at 3 s, the gait settles after that.
pub const SETTLE_S: f64 = 8.0;

/// Runs a scenario into `path` (CSV) and, when given, `mcap` (the recording).
fn write_run(
    config: &Config,
    s: &Scenario,
    path: Option<&Path>,
    mcap: Option<&Path>,
) -> Result<tandem_lockstep::World, String> {
    let mut w = match path {
        Some(path) => {
            let file = std::fs::File::create(path)
                .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            let mut w = std::io::BufWriter::new(file);
            writeln!(w, "{}", csv::header()).map_err(|e| e.to_string())?;
            Some(w)
        }
        None => None,
    };
    let mut rec = match mcap {
        Some(p) => {
            let f = std::fs::File::create(p)
                .map_err(|e| format!("cannot write {}: {e}", p.display()))?;
            let meta = BTreeMap::from([
                ("experiment".to_string(), s.experiment.name().to_string()),
                ("speed_kmh".to_string(), s.speed_kmh.to_string()),
                ("profile".to_string(), s.profile.clone()),
                ("seed".to_string(), s.seed.to_string()),
                ("duration_s".to_string(), s.duration_s.to_string()),
                (
                    "body_mass_kg".to_string(),
                    config.patient.body_mass_kg.to_string(),
                ),
                ("skip_s".to_string(), SETTLE_S.to_string()),
            ]);
            Some(
                tandem_record::SessionWriter::new(std::io::BufWriter::new(f), &meta)
                    .map_err(|e| format!("{}: {e}", p.display()))?,
            )
        }
        None => None,
    };
    let mut io_err = None;
    let world = tandem_lockstep::run(config, s, |row| {
        if io_err.is_none()
            && let Some(w) = w.as_mut()
            && let Err(e) = csv::write_row(w, row)
        {
            io_err = Some(e.to_string());
        }
        if io_err.is_none()
            && let Some(r) = rec.as_mut()
            && let Err(e) = r.write(row)
        {
            io_err = Some(e);
        }
    })?;
    let name = path
        .or(mcap)
        .map(|p| p.display().to_string())
        .unwrap_or_default();
    if let Some(e) = io_err {
        return Err(format!("{name}: {e}"));
    }
    if let Some(mut w) = w {
        w.flush().map_err(|e| format!("{name}: {e}"))?;
    }
    if let (Some(r), Some(p)) = (rec, mcap) {
        r.finish()
            .and_then(|mut b| b.flush().map_err(|e| e.to_string()))
            .map_err(|e| format!("{}: {e}", p.display()))?;
    }
    Ok(world)
}

/// A playback run's virtual teacher: the average of a transparent run at the
/// same speed and seed (paper: "the average of the trajectories recorded by
/// the student while walking in transparent mode").
fn virtual_teacher_from_run(
    config: &Config,
    speed: f64,
    profile: &str,
    seed: u64,
    out: &Path,
) -> Result<tandem_control::selector::VirtualTeacher, String> {
    let base = Scenario {
        experiment: Experiment::Transparency,
        speed_kmh: speed,
        profile: profile.to_string(),
        duration_s: 60.0,
        seed,
        virtual_teacher: None,
    };
    let path = out.join("transparency_for_playback.csv");
    write_run(config, &base, Some(&path), None)?;
    let text = std::fs::read_to_string(&path).map_err(|e| e.to_string())?;
    let vt = virtual_teacher::from_table(&Table::parse(&text)?, SETTLE_S)?;
    let vt_path = out.join("virtual_teacher.csv");
    let mut f = std::fs::File::create(&vt_path).map_err(|e| e.to_string())?;
    tandem_control::virtual_teacher::write(&vt, &mut f).map_err(|e| e.to_string())?;
    Ok(vt)
}

pub fn run(config: &Config, a: &ExperimentArgs) -> Result<(), String> {
    if a.name == "all" {
        return crate::paper::run_all(config, a.duration.unwrap_or(180.0), a.seed, &a.out);
    }
    let duration = a.duration.unwrap_or(60.0);
    let experiment = Experiment::from_name(&a.name).ok_or_else(|| {
        format!(
            "unknown experiment `{}`; choose transparency, playback, coupling, asymmetric, obstacles or all",
            a.name
        )
    })?;
    if !(0.1..=3.0).contains(&a.speed) {
        return Err(format!(
            "--speed {} km/h is outside the simulator's 0.1..3 km/h",
            a.speed
        ));
    }
    if !(duration > 0.0 && duration <= 3600.0) {
        return Err(format!(
            "--duration {duration} s: give 0 < duration <= 3600"
        ));
    }
    config.profile(&a.profile)?;
    std::fs::create_dir_all(&a.out)
        .map_err(|e| format!("cannot create {}: {e}", a.out.display()))?;

    let mut virtual_teacher = None;
    if experiment == Experiment::Playback {
        virtual_teacher = Some(match &a.virtual_teacher {
            Some(p) => {
                let text =
                    std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))?;
                tandem_control::virtual_teacher::read(&text)
                    .map_err(|e| format!("{}: {e}", p.display()))?
            }
            None => virtual_teacher_from_run(config, a.speed, &a.profile, a.seed, &a.out)?,
        });
    }
    let s = Scenario {
        experiment,
        speed_kmh: a.speed,
        profile: a.profile.clone(),
        duration_s: duration,
        seed: a.seed,
        virtual_teacher,
    };
    let path = a.out.join(format!("{}.csv", experiment.name()));
    let mcap = a.out.join(format!("{}.mcap", experiment.name()));
    let world = write_run(config, &s, Some(&path), Some(&mcap))?;
    // A run too short for complete steps is still a run: say so, keep it.
    match crate::analyze::analyze_file(&mcap, &a.out, None, None, config) {
        Ok((m, notes)) => {
            for n in notes.iter().chain(&m.missing) {
                eprintln!("tandem experiment: {n}");
            }
        }
        Err(e) => eprintln!("tandem experiment: {e}"),
    }
    println!(
        "{}: {} s at {} km/h with {}, seed {}: {} cycles, {} safe-state entries -> {}, {}",
        experiment.name(),
        duration,
        a.speed,
        a.profile,
        a.seed,
        world.counters.cycles,
        world.canio().counters.safe_entries,
        mcap.display(),
        a.out.join("report.md").display()
    );
    Ok(())
}

/// One run of `experiment all`: into `out`, analysed there.
pub fn run_one(
    config: &Config,
    s: &Scenario,
    out: &Path,
) -> Result<tandem_analysis::Metrics, String> {
    std::fs::create_dir_all(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let mut s = s.clone();
    if s.experiment == Experiment::Playback && s.virtual_teacher.is_none() {
        s.virtual_teacher = Some(virtual_teacher_from_run(
            config,
            s.speed_kmh,
            &s.profile,
            s.seed,
            out,
        )?);
    }
    let mcap = out.join(format!("{}.mcap", s.experiment.name()));
    write_run(config, &s, None, Some(&mcap))?;
    crate::analyze::analyze_file(&mcap, out, None, None, config).map(|(m, _)| m)
}

/// True when progress should be shown (stderr is a terminal).
pub fn progress_on() -> bool {
    std::io::stderr().is_terminal()
}

#[derive(Args)]
pub struct VirtualTeacherArgs {
    /// A run's CSV (from `tandem experiment transparency`).
    #[arg(long)]
    from: PathBuf,
    /// The virtual teacher file to write.
    #[arg(long)]
    out: PathBuf,
    /// Seconds at the start to skip (standing, settling).
    #[arg(long, default_value_t = SETTLE_S)]
    skip: f64,
}

pub fn make_virtual_teacher(a: &VirtualTeacherArgs) -> Result<(), String> {
    let text =
        std::fs::read_to_string(&a.from).map_err(|e| format!("{}: {e}", a.from.display()))?;
    let table = Table::parse(&text).map_err(|e| format!("{}: {e}", a.from.display()))?;
    let vt = virtual_teacher::from_table(&table, a.skip)
        .map_err(|e| format!("{}: {e}", a.from.display()))?;
    let mut f = std::fs::File::create(&a.out)
        .map_err(|e| format!("cannot write {}: {e}", a.out.display()))?;
    tandem_control::virtual_teacher::write(&vt, &mut f).map_err(|e| e.to_string())?;
    println!(
        "{}: stride {:.3} s -> {}",
        a.from.display(),
        vt.stride_s(),
        a.out.display()
    );
    Ok(())
}
