//! From joint torque to motor drive: the torque PD that produces PWM duty %
//! (paper, Methods: "the total is sent to a torque PD controller that
//! compares to the actual joint torques and generates PWM duty cycle
//! percentages"), the linear friction model added in can-io, and the duty
//! saturation.
//!
//! Duty is in percent of full PWM, signed: positive drives the joint towards
//! flexion/dorsiflexion (the Exo-H3's open-loop mode, control type 6, takes a
//! signed duty per joint).

use super::WeccError;
use crate::{Joint, JointArray, N_JOINTS};

/// Gains of one joint's torque PD. Duty per joint:
/// `kff·τ_total + kp·e + kd·ė_f`, e = τ_total − τ_measured, ė_f the
/// first-order low-passed derivative of e.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TorquePdParams {
    /// Proportional gain on the torque error, duty % per Nm, ≥ 0.
    pub kp_pct_per_nm: f64,
    /// Derivative gain on the filtered torque-error rate, duty % per (Nm/s), ≥ 0.
    pub kd_pct_s_per_nm: f64,
    /// Feed-forward of the total desired torque, duty % per Nm, ≥ 0 (0 allowed:
    /// pure PD). The drive runs open-loop in voltage, so a duty roughly
    /// proportional to torque is the bulk of the command and the PD corrects it.
    pub kff_pct_per_nm: f64,
    /// Cut-off of the derivative's low-pass, Hz, in (0, Nyquist of the step rate].
    /// The strain gauges resolve 0.1 Nm; an unfiltered 100 Hz difference of
    /// that quantisation alone is 10 Nm/s.
    pub derivative_cutoff_hz: f64,
}

impl Default for TorquePdParams {
    /// A conservative starting point to tune on the device, not identified
    /// values: kff 1 %/Nm, kp 1 %/Nm, kd 0.01 %·s/Nm, derivative filter 10 Hz.
    fn default() -> Self {
        TorquePdParams {
            kp_pct_per_nm: 1.0,
            kd_pct_s_per_nm: 0.01,
            kff_pct_per_nm: 1.0,
            derivative_cutoff_hz: 10.0,
        }
    }
}

impl TorquePdParams {
    /// Checks the gains and the filter cut-off for a PD stepped every `dt_s`.
    pub fn validate(&self, dt_s: f64) -> Result<(), WeccError> {
        self.check(None, dt_s)
    }

    pub(super) fn check(&self, joint: Option<Joint>, dt_s: f64) -> Result<(), WeccError> {
        let gain = |field, value: f64, expected| {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(WeccError::InvalidParameter {
                    field,
                    joint,
                    value,
                    expected,
                })
            }
        };
        gain(
            "pd.kp_pct_per_nm",
            self.kp_pct_per_nm,
            "a finite gain >= 0 in duty % per Nm",
        )?;
        gain(
            "pd.kd_pct_s_per_nm",
            self.kd_pct_s_per_nm,
            "a finite gain >= 0 in duty % per Nm/s",
        )?;
        gain(
            "pd.kff_pct_per_nm",
            self.kff_pct_per_nm,
            "a finite gain >= 0 in duty % per Nm",
        )?;
        let f = self.derivative_cutoff_hz;
        if !(f.is_finite() && f > 0.0 && f <= 0.5 / dt_s) {
            return Err(WeccError::InvalidParameter {
                field: "pd.derivative_cutoff_hz",
                joint,
                value: f,
                expected: "a cut-off in Hz above 0 and at most half the step rate (50 Hz at 100 Hz)",
            });
        }
        Ok(())
    }
}

/// Torque PD for the six joints, with a filtered derivative.
///
/// The derivative is the backward-Euler discretization of s/(T_f·s + 1),
/// T_f = 1/(2π·f_c): `ė_f[k] = (T_f·ė_f[k−1] + e[k] − e[k−1]) / (T_f + dt)`,
/// stable for any cut-off. On the first step (and the first after a rejected
/// input) there is no previous error, so ė_f = 0: no derivative kick.
///
/// Safe value: a joint whose `tau_total` or `tau_measured` is non-finite gets
/// 0 % duty (no drive) for that cycle, counts one rejected input and restarts
/// its derivative; a duty that overflows to non-finite is treated the same.
#[derive(Debug, Clone)]
pub struct TorquePd {
    params: [TorquePdParams; N_JOINTS],
    dt_s: f64,
    prev_error_nm: JointArray,
    d_error_nm_s: JointArray,
    primed: [bool; N_JOINTS],
    rejected: u64,
}

impl TorquePd {
    /// `dt_s` is the step period, s (use [`crate::DT_CONTROL_S`]).
    pub fn new(params: [TorquePdParams; N_JOINTS], dt_s: f64) -> Result<Self, WeccError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(WeccError::InvalidParameter {
                field: "pd.dt_s",
                joint: None,
                value: dt_s,
                expected: "a step period > 0 s (0.01 for the 100 Hz cycle)",
            });
        }
        Self::check_all(&params, dt_s)?;
        Ok(TorquePd {
            params,
            dt_s,
            prev_error_nm: [0.0; N_JOINTS],
            d_error_nm_s: [0.0; N_JOINTS],
            primed: [false; N_JOINTS],
            rejected: 0,
        })
    }

    fn check_all(params: &[TorquePdParams; N_JOINTS], dt_s: f64) -> Result<(), WeccError> {
        for j in Joint::ALL {
            params[j.index()].check(Some(j), dt_s)?;
        }
        Ok(())
    }

    /// Replaces the gains (live tuning); the filter state is kept so the
    /// output stays continuous apart from the gain change itself.
    pub fn set_params(&mut self, params: [TorquePdParams; N_JOINTS]) -> Result<(), WeccError> {
        Self::check_all(&params, self.dt_s)?;
        self.params = params;
        Ok(())
    }

    /// The gains in use.
    pub fn params(&self) -> &[TorquePdParams; N_JOINTS] {
        &self.params
    }

    /// One cycle: duty %, unsaturated, per joint, from the desired total
    /// torque and the strain-gauge torque, Nm.
    pub fn step(&mut self, tau_total_nm: &JointArray, tau_measured_nm: &JointArray) -> JointArray {
        let mut duty = [0.0; N_JOINTS];
        for j in 0..N_JOINTS {
            let p = &self.params[j];
            let error = tau_total_nm[j] - tau_measured_nm[j];
            if !tau_total_nm[j].is_finite() || !error.is_finite() {
                self.reject(j);
                continue;
            }
            if self.primed[j] {
                let tf = 1.0 / (2.0 * core::f64::consts::PI * p.derivative_cutoff_hz);
                self.d_error_nm_s[j] = (tf * self.d_error_nm_s[j]
                    + (error - self.prev_error_nm[j]))
                    / (tf + self.dt_s);
            } else {
                self.d_error_nm_s[j] = 0.0;
                self.primed[j] = true;
            }
            self.prev_error_nm[j] = error;
            let d = p.kff_pct_per_nm * tau_total_nm[j]
                + p.kp_pct_per_nm * error
                + p.kd_pct_s_per_nm * self.d_error_nm_s[j];
            if d.is_finite() {
                duty[j] = d;
            } else {
                self.reject(j);
            }
        }
        duty
    }

    fn reject(&mut self, j: usize) {
        self.rejected += 1;
        self.primed[j] = false;
        self.d_error_nm_s[j] = 0.0;
    }

    /// Forgets the derivative history (e.g. when the drive was disabled).
    pub fn reset(&mut self) {
        self.primed = [false; N_JOINTS];
        self.d_error_nm_s = [0.0; N_JOINTS];
    }

    /// Joint inputs rejected as non-finite since construction.
    pub fn rejected_inputs(&self) -> u64 {
        self.rejected
    }
}

/// The friction model identified per joint (paper, Methods: PWM duty % vs
/// joint speed, chirp test with the links horizontal, fitted linear).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionParams {
    /// Slope, duty % per rad/s, ≥ 0.
    pub viscous_pct_per_rad_s: f64,
    /// Speed-independent part, duty %, ≥ 0; 0 gives the paper's purely linear
    /// model.
    pub coulomb_pct: f64,
    /// Speed over which the Coulomb part turns on, rad/s, > 0.
    pub smoothing_rad_s: f64,
}

impl Default for FrictionParams {
    /// No compensation: friction must be identified on the device.
    fn default() -> Self {
        FrictionParams {
            viscous_pct_per_rad_s: 0.0,
            coulomb_pct: 0.0,
            smoothing_rad_s: 0.05,
        }
    }
}

impl FrictionParams {
    /// Checks the signs and that the smoothing speed is positive.
    pub fn validate(&self) -> Result<(), WeccError> {
        let nonneg = |field, value: f64, expected| {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(WeccError::InvalidParameter {
                    field,
                    joint: None,
                    value,
                    expected,
                })
            }
        };
        nonneg(
            "friction.viscous_pct_per_rad_s",
            self.viscous_pct_per_rad_s,
            "a finite slope >= 0 in duty % per rad/s",
        )?;
        nonneg(
            "friction.coulomb_pct",
            self.coulomb_pct,
            "a finite duty >= 0 in %",
        )?;
        let s = self.smoothing_rad_s;
        if !(s.is_finite() && s > 0.0) {
            return Err(WeccError::InvalidParameter {
                field: "friction.smoothing_rad_s",
                joint: None,
                value: s,
                expected: "a finite speed > 0 in rad/s (e.g. 0.05)",
            });
        }
        Ok(())
    }
}

/// Friction-compensation duty %, for joint speed `omega_rad_s`:
/// `viscous·ω + coulomb·tanh(ω/smoothing)`.
///
/// tanh instead of sign(ω) keeps the command continuous through zero speed,
/// where a sign function would chatter on velocity noise. Runs in can-io at
/// 1 kHz with the freshest velocity, independent of the controller. A
/// non-finite ω, or a result that is not finite, gives 0 (no compensation).
pub fn friction_duty(p: &FrictionParams, omega_rad_s: f64) -> f64 {
    if !omega_rad_s.is_finite() {
        return 0.0;
    }
    let coulomb = if p.coulomb_pct == 0.0 {
        // The paper's linear model; also avoids 0·NaN with a bad smoothing.
        0.0
    } else {
        p.coulomb_pct * (omega_rad_s / p.smoothing_rad_s).tanh()
    };
    let duty = p.viscous_pct_per_rad_s * omega_rad_s + coulomb;
    if duty.is_finite() { duty } else { 0.0 }
}

/// Clamps duty % to ±`max_pct`, with `max_pct` itself limited to [0, 100].
/// A non-finite duty or a non-finite limit gives 0 (no drive).
pub fn saturate_duty(duty_pct: f64, max_pct: f64) -> f64 {
    if !duty_pct.is_finite() || !max_pct.is_finite() {
        return 0.0;
    }
    let max = max_pct.clamp(0.0, 100.0);
    duty_pct.clamp(-max, max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::DT_CONTROL_S;
    use proptest::prelude::*;

    fn pd_params(kp: f64, kd: f64, kff: f64, fc: f64) -> TorquePdParams {
        TorquePdParams {
            kp_pct_per_nm: kp,
            kd_pct_s_per_nm: kd,
            kff_pct_per_nm: kff,
            derivative_cutoff_hz: fc,
        }
    }

    fn pd(p: TorquePdParams) -> TorquePd {
        TorquePd::new([p; N_JOINTS], DT_CONTROL_S).unwrap()
    }

    #[test]
    fn torque_below_target_drives_towards_positive() {
        let mut c = pd(pd_params(2.0, 0.0, 0.0, 10.0));
        let duty = c.step(&[5.0; 6], &[3.0, 4.0, 4.9, -1.0, 0.0, 6.0]);
        for j in 0..5 {
            assert!(duty[j] > 0.0, "{duty:?}");
        }
        assert!(duty[5] < 0.0);
        assert!((duty[0] - 2.0 * 2.0).abs() < 1e-12);
    }

    #[test]
    fn feed_forward_acts_without_error() {
        let mut c = pd(pd_params(2.0, 0.5, 1.5, 10.0));
        let duty = c.step(&[4.0; 6], &[4.0; 6]);
        assert!(duty.iter().all(|d| (d - 6.0).abs() < 1e-12));
    }

    #[test]
    fn no_derivative_kick_on_the_first_step() {
        let mut c = pd(pd_params(1.0, 10.0, 0.0, 20.0));
        let duty = c.step(&[20.0; 6], &[0.0; 6]);
        assert!(duty.iter().all(|d| (d - 20.0).abs() < 1e-12), "{duty:?}");
    }

    /// Derivative term only (kp = kff = 0, kd = 1) for error sequence `e`.
    fn derivative_response(fc: f64, e: &[f64]) -> Vec<f64> {
        let mut c = pd(pd_params(0.0, 1.0, 0.0, fc));
        e.iter().map(|&e| c.step(&[e; 6], &[0.0; 6])[0]).collect()
    }

    #[test]
    fn filtered_derivative_tracks_a_ramp() {
        let slope = 7.0;
        let e: Vec<f64> = (0..400).map(|k| slope * k as f64 * DT_CONTROL_S).collect();
        let d = derivative_response(5.0, &e);
        assert!((d[399] - slope).abs() < 1e-6, "{}", d[399]);
        // It approaches from below, without overshoot.
        assert!(d.iter().all(|&v| v <= slope + 1e-9));
    }

    #[test]
    fn filtered_derivative_of_a_step_is_bounded_and_decays() {
        let mut e = vec![0.0; 3];
        e.extend(vec![1.0; 100]);
        let d = derivative_response(10.0, &e);
        let raw = 1.0 / DT_CONTROL_S;
        assert!(d[3] > 0.0 && d[3] < raw, "peak {} vs raw {raw}", d[3]);
        for k in 4..d.len() {
            assert!(d[k] > 0.0 && d[k] < d[k - 1], "{k}: {:?}", &d[..k + 1]);
        }
        assert!(d[102] < 1e-6 * d[3]);
        // A lower cut-off smooths more: smaller peak.
        let slow = derivative_response(2.0, &e);
        assert!(slow[3] < d[3]);
    }

    #[test]
    fn non_finite_input_gives_no_drive_on_that_joint_only() {
        let mut c = pd(pd_params(1.0, 1.0, 1.0, 10.0));
        c.step(&[1.0; 6], &[0.0; 6]);
        let mut total = [2.0; 6];
        let mut measured = [0.0; 6];
        total[1] = f64::NAN;
        measured[4] = f64::NEG_INFINITY;
        let duty = c.step(&total, &measured);
        assert_eq!(duty[1], 0.0);
        assert_eq!(duty[4], 0.0);
        assert!(duty[0] > 0.0);
        assert_eq!(c.rejected_inputs(), 2);
        // The next valid step restarts the derivative: no kick.
        let duty = c.step(&[2.0; 6], &[0.0; 6]);
        assert!((duty[1] - (2.0 + 2.0)).abs() < 1e-12, "{duty:?}");
    }

    #[test]
    fn params_are_checked_and_name_the_joint() {
        let mut p = [TorquePdParams::default(); N_JOINTS];
        p[4].kp_pct_per_nm = -1.0;
        let msg = TorquePd::new(p, DT_CONTROL_S).unwrap_err().to_string();
        assert!(
            msg.contains("kp_pct_per_nm") && msg.contains("left_knee"),
            "{msg}"
        );
        p[4] = TorquePdParams {
            derivative_cutoff_hz: 80.0,
            ..TorquePdParams::default()
        };
        let msg = TorquePd::new(p, DT_CONTROL_S).unwrap_err().to_string();
        assert!(msg.contains("derivative_cutoff_hz"), "{msg}");
        assert!(TorquePd::new([TorquePdParams::default(); 6], 0.0).is_err());
    }

    proptest! {
        #[test]
        fn pd_output_is_finite_for_any_input(
            total in proptest::collection::vec(proptest::array::uniform6(proptest::num::f64::ANY), 1..20),
            measured in proptest::array::uniform6(proptest::num::f64::ANY),
        ) {
            let mut c = pd(pd_params(3.0, 0.2, 1.0, 20.0));
            for t in &total {
                prop_assert!(c.step(t, &measured).iter().all(|d| d.is_finite()));
            }
        }

        #[test]
        fn saturation_holds_for_any_input(
            duty in proptest::num::f64::ANY,
            max in proptest::num::f64::ANY,
        ) {
            let out = saturate_duty(duty, max);
            prop_assert!(out.is_finite());
            prop_assert!(out.abs() <= 100.0);
            if max.is_finite() {
                prop_assert!(out.abs() <= max.max(0.0));
            }
            if duty.is_finite() && max.is_finite() && duty.abs() <= max.min(100.0) {
                prop_assert_eq!(out, duty);
            }
            if !duty.is_finite() {
                prop_assert_eq!(out, 0.0);
            }
        }

        #[test]
        fn friction_is_odd(
            omega in -20.0..20.0f64,
            v in 0.0..10.0f64,
            c in 0.0..10.0f64,
            s in 0.001..1.0f64,
        ) {
            let p = FrictionParams { viscous_pct_per_rad_s: v, coulomb_pct: c, smoothing_rad_s: s };
            prop_assert!((friction_duty(&p, omega) + friction_duty(&p, -omega)).abs() < 1e-12);
            // It opposes the motion the drive must overcome: same sign as ω.
            prop_assert!(friction_duty(&p, omega) * omega >= 0.0);
        }

        #[test]
        fn friction_is_linear_without_coulomb(
            a in -20.0..20.0f64,
            b in -20.0..20.0f64,
            v in 0.0..10.0f64,
        ) {
            let p = FrictionParams { viscous_pct_per_rad_s: v, coulomb_pct: 0.0, smoothing_rad_s: 0.05 };
            let f = |w| friction_duty(&p, w);
            prop_assert!((f(a + b) - f(a) - f(b)).abs() < 1e-9);
            prop_assert!((f(a) - v * a).abs() < 1e-12);
        }

        #[test]
        fn friction_is_finite_for_any_speed(omega in proptest::num::f64::ANY) {
            let p = FrictionParams { viscous_pct_per_rad_s: 2.0, coulomb_pct: 3.0, smoothing_rad_s: 0.1 };
            prop_assert!(friction_duty(&p, omega).is_finite());
        }
    }

    #[test]
    fn friction_matches_its_parameters() {
        let p = FrictionParams {
            viscous_pct_per_rad_s: 2.0,
            coulomb_pct: 3.0,
            smoothing_rad_s: 0.1,
        };
        assert_eq!(friction_duty(&p, 0.0), 0.0);
        // At the smoothing speed the Coulomb part is tanh(1) of its full value.
        let tanh1 = 0.761_594_155_955_764_9;
        assert!((friction_duty(&p, 0.1) - (0.2 + 3.0 * tanh1)).abs() < 1e-12);
        // Far above it, viscous plus full Coulomb.
        assert!((friction_duty(&p, 2.0) - (4.0 + 3.0)).abs() < 1e-6);
        assert!((friction_duty(&p, -2.0) + 7.0).abs() < 1e-6);
        assert_eq!(friction_duty(&p, f64::NAN), 0.0);
        assert_eq!(friction_duty(&p, f64::INFINITY), 0.0);
    }

    #[test]
    fn friction_params_are_checked() {
        FrictionParams::default().validate().unwrap();
        let bad = FrictionParams {
            smoothing_rad_s: 0.0,
            ..FrictionParams::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("smoothing_rad_s")
        );
        let bad = FrictionParams {
            coulomb_pct: -1.0,
            ..FrictionParams::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("coulomb_pct")
        );
    }
}
