//! `tandem experiment` and `tandem virtual-teacher`: the paper's protocols in
//! lockstep simulation, written as a CSV of every signal at 100 Hz.
use std::io::Write;
use std::path::{Path, PathBuf};

use clap::Args;
use tandem_config::Config;
use tandem_lockstep::csv::{self, Table};
use tandem_lockstep::{Experiment, Scenario, virtual_teacher};

#[derive(Args)]
pub struct ExperimentArgs {
    /// transparency, playback, coupling, asymmetric or obstacles.
    name: String,
    /// Treadmill speed, km/h (the paper: 0.5, 0.7, 1.1, 1.5).
    #[arg(long, default_value_t = 1.1)]
    speed: f64,
    /// Impedance profile from the config (Z_zero, Z_soft, Z_stiff, Z_constant, Z_designed, Z1..Z6).
    #[arg(long, default_value = "Z_stiff")]
    profile: String,
    /// Simulated duration, s.
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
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
const SETTLE_S: f64 = 8.0;

fn write_run(config: &Config, s: &Scenario, path: &Path) -> Result<tandem_lockstep::World, String> {
    let file =
        std::fs::File::create(path).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    let mut w = std::io::BufWriter::new(file);
    writeln!(w, "{}", csv::header()).map_err(|e| e.to_string())?;
    let mut io_err = None;
    let world = tandem_lockstep::run(config, s, |row| {
        if io_err.is_none()
            && let Err(e) = csv::write_row(&mut w, row)
        {
            io_err = Some(e);
        }
    })?;
    if let Some(e) = io_err {
        return Err(format!("{}: {e}", path.display()));
    }
    w.flush().map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(world)
}

pub fn run(config: &Config, a: &ExperimentArgs) -> Result<(), String> {
    let experiment = Experiment::from_name(&a.name).ok_or_else(|| {
        format!(
            "unknown experiment `{}`; choose transparency, playback, coupling, asymmetric or obstacles",
            a.name
        )
    })?;
    if !(0.1..=3.0).contains(&a.speed) {
        return Err(format!(
            "--speed {} km/h is outside the simulator's 0.1..3 km/h",
            a.speed
        ));
    }
    if !(a.duration > 0.0 && a.duration <= 3600.0) {
        return Err(format!(
            "--duration {} s: give 0 < duration <= 3600",
            a.duration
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
                virtual_teacher::read(&text).map_err(|e| format!("{}: {e}", p.display()))?
            }
            None => {
                let base = Scenario {
                    experiment: Experiment::Transparency,
                    speed_kmh: a.speed,
                    profile: a.profile.clone(),
                    duration_s: 60.0,
                    seed: a.seed,
                    virtual_teacher: None,
                };
                let path = a.out.join("transparency_for_playback.csv");
                write_run(config, &base, &path)?;
                let text = std::fs::read_to_string(&path).map_err(|e| e.to_string())?;
                let vt = virtual_teacher::from_table(&Table::parse(&text)?, SETTLE_S)?;
                let vt_path = a.out.join("virtual_teacher.csv");
                let mut f = std::fs::File::create(&vt_path).map_err(|e| e.to_string())?;
                virtual_teacher::write(&vt, &mut f).map_err(|e| e.to_string())?;
                vt
            }
        });
    }
    let s = Scenario {
        experiment,
        speed_kmh: a.speed,
        profile: a.profile.clone(),
        duration_s: a.duration,
        seed: a.seed,
        virtual_teacher,
    };
    let path = a.out.join(format!("{}.csv", experiment.name()));
    let world = write_run(config, &s, &path)?;
    println!(
        "{}: {} s at {} km/h with {}, seed {}: {} cycles, {} safe-state entries -> {}",
        experiment.name(),
        a.duration,
        a.speed,
        a.profile,
        a.seed,
        world.counters.cycles,
        world.canio().counters.safe_entries,
        path.display()
    );
    Ok(())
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
    virtual_teacher::write(&vt, &mut f).map_err(|e| e.to_string())?;
    println!(
        "{}: stride {:.3} s -> {}",
        a.from.display(),
        vt.stride_s(),
        a.out.display()
    );
    Ok(())
}
