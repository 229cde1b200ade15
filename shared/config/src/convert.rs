//! Conversions from the file's sections to the parameter types of the
//! control library (SI units).
use tandem_contract::codes::ReferenceSource;
use tandem_contract::{Joint, N_JOINTS};
use tandem_control::impedance::ImpedanceParams;
use tandem_control::safety::RomLimits;
use tandem_control::selector::SelectorParams;
use tandem_control::stages::{
    ImpedanceStage, TrajectoryParams, TrajectoryStage, WeccStage, WeccStageError,
};
use tandem_control::wecc::{
    FrictionParams, GravityModel, StanceParams, TorquePdParams, WeccParams,
};

use crate::Config;

/// Standard gravity, m/s².
pub const G_M_S2: f64 = 9.80665;

impl Config {
    /// The WECC's lumped-mass model of the fitted exoskeleton.
    pub fn gravity_model(&self) -> GravityModel {
        let e = &self.exoskeleton;
        GravityModel {
            thigh_length_m: e.thigh_length_m,
            shank_length_m: e.shank_length_m,
            backpack_mass_kg: e.backpack_mass_kg,
            backpack_com_up_m: e.backpack_com_up_m,
            backpack_com_forward_m: e.backpack_com_forward_m,
            thigh_mass_kg: e.thigh_mass_kg,
            shank_mass_kg: e.shank_mass_kg,
            foot_mass_kg: e.foot_mass_kg,
            foot_com_forward_m: e.foot_com_forward_m,
            foot_com_down_m: e.foot_com_down_m,
            g_m_s2: G_M_S2,
        }
    }

    /// Everything the WECC step needs.
    pub fn wecc_params(&self) -> WeccParams {
        let pd = &self.wecc.pd;
        let mut gains = [TorquePdParams {
            kp_pct_per_nm: 0.0,
            kd_pct_s_per_nm: 0.0,
            kff_pct_per_nm: 0.0,
            derivative_cutoff_hz: pd.derivative_cutoff_hz,
        }; N_JOINTS];
        for j in Joint::ALL {
            let g = &mut gains[j.index()];
            g.kp_pct_per_nm = pd.kp_pct_per_nm.get(j.kind());
            g.kd_pct_s_per_nm = pd.kd_pct_s_per_nm.get(j.kind());
            g.kff_pct_per_nm = pd.kff_pct_per_nm.get(j.kind());
        }
        WeccParams {
            gravity: self.gravity_model(),
            stance: StanceParams {
                on_threshold: self.wecc.stance.on_threshold,
                off_threshold: self.wecc.stance.off_threshold,
                min_hold_cycles: self.wecc.stance.min_hold_cycles,
            },
            pd: gains,
            max_duty_pct: self.safety.max_duty_pct,
            gravity_enabled: self.wecc.gravity_enabled,
        }
    }

    /// can-io's friction compensation per joint.
    pub fn friction_params(&self) -> [FrictionParams; N_JOINTS] {
        let f = &self.wecc.friction;
        Joint::ALL.map(|j| FrictionParams {
            viscous_pct_per_rad_s: f.viscous_pct_per_rad_s.get(j.kind()),
            coulomb_pct: f.coulomb_pct.get(j.kind()),
            smoothing_rad_s: f.smoothing_rad_s,
        })
    }
}

impl Config {
    /// A named profile as the control library's parameters (same on all joints).
    pub fn impedance_params(&self, profile: &str) -> Result<ImpedanceParams, String> {
        let p = self.profile(profile)?;
        let params = ImpedanceParams {
            k_low_nm_per_rad: p.k_low,
            k_high_nm_per_rad: p.k_high,
            f_cut_hz: p.f_cut_hz,
        };
        params
            .validate()
            .map_err(|e| format!("profile `{profile}`: {e}"))?;
        Ok(params)
    }

    /// The ROM rendered: device ∩ patient, rad.
    pub fn rom_limits(&self) -> RomLimits {
        let (lo, hi) = self.effective_rom_rad();
        RomLimits::new(lo, hi).expect("validated: patient ROM lies inside the device ROM")
    }

    pub fn trajectory_params(&self) -> TrajectoryParams {
        let s = &self.selector;
        TrajectoryParams {
            selector: SelectorParams {
                fade_s: s.fade_s,
                teacher_stale_after_s: s.teacher_stale_after_s,
                teacher_recover_after_s: s.teacher_recover_after_s,
            },
            rom: self.rom_limits(),
            source: ReferenceSource::from_name(&s.source).expect("validated source name"),
        }
    }

    /// The trajectory stage at its configured start (no virtual teacher loaded).
    pub fn trajectory_stage(&self) -> Result<TrajectoryStage, String> {
        TrajectoryStage::new(self.trajectory_params(), None).map_err(|e| e.to_string())
    }

    /// The impedance stage rendering `profile` on every joint.
    pub fn impedance_stage(&self, profile: &str) -> Result<ImpedanceStage, String> {
        let p = self.impedance_params(profile)?;
        ImpedanceStage::new([p; N_JOINTS], self.impedance.ramp_s).map_err(|e| e.to_string())
    }

    /// The wecc stage: guard limits from [safety], WECC from [exoskeleton] and [wecc].
    pub fn wecc_stage(&self) -> Result<WeccStage, WeccStageError> {
        WeccStage::new(
            self.wecc_params(),
            self.safety.max_interaction_torque_nm.to_joints(),
            self.safety.max_torque_rate_nm_per_s,
        )
    }
}

impl Config {
    /// The simulated student at `speed_kmh`, from [patient] and [sim.student].
    pub fn student_params(&self, speed_kmh: f64) -> tandem_sim::student::StudentParams {
        let st = &self.sim.student;
        let per = |p: &crate::PerKind| [p.hip, p.knee, p.ankle];
        tandem_sim::student::StudentParams {
            body_mass_kg: self.patient.body_mass_kg,
            height_m: self.patient.height_m,
            speed_kmh,
            stance_stiffness_nm_per_rad_kg: per(&st.stance_stiffness_nm_per_rad_kg),
            swing_stiffness_nm_per_rad_kg: per(&st.swing_stiffness_nm_per_rad_kg),
            phase_pull_per_s: st.phase_pull_per_s,
            adaptation_time_s: st.adaptation_time_s,
            adaptation_fraction: st.adaptation_fraction,
            cadence_sd: st.cadence_sd,
            ..tandem_sim::student::StudentParams::default()
        }
    }

    /// The simulated teacher at `speed_kmh` walking `mode`, from [sim.teacher] and [imu].
    pub fn teacher_params(
        &self,
        speed_kmh: f64,
        mode: tandem_sim::teacher::GaitMode,
        seed: u64,
    ) -> tandem_sim::teacher::TeacherParams {
        let te = &self.sim.teacher;
        tandem_sim::teacher::TeacherParams {
            body_mass_kg: te.body_mass_kg,
            height_m: te.height_m,
            speed_kmh,
            mode,
            cadence_scale: te.cadence_scale,
            imu_rate_hz: self.imu.rate_hz,
            standing_s: te.standing_s,
            orientation_noise_rad: te.orientation_noise_deg.to_radians(),
            dropout_probability: te.dropout_probability,
            obstacle_clearance_m: te.obstacle_clearance_m,
            seed,
            ..tandem_sim::teacher::TeacherParams::default()
        }
    }

    /// The simulated hardware (main controller, plant with the student,
    /// teacher in the suit) at `speed_kmh` with the teacher walking `mode`.
    pub fn sim_device(
        &self,
        speed_kmh: f64,
        mode: tandem_sim::teacher::GaitMode,
        seed: u64,
    ) -> Result<tandem_sim::device::Device, String> {
        tandem_sim::device::Device::new(
            self.mc_params(),
            tandem_sim::plant::PlantParams::default(),
            self.student_params(speed_kmh),
            self.teacher_params(speed_kmh, mode, seed),
            seed,
        )
    }

    /// The emulated Exo-H3 main controller, from [sim.device] and [can].
    pub fn mc_params(&self) -> tandem_sim::mc::McParams {
        tandem_sim::mc::McParams {
            command_timeout_s: self.sim.device.command_timeout_s,
            telemetry_rate_hz: f64::from(self.can.telemetry_rate_hz),
            pressure_full_scale: self.can.pressure_full_scale,
            ..tandem_sim::mc::McParams::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_config_makes_valid_control_parameters() {
        let c = Config::embedded();
        c.gravity_model().validate().unwrap();
        c.wecc_params().validate().unwrap();
        for f in c.friction_params() {
            f.validate().unwrap();
        }
        let w = c.wecc_params();
        assert_eq!(
            w.pd[Joint::LeftAnkle.index()].kp_pct_per_nm,
            c.wecc.pd.kp_pct_per_nm.ankle
        );
        assert_eq!(w.max_duty_pct, c.safety.max_duty_pct);
    }

    #[test]
    fn the_simulation_parameters_are_ones_the_simulator_accepts() {
        let c = Config::embedded();
        c.student_params(1.1).validate().unwrap();
        c.teacher_params(0.7, tandem_sim::teacher::GaitMode::Obstacles, 3)
            .validate()
            .unwrap();
        assert_eq!(c.student_params(0.5).body_mass_kg, c.patient.body_mass_kg);
        assert_eq!(
            c.mc_params().command_timeout_s,
            c.sim.device.command_timeout_s
        );
    }

    #[test]
    fn every_profile_and_stage_builds_from_the_embedded_config() {
        let c = Config::embedded();
        for name in c.profile_names() {
            c.impedance_stage(name).unwrap();
        }
        c.trajectory_stage().unwrap();
        c.wecc_stage().unwrap();
        let e = c.impedance_stage("nope").err().unwrap();
        assert!(e.contains("unknown impedance profile `nope`"), "{e}");
    }
}
