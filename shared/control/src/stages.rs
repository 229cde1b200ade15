//! The 100 Hz chain's stages as pure step functions on wire samples: what
//! the trajectory, impedance and wecc services run, unchanged, in realtime,
//! in lockstep simulation and in tests. Each takes the samples it reacts to
//! and returns the sample it publishes, with the input's header copied
//! (cycle number and cycle start); stamping the publish time is the
//! service's job, because only it has the clock.
use tandem_contract::codes::{ControlType, ReferenceSource};
use tandem_contract::sample::{
    DriveCommand, Header, InteractionTorque, JointState, Reference, TeacherAngles,
};
use tandem_contract::{JointArray, N_JOINTS};

use crate::impedance::{Impedance6, ImpedanceError, ImpedanceParams, JointSelection};
use crate::safety::{RomClamp, RomLimits, SafetyError, TorqueGuard};
use crate::selector::{
    Selector, SelectorError, SelectorInput, SelectorParams, TeacherSample, VirtualTeacher,
};
use crate::wecc::{Wecc, WeccError, WeccInput, WeccParams};

const NS: f64 = 1e-9;

/// Trajectory ("partner") selector followed by safety module part 1, the
/// ROM clamp (paper, "Virtual Interaction Control").
pub struct TrajectoryStage {
    selector: Selector,
    rom: RomClamp,
}

/// What the trajectory stage is built from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectoryParams {
    pub selector: SelectorParams,
    /// Device ROM intersected with the patient's.
    pub rom: RomLimits,
    /// Source requested at start.
    pub source: ReferenceSource,
}

impl TrajectoryStage {
    pub fn new(
        p: TrajectoryParams,
        virtual_teacher: Option<VirtualTeacher>,
    ) -> Result<TrajectoryStage, SelectorError> {
        let mut selector = Selector::new(p.selector, virtual_teacher)?;
        selector.request(p.source)?;
        Ok(TrajectoryStage {
            selector,
            rom: RomClamp::new(p.rom, &[0.0; N_JOINTS]),
        })
    }

    /// Switches source bumplessly (operator `set mode`).
    pub fn request(&mut self, source: ReferenceSource) -> Result<(), SelectorError> {
        self.selector.request(source)
    }

    pub fn selector(&self) -> &Selector {
        &self.selector
    }

    pub fn selector_mut(&mut self) -> &mut Selector {
        &mut self.selector
    }

    /// Inputs rejected by the selector and the clamp (non-finite values, bad time).
    pub fn rejected_inputs(&self) -> u64 {
        self.selector.rejected_teacher_samples()
            + self.selector.rejected_theta_act()
            + self.selector.rejected_time()
            + self.rom.rejected_inputs()
    }

    /// One cycle: `now_ns` is the cycle's CLOCK_MONOTONIC time, `teacher`
    /// the newest teacher sample held (staleness is judged from its stamp).
    pub fn step(
        &mut self,
        now_ns: u64,
        state: &JointState,
        teacher: Option<&TeacherAngles>,
    ) -> Reference {
        let out = self.selector.step(&SelectorInput {
            now_s: now_ns as f64 * NS,
            theta_act_rad: state.theta_rad,
            teacher: teacher.map(|t| TeacherSample {
                theta_rad: t.theta_rad,
                stamp_s: t.sample_ns as f64 * NS,
                valid_mask: t.valid,
            }),
        });
        let (theta_des_rad, clamped) = self.rom.step(&out.theta_des_rad);
        Reference {
            header: state.header,
            theta_des_rad,
            theta_act_rad: state.theta_rad,
            gain: out.gain,
            blend: out.blend,
            teacher_age_s: if out.teacher_age_s.is_finite() {
                out.teacher_age_s
            } else {
                f64::MAX
            },
            source: out.source.code(),
            active: out.active.code(),
            clamped,
            teacher_stale: out.teacher_stale as u8,
            reserved: [0; 4],
        }
    }
}

/// Name the impedance controller publishes under.
pub const IMPEDANCE_CONTROLLER: &str = "impedance";

/// Virtual interaction control: τ_des = gain · Z(s)·(θ_des − θ_act) per joint.
pub struct ImpedanceStage {
    z: Impedance6,
    rejected_gain: u64,
    name: [u8; 16],
}

impl ImpedanceStage {
    pub fn new(params: [ImpedanceParams; N_JOINTS], ramp_s: f64) -> Result<Self, ImpedanceError> {
        let mut z = Impedance6::new(params, crate::DT_CONTROL_S)?;
        z.set_ramp_time_s(ramp_s)?;
        Ok(ImpedanceStage {
            z,
            rejected_gain: 0,
            name: tandem_contract::codes::encode_name(IMPEDANCE_CONTROLLER)
                .expect("short ASCII name"),
        })
    }

    /// Live parameter change, ramped (no torque jump).
    pub fn set_params(
        &mut self,
        joints: JointSelection,
        p: ImpedanceParams,
    ) -> Result<(), ImpedanceError> {
        self.z.set_params(joints, p)
    }

    pub fn impedance(&self) -> &Impedance6 {
        &self.z
    }

    pub fn rejected_inputs(&self) -> u64 {
        self.z.rejected_inputs() + self.rejected_gain
    }

    /// One 100 Hz cycle: τ_des = gain · Z(z)·(θ_des − θ_act) per joint,
    /// the reference's header copied (not yet stamped).
    ///
    /// ```
    /// use tandem_contract::sample::tests_support::zero_reference;
    /// use tandem_control::impedance::ImpedanceParams;
    /// use tandem_control::stages::ImpedanceStage;
    ///
    /// // Z_constant: 100 Nm/rad at every frequency.
    /// let k = ImpedanceParams { k_low_nm_per_rad: 100.0, k_high_nm_per_rad: 100.0, f_cut_hz: 1.0 };
    /// let mut z = ImpedanceStage::new([k; 6], 0.5).unwrap();
    /// let mut r = zero_reference();
    /// r.gain = 1.0;
    /// r.theta_des_rad[0] = 0.1; // the teacher's right hip 0.1 rad ahead
    /// let t = z.step(&r);
    /// assert!((t.tau_des_nm[0] - 10.0).abs() < 1e-9); // Nm, flexion positive
    /// assert_eq!(t.tau_des_nm[1], 0.0);
    /// r.gain = 0.0; // transparent
    /// assert_eq!(z.step(&r).tau_des_nm[0], 0.0);
    /// ```
    pub fn step(&mut self, r: &Reference) -> InteractionTorque {
        let tau = self.z.step(&r.theta_des_rad, &r.theta_act_rad);
        // A gain outside [0, 1] is a corrupted sample: render transparency.
        let gain = if (0.0..=1.0).contains(&r.gain) {
            r.gain
        } else {
            self.rejected_gain += 1;
            0.0
        };
        let mut theta_e_rad = [0.0; N_JOINTS];
        for (e, (d, a)) in theta_e_rad
            .iter_mut()
            .zip(r.theta_des_rad.iter().zip(&r.theta_act_rad))
        {
            *e = d - a;
        }
        InteractionTorque {
            header: r.header,
            tau_des_nm: tau.map(|t| gain * t),
            theta_e_rad,
            controller: self.name,
        }
    }
}

/// Why the wecc stage could not be built.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WeccStageError {
    Guard(SafetyError),
    Wecc(WeccError),
}

impl core::fmt::Display for WeccStageError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            WeccStageError::Guard(e) => e.fmt(f),
            WeccStageError::Wecc(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for WeccStageError {}

/// Safety module part 2 on whatever controller is plugged in (rate and
/// magnitude bounds), then the WECC: gravity by stance, torque PD → duty.
pub struct WeccStage {
    guard: TorqueGuard,
    wecc: Wecc,
}

impl WeccStage {
    pub fn new(
        params: WeccParams,
        max_interaction_nm: JointArray,
        max_rate_nm_per_s: f64,
    ) -> Result<WeccStage, WeccStageError> {
        Ok(WeccStage {
            guard: TorqueGuard::new(max_interaction_nm, max_rate_nm_per_s, crate::DT_CONTROL_S)
                .map_err(WeccStageError::Guard)?,
            wecc: Wecc::new(params).map_err(WeccStageError::Wecc)?,
        })
    }

    pub fn wecc(&self) -> &Wecc {
        &self.wecc
    }

    pub fn rejected_inputs(&self) -> u64 {
        self.guard.rejected_inputs() + self.wecc.rejected_inputs()
    }

    /// One cycle with the controller's torque of this cycle.
    pub fn step(&mut self, state: &JointState, torque: &InteractionTorque) -> DriveCommand {
        self.run(torque.header, state, &torque.tau_des_nm)
    }

    /// One cycle without a controller sample (it is late or gone): the
    /// guard ramps the interaction torque to zero at the rate limit, so
    /// losing a controller degrades to transparent, never to a jump.
    pub fn step_without_controller(&mut self, state: &JointState) -> DriveCommand {
        self.run(state.header, state, &[0.0; N_JOINTS])
    }

    fn run(&mut self, header: Header, state: &JointState, tau_des: &JointArray) -> DriveCommand {
        let tau_interaction_nm = self.guard.step(tau_des);
        let out = self.wecc.step(&WeccInput {
            tau_interaction_nm,
            theta_rad: state.theta_rad,
            omega_rad_s: state.omega_rad_s,
            tau_measured_nm: state.tau_joint_nm,
            heel: state.heel_pressure,
            toe: state.toe_pressure,
        });
        DriveCommand {
            header,
            duty_pct: out.duty_pct,
            tau_interaction_nm,
            tau_gravity_nm: out.tau_gravity_nm,
            tau_total_nm: out.tau_total_nm,
            control_type: ControlType::OpenLoop.code(),
            stance: out.stance.code(),
            limited: self.guard.last_limited(),
            reserved: [0; 5],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_contract::sample::tests_support::zero_joint_state;

    fn reference(gain: f64, theta_des: JointArray, theta_act: JointArray) -> Reference {
        Reference {
            header: Header::new(5, 50_000_000),
            theta_des_rad: theta_des,
            theta_act_rad: theta_act,
            gain,
            blend: 1.0,
            teacher_age_s: 0.0,
            source: ReferenceSource::Imu.code(),
            active: ReferenceSource::Imu.code(),
            clamped: 0,
            teacher_stale: 0,
            reserved: [0; 4],
        }
    }

    fn constant(k: f64) -> [ImpedanceParams; N_JOINTS] {
        [ImpedanceParams {
            k_low_nm_per_rad: k,
            k_high_nm_per_rad: k,
            f_cut_hz: 1.0,
        }; N_JOINTS]
    }

    #[test]
    fn impedance_stage_scales_by_gain_and_keeps_the_header() {
        let mut z = ImpedanceStage::new(constant(100.0), 0.5).unwrap();
        let out = z.step(&reference(0.5, [0.1; 6], [0.0; 6]));
        assert_eq!(out.header.cycle, 5);
        for t in out.tau_des_nm {
            assert!((t - 0.5 * 100.0 * 0.1).abs() < 1e-12, "{t}");
        }
        assert!((out.theta_e_rad[3] - 0.1).abs() < 1e-15);
        assert_eq!(
            tandem_contract::codes::decode_name(&out.controller),
            Some(IMPEDANCE_CONTROLLER)
        );
    }

    #[test]
    fn a_corrupted_gain_renders_transparency_and_is_counted() {
        let mut z = ImpedanceStage::new(constant(100.0), 0.5).unwrap();
        for g in [f64::NAN, 1.5, -0.1] {
            let out = z.step(&reference(g, [0.1; 6], [0.0; 6]));
            assert_eq!(out.tau_des_nm, [0.0; 6], "gain {g}");
        }
        assert_eq!(z.rejected_inputs(), 3);
    }

    fn trajectory(source: ReferenceSource) -> TrajectoryStage {
        TrajectoryStage::new(
            TrajectoryParams {
                selector: SelectorParams::default(),
                rom: RomLimits::exo_h3(),
                source,
            },
            None,
        )
        .unwrap()
    }

    #[test]
    fn trajectory_clamps_a_live_teacher_to_the_rom() {
        let mut t = trajectory(ReferenceSource::Imu);
        let mut state = zero_joint_state();
        let mut teacher = TeacherAngles {
            header: Header::new(0, 0),
            theta_rad: [2.5; 6], // 143°: beyond every joint's ROM
            sample_ns: 0,
            seq: 0,
            valid: 0x3f,
            imu_present: 0x3f,
            reserved: [0; 6],
        };
        let mut last = None;
        for k in 0..400u64 {
            let now = k * 10_000_000;
            state.header = Header::new(k, now);
            teacher.sample_ns = now;
            last = Some(t.step(now, &state, Some(&teacher)));
        }
        let r = last.unwrap();
        let rom = RomLimits::exo_h3();
        assert_eq!(r.clamped, 0x3f);
        assert_eq!(r.theta_des_rad, rom.max_rad);
        assert_eq!(
            r.gain, 1.0,
            "a fresh teacher is fully rendered after the fade"
        );
        assert_eq!(r.header.cycle, 399);
    }

    #[test]
    fn wecc_stage_bounds_any_controller_and_commands_open_loop() {
        let mut w = WeccStage::new(WeccParams::default(), [40.0; 6], 200.0).unwrap();
        let state = zero_joint_state();
        let mut torque = InteractionTorque {
            header: Header::new(1, 0),
            tau_des_nm: [1e6, -1e6, f64::NAN, 0.0, 5.0, f64::INFINITY],
            theta_e_rad: [0.0; 6],
            controller: [0; 16],
        };
        let first = w.step(&state, &torque);
        assert_eq!(first.control_type, ControlType::OpenLoop.code());
        for t in first.tau_interaction_nm {
            assert!(t.abs() <= 200.0 * 0.01 + 1e-12, "rate bound: {t}");
        }
        torque.tau_des_nm = [1e6; 6];
        for _ in 0..100 {
            let c = w.step(&state, &torque);
            for (t, d) in c.tau_interaction_nm.iter().zip(c.duty_pct) {
                assert!(t.abs() <= 40.0 + 1e-12 && d.is_finite());
            }
        }
        assert!(w.rejected_inputs() >= 2);
    }

    #[test]
    fn losing_the_controller_ramps_torque_to_zero_at_the_rate_limit() {
        let mut w = WeccStage::new(WeccParams::default(), [40.0; 6], 200.0).unwrap();
        let state = zero_joint_state();
        let torque = InteractionTorque {
            header: Header::new(1, 0),
            tau_des_nm: [10.0; 6],
            theta_e_rad: [0.0; 6],
            controller: [0; 16],
        };
        let mut last = 0.0;
        for _ in 0..10 {
            last = w.step(&state, &torque).tau_interaction_nm[0];
        }
        assert!((last - 10.0).abs() < 1e-9);
        let mut prev = last;
        for _ in 0..10 {
            let t = w.step_without_controller(&state).tau_interaction_nm[0];
            assert!(prev - t <= 2.0 + 1e-12 && t <= prev);
            prev = t;
        }
        assert_eq!(prev, 0.0);
    }
}
