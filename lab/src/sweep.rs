//! `tandem experiment sweep --profile-k 0,25,50,100,150,200`: the coupling's
//! dose-response. The coupling protocol (live teacher, normal gait, 1.1
//! km/h) with Z(s) of k_low = k, k_high = k/2, f_cut = 1 Hz (the shape of
//! Z_soft and Z_stiff) for each k and seed, on all cores; the per-step ρ
//! per joint against k as mean ± SD over seeds, in `sweep.md`, `sweep.csv`
//! and the figure `fig_sweep_coupling` (.png, .svg).
use std::fmt::Write as _;
use std::path::Path;

use tandem_config::{Config, Profile};
use tandem_lockstep::{Experiment, Scenario};

use crate::experiment::{mean_sd, parallel, run_one};
use crate::figures::{Panel, Series, draw};

/// Treadmill speed of the sweep, km/h (the paper's coupling runs).
pub const SPEED_KMH: f64 = 1.1;

/// The profile of stiffness `k`, Nm/rad.
pub fn profile(k: f64) -> Profile {
    Profile {
        k_low: k,
        k_high: 0.5 * k,
        f_cut_hz: 1.0,
    }
}

pub fn run(
    config: &Config,
    ks: &[f64],
    duration_s: f64,
    seed: u64,
    seeds: u64,
    out: &Path,
) -> Result<(), String> {
    if ks.is_empty() {
        return Err(
            "sweep needs the stiffnesses: give --profile-k, e.g. --profile-k 0,25,50,100,150,200"
                .into(),
        );
    }
    if let Some(k) = ks
        .iter()
        .find(|k| !(k.is_finite() && (0.0..=1000.0).contains(*k)))
    {
        return Err(format!(
            "--profile-k {k}: give stiffnesses in Nm/rad within 0..1000"
        ));
    }
    if !(duration_s > 0.0 && duration_s <= 3600.0) {
        return Err(format!(
            "--duration {duration_s} s: give 0 < duration <= 3600"
        ));
    }
    let mut c = config.clone();
    let name = |k: f64| format!("sweep_k{k}");
    for &k in ks {
        c.profiles.insert(name(k), profile(k));
    }
    std::fs::create_dir_all(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let jobs: Vec<(f64, u64)> = ks
        .iter()
        .flat_map(|&k| (0..seeds).map(move |i| (k, seed + i)))
        .collect();
    let started = std::time::Instant::now();
    let res = parallel(&jobs, |&(k, s)| {
        let sc = Scenario {
            experiment: Experiment::Coupling,
            speed_kmh: SPEED_KMH,
            profile: name(k),
            duration_s,
            seed: s,
            virtual_teacher: None,
        };
        run_one(&c, &sc, &out.join(format!("k{k}_seed{s}")))
    })?;
    let wall = started.elapsed().as_secs_f64();
    let n = seeds as usize;
    // [k][joint] mean, SD; stride ratio per k.
    let mut rho = Vec::new();
    let mut stride = Vec::new();
    for (ki, _) in ks.iter().enumerate() {
        let per = &res[ki * n..(ki + 1) * n];
        let joint = |j: usize| {
            let v: Vec<f64> = per
                .iter()
                .map(|m| m.correlation.map_or(f64::NAN, |c| c[j].mean))
                .collect();
            mean_sd(&v)
        };
        rho.push([joint(0), joint(1), joint(2)]);
        let ratio: Vec<f64> = per
            .iter()
            .map(|m| {
                m.student_stride_s.map_or(f64::NAN, |x| x.mean)
                    / m.teacher_stride_s.map_or(f64::NAN, |x| x.mean)
            })
            .collect();
        stride.push(mean_sd(&ratio));
    }
    let mut csv = String::from("k_low_nm_per_rad,joint,rho_mean,rho_sd,seeds\n");
    let mut md = format!(
        "# Coupling dose-response\n\nThe coupling protocol at {SPEED_KMH} km/h for {duration_s} s with Z(s) of k_low = k, k_high = k/2, f_cut = 1 Hz; per-step ρ of teacher and student joint angle, mean ± SD over {seeds} seed(s) from {seed}; runs in `k<k>_seed<N>/`.\n\n| k_low, Nm/rad | hip ρ | knee ρ | ankle ρ | stride student / teacher |\n|---|---|---|---|---|\n"
    );
    for (ki, k) in ks.iter().enumerate() {
        let r = rho[ki];
        let _ = writeln!(
            md,
            "| {k} | {:.2} ± {:.2} | {:.2} ± {:.2} | {:.2} ± {:.2} | {:.3} ± {:.3} |",
            r[0].0, r[0].1, r[1].0, r[1].1, r[2].0, r[2].1, stride[ki].0, stride[ki].1
        );
        for (j, jn) in tandem_analysis::JOINT_NAMES.iter().enumerate() {
            let _ = writeln!(csv, "{k},{jn},{},{},{seeds}", r[j].0, r[j].1);
        }
    }
    let _ = writeln!(
        md,
        "\n{} runs of {duration_s} s in {wall:.1} s ({:.0}× realtime, recording and analysis included).\n\nFigure: `fig_sweep_coupling` (.png and .svg).",
        jobs.len(),
        jobs.len() as f64 * duration_s / wall
    );
    let series = (0..3)
        .map(|j| Series {
            name: tandem_analysis::JOINT_NAMES[j].to_string(),
            x: ks.to_vec(),
            y: rho.iter().map(|r| r[j].0).collect(),
            band: Some(rho.iter().map(|r| r[j].1).collect()),
            color: j,
            points: ks.len() < 2,
        })
        .collect();
    draw(
        &out.join("fig_sweep_coupling"),
        &[Panel {
            title: format!("coupling at {SPEED_KMH} km/h: per-step ρ (mean ± SD over seeds)"),
            x_label: "k_low, Nm/rad (k_high = k_low/2, f_cut = 1 Hz)".into(),
            y_label: "ρ teacher-student".into(),
            series,
        }],
        1,
    )?;
    for (file, text) in [("sweep.md", md), ("sweep.csv", csv)] {
        let p = out.join(file);
        std::fs::write(&p, text).map_err(|e| format!("cannot write {}: {e}", p.display()))?;
    }
    println!(
        "sweep: {} stiffnesses × {seeds} seeds in {wall:.1} s -> {}",
        ks.len(),
        out.join("sweep.md").display()
    );
    Ok(())
}
