//! tandem-trajectory: the "partner" selector and the ROM clamp (paper,
//! "Virtual Interaction Control"; safety module part 1) as a service.
//!
//! Inputs: `tandem/joint_state` (wakes the stage, 100 Hz) and
//! `tandem/teacher_angles` (newest kept, 200 Hz). Output: `tandem/reference`,
//! one per `JointState`, with the cycle's header copied and
//! [`Stage::Trajectory`] stamped.
//!
//! Operator `SetMode` switches the selector bumplessly; a refused request
//! (unknown code, playback without a virtual teacher) changes nothing, is
//! counted in `Status.rejected_inputs` and sets `fault::BAD_INPUT` until the
//! next accepted command.
//!
//! A virtual teacher (the playback source) is loaded from the file named by
//! the environment variable [`VIRTUAL_TEACHER_ENV`] when set (the format of
//! `tandem virtual-teacher`, read by `tandem_lockstep::virtual_teacher::read`).
use tandem_contract::codes::{CommandKind, ReferenceSource, fault};
use tandem_contract::sample::{
    JointState, OperatorCommand, Reference, Stage, Status, TeacherAngles,
};
use tandem_control::stages::TrajectoryStage;
use tandem_ipc::{IpcError, Pub, Sub};

/// Environment variable naming a virtual-teacher file for playback.
pub const VIRTUAL_TEACHER_ENV: &str = "TANDEM_VIRTUAL_TEACHER";

/// The service's state between cycles.
pub struct Trajectory {
    stage: TrajectoryStage,
    teacher: Option<TeacherAngles>,
    refused_commands: u64,
    command_fault: bool,
    cycles: u64,
    teacher_stale: bool,
}

/// The ports the loop body uses, opened once at start.
pub struct Ports {
    pub joint_state: Sub<JointState>,
    pub teacher: Sub<TeacherAngles>,
    pub reference: Pub<Reference>,
}

impl Ports {
    pub fn open(ipc: &tandem_ipc::Ipc) -> Result<Ports, IpcError> {
        Ok(Ports {
            joint_state: ipc.subscriber(&tandem_contract::topic::JOINT_STATE)?,
            teacher: ipc.subscriber(&tandem_contract::topic::TEACHER_ANGLES)?,
            reference: ipc.publisher(&tandem_contract::topic::REFERENCE)?,
        })
    }
}

impl Trajectory {
    pub fn new(stage: TrajectoryStage) -> Trajectory {
        Trajectory {
            stage,
            teacher: None,
            refused_commands: 0,
            command_fault: false,
            cycles: 0,
            teacher_stale: false,
        }
    }

    pub fn stage(&self) -> &TrajectoryStage {
        &self.stage
    }

    /// Keeps the newest teacher sample (staleness is the selector's call, from its stamp).
    pub fn on_teacher(&mut self, t: TeacherAngles) {
        self.teacher = Some(t);
    }

    /// Acts on `SetMode`; other kinds are not this service's.
    pub fn on_command(&mut self, c: &OperatorCommand) {
        if c.kind != CommandKind::SetMode.code() {
            return;
        }
        let accepted = match ReferenceSource::from_u8(c.mode) {
            Some(source) => self.stage.request(source).is_ok(),
            None => false,
        };
        if accepted {
            self.command_fault = false;
        } else {
            self.refused_commands += 1;
            self.command_fault = true;
        }
    }

    /// One cycle on `state` at `now_ns`; the returned reference is stamped
    /// [`Stage::Trajectory`] at `publish_ns`. When the cycle used a teacher
    /// sample, its [`Stage::ImuIngest`] stamp is carried over.
    pub fn cycle(&mut self, now_ns: u64, state: &JointState) -> Reference {
        let mut r = self.stage.step(now_ns, state, self.teacher.as_ref());
        if let Some(t) = &self.teacher
            && r.active == ReferenceSource::Imu.code()
        {
            r.header.stamps_ns[Stage::ImuIngest as usize] =
                t.header.stamps_ns[Stage::ImuIngest as usize];
        }
        self.cycles += 1;
        self.teacher_stale = r.teacher_stale != 0;
        r
    }

    /// The loop body: drains the teacher, answers every queued `JointState`
    /// and publishes each reference. Returns how many were published and the
    /// newest one's latency from its cycle start, ns.
    pub fn run_once(&mut self, ports: &Ports, clock: impl Fn() -> u64) -> (u32, Option<u64>) {
        while let Some(t) = ports.teacher.next() {
            self.on_teacher(t);
        }
        let mut n = 0;
        let mut latency = None;
        while let Some(state) = ports.joint_state.next() {
            let mut r = self.cycle(clock(), &state);
            let now = clock();
            r.header.stamp(Stage::Trajectory, now);
            if ports.reference.publish(r).is_ok() {
                n += 1;
                latency = Some(now.saturating_sub(r.header.cycle_start_ns));
            }
        }
        (n, latency)
    }

    /// Copies the counters into the service's status.
    pub fn fill_status(&self, s: &mut Status) {
        s.cycles = self.cycles;
        s.rejected_inputs = self.stage.rejected_inputs() + self.refused_commands;
        s.mode = self.stage.selector().requested().code();
        let stale = self.teacher_stale;
        s.faults = (if self.command_fault {
            fault::BAD_INPUT
        } else {
            0
        }) | (if stale { fault::TEACHER_STALE } else { 0 });
    }

    /// Commands refused (unknown source, playback without a virtual teacher).
    pub fn refused_commands(&self) -> u64 {
        self.refused_commands
    }
}
