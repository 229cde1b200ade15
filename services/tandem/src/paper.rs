//! `tandem experiment all`: the paper's five protocols in lockstep, each
//! recorded and analysed in its own directory, and one report that puts our
//! numbers beside the paper's (Results section; the numbers are the paper's,
//! nothing here is tuned to them).
use std::fmt::Write as _;
use std::path::Path;

use tandem_analysis::Metrics;
use tandem_config::Config;
use tandem_lockstep::{Experiment, Scenario};

use crate::experiment::{progress_on, run_one};
use crate::figures::{Panel, Series, draw};

const SPEEDS: [f64; 3] = [0.5, 1.1, 1.5];

/// The paper's transparency, mean ± SD of |interaction torque|, Nm/kg, per
/// speed, hip / knee / ankle (Results, "Transparency").
const PAPER_TRANSPARENCY: [[(f64, f64); 3]; 3] = [
    [(0.03, 0.020), (0.05, 0.022), (0.03, 0.019)],
    [(0.04, 0.025), (0.06, 0.035), (0.05, 0.026)],
    [(0.04, 0.028), (0.07, 0.040), (0.07, 0.047)],
];
/// Z_designed's effective hip stiffness, Nm/rad, and its torque-rate
/// reduction against Z_constant, %, per speed.
const PAPER_DESIGNED_K: [f64; 3] = [69.0, 60.0, 57.0];
const PAPER_RATE_REDUCTION_PCT: [f64; 3] = [12.0, 14.0, 17.0];
/// Hip correlation for Z_zero / Z_soft / Z_stiff at 1.1 km/h.
const PAPER_HIP_R: [&str; 3] = ["≈ 0", "0.41", "0.61"];

struct Run {
    experiment: Experiment,
    speed: f64,
    profile: &'static str,
}

fn runs() -> Vec<Run> {
    let mut v = Vec::new();
    let r = |experiment, speed, profile| Run {
        experiment,
        speed,
        profile,
    };
    for s in SPEEDS {
        v.push(r(Experiment::Transparency, s, "Z_zero"));
    }
    for s in SPEEDS {
        v.push(r(Experiment::Playback, s, "Z_constant"));
        v.push(r(Experiment::Playback, s, "Z_designed"));
    }
    for p in ["Z_zero", "Z_soft", "Z_stiff"] {
        v.push(r(Experiment::Coupling, 1.1, p));
    }
    v.push(r(Experiment::Asymmetric, 0.7, "Z_stiff"));
    v.push(r(Experiment::Obstacles, 0.7, "Z_stiff"));
    v
}

fn dir_name(r: &Run) -> String {
    format!("{}_{}_{}kmh", r.experiment.name(), r.profile, r.speed)
}

pub fn run_all(config: &Config, duration_s: f64, seed: u64, out: &Path) -> Result<(), String> {
    if !(duration_s > 0.0 && duration_s <= 3600.0) {
        return Err(format!(
            "--duration {duration_s} s: give 0 < duration <= 3600"
        ));
    }
    let list = runs();
    for r in &list {
        config.profile(r.profile)?;
    }
    std::fs::create_dir_all(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let tty = progress_on();
    let mut results = Vec::new();
    for (i, r) in list.iter().enumerate() {
        if tty {
            eprint!("\r[{:>2}/{}] {:<40}", i + 1, list.len(), dir_name(r));
        }
        let s = Scenario {
            experiment: r.experiment,
            speed_kmh: r.speed,
            profile: r.profile.to_string(),
            duration_s,
            seed,
            virtual_teacher: None,
        };
        let m = run_one(config, &s, &out.join(dir_name(r)))
            .map_err(|e| format!("{}: {e}", dir_name(r)))?;
        results.push(m);
    }
    if tty {
        eprintln!("\r[{0}/{0}] done{1:<40}", list.len(), "");
    }
    let md = report(
        &list,
        &results,
        duration_s,
        seed,
        config.patient.body_mass_kg,
    );
    figures(&list, &results, out)?;
    let path = out.join("report.md");
    std::fs::write(&path, md).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    println!(
        "{} runs of {duration_s} s -> {}",
        list.len(),
        path.display()
    );
    Ok(())
}

fn find<'a>(
    list: &[Run],
    res: &'a [Metrics],
    e: Experiment,
    speed: f64,
    profile: &str,
) -> &'a Metrics {
    let i = list
        .iter()
        .position(|r| r.experiment == e && r.speed == speed && r.profile == profile)
        .expect("run is in the list");
    &res[i]
}

fn f(x: f64, d: usize) -> String {
    if x.is_finite() {
        format!("{x:.d$}")
    } else {
        "–".into()
    }
}

fn report(list: &[Run], res: &[Metrics], duration_s: f64, seed: u64, mass: f64) -> String {
    let mut s = String::new();
    let mut verdicts: Vec<String> = Vec::new();
    let _ = writeln!(
        s,
        "# The paper's experiments in lockstep simulation\n\n{} runs of {duration_s} s simulated each, seed {seed}, student body mass {mass} kg. \
         Every run is recorded (`<run>/<experiment>.mcap`) and analysed by `tandem analyze` (`<run>/metrics.json`, `<run>/report.md`). \
         The paper's numbers are from one pair of unimpaired people on a real Exo-H3; ours from the simulated student and teacher. \
         Compare trends and magnitudes; nothing was tuned to the paper.\n",
        list.len()
    );

    let _ = writeln!(
        s,
        "## Transparency (τ_des = 0)\n\nMean absolute interaction torque per step (joint torque − gravity torque, as the strain gauges see it), Nm/kg, mean ± SD.\n\n\
         | speed | hip (ours) | hip (paper) | knee (ours) | knee (paper) | ankle (ours) | ankle (paper) |\n|---|---|---|---|---|---|---|"
    );
    let mut tr_means = Vec::new();
    for (si, sp) in SPEEDS.iter().enumerate() {
        let m = find(list, res, Experiment::Transparency, *sp, "Z_zero");
        let mut row = format!("| {sp} km/h |");
        let mut means = [f64::NAN; 3];
        for k in 0..3 {
            let (ours, sd) = m
                .transparency
                .map_or((f64::NAN, f64::NAN), |t| (t[k].mean, t[k].sd));
            means[k] = ours;
            let (pm, psd) = PAPER_TRANSPARENCY[si][k];
            let _ = write!(row, " {} ± {} | {pm:.2} ± {psd:.3} |", f(ours, 3), f(sd, 3));
        }
        tr_means.push(means);
        let _ = writeln!(s, "{row}");
    }
    let all: Vec<f64> = tr_means.iter().flatten().copied().collect();
    let inside = all.iter().filter(|x| (0.015..=0.10).contains(*x)).count();
    verdicts.push(format!(
        "Transparency: {inside} of {} joint/speed means lie within 0.015–0.10 Nm/kg (paper 0.03–0.07); \
         the paper's rise with speed is {} in ours (knee {} → {} Nm/kg).",
        all.len(),
        if tr_means[2][1] > tr_means[0][1] { "reproduced" } else { "not reproduced" },
        f(tr_means[0][1], 3),
        f(tr_means[2][1], 3)
    ));

    let _ = writeln!(
        s,
        "\n## Playback with a virtual teacher\n\nEffective stiffness = least-squares slope of τ_des against θ_e over all samples of complete steps; torque rate and peak torque of the mean gait cycle (hip).\n\n\
         | speed | k hip Z_constant (paper 100) | k hip Z_designed (ours) | (paper) | max rate Z_const / Z_des, Nm/(kg·s) | rate reduction (ours) | (paper) | peak τ Z_const / Z_des, Nm/kg |\n|---|---|---|---|---|---|---|---|"
    );
    let mut kd = Vec::new();
    for (si, sp) in SPEEDS.iter().enumerate() {
        let c = find(list, res, Experiment::Playback, *sp, "Z_constant");
        let d = find(list, res, Experiment::Playback, *sp, "Z_designed");
        let kc = c.effective_stiffness_nm_per_rad.map_or(f64::NAN, |k| k[0]);
        let kdes = d.effective_stiffness_nm_per_rad.map_or(f64::NAN, |k| k[0]);
        let rc = c.max_torque_rate_nm_per_kg_s.map_or(f64::NAN, |k| k[0]);
        let rd = d.max_torque_rate_nm_per_kg_s.map_or(f64::NAN, |k| k[0]);
        let pc = c.peak_torque_nm_per_kg.map_or(f64::NAN, |k| k[0]);
        let pd = d.peak_torque_nm_per_kg.map_or(f64::NAN, |k| k[0]);
        let red = 100.0 * (1.0 - rd / rc);
        kd.push((kc, kdes, red, pc, pd));
        let _ = writeln!(
            s,
            "| {sp} km/h | {} | {} | {} | {} / {} | {} % | {} % | {} / {} |",
            f(kc, 1),
            f(kdes, 1),
            PAPER_DESIGNED_K[si],
            f(rc, 3),
            f(rd, 3),
            f(red, 0),
            PAPER_RATE_REDUCTION_PCT[si],
            f(pc, 3),
            f(pd, 3)
        );
    }
    let kc_ok = kd.iter().all(|x| (x.0 - 100.0).abs() <= 2.0);
    verdicts.push(format!(
        "Z_constant's effective hip stiffness is {} Nm/rad: {} the expected 100 ± 2 %.",
        kd.iter().map(|x| f(x.0, 1)).collect::<Vec<_>>().join(" / "),
        if kc_ok { "within" } else { "outside" }
    ));
    let between = kd.iter().all(|x| x.1 > 50.0 && x.1 < 100.0);
    let falling = kd.windows(2).all(|w| w[1].1 < w[0].1);
    verdicts.push(format!(
        "Z_designed's effective hip stiffness is {} Nm/rad (paper 69 / 60 / 57): {} 50 and 100, {} with speed.",
        kd.iter().map(|x| f(x.1, 1)).collect::<Vec<_>>().join(" / "),
        if between { "between" } else { "not everywhere between" },
        if falling { "falling" } else { "not falling monotonically" }
    ));
    let lower = kd.iter().all(|x| x.2 > 0.0);
    verdicts.push(format!(
        "Z_designed's maximum hip torque rate is {} than Z_constant's at every speed ({} %; paper 12 / 14 / 17 %), \
         at a peak torque ratio Z_designed/Z_constant of {} (the paper reports equal peaks).",
        if lower { "lower" } else { "not always lower" },
        kd.iter().map(|x| f(x.2, 0)).collect::<Vec<_>>().join(" / "),
        kd.iter().map(|x| f(x.4 / x.3, 2)).collect::<Vec<_>>().join(" / ")
    ));

    let _ = writeln!(
        s,
        "\n## Teacher–student coupling at 1.1 km/h\n\nMean ± SD over steps of the per-step Pearson correlation of the teacher's (IMU) and the student's (exoskeleton) joint angle.\n\n\
         | profile | hip (ours) | hip (paper) | knee | ankle |\n|---|---|---|---|---|"
    );
    let mut hip_r = Vec::new();
    for (pi, p) in ["Z_zero", "Z_soft", "Z_stiff"].iter().enumerate() {
        let m = find(list, res, Experiment::Coupling, 1.1, p);
        let c = m.correlation.unwrap_or_default();
        hip_r.push(c[0].mean);
        let _ = writeln!(
            s,
            "| {p} | {} ± {} | {} | {} ± {} | {} ± {} |",
            f(c[0].mean, 2),
            f(c[0].sd, 2),
            PAPER_HIP_R[pi],
            f(c[1].mean, 2),
            f(c[1].sd, 2),
            f(c[2].mean, 2),
            f(c[2].sd, 2)
        );
    }
    verdicts.push(format!(
        "Hip correlation {} from Z_zero to Z_soft to Z_stiff ({}; paper ≈0 / 0.41 / 0.61).",
        if hip_r.windows(2).all(|w| w[1] > w[0]) {
            "rises"
        } else {
            "does not rise monotonically"
        },
        hip_r
            .iter()
            .map(|x| f(*x, 2))
            .collect::<Vec<_>>()
            .join(" / ")
    ));

    let m = find(list, res, Experiment::Asymmetric, 0.7, "Z_stiff");
    let _ = writeln!(
        s,
        "\n## Asymmetric gait (Z_stiff, 0.7 km/h)\n\nLeft − right peak flexion of the mean cycle, deg.\n\n| who | hip | knee | ankle |\n|---|---|---|---|"
    );
    let ta = m.asymmetry_teacher_deg.unwrap_or([f64::NAN; 3]);
    let sa = m.asymmetry_student_deg.unwrap_or([f64::NAN; 3]);
    let _ = writeln!(
        s,
        "| teacher | {} | {} | {} |",
        f(ta[0], 1),
        f(ta[1], 1),
        f(ta[2], 1)
    );
    let _ = writeln!(
        s,
        "| student | {} | {} | {} |",
        f(sa[0], 1),
        f(sa[1], 1),
        f(sa[2], 1)
    );
    let same = (0..3)
        .filter(|&k| ta[k].signum() == sa[k].signum() && ta[k].abs() > 1.0)
        .count();
    verdicts.push(format!(
        "Asymmetry: the student's left − right difference has the teacher's sign at {same} of 3 joints where the teacher's exceeds 1 deg \
         (hip teacher {} / student {} deg).",
        f(ta[0], 1),
        f(sa[0], 1)
    ));

    let m = find(list, res, Experiment::Obstacles, 0.7, "Z_stiff");
    let _ = writeln!(
        s,
        "\n## Obstacles (Z_stiff, 0.7 km/h)\n\nPer-step maximum foot height, m: steps during which the teacher stepped over an obstacle against the others.\n\n\
         | who | leg | obstacle steps | other steps | increase | (paper: increase, right leg, two obstacles) |\n|---|---|---|---|---|---|"
    );
    let mut incr = [[f64::NAN; 2]; 2];
    for (wi, (who, c, paper)) in [
        ("teacher", &m.clearance_teacher, "21 / 20 cm"),
        ("student", &m.clearance_student, "17 / 20 cm"),
    ]
    .into_iter()
    .enumerate()
    {
        if let Some(c) = c {
            for leg in [1, 0] {
                let inc = c[leg].obstacle.mean - c[leg].normal.mean;
                incr[wi][leg] = inc;
                let _ = writeln!(
                    s,
                    "| {who} | {} | {} (n={}) | {} (n={}) | {} | {} |",
                    tandem_analysis::LEG_NAMES[leg],
                    f(c[leg].obstacle.mean, 3),
                    c[leg].obstacle.n,
                    f(c[leg].normal.mean, 3),
                    c[leg].normal.n,
                    f(inc, 3),
                    if leg == 0 { paper } else { "" }
                );
            }
        }
    }
    verdicts.push(format!(
        "Obstacles: on the obstacle steps the teacher's right foot rises {} m more and the student's {} m more \
         ({}; paper teacher +0.21 / +0.20 m, student +0.17 / +0.20 m).",
        f(incr[0][0], 3),
        f(incr[1][0], 3),
        if incr[0][0] > 0.0 && incr[1][0] > 0.0 { "same direction" } else { "not the same direction" }
    ));

    let _ = writeln!(s, "\n## Where we agree and where we do not\n");
    for v in &verdicts {
        let _ = writeln!(s, "- {v}");
    }
    let _ = writeln!(
        s,
        "\nFigures: `fig4_transparency`, `fig5_impedance`, `fig6_asymmetry`, `fig7_obstacles` (.png and .svg); right leg unless named."
    );
    let _ = writeln!(
        s,
        "\nWhy the simulation may differ from the paper: the student is a model (joint springs pulling toward its own gait pattern, \
         a phase that is pulled toward the exoskeleton's, a slow adaptation), not a person who can choose to relax or follow; \
         its cuffs, strain gauges and friction are models with parameters from the literature and the device's data, not identified on the paper's device; \
         the teacher's IMU angles carry the suit's simulated noise and mounting offsets. \
         Obstacle steps are flagged by the teacher's stride, so a student step counts as an obstacle step when it overlaps one. \
         The paper reports one session of one pair; these are single seeded runs."
    );
    s
}

fn gait_x() -> Vec<f64> {
    (0..tandem_analysis::CYCLE_POINTS)
        .map(|k| k as f64)
        .collect()
}

fn cycle_series(name: &str, c: &tandem_analysis::Cycle, scale: f64, color: usize) -> Series {
    Series {
        name: name.to_string(),
        x: gait_x(),
        y: c.mean.iter().map(|v| v * scale).collect(),
        band: Some(c.sd.iter().map(|v| v * scale).collect()),
        color,
        points: false,
    }
}

fn panel(title: String, x: &str, y: &str, series: Vec<Series>) -> Panel {
    Panel {
        title,
        x_label: x.into(),
        y_label: y.into(),
        series,
    }
}

/// Fig. 4–7 of the paper, from our runs.
fn figures(list: &[Run], res: &[Metrics], out: &Path) -> Result<(), String> {
    let deg = 180.0 / std::f64::consts::PI;
    let kinds = ["hip", "knee", "ankle"];
    let mut p4 = Vec::new();
    for sp in SPEEDS {
        let m = find(list, res, Experiment::Transparency, sp, "Z_zero");
        let mut t = Vec::new();
        let mut a = Vec::new();
        for k in 0..3 {
            if let Some(c) = &m.cycles_interaction_nm_per_kg {
                t.push(cycle_series(kinds[k], &c[k], 1.0, k));
            }
            if let Some(c) = &m.cycles_student_rad {
                a.push(cycle_series(kinds[k], &c[k], deg, k));
            }
        }
        p4.push(panel(
            format!("{sp} km/h: interaction torque"),
            "gait cycle, %",
            "Nm/kg",
            t,
        ));
        p4.push(panel(
            format!("{sp} km/h: joint angle"),
            "gait cycle, %",
            "deg",
            a,
        ));
    }
    draw(&out.join("fig4_transparency"), &p4, 2)?;

    let mut p5 = Vec::new();
    for sp in SPEEDS {
        let mut series = Vec::new();
        for (i, prof) in ["Z_constant", "Z_designed"].iter().enumerate() {
            let m = find(list, res, Experiment::Playback, sp, prof);
            if let (Some(td), Some(te)) = (&m.cycles_tau_des_nm, &m.cycles_theta_e_rad) {
                let x: Vec<f64> = te[0].mean.to_vec();
                series.push(Series {
                    name: format!("{prof} mean cycle"),
                    x: x.clone(),
                    y: td[0].mean.to_vec(),
                    band: None,
                    color: i,
                    points: true,
                });
                if let Some(k) = m.effective_stiffness_nm_per_rad {
                    let (lo, hi) = x
                        .iter()
                        .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
                    series.push(Series {
                        name: format!("{prof} fit {:.0} Nm/rad", k[0]),
                        x: vec![lo, hi],
                        y: vec![k[0] * lo, k[0] * hi],
                        band: None,
                        color: i,
                        points: false,
                    });
                }
            }
        }
        p5.push(panel(
            format!("{sp} km/h, hip"),
            "θ_e, rad",
            "τ_des, Nm",
            series,
        ));
    }
    draw(&out.join("fig5_impedance"), &p5, 3)?;

    let m = find(list, res, Experiment::Asymmetric, 0.7, "Z_stiff");
    let mut p6 = Vec::new();
    for k in 0..3 {
        let mut series = Vec::new();
        if let Some(c) = &m.cycles_teacher_rad {
            series.push(cycle_series("teacher left", &c[3 + k], deg, 0));
            series.push(cycle_series("teacher right", &c[k], deg, 1));
        }
        if let Some(c) = &m.cycles_student_rad {
            series.push(cycle_series("student left", &c[3 + k], deg, 2));
            series.push(cycle_series("student right", &c[k], deg, 3));
        }
        p6.push(panel(
            format!("asymmetric gait: {}", kinds[k]),
            "gait cycle, %",
            "deg",
            series,
        ));
    }
    draw(&out.join("fig6_asymmetry"), &p6, 3)?;

    let m = find(list, res, Experiment::Obstacles, 0.7, "Z_stiff");
    let mut series = Vec::new();
    for (i, (who, c)) in [
        ("teacher", &m.clearance_teacher),
        ("student", &m.clearance_student),
    ]
    .into_iter()
    .enumerate()
    {
        if let Some(c) = c {
            for (over, label) in [(false, "step"), (true, "obstacle step")] {
                let st: Vec<&(f64, f64, bool)> =
                    c[0].steps.iter().filter(|s| s.2 == over).collect();
                series.push(Series {
                    name: format!("{who} {label}"),
                    x: st.iter().map(|s| s.0).collect(),
                    y: st.iter().map(|s| s.1 * 100.0).collect(),
                    band: None,
                    color: 2 * i + over as usize,
                    points: true,
                });
            }
        }
    }
    let p7 = [panel(
        "obstacles: right foot clearance per step".into(),
        "time, s",
        "max foot height, cm",
        series,
    )];
    draw(&out.join("fig7_obstacles"), &p7, 1)
}
