//! The plant: the Exo-H3's six actuators and links, the cuffs, and the
//! student inside ([`crate::student`]), integrated together at a fixed step.
//!
//! # Per joint
//!
//! ```text
//!  PWM duty → motor (k_t, R, back-EMF) → 160:1 gear (η, friction) → strain gauge → exo link → cuff → student limb
//! ```
//!
//! * **Motor** (manual: 18 V, k_t = 37.5 mNm/A, 160:1): the H-bridge applies
//!   `V = duty·V_batt`; the winding current is `i = (V − k_e·ω_motor)/R`
//!   with `k_e = k_t` (SI) and `ω_motor = N·ω_joint`; the joint receives
//!   `τ_m = η·N·k_t·i`. The winding inductance (L/R well under 1 ms) is
//!   neglected at the 1 ms step. Duty 0 is a shorted winding (the bridge is
//!   driving 0 V), so back-EMF brakes the joint; [`JointDriveInput::Free`] is
//!   an open winding (the MC's control type 0, "no voltage"): no current, the
//!   motor adds only its reflected inertia and the gear's friction.
//! * **Gear friction** at the joint: `τ_f = F_c·tanh(ω/ω_s) + b·ω` (Coulomb
//!   smoothed over ω_s, plus viscous). The defaults are of the size the
//!   paper's identification would see as a few % of duty (see
//!   [`ActuatorParams::equivalent_compensation`]), deliberately not equal to
//!   the controller's configured compensation.
//! * **Exo link**: joint inertia `N²·J_m + J_link + Σ m·r²` of the distal
//!   exo masses with the leg straight, and the exact gravity of the exo's own
//!   masses (see "Gravity" below). Mechanical end stops at the Exo-H3's range
//!   of motion (hip −30°..105°, knee −5°..105°, ankle ±30°) as stiff springs.
//! * **Cuff**: `τ_int = k_c·(θ_exo − θ_student) + b_c·(ω_exo − ω_student)`,
//!   the torque the exo applies to the wearer's limb, positive towards
//!   flexion; the exo link feels −τ_int. With slack s
//!   ([`PlantParams::cuff_slack_rad`]) the spring acts on
//!   `x − s·tanh(x/s)` of the relative rotation x and the damper is scaled
//!   by the spring's slope tanh²(x/s): straps over soft tissue take up a
//!   little rotation with almost no torque, then stiffen to k_c. Cuffs and
//!   the soft tissue under them are compliant, nonlinear and dissipative
//!   (e.g. Yandell, Quinlivan, Popov, Walsh & Zelik 2017, J NeuroEng
//!   Rehabil 14:40, the physical interface of an exosuit); a slack of the
//!   order of a degree or two is an estimate for strapped rigid cuffs.
//!
//! The strain gauge carries, besides its white noise, a residual offset
//! per joint (after the device's taring) and a slow drift (an
//! Ornstein–Uhlenbeck process), when [`PlantParams::gauge_offset_sd_nm`]
//! and [`PlantParams::gauge_drift_sd_nm`] are set; the main controller then
//! quantises the reading to the device's 0.1 Nm ([`crate::mc`]).
//!
//! # What the strain gauge measures (`tau_joint_nm`)
//!
//! The gauge sits between the gear output and the link. It measures the
//! torque the actuator transmits into the link, positive towards flexion:
//!
//! ```text
//! τ_gauge = τ_m − τ_f − N²J_m·α = τ_int + τ_g,exo(θ) + J_link·α   (+ end-stop torque, which bypasses it)
//! ```
//!
//! where τ_g,exo is the torque that holds the exo's own distal masses
//! against gravity. So the measurement is *not* the cuff torque alone: it is
//! the cuff torque plus what it takes to carry and accelerate the exo link.
//! That is what makes the WECC's torque PD physically right: driving the
//! measured torque to `τ_total = τ_interaction + τ_gravity` leaves the wearer
//! with `τ_int ≈ τ_interaction` (the desired interaction), up to the link
//! inertia `J_link·α` and the error of the controller's gravity model. Motor
//! inertia and friction are upstream of the gauge, so the PD compensates
//! them; link inertia it cannot see. The true cuff torque is
//! [`Plant::tau_interaction_nm`] (for analysis only; the device has no such
//! sensor). `tau_motor_nm` is `τ_m`, the output-referred motor torque the
//! MC derives from its current sensing.
//!
//! # Gravity of the exo
//!
//! Conventions of `tandem_control::wecc::gravity` (x forward, z up, absolute
//! segment angle from the downward vertical). A leg whose foot is off the
//! ground hangs from the trunk, assumed vertical: the hip holds thigh, shank
//! and foot, the knee shank and foot, the ankle the foot (point masses at
//! [`ExoMassParams`] offsets, which the controller's model lumps at the
//! axes). A stance leg stands on its foot plate, flat: each joint holds what
//! is above it — this leg's thigh and shank masses, the backpack (all of it
//! in single stance, the share of the foot loads in double stance) at its
//! centre of mass in the trunk frame pitched by the stance leg, and in single
//! stance the other leg's mass at the hip axis. The torques are the exact
//! gradient of the potential of that chain, so a suspended plant conserves
//! energy.
//!
//! # Integration
//!
//! 1 kHz fixed step (any `dt_s` in (0, 10 ms]), semi-implicit Euler: the
//! cuff torque is computed from the states at the start of the step and
//! applied to both sides, then velocities and angles are updated. Bit-for-bit
//! deterministic for a seed.
// Per-joint physics reads best indexed by joint: θ[i], ω[i], τ[i] side by side.
#![allow(clippy::needless_range_loop)]

use tandem_contract::{JointArray, Leg, N_JOINTS};

use crate::rng::Rng;
use crate::student::G_M_S2;
use crate::student::{
    ParamError, PointMass, Segment, Student, StudentParams, check_range, swing_potential,
};

/// How the MC drives one joint this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JointDriveInput {
    /// No voltage, open winding (control type 0): the joint is passive.
    Free,
    /// Stiff position hold at the angle where the hold began (control type 5,
    /// "stopped").
    Hold,
    /// PWM duty, % of the battery voltage, signed, ±100 (positive drives
    /// towards flexion). Saturated to ±100; a non-finite duty is treated as
    /// [`JointDriveInput::Free`] and counted.
    Duty(f64),
}

/// What the device's sensors see (before the MC's quantisation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    /// Exo joint angle (encoder), rad, flexion/dorsiflexion positive.
    pub theta_rad: JointArray,
    /// Exo joint velocity, rad/s.
    pub omega_rad_s: JointArray,
    /// Strain-gauge joint torque, Nm: the torque the actuator transmits into
    /// the link (cuff torque + exo link gravity + link inertia), positive
    /// towards flexion, with sensor noise. See the module docs.
    pub tau_joint_nm: JointArray,
    /// Motor torque referred to the joint, η·N·k_t·i, Nm.
    pub tau_motor_nm: JointArray,
    /// Heel pressure per foot (index: right 0, left 1), normalized 0..1.
    pub heel: [f64; 2],
    /// Toe pressure per foot, normalized 0..1.
    pub toe: [f64; 2],
    /// Battery voltage, V.
    pub battery_v: f64,
}

/// One actuator (motor, gear, joint friction).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorParams {
    /// Gear ratio N, > 0 (manual: 160).
    pub gear_ratio: f64,
    /// Torque constant k_t, Nm/A, = back-EMF constant k_e in V·s/rad
    /// (manual: 0.0375).
    pub torque_constant_nm_per_a: f64,
    /// Winding resistance R, Ω, > 0.
    pub winding_resistance_ohm: f64,
    /// Gear efficiency η in (0, 1], applied to the motor torque.
    pub gear_efficiency: f64,
    /// Rotor + wave generator inertia J_m, kg·m², at the motor.
    pub rotor_inertia_kg_m2: f64,
    /// Coulomb friction F_c at the joint, Nm, ≥ 0.
    pub coulomb_nm: f64,
    /// Viscous friction b at the joint, Nm·s/rad, ≥ 0.
    pub viscous_nm_s_per_rad: f64,
    /// Speed over which the Coulomb friction turns on, rad/s, > 0.
    pub friction_smoothing_rad_s: f64,
}

impl ActuatorParams {
    /// Defaults for a joint of `kind` (0 hip, 1 knee, 2 ankle).
    ///
    /// R = 0.55 Ω is chosen, not measured: with η = 0.75 it gives a stall
    /// torque at 100 % duty and 18.5 V of η·N·k_t·V/R ≈ 151 Nm, the manual's
    /// 152 Nm peak, and a no-load joint speed V/(N·k_e) ≈ 3.1 rad/s.
    /// J_m = 1.2·10⁻⁵ kg·m² (a flat brushless motor of this class plus the
    /// wave generator) reflects to N²·J_m ≈ 0.31 kg·m². Friction: Coulomb
    /// 2.6 / 2.6 / 1.8 Nm and viscous 1.5 / 1.5 / 1.0 Nm·s/rad (hip, knee,
    /// ankle) — about 1.7 / 1.7 / 1.2 % duty Coulomb, a little below the
    /// configured 2 / 2 / 1.5 %, as a real device differs from its fit.
    pub fn default_for(kind: usize) -> ActuatorParams {
        let (coulomb, viscous) = match kind {
            0 | 1 => (2.6, 1.5),
            _ => (1.8, 1.0),
        };
        ActuatorParams {
            gear_ratio: 160.0,
            torque_constant_nm_per_a: 0.0375,
            winding_resistance_ohm: 0.55,
            gear_efficiency: 0.75,
            rotor_inertia_kg_m2: 1.2e-5,
            coulomb_nm: coulomb,
            viscous_nm_s_per_rad: viscous,
            friction_smoothing_rad_s: 0.02,
        }
    }

    /// Joint torque of the motor, Nm, at duty `duty_pct` (%, ±100), battery
    /// `battery_v` (V) and joint speed `omega_rad_s`: η·N·k_t·(d·V − k_e·N·ω)/R.
    pub fn motor_torque_nm(&self, duty_pct: f64, battery_v: f64, omega_rad_s: f64) -> f64 {
        let n = self.gear_ratio;
        let k = self.torque_constant_nm_per_a;
        let volts = duty_pct.clamp(-100.0, 100.0) / 100.0 * battery_v;
        let current = (volts - k * n * omega_rad_s) / self.winding_resistance_ohm;
        self.gear_efficiency * n * k * current
    }

    /// Friction torque opposing motion at joint speed `omega_rad_s`, Nm.
    pub fn friction_nm(&self, omega_rad_s: f64) -> f64 {
        self.coulomb_nm * (omega_rad_s / self.friction_smoothing_rad_s).tanh()
            + self.viscous_nm_s_per_rad * omega_rad_s
    }

    /// Reflected motor inertia N²·J_m, kg·m².
    pub fn reflected_inertia_kg_m2(&self) -> f64 {
        self.gear_ratio.powi(2) * self.rotor_inertia_kg_m2
    }

    /// Joint torque per duty % at standstill, Nm/%.
    pub fn nm_per_pct(&self, battery_v: f64) -> f64 {
        self.motor_torque_nm(1.0, battery_v, 0.0)
    }

    /// The linear duty model a chirp identification (paper, Methods) would
    /// fit to this actuator unloaded at low speed: (viscous % per rad/s,
    /// Coulomb %). The viscous slope includes the back-EMF, which a voltage
    /// drive must supply to move at all: N·k_e/V ≈ 32 %/(rad/s) with the
    /// defaults, much more than the mechanical friction.
    pub fn equivalent_compensation(&self, battery_v: f64) -> (f64, f64) {
        let per_nm = 1.0 / self.nm_per_pct(battery_v);
        let emf = 100.0 * self.gear_ratio * self.torque_constant_nm_per_a / battery_v;
        (
            emf + self.viscous_nm_s_per_rad * per_nm,
            self.coulomb_nm * per_nm,
        )
    }

    fn validate(&self) -> Result<(), ParamError> {
        check_range(
            "plant.actuator.gear_ratio",
            self.gear_ratio,
            1.0,
            1000.0,
            "a ratio within 1..1000 (Exo-H3: 160)",
        )?;
        check_range(
            "plant.actuator.torque_constant_nm_per_a",
            self.torque_constant_nm_per_a,
            1e-4,
            1.0,
            "a torque constant in Nm/A within 0.0001..1 (Exo-H3: 0.0375)",
        )?;
        check_range(
            "plant.actuator.winding_resistance_ohm",
            self.winding_resistance_ohm,
            0.01,
            100.0,
            "a resistance in ohm within 0.01..100",
        )?;
        check_range(
            "plant.actuator.gear_efficiency",
            self.gear_efficiency,
            0.05,
            1.0,
            "an efficiency within 0.05..1",
        )?;
        check_range(
            "plant.actuator.rotor_inertia_kg_m2",
            self.rotor_inertia_kg_m2,
            0.0,
            1e-2,
            "an inertia in kg*m^2 within 0..0.01 at the motor",
        )?;
        check_range(
            "plant.actuator.coulomb_nm",
            self.coulomb_nm,
            0.0,
            50.0,
            "a friction torque in Nm within 0..50",
        )?;
        check_range(
            "plant.actuator.viscous_nm_s_per_rad",
            self.viscous_nm_s_per_rad,
            0.0,
            100.0,
            "a viscous friction in Nm*s/rad within 0..100",
        )?;
        check_range(
            "plant.actuator.friction_smoothing_rad_s",
            self.friction_smoothing_rad_s,
            1e-3,
            1.0,
            "a speed in rad/s within 0.001..1 (e.g. 0.02)",
        )
    }
}

/// Masses and geometry of the exoskeleton (one leg unless stated), the
/// plant's truth. Masses are Technaid's 17 kg split as in the controller's
/// default model; the centre-of-mass offsets are where the plant and the
/// controller's lumped model differ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExoMassParams {
    /// Hip axis to knee axis, m.
    pub thigh_length_m: f64,
    /// Knee axis to ankle axis, m.
    pub shank_length_m: f64,
    /// Backpack + battery (both legs share it), kg.
    pub backpack_mass_kg: f64,
    /// Backpack centre of mass above / forward of the hip axis, trunk frame, m.
    pub backpack_com_up_m: f64,
    pub backpack_com_forward_m: f64,
    /// Hip actuator + thigh link, kg, its centre of mass along the thigh
    /// from the hip axis, m.
    pub thigh_mass_kg: f64,
    pub thigh_com_m: f64,
    /// Knee actuator + shank link, kg, its centre of mass along the shank
    /// from the knee axis, m.
    pub shank_mass_kg: f64,
    pub shank_com_m: f64,
    /// Foot plate + ankle actuator, kg; centre of mass forward of / below the
    /// ankle axis, m.
    pub foot_mass_kg: f64,
    pub foot_com_forward_m: f64,
    pub foot_com_down_m: f64,
}

impl Default for ExoMassParams {
    /// 5.8 + 2·(2.5 + 2.2 + 0.9) = 17.0 kg, links 0.42 m. Offsets: the link
    /// tubes move the thigh and shank centres 4 cm below the actuator axes;
    /// the foot centre is 6 cm forward and 4 cm below the ankle (the
    /// controller's default model assumes 0 / 0 / 5 / 5 cm).
    fn default() -> Self {
        ExoMassParams {
            thigh_length_m: 0.42,
            shank_length_m: 0.42,
            backpack_mass_kg: 5.8,
            backpack_com_up_m: 0.12,
            backpack_com_forward_m: -0.10,
            thigh_mass_kg: 2.5,
            thigh_com_m: 0.04,
            shank_mass_kg: 2.2,
            shank_com_m: 0.04,
            foot_mass_kg: 0.9,
            foot_com_forward_m: 0.06,
            foot_com_down_m: 0.04,
        }
    }
}

impl ExoMassParams {
    /// Total mass, kg.
    pub fn total_mass_kg(&self) -> f64 {
        self.backpack_mass_kg + 2.0 * (self.thigh_mass_kg + self.shank_mass_kg + self.foot_mass_kg)
    }

    /// Point masses of one hanging leg (for [`swing_potential`]).
    pub fn point_masses(&self) -> [PointMass; 3] {
        [
            PointMass {
                mass_kg: self.thigh_mass_kg,
                on: Segment::Thigh,
                along_m: self.thigh_com_m,
                down_m: 0.0,
            },
            PointMass {
                mass_kg: self.shank_mass_kg,
                on: Segment::Shank,
                along_m: self.shank_com_m,
                down_m: 0.0,
            },
            PointMass {
                mass_kg: self.foot_mass_kg,
                on: Segment::Foot,
                along_m: self.foot_com_forward_m,
                down_m: self.foot_com_down_m,
            },
        ]
    }

    fn validate(&self) -> Result<(), ParamError> {
        const LEN: &str = "a length in m within 0.2..0.7 (measured on the fitted exoskeleton)";
        const OFF: &str = "an offset in m within -0.3..0.3";
        const MASS: &str = "a mass in kg within 0..20";
        check_range(
            "plant.exo.thigh_length_m",
            self.thigh_length_m,
            0.2,
            0.7,
            LEN,
        )?;
        check_range(
            "plant.exo.shank_length_m",
            self.shank_length_m,
            0.2,
            0.7,
            LEN,
        )?;
        for (f, v) in [
            ("plant.exo.backpack_mass_kg", self.backpack_mass_kg),
            ("plant.exo.thigh_mass_kg", self.thigh_mass_kg),
            ("plant.exo.shank_mass_kg", self.shank_mass_kg),
            ("plant.exo.foot_mass_kg", self.foot_mass_kg),
        ] {
            check_range(f, v, 0.0, 20.0, MASS)?;
        }
        for (f, v) in [
            ("plant.exo.backpack_com_up_m", self.backpack_com_up_m),
            (
                "plant.exo.backpack_com_forward_m",
                self.backpack_com_forward_m,
            ),
            ("plant.exo.thigh_com_m", self.thigh_com_m),
            ("plant.exo.shank_com_m", self.shank_com_m),
            ("plant.exo.foot_com_forward_m", self.foot_com_forward_m),
            ("plant.exo.foot_com_down_m", self.foot_com_down_m),
        ] {
            check_range(f, v, -0.3, 0.3, OFF)?;
        }
        Ok(())
    }
}

/// Everything about the plant except the student. Per-kind arrays are
/// (hip, knee, ankle), the same for both legs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantParams {
    pub actuator: [ActuatorParams; 3],
    pub exo: ExoMassParams,
    /// Link structure inertia about each joint beyond the point masses,
    /// kg·m², ≥ 0.
    pub link_inertia_kg_m2: [f64; 3],
    /// Cuff (strap + soft tissue) stiffness k_c, Nm/rad, > 0.
    pub cuff_stiffness_nm_per_rad: [f64; 3],
    /// Cuff damping b_c, Nm·s/rad, ≥ 0.
    pub cuff_damping_nm_s_per_rad: [f64; 3],
    /// Mechanical end stops, rad (the Exo-H3's range of motion).
    pub rom_min_rad: [f64; 3],
    pub rom_max_rad: [f64; 3],
    /// End-stop stiffness, Nm/rad, and damping while in contact, Nm·s/rad.
    pub stop_stiffness_nm_per_rad: f64,
    pub stop_damping_nm_s_per_rad: f64,
    /// Battery voltage, V, constant (the sag under load is not modelled).
    pub battery_v: f64,
    /// Strain-gauge noise SD, Nm (the device resolves 0.1 Nm).
    pub gauge_noise_sd_nm: f64,
    /// Cuff slack per kind, rad, ≥ 0 (module docs, "Cuff"): half-width of
    /// the relative rotation the straps and soft tissue take up before the
    /// cuff carries its stiffness; 0 = a linear cuff.
    pub cuff_slack_rad: [f64; 3],
    /// SD of each gauge's residual offset after taring, Nm, drawn once
    /// per joint from the seed (0: none).
    pub gauge_offset_sd_nm: f64,
    /// SD of each gauge's slow drift (an Ornstein–Uhlenbeck process), Nm
    /// (0: none), and its time constant, s.
    pub gauge_drift_sd_nm: f64,
    pub gauge_drift_time_s: f64,
    /// Foot pressure noise SD, normalized units.
    pub pressure_noise_sd: f64,
    /// The MC's position hold ([`JointDriveInput::Hold`]): duty % per rad
    /// of error and % per rad/s of speed.
    pub hold_kp_pct_per_rad: f64,
    pub hold_kd_pct_s_per_rad: f64,
}

impl Default for PlantParams {
    /// Cuff stiffness 600 / 500 / 300 Nm/rad and damping 2 / 1.5 / 0.5
    /// Nm·s/rad (hip, knee, ankle): straps over soft tissue, of the order
    /// reported for lower-limb exoskeleton cuffs. Link structure 0.05 /
    /// 0.03 / 0.005 kg·m². Battery 18.5 V (a 5S Li-ion pack at nominal, next
    /// to the motors' 18 V rating). Hold: 300 %/rad (≈ 450 Nm/rad) with
    /// 5 %·s/rad.
    fn default() -> Self {
        PlantParams {
            actuator: [0, 1, 2].map(ActuatorParams::default_for),
            exo: ExoMassParams::default(),
            link_inertia_kg_m2: [0.05, 0.03, 0.005],
            cuff_stiffness_nm_per_rad: [600.0, 500.0, 300.0],
            cuff_damping_nm_s_per_rad: [2.0, 1.5, 0.5],
            rom_min_rad: [-30f64.to_radians(), -5f64.to_radians(), -30f64.to_radians()],
            rom_max_rad: [105f64.to_radians(), 105f64.to_radians(), 30f64.to_radians()],
            stop_stiffness_nm_per_rad: 2000.0,
            stop_damping_nm_s_per_rad: 5.0,
            battery_v: 18.5,
            gauge_noise_sd_nm: 0.05,
            cuff_slack_rad: [0.0; 3],
            gauge_offset_sd_nm: 0.0,
            gauge_drift_sd_nm: 0.0,
            gauge_drift_time_s: 120.0,
            pressure_noise_sd: 0.02,
            hold_kp_pct_per_rad: 300.0,
            hold_kd_pct_s_per_rad: 5.0,
        }
    }
}

impl PlantParams {
    /// Checks every field; the error names the field, its value and the fix.
    pub fn validate(&self) -> Result<(), ParamError> {
        for a in &self.actuator {
            a.validate()?;
        }
        self.exo.validate()?;
        for k in 0..3 {
            check_range(
                "plant.link_inertia_kg_m2",
                self.link_inertia_kg_m2[k],
                0.0,
                5.0,
                "an inertia in kg*m^2 within 0..5",
            )?;
            check_range(
                "plant.cuff_stiffness_nm_per_rad",
                self.cuff_stiffness_nm_per_rad[k],
                10.0,
                5000.0,
                "a stiffness in Nm/rad within 10..5000 (e.g. 300-800)",
            )?;
            check_range(
                "plant.cuff_damping_nm_s_per_rad",
                self.cuff_damping_nm_s_per_rad[k],
                0.0,
                20.0,
                "a damping in Nm*s/rad within 0..20",
            )?;
            check_range(
                "plant.rom_min_rad",
                self.rom_min_rad[k],
                -2.0,
                0.0,
                "an angle in rad within -2..0",
            )?;
            check_range(
                "plant.rom_max_rad",
                self.rom_max_rad[k],
                0.0,
                2.5,
                "an angle in rad within 0..2.5",
            )?;
        }
        check_range(
            "plant.stop_stiffness_nm_per_rad",
            self.stop_stiffness_nm_per_rad,
            0.0,
            10_000.0,
            "a stiffness in Nm/rad within 0..10000",
        )?;
        check_range(
            "plant.stop_damping_nm_s_per_rad",
            self.stop_damping_nm_s_per_rad,
            0.0,
            50.0,
            "a damping in Nm*s/rad within 0..50",
        )?;
        check_range(
            "plant.battery_v",
            self.battery_v,
            5.0,
            30.0,
            "a voltage in V within 5..30 (Exo-H3 motors: 18 V nominal)",
        )?;
        check_range(
            "plant.gauge_noise_sd_nm",
            self.gauge_noise_sd_nm,
            0.0,
            5.0,
            "a noise SD in Nm within 0..5",
        )?;
        for k in 0..3 {
            check_range(
                "plant.cuff_slack_rad",
                self.cuff_slack_rad[k],
                0.0,
                0.2,
                "a slack in rad within 0..0.2 (e.g. 0.026 = 1.5 deg)",
            )?;
        }
        check_range(
            "plant.gauge_offset_sd_nm",
            self.gauge_offset_sd_nm,
            0.0,
            5.0,
            "an offset SD in Nm within 0..5",
        )?;
        check_range(
            "plant.gauge_drift_sd_nm",
            self.gauge_drift_sd_nm,
            0.0,
            5.0,
            "a drift SD in Nm within 0..5",
        )?;
        check_range(
            "plant.gauge_drift_time_s",
            self.gauge_drift_time_s,
            1.0,
            3600.0,
            "a time constant in s within 1..3600",
        )?;
        check_range(
            "plant.pressure_noise_sd",
            self.pressure_noise_sd,
            0.0,
            0.5,
            "a noise SD within 0..0.5",
        )?;
        check_range(
            "plant.hold_kp_pct_per_rad",
            self.hold_kp_pct_per_rad,
            0.0,
            5000.0,
            "a gain in %/rad within 0..5000",
        )?;
        check_range(
            "plant.hold_kd_pct_s_per_rad",
            self.hold_kd_pct_s_per_rad,
            0.0,
            100.0,
            "a gain in %*s/rad within 0..100",
        )
    }

    /// Exo joint inertia per kind (hip, knee, ankle), kg·m²: reflected motor
    /// inertia, link structure, and the distal exo masses with the leg
    /// straight.
    pub fn exo_inertia_kg_m2(&self) -> [f64; 3] {
        let e = &self.exo;
        let (lt, ls) = (e.thigh_length_m, e.shank_length_m);
        let rf2 = e.foot_com_forward_m.powi(2) + e.foot_com_down_m.powi(2);
        let masses = [
            e.thigh_mass_kg * e.thigh_com_m.powi(2)
                + e.shank_mass_kg * (lt + e.shank_com_m).powi(2)
                + e.foot_mass_kg * ((lt + ls).powi(2) + rf2),
            e.shank_mass_kg * e.shank_com_m.powi(2) + e.foot_mass_kg * (ls.powi(2) + rf2),
            e.foot_mass_kg * rf2,
        ];
        [0, 1, 2].map(|k| {
            self.actuator[k].reflected_inertia_kg_m2() + self.link_inertia_kg_m2[k] + masses[k]
        })
    }
}

/// Mode tag for latching the hold angle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Free,
    Hold,
    Duty,
}

/// The exoskeleton with the student inside. [`Plant::step`] allocates
/// nothing.
#[derive(Debug, Clone)]
pub struct Plant {
    params: PlantParams,
    student: Student,
    inertia: [f64; 3],
    masses: [PointMass; 3],
    theta: JointArray,
    omega: JointArray,
    mode: [Mode; N_JOINTS],
    hold_rad: JointArray,
    tau_gauge: JointArray,
    tau_motor: JointArray,
    tau_int: JointArray,
    heel: [f64; 2],
    toe: [f64; 2],
    rng: Rng,
    /// Gauge offsets and drifts, Nm, and their own noise stream.
    gauge_offset: JointArray,
    gauge_drift: JointArray,
    gauge_rng: Rng,
    rejected: u64,
}

/// The cuff's spring deflection for a relative rotation `x` with slack
/// `s` (rad): `x − s·tanh(x/s)`, slope 0 at rest and 1 beyond the slack;
/// `x` itself for `s` = 0. And the slope, which scales the cuff damping
/// (slack straps carry no damping either).
fn cuff_deflection(x: f64, s: f64) -> (f64, f64) {
    if s <= 0.0 {
        return (x, 1.0);
    }
    let t = (x / s).tanh();
    (x - s * t, t * t)
}

/// Potential of [`cuff_deflection`] per unit stiffness, J·rad/Nm:
/// x²/2 − s²·ln cosh(x/s).
fn cuff_potential(x: f64, s: f64) -> f64 {
    if s <= 0.0 {
        return 0.5 * x * x;
    }
    let a = (x / s).abs();
    // ln cosh a = a + ln(1 + e^(−2a)) − ln 2, stable for large a.
    0.5 * x * x - s * s * (a + (-2.0 * a).exp().ln_1p() - core::f64::consts::LN_2)
}

impl Plant {
    /// A plant with the student drawn from `seed`, the exo on the
    /// student's intended starting pose.
    pub fn new(
        params: PlantParams,
        student: StudentParams,
        seed: u64,
    ) -> Result<Plant, ParamError> {
        params.validate()?;
        let student = Student::new(student, seed)?;
        let mut p = Plant {
            params,
            inertia: params.exo_inertia_kg_m2(),
            masses: params.exo.point_masses(),
            theta: student.theta_rad(),
            omega: student.omega_rad_s(),
            student,
            mode: [Mode::Free; N_JOINTS],
            hold_rad: [0.0; N_JOINTS],
            tau_gauge: [0.0; N_JOINTS],
            tau_motor: [0.0; N_JOINTS],
            tau_int: [0.0; N_JOINTS],
            heel: [0.0; 2],
            toe: [0.0; 2],
            rng: Rng::stream(seed, 0x91a),
            gauge_offset: [0.0; N_JOINTS],
            gauge_drift: [0.0; N_JOINTS],
            gauge_rng: Rng::stream(seed, 0x91b),
            rejected: 0,
        };
        if params.gauge_offset_sd_nm > 0.0 || params.gauge_drift_sd_nm > 0.0 {
            for i in 0..N_JOINTS {
                p.gauge_offset[i] = params.gauge_offset_sd_nm * p.gauge_rng.normal();
                p.gauge_drift[i] = params.gauge_drift_sd_nm * p.gauge_rng.normal();
            }
        }
        p.tau_gauge = p.exo_gravity_hold_nm();
        p.update_pressure();
        Ok(p)
    }

    /// One step of `dt_s` (in (0, 0.01] s; otherwise rejected, counted,
    /// state unchanged) with `drive` per joint.
    pub fn step(&mut self, dt_s: f64, drive: &[JointDriveInput; N_JOINTS]) {
        if !(dt_s.is_finite() && dt_s > 0.0 && dt_s <= 0.01) {
            self.rejected += 1;
            return;
        }
        // Student holds only fixed-size arrays: this copy does not allocate.
        let saved = (self.theta, self.student.clone());
        let p = self.params;
        let th_s = self.student.theta_rad();
        let om_s = self.student.omega_rad_s();
        for i in 0..N_JOINTS {
            let k = i % 3;
            let (x, slope) = cuff_deflection(self.theta[i] - th_s[i], p.cuff_slack_rad[k]);
            self.tau_int[i] = p.cuff_stiffness_nm_per_rad[k] * x
                + slope * p.cuff_damping_nm_s_per_rad[k] * (self.omega[i] - om_s[i]);
        }
        if p.gauge_drift_sd_nm > 0.0 {
            let a = dt_s / p.gauge_drift_time_s;
            let w = p.gauge_drift_sd_nm * (2.0 * a).sqrt();
            for d in &mut self.gauge_drift {
                *d += -a * *d + w * self.gauge_rng.normal();
            }
        }
        self.student.step(dt_s, &self.tau_int);
        let g_hold = self.exo_gravity_hold_nm();
        for i in 0..N_JOINTS {
            let k = i % 3;
            let a = &p.actuator[k];
            let (mode, duty) = match drive[i] {
                JointDriveInput::Free => (Mode::Free, None),
                JointDriveInput::Duty(d) if d.is_finite() => (Mode::Duty, Some(d)),
                JointDriveInput::Duty(_) => {
                    self.rejected += 1;
                    (Mode::Free, None)
                }
                JointDriveInput::Hold => {
                    if self.mode[i] != Mode::Hold {
                        self.hold_rad[i] = self.theta[i];
                    }
                    let d = p.hold_kp_pct_per_rad * (self.hold_rad[i] - self.theta[i])
                        - p.hold_kd_pct_s_per_rad * self.omega[i];
                    (Mode::Hold, Some(d))
                }
            };
            self.mode[i] = mode;
            let tau_m = match duty {
                Some(d) => a.motor_torque_nm(d, p.battery_v, self.omega[i]),
                None => 0.0,
            };
            let tau_f = a.friction_nm(self.omega[i]);
            let tau_stop = self.stop_torque_nm(i);
            let alpha = (tau_m - tau_f - g_hold[i] - self.tau_int[i] + tau_stop) / self.inertia[k];
            self.omega[i] += alpha * dt_s;
            self.theta[i] += self.omega[i] * dt_s;
            self.tau_motor[i] = tau_m;
            self.tau_gauge[i] = tau_m - tau_f - a.reflected_inertia_kg_m2() * alpha
                + p.gauge_noise_sd_nm * self.rng.normal()
                + self.gauge_offset[i]
                + self.gauge_drift[i];
        }
        self.update_pressure();
        let finite = self
            .theta
            .iter()
            .chain(&self.omega)
            .chain(&self.tau_gauge)
            .all(|v| v.is_finite())
            && self.student.theta_rad().iter().all(|v| v.is_finite());
        if !finite {
            // Never let a blow-up reach the readout: back to the last good
            // state, at rest.
            self.rejected += 1;
            self.theta = saved.0;
            self.omega = [0.0; N_JOINTS];
            self.student = saved.1;
            self.tau_gauge = [0.0; N_JOINTS];
            self.tau_motor = [0.0; N_JOINTS];
            self.tau_int = [0.0; N_JOINTS];
        }
    }

    fn stop_torque_nm(&self, i: usize) -> f64 {
        let p = &self.params;
        let k = i % 3;
        let lo = p.rom_min_rad[k] - self.theta[i];
        let hi = self.theta[i] - p.rom_max_rad[k];
        if lo > 0.0 {
            p.stop_stiffness_nm_per_rad * lo - p.stop_damping_nm_s_per_rad * self.omega[i]
        } else if hi > 0.0 {
            -p.stop_stiffness_nm_per_rad * hi - p.stop_damping_nm_s_per_rad * self.omega[i]
        } else {
            0.0
        }
    }

    fn update_pressure(&mut self) {
        for leg in [Leg::Right, Leg::Left] {
            let (h, t) = self.student.foot_load(leg);
            let sd = self.params.pressure_noise_sd;
            self.heel[leg as usize] = (h + sd * self.rng.normal()).clamp(0.0, 1.0);
            self.toe[leg as usize] = (t + sd * self.rng.normal()).clamp(0.0, 1.0);
        }
    }

    fn leg_angles(&self, leg: Leg) -> [f64; 3] {
        let b = leg as usize * 3;
        [self.theta[b], self.theta[b + 1], self.theta[b + 2]]
    }

    /// Torque that holds the exo's own masses against gravity at the
    /// current pose and contact, Nm, positive towards flexion (module docs).
    pub fn exo_gravity_hold_nm(&self) -> JointArray {
        let e = &self.params.exo;
        let lengths = [e.thigh_length_m, e.shank_length_m];
        let contact = [
            self.student.in_stance(Leg::Right),
            self.student.in_stance(Leg::Left),
        ];
        let (lr, ll) = (
            self.student.foot_load(Leg::Right),
            self.student.foot_load(Leg::Left),
        );
        let (wr, wl) = (lr.0 + lr.1, ll.0 + ll.1);
        let right_share = if wr + wl > 1e-9 { wr / (wr + wl) } else { 0.5 };
        let leg_mass = e.thigh_mass_kg + e.shank_mass_kg + e.foot_mass_kg;
        let mut out = [0.0; N_JOINTS];
        for leg in [Leg::Right, Leg::Left] {
            let q = self.leg_angles(leg);
            let l = leg as usize;
            let g = if contact[l] {
                let double = contact[1 - l];
                let share = if !double {
                    1.0
                } else if leg == Leg::Right {
                    right_share
                } else {
                    1.0 - right_share
                };
                let other = if double { 0.0 } else { leg_mass };
                stance_hold_nm(e, q, share, other)
            } else {
                swing_potential(q, lengths, &self.masses).1
            };
            out[l * 3..l * 3 + 3].copy_from_slice(&g);
        }
        out
    }

    /// The duty % that cancels the back-EMF, friction and exo gravity with
    /// the plant's true parameters at the current state: a best-case
    /// transparent drive for tests and benchmarks (the real controller only
    /// has its own identified models).
    pub fn ideal_compensation_duty_pct(&self) -> JointArray {
        let g = self.exo_gravity_hold_nm();
        let v = self.params.battery_v;
        let mut duty = [0.0; N_JOINTS];
        for i in 0..N_JOINTS {
            let a = &self.params.actuator[i % 3];
            let torque = g[i] + a.friction_nm(self.omega[i]);
            let volts = torque * a.winding_resistance_ohm
                / (a.gear_efficiency * a.gear_ratio * a.torque_constant_nm_per_a)
                + a.torque_constant_nm_per_a * a.gear_ratio * self.omega[i];
            duty[i] = (100.0 * volts / v).clamp(-100.0, 100.0);
        }
        duty
    }

    /// The sensors' view.
    pub fn readout(&self) -> PlantState {
        PlantState {
            theta_rad: self.theta,
            omega_rad_s: self.omega,
            tau_joint_nm: self.tau_gauge,
            tau_motor_nm: self.tau_motor,
            heel: self.heel,
            toe: self.toe,
            battery_v: self.params.battery_v,
        }
    }

    /// Battery voltage, V.
    pub fn battery_v(&self) -> f64 {
        self.params.battery_v
    }

    /// True cuff torque the exo applied to the wearer in the last step, Nm,
    /// positive towards flexion (analysis only; no device sensor has it).
    pub fn tau_interaction_nm(&self) -> JointArray {
        self.tau_int
    }

    pub fn student(&self) -> &Student {
        &self.student
    }

    pub fn student_mut(&mut self) -> &mut Student {
        &mut self.student
    }

    pub fn params(&self) -> &PlantParams {
        &self.params
    }

    /// Exo joint inertia per kind, kg·m².
    pub fn exo_inertia_kg_m2(&self) -> [f64; 3] {
        self.inertia
    }

    /// Sets the exo joint state (rad, rad/s); the student's is set through
    /// [`Plant::student_mut`].
    pub fn set_exo_state(&mut self, theta_rad: &JointArray, omega_rad_s: &JointArray) {
        self.theta = *theta_rad;
        self.omega = *omega_rad_s;
    }

    /// Steps rejected (bad `dt_s`, non-finite duty, numerical blow-up).
    pub fn rejected_inputs(&self) -> u64 {
        self.rejected
    }

    /// Total mechanical energy of exo and student, J: kinetic, gravity
    /// (legs off the ground), cuff and end-stop springs. Conserved without
    /// friction and damping when the student has no ground contact.
    pub fn mechanical_energy_j(&self) -> f64 {
        let p = &self.params;
        let e = &p.exo;
        let th_s = self.student.theta_rad();
        let mut energy = self.student.mechanical_energy_j();
        for i in 0..N_JOINTS {
            let k = i % 3;
            energy += 0.5 * self.inertia[k] * self.omega[i].powi(2);
            energy += p.cuff_stiffness_nm_per_rad[k]
                * cuff_potential(self.theta[i] - th_s[i], p.cuff_slack_rad[k]);
            let pen = (p.rom_min_rad[k] - self.theta[i]).max(self.theta[i] - p.rom_max_rad[k]);
            if pen > 0.0 {
                energy += 0.5 * p.stop_stiffness_nm_per_rad * pen * pen;
            }
        }
        for leg in [Leg::Right, Leg::Left] {
            if !self.student.in_stance(leg) {
                energy += swing_potential(
                    self.leg_angles(leg),
                    [e.thigh_length_m, e.shank_length_m],
                    &self.masses,
                )
                .0;
            }
        }
        energy
    }
}

/// Holding torque of a stance leg standing flat on its foot plate, Nm, for
/// leg angles `q` = (hip, knee, ankle): this leg's thigh and shank masses,
/// `backpack_share` of the backpack, and `other_leg_kg` at the hip axis.
/// Gradient of the chain's potential: φ_shank = −ankle, φ_thigh = φ_shank +
/// knee, trunk pitch φ_trunk = φ_thigh − hip.
pub fn stance_hold_nm(
    e: &ExoMassParams,
    q: [f64; 3],
    backpack_share: f64,
    other_leg_kg: f64,
) -> [f64; 3] {
    let (ls, lt) = (e.shank_length_m, e.thigh_length_m);
    let phi_s = -q[2];
    let phi_t = phi_s + q[1];
    let phi_tr = phi_t - q[0];
    let (ss, _) = phi_s.sin_cos();
    let (st, _) = phi_t.sin_cos();
    let (sr, cr) = phi_tr.sin_cos();
    let g = G_M_S2;
    // dV/dφ_s, dV/dφ_t, dV/dφ_trunk.
    let mut ds = 0.0;
    let mut dt = 0.0;
    // Shank mass, `shank_com_m` below the knee: z = (L_s − c)·cos φ_s.
    ds -= g * e.shank_mass_kg * (ls - e.shank_com_m) * ss;
    // Thigh mass: z = L_s cos φ_s + (L_t − c) cos φ_t.
    ds -= g * e.thigh_mass_kg * ls * ss;
    dt -= g * e.thigh_mass_kg * (lt - e.thigh_com_m) * st;
    // Masses at the hip axis and the backpack: z_hip = L_s cos φ_s + L_t cos φ_t.
    let m_hip = other_leg_kg + backpack_share * e.backpack_mass_kg;
    ds -= g * m_hip * ls * ss;
    dt -= g * m_hip * lt * st;
    let m_bp = backpack_share * e.backpack_mass_kg;
    let dr = g * m_bp * (e.backpack_com_forward_m * cr - e.backpack_com_up_m * sr);
    // ∂φ_s/∂q = (0, 0, −1), ∂φ_t/∂q = (0, 1, −1), ∂φ_trunk/∂q = (−1, 1, −1).
    [-dr, dt + dr, -ds - dt - dr]
}

#[cfg(test)]
mod tests;
