//! The transport bench (bench/src/bin/teacher_transport.rs), briefly, on
//! the simulated suit's path and UDP: it starts the real imu-bridge and
//! imu-ingest, agrees on the sequence with them, sends 3 s of samples at
//! 200 Hz and writes its table and JSON. Judged by counts and structure
//! only (timing on a shared machine is not a test's to judge).
use std::time::Duration;

use tandem_e2e::Fixture;

#[test]
fn the_transport_bench_measures_the_sim_path_and_udp() {
    let fx = Fixture::with_deadline("tt-smoke", Duration::from_secs(90));
    let out = fx.dir().join("out");
    let run = fx.run(
        "teacher_transport",
        &[
            "--duration",
            "3",
            "--only",
            "udp,sim",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    let text = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(text.contains("| sim path"), "{text}");
    assert!(text.contains("| udp"), "{text}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("teacher_transport.json")).unwrap())
            .unwrap();
    let rows = json["rows"].as_array().unwrap();
    let names: Vec<&str> = rows
        .iter()
        .map(|r| r["transport"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["sim", "udp"], "in the bench's order");
    for r in rows {
        let n = |k: &str| r[k].as_u64().unwrap_or_else(|| panic!("{k} in {r}"));
        assert_eq!(r["ran"], true, "{r}");
        // Every one of the 3 s × 200 Hz periods is sent or skipped.
        assert_eq!(n("sent") + n("skipped_periods"), 600, "{r}");
        assert_eq!(n("received") + n("lost"), n("sent"), "{r}");
        assert!(n("received") > 0, "{r}");
        assert_eq!(
            r["latency_us"]["count"].as_u64(),
            Some(n("received")),
            "{r}"
        );
        // The standing calibration was accepted during the 2 s of standing.
        assert!(n("valid") > 0, "{r}");
        let name = r["transport"].as_str().unwrap();
        assert!(out.join(format!("teacher_{name}.hgrm")).exists());
    }
    assert!(out.join("teacher_transport.md").exists());
}
