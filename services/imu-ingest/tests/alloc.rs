//! The per-sample body allocates nothing once warm (no system allocation); replay parsing and pacing; calibration gating, on demand and with the configured mounting.
use tandem_contract::codes::{CalibrationPhase, CalibrationRefusal, CommandKind, CommandResult};
use tandem_contract::sample::{Header, ImuSample, TeacherAngles};
use tandem_contract::sample::{OperatorCommand, Status};
use tandem_contract::topic;
use tandem_control::imu::Mounting;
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
    let mut ingest = Ingest::new(Mounting::DEFAULT, 20, 0.05);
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
    let mut ingest = Ingest::new(Mounting::DEFAULT, 10, 0.01);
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

/// Sample `seq` with the right thigh pitched forward by `a` rad.
fn thigh(seq: u64, a: f64) -> ImuSample {
    let mut s = sample(seq, 0x3f);
    s.quat[0] = [(a / 2.0).cos(), 0.0, -(a / 2.0).sin(), 0.0];
    s
}

#[test]
fn a_calibration_on_demand_replaces_the_offsets_or_keeps_the_old_ones() {
    let mut ingest = Ingest::new(Mounting::DEFAULT, 10, 0.02);
    let mut status = Status::empty(2, 0);
    let calibrate = OperatorCommand::empty(CommandKind::Calibrate.code(), 1, 0);
    // Nothing received yet: nothing to calibrate on.
    assert_eq!(
        ingest.on_command(&calibrate, 0).result,
        CommandResult::Unavailable
    );
    let mut k = 0u64;
    fn feed(ingest: &mut Ingest, k: &mut u64, n: u64, a: &dyn Fn(u64) -> f64) -> TeacherAngles {
        let mut last = None;
        for _ in 0..n {
            last = Some(ingest.step(&thigh(*k, a(*k))).0);
            *k += 1;
        }
        last.unwrap()
    }
    feed(&mut ingest, &mut k, 12, &|_| 0.05);
    ingest.fill_status(&mut status);
    assert_eq!(
        status.detail.calibration_phase,
        CalibrationPhase::Done.code()
    );
    assert!((status.detail.calibration_offset_rad[0] - 0.05).abs() < 1e-6);

    // The strap slipped: asked again, the teacher is invalid while it
    // collects, then calibrated with the new offset.
    let now = k * 5_000_000;
    assert_eq!(
        ingest.on_command(&calibrate, now).result,
        CommandResult::Done
    );
    let during = feed(&mut ingest, &mut k, 5, &|_| 0.15);
    assert_eq!(during.valid, 0, "invalid while collecting again");
    ingest.fill_status(&mut status);
    assert_eq!(
        status.detail.calibration_phase,
        CalibrationPhase::Recollecting.code()
    );
    assert_eq!(
        (
            status.detail.calibration_collected,
            status.detail.calibration_needed
        ),
        (5, 10)
    );
    let after = feed(&mut ingest, &mut k, 7, &|_| 0.15);
    assert_eq!(after.valid, 0x3f);
    assert!(after.theta_rad[0].abs() < 1e-9, "{:?}", after.theta_rad);
    ingest.fill_status(&mut status);
    assert!((status.detail.calibration_offset_rad[0] - 0.15).abs() < 1e-6);
    assert_eq!(status.detail.calibrations_accepted, 2);

    // Asked again while the teacher walks: refused, the 0.15 rad offsets
    // stay in use, no fault, the refusal named in the status.
    let now = k * 5_000_000;
    assert_eq!(
        ingest.on_command(&calibrate, now).result,
        CommandResult::Done
    );
    let walking = feed(&mut ingest, &mut k, 12, &|k| 0.15 + 0.1 * (k % 2) as f64);
    assert_eq!(
        walking.valid, 0x3f,
        "the earlier calibration is back in use"
    );
    ingest.fill_status(&mut status);
    let d = &status.detail;
    assert_eq!(d.calibration_phase, CalibrationPhase::Done.code());
    assert_eq!((d.calibrations_accepted, d.calibrations_refused), (2, 1));
    assert_eq!(
        d.calibration_refusal,
        CalibrationRefusal::TeacherMoved.code()
    );
    assert!((d.calibration_offset_rad[0] - 0.15).abs() < 1e-6);
    assert_eq!(status.faults, 0);
    // Other kinds are not this service's.
    let estop = OperatorCommand::empty(CommandKind::EStop.code(), 2, now);
    assert_eq!(
        ingest.on_command(&estop, now).result,
        CommandResult::Ignored
    );
}

#[test]
fn the_configured_heading_is_applied() {
    // The hub's world faces 90° left of the walking direction: a forward
    // swing of the thigh shows as a rotation about the hub's x axis.
    let turned = |seq: u64, a: f64| {
        let mut s = sample(seq, 0x3f);
        s.quat[0] = [(a / 2.0).cos(), (a / 2.0).sin(), 0.0, 0.0];
        s
    };
    let mut cfg = tandem_config::Config::embedded().imu;
    cfg.mounting.heading_deg = 90.0;
    let mut ingest = Ingest::new(tandem_imu_ingest::mounting(&cfg).unwrap(), 10, 0.02);
    for k in 0..11 {
        ingest.step(&turned(k, 0.0));
    }
    let (t, _) = ingest.step(&turned(11, 0.3));
    assert!((t.theta_rad[0] - 0.3).abs() < 1e-9, "{:?}", t.theta_rad);
    cfg.mounting.right_thigh = [0.0, 0.0, 0.0];
    let e = tandem_imu_ingest::mounting(&cfg).unwrap_err();
    assert!(
        e.starts_with("[imu.mounting]") && e.contains("distal"),
        "{e}"
    );
}
