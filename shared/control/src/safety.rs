//! Safety module (paper, Methods, "Virtual Interaction Control";
//! docs/architecture.md, "Safety layers" 1 and 2).
//!
//! Part 1, in trajectory: desired angles clamped to the robot's and the
//! patient's range of motion ([`RomLimits`], [`RomClamp`]).
//! Part 2, in wecc on its input, whatever controller is plugged in: the
//! desired torque saturated to a configured maximum and its rate of change
//! bounded to 200 Nm/s ([`TorqueGuard`]), "to avoid abrupt changes in the
//! desired torque interaction values, which are potentially harmful to the
//! patient".
//!
//! Angles in rad, torques in Nm, flexion and dorsiflexion positive.

use std::fmt;

use crate::{Joint, JointArray, N_JOINTS};

/// Bound on |dτ/dt| of the desired interaction torque, Nm/s (paper, Methods).
pub const MAX_TORQUE_RATE_NM_PER_S: f64 = 200.0;

/// Shortest and longest control period accepted, s.
const MIN_DT_S: f64 = 1e-6;
const MAX_DT_S: f64 = 1.0;

/// Range of motion per joint, rad, in [`Joint`] order: `min_rad[i] < max_rad[i]`.
///
/// Build it with [`RomLimits::new`], [`RomLimits::exo_h3`] or
/// [`RomLimits::intersect`], which guarantee that ordering; the fields are
/// public for reading and recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RomLimits {
    /// Lower limit, rad (extension for hip and knee, plantarflexion for the ankle).
    pub min_rad: JointArray,
    /// Upper limit, rad (flexion for hip and knee, dorsiflexion for the ankle).
    pub max_rad: JointArray,
}

impl RomLimits {
    /// The Exo-H3's mechanical ROM (paper, Methods): hip 105° flexion / 30°
    /// extension, knee 105° flexion / 5° extension, ankle 30° plantar- and
    /// dorsiflexion, on both legs.
    pub fn exo_h3() -> RomLimits {
        // (min, max) in degrees per joint kind: hip, knee, ankle.
        const DEG: [(f64, f64); 3] = [(-30.0, 105.0), (-5.0, 105.0), (-30.0, 30.0)];
        let mut min_rad = [0.0; N_JOINTS];
        let mut max_rad = [0.0; N_JOINTS];
        for j in Joint::ALL {
            let (lo, hi) = DEG[j.kind() as usize];
            min_rad[j.index()] = lo.to_radians();
            max_rad[j.index()] = hi.to_radians();
        }
        RomLimits { min_rad, max_rad }
    }

    /// Limits from per-joint bounds (rad): each finite, min < max.
    pub fn new(min_rad: JointArray, max_rad: JointArray) -> Result<RomLimits, RomError> {
        for j in Joint::ALL {
            let (min, max) = (min_rad[j.index()], max_rad[j.index()]);
            if !(min.is_finite() && max.is_finite()) {
                return Err(RomError::NonFinite { joint: j, min, max });
            }
            if min >= max {
                return Err(RomError::Empty { joint: j, min, max });
            }
        }
        Ok(RomLimits { min_rad, max_rad })
    }

    /// The range allowed by both (e.g. the device's and a patient's). An empty
    /// result for any joint is an error naming that joint and both ranges.
    pub fn intersect(&self, other: &RomLimits) -> Result<RomLimits, RomError> {
        let mut min_rad = [0.0; N_JOINTS];
        let mut max_rad = [0.0; N_JOINTS];
        for j in Joint::ALL {
            let i = j.index();
            let (lo, hi) = (
                self.min_rad[i].max(other.min_rad[i]),
                self.max_rad[i].min(other.max_rad[i]),
            );
            // NaN bounds fall through to `RomLimits::new`, which names them.
            if lo >= hi {
                return Err(RomError::Disjoint {
                    joint: j,
                    a: (self.min_rad[i], self.max_rad[i]),
                    b: (other.min_rad[i], other.max_rad[i]),
                });
            }
            min_rad[i] = lo;
            max_rad[i] = hi;
        }
        RomLimits::new(min_rad, max_rad)
    }

    /// Whether every joint angle is finite and inside its range (bounds included).
    pub fn contains(&self, theta_rad: &JointArray) -> bool {
        (0..N_JOINTS).all(|i| theta_rad[i] >= self.min_rad[i] && theta_rad[i] <= self.max_rad[i])
    }

    /// Clamps each angle (rad) into its range; bit i of the mask is set when
    /// joint i was changed. Stateless, so a non-finite angle (a fault, not a
    /// position) has no "last good" value to fall back to: it becomes the
    /// neutral standing posture, 0 rad, clamped into the range (0 rad lies
    /// inside the Exo-H3 ROM of every joint), and its bit is set. The loop
    /// should use [`RomClamp`], which holds the last good value instead.
    /// Idempotent: `clamp(clamp(x).0) == clamp(x)` with a zero mask.
    pub fn clamp(&self, theta_rad: &JointArray) -> (JointArray, u8) {
        let mut out = [0.0; N_JOINTS];
        let mut mask = 0u8;
        for i in 0..N_JOINTS {
            let x = theta_rad[i];
            let v = if x.is_finite() { x } else { 0.0 };
            out[i] = self.clamp_one(i, v);
            if !x.is_finite() || out[i] != x {
                mask |= 1 << i;
            }
        }
        (out, mask)
    }

    /// Never panics, even for limits built by hand with min > max (then the
    /// result is `max`).
    fn clamp_one(&self, i: usize, x: f64) -> f64 {
        x.max(self.min_rad[i]).min(self.max_rad[i])
    }
}

/// What is wrong with a range of motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RomError {
    /// A bound is NaN or infinite.
    NonFinite { joint: Joint, min: f64, max: f64 },
    /// min ≥ max.
    Empty { joint: Joint, min: f64, max: f64 },
    /// Two ranges do not overlap.
    Disjoint {
        joint: Joint,
        a: (f64, f64),
        b: (f64, f64),
    },
}

fn fmt_range(f: &mut fmt::Formatter<'_>, (min, max): (f64, f64)) -> fmt::Result {
    write!(
        f,
        "[{:.1}°, {:.1}°] ([{min:.4}, {max:.4}] rad)",
        min.to_degrees(),
        max.to_degrees()
    )
}

impl fmt::Display for RomError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            RomError::NonFinite { joint, min, max } => write!(
                f,
                "{}: ROM bounds {min}..{max} rad are not numbers; set finite bounds",
                joint.name()
            ),
            RomError::Empty { joint, min, max } => {
                write!(f, "{}: ROM ", joint.name())?;
                fmt_range(f, (min, max))?;
                write!(f, " is empty; set min below max")
            }
            RomError::Disjoint { joint, a, b } => {
                write!(f, "{}: ROM ", joint.name())?;
                fmt_range(f, a)?;
                write!(f, " and ROM ")?;
                fmt_range(f, b)?;
                write!(
                    f,
                    " do not overlap; correct the patient ROM so that it overlaps the device ROM"
                )
            }
        }
    }
}

impl std::error::Error for RomError {}

/// ROM clamp for the control loop: like [`RomLimits::clamp`], but a
/// non-finite angle holds that joint's last clamped value (the last safe
/// desired angle) and is counted.
#[derive(Debug, Clone)]
pub struct RomClamp {
    limits: RomLimits,
    last_rad: JointArray,
    rejected: u64,
}

impl RomClamp {
    /// Starts holding `initial_rad` clamped into `limits` (non-finite joints of
    /// `initial_rad` start at 0 rad clamped, see [`RomLimits::clamp`]).
    pub fn new(limits: RomLimits, initial_rad: &JointArray) -> RomClamp {
        RomClamp {
            limits,
            last_rad: limits.clamp(initial_rad).0,
            rejected: 0,
        }
    }

    /// Clamped angles (rad) and the mask of joints changed (clamped or held).
    pub fn step(&mut self, theta_rad: &JointArray) -> (JointArray, u8) {
        let mut mask = 0u8;
        for (i, &x) in theta_rad.iter().enumerate() {
            if x.is_finite() {
                let v = self.limits.clamp_one(i, x);
                if v != x {
                    mask |= 1 << i;
                }
                self.last_rad[i] = v;
            } else {
                self.rejected += 1;
                mask |= 1 << i;
            }
        }
        (self.last_rad, mask)
    }

    /// New limits from now on; the held values are clamped into them.
    pub fn set_limits(&mut self, limits: RomLimits) {
        self.limits = limits;
        self.last_rad = limits.clamp(&self.last_rad).0;
    }

    pub fn limits(&self) -> &RomLimits {
        &self.limits
    }

    /// Non-finite joint angles rejected since construction.
    pub fn rejected_inputs(&self) -> u64 {
        self.rejected
    }
}

/// `x` limited to [−limit, limit]. `limit` must be finite and ≥ 0; otherwise,
/// and for NaN `x`, the result is 0.0 (zero torque is the transparent, safe
/// command). ±∞ saturates to ±limit.
pub fn saturate(x: f64, limit: f64) -> f64 {
    if !(limit.is_finite() && limit >= 0.0) || x.is_nan() {
        return 0.0;
    }
    if x > limit {
        limit
    } else if x < -limit {
        -limit
    } else {
        x
    }
}

/// [`saturate`] per joint.
pub fn saturate_array(x: &JointArray, limit: &JointArray) -> JointArray {
    std::array::from_fn(|i| saturate(x[i], limit[i]))
}

/// What is wrong with a torque guard setting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SafetyError {
    /// A torque limit is not finite or negative.
    BadTorqueLimit { joint: Joint, value: f64 },
    /// The rate bound is not finite or not positive.
    BadRate { value: f64 },
    /// The control period is not finite or outside [1 µs, 1 s].
    BadPeriod { value: f64 },
}

impl fmt::Display for SafetyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            SafetyError::BadTorqueLimit { joint, value } => write!(
                f,
                "{}: max_abs_nm = {value} Nm is invalid; set a finite torque limit >= 0 Nm",
                joint.name()
            ),
            SafetyError::BadRate { value } => write!(
                f,
                "max_rate_nm_per_s = {value} Nm/s is invalid; set a finite rate > 0 \
                 (the paper uses {MAX_TORQUE_RATE_NM_PER_S} Nm/s)"
            ),
            SafetyError::BadPeriod { value } => write!(
                f,
                "control period dt_s = {value} s is invalid; use a finite period in \
                 {MIN_DT_S}..={MAX_DT_S} s (0.01 for the 100 Hz loop)"
            ),
        }
    }
}

impl std::error::Error for SafetyError {}

fn check_rate_and_period(max_rate_nm_per_s: f64, dt_s: f64) -> Result<(), SafetyError> {
    if !(max_rate_nm_per_s.is_finite() && max_rate_nm_per_s > 0.0) {
        return Err(SafetyError::BadRate {
            value: max_rate_nm_per_s,
        });
    }
    if !(dt_s.is_finite() && (MIN_DT_S..=MAX_DT_S).contains(&dt_s)) {
        return Err(SafetyError::BadPeriod { value: dt_s });
    }
    Ok(())
}

/// Bounds each joint's per-step torque change to `max_rate_nm_per_s · dt_s`.
/// A non-finite input joint holds the previous output (counted).
#[derive(Debug, Clone)]
pub struct TorqueRateLimiter {
    max_rate_nm_per_s: f64,
    dt_s: f64,
    /// Largest change per step, Nm.
    max_step_nm: f64,
    /// Previous output, Nm.
    prev: JointArray,
    rejected: u64,
    last_limited: u8,
}

impl TorqueRateLimiter {
    /// Starts from zero torque.
    pub fn new(max_rate_nm_per_s: f64, dt_s: f64) -> Result<Self, SafetyError> {
        check_rate_and_period(max_rate_nm_per_s, dt_s)?;
        Ok(TorqueRateLimiter {
            max_rate_nm_per_s,
            dt_s,
            max_step_nm: max_rate_nm_per_s * dt_s,
            prev: [0.0; N_JOINTS],
            rejected: 0,
            last_limited: 0,
        })
    }

    /// Output (Nm) as close to `tau_in` as the rate bound allows.
    pub fn step(&mut self, tau_in: &JointArray) -> JointArray {
        let mut mask = 0u8;
        for (i, &x) in tau_in.iter().enumerate() {
            let target = if x.is_finite() {
                x
            } else {
                self.rejected += 1;
                self.prev[i]
            };
            let prev = self.prev[i];
            let d = self.max_step_nm;
            // Take the target itself when reachable (prev + (target − prev)
            // may differ from target in the last bit).
            let out = if target > prev + d {
                prev + d
            } else if target < prev - d {
                prev - d
            } else {
                target
            };
            if out != x {
                mask |= 1 << i;
            }
            self.prev[i] = out;
        }
        self.last_limited = mask;
        self.prev
    }

    /// Continues from `tau` (Nm); non-finite joints restart from 0 Nm.
    pub fn reset_to(&mut self, tau: &JointArray) {
        self.prev = std::array::from_fn(|i| if tau[i].is_finite() { tau[i] } else { 0.0 });
    }

    /// Previous output, Nm.
    pub fn output(&self) -> JointArray {
        self.prev
    }

    pub fn max_rate_nm_per_s(&self) -> f64 {
        self.max_rate_nm_per_s
    }

    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Non-finite input joints since construction.
    pub fn rejected_inputs(&self) -> u64 {
        self.rejected
    }

    /// Bit i set when joint i's output differed from its input in the last step.
    pub fn last_limited(&self) -> u8 {
        self.last_limited
    }
}

/// The wecc input guard (safety part 2): whatever torque the plugged-in
/// controller sends, the output satisfies |τ| ≤ max_abs and
/// |Δτ| ≤ max_rate·dt on every joint at every step.
///
/// Per joint: a non-finite input is rejected (counted) and treated as "hold
/// the previous output"; then the input is saturated to ±max_abs; then rate
/// limited. Since the previous output is already within ±max_abs, the rate
/// step towards a saturated target stays within it too.
#[derive(Debug, Clone)]
pub struct TorqueGuard {
    max_abs_nm: JointArray,
    limiter: TorqueRateLimiter,
    rejected: u64,
    last_limited: u8,
}

impl TorqueGuard {
    /// `max_abs_nm`: per-joint torque limit (Nm, finite, ≥ 0);
    /// `max_rate_nm_per_s`: rate bound (the paper's is
    /// [`MAX_TORQUE_RATE_NM_PER_S`]); `dt_s`: control period, s. Starts from 0 Nm.
    pub fn new(
        max_abs_nm: JointArray,
        max_rate_nm_per_s: f64,
        dt_s: f64,
    ) -> Result<TorqueGuard, SafetyError> {
        for j in Joint::ALL {
            let value = max_abs_nm[j.index()];
            if !(value.is_finite() && value >= 0.0) {
                return Err(SafetyError::BadTorqueLimit { joint: j, value });
            }
        }
        Ok(TorqueGuard {
            max_abs_nm,
            limiter: TorqueRateLimiter::new(max_rate_nm_per_s, dt_s)?,
            rejected: 0,
            last_limited: 0,
        })
    }

    /// Guarded torque (Nm) for the controller's `tau_in` (Nm).
    pub fn step(&mut self, tau_in: &JointArray) -> JointArray {
        let prev = self.limiter.output();
        let mut target = [0.0; N_JOINTS];
        for i in 0..N_JOINTS {
            target[i] = if tau_in[i].is_finite() {
                saturate(tau_in[i], self.max_abs_nm[i])
            } else {
                self.rejected += 1;
                prev[i]
            };
        }
        let out = self.limiter.step(&target);
        let mut mask = 0u8;
        for i in 0..N_JOINTS {
            // NaN != anything, so a rejected joint is always marked.
            if out[i] != tau_in[i] {
                mask |= 1 << i;
            }
        }
        self.last_limited = mask;
        out
    }

    /// Continues from `tau` (Nm) saturated to ±max_abs; non-finite joints
    /// restart from 0 Nm. For handing over bumplessly, e.g. after a mode switch.
    pub fn reset_to(&mut self, tau: &JointArray) {
        let mut t = [0.0; N_JOINTS];
        for i in 0..N_JOINTS {
            t[i] = saturate(tau[i], self.max_abs_nm[i]);
        }
        self.limiter.reset_to(&t);
    }

    /// Previous output, Nm.
    pub fn output(&self) -> JointArray {
        self.limiter.output()
    }

    pub fn max_abs_nm(&self) -> &JointArray {
        &self.max_abs_nm
    }

    pub fn max_rate_nm_per_s(&self) -> f64 {
        self.limiter.max_rate_nm_per_s()
    }

    /// Non-finite input joints since construction.
    pub fn rejected_inputs(&self) -> u64 {
        self.rejected
    }

    /// Bit i set when joint i's output differed from its input in the last
    /// step (rejected, saturated or rate limited).
    pub fn last_limited(&self) -> u8 {
        self.last_limited
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::DT_CONTROL_S;
    use proptest::prelude::*;

    fn deg(x: f64) -> f64 {
        x.to_radians()
    }

    #[test]
    fn exo_h3_rom_matches_the_paper() {
        let rom = RomLimits::exo_h3();
        for leg_offset in [0, 3] {
            // hip: 30° extension, 105° flexion
            assert!((rom.min_rad[leg_offset] - deg(-30.0)).abs() < 1e-12);
            assert!((rom.max_rad[leg_offset] - deg(105.0)).abs() < 1e-12);
            // knee: 5° extension, 105° flexion
            assert!((rom.min_rad[leg_offset + 1] - deg(-5.0)).abs() < 1e-12);
            assert!((rom.max_rad[leg_offset + 1] - deg(105.0)).abs() < 1e-12);
            // ankle: 30° plantarflexion, 30° dorsiflexion
            assert!((rom.min_rad[leg_offset + 2] - deg(-30.0)).abs() < 1e-12);
            assert!((rom.max_rad[leg_offset + 2] - deg(30.0)).abs() < 1e-12);
        }
        assert!(RomLimits::new(rom.min_rad, rom.max_rad).is_ok());
        assert!(rom.contains(&[0.0; N_JOINTS]));
    }

    #[test]
    fn clamp_limits_marks_and_replaces_non_finite() {
        let rom = RomLimits::exo_h3();
        let theta = [
            deg(120.0),
            deg(-10.0),
            deg(10.0),
            f64::NAN,
            f64::INFINITY,
            deg(-30.0),
        ];
        let (out, mask) = rom.clamp(&theta);
        assert_eq!(out[0], rom.max_rad[0]);
        assert_eq!(out[1], rom.min_rad[1]);
        assert_eq!(out[2], deg(10.0));
        assert_eq!(out[3], 0.0);
        assert_eq!(out[4], 0.0);
        assert_eq!(out[5], rom.min_rad[5]);
        assert_eq!(mask, 0b01_1011);
        assert!(rom.contains(&out));
    }

    #[test]
    fn rom_clamp_holds_last_good_value() {
        let rom = RomLimits::exo_h3();
        let mut c = RomClamp::new(rom, &[0.0; N_JOINTS]);
        let good = [
            deg(20.0),
            deg(40.0),
            deg(5.0),
            deg(-10.0),
            deg(110.0),
            deg(0.0),
        ];
        let (first, mask) = c.step(&good);
        assert_eq!(mask, 1 << 4);
        assert_eq!(first[4], rom.max_rad[4]);
        let mut bad = good;
        bad[0] = f64::NAN;
        bad[2] = f64::NEG_INFINITY;
        bad[1] = deg(41.0);
        let (out, mask) = c.step(&bad);
        assert_eq!(out[0], deg(20.0));
        assert_eq!(out[2], deg(5.0));
        assert_eq!(out[1], deg(41.0));
        assert_eq!(mask, 0b01_0101);
        assert_eq!(c.rejected_inputs(), 2);

        // Narrower limits re-clamp what is held.
        let patient = RomLimits::new([deg(-10.0); N_JOINTS], [deg(15.0); N_JOINTS]).unwrap();
        c.set_limits(rom.intersect(&patient).unwrap());
        let (out, _) = c.step(&[f64::NAN; N_JOINTS]);
        assert!(c.limits().contains(&out));
        assert_eq!(out[0], deg(15.0));
    }

    #[test]
    fn intersect_narrows_and_names_disjoint_joint() {
        let rom = RomLimits::exo_h3();
        let mut min = [deg(-100.0); N_JOINTS];
        let mut max = [deg(100.0); N_JOINTS];
        min[Joint::LeftAnkle.index()] = deg(-10.0);
        let patient = RomLimits::new(min, max).unwrap();
        let both = rom.intersect(&patient).unwrap();
        assert_eq!(both.min_rad[Joint::LeftAnkle.index()], deg(-10.0));
        assert_eq!(both.max_rad[Joint::LeftAnkle.index()], deg(30.0));
        assert_eq!(both.max_rad[Joint::RightHip.index()], deg(100.0));
        assert_eq!(both.min_rad[Joint::RightKnee.index()], deg(-5.0));

        min[Joint::RightKnee.index()] = deg(110.0);
        max[Joint::RightKnee.index()] = deg(120.0);
        let far = RomLimits::new(min, max).unwrap();
        let err = rom.intersect(&far).unwrap_err();
        assert!(matches!(
            err,
            RomError::Disjoint {
                joint: Joint::RightKnee,
                ..
            }
        ));
        let msg = err.to_string();
        assert!(msg.starts_with("right_knee: ROM [-5.0°, 105.0°]"), "{msg}");
        assert!(msg.contains("and ROM [110.0°, 120.0°]"), "{msg}");
        assert!(msg.contains("do not overlap; correct"), "{msg}");
        // Touching ranges leave no room either.
        min[Joint::RightKnee.index()] = deg(105.0);
        assert!(rom.intersect(&RomLimits::new(min, max).unwrap()).is_err());
    }

    #[test]
    fn rom_new_rejects_bad_bounds_with_message() {
        let mut min = [-0.1; N_JOINTS];
        let mut max = [0.1; N_JOINTS];
        min[Joint::LeftHip.index()] = 0.2;
        let msg = RomLimits::new(min, max).unwrap_err().to_string();
        assert!(msg.starts_with("left_hip: ROM ["), "{msg}");
        assert!(msg.ends_with("is empty; set min below max"), "{msg}");
        min[Joint::LeftHip.index()] = -0.1;
        max[Joint::RightAnkle.index()] = f64::NAN;
        let msg = RomLimits::new(min, max).unwrap_err().to_string();
        assert!(
            msg.starts_with("right_ankle: ROM bounds -0.1..NaN rad"),
            "{msg}"
        );
    }

    #[test]
    fn saturate_bounds_and_handles_non_finite() {
        assert_eq!(saturate(5.0, 3.0), 3.0);
        assert_eq!(saturate(-5.0, 3.0), -3.0);
        assert_eq!(saturate(-2.5, 3.0), -2.5);
        assert_eq!(saturate(f64::INFINITY, 3.0), 3.0);
        assert_eq!(saturate(f64::NEG_INFINITY, 3.0), -3.0);
        assert_eq!(saturate(f64::NAN, 3.0), 0.0);
        assert_eq!(saturate(1.0, f64::NAN), 0.0);
        assert_eq!(saturate(1.0, -1.0), 0.0);
        assert_eq!(
            saturate_array(
                &[1.0, -9.0, 9.0, 0.5, f64::NAN, 2.0],
                &[2.0, 3.0, 4.0, 0.0, 1.0, 2.0]
            ),
            [1.0, -3.0, 4.0, 0.0, 0.0, 2.0]
        );
    }

    #[test]
    fn rate_limiter_ramps_at_the_bound() {
        let mut r = TorqueRateLimiter::new(MAX_TORQUE_RATE_NM_PER_S, DT_CONTROL_S).unwrap();
        // 200 Nm/s at 100 Hz: 2 Nm per step, so a 10 Nm step takes 5 steps.
        let input = [10.0, -10.0, 1.0, 0.0, 0.0, 0.0];
        for n in 1..=5 {
            let out = r.step(&input);
            assert!((out[0] - 2.0 * n as f64).abs() < 1e-12);
            assert!((out[1] + 2.0 * n as f64).abs() < 1e-12);
            assert_eq!(out[2], 1.0);
        }
        assert_eq!(r.step(&input), input);
        assert_eq!(r.last_limited(), 0);
        let out = r.step(&[f64::NAN, 10.0, 1.0, 0.0, 0.0, 0.0]);
        assert_eq!(out[0], 10.0);
        assert!((out[1] + 8.0).abs() < 1e-12);
        assert_eq!(r.rejected_inputs(), 1);
        assert_eq!(r.last_limited(), 0b11);
    }

    #[test]
    fn guard_saturates_rate_limits_and_holds_on_nan() {
        let max = [30.0, 30.0, 20.0, 30.0, 30.0, 20.0];
        let mut g = TorqueGuard::new(max, MAX_TORQUE_RATE_NM_PER_S, DT_CONTROL_S).unwrap();
        let mut out = [0.0; N_JOINTS];
        for _ in 0..100 {
            out = g.step(&[1e300, -50.0, 5.0, 0.0, 0.0, 0.0]);
        }
        assert_eq!(out, [30.0, -30.0, 5.0, 0.0, 0.0, 0.0]);
        assert_eq!(g.last_limited(), 0b011);
        let held = g.step(&[f64::NAN, f64::INFINITY, 5.0, 0.0, 0.0, 0.0]);
        assert_eq!(held, out);
        assert_eq!(g.rejected_inputs(), 2);
        assert_eq!(g.last_limited(), 0b011);
        // A jump of the controller's output reaches wecc as a 200 Nm/s ramp.
        let next = g.step(&[-30.0, -30.0, 5.0, 0.0, 0.0, 0.0]);
        assert!((next[0] - 28.0).abs() < 1e-12);
        assert_eq!(g.last_limited(), 0b001);

        g.reset_to(&[100.0, f64::NAN, -3.0, 0.0, 0.0, 0.0]);
        assert_eq!(g.output(), [30.0, 0.0, -3.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn guard_settings_are_checked_with_messages() {
        let mut max = [30.0; N_JOINTS];
        max[Joint::LeftKnee.index()] = -1.0;
        let msg = TorqueGuard::new(max, 200.0, 0.01).unwrap_err().to_string();
        assert_eq!(
            msg,
            "left_knee: max_abs_nm = -1 Nm is invalid; set a finite torque limit >= 0 Nm"
        );
        max[Joint::LeftKnee.index()] = f64::NAN;
        assert!(TorqueGuard::new(max, 200.0, 0.01).is_err());
        let max = [30.0; N_JOINTS];
        let msg = TorqueGuard::new(max, 0.0, 0.01).unwrap_err().to_string();
        assert!(msg.starts_with("max_rate_nm_per_s = 0 Nm/s is invalid; set a finite rate > 0"));
        let msg = TorqueGuard::new(max, 200.0, f64::NAN)
            .unwrap_err()
            .to_string();
        assert!(msg.starts_with("control period dt_s = NaN s is invalid; use"));
        assert!(TorqueRateLimiter::new(f64::INFINITY, 0.01).is_err());
    }

    fn any_torque() -> impl Strategy<Value = f64> {
        prop_oneof![
            -100.0..100.0f64,
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            Just(1e300),
            Just(-1e300),
            any::<f64>(),
        ]
    }

    fn any_angle() -> impl Strategy<Value = f64> {
        prop_oneof![
            -4.0..4.0f64,
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            any::<f64>(),
        ]
    }

    proptest! {
        #[test]
        fn guard_output_always_within_both_bounds(
            max in proptest::array::uniform6(0.0..500.0f64),
            rate in 1.0..1000.0f64,
            dt in 1e-4..0.05f64,
            inputs in proptest::collection::vec(proptest::array::uniform6(any_torque()), 1..200),
        ) {
            let mut g = TorqueGuard::new(max, rate, dt).unwrap();
            let mut prev = [0.0; N_JOINTS];
            for tau_in in &inputs {
                let out = g.step(tau_in);
                for i in 0..N_JOINTS {
                    prop_assert!(out[i].is_finite());
                    prop_assert!(out[i].abs() <= max[i], "|{}| > {}", out[i], max[i]);
                    prop_assert!((out[i] - prev[i]).abs() <= rate * dt + 1e-12);
                    let limited = g.last_limited() & (1 << i) != 0;
                    prop_assert_eq!(limited, out[i] != tau_in[i]);
                }
                prev = out;
            }
            let bad: usize = inputs.iter().flatten().filter(|x| !x.is_finite()).count();
            prop_assert_eq!(g.rejected_inputs(), bad as u64);
        }

        #[test]
        fn rom_clamp_is_idempotent_and_within_limits(
            theta in proptest::array::uniform6(any_angle()),
            lo in proptest::array::uniform6(-2.0..0.5f64),
            width in proptest::array::uniform6(0.01..2.0f64),
        ) {
            let hi: JointArray = std::array::from_fn(|i| lo[i] + width[i]);
            let patient = RomLimits::new(lo, hi).unwrap();
            for rom in [RomLimits::exo_h3(), patient] {
                let (once, _) = rom.clamp(&theta);
                prop_assert!(rom.contains(&once));
                let (twice, mask) = rom.clamp(&once);
                prop_assert_eq!(once, twice);
                prop_assert_eq!(mask, 0);
                let mut c = RomClamp::new(rom, &theta);
                let (held, _) = c.step(&theta);
                prop_assert!(rom.contains(&held));
            }
        }
    }
}
