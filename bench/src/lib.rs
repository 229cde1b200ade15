//! Fixtures shared by the benchmarks: stages built from the embedded config
//! and gait-like inputs that change every iteration.
use tandem_config::Config;
use tandem_contract::codes::ReferenceSource;
use tandem_contract::sample::{Header, InteractionTorque, Reference, TeacherAngles};
use tandem_contract::{JointArray, N_JOINTS};
use tandem_control::stages::{ImpedanceStage, TrajectoryStage, WeccStage};

/// Joint angles of a 1 Hz sinusoidal gait-like sweep at 100 Hz sample `k`,
/// with `phase_shift` in rad between calls that should differ.
pub fn gait_angles(k: u64, phase_shift: f64) -> JointArray {
    let t = k as f64 * 0.01;
    let mut out = [0.0; N_JOINTS];
    for (i, o) in out.iter_mut().enumerate() {
        let leg = if i < 3 { 0.0 } else { core::f64::consts::PI };
        *o = 0.4 * (2.0 * core::f64::consts::PI * t + leg + phase_shift + i as f64 * 0.3).sin();
    }
    out
}

pub fn trajectory_stage(config: &Config, source: &str) -> TrajectoryStage {
    let mut t = config.trajectory_stage().expect("embedded config");
    t.request(ReferenceSource::from_name(source).expect("source name"))
        .expect("source without a virtual teacher");
    t
}

pub fn impedance_stage(config: &Config, profile: &str) -> ImpedanceStage {
    config.impedance_stage(profile).expect("embedded profile")
}

pub fn wecc_stage(config: &Config) -> WeccStage {
    config.wecc_stage().expect("embedded config")
}

pub fn reference_template() -> Reference {
    Reference {
        header: Header::new(0, 0),
        theta_des_rad: [0.0; N_JOINTS],
        theta_act_rad: [0.0; N_JOINTS],
        gain: 1.0,
        blend: 1.0,
        teacher_age_s: 0.0,
        source: ReferenceSource::Imu.code(),
        active: ReferenceSource::Imu.code(),
        clamped: 0,
        teacher_stale: 0,
        reserved: [0; 4],
    }
}

pub fn teacher_template() -> TeacherAngles {
    TeacherAngles {
        header: Header::new(0, 0),
        theta_rad: [0.0; N_JOINTS],
        sample_ns: 0,
        seq: 0,
        valid: tandem_contract::sample::ALL_JOINTS,
        imu_present: 0x3f,
        reserved: [0; 6],
    }
}

pub fn torque_template() -> InteractionTorque {
    InteractionTorque {
        header: Header::new(0, 0),
        tau_des_nm: [0.0; N_JOINTS],
        theta_e_rad: [0.0; N_JOINTS],
        controller: [0; 16],
    }
}
