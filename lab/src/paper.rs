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
/// The paper's correlation table: mean ± SD per-step correlation, rows hip /
/// knee / ankle, columns Z_zero / Z_soft / Z_stiff, at 1.1 km/h.
const PAPER_R: [[(f64, f64); 3]; 3] = [
    [(-0.00, 0.556), (0.41, 0.243), (0.61, 0.158)],
    [(-0.01, 0.362), (0.25, 0.234), (0.28, 0.224)],
    [(0.00, 0.3), (0.35, 0.221), (0.24, 0.298)],
];
const COUPLING: [&str; 3] = ["Z_zero", "Z_soft", "Z_stiff"];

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

/// Seconds of each run the analysis leaves out.
const SKIP_S: f64 = crate::experiment::SETTLE_S;

/// The frequency, Hz, at which Re Z(f) of the discrete profile equals `k`
/// (bisection on a log axis between 0.001 Hz and 95 % of Nyquist; Re Z of
/// a low-pass blend falls monotonically from k_low to k_high); NaN when `k`
/// lies outside that range.
fn re_z_frequency(p: tandem_control::impedance::ImpedanceParams, k: f64) -> f64 {
    let dt = tandem_control::DT_CONTROL_S;
    let re = |f: f64| {
        let (mag, deg) = tandem_control::impedance::discrete_response(p, f, dt);
        mag * deg.to_radians().cos()
    };
    let (mut lo, mut hi) = (1e-3f64.ln(), (0.95 * 0.5 / dt).ln());
    if !(re(lo.exp()) >= k && k >= re(hi.exp())) {
        return f64::NAN;
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if re(mid.exp()) > k {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    (0.5 * (lo + hi)).exp()
}

/// The correlation table as CSV: joint, profile, ours mean and SD, the paper's.
fn correlation_csv(list: &[Run], res: &[Metrics]) -> String {
    let mut s = String::from("joint,profile,r_mean,r_sd,steps,paper_r_mean,paper_r_sd\n");
    for (k, name) in tandem_analysis::JOINT_NAMES.iter().enumerate() {
        for (pi, p) in COUPLING.iter().enumerate() {
            let m = find(list, res, Experiment::Coupling, 1.1, p);
            let c = m.correlation.unwrap_or_default();
            let _ = writeln!(
                s,
                "{name},{p},{},{},{},{},{}",
                c[k].mean, c[k].sd, c[k].n, PAPER_R[k][pi].0, PAPER_R[k][pi].1
            );
        }
    }
    s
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
    let md = report(config, &list, &results, duration_s, seed);
    figures(config, &list, &results, out)?;
    let table = correlation_csv(&list, &results);
    let tpath = out.join("table_correlation.csv");
    std::fs::write(&tpath, table).map_err(|e| format!("cannot write {}: {e}", tpath.display()))?;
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

fn report(config: &Config, list: &[Run], res: &[Metrics], duration_s: f64, seed: u64) -> String {
    let mass = config.patient.body_mass_kg;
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

    let ratios: Vec<f64> = tr_means
        .iter()
        .enumerate()
        .flat_map(|(si, m)| (0..3).map(move |k| PAPER_TRANSPARENCY[si][k].0 / m[k]))
        .filter(|r| r.is_finite())
        .collect();
    let (rmin, rmax) = ratios
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &r| (a.min(r), b.max(r)));
    if !ratios.is_empty() && rmin > 1.2 {
        verdicts.push(format!(
            "Disagreement: our transparency torques are {}–{} times lower than the paper's at every joint and speed. \
             In the model the gear friction and the reflected rotor inertia sit upstream of the strain gauge and the torque PD closes around the gauge, \
             so what the gauge still sees is the PD's tracking error against the limb's motion, which grows with speed as the paper's does; \
             the real device adds what the model lacks (cuff slack and misalignment, gauge noise and offsets, unmodelled friction).",
            f(rmin, 1),
            f(rmax, 1)
        ));
    }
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
    // Why Z_designed's slope differs from the paper's: the least-squares
    // slope of τ against θ_e is Re Z weighted by θ_e's power spectrum, so
    // each slope names the frequency where Re Z_designed equals it.
    if let Ok(z) = config.profile("Z_designed") {
        let zp = tandem_control::impedance::ImpedanceParams {
            k_low_nm_per_rad: z.k_low,
            k_high_nm_per_rad: z.k_high,
            f_cut_hz: z.f_cut_hz,
        };
        let mut parts = Vec::new();
        for (si, sp) in SPEEDS.iter().enumerate() {
            let d = find(list, res, Experiment::Playback, *sp, "Z_designed");
            let stride = d.student_stride_s.map_or(f64::NAN, |x| x.mean);
            if (kd[si].1 - PAPER_DESIGNED_K[si]).abs() > 0.1 * PAPER_DESIGNED_K[si] {
                parts.push(format!(
                    "at {sp} km/h ours {} Nm/rad is Re Z_designed at {} Hz, the paper's {} at {} Hz; the stride is {} Hz (|Z| there {} Nm/rad)",
                    f(kd[si].1, 1),
                    f(re_z_frequency(zp, kd[si].1), 2),
                    PAPER_DESIGNED_K[si],
                    f(re_z_frequency(zp, PAPER_DESIGNED_K[si]), 2),
                    f(1.0 / stride, 2),
                    f(
                        tandem_control::impedance::discrete_response(
                            zp,
                            1.0 / stride,
                            tandem_control::DT_CONTROL_S
                        )
                        .0,
                        1
                    )
                ));
            }
        }
        if !parts.is_empty() {
            verdicts.push(format!(
                "Disagreement: Z_designed's effective stiffness is higher than the paper's. The slope of τ_des against θ_e weighs Re Z_designed \
                 (from {} Nm/rad at low frequency to {} above f_cut = {} Hz) by θ_e's power spectrum: {}. \
                 So the simulated θ_e holds its power near the stride frequency and its first harmonics, while the paper's slope needs θ_e power \
                 around or above f_cut: the real teacher–student differences held faster components than the simulated teacher's smooth gait against the simulated student's.",
                z.k_low,
                z.k_high,
                z.f_cut_hz,
                parts.join("; ")
            ));
        }
    }
    let lower = kd.iter().all(|x| x.2 > 0.0);
    verdicts.push(format!(
        "Z_designed's maximum hip torque rate is {} than Z_constant's at every speed ({} %; paper 12 / 14 / 17 %), \
         at a peak torque ratio Z_designed/Z_constant of {} (the paper reports equal peaks).",
        if lower { "lower" } else { "not always lower" },
        kd.iter().map(|x| f(x.2, 0)).collect::<Vec<_>>().join(" / "),
        kd.iter().map(|x| f(x.4 / x.3, 2)).collect::<Vec<_>>().join(" / ")
    ));
    // The paper compares at equal peak torque: the rate per unit of peak torque.
    let per_peak: Vec<f64> = kd
        .iter()
        .enumerate()
        .map(|(si, x)| {
            let c = find(list, res, Experiment::Playback, SPEEDS[si], "Z_constant");
            let d = find(list, res, Experiment::Playback, SPEEDS[si], "Z_designed");
            let rc = c.max_torque_rate_nm_per_kg_s.map_or(f64::NAN, |k| k[0]);
            let rd = d.max_torque_rate_nm_per_kg_s.map_or(f64::NAN, |k| k[0]);
            100.0 * (1.0 - (rd / x.4) / (rc / x.3))
        })
        .collect();
    if kd.iter().any(|x| (x.4 / x.3 - 1.0).abs() > 0.05) {
        verdicts.push(format!(
            "Disagreement: the peaks are not equal here (the paper compares at equal peak torque), so part of our rate reduction is the lower peak; \
             per unit of peak torque Z_designed's maximum rate is {} % lower (paper 12 / 14 / 17 %).",
            per_peak.iter().map(|x| f(*x, 0)).collect::<Vec<_>>().join(" / ")
        ));
    }

    let _ = writeln!(
        s,
        "\n## Teacher–student coupling at 1.1 km/h (the paper's correlation table)\n\nMean ± SD over steps of the per-step Pearson correlation of the teacher's (IMU) and the student's (exoskeleton) joint angle; also in `table_correlation.csv`.\n\n\
         | ρ | Z_zero (ours) | No Int. (paper) | Z_soft (ours) | Soft Int. (paper) | Z_stiff (ours) | Stiff Int. (paper) |\n|---|---|---|---|---|---|---|"
    );
    let cm: Vec<&Metrics> = COUPLING
        .iter()
        .map(|p| find(list, res, Experiment::Coupling, 1.1, p))
        .collect();
    for (k, name) in tandem_analysis::JOINT_NAMES.iter().enumerate() {
        let mut row = format!("| {name} |");
        for (pi, m) in cm.iter().enumerate() {
            let c = m.correlation.unwrap_or_default();
            let (pm, psd) = PAPER_R[k][pi];
            let _ = write!(
                row,
                " {} ± {} | {pm:.2} ± {psd:.3} |",
                f(c[k].mean, 2),
                f(c[k].sd, 2)
            );
        }
        let _ = writeln!(s, "{row}");
    }
    let stride = |m: &Metrics| {
        (
            m.student_stride_s.map_or(f64::NAN, |x| x.mean),
            m.teacher_stride_s.map_or(f64::NAN, |x| x.mean),
        )
    };
    let guard = |m: &Metrics| m.guard_limited_fraction.map_or(f64::NAN, |g| g[0]);
    let mut row_s = "| stride student / teacher, s |".to_string();
    let mut row_g = "| hip samples the wecc guard held τ_des back |".to_string();
    for m in &cm {
        let (a, b) = stride(m);
        let _ = write!(row_s, " {} / {} | |", f(a, 2), f(b, 2));
        let _ = write!(row_g, " {} % | |", f(100.0 * guard(m), 1));
    }
    let _ = writeln!(s, "{row_s}\n{row_g}");
    let hip_r: Vec<f64> = cm
        .iter()
        .map(|m| m.correlation.map_or(f64::NAN, |c| c[0].mean))
        .collect();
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
    // Z_zero: the two gaits are not coupled, so the per-step correlation
    // follows their relative phase, which drifts by one stride per beat.
    let (ts, tt) = stride(cm[0]);
    let beat_s = 1.0 / (1.0 / ts - 1.0 / tt).abs();
    let observed_s = duration_s - SKIP_S;
    if hip_r[0].abs() > 0.2 {
        verdicts.push(format!(
            "Disagreement: Z_zero's hip correlation is {} where the paper finds ≈0. Why, from the numbers: uncoupled, the student strides in {} s and the teacher in {} s, \
             so their relative phase drifts through one full stride every {} s; the {} s analysed cover {} of that drift, \
             so the per-step correlations do not average out as over the paper's many beats (its SD 0.556 shows the same spread).",
            f(hip_r[0], 2),
            f(ts, 2),
            f(tt, 2),
            f(beat_s, 0),
            f(observed_s, 0),
            if observed_s < beat_s { "less than one beat".to_string() } else { format!("{} beats", f(observed_s / beat_s, 1)) }
        ));
    }
    if hip_r[2] <= hip_r[1] {
        let (gs, gt) = (guard(cm[1]), guard(cm[2]));
        let ((ss, st), (ks, kt)) = (stride(cm[1]), stride(cm[2]));
        let mut why = Vec::new();
        // Within 2 % of the teacher's stride: the gaits are entrained.
        let locked = |a: f64, b: f64| (a - b).abs() <= 0.02 * b;
        let sd = |m: &Metrics| m.correlation.map_or(f64::NAN, |c| c[0].sd);
        if locked(ss, st) && locked(ks, kt) {
            why.push(format!(
                "both profiles lock the student's stride to the teacher's (soft {} / {} s, stiff {} / {} s), \
                 so synchronization, the paper's explanation of the rise, is already complete with Z_soft and cannot add more; \
                 the difference lies within the steps, where Z_stiff's per-step correlation is also more variable (SD {} against {})",
                f(ss, 2),
                f(st, 2),
                f(ks, 2),
                f(kt, 2),
                f(sd(cm[2]), 2),
                f(sd(cm[1]), 2)
            ));
        } else {
            why.push(format!(
                "the strides are not both entrained (student / teacher stride: soft {} / {} s, stiff {} / {} s)",
                f(ss, 2),
                f(st, 2),
                f(ks, 2),
                f(kt, 2)
            ));
        }
        why.push(format!(
            "the wecc guard (|dτ/dt| ≤ {} Nm/s, |τ| ≤ {} Nm at the hip) held Z_stiff's hip torque back in {} % of samples against {} % for Z_soft, {}",
            config.safety.max_torque_rate_nm_per_s,
            config.safety.max_interaction_torque_nm.hip,
            f(100.0 * gt, 1),
            f(100.0 * gs, 1),
            if gt > gs + 0.02 {
                "so part of the extra stiffness was never rendered"
            } else {
                "too rarely to explain it"
            }
        ));
        why.push(
            "what within the step differs (e.g. the simulated student's joint springs resisting a stronger pull, \
             the teacher's IMU noise rendered twice as stiffly) is not measured here"
                .to_string(),
        );
        verdicts.push(format!(
            "Disagreement: Z_stiff's hip correlation ({}) is not above Z_soft's ({}), the paper's order is soft < stiff. What the numbers show: {}.",
            f(hip_r[2], 2),
            f(hip_r[1], 2),
            why.join("; ")
        ));
    }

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
         Heights from the forward kinematics of the recorded joint angles (the teacher's from the IMU angles); the last column is the same \
         measured on the simulator's own foot height, as a check on the kinematics.\n\n\
         | who | leg | obstacle steps | other steps | increase | (paper: increase, right leg, two obstacles) | increase, simulator's foot height |\n|---|---|---|---|---|---|---|"
    );
    let mut incr = [[f64::NAN; 2]; 2];
    let mut incr_sim = [[f64::NAN; 2]; 2];
    for (wi, (who, c, c_sim, paper)) in [
        (
            "teacher",
            &m.clearance_teacher,
            &m.clearance_teacher_recorded,
            "21 / 20 cm",
        ),
        (
            "student",
            &m.clearance_student,
            &m.clearance_student_recorded,
            "17 / 20 cm",
        ),
    ]
    .into_iter()
    .enumerate()
    {
        if let Some(c) = c {
            for leg in [1, 0] {
                let inc = c[leg].obstacle.mean - c[leg].normal.mean;
                incr[wi][leg] = inc;
                let inc_sim = c_sim
                    .as_ref()
                    .map_or(f64::NAN, |c| c[leg].obstacle.mean - c[leg].normal.mean);
                incr_sim[wi][leg] = inc_sim;
                let _ = writeln!(
                    s,
                    "| {who} | {} | {} (n={}) | {} (n={}) | {} | {} | {} |",
                    tandem_analysis::LEG_NAMES[leg],
                    f(c[leg].obstacle.mean, 3),
                    c[leg].obstacle.n,
                    f(c[leg].normal.mean, 3),
                    c[leg].normal.n,
                    f(inc, 3),
                    if leg == 0 { paper } else { "" },
                    f(inc_sim, 3)
                );
            }
        }
    }
    let gaps: Vec<f64> = (0..2)
        .flat_map(|w| (0..2).map(move |l| (w, l)))
        .map(|(w, l)| (incr[w][l] - incr_sim[w][l]).abs())
        .filter(|g| g.is_finite())
        .collect();
    if !gaps.is_empty() {
        let worst = gaps.iter().cloned().fold(0.0, f64::max);
        verdicts.push(format!(
            "Check: the clearance increases from the joint angles' forward kinematics {} the simulator's own foot heights (largest difference {} m); \
             the kinematics sees only the sagittal angles (the teacher's from the IMUs, trunk assumed vertical) and takes the lower foot as the ground.",
            if worst <= 0.03 { "agree with" } else { "differ from" },
            f(worst, 3)
        ));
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
        "\nFigures: `fig3_bode`, `fig4_transparency`, `fig5_impedance`, `fig6_asymmetry`, `fig7_obstacles` (.png and .svg); right leg unless named."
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

/// Fig. 3 (the Bode family Z1..Z6 of the config, drawn by `tandem bode`'s
/// code) and Fig. 4–7 of the paper, from our runs; PNG and SVG each.
fn figures(config: &Config, list: &[Run], res: &[Metrics], out: &Path) -> Result<(), String> {
    let mut curves = Vec::new();
    for i in 1..=6 {
        let name = format!("Z{i}");
        let p = config.profile(&name)?;
        curves.push(crate::bode::BodeCurve {
            name,
            params: tandem_control::impedance::ImpedanceParams {
                k_low_nm_per_rad: p.k_low,
                k_high_nm_per_rad: p.k_high,
                f_cut_hz: p.f_cut_hz,
            },
        });
    }
    let dt = tandem_control::DT_CONTROL_S;
    let rows = crate::bode::bode_rows(&curves, &crate::bode::default_frequencies(dt), dt);
    crate::bode::plot_png(&curves, &rows, &out.join("fig3_bode.png"))?;
    crate::bode::plot_svg(&curves, &rows, &out.join("fig3_bode.svg"))?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_control::impedance::{ImpedanceParams, discrete_response};

    #[test]
    fn re_z_frequency_inverts_the_real_part_of_the_profile() {
        let p = ImpedanceParams {
            k_low_nm_per_rad: 100.0,
            k_high_nm_per_rad: 50.0,
            f_cut_hz: 1.0,
        };
        // Continuous Re Z = k_high + (k_low − k_high)/(1 + (f/f_cut)²): 75 at f_cut.
        let f75 = re_z_frequency(p, 75.0);
        assert!((f75 - 1.0).abs() < 0.05, "{f75}");
        for k in [95.0, 80.0, 60.0, 52.0] {
            let fk = re_z_frequency(p, k);
            let (mag, deg) = discrete_response(p, fk, tandem_control::DT_CONTROL_S);
            assert!(
                (mag * deg.to_radians().cos() - k).abs() < 1e-6,
                "{k} at {fk}"
            );
        }
        // Stiffer than k_low or softer than Re Z at Nyquist: no such frequency.
        assert!(re_z_frequency(p, 120.0).is_nan());
        assert!(re_z_frequency(p, 10.0).is_nan());
    }
}
