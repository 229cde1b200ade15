//! `tandem analyze` on real, cut, step-less and foreign files, judged from
//! its exit code, stderr and the files it writes.
use std::path::PathBuf;
use std::process::{Command, Output};
use std::time::Duration;

use tandem_e2e::Fixture;

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn analyze_handles_good_cut_stepless_and_foreign_files() {
    // Two simulated experiments and four analyses: a deadline for a hung
    // run, not a timing figure.
    let fx = Fixture::with_deadline("analyze", Duration::from_secs(600));
    let tandem = |args: &[&str]| -> Output {
        fx.output(Command::new(env!("CARGO_BIN_EXE_tandem")).args(args))
    };
    let d = fx.dir().to_path_buf();
    let s = |p: &PathBuf| p.to_str().unwrap().to_string();
    let run = d.join("run");
    let o = tandem(&[
        "experiment",
        "coupling",
        "--duration",
        "30",
        "--out",
        &s(&run),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rec = run.join("coupling.mcap");

    // A whole recording: every metric key, correlation computed.
    let out = d.join("good");
    let o = tandem(&["analyze", &s(&rec), "--out", &s(&out), "--body-mass", "80"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    for key in [
        "transparency",
        "effective_stiffness_nm_per_rad",
        "max_torque_rate_nm_per_kg_s",
        "correlation",
        "asymmetry_deg",
        "foot_clearance_m",
    ] {
        assert!(m.get(key).is_some(), "{key} missing");
    }
    let r = m["correlation"]["hip"]["mean"].as_f64().unwrap();
    assert!((-1.0..=1.0).contains(&r));
    assert!(
        std::fs::read_to_string(out.join("report.md"))
            .unwrap()
            .contains("Body mass 80 kg")
    );

    // Cut in half: still analysed, and said.
    let bytes = std::fs::read(&rec).unwrap();
    let cut = d.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let o = tandem(&["analyze", &s(&cut), "--out", &s(&d.join("cut"))]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("cut short") || stderr(&o).contains("damaged"),
        "{}",
        stderr(&o)
    );

    // Too short for a complete step: nothing computed, said, non-zero exit.
    let short = d.join("short");
    let o = tandem(&[
        "experiment",
        "coupling",
        "--duration",
        "4",
        "--out",
        &s(&short),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = tandem(&[
        "analyze",
        &s(&short.join("coupling.mcap")),
        "--out",
        &s(&d.join("s")),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("no complete step"), "{}", stderr(&o));

    // Not a recording at all.
    let foreign = d.join("x.mcap");
    std::fs::write(&foreign, "t_s,theta\n0,1\n").unwrap();
    let o = tandem(&["analyze", &s(&foreign), "--out", &s(&d.join("x"))]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("not an MCAP"), "{}", stderr(&o));
}
