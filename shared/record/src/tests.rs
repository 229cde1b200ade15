use std::io::Cursor;

use super::*;

fn row(i: u64) -> Row {
    let f = i as f64;
    let j = |k: f64| -> JointArray { std::array::from_fn(|x| f * 0.001 + k + x as f64 * 0.01) };
    let p = |k: f64| [f * 0.002 + k, f * 0.003 + k];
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
        gain: 0.5 + f,
        source: 2,
        active: 1,
        stance: (i % 4) as u8,
        heel: p(11.0),
        toe: p(12.0),
        teacher_imu_rad: j(13.0),
        teacher_true_rad: j(14.0),
        student_rad: j(15.0),
        student_intended_rad: j(16.0),
        student_foot_m: p(17.0),
        teacher_foot_m: p(18.0),
        student_phase: p(19.0),
        teacher_phase: p(20.0),
        student_heel_strike: (i % 3) as u8,
        teacher_heel_strike: (i % 2) as u8,
        teacher_obstacle: i.is_multiple_of(5) as u8,
        safe: 0,
    }
}

fn file(n: u64) -> Vec<u8> {
    let meta = BTreeMap::from([("body_mass_kg".to_string(), "70".to_string())]);
    let mut w = SessionWriter::new(Cursor::new(Vec::new()), &meta).unwrap();
    for i in 0..n {
        w.write(&row(i)).unwrap();
    }
    w.finish().unwrap().into_inner()
}

#[test]
fn every_channel_round_trips() {
    let bytes = file(50);
    let d = read(&bytes).unwrap();
    assert!(d.truncated.is_none(), "{:?}", d.truncated);
    assert_eq!(d.metadata["body_mass_kg"], "70");
    assert_eq!(d.topics.len(), CHANNELS.len());
    for &(topic, fields) in CHANNELS {
        let msgs = &d.topics[topic];
        assert_eq!(msgs.len(), 50, "{topic}");
        // Every declared field is in every message, with the declared shape.
        for (_, m) in msgs {
            for &(name, kind) in fields {
                match kind {
                    Kind::Scalar => assert!(m[name].is_number(), "{topic}.{name}"),
                    Kind::Joints => assert!(get_joints(m, name).is_some(), "{topic}.{name}"),
                    Kind::Feet => assert!(get_feet(m, name).is_some(), "{topic}.{name}"),
                }
            }
        }
    }
    let r = row(17);
    let m = &d.topics["student_truth"][17].1;
    assert_eq!(d.topics["student_truth"][17].0, 170_000_000);
    assert_eq!(get_joints(m, "tau_cuff_nm").unwrap(), r.tau_cuff_nm);
    assert_eq!(
        get_feet(&d.topics["teacher"][17].1, "phase").unwrap(),
        r.teacher_phase
    );
    assert_eq!(
        d.topics["reference"][17].1["gain"].as_f64().unwrap(),
        r.gain
    );

    let (rec, notes) = recording(&d);
    assert!(notes.is_empty(), "{notes:?}");
    assert_eq!(rec.t_s.len(), 50);
    assert_eq!(rec.theta_act_rad.as_ref().unwrap()[17], r.theta_act_rad);
    assert_eq!(rec.tau_des_nm.as_ref().unwrap()[17], r.tau_des_nm);
    assert_eq!(rec.theta_e_rad.as_ref().unwrap()[17], r.theta_e_rad);
    assert_eq!(rec.tau_gravity_nm.as_ref().unwrap()[17], r.tau_gravity_nm);
    assert_eq!(rec.teacher_rad.as_ref().unwrap()[17], r.teacher_imu_rad);
    assert_eq!(rec.heel.as_ref().unwrap()[17], r.heel);
    assert_eq!(
        rec.teacher_heel_strike.as_ref().unwrap()[17],
        r.teacher_heel_strike
    );
    assert_eq!(rec.student_foot_m.as_ref().unwrap()[17], r.student_foot_m);
}

#[test]
fn a_cut_file_reads_up_to_the_cut_and_says_so() {
    let bytes = file(20_000);
    let d = read(&bytes[..bytes.len() / 2]).unwrap();
    let why = d.truncated.expect("reported");
    assert!(
        why.contains("cut short") || why.contains("damaged"),
        "{why}"
    );
    let n = d.topics.get("state").map_or(0, |v| v.len());
    assert!(n > 0 && n < 20_000, "{n}");
    assert!(
        read(b"not an mcap file")
            .unwrap_err()
            .contains("not an MCAP")
    );
}

#[test]
fn missing_channels_are_named() {
    let mut d = read(&file(10)).unwrap();
    d.topics.remove("teacher");
    let (rec, notes) = recording(&d);
    assert!(notes.iter().any(|n| n.contains("`teacher`")), "{notes:?}");
    assert!(rec.teacher_rad.is_none() && rec.tau_des_nm.is_some());
    d.topics.remove("state");
    let (rec, notes) = recording(&d);
    assert!(rec.t_s.is_empty() && notes[0].contains("`state`"));
}
