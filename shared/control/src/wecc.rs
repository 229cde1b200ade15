//! Whole-exoskeleton closed-loop compensation, WECC (paper, Methods, "Whole
//! Body Control of Exoskeleton").
//!
//! Per 100 Hz cycle: detect the stance state from the footplate pressures,
//! compute the whole-body gravity torques for that stance ([`gravity`]), add
//! them to the interaction torque (already bounded by the wecc input guard),
//! and run the joint torque PD to a PWM duty % ([`drive`]). Friction
//! compensation is not added here: can-io adds [`friction_duty`] at 1 kHz
//! with the freshest joint velocity, so it is controller-independent as in
//! the paper.
//!
//! Units: rad, rad/s, Nm, duty % of full PWM; joint order and signs as in
//! [`crate::Joint`] (flexion and dorsiflexion positive). Geometric
//! conventions of the gravity model are in [`gravity`].

pub mod drive;
pub mod gravity;
pub mod stance;

use core::fmt;

pub use drive::{FrictionParams, TorquePd, TorquePdParams, friction_duty, saturate_duty};
pub use gravity::{GravityModel, gravity_torques};
pub use stance::{
    SHARE_SMOOTHING_PRESSURE, StanceDetector, StanceParams, right_share_from_pressure,
};

use crate::{DT_CONTROL_S, Joint, JointArray, N_JOINTS};

/// Which feet are on the ground (the wire code lives in the contract).
pub use tandem_contract::codes::Stance;

/// A WECC parameter that cannot be used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WeccError {
    /// `field` (of `joint`, if per joint) is `value`, outside `expected`.
    InvalidParameter {
        field: &'static str,
        joint: Option<Joint>,
        value: f64,
        expected: &'static str,
    },
    /// The stance release threshold is not below the contact threshold.
    ThresholdOrder { on: f64, off: f64 },
}

impl fmt::Display for WeccError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WeccError::InvalidParameter {
                field,
                joint,
                value,
                expected,
            } => {
                write!(f, "wecc: {field}")?;
                if let Some(j) = joint {
                    write!(f, " of {}", j.name())?;
                }
                write!(f, " is {value}; set it to {expected}")
            }
            WeccError::ThresholdOrder { on, off } => write!(
                f,
                "wecc: stance.off_threshold {off} is not below stance.on_threshold {on}; \
                 set off_threshold lower than on_threshold (e.g. 0.08 and 0.15)"
            ),
        }
    }
}

impl std::error::Error for WeccError {}

/// Everything the WECC step needs to be configured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeccParams {
    /// Lumped-mass model of the fitted exoskeleton.
    pub gravity: GravityModel,
    /// Footplate contact detection.
    pub stance: StanceParams,
    /// Torque PD gains per joint, [`Joint`] order.
    pub pd: [TorquePdParams; N_JOINTS],
    /// Duty saturation of the PD output, %, in (0, 100]. can-io saturates
    /// again after adding friction (its own, independent layer).
    pub max_duty_pct: f64,
    /// Whether the gravity torques are added to the interaction torque; off
    /// for identification runs (links horizontal) and for debugging.
    pub gravity_enabled: bool,
}

impl Default for WeccParams {
    /// Default model, stance and PD starting points, 80 % duty limit,
    /// gravity compensation on.
    fn default() -> Self {
        WeccParams {
            gravity: GravityModel::default(),
            stance: StanceParams::default(),
            pd: [TorquePdParams::default(); N_JOINTS],
            max_duty_pct: 80.0,
            gravity_enabled: true,
        }
    }
}

impl WeccParams {
    /// Checks every part, for the 100 Hz cycle.
    pub fn validate(&self) -> Result<(), WeccError> {
        self.gravity.validate()?;
        self.stance.validate()?;
        for j in Joint::ALL {
            self.pd[j.index()].check(Some(j), DT_CONTROL_S)?;
        }
        let m = self.max_duty_pct;
        if !(m.is_finite() && m > 0.0 && m <= 100.0) {
            return Err(WeccError::InvalidParameter {
                field: "max_duty_pct",
                joint: None,
                value: m,
                expected: "a duty limit in (0, 100] %",
            });
        }
        Ok(())
    }
}

/// One cycle's input.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WeccInput {
    /// Interaction torque from the plugged-in controller, Nm, already rate-
    /// and magnitude-bounded by the wecc input guard.
    pub tau_interaction_nm: JointArray,
    /// Measured joint angles, rad.
    pub theta_rad: JointArray,
    /// Measured joint velocities, rad/s. Not used by the static gravity model
    /// (friction, which needs them, is added in can-io); carried so that the
    /// step sees the whole state sample.
    pub omega_rad_s: JointArray,
    /// Strain-gauge joint torque, Nm (0.1 Nm resolution on the Exo-H3).
    pub tau_measured_nm: JointArray,
    /// Heel pressure, normalized 0..1, `[right, left]`.
    pub heel: [f64; 2],
    /// Toe pressure, normalized 0..1, `[right, left]`.
    pub toe: [f64; 2],
}

/// One cycle's output.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WeccOutput {
    /// Drive command, duty %, saturated to `max_duty_pct`; friction NOT
    /// included (can-io adds it).
    pub duty_pct: JointArray,
    /// Gravity torques of the model for this cycle's stance, Nm; reported
    /// even when compensation is disabled.
    pub tau_gravity_nm: JointArray,
    /// Torque the PD tracks, Nm: interaction + gravity (if enabled).
    pub tau_total_nm: JointArray,
    /// Debounced stance state used by the gravity model.
    pub stance: Stance,
    /// Fraction of the backpack weight on the right leg from the foot
    /// pressures, in \[0, 1\]; used by the model in double stance only.
    pub right_share: f64,
}

/// The WECC step: stance → gravity → PD → saturated duty.
///
/// Safe values on bad input (each counted in [`Wecc::rejected_inputs`]):
/// * a non-finite joint angle: the previous cycle's gravity torques are held
///   (zero before the first valid cycle); dropping the compensation in one
///   cycle would jolt the patient, and can-io's ROM and telemetry checks
///   handle a sensor that stays bad;
/// * a non-finite interaction torque: 0 Nm (transparent) for that joint;
/// * a non-finite pressure: that foot's contact and the right share are held;
/// * a non-finite measured torque, or an overflowing total: 0 % duty for that
///   joint.
#[derive(Debug, Clone)]
pub struct Wecc {
    params: WeccParams,
    stance: StanceDetector,
    pd: TorquePd,
    last_gravity_nm: JointArray,
    right_share: f64,
    rejected: u64,
}

impl Wecc {
    /// Validates `params` and starts with no contact and a 0.5 share.
    pub fn new(params: WeccParams) -> Result<Self, WeccError> {
        params.validate()?;
        Ok(Wecc {
            stance: StanceDetector::new(params.stance)?,
            pd: TorquePd::new(params.pd, DT_CONTROL_S)?,
            params,
            last_gravity_nm: [0.0; N_JOINTS],
            right_share: 0.5,
            rejected: 0,
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &WeccParams {
        &self.params
    }

    /// Replaces the PD gains live (filter state kept).
    pub fn set_pd(&mut self, pd: [TorquePdParams; N_JOINTS]) -> Result<(), WeccError> {
        let mut p = self.params;
        p.pd = pd;
        p.validate()?;
        self.pd.set_params(pd)?;
        self.params = p;
        Ok(())
    }

    /// Turns gravity compensation on or off.
    pub fn set_gravity_enabled(&mut self, enabled: bool) {
        self.params.gravity_enabled = enabled;
    }

    /// One 100 Hz cycle.
    pub fn step(&mut self, input: &WeccInput) -> WeccOutput {
        let stance = self.stance.step(input.heel, input.toe);
        // Non-finite pressures are already counted by the stance detector.
        if let Some(share) = right_share_from_pressure(input.heel, input.toe) {
            self.right_share = share;
        }

        if input.theta_rad.iter().all(|t| t.is_finite()) {
            self.last_gravity_nm = gravity_torques(
                &self.params.gravity,
                &input.theta_rad,
                stance,
                self.right_share,
            );
        } else {
            self.rejected += 1;
        }
        let tau_gravity_nm = self.last_gravity_nm;

        let mut tau_total_nm = [0.0; N_JOINTS];
        let mut overflow = [false; N_JOINTS];
        for j in 0..N_JOINTS {
            let mut tau_i = input.tau_interaction_nm[j];
            if !tau_i.is_finite() {
                self.rejected += 1;
                tau_i = 0.0;
            }
            let g = if self.params.gravity_enabled {
                tau_gravity_nm[j]
            } else {
                0.0
            };
            let total = tau_i + g;
            // Only an interaction torque near f64::MAX (which the input guard
            // never passes) can overflow here.
            if total.is_finite() {
                tau_total_nm[j] = total;
            } else {
                self.rejected += 1;
                overflow[j] = true;
            }
        }

        let duty = self.pd.step(&tau_total_nm, &input.tau_measured_nm);
        let mut duty_pct = [0.0; N_JOINTS];
        for j in 0..N_JOINTS {
            if !overflow[j] {
                duty_pct[j] = saturate_duty(duty[j], self.params.max_duty_pct);
            }
        }

        WeccOutput {
            duty_pct,
            tau_gravity_nm,
            tau_total_nm,
            stance,
            right_share: self.right_share,
        }
    }

    /// Non-finite inputs rejected since construction: angles, interaction
    /// torques, pressures (per foot) and PD inputs (per joint).
    pub fn rejected_inputs(&self) -> u64 {
        self.rejected + self.stance.rejected_inputs() + self.pd.rejected_inputs()
    }

    /// Back to the state after construction, keeping the counters.
    pub fn reset(&mut self) {
        self.stance.reset();
        self.pd.reset();
        self.last_gravity_nm = [0.0; N_JOINTS];
        self.right_share = 0.5;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Leg;
    use proptest::prelude::*;

    fn standing_input() -> WeccInput {
        WeccInput {
            tau_interaction_nm: [1.0, -2.0, 0.5, 0.0, 3.0, -1.0],
            theta_rad: [0.1, 0.2, 0.05, 0.3, 0.6, -0.1],
            omega_rad_s: [0.0; N_JOINTS],
            tau_measured_nm: [0.0; N_JOINTS],
            heel: [0.6, 0.2],
            toe: [0.4, 0.2],
        }
    }

    fn params_immediate() -> WeccParams {
        WeccParams {
            stance: StanceParams {
                min_hold_cycles: 1,
                ..StanceParams::default()
            },
            ..WeccParams::default()
        }
    }

    #[test]
    fn stance_codes_are_stable() {
        assert_eq!(Stance::None.code(), 0);
        assert_eq!(Stance::Right.code(), 1);
        assert_eq!(Stance::Left.code(), 2);
        assert_eq!(Stance::Double.code(), 3);
        for code in 0..4 {
            assert_eq!(Stance::from_u8(code).unwrap().code(), code);
        }
        assert_eq!(Stance::from_u8(4), None);
        assert!(Stance::Right.has_contact(Leg::Right) && !Stance::Right.has_contact(Leg::Left));
        assert!(Stance::Double.has_contact(Leg::Left) && !Stance::None.has_contact(Leg::Left));
        assert_eq!(Stance::from_contacts(false, true), Stance::Left);
    }

    #[test]
    fn total_is_interaction_plus_gravity_of_the_detected_stance() {
        let p = params_immediate();
        let mut w = Wecc::new(p).unwrap();
        let input = standing_input();
        let out = w.step(&input);
        assert_eq!(out.stance, Stance::Double);
        let share = right_share_from_pressure(input.heel, input.toe).unwrap();
        assert_eq!(out.right_share, share);
        assert!(out.right_share > 0.6);
        let g = gravity_torques(&p.gravity, &input.theta_rad, Stance::Double, share);
        assert_eq!(out.tau_gravity_nm, g);
        for (j, g) in g.iter().enumerate() {
            assert!((out.tau_total_nm[j] - (input.tau_interaction_nm[j] + g)).abs() < 1e-12);
        }
    }

    #[test]
    fn gravity_can_be_disabled() {
        let mut p = params_immediate();
        p.gravity_enabled = false;
        let mut w = Wecc::new(p).unwrap();
        let input = standing_input();
        let out = w.step(&input);
        assert_eq!(out.tau_total_nm, input.tau_interaction_nm);
        assert!(out.tau_gravity_nm.iter().any(|g| g.abs() > 0.1));
    }

    #[test]
    fn duty_is_saturated_and_follows_the_torque_error() {
        let mut p = params_immediate();
        p.max_duty_pct = 30.0;
        p.gravity_enabled = false;
        let mut w = Wecc::new(p).unwrap();
        let mut input = standing_input();
        input.tau_interaction_nm = [500.0, -500.0, 2.0, -2.0, 0.0, 0.0];
        let out = w.step(&input);
        assert_eq!(out.duty_pct[0], 30.0);
        assert_eq!(out.duty_pct[1], -30.0);
        assert!(out.duty_pct[2] > 0.0 && out.duty_pct[2] < 30.0);
        assert!(out.duty_pct[3] < 0.0);
    }

    #[test]
    fn non_finite_angle_holds_the_last_gravity() {
        let mut w = Wecc::new(params_immediate()).unwrap();
        let input = standing_input();
        let first = w.step(&input);
        let mut bad = input;
        bad.theta_rad[2] = f64::NAN;
        let out = w.step(&bad);
        assert_eq!(out.tau_gravity_nm, first.tau_gravity_nm);
        assert_eq!(w.rejected_inputs(), 1);
    }

    #[test]
    fn non_finite_interaction_is_transparent_on_that_joint() {
        let mut w = Wecc::new(params_immediate()).unwrap();
        let mut input = standing_input();
        input.tau_interaction_nm[4] = f64::INFINITY;
        let out = w.step(&input);
        assert_eq!(out.tau_total_nm[4], out.tau_gravity_nm[4]);
        assert_eq!(w.rejected_inputs(), 1);
    }

    #[test]
    fn non_finite_pressure_holds_contact_and_share() {
        let mut w = Wecc::new(params_immediate()).unwrap();
        let input = standing_input();
        let first = w.step(&input);
        let mut bad = input;
        bad.toe[1] = f64::NAN;
        bad.heel[0] = 0.0;
        bad.toe[0] = 0.0;
        let out = w.step(&bad);
        // The right foot is released, the left one (bad reading) is held.
        assert_eq!(out.stance, Stance::Left);
        assert_eq!(out.right_share, first.right_share);
        assert_eq!(w.rejected_inputs(), 1);
    }

    #[test]
    fn bad_params_are_refused_with_the_field_named() {
        let p = WeccParams {
            max_duty_pct: 150.0,
            ..WeccParams::default()
        };
        assert!(
            Wecc::new(p)
                .unwrap_err()
                .to_string()
                .contains("max_duty_pct")
        );
        let mut p = WeccParams::default();
        p.pd[2].derivative_cutoff_hz = 0.0;
        let msg = Wecc::new(p).unwrap_err().to_string();
        assert!(
            msg.contains("derivative_cutoff_hz") && msg.contains("right_ankle"),
            "{msg}"
        );
        let mut p = WeccParams::default();
        p.gravity.thigh_length_m = 42.0;
        assert!(
            Wecc::new(p)
                .unwrap_err()
                .to_string()
                .contains("thigh_length_m")
        );
        let mut w = Wecc::new(WeccParams::default()).unwrap();
        let mut pd = [TorquePdParams::default(); N_JOINTS];
        pd[0].kd_pct_s_per_nm = f64::NAN;
        assert!(w.set_pd(pd).is_err());
        assert_eq!(w.params().pd[0], TorquePdParams::default());
    }

    #[test]
    fn same_inputs_give_same_outputs() {
        let mut a = Wecc::new(WeccParams::default()).unwrap();
        let mut b = Wecc::new(WeccParams::default()).unwrap();
        let mut input = standing_input();
        for k in 0..50 {
            input.theta_rad[0] = 0.01 * k as f64;
            input.tau_measured_nm[1] = (k as f64 * 0.3).sin();
            input.heel[1] = if k % 7 < 3 { 0.5 } else { 0.0 };
            assert_eq!(a.step(&input), b.step(&input));
        }
    }

    fn any_array() -> impl Strategy<Value = JointArray> {
        proptest::array::uniform6(proptest::num::f64::ANY)
    }

    fn any_input() -> impl Strategy<Value = WeccInput> {
        (
            any_array(),
            any_array(),
            any_array(),
            any_array(),
            proptest::array::uniform2(proptest::num::f64::ANY),
            proptest::array::uniform2(proptest::num::f64::ANY),
        )
            .prop_map(|(ti, th, om, tm, heel, toe)| WeccInput {
                tau_interaction_nm: ti,
                theta_rad: th,
                omega_rad_s: om,
                tau_measured_nm: tm,
                heel,
                toe,
            })
    }

    proptest! {
        #[test]
        fn output_is_finite_and_saturated_for_any_input(
            inputs in proptest::collection::vec(any_input(), 1..10),
        ) {
            let p = WeccParams { max_duty_pct: 45.0, ..WeccParams::default() };
            let mut w = Wecc::new(p).unwrap();
            for input in &inputs {
                let out = w.step(input);
                prop_assert!(out.duty_pct.iter().all(|d| d.is_finite() && d.abs() <= 45.0));
                prop_assert!(out.tau_gravity_nm.iter().all(|t| t.is_finite()));
                prop_assert!(out.tau_total_nm.iter().all(|t| t.is_finite()));
                prop_assert!(out.right_share.is_finite() && (0.0..=1.0).contains(&out.right_share));
            }
        }
    }
}
