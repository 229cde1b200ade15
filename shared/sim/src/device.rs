//! The simulated hardware as one step: the Exo-H3 main controller on its
//! CAN bus, the plant with the student inside, and the teacher's IMU suit.
//! The same step runs in the lockstep experiments and in the `tandem-sim`
//! service, so a seed means the same student and teacher in both.
use tandem_h3::{CanBus, CanFrame};

use crate::mc::{DriveMode, JointDrive, MainController, McParams, PlantReadout, TELEMETRY_FRAMES};
use crate::plant::{JointDriveInput, Plant, PlantParams};
use crate::student::StudentParams;
use crate::teacher::{ImuFrame, Teacher, TeacherParams};

/// Plant step, s (1 kHz, the device's own loop rate).
pub const STEP_S: f64 = 1e-3;

/// The simulated Exo-H3 with its wearer, and the teacher.
pub struct Device {
    pub mc: MainController,
    pub plant: Plant,
    pub teacher: Teacher,
    /// Telemetry frames the bus refused (queue full, bus down).
    pub bus_tx_errors: u64,
}

/// What one device step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceStep {
    /// How the main controller drove the joints during the step.
    pub drive: JointDrive,
    /// Telemetry frames written to the bus.
    pub telemetry_frames: usize,
}

impl Device {
    /// The teacher's noise is drawn from a stream derived from `seed`, so
    /// student and teacher differ but both follow the one seed.
    pub fn new(
        mc: McParams,
        plant: PlantParams,
        student: StudentParams,
        teacher: TeacherParams,
        seed: u64,
    ) -> Result<Device, String> {
        Ok(Device {
            mc: MainController::new(mc).map_err(|e| e.to_string())?,
            plant: Plant::new(plant, student, seed).map_err(|e| e.to_string())?,
            teacher: Teacher::new(TeacherParams {
                seed: seed ^ 0x7eac_4e12,
                ..teacher
            })
            .map_err(|e| e.to_string())?,
            bus_tx_errors: 0,
        })
    }

    /// The device at simulated time `now_s`: the PC's frames in, the plant
    /// `plant_steps` steps of [`STEP_S`] under the controller's drive (more
    /// than one when a realtime caller woke late), telemetry out.
    pub fn step(&mut self, now_s: f64, plant_steps: u64, bus: &mut dyn CanBus) -> DeviceStep {
        while let Some(f) = bus.recv() {
            self.mc.on_frame(&f, now_s);
        }
        let drive = self.mc.drive(now_s);
        let input = drive.mode.map(|m| match m {
            DriveMode::Free => JointDriveInput::Free,
            DriveMode::Hold => JointDriveInput::Hold,
            DriveMode::Duty(d) => JointDriveInput::Duty(d),
        });
        for _ in 0..plant_steps {
            self.plant.step(STEP_S, &input);
        }
        let r = self.plant.readout();
        let readout = PlantReadout {
            theta_rad: r.theta_rad,
            omega_rad_s: r.omega_rad_s,
            tau_joint_nm: r.tau_joint_nm,
            tau_motor_nm: r.tau_motor_nm,
            heel: r.heel,
            toe: r.toe,
            battery_v: r.battery_v,
        };
        let mut frames = [CanFrame::default(); TELEMETRY_FRAMES];
        let n = self.mc.telemetry(now_s, &readout, &mut frames);
        for f in &frames[..n] {
            if bus.send(f).is_err() {
                self.bus_tx_errors += 1;
            }
        }
        DeviceStep {
            drive,
            telemetry_frames: n,
        }
    }

    /// The teacher's suit at `now_s`: a 200 Hz sample when one is due.
    pub fn teacher_step(&mut self, now_s: f64) -> Option<ImuFrame> {
        self.teacher.step(now_s)
    }
}
