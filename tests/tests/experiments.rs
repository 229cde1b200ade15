//! `tandem experiment` for each of the paper's protocols, run as a user
//! runs it, judged from the files it writes.
use std::path::Path;
use std::time::Duration;

use tandem_e2e::Fixture;

/// The protocols run in simulated time, several tests at once on two
/// cores: a deadline for a hung run, not a timing figure.
const DEADLINE: Duration = Duration::from_secs(600);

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
    let fx = Fixture::with_deadline("exp", DEADLINE);
    let tandem = |args: &[&str]| fx.run("tandem", args);
    let dir = fx.dir();
    let out = dir.to_str().unwrap();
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
    let (header, n) = shape(&dir.join("transparency.csv"));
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

    let vt = dir.join("vt.csv");
    ok(&tandem(&[
        "virtual-teacher",
        "--from",
        dir.join("transparency.csv").to_str().unwrap(),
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
    assert_eq!(shape(&dir.join("playback.csv")).1, 600);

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
        assert_eq!(shape(&dir.join(format!("{name}.csv"))).1, 600, "{name}");
    }
}

#[test]
fn the_same_seed_writes_the_same_bytes() {
    let fx = Fixture::with_deadline("det", DEADLINE);
    let a = fx.dir().join("a");
    let b = fx.dir().join("b");
    for d in [&a, &b] {
        std::fs::create_dir_all(d).unwrap();
        ok(&fx.run(
            "tandem",
            &[
                "experiment",
                "obstacles",
                "--duration",
                "8",
                "--seed",
                "11",
                "--out",
                d.to_str().unwrap(),
            ],
        ));
    }
    let fa = std::fs::read(a.join("obstacles.csv")).unwrap();
    let fb = std::fs::read(b.join("obstacles.csv")).unwrap();
    assert!(fa == fb, "two runs with seed 11 differ");
}

#[test]
fn bad_requests_name_the_problem() {
    let fx = Fixture::with_deadline("exp-bad", DEADLINE);
    let tandem = |args: &[&str]| fx.run("tandem", args);
    let out = fx.dir().to_str().unwrap();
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
    let fx = Fixture::with_deadline("exp-all", DEADLINE);
    let dir = fx.dir();
    ok(&fx.run(
        "tandem",
        &[
            "experiment",
            "all",
            "--duration",
            "20",
            "--out",
            dir.to_str().unwrap(),
        ],
    ));
    for fig in [
        "fig3_bode",
        "fig4_transparency",
        "fig5_impedance",
        "fig6_asymmetry",
        "fig7_obstacles",
    ] {
        for ext in ["png", "svg"] {
            let p = dir.join(format!("{fig}.{ext}"));
            let len = std::fs::metadata(&p).map(|m| m.len()).unwrap_or(0);
            assert!(len > 1000, "{} missing or empty", p.display());
        }
    }
    let table = std::fs::read_to_string(dir.join("table_correlation.csv")).unwrap();
    let rows: Vec<&str> = table.lines().collect();
    assert_eq!(rows.len(), 10, "header + 3 joints × 3 profiles:\n{table}");
    for joint in ["hip", "knee", "ankle"] {
        for profile in ["Z_zero", "Z_soft", "Z_stiff"] {
            let prefix = format!("{joint},{profile},");
            assert!(rows.iter().any(|r| r.starts_with(&prefix)), "{prefix}");
        }
    }
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(report.contains("the paper's correlation table"), "{report}");
    assert!(report.contains("## Where we agree and where we do not"));
    assert!(report.contains("fig3_bode"));
}
