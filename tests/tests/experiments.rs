//! `tandem experiment` for each of the paper's protocols, run as a user
//! runs it, judged from the files it writes.
use std::path::Path;
use std::process::Command;

use tandem_e2e::{TempDir, bin_path};

fn tandem(args: &[&str]) -> std::process::Output {
    Command::new(bin_path("tandem"))
        .args(args)
        .output()
        .expect("run tandem")
}

fn ok(o: &std::process::Output) {
    assert!(
        o.status.success(),
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// (header, number of data rows) of a run's CSV.
fn shape(path: &Path) -> (String, usize) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().to_string();
    let width = header.split(',').count();
    let mut n = 0;
    for l in lines {
        assert_eq!(l.split(',').count(), width, "row width");
        n += 1;
    }
    (header, n)
}

#[test]
fn all_five_protocols_run_and_write_every_signal_at_100_hz() {
    let dir = TempDir::new("exp");
    let out = dir.0.to_str().unwrap();
    ok(&tandem(&[
        "experiment",
        "transparency",
        "--speed",
        "1.1",
        "--duration",
        "20",
        "--seed",
        "3",
        "--out",
        out,
    ]));
    let (header, n) = shape(&dir.0.join("transparency.csv"));
    assert_eq!(n, 2000);
    for col in [
        "t_s",
        "theta_act_rad_RH",
        "tau_cuff_nm_LA",
        "duty_pct_RK",
        "teacher_imu_rad_LH",
        "heel_r",
    ] {
        assert!(header.split(',').any(|c| c == col), "{col} missing");
    }

    let vt = dir.0.join("vt.csv");
    ok(&tandem(&[
        "virtual-teacher",
        "--from",
        dir.0.join("transparency.csv").to_str().unwrap(),
        "--out",
        vt.to_str().unwrap(),
        "--skip",
        "4",
    ]));
    let text = std::fs::read_to_string(&vt).unwrap();
    assert!(text.starts_with("# tandem virtual teacher v1"));
    assert_eq!(
        text.lines().filter(|l| !l.starts_with('#')).count(),
        102,
        "header + 101 points"
    );

    ok(&tandem(&[
        "experiment",
        "playback",
        "--speed",
        "1.1",
        "--profile",
        "Z_designed",
        "--duration",
        "6",
        "--virtual-teacher",
        vt.to_str().unwrap(),
        "--out",
        out,
    ]));
    assert_eq!(shape(&dir.0.join("playback.csv")).1, 600);

    for (name, profile) in [
        ("coupling", "Z_soft"),
        ("asymmetric", "Z_stiff"),
        ("obstacles", "Z_stiff"),
    ] {
        ok(&tandem(&[
            "experiment",
            name,
            "--speed",
            "0.7",
            "--profile",
            profile,
            "--duration",
            "6",
            "--out",
            out,
        ]));
        assert_eq!(shape(&dir.0.join(format!("{name}.csv"))).1, 600, "{name}");
    }
}

#[test]
fn the_same_seed_writes_the_same_bytes() {
    let a = TempDir::new("det-a");
    let b = TempDir::new("det-b");
    for d in [&a, &b] {
        ok(&tandem(&[
            "experiment",
            "obstacles",
            "--duration",
            "8",
            "--seed",
            "11",
            "--out",
            d.0.to_str().unwrap(),
        ]));
    }
    let fa = std::fs::read(a.0.join("obstacles.csv")).unwrap();
    let fb = std::fs::read(b.0.join("obstacles.csv")).unwrap();
    assert!(fa == fb, "two runs with seed 11 differ");
}

#[test]
fn bad_requests_name_the_problem() {
    let dir = TempDir::new("exp-bad");
    let out = dir.0.to_str().unwrap();
    let o = tandem(&["experiment", "marathon", "--out", out]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("choose transparency, playback"));
    let o = tandem(&["experiment", "coupling", "--speed", "9", "--out", out]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("0.1..3 km/h"));
    let o = tandem(&[
        "experiment",
        "coupling",
        "--profile",
        "Z_huge",
        "--out",
        out,
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown impedance profile"));
}

#[test]
fn experiment_all_writes_every_figure_the_correlation_table_and_the_verdicts() {
    let dir = TempDir::new("exp-all");
    ok(&tandem(&[
        "experiment",
        "all",
        "--duration",
        "20",
        "--out",
        dir.0.to_str().unwrap(),
    ]));
    for fig in [
        "fig3_bode",
        "fig4_transparency",
        "fig5_impedance",
        "fig6_asymmetry",
        "fig7_obstacles",
    ] {
        for ext in ["png", "svg"] {
            let p = dir.0.join(format!("{fig}.{ext}"));
            let len = std::fs::metadata(&p).map(|m| m.len()).unwrap_or(0);
            assert!(len > 1000, "{} missing or empty", p.display());
        }
    }
    let table = std::fs::read_to_string(dir.0.join("table_correlation.csv")).unwrap();
    let rows: Vec<&str> = table.lines().collect();
    assert_eq!(rows.len(), 10, "header + 3 joints × 3 profiles:\n{table}");
    for joint in ["hip", "knee", "ankle"] {
        for profile in ["Z_zero", "Z_soft", "Z_stiff"] {
            let prefix = format!("{joint},{profile},");
            assert!(rows.iter().any(|r| r.starts_with(&prefix)), "{prefix}");
        }
    }
    let report = std::fs::read_to_string(dir.0.join("report.md")).unwrap();
    assert!(report.contains("the paper's correlation table"), "{report}");
    assert!(report.contains("## Where we agree and where we do not"));
    assert!(report.contains("fig3_bode"));
}
