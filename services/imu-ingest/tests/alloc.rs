//! The per-sample body allocates nothing once warm (no system allocation); replay parsing and pacing; calibration gating.
use tandem_contract::sample::{Header, ImuSample, TeacherAngles};
use tandem_contract::topic;
use tandem_imu_ingest::{CalibrationState, ImuSource, Ingest, ReplaySource, SuitSource};
use tandem_ipc::IsolatedIpc;
use tandem_rt::pool::{PoolAllocator, assert_warm_cycles_allocate_nothing};

#[global_allocator]
static A: PoolAllocator = PoolAllocator;

/// Every segment hanging straight down, i.e. the standing posture of
/// DEFAULT_MOUNTS (identity orientation).
fn sample(seq: u64, present: u8) -> ImuSample {
    ImuSample {
        header: Header::new(seq, seq * 5_000_000),
        stamp_ns: seq * 5_000_000,
        seq,
        present,
        reserved: [0; 7],
        quat: [[1.0, 0.0, 0.0, 0.0]; 6],
        gyro_rad_s: [[0.0; 3]; 6],
        accel_m_s2: [[0.0; 3]; 6],
    }
}

#[test]
fn the_sample_body_allocates_nothing_after_warm_up() {
    let ipc = IsolatedIpc::new("imu-alloc").unwrap();
    let mut source = SuitSource {
        sub: ipc.subscriber(&topic::IMU_RAW).unwrap(),
    };
    let raw = ipc.publisher::<ImuSample>(&topic::IMU_RAW).unwrap();
    let out = ipc
        .publisher::<TeacherAngles>(&topic::TEACHER_ANGLES)
        .unwrap();
    let sub = ipc
        .subscriber::<TeacherAngles>(&topic::TEACHER_ANGLES)
        .unwrap();
    let mut ingest = Ingest::new(20, 0.05);
    assert_warm_cycles_allocate_nothing(
        0..200,
        40,
        |k| raw.publish(sample(k, 0x3f)).unwrap(),
        |_| ingest.run_once(&mut source, &out, || 1, |_| {}).0,
        |k, n| {
            assert_eq!(n, 1);
            let t = sub.latest().unwrap();
            assert_eq!(t.seq, k);
            // The sample that completes the calibration was converted before it.
            assert_eq!(
                t.valid == 0,
                k < 20,
                "valid only once calibrated (sample {k})"
            );
        },
    );
    assert_eq!(ingest.calibration(), &CalibrationState::Done);
}

#[test]
fn a_teacher_who_moves_stays_invalid_until_a_standing_calibration_is_accepted() {
    let mut ingest = Ingest::new(10, 0.01);
    let mut refusals = 0;
    let mut status = tandem_contract::sample::Status::empty(2, 0);
    for k in 0..50u64 {
        let mut s = sample(k, 0x3f);
        // Thigh swinging ±0.2 rad about the sagittal axis.
        let a = if k % 2 == 0 { 0.1 } else { -0.1 };
        s.quat[0] = [f64::cos(a), 0.0, f64::sin(a), 0.0];
        let (t, r) = ingest.step(&s);
        refusals += r.is_some() as u32;
        assert!(t.theta_rad.iter().all(|v| v.is_finite()));
        assert_eq!(
            t.valid, 0,
            "never uncalibrated angles marked valid (sample {k})"
        );
    }
    assert!(
        refusals >= 4,
        "each collection of 10 is refused: {refusals}"
    );
    ingest.fill_status(&mut status);
    assert_ne!(
        status.faults & tandem_contract::codes::fault::DEVICE_FAULT,
        0
    );
    // The teacher stands still: the next collection is accepted.
    let mut last = None;
    for k in 50..80u64 {
        last = Some(ingest.step(&sample(k, 0x3f)).0);
    }
    assert_eq!(ingest.calibration(), &CalibrationState::Done);
    assert_eq!(last.unwrap().valid, 0x3f);
    ingest.fill_status(&mut status);
    assert_eq!(status.faults, 0);
}

#[test]
fn replay_rows_play_at_their_times_and_bad_files_are_named() {
    let q = "1,0,0,0,".repeat(6);
    let q = q.trim_end_matches(',');
    let text = format!("t_s,seq,present,...\n10.0,7,63,{q}\n# comment\n10.5,8,62,{q}\n");
    let mut r = ReplaySource::parse(&text).unwrap();
    assert_eq!(r.len(), 2);
    let start = 1_000_000_000;
    let a = r.next(start).unwrap();
    assert_eq!((a.seq, a.present, a.stamp_ns), (7, 63, start));
    assert!(r.next(start + 499_999_999).is_none(), "not yet due");
    let b = r.next(start + 600_000_000).unwrap();
    assert_eq!((b.seq, b.present, b.stamp_ns), (8, 62, start + 500_000_000));
    assert!(r.finished() && r.next(u64::MAX / 2).is_none());

    let short = ReplaySource::parse("0.0,1,63,1,0,0\n").err().unwrap();
    assert!(short.contains("line 1") && short.contains("27"), "{short}");
    let back = ReplaySource::parse(&format!("1.0,1,63,{q}\n0.5,2,63,{q}\n"))
        .err()
        .unwrap();
    assert!(back.contains("line 2"), "{back}");
}
