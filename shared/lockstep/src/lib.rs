//! Lockstep: the whole control chain — IMU ingest, trajectory selector,
//! impedance, WECC, can-io's codec and friction compensation — running in
//! one process against the simulator on virtual time.
//!
//! Same step functions as the realtime services, same CAN frames through an
//! in-memory bus, same 1 kHz / 200 Hz / 100 Hz rates; only the clock is
//! virtual, so a run is deterministic for a seed and as fast as the CPU.
//! Per 1 ms step, in order: the emulated main controller takes the PC's
//! frames, the plant integrates under its drive, the controller streams
//! telemetry; the teacher's suit delivers a 200 Hz sample when due; can-io
//! takes the telemetry, ticks, and every 10th tick starts a 100 Hz cycle
//! whose command it applies at the next tick (the realtime can-io writes a
//! command as it arrives, a fraction of a tick after the state: lockstep
//! keeps the one-tick step, at most 1 ms later than the realtime chain).
use tandem_canio::{CanIo, Phase};
use tandem_config::Config;
use tandem_contract::codes::ReferenceSource;
use tandem_contract::sample::{Header, JointState, TeacherAngles};
use tandem_contract::{Leg, N_JOINTS};
use tandem_control::imu::StandingCalibration;
use tandem_control::selector::VirtualTeacher;
use tandem_control::stages::{ImpedanceStage, TrajectoryStage, WeccStage};
use tandem_h3::{CanBus, MemoryBus, memory_bus_pair};
pub use tandem_record::Row;
use tandem_sim::device::Device;
use tandem_sim::plant::Plant;
use tandem_sim::teacher::{GaitMode, Teacher};

pub mod csv;
pub mod virtual_teacher;

/// The paper's protocols (Methods, "Experimental Protocols").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Experiment {
    /// τ_des = 0 while the student walks (validation of transparency).
    Transparency,
    /// A virtual teacher (average transparent gait) played back.
    Playback,
    /// The live teacher in the IMU suit, normal gait (coupling strength).
    Coupling,
    /// The teacher walks asymmetrically (left leg larger range).
    Asymmetric,
    /// The teacher steps over random obstacles.
    Obstacles,
}

impl Experiment {
    pub const ALL: [Experiment; 5] = [
        Experiment::Transparency,
        Experiment::Playback,
        Experiment::Coupling,
        Experiment::Asymmetric,
        Experiment::Obstacles,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Experiment::Transparency => "transparency",
            Experiment::Playback => "playback",
            Experiment::Coupling => "coupling",
            Experiment::Asymmetric => "asymmetric",
            Experiment::Obstacles => "obstacles",
        }
    }

    pub fn from_name(s: &str) -> Option<Experiment> {
        Experiment::ALL.into_iter().find(|e| e.name() == s)
    }

    /// The source the selector renders once the run is engaged.
    pub fn source(self) -> ReferenceSource {
        match self {
            Experiment::Transparency => ReferenceSource::Transparent,
            Experiment::Playback => ReferenceSource::Playback,
            _ => ReferenceSource::Imu,
        }
    }

    fn gait_mode(self) -> GaitMode {
        match self {
            Experiment::Asymmetric => GaitMode::Asymmetric,
            Experiment::Obstacles => GaitMode::Obstacles,
            _ => GaitMode::Normal,
        }
    }
}

/// One run.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub experiment: Experiment,
    /// Treadmill speed of student and teacher, km/h.
    pub speed_kmh: f64,
    /// Impedance profile name from the config.
    pub profile: String,
    /// Simulated time, s.
    pub duration_s: f64,
    pub seed: u64,
    /// Required for playback.
    pub virtual_teacher: Option<VirtualTeacher>,
}

/// 1 kHz step of the simulation and of can-io, ns.
pub use tandem_contract::timing::TICK_NS;
use tandem_contract::timing::TICK_S;

/// The world: simulator on one side of the bus, the control chain on the other.
pub struct World {
    experiment: Experiment,
    // simulator
    device: Device,
    sim_bus: MemoryBus,
    // control chain
    pc_bus: MemoryBus,
    canio: CanIo,
    imu: StandingCalibration,
    teacher_angles: Option<TeacherAngles>,
    trajectory: TrajectoryStage,
    impedance: ImpedanceStage,
    wecc: WeccStage,
    engage_s: f64,
    engaged: bool,
    tick: u64,
    heel_strikes: [u8; 2],
    pub counters: WorldCounters,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WorldCounters {
    pub imu_frames: u64,
    pub cycles: u64,
    pub bus_full: u64,
    /// The standing calibration was refused (the teacher moved); the
    /// mounting offsets stay in the teacher's angles.
    pub calibration_failed: bool,
}

impl World {
    pub fn new(config: &Config, s: &Scenario) -> Result<World, String> {
        if !(s.duration_s.is_finite() && s.duration_s > 0.0) {
            return Err(format!(
                "--duration {}: give a positive number of seconds",
                s.duration_s
            ));
        }
        let device =
            tandem_sim_service::sim_device(config, s.speed_kmh, s.experiment.gait_mode(), s.seed)?;
        let (sim_bus, pc_bus) = memory_bus_pair(64);

        let mut trajectory = tandem_trajectory::stage_from_config(config)?;
        trajectory
            .request(ReferenceSource::Transparent)
            .map_err(|e| e.to_string())?;
        if s.experiment == Experiment::Playback {
            let vt = s.virtual_teacher.clone().ok_or(
                "playback needs a virtual teacher: pass --virtual-teacher FILE (make one with `tandem virtual-teacher`)",
            )?;
            trajectory.selector_mut().set_virtual_teacher(vt);
        }
        let teacher_standing = device.teacher.params().standing_s;
        let mut canio = CanIo::new(tandem_can_io::canio_params(config));
        // The operator's `resume` at the start of the session: can-io starts
        // latched (not armed) as the realtime service does.
        canio
            .resume()
            .map_err(|f| format!("can-io refused to arm at start (faults {f:#x})"))?;
        Ok(World {
            experiment: s.experiment,
            device,
            sim_bus,
            pc_bus,
            canio,
            imu: StandingCalibration::new(
                config.imu.calibration_samples as usize,
                config.imu.calibration_max_spread_deg.to_radians(),
            ),
            teacher_angles: None,
            trajectory,
            impedance: tandem_impedance::stage_from_config(config, &s.profile)?,
            wecc: tandem_wecc::stage_from_config(config).map_err(|e| e.to_string())?,
            // Calibrate while the teacher stands, engage once it walks.
            engage_s: teacher_standing + 1.0,
            engaged: false,
            tick: 0,
            heel_strikes: [0; 2],
            counters: WorldCounters::default(),
        })
    }

    pub fn time_s(&self) -> f64 {
        self.tick as f64 * TICK_S
    }

    pub fn canio(&self) -> &CanIo {
        &self.canio
    }

    pub fn plant(&self) -> &Plant {
        &self.device.plant
    }

    pub fn teacher(&self) -> &Teacher {
        &self.device.teacher
    }

    /// One 1 ms step; a row when this step started a 100 Hz cycle.
    pub fn step(&mut self) -> Option<Row> {
        let now_ns = self.tick * TICK_NS;
        let now_s = self.time_s();

        // Simulator: the MC takes the PC's frames, the plant moves, telemetry streams.
        let refused_before = self.device.bus_tx_errors;
        self.device.step(now_s, 1, &mut self.sim_bus);
        self.counters.bus_full += self.device.bus_tx_errors - refused_before;
        for leg in Leg::ALL {
            if self.device.plant.student().heel_strike(leg) {
                self.heel_strikes[0] |= 1 << leg as u8;
            }
        }

        // The teacher's suit at 200 Hz, ingested as imu-ingest does.
        if let Some(frame) = self.device.teacher_step(now_s) {
            self.counters.imu_frames += 1;
            let walking = self.device.teacher.walking();
            let (theta, valid) = self.imu.step(&frame.quat, frame.present_mask, !walking);
            if walking && self.imu.collecting() && self.imu.finish().is_err() {
                // Standing is over: the offsets of the mounts are known, or
                // (refused) stay in the teacher's angles.
                self.counters.calibration_failed = true;
            }
            let t = TeacherAngles {
                header: Header::new(0, now_ns),
                theta_rad: theta,
                sample_ns: now_ns,
                seq: frame.seq,
                valid,
                imu_present: frame.present_mask,
                reserved: [0; 6],
            };
            self.teacher_angles = Some(t);
        }
        for leg in Leg::ALL {
            if self.device.teacher.heel_strike(leg) {
                self.heel_strikes[1] |= 1 << leg as u8;
            }
        }

        // can-io: telemetry in, tick, frames out; a cycle runs the chain.
        while let Some(f) = self.pc_bus.recv() {
            self.canio.on_frame(&f, now_ns);
        }
        let out = self.canio.tick(now_ns);
        for f in out.frames() {
            if self.pc_bus.send(f).is_err() {
                self.counters.bus_full += 1;
            }
        }
        let row = out.state.map(|state| self.cycle(now_ns, &state));
        self.tick += 1;
        row
    }

    fn cycle(&mut self, now_ns: u64, state: &JointState) -> Row {
        self.counters.cycles += 1;
        let now_s = now_ns as f64 * 1e-9;
        if !self.engaged && now_s >= self.engage_s {
            self.engaged = true;
            let _ = self.trajectory.request(self.experiment.source());
        }
        let reference = self
            .trajectory
            .step(now_ns, state, self.teacher_angles.as_ref());
        let torque = self.impedance.step(&reference);
        let command = self.wecc.step(state, &torque);
        self.canio.on_command(&command);

        let student = self.device.plant.student();
        let teacher_true = self.device.teacher.true_joint_angles();
        let row = Row {
            t_s: now_s,
            cycle: state.header.cycle,
            theta_act_rad: state.theta_rad,
            omega_rad_s: state.omega_rad_s,
            tau_joint_nm: state.tau_joint_nm,
            tau_cuff_nm: self.device.plant.tau_interaction_nm(),
            theta_des_rad: reference.theta_des_rad,
            theta_e_rad: torque.theta_e_rad,
            tau_des_nm: torque.tau_des_nm,
            tau_interaction_nm: command.tau_interaction_nm,
            tau_gravity_nm: command.tau_gravity_nm,
            duty_pct: command.duty_pct,
            gain: reference.gain,
            source: reference.source,
            active: reference.active,
            stance: command.stance,
            heel: state.heel_pressure,
            toe: state.toe_pressure,
            teacher_imu_rad: self
                .teacher_angles
                .map(|t| t.theta_rad)
                .unwrap_or([0.0; N_JOINTS]),
            teacher_true_rad: teacher_true,
            student_rad: student.theta_rad(),
            student_intended_rad: student.intended_rad(),
            student_foot_m: [
                student.foot_height_m(Leg::Right),
                student.foot_height_m(Leg::Left),
            ],
            teacher_foot_m: [
                self.device.teacher.foot_height_m(Leg::Right),
                self.device.teacher.foot_height_m(Leg::Left),
            ],
            student_phase: [student.phase(Leg::Right), student.phase(Leg::Left)],
            teacher_phase: [
                self.device.teacher.phase(Leg::Right),
                self.device.teacher.phase(Leg::Left),
            ],
            student_heel_strike: self.heel_strikes[0],
            teacher_heel_strike: self.heel_strikes[1],
            teacher_obstacle: self.device.teacher.in_obstacle_stride() as u8,
            safe: (self.canio.phase() == Phase::Safe) as u8,
        };
        self.heel_strikes = [0; 2];
        row
    }
}

/// Runs a scenario to its end, handing every row to `sink`.
pub fn run(config: &Config, s: &Scenario, mut sink: impl FnMut(&Row)) -> Result<World, String> {
    let mut world = World::new(config, s)?;
    let ticks = (s.duration_s / TICK_S).round() as u64;
    for _ in 0..ticks {
        if let Some(row) = world.step() {
            sink(&row);
        }
    }
    Ok(world)
}
