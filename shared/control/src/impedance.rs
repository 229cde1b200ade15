//! Virtual interaction impedance Z(s) (paper, Methods, "Virtual Interaction
//! Control", eq. 2): τ_des = Z(s)·θ_e with θ_e = θ_des − θ_act per joint.
//!
//! The paper writes
//! Z(s) = k_high·(s + f_cut·k_low/k_high)/(s + f_cut),
//! i.e. Z(s) = (k_high·s + f_cut·k_low)/(s + f_cut). It calls f_cut a cut-off
//! *frequency* and quotes it in Hz (f_cut = 1 Hz), so we read it as Hz and put
//! ω_c = 2π·f_cut (rad/s) in the pole and zero:
//!
//! Z(s) = (k_high·s + ω_c·k_low)/(s + ω_c).
//!
//! This form stays defined for k_high = 0 (a low-pass filter, Z_6 of Fig. 3),
//! and for k_high = k_low it is a constant stiffness (Z_1).
//!
//! # Realisation
//! Z = k_high + (k_low − k_high)·L(s) with L(s) = ω_c/(s + ω_c). The filter
//! state x is the low-passed tracking error in rad (unity DC gain): what it
//! means does not depend on either stiffness, so a stiffness change only
//! rescales terms whose inputs are continuous. That is what keeps live
//! parameter changes bumpless (paper: "dynamically adjusted during
//! rehabilitation by the therapist").
//!
//! L is discretised with the bilinear (Tustin) transform prewarped at ω_c,
//! s = (ω_c / a)·(z − 1)/(z + 1), a = tan(ω_c·T/2), giving
//!
//! x[n] = α·x[n−1] + β·(e[n] + e[n−1]),  α = (1 − a)/(1 + a),  β = a/(1 + a).
//!
//! Prewarping makes the discrete filter equal the continuous one exactly at
//! f = f_cut (corner, magnitude and phase), the frequency that the therapist
//! tunes; plain Tustin would lower the corner by ~0.03 % at 1 Hz and by ~6.5 %
//! at 15 Hz with the 100 Hz loop. Tustin also maps s → ∞ to z = −1, so at the
//! Nyquist frequency Z is exactly k_high, and it keeps the DC gain k_low.
//! Tustin has direct feedthrough: the first output after a step of size e
//! from rest is (k_high + (k_low − k_high)·β)·e, not k_high·e.

use std::fmt;

use nalgebra::Complex;

use crate::{DT_CONTROL_S, Joint, JointArray, N_JOINTS};

/// Largest stiffness accepted, Nm/rad. The paper's stiffest profile
/// (Z_stiff) uses 200 Nm/rad; ten times that is still a sanity cap, not a
/// comfort limit (torque magnitude is bounded downstream in wecc).
pub const MAX_STIFFNESS_NM_PER_RAD: f64 = 2000.0;

/// Default duration of the linear parameter ramp after [`JointImpedance::set_params`], s.
pub const DEFAULT_RAMP_TIME_S: f64 = 0.5;

/// Longest parameter ramp accepted, s.
pub const MAX_RAMP_TIME_S: f64 = 10.0;

/// Largest |θ_e| accepted, rad. Both angles of the difference lie inside the
/// Exo-H3 ROM (the widest, the hip, spans 135°), so a tracking error beyond
/// half a turn is a sensor or wiring fault, and rejecting it keeps every
/// output finite for any finite input.
pub const MAX_TRACKING_ERROR_RAD: f64 = std::f64::consts::PI;

/// Whether [`JointImpedance::step`] accepts a tracking error (rad): finite
/// and within ±[`MAX_TRACKING_ERROR_RAD`].
pub fn is_valid_tracking_error(theta_e_rad: f64) -> bool {
    theta_e_rad.is_finite() && theta_e_rad.abs() <= MAX_TRACKING_ERROR_RAD
}

/// Shortest and longest control period accepted, s.
const MIN_DT_S: f64 = 1e-6;
const MAX_DT_S: f64 = 1.0;

/// One joint's impedance profile (paper, eq. 2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImpedanceParams {
    /// Stiffness at low frequency (the DC gain of Z), Nm/rad, ≥ 0.
    pub k_low_nm_per_rad: f64,
    /// Stiffness at high frequency (Z at s → ∞), Nm/rad, ≥ 0. 0 = low-pass
    /// filter, equal to `k_low_nm_per_rad` = constant stiffness.
    pub k_high_nm_per_rad: f64,
    /// Transition frequency between the two stiffnesses, Hz (ω_c = 2π·f_cut),
    /// 0 < f_cut < Nyquist of the control loop.
    pub f_cut_hz: f64,
}

impl ImpedanceParams {
    /// Checks the parameters for the 100 Hz loop ([`DT_CONTROL_S`]).
    pub fn validate(&self) -> Result<(), ImpedanceError> {
        self.validate_for_period(DT_CONTROL_S)
    }

    /// Checks the parameters for a loop of period `dt_s` (s): finite,
    /// 0 ≤ k ≤ [`MAX_STIFFNESS_NM_PER_RAD`], 0 < f_cut < 1/(2·dt_s).
    pub fn validate_for_period(&self, dt_s: f64) -> Result<(), ImpedanceError> {
        validate_period(dt_s)?;
        for (field, value) in [
            ("k_low_nm_per_rad", self.k_low_nm_per_rad),
            ("k_high_nm_per_rad", self.k_high_nm_per_rad),
        ] {
            if !value.is_finite() {
                return Err(ImpedanceErrorKind::NonFinite { field, value }.into());
            }
            if !(0.0..=MAX_STIFFNESS_NM_PER_RAD).contains(&value) {
                return Err(ImpedanceErrorKind::StiffnessOutOfRange { field, value }.into());
            }
        }
        let f = self.f_cut_hz;
        if !f.is_finite() {
            return Err(ImpedanceErrorKind::NonFinite {
                field: "f_cut_hz",
                value: f,
            }
            .into());
        }
        let nyquist_hz = 0.5 / dt_s;
        if f <= 0.0 || f >= nyquist_hz {
            return Err(ImpedanceErrorKind::CutoffOutOfRange {
                value: f,
                nyquist_hz,
            }
            .into());
        }
        Ok(())
    }
}

fn validate_period(dt_s: f64) -> Result<(), ImpedanceError> {
    if dt_s.is_finite() && (MIN_DT_S..=MAX_DT_S).contains(&dt_s) {
        Ok(())
    } else {
        Err(ImpedanceErrorKind::BadPeriod { value: dt_s }.into())
    }
}

/// What is wrong with an impedance setting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ImpedanceErrorKind {
    /// A parameter is NaN or infinite.
    NonFinite { field: &'static str, value: f64 },
    /// A stiffness is negative or above [`MAX_STIFFNESS_NM_PER_RAD`].
    StiffnessOutOfRange { field: &'static str, value: f64 },
    /// f_cut is not inside (0, Nyquist).
    CutoffOutOfRange { value: f64, nyquist_hz: f64 },
    /// The control period is not a finite value in [1 µs, 1 s].
    BadPeriod { value: f64 },
    /// The ramp time is not a finite value in [0, [`MAX_RAMP_TIME_S`]].
    BadRampTime { value: f64 },
}

/// An impedance setting was refused; nothing was changed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImpedanceError {
    /// The joint concerned, when the setting was for one joint of six.
    pub joint: Option<Joint>,
    pub kind: ImpedanceErrorKind,
}

impl From<ImpedanceErrorKind> for ImpedanceError {
    fn from(kind: ImpedanceErrorKind) -> Self {
        ImpedanceError { joint: None, kind }
    }
}

impl ImpedanceError {
    fn at(mut self, joint: Joint) -> Self {
        self.joint = Some(joint);
        self
    }
}

impl fmt::Display for ImpedanceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(j) = self.joint {
            write!(f, "{}: ", j.name())?;
        }
        match self.kind {
            ImpedanceErrorKind::NonFinite { field, value } => {
                write!(f, "{field} = {value} is not a number; set a finite value")
            }
            ImpedanceErrorKind::StiffnessOutOfRange { field, value } => write!(
                f,
                "{field} = {value} Nm/rad is outside 0..={MAX_STIFFNESS_NM_PER_RAD}; \
                 set a stiffness in that range"
            ),
            ImpedanceErrorKind::CutoffOutOfRange { value, nyquist_hz } => write!(
                f,
                "f_cut_hz = {value} Hz is outside (0, {nyquist_hz}) (Nyquist of the control loop); \
                 set a cut-off frequency above 0 and below {nyquist_hz} Hz"
            ),
            ImpedanceErrorKind::BadPeriod { value } => write!(
                f,
                "control period dt_s = {value} s is invalid; use a finite period in \
                 {MIN_DT_S}..={MAX_DT_S} s (0.01 for the 100 Hz loop)"
            ),
            ImpedanceErrorKind::BadRampTime { value } => write!(
                f,
                "ramp_time_s = {value} s is invalid; use a finite time in 0..={MAX_RAMP_TIME_S} s \
                 (0 = apply immediately)"
            ),
        }
    }
}

impl std::error::Error for ImpedanceError {}

/// Coefficients (α, β) of the prewarped Tustin low-pass L for f_cut (Hz) at period dt (s).
fn lowpass_coefficients(f_cut_hz: f64, dt_s: f64) -> (f64, f64) {
    // ω_c·T/2 = π·f_cut·T
    let a = (std::f64::consts::PI * f_cut_hz * dt_s).tan();
    ((1.0 - a) / (1.0 + a), a / (1.0 + a))
}

fn lerp(from: f64, to: f64, fraction: f64) -> f64 {
    from + (to - from) * fraction
}

/// Z(s) for one joint at a fixed period, with bumpless live parameter changes.
///
/// Non-finite inputs and |θ_e| > [`MAX_TRACKING_ERROR_RAD`] are rejected:
/// the rejection counter is incremented, nothing inside changes (state, ramp
/// progress) and the previous output is returned again (0 Nm before the first
/// valid input), so the torque neither jumps nor becomes NaN.
#[derive(Debug, Clone)]
pub struct JointImpedance {
    dt_s: f64,
    /// Parameters in force this step (mid-ramp values while ramping).
    current: ImpedanceParams,
    /// Where the ramp started and where it ends.
    ramp_from: ImpedanceParams,
    target: ImpedanceParams,
    /// Steps of the ramp in progress, and how many were taken.
    ramp_steps: u32,
    ramp_done: u32,
    /// Ramp duration applied to the next `set_params`, in steps and s.
    ramp_steps_config: u32,
    ramp_time_s: f64,
    alpha: f64,
    beta: f64,
    /// Low-passed tracking error, rad.
    x_rad: f64,
    /// Previous accepted input, rad.
    e_prev_rad: f64,
    /// Previous output, Nm.
    tau_prev_nm: f64,
    rejected: u64,
}

impl JointImpedance {
    /// A filter at rest (zero state) with parameters `p` and period `dt_s` (s).
    pub fn new(p: ImpedanceParams, dt_s: f64) -> Result<Self, ImpedanceError> {
        p.validate_for_period(dt_s)?;
        let (alpha, beta) = lowpass_coefficients(p.f_cut_hz, dt_s);
        let mut z = JointImpedance {
            dt_s,
            current: p,
            ramp_from: p,
            target: p,
            ramp_steps: 0,
            ramp_done: 0,
            ramp_steps_config: 0,
            ramp_time_s: 0.0,
            alpha,
            beta,
            x_rad: 0.0,
            e_prev_rad: 0.0,
            tau_prev_nm: 0.0,
            rejected: 0,
        };
        z.set_ramp_time_s(DEFAULT_RAMP_TIME_S)?;
        Ok(z)
    }

    /// One control step: tracking error θ_e = θ_des − θ_act (rad) in,
    /// τ_des (Nm, positive towards flexion/dorsiflexion) out.
    pub fn step(&mut self, theta_e_rad: f64) -> f64 {
        if !is_valid_tracking_error(theta_e_rad) {
            self.rejected += 1;
            return self.tau_prev_nm;
        }
        self.advance_ramp();
        let e = theta_e_rad;
        let x = self.alpha * self.x_rad + self.beta * (e + self.e_prev_rad);
        self.x_rad = x;
        self.e_prev_rad = e;
        let p = &self.current;
        // For k_high == k_low the second term is exactly zero: τ = k·e.
        let tau = p.k_high_nm_per_rad * e + (p.k_low_nm_per_rad - p.k_high_nm_per_rad) * x;
        self.tau_prev_nm = tau;
        tau
    }

    fn advance_ramp(&mut self) {
        if self.ramp_done >= self.ramp_steps {
            return;
        }
        self.ramp_done += 1;
        if self.ramp_done == self.ramp_steps {
            self.current = self.target;
        } else {
            let s = f64::from(self.ramp_done) / f64::from(self.ramp_steps);
            let (a, b) = (&self.ramp_from, &self.target);
            self.current = ImpedanceParams {
                k_low_nm_per_rad: lerp(a.k_low_nm_per_rad, b.k_low_nm_per_rad, s),
                k_high_nm_per_rad: lerp(a.k_high_nm_per_rad, b.k_high_nm_per_rad, s),
                f_cut_hz: lerp(a.f_cut_hz, b.f_cut_hz, s),
            };
        }
        (self.alpha, self.beta) = lowpass_coefficients(self.current.f_cut_hz, self.dt_s);
    }

    /// Starts a linear ramp of k_low, k_high and f_cut from the values in force
    /// now (mid-ramp ones if a ramp is running) to `p`, over the ramp time
    /// ([`Self::set_ramp_time_s`]); immediate if that is 0. Per step, the
    /// torque change this causes is at most (|Δk_low| + |Δk_high|)·|θ_e| / N
    /// for N ramp steps (plus a term from the f_cut change of the same order).
    /// Invalid `p` changes nothing.
    pub fn set_params(&mut self, p: ImpedanceParams) -> Result<(), ImpedanceError> {
        p.validate_for_period(self.dt_s)?;
        self.target = p;
        if self.ramp_steps_config == 0 {
            self.current = p;
            self.ramp_from = p;
            self.ramp_steps = 0;
            self.ramp_done = 0;
            (self.alpha, self.beta) = lowpass_coefficients(p.f_cut_hz, self.dt_s);
        } else {
            self.ramp_from = self.current;
            self.ramp_steps = self.ramp_steps_config;
            self.ramp_done = 0;
        }
        Ok(())
    }

    /// Sets the duration (s, 0..=[`MAX_RAMP_TIME_S`], rounded to whole steps)
    /// of ramps started by later [`Self::set_params`] calls; a running ramp keeps its pace.
    pub fn set_ramp_time_s(&mut self, ramp_time_s: f64) -> Result<(), ImpedanceError> {
        if !(ramp_time_s.is_finite() && (0.0..=MAX_RAMP_TIME_S).contains(&ramp_time_s)) {
            return Err(ImpedanceErrorKind::BadRampTime { value: ramp_time_s }.into());
        }
        // ≤ 10 s / 1 µs = 1e7 steps: fits u32.
        self.ramp_steps_config = (ramp_time_s / self.dt_s).round() as u32;
        self.ramp_time_s = ramp_time_s;
        Ok(())
    }

    /// Ramp time for later parameter changes, s.
    pub fn ramp_time_s(&self) -> f64 {
        self.ramp_time_s
    }

    /// Parameters in force now (mid-ramp values while a ramp runs).
    pub fn params(&self) -> ImpedanceParams {
        self.current
    }

    /// Parameters the ramp is heading to (equal to [`Self::params`] when no ramp runs).
    pub fn target_params(&self) -> ImpedanceParams {
        self.target
    }

    /// True while a parameter ramp is in progress.
    pub fn is_ramping(&self) -> bool {
        self.ramp_done < self.ramp_steps
    }

    /// Returns the filter to rest (zero state, zero output) and completes any
    /// running ramp, since the output restarts from zero anyway. The rejection
    /// counter is kept: it counts faults over the life of the controller.
    pub fn reset(&mut self) {
        self.current = self.target;
        self.ramp_from = self.target;
        self.ramp_steps = 0;
        self.ramp_done = 0;
        (self.alpha, self.beta) = lowpass_coefficients(self.current.f_cut_hz, self.dt_s);
        self.x_rad = 0.0;
        self.e_prev_rad = 0.0;
        self.tau_prev_nm = 0.0;
    }

    /// Last output, Nm.
    pub fn output_nm(&self) -> f64 {
        self.tau_prev_nm
    }

    /// Inputs rejected since construction (non-finite or beyond [`MAX_TRACKING_ERROR_RAD`]).
    pub fn rejected_inputs(&self) -> u64 {
        self.rejected
    }

    /// Control period, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }
}

/// Which joints a parameter change applies to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointSelection {
    All,
    One(Joint),
}

impl From<Joint> for JointSelection {
    fn from(j: Joint) -> Self {
        JointSelection::One(j)
    }
}

/// Z(s) on all six joints ([`Joint`] order), each with its own parameters.
#[derive(Debug, Clone)]
pub struct Impedance6 {
    joints: [JointImpedance; N_JOINTS],
}

impl Impedance6 {
    /// Six filters at rest; an error names the first joint with bad parameters.
    pub fn new(params: [ImpedanceParams; N_JOINTS], dt_s: f64) -> Result<Self, ImpedanceError> {
        validate_period(dt_s)?;
        for j in Joint::ALL {
            params[j.index()]
                .validate_for_period(dt_s)
                .map_err(|e| e.at(j))?;
        }
        let joints = params.map(|p| JointImpedance::new(p, dt_s).expect("validated above"));
        Ok(Impedance6 { joints })
    }

    /// τ_des (Nm) = Z·(θ_des − θ_act) per joint, angles in rad. A joint whose
    /// angles are non-finite (or whose error exceeds [`MAX_TRACKING_ERROR_RAD`])
    /// holds its previous torque, see [`JointImpedance`].
    pub fn step(&mut self, theta_des: &JointArray, theta_act: &JointArray) -> JointArray {
        let mut tau = [0.0; N_JOINTS];
        for (i, z) in self.joints.iter_mut().enumerate() {
            tau[i] = z.step(theta_des[i] - theta_act[i]);
        }
        tau
    }

    /// Starts a ramp to `p` on the selected joints; invalid `p` changes nothing.
    pub fn set_params(
        &mut self,
        which: JointSelection,
        p: ImpedanceParams,
    ) -> Result<(), ImpedanceError> {
        match which {
            JointSelection::One(j) => self.joints[j.index()].set_params(p).map_err(|e| e.at(j)),
            JointSelection::All => {
                p.validate_for_period(self.joints[0].dt_s)?;
                for z in &mut self.joints {
                    z.set_params(p)?;
                }
                Ok(())
            }
        }
    }

    /// Sets the ramp time (s) of every joint; see [`JointImpedance::set_ramp_time_s`].
    pub fn set_ramp_time_s(&mut self, ramp_time_s: f64) -> Result<(), ImpedanceError> {
        // Validate once so that a refusal changes no joint.
        if !(ramp_time_s.is_finite() && (0.0..=MAX_RAMP_TIME_S).contains(&ramp_time_s)) {
            return Err(ImpedanceErrorKind::BadRampTime { value: ramp_time_s }.into());
        }
        for z in &mut self.joints {
            z.set_ramp_time_s(ramp_time_s)?;
        }
        Ok(())
    }

    /// Parameters in force now, per joint.
    pub fn params(&self) -> [ImpedanceParams; N_JOINTS] {
        std::array::from_fn(|i| self.joints[i].params())
    }

    /// Ramp targets, per joint.
    pub fn target_params(&self) -> [ImpedanceParams; N_JOINTS] {
        std::array::from_fn(|i| self.joints[i].target_params())
    }

    /// One joint's filter.
    pub fn joint(&self, j: Joint) -> &JointImpedance {
        &self.joints[j.index()]
    }

    /// All joints to rest; see [`JointImpedance::reset`].
    pub fn reset(&mut self) {
        for z in &mut self.joints {
            z.reset();
        }
    }

    /// Rejected inputs summed over the six joints.
    pub fn rejected_inputs(&self) -> u64 {
        self.joints
            .iter()
            .map(JointImpedance::rejected_inputs)
            .sum()
    }
}

fn polar(z: Complex<f64>) -> (f64, f64) {
    (z.norm(), z.arg().to_degrees())
}

/// Z(jω) of the continuous profile at `f_hz` (Hz): (|Z| in Nm/rad, phase in degrees).
pub fn continuous_response(p: ImpedanceParams, f_hz: f64) -> (f64, f64) {
    let wc = 2.0 * std::f64::consts::PI * p.f_cut_hz;
    let s = Complex::new(0.0, 2.0 * std::f64::consts::PI * f_hz);
    let z = (s * p.k_high_nm_per_rad + wc * p.k_low_nm_per_rad) / (s + wc);
    polar(z)
}

/// Frequency response of the difference equation [`JointImpedance`] runs
/// (period `dt_s`, s), at z = e^{jωT}: (|Z| in Nm/rad, phase in degrees).
/// X/E = β·(1 + z⁻¹)/(1 − α·z⁻¹), Z = k_high + (k_low − k_high)·X/E.
pub fn discrete_response(p: ImpedanceParams, f_hz: f64, dt_s: f64) -> (f64, f64) {
    let (alpha, beta) = lowpass_coefficients(p.f_cut_hz, dt_s);
    let z_inv = Complex::new(0.0, -2.0 * std::f64::consts::PI * f_hz * dt_s).exp();
    let l = (z_inv + 1.0) * beta / (-(z_inv * alpha) + 1.0);
    let z = l * (p.k_low_nm_per_rad - p.k_high_nm_per_rad) + p.k_high_nm_per_rad;
    polar(z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    const DT: f64 = DT_CONTROL_S;

    fn params(k_low: f64, k_high: f64, f_cut: f64) -> ImpedanceParams {
        ImpedanceParams {
            k_low_nm_per_rad: k_low,
            k_high_nm_per_rad: k_high,
            f_cut_hz: f_cut,
        }
    }

    /// The Fig. 3 family: k_low = 150, f_cut = 1 Hz.
    fn fig3() -> Vec<ImpedanceParams> {
        [150.0, 100.0, 50.0, 30.0, 15.0, 0.0]
            .iter()
            .map(|&kh| params(150.0, kh, 1.0))
            .collect()
    }

    fn beta_of(f_cut: f64, dt: f64) -> f64 {
        let a = (2.0 * PI * f_cut * dt / 2.0).tan();
        a / (1.0 + a)
    }

    #[test]
    fn dc_gain_is_k_low() {
        for p in fig3().into_iter().chain([params(100.0, 200.0, 3.0)]) {
            let mut z = JointImpedance::new(p, DT).unwrap();
            let e = 0.2;
            let mut tau = 0.0;
            for _ in 0..2000 {
                tau = z.step(e);
            }
            assert!(
                (tau - p.k_low_nm_per_rad * e).abs() < 1e-9,
                "{p:?}: settled at {tau}"
            );
            let (mag, phase) = discrete_response(p, 0.0, DT);
            assert!((mag - p.k_low_nm_per_rad).abs() < 1e-9);
            assert!(phase.abs() < 1e-9 || p.k_low_nm_per_rad == 0.0);
        }
    }

    #[test]
    fn nyquist_gain_is_k_high_and_first_step_has_tustin_feedthrough() {
        for p in fig3() {
            let (mag, _) = discrete_response(p, 0.5 / DT, DT);
            assert!(
                (mag - p.k_high_nm_per_rad).abs() < 1e-9,
                "{p:?}: |Z(Nyquist)| = {mag}"
            );
            let (cmag, _) = continuous_response(p, 1e7);
            assert!((cmag - p.k_high_nm_per_rad).abs() < 1e-3);

            // From rest, the first output to a step e is
            // k_high·e + (k_low − k_high)·β·e (Tustin direct feedthrough).
            let mut z = JointImpedance::new(p, DT).unwrap();
            let e = 0.1;
            let expected = (p.k_high_nm_per_rad
                + (p.k_low_nm_per_rad - p.k_high_nm_per_rad) * beta_of(1.0, DT))
                * e;
            assert!((z.step(e) - expected).abs() < 1e-12);
        }
    }

    #[test]
    fn low_pass_and_constant_stiffness_special_cases() {
        // k_high = k_low: exactly k·e at every step, any input.
        let mut z = JointImpedance::new(params(100.0, 100.0, 1.0), DT).unwrap();
        for n in 0..500 {
            let e = 0.3 * (0.37 * n as f64).sin() + 0.01 * (n % 7) as f64;
            assert_eq!(z.step(e), 100.0 * e);
        }
        // k_high = 0: a low-pass filter, |Z| falls below k_low above f_cut, phase → −90°.
        let p = params(150.0, 0.0, 1.0);
        let (m10, ph10) = continuous_response(p, 10.0);
        assert!(m10 < 150.0 / 9.0 && ph10 < -80.0);
        let (m10d, _) = discrete_response(p, 10.0, DT);
        assert!(m10d < 150.0 / 9.0);
    }

    #[test]
    fn response_at_f_cut_matches_closed_form() {
        // Z(jω_c) = (k_low + j·k_high)/(1 + j):
        // |Z| = sqrt(k_low² + k_high²)/√2, ∠Z = atan2(k_high, k_low) − 45°.
        let mut cases = fig3();
        cases.extend([
            params(100.0, 50.0, 1.0),
            params(200.0, 100.0, 1.0),
            params(100.0, 200.0, 3.0),
            params(20.0, 80.0, 12.0),
            params(0.0, 0.0, 1.0),
        ]);
        for p in cases {
            let (kl, kh) = (p.k_low_nm_per_rad, p.k_high_nm_per_rad);
            let mag = (kl * kl + kh * kh).sqrt() / 2f64.sqrt();
            let (cm, cp) = continuous_response(p, p.f_cut_hz);
            let (dm, dp) = discrete_response(p, p.f_cut_hz, DT);
            assert!((cm - mag).abs() < 1e-9, "{p:?} continuous {cm} vs {mag}");
            assert!((dm - mag).abs() < 1e-9, "{p:?} discrete {dm} vs {mag}");
            if mag > 0.0 {
                let phase = kh.atan2(kl).to_degrees() - 45.0;
                assert!((cp - phase).abs() < 1e-9, "{p:?} phase {cp} vs {phase}");
                assert!((dp - phase).abs() < 1e-9, "{p:?} phase {dp} vs {phase}");
            }
        }
    }

    #[test]
    fn discrete_tracks_continuous_up_to_10_hz() {
        // The prewarped Tustin filter at f equals the continuous one at the
        // warped f' = f·w, w = [tan(πfT)/(πfT)] / [tan(πf_cT)/(πf_cT)]
        // (w = 1 at f_cut, w ≈ 1.034 at 10 Hz with T = 10 ms). A one-pole,
        // one-zero |Z| changes by at most a factor w between f and f' (its
        // log-log slope is within ±1) and its phase by at most |ln w| rad
        // (pole and zero each move the phase by ≤ 0.5 rad per unit of ln f).
        // So: ||Z_d|/|Z_c| − 1| ≤ max(w, 1/w) − 1 and |Δ∠| ≤ |ln w|, i.e.
        // ≤ 3.4 % and ≤ 1.9° over 0.01..10 Hz.
        let mut cases = fig3();
        cases.extend([params(100.0, 50.0, 1.0), params(100.0, 200.0, 3.0)]);
        let warp_ratio = |f: f64| (PI * f * DT).tan() / (PI * f * DT);
        for p in cases {
            for f in log_space(0.01, 10.0, 200) {
                let w = warp_ratio(f) / warp_ratio(p.f_cut_hz);
                let (cm, cp) = continuous_response(p, f);
                let (dm, dp) = discrete_response(p, f, DT);
                let mag_tol = (w.max(1.0 / w) - 1.0) * cm + 1e-9;
                assert!(
                    (dm - cm).abs() <= mag_tol,
                    "{p:?} at {f} Hz: {dm} vs {cm} (tolerance {mag_tol})"
                );
                let phase_tol = w.ln().abs().to_degrees() + 1e-9;
                assert!(
                    (dp - cp).abs() <= phase_tol,
                    "{p:?} at {f} Hz: {dp}° vs {cp}° (tolerance {phase_tol})"
                );
                assert!(w < 1.035 && phase_tol < 2.0);
            }
        }
    }

    fn log_space(a: f64, b: f64, n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| a * (b / a).powf(i as f64 / (n - 1) as f64))
            .collect()
    }

    #[test]
    fn step_response_is_monotone_with_time_constant_one_over_omega_c() {
        let e = 0.1;
        for f_cut in [0.5, 1.0, 3.0] {
            let p = params(150.0, 30.0, f_cut);
            let mut z = JointImpedance::new(p, DT).unwrap();
            let final_tau = 150.0 * e;
            let tau0 = z.step(e);
            assert!(tau0 < final_tau);
            let mut prev = tau0;
            let tc = 1.0 / (2.0 * PI * f_cut);
            let mut checked = 0;
            for n in 1..3000 {
                let tau = z.step(e);
                assert!(
                    tau >= prev && tau <= final_tau + 1e-12,
                    "not monotone at {n}"
                );
                prev = tau;
                let remaining = (final_tau - tau) / (final_tau - tau0);
                if remaining > 1e-6 {
                    // remaining = exp(−t/τ_c) for the continuous filter.
                    let tc_est = -(n as f64 * DT) / remaining.ln();
                    assert!(
                        (tc_est - tc).abs() < 0.01 * tc,
                        "f_cut {f_cut}: time constant {tc_est} vs {tc}"
                    );
                    checked += 1;
                }
            }
            assert!(checked > 10);
            assert!((prev - final_tau).abs() < 1e-9);
        }
    }

    /// Upper bound of the per-step change of β = a/(1+a), a = tan(πfT), when
    /// f moves by `df` within [0, f_max]: dβ/da ≤ 1, da/df = πT·sec²(πfT).
    fn beta_step_bound(df: f64, f_max: f64) -> f64 {
        let c = (PI * f_max * DT).cos();
        PI * DT / (c * c) * df.abs()
    }

    /// Runs `errors` through a filter that is switched from `old` to `new` at
    /// step `switch`, and checks each step's output against a copy that kept
    /// the previous step's parameters: the difference must stay within
    /// (|Δk_low| + |Δk_high|)·E/N + |k_low − k_high|_max·Δβ_step·4E.
    /// Returns the largest difference seen.
    fn max_param_induced_change(
        old: ImpedanceParams,
        new: ImpedanceParams,
        ramp_time_s: f64,
        errors: &[f64],
        switch: usize,
    ) -> (f64, f64) {
        let mut z = JointImpedance::new(old, DT).unwrap();
        z.set_ramp_time_s(ramp_time_s).unwrap();
        let e_max = errors.iter().fold(0.0f64, |m, e| m.max(e.abs()));
        let n = ((ramp_time_s / DT).round() as u32).max(1) as f64;
        let dk = (new.k_low_nm_per_rad - old.k_low_nm_per_rad).abs()
            + (new.k_high_nm_per_rad - old.k_high_nm_per_rad).abs();
        let d_max = (old.k_low_nm_per_rad - old.k_high_nm_per_rad)
            .abs()
            .max((new.k_low_nm_per_rad - new.k_high_nm_per_rad).abs());
        let f_max = old.f_cut_hz.max(new.f_cut_hz);
        let bound = dk * e_max / n
            + d_max * beta_step_bound((new.f_cut_hz - old.f_cut_hz) / n, f_max) * 4.0 * e_max
            + 1e-12;
        let mut worst = 0.0f64;
        for (i, &e) in errors.iter().enumerate() {
            let mut frozen = z.clone();
            frozen.ramp_steps = 0;
            frozen.ramp_done = 0;
            if i == switch {
                z.set_params(new).unwrap();
            }
            let tau = z.step(e);
            let tau_frozen = frozen.step(e);
            worst = worst.max((tau - tau_frozen).abs());
        }
        assert!((z.params().k_low_nm_per_rad - new.k_low_nm_per_rad).abs() < 1e-12);
        (worst, bound)
    }

    #[test]
    fn parameter_change_is_bumpless() {
        let old = params(100.0, 50.0, 1.0);
        let new = params(200.0, 100.0, 3.0);
        let constant: Vec<f64> = vec![0.1; 300];
        let sine: Vec<f64> = (0..300)
            .map(|n| 0.1 * (2.0 * PI * 0.8 * n as f64 * DT).sin())
            .collect();
        for errors in [&constant, &sine] {
            let (worst, bound) = max_param_induced_change(old, new, 0.5, errors, 150);
            assert!(worst <= bound, "parameter-induced step {worst} > {bound}");
            // The same change applied at once jumps by far more: the test can fail.
            let (jump, _) = max_param_induced_change(old, new, 0.0, errors, 150);
            assert!(
                jump > 5.0 * bound,
                "immediate change {jump} vs bound {bound}"
            );
        }

        // Constant error, settled: the output moves linearly, by exactly
        // Δk_low·e/N per step, from 100·e to 200·e.
        let mut z = JointImpedance::new(old, DT).unwrap();
        let e = 0.1;
        let mut prev = 0.0;
        for _ in 0..3000 {
            prev = z.step(e);
        }
        z.set_params(new).unwrap();
        assert_eq!(z.target_params(), new);
        for _ in 0..50 {
            let tau = z.step(e);
            assert!(((tau - prev) - 100.0 * e / 50.0).abs() < 1e-9);
            prev = tau;
        }
        assert!(!z.is_ramping());
        assert_eq!(z.params(), new);
        assert!((z.step(e) - 200.0 * e).abs() < 1e-9);
    }

    #[test]
    fn mid_ramp_change_restarts_from_current_values() {
        let mut z = JointImpedance::new(params(100.0, 100.0, 1.0), DT).unwrap();
        z.set_params(params(200.0, 200.0, 1.0)).unwrap();
        for _ in 0..25 {
            z.step(0.0);
        }
        let mid = z.params();
        assert!((mid.k_low_nm_per_rad - 150.0).abs() < 1e-9);
        z.set_params(params(100.0, 100.0, 1.0)).unwrap();
        z.step(0.0);
        // One step of 50 into the new 50-step ramp from 150 back to 100.
        assert!((z.params().k_low_nm_per_rad - 149.0).abs() < 1e-9);
    }

    #[test]
    fn non_finite_and_out_of_range_inputs_are_rejected_and_output_held() {
        let mut z = JointImpedance::new(params(100.0, 50.0, 1.0), DT).unwrap();
        assert_eq!(z.step(f64::NAN), 0.0);
        assert_eq!(z.rejected_inputs(), 1);
        let mut last = 0.0;
        for _ in 0..10 {
            last = z.step(0.2);
        }
        let mut reference = z.clone();
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 4.0, -1e300] {
            assert_eq!(z.step(bad), last);
        }
        assert_eq!(z.rejected_inputs(), 6);
        // State untouched: the next valid step equals that of a filter that never saw them.
        assert_eq!(z.step(0.2), reference.step(0.2));

        let mut six = Impedance6::new([params(100.0, 50.0, 1.0); N_JOINTS], DT).unwrap();
        let des = [0.1; N_JOINTS];
        let mut act = [0.0; N_JOINTS];
        let tau1 = six.step(&des, &act);
        act[Joint::LeftKnee.index()] = f64::NAN;
        act[Joint::RightAnkle.index()] = f64::INFINITY;
        let tau2 = six.step(&des, &act);
        assert_eq!(six.rejected_inputs(), 2);
        assert_eq!(tau2[Joint::LeftKnee.index()], tau1[Joint::LeftKnee.index()]);
        assert_eq!(
            tau2[Joint::RightAnkle.index()],
            tau1[Joint::RightAnkle.index()]
        );
        assert!(tau2[Joint::LeftHip.index()] > tau1[Joint::LeftHip.index()]);
    }

    #[test]
    fn reset_returns_to_rest_and_finishes_ramp() {
        let mut z = JointImpedance::new(params(100.0, 50.0, 1.0), DT).unwrap();
        let first = z.clone().step(0.1);
        for _ in 0..20 {
            z.step(0.1);
        }
        z.set_params(params(120.0, 60.0, 2.0)).unwrap();
        z.step(0.1);
        z.reset();
        assert_eq!(z.params(), params(120.0, 60.0, 2.0));
        assert!(!z.is_ramping());
        assert_eq!(z.output_nm(), 0.0);
        let mut fresh = JointImpedance::new(params(120.0, 60.0, 2.0), DT).unwrap();
        assert_eq!(z.step(0.1), fresh.step(0.1));
        assert_ne!(first, fresh.step(0.1));
    }

    #[test]
    fn impedance6_sets_one_joint_or_all() {
        let p = params(100.0, 50.0, 1.0);
        let mut six = Impedance6::new([p; N_JOINTS], DT).unwrap();
        six.set_ramp_time_s(0.0).unwrap();
        let q = params(200.0, 100.0, 2.0);
        six.set_params(Joint::RightKnee.into(), q).unwrap();
        let now = six.params();
        for j in Joint::ALL {
            let expect = if j == Joint::RightKnee { q } else { p };
            assert_eq!(now[j.index()], expect);
        }
        six.set_params(JointSelection::All, q).unwrap();
        assert_eq!(six.params(), [q; N_JOINTS]);
        let err = six
            .set_params(Joint::LeftAnkle.into(), params(-1.0, 0.0, 1.0))
            .unwrap_err();
        assert_eq!(err.joint, Some(Joint::LeftAnkle));
        assert!(
            err.to_string()
                .starts_with("left_ankle: k_low_nm_per_rad = -1")
        );
        assert_eq!(six.params(), [q; N_JOINTS]);
    }

    #[test]
    fn bad_settings_are_refused_with_named_field_and_fix() {
        let ok = params(100.0, 50.0, 1.0);
        assert!(ok.validate().is_ok());
        let cases: [(ImpedanceParams, &str); 6] = [
            (params(f64::NAN, 50.0, 1.0), "k_low_nm_per_rad = NaN"),
            (
                params(100.0, -5.0, 1.0),
                "k_high_nm_per_rad = -5 Nm/rad is outside",
            ),
            (params(100.0, 2500.0, 1.0), "k_high_nm_per_rad = 2500"),
            (
                params(100.0, 50.0, 0.0),
                "f_cut_hz = 0 Hz is outside (0, 50)",
            ),
            (params(100.0, 50.0, 50.0), "f_cut_hz = 50 Hz"),
            (params(100.0, 50.0, f64::INFINITY), "f_cut_hz = inf"),
        ];
        for (p, expected) in cases {
            let msg = p.validate().unwrap_err().to_string();
            assert!(msg.contains(expected), "{msg:?} lacks {expected:?}");
            assert!(msg.contains("; set "), "{msg:?} gives no fix");
            assert!(!msg.contains('\n'));
            assert!(JointImpedance::new(p, DT).is_err());
        }
        // Nyquist follows the period.
        assert!(params(1.0, 1.0, 60.0).validate_for_period(0.001).is_ok());
        let msg = JointImpedance::new(ok, 0.0).unwrap_err().to_string();
        assert!(msg.contains("dt_s = 0"), "{msg}");
        let mut z = JointImpedance::new(ok, DT).unwrap();
        let msg = z.set_ramp_time_s(-1.0).unwrap_err().to_string();
        assert!(msg.contains("ramp_time_s = -1"), "{msg}");
        assert!(z.set_params(params(1.0, 1.0, 70.0)).is_err());
        assert_eq!(z.target_params(), ok);
        let msg = Impedance6::new([ok, ok, ok, ok, params(1.0, f64::NAN, 1.0), ok], DT)
            .unwrap_err()
            .to_string();
        assert!(
            msg.starts_with("left_knee: k_high_nm_per_rad = NaN"),
            "{msg}"
        );
    }

    fn any_input() -> impl Strategy<Value = f64> {
        prop_oneof![
            -4.0..4.0f64,
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            Just(1e300),
            Just(-f64::MAX),
            any::<f64>(),
        ]
    }

    fn any_params() -> impl Strategy<Value = ImpedanceParams> {
        (
            0.0..=MAX_STIFFNESS_NM_PER_RAD,
            0.0..=MAX_STIFFNESS_NM_PER_RAD,
            1e-3..49.9f64,
        )
            .prop_map(|(kl, kh, f)| params(kl, kh, f))
    }

    proptest! {
        #[test]
        fn no_nan_escapes(
            p0 in any_params(),
            p1 in any_params(),
            switch in 0usize..200,
            inputs in proptest::collection::vec(any_input(), 1..300),
        ) {
            let mut z = JointImpedance::new(p0, DT).unwrap();
            for (i, &e) in inputs.iter().enumerate() {
                if i == switch {
                    z.set_params(p1).unwrap();
                }
                let tau = z.step(e);
                prop_assert!(tau.is_finite(), "step {} input {} gave {}", i, e, tau);
            }
            let bad = inputs.iter().filter(|e| !(e.is_finite() && e.abs() <= MAX_TRACKING_ERROR_RAD)).count();
            prop_assert_eq!(z.rejected_inputs(), bad as u64);
        }
    }
}
