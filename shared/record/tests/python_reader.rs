//! An independent reader opens our recordings: the Python `mcap` package
//! (services/controller-py/requirements.txt, installed by scripts/setup.sh).
use std::collections::BTreeMap;
use std::io::Cursor;
use std::process::Command;

use tandem_record::Row;
use tandem_record::{CHANNELS, SessionWriter};

const SCRIPT: &str = r#"
import json, sys
from mcap.reader import make_reader
counts, first = {}, {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    for schema, channel, message in reader.iter_messages():
        assert schema.encoding == "jsonschema", schema.encoding
        assert channel.message_encoding == "json", channel.message_encoding
        json.loads(schema.data)
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        first.setdefault(channel.topic, json.loads(message.data))
    meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
print(json.dumps({"counts": counts, "first": first, "meta": meta,
                  "chunks": len(summary.chunk_indexes),
                  "compression": sorted({c.compression for c in summary.chunk_indexes})}))
"#;

fn row(i: u64) -> Row {
    let f = i as f64;
    let j = |k: f64| -> [f64; 6] { std::array::from_fn(|x| f + k + x as f64 * 0.1) };
    Row {
        t_s: f * 0.01,
        cycle: i,
        theta_act_rad: j(1.0),
        omega_rad_s: j(2.0),
        tau_joint_nm: j(3.0),
        tau_cuff_nm: j(4.0),
        theta_des_rad: j(5.0),
        theta_e_rad: j(6.0),
        tau_des_nm: j(7.0),
        tau_interaction_nm: j(8.0),
        tau_gravity_nm: j(9.0),
        duty_pct: j(10.0),
        gain: 1.0,
        source: 1,
        active: 1,
        stance: 3,
        heel: [0.5, 0.25],
        toe: [0.1, 0.2],
        teacher_imu_rad: j(13.0),
        teacher_true_rad: j(14.0),
        student_rad: j(15.0),
        student_intended_rad: j(16.0),
        student_foot_m: [0.01, 0.02],
        teacher_foot_m: [0.03, 0.04],
        student_phase: [0.1, 0.6],
        teacher_phase: [0.2, 0.7],
        student_heel_strike: 1,
        teacher_heel_strike: 2,
        teacher_obstacle: 0,
        safe: 0,
    }
}

#[test]
fn python_mcap_reads_every_channel() {
    let python = std::env::var("TANDEM_PYTHON").unwrap_or_else(|_| "python3".into());
    let has_mcap = Command::new(&python)
        .args(["-c", "import mcap"])
        .status()
        .is_ok_and(|s| s.success());
    if !has_mcap {
        // Without scripts/setup.sh the package may be absent; with
        // TANDEM_REQUIRE_PY_MCAP set its absence is a failure.
        assert!(
            std::env::var_os("TANDEM_REQUIRE_PY_MCAP").is_none(),
            "{python} has no `mcap` package: run scripts/setup.sh"
        );
        eprintln!("skipped: {python} has no `mcap` package (run scripts/setup.sh)");
        return;
    }
    let meta = BTreeMap::from([("experiment".to_string(), "coupling".to_string())]);
    let mut w = SessionWriter::new(Cursor::new(Vec::new()), &meta).unwrap();
    for i in 0..3000 {
        w.write(&row(i)).unwrap();
    }
    let bytes = w.finish().unwrap().into_inner();
    let path = std::env::temp_dir().join(format!("tandem_record_py_{}.mcap", std::process::id()));
    std::fs::write(&path, &bytes).unwrap();
    let out = Command::new(&python)
        .args(["-c", SCRIPT])
        .arg(&path)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&path);
    assert!(
        out.status.success(),
        "python mcap failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for (topic, _) in CHANNELS {
        assert_eq!(v["counts"][topic], 3000, "{topic}: {v}");
    }
    assert_eq!(v["meta"]["tandem"]["experiment"], "coupling");
    assert_eq!(v["first"]["torque"]["tau_des_nm"]["LA"], 7.5);
    assert_eq!(v["first"]["state"]["heel_pressure"]["left"], 0.25);
    assert!(v["chunks"].as_u64().unwrap() >= 1);
    assert_eq!(v["compression"], serde_json::json!(["zstd"]));
}
