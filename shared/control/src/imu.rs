//! IMU suit → teacher joint angles (paper, Methods, "IMU suit"): six IMUs on
//! the thighs, shanks and feet; joint angles are differences of the sagittal
//! angles of consecutive segments, with the trunk assumed vertical.
//!
//! # Frames and angles
//! World frame: x forward (walking direction), y left, z up; the sagittal
//! plane is x–z, seen from the subject's right. The hub's world frame may
//! face elsewhere: its heading of the walking direction ([`Mounting::heading_rad`],
//! about +z from the hub's x towards its y) turns each direction into this
//! frame before the angle is taken (0 after a hub heading reset facing the
//! treadmill).
//!
//! Segment angle φ: from the downward vertical, positive when the segment's
//! distal end is forward, φ = atan2(d_x, −d_z) for the segment's distal
//! direction d in world. For the foot, d points heel → toe, so a flat foot
//! has φ_foot = +π/2.
//!
//! Joint angles (flexion / dorsiflexion positive, as in the contract):
//! - hip   = φ_thigh − φ_trunk, φ_trunk = 0 (paper: trunk assumed vertical);
//! - knee  = φ_thigh − φ_shank (the shank swinging back is flexion);
//! - ankle = φ_foot − π/2 − φ_shank (toes up relative to the shank is
//!   dorsiflexion; a shank leaning forward over a flat foot is dorsiflexion).
//!
//! All three are wrapped to (−π, π].
use crate::{Joint, JointArray, N_JOINTS};
use std::f64::consts::{FRAC_PI_2, PI};
use std::fmt;

/// Number of IMUs in the suit.
pub const N_SEGMENTS: usize = 6;

/// A quaternion whose norm is within this of 1 is normalised; further off it
/// is refused as corrupt (a sensor fusion output drifts far less than this).
pub const QUAT_NORM_TOLERANCE: f64 = 0.1;

/// Smallest length of the segment direction's projection onto the sagittal
/// plane (unit direction) for an angle to be meaningful: 0.25 ≈ the segment
/// pointing 75.5° out of the plane, far beyond any hip abduction in gait.
pub const MIN_SAGITTAL_PROJECTION: f64 = 0.25;

/// Present-mask or valid-mask with all six bits set.
pub const ALL_SEGMENTS: u8 = (1 << N_SEGMENTS) - 1;

/// One IMU of the suit, in index order (the same leg × 3 + level layout as
/// [`Joint`]: thigh ↔ hip, shank ↔ knee, foot ↔ ankle).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Segment {
    RightThigh = 0,
    RightShank = 1,
    RightFoot = 2,
    LeftThigh = 3,
    LeftShank = 4,
    LeftFoot = 5,
}

impl Segment {
    pub const ALL: [Segment; N_SEGMENTS] = [
        Segment::RightThigh,
        Segment::RightShank,
        Segment::RightFoot,
        Segment::LeftThigh,
        Segment::LeftShank,
        Segment::LeftFoot,
    ];

    pub const fn index(self) -> usize {
        self as usize
    }

    /// Name used in configs and recordings: `right_thigh`, ...
    pub const fn name(self) -> &'static str {
        match self {
            Segment::RightThigh => "right_thigh",
            Segment::RightShank => "right_shank",
            Segment::RightFoot => "right_foot",
            Segment::LeftThigh => "left_thigh",
            Segment::LeftShank => "left_shank",
            Segment::LeftFoot => "left_foot",
        }
    }

    pub const fn is_foot(self) -> bool {
        self as usize % 3 == 2
    }
}

/// Segments whose data joint `joint` needs (bit s = [`Segment`] s): hip the
/// thigh, knee thigh and shank, ankle shank and foot.
pub const fn segments_needed(joint: Joint) -> u8 {
    let base = (joint.leg() as usize) * 3;
    match joint.kind() {
        crate::JointKind::Hip => 1 << base,
        crate::JointKind::Knee => (1 << base) | (1 << (base + 1)),
        crate::JointKind::Ankle => (1 << (base + 1)) | (1 << (base + 2)),
    }
}

/// Bad mounting, quaternion or calibration; Display names the problem and the
/// fix in one line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ImuError {
    /// Mount axis non-finite or of (near) zero length.
    BadMountAxis([f64; 3]),
    /// Heading not finite.
    BadHeading(f64),
}

impl fmt::Display for ImuError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ImuError::BadMountAxis(a) => write!(
                f,
                "IMU mount axis {a:?} is not a direction: give the segment's distal (foot: toe-ward) direction in the sensor frame, e.g. [0, 0, -1]"
            ),
            ImuError::BadHeading(h) => write!(
                f,
                "heading {h} is not an angle: give the walking direction's heading in the hub's world frame, e.g. 0"
            ),
        }
    }
}

impl std::error::Error for ImuError {}

/// How an IMU sits on its segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentMount {
    /// The segment's distal direction (foot: heel → toe) in the IMU's sensor
    /// frame; any length > 0 (normalised on use).
    pub axis_in_sensor: [f64; 3],
}

impl SegmentMount {
    /// Thigh and shank default: the sensor's −z axis runs along the segment
    /// pointing down (towards the knee / ankle).
    pub const LEG_DEFAULT: SegmentMount = SegmentMount {
        axis_in_sensor: [0.0, 0.0, -1.0],
    };
    /// Foot default: the sensor's +x axis points towards the toes.
    pub const FOOT_DEFAULT: SegmentMount = SegmentMount {
        axis_in_sensor: [1.0, 0.0, 0.0],
    };

    /// Checks the axis is a finite, non-zero direction.
    pub fn new(axis_in_sensor: [f64; 3]) -> Result<SegmentMount, ImuError> {
        if normalized3(axis_in_sensor).is_none() {
            return Err(ImuError::BadMountAxis(axis_in_sensor));
        }
        Ok(SegmentMount { axis_in_sensor })
    }

    /// [`SegmentMount::FOOT_DEFAULT`] for feet, else [`SegmentMount::LEG_DEFAULT`].
    /// With these, the identity orientation is the standing posture.
    pub const fn default_for(segment: Segment) -> SegmentMount {
        if segment.is_foot() {
            SegmentMount::FOOT_DEFAULT
        } else {
            SegmentMount::LEG_DEFAULT
        }
    }
}

/// Default mounts in [`Segment`] order.
pub const DEFAULT_MOUNTS: [SegmentMount; N_SEGMENTS] = [
    SegmentMount::LEG_DEFAULT,
    SegmentMount::LEG_DEFAULT,
    SegmentMount::FOOT_DEFAULT,
    SegmentMount::LEG_DEFAULT,
    SegmentMount::LEG_DEFAULT,
    SegmentMount::FOOT_DEFAULT,
];

fn normalized3(v: [f64; 3]) -> Option<[f64; 3]> {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if !n.is_finite() || n < 1e-9 {
        return None;
    }
    Some([v[0] / n, v[1] / n, v[2] / n])
}

/// `q` = [w, x, y, z] normalised, or None when non-finite or its norm is
/// more than [`QUAT_NORM_TOLERANCE`] away from 1.
pub fn normalized_quaternion(q: [f64; 4]) -> Option<[f64; 4]> {
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if !n.is_finite() || (n - 1.0).abs() > QUAT_NORM_TOLERANCE {
        return None;
    }
    Some([q[0] / n, q[1] / n, q[2] / n, q[3] / n])
}

/// Rotates `v` by the unit quaternion `q` = [w, x, y, z] (q·v·q*).
pub fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let u = [x, y, z];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let t = cross(u, v);
    let t = [2.0 * t[0], 2.0 * t[1], 2.0 * t[2]];
    let ut = cross(u, t);
    [
        v[0] + w * t[0] + ut[0],
        v[1] + w * t[1] + ut[1],
        v[2] + w * t[2] + ut[2],
    ]
}

/// Sagittal segment angle φ, rad (module doc), from the sensor → world
/// orientation `q` = [w, x, y, z]. None when `q` is non-finite or not unit
/// within [`QUAT_NORM_TOLERANCE`] (normalised when close), when the mount
/// axis is not a direction, or when the segment points nearly perpendicular
/// to the sagittal plane ([`MIN_SAGITTAL_PROJECTION`]).
pub fn sagittal_angle(q: [f64; 4], mount: &SegmentMount) -> Option<f64> {
    sagittal_angle_facing(q, mount, Heading::FORWARD)
}

/// [`sagittal_angle`] in a hub world frame whose heading of the walking
/// direction is `heading` ([`Mounting::heading_rad`]).
pub fn sagittal_angle_facing(q: [f64; 4], mount: &SegmentMount, heading: Heading) -> Option<f64> {
    let q = normalized_quaternion(q)?;
    let axis = normalized3(mount.axis_in_sensor)?;
    let d = rotate(q, axis);
    // The component along the walking direction (cos h, sin h, 0).
    let forward = heading.cos * d[0] + heading.sin * d[1];
    if forward.hypot(d[2]) < MIN_SAGITTAL_PROJECTION {
        return None;
    }
    Some(forward.atan2(-d[2]))
}

/// The walking direction's heading in the hub's world frame, with its
/// cosine and sine computed once (a step does no trigonometry for it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Heading {
    /// rad, about +z (up) from the hub's x axis towards its y axis.
    pub rad: f64,
    cos: f64,
    sin: f64,
}

impl Heading {
    /// The hub's x axis is the walking direction.
    pub const FORWARD: Heading = Heading {
        rad: 0.0,
        cos: 1.0,
        sin: 0.0,
    };

    /// A finite heading, rad; else the error names the fix.
    pub fn new(rad: f64) -> Result<Heading, ImuError> {
        if !rad.is_finite() {
            return Err(ImuError::BadHeading(rad));
        }
        Ok(Heading {
            rad,
            cos: rad.cos(),
            sin: rad.sin(),
        })
    }
}

/// How the suit sits on the teacher: each IMU's mount on its segment and the
/// hub world's heading of the walking direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mounting {
    /// [`Segment`] order.
    pub mounts: [SegmentMount; N_SEGMENTS],
    pub heading: Heading,
}

impl Mounting {
    /// [`DEFAULT_MOUNTS`], hub x axis forward.
    pub const DEFAULT: Mounting = Mounting {
        mounts: DEFAULT_MOUNTS,
        heading: Heading::FORWARD,
    };

    /// Each segment's distal (foot: toe-ward) direction in its sensor's
    /// frame, [`Segment`] order, and the heading, rad; the first bad value
    /// is the error.
    pub fn new(axes: [[f64; 3]; N_SEGMENTS], heading_rad: f64) -> Result<Mounting, ImuError> {
        let mut mounts = DEFAULT_MOUNTS;
        for (m, a) in mounts.iter_mut().zip(axes) {
            *m = SegmentMount::new(a)?;
        }
        Ok(Mounting {
            mounts,
            heading: Heading::new(heading_rad)?,
        })
    }

    /// The heading rad.
    pub fn heading_rad(&self) -> f64 {
        self.heading.rad
    }
}

impl Default for Mounting {
    fn default() -> Self {
        Mounting::DEFAULT
    }
}

/// Wraps an angle to (−π, π].
fn wrap_angle(a: f64) -> f64 {
    let r = a - 2.0 * PI * ((a + PI) / (2.0 * PI)).floor();
    // r in [−π, π); map −π to π.
    if r <= -PI { r + 2.0 * PI } else { r }
}

/// Joint angles, rad, [`Joint`] order, from sagittal segment angles, rad,
/// [`Segment`] order (module doc for the formulas). Pure geometry without
/// validation: a non-finite segment angle gives non-finite angles for the
/// joints it feeds; use [`ImuToJoints::step_segment_angles`] for checked input.
pub fn from_segment_angles(phi: [f64; N_SEGMENTS]) -> JointArray {
    let mut out = [0.0; N_JOINTS];
    for leg in 0..2 {
        let b = leg * 3;
        let (thigh, shank, foot) = (phi[b], phi[b + 1], phi[b + 2]);
        out[b] = wrap_angle(thigh);
        out[b + 1] = wrap_angle(thigh - shank);
        out[b + 2] = wrap_angle(foot - FRAC_PI_2 - shank);
    }
    out
}

/// Why a standing calibration was refused; Display names the problem and
/// the fix in one line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CalibrationError {
    /// Fewer accepted samples than the builder needs.
    TooFewSamples { got: usize, need: usize },
    /// A joint's peak-to-peak spread exceeded the allowed one: the teacher moved.
    TeacherMoved {
        joint: Joint,
        spread_rad: f64,
        max_spread_rad: f64,
    },
    /// A sample passed to [`CalibrationBuilder::add`] was not finite.
    NonFiniteSample,
    /// `max_spread_rad` not finite or not positive.
    BadMaxSpread(f64),
    /// An expected standing angle or an offset is not finite.
    NonFiniteValue { joint: Joint },
    /// Offset larger than [`Calibration::MAX_OFFSET_RAD`]: a mounting error,
    /// not strap misalignment.
    OffsetTooLarge { joint: Joint, offset_rad: f64 },
}

impl fmt::Display for CalibrationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use CalibrationError::*;
        match *self {
            TooFewSamples { got, need } => write!(
                f,
                "standing calibration needs {need} samples, got {got}: keep the teacher standing still for longer"
            ),
            TeacherMoved {
                joint,
                spread_rad,
                max_spread_rad,
            } => write!(
                f,
                "teacher moved during calibration: {} varied by {:.1}° (allowed {:.1}°): stand still, upright with feet flat, and calibrate again",
                joint.name(),
                spread_rad.to_degrees(),
                max_spread_rad.to_degrees()
            ),
            NonFiniteSample => write!(
                f,
                "calibration sample is not finite: add only samples whose six joints are all valid"
            ),
            BadMaxSpread(v) => write!(
                f,
                "max_spread_rad = {v} is not a positive angle: allow a few degrees, e.g. 0.05 rad"
            ),
            NonFiniteValue { joint } => write!(
                f,
                "calibration value for {} is not finite: give finite angles in rad",
                joint.name()
            ),
            OffsetTooLarge { joint, offset_rad } => write!(
                f,
                "calibration offset for {} is {:.1}°, more than {:.0}°: check that IMU's mount axis and that the teacher stood upright",
                joint.name(),
                offset_rad.to_degrees(),
                Calibration::MAX_OFFSET_RAD.to_degrees()
            ),
        }
    }
}

impl std::error::Error for CalibrationError {}

impl CalibrationError {
    /// The refusal as a status carries it: its
    /// [`tandem_contract::codes::CalibrationRefusal`] code, the joint it
    /// names ([`Joint`] index), its figure and the limit (rad; samples for
    /// too few samples).
    pub fn to_wire(&self) -> (u8, u8, f32, f32) {
        use CalibrationError::*;
        use tandem_contract::codes::CalibrationRefusal as R;
        match *self {
            TeacherMoved {
                joint,
                spread_rad,
                max_spread_rad,
            } => (
                R::TeacherMoved.code(),
                joint as u8,
                spread_rad as f32,
                max_spread_rad as f32,
            ),
            OffsetTooLarge { joint, offset_rad } => (
                R::OffsetTooLarge.code(),
                joint as u8,
                offset_rad as f32,
                Calibration::MAX_OFFSET_RAD as f32,
            ),
            TooFewSamples { got, need } => (R::TooFewSamples.code(), 0, got as f32, need as f32),
            NonFiniteValue { joint } => (R::BadValue.code(), joint as u8, f32::NAN, 0.0),
            NonFiniteSample | BadMaxSpread(_) => (R::BadValue.code(), 0, f32::NAN, 0.0),
        }
    }

    /// The refusal back from [`CalibrationError::to_wire`]'s fields; None
    /// for code 0 (no refusal) or an unknown code or joint. A bad value
    /// comes back as [`CalibrationError::NonFiniteValue`].
    pub fn from_wire(code: u8, joint: u8, value: f32, limit: f32) -> Option<CalibrationError> {
        use tandem_contract::codes::CalibrationRefusal as R;
        let joint = *Joint::ALL.get(joint as usize)?;
        Some(match R::from_u8(code)? {
            R::TeacherMoved => CalibrationError::TeacherMoved {
                joint,
                spread_rad: value as f64,
                max_spread_rad: limit as f64,
            },
            R::OffsetTooLarge => CalibrationError::OffsetTooLarge {
                joint,
                offset_rad: value as f64,
            },
            R::TooFewSamples => CalibrationError::TooFewSamples {
                got: value as usize,
                need: limit as usize,
            },
            R::BadValue => CalibrationError::NonFiniteValue { joint },
        })
    }
}

/// Standing calibration: per-joint offsets removed from the raw IMU joint
/// angles, so the teacher's standing posture reads as the expected one.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Calibration {
    offset_rad: JointArray,
}

impl Calibration {
    /// Largest accepted offset, rad (45°): strap misalignment is a few to
    /// twenty degrees; more means a wrong mount axis.
    pub const MAX_OFFSET_RAD: f64 = PI / 4.0;

    /// Offsets, rad, [`Joint`] order; each finite and within ±[`Calibration::MAX_OFFSET_RAD`].
    pub fn new(offset_rad: JointArray) -> Result<Calibration, CalibrationError> {
        for (joint, &o) in Joint::ALL.iter().zip(&offset_rad) {
            if !o.is_finite() {
                return Err(CalibrationError::NonFiniteValue { joint: *joint });
            }
            if o.abs() > Self::MAX_OFFSET_RAD {
                return Err(CalibrationError::OffsetTooLarge {
                    joint: *joint,
                    offset_rad: o,
                });
            }
        }
        Ok(Calibration { offset_rad })
    }

    /// Offsets, rad, [`Joint`] order.
    pub fn offset_rad(&self) -> JointArray {
        self.offset_rad
    }

    /// Calibrated angles = raw − offset, wrapped to (−π, π], rad.
    pub fn apply(&self, raw: &JointArray) -> JointArray {
        let mut out = [0.0; N_JOINTS];
        for ((o, r), off) in out.iter_mut().zip(raw).zip(&self.offset_rad) {
            *o = wrap_angle(r - off);
        }
        out
    }
}

/// Accumulates raw joint angles while the teacher stands still.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationBuilder {
    min_samples: usize,
    count: usize,
    sum: JointArray,
    min: JointArray,
    max: JointArray,
    rejected: u64,
}

impl CalibrationBuilder {
    /// 1 s of the suit's 200 Hz stream (paper, "IMU suit").
    pub const DEFAULT_MIN_SAMPLES: usize = 200;

    /// Needs at least `min_samples` accepted samples (at least 1).
    pub fn new(min_samples: usize) -> CalibrationBuilder {
        CalibrationBuilder {
            min_samples: min_samples.max(1),
            count: 0,
            sum: [0.0; N_JOINTS],
            min: [f64::INFINITY; N_JOINTS],
            max: [f64::NEG_INFINITY; N_JOINTS],
            rejected: 0,
        }
    }

    /// Adds one raw (uncalibrated) joint-angle sample, rad. A sample with any
    /// non-finite value is refused and counted.
    pub fn add(&mut self, raw: &JointArray) -> Result<(), CalibrationError> {
        if !raw.iter().all(|v| v.is_finite()) {
            self.rejected += 1;
            return Err(CalibrationError::NonFiniteSample);
        }
        for (j, &v) in raw.iter().enumerate() {
            self.sum[j] += v;
            self.min[j] = self.min[j].min(v);
            self.max[j] = self.max[j].max(v);
        }
        self.count += 1;
        Ok(())
    }

    /// Accepted samples.
    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Refused samples.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Peak-to-peak spread per joint so far, rad (0 with no samples).
    pub fn spread_rad(&self) -> JointArray {
        let mut out = [0.0; N_JOINTS];
        if self.count > 0 {
            for ((o, hi), lo) in out.iter_mut().zip(&self.max).zip(&self.min) {
                *o = hi - lo;
            }
        }
        out
    }

    /// Mean raw angles so far, rad; None with no samples.
    pub fn mean_rad(&self) -> Option<JointArray> {
        if self.count == 0 {
            return None;
        }
        let mut out = self.sum;
        for o in out.iter_mut() {
            *o /= self.count as f64;
        }
        Some(out)
    }

    /// Offsets = mean raw − `expected_standing` (rad, [`Joint`] order; zeros
    /// for an upright stance with flat feet). Refused with too few samples,
    /// or when any joint's peak-to-peak spread exceeds `max_spread_rad`.
    pub fn finish(
        &self,
        expected_standing: JointArray,
        max_spread_rad: f64,
    ) -> Result<Calibration, CalibrationError> {
        if !(max_spread_rad.is_finite() && max_spread_rad > 0.0) {
            return Err(CalibrationError::BadMaxSpread(max_spread_rad));
        }
        if let Some(j) = expected_standing.iter().position(|v| !v.is_finite()) {
            return Err(CalibrationError::NonFiniteValue {
                joint: Joint::ALL[j],
            });
        }
        if self.count < self.min_samples {
            return Err(CalibrationError::TooFewSamples {
                got: self.count,
                need: self.min_samples,
            });
        }
        let spread = self.spread_rad();
        if let Some(j) = spread.iter().position(|&s| s > max_spread_rad) {
            return Err(CalibrationError::TeacherMoved {
                joint: Joint::ALL[j],
                spread_rad: spread[j],
                max_spread_rad,
            });
        }
        let mean = self.mean_rad().unwrap_or([0.0; N_JOINTS]);
        let mut offset = [0.0; N_JOINTS];
        for ((o, m), e) in offset.iter_mut().zip(mean).zip(expected_standing) {
            *o = wrap_angle(m - e);
        }
        Calibration::new(offset)
    }
}

impl Default for CalibrationBuilder {
    fn default() -> Self {
        CalibrationBuilder::new(Self::DEFAULT_MIN_SAMPLES)
    }
}

/// IMU orientations → calibrated teacher joint angles with a validity mask.
/// `step` does not allocate.
#[derive(Debug, Clone, PartialEq)]
pub struct ImuToJoints {
    mounting: Mounting,
    calibration: Calibration,
    last_theta: JointArray,
    last_raw: JointArray,
    rejected_segments: u64,
    missing_segments: u64,
}

impl Default for ImuToJoints {
    fn default() -> Self {
        ImuToJoints::new(Mounting::DEFAULT, Calibration::default())
    }
}

impl ImuToJoints {
    pub fn new(mounting: Mounting, calibration: Calibration) -> ImuToJoints {
        ImuToJoints {
            mounting,
            calibration,
            last_theta: [0.0; N_JOINTS],
            last_raw: [0.0; N_JOINTS],
            rejected_segments: 0,
            missing_segments: 0,
        }
    }

    pub fn mounting(&self) -> &Mounting {
        &self.mounting
    }

    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// Replaces the calibration (e.g. after a new standing calibration).
    pub fn set_calibration(&mut self, calibration: Calibration) {
        self.calibration = calibration;
    }

    /// Uncalibrated joint angles of the last step, rad (held like the
    /// output): what a [`CalibrationBuilder`] needs.
    pub fn raw_rad(&self) -> JointArray {
        self.last_raw
    }

    /// Segments delivered but unusable (quaternion non-finite or not unit,
    /// segment out of the sagittal plane, non-finite angle), counted per
    /// segment per step.
    pub fn rejected_segments(&self) -> u64 {
        self.rejected_segments
    }

    /// Segments not delivered (bit clear in `present_mask`), counted per
    /// segment per step.
    pub fn missing_segments(&self) -> u64 {
        self.missing_segments
    }

    /// One IMU frame: sensor → world quaternions [w, x, y, z] in [`Segment`]
    /// order, bit s of `present_mask` set when IMU s delivered. Returns the
    /// calibrated joint angles, rad, [`Joint`] order, and the valid mask
    /// (bit j = joint j valid). A joint is valid only when every segment it
    /// needs ([`segments_needed`]) delivered usable data; an invalid joint
    /// holds its last valid value (0 rad, the calibrated standing posture,
    /// before the first), so the output is always finite.
    pub fn step(&mut self, quats: &[[f64; 4]; N_SEGMENTS], present_mask: u8) -> (JointArray, u8) {
        let mut phi = [0.0; N_SEGMENTS];
        let mut ok = 0u8;
        let heading = self.mounting.heading;
        for (s, (q, mount)) in quats.iter().zip(&self.mounting.mounts).enumerate() {
            if present_mask & (1 << s) == 0 {
                self.missing_segments += 1;
            } else if let Some(a) = sagittal_angle_facing(*q, mount, heading) {
                phi[s] = a;
                ok |= 1 << s;
            } else {
                self.rejected_segments += 1;
            }
        }
        self.combine(&phi, ok)
    }

    /// Same as [`ImuToJoints::step`] for already sagittal segment angles, rad,
    /// [`Segment`] order (module doc convention); non-finite angles are
    /// refused like unusable quaternions.
    pub fn step_segment_angles(
        &mut self,
        phi: &[f64; N_SEGMENTS],
        present_mask: u8,
    ) -> (JointArray, u8) {
        let mut clean = [0.0; N_SEGMENTS];
        let mut ok = 0u8;
        for (s, &a) in phi.iter().enumerate() {
            if present_mask & (1 << s) == 0 {
                self.missing_segments += 1;
            } else if a.is_finite() {
                clean[s] = a;
                ok |= 1 << s;
            } else {
                self.rejected_segments += 1;
            }
        }
        self.combine(&clean, ok)
    }

    /// `phi` finite everywhere (unusable segments set to 0); `ok` = usable segments.
    fn combine(&mut self, phi: &[f64; N_SEGMENTS], ok: u8) -> (JointArray, u8) {
        let raw = from_segment_angles(*phi);
        let calibrated = self.calibration.apply(&raw);
        let mut valid = 0u8;
        for (j, joint) in Joint::ALL.iter().enumerate() {
            let need = segments_needed(*joint);
            if ok & need == need {
                valid |= 1 << j;
                self.last_raw[j] = raw[j];
                self.last_theta[j] = calibrated[j];
            }
        }
        (self.last_theta, valid)
    }
}

/// Where a [`StandingCalibration`] is.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationState {
    /// Taking the raw angles of the standing teacher.
    Collecting(CalibrationBuilder),
    /// Accepted: the angles are calibrated.
    Done,
    /// Refused: every joint is reported invalid (the exoskeleton renders
    /// transparent) until a calibration is accepted; a standing sample
    /// starts a new collection.
    Refused(CalibrationError),
}

/// The teacher's angles with the standing calibration taken from the stream
/// itself: while [`CalibrationState::Collecting`], every sample with all six
/// joints valid adds its raw angles; [`StandingCalibration::finish`] ends
/// the collection (upright stance with flat feet expected, all offsets
/// measured from zero) and the angles are calibrated from then on, or, if
/// refused, reported invalid until a new collection is accepted (never
/// uncalibrated angles marked valid). One implementation for imu-ingest (finishes
/// after a number of samples) and the lockstep world (finishes when the
/// simulated teacher starts walking). A calibration asked for again
/// ([`StandingCalibration::recalibrate`]) keeps the accepted one to fall
/// back on if the new one is refused. Does not allocate.
#[derive(Debug, Clone, PartialEq)]
pub struct StandingCalibration {
    imu: ImuToJoints,
    state: CalibrationState,
    min_samples: usize,
    max_spread_rad: f64,
    /// The calibration accepted before a [`StandingCalibration::recalibrate`]
    /// while its collection runs.
    fallback: Option<Calibration>,
    accepted: u32,
    refused: u32,
}

impl StandingCalibration {
    /// Collects at least `min_samples` samples; accepted when no joint's
    /// peak-to-peak spread exceeds `max_spread_rad`, rad. Default mounting.
    pub fn new(min_samples: usize, max_spread_rad: f64) -> StandingCalibration {
        StandingCalibration::with_mounting(Mounting::DEFAULT, min_samples, max_spread_rad)
    }

    /// [`StandingCalibration::new`] for a suit mounted as `mounting`.
    pub fn with_mounting(
        mounting: Mounting,
        min_samples: usize,
        max_spread_rad: f64,
    ) -> StandingCalibration {
        StandingCalibration {
            imu: ImuToJoints::new(mounting, Calibration::default()),
            state: CalibrationState::Collecting(CalibrationBuilder::new(min_samples)),
            min_samples,
            max_spread_rad,
            fallback: None,
            accepted: 0,
            refused: 0,
        }
    }

    /// Starts a new collection on the live stream (the teacher is to stand
    /// still from now). A calibration accepted before stays in use if the
    /// new one is refused; a collection under way starts over.
    pub fn recalibrate(&mut self) {
        if self.state == CalibrationState::Done {
            self.fallback = Some(*self.imu.calibration());
        }
        self.state = CalibrationState::Collecting(CalibrationBuilder::new(self.min_samples));
    }

    /// Whether the collection under way was asked for with a calibration
    /// already accepted (kept if this one is refused).
    pub fn has_fallback(&self) -> bool {
        self.fallback.is_some()
    }

    /// Samples a collection needs.
    pub fn min_samples(&self) -> usize {
        self.min_samples.max(1)
    }

    /// Calibrations accepted and refused since the start.
    pub fn outcomes(&self) -> (u32, u32) {
        (self.accepted, self.refused)
    }

    pub fn state(&self) -> &CalibrationState {
        &self.state
    }

    pub fn converter(&self) -> &ImuToJoints {
        &self.imu
    }

    pub fn collecting(&self) -> bool {
        matches!(self.state, CalibrationState::Collecting(_))
    }

    /// Samples collected so far (0 once finished).
    pub fn collected(&self) -> usize {
        match &self.state {
            CalibrationState::Collecting(b) => b.len(),
            _ => 0,
        }
    }

    /// One IMU frame, as [`ImuToJoints::step`]; while collecting and
    /// `standing` (the caller's word that the teacher stands still), the
    /// frame's raw angles join the calibration when all six joints are valid.
    pub fn step(
        &mut self,
        quats: &[[f64; 4]; N_SEGMENTS],
        present_mask: u8,
        standing: bool,
    ) -> (JointArray, u8) {
        let (theta, valid) = self.imu.step(quats, present_mask);
        if standing && matches!(self.state, CalibrationState::Refused(_)) {
            self.state = CalibrationState::Collecting(CalibrationBuilder::new(self.min_samples));
        }
        let valid = if matches!(self.state, CalibrationState::Refused(_)) {
            0
        } else {
            valid
        };
        if let CalibrationState::Collecting(b) = &mut self.state
            && standing
            && valid == tandem_contract::sample::ALL_JOINTS
        {
            // Raw angles of an all-valid frame are finite: never refused.
            let _ = b.add(&self.imu.raw_rad());
        }
        (theta, valid)
    }

    /// Ends the collection: the offsets are set, or the refusal is
    /// returned and, with no earlier calibration to fall back on, kept in
    /// the state (the joints are then invalid until a new collection is
    /// accepted); with one, that one stays in use. Nothing happens once
    /// finished.
    pub fn finish(&mut self) -> Result<(), CalibrationError> {
        let CalibrationState::Collecting(b) = &self.state else {
            return Ok(());
        };
        match b.finish([0.0; N_JOINTS], self.max_spread_rad) {
            Ok(c) => {
                self.imu.set_calibration(c);
                self.state = CalibrationState::Done;
                self.fallback = None;
                self.accepted += 1;
                Ok(())
            }
            Err(e) => {
                self.refused += 1;
                self.state = match self.fallback.take() {
                    // The accepted calibration was never replaced.
                    Some(_) => CalibrationState::Done,
                    None => CalibrationState::Refused(e),
                };
                Err(e)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_refused_calibration_keeps_the_teacher_invalid_until_a_good_one() {
        let ident = [[1.0, 0.0, 0.0, 0.0]; N_SEGMENTS];
        let mut moving = ident;
        let mut c = StandingCalibration::new(10, 0.01);
        for k in 0..10 {
            // The thigh swings 0.2 rad while "standing": too much spread.
            let a: f64 = if k % 2 == 0 { 0.1 } else { -0.1 };
            moving[0] = [a.cos(), 0.0, a.sin(), 0.0];
            c.step(&moving, 0x3f, true);
        }
        assert!(c.finish().is_err());
        let (_, valid) = c.step(&ident, 0x3f, false);
        assert_eq!(valid, 0, "refused: not valid while walking");
        // The teacher stands still again: a new collection, accepted.
        for _ in 0..10 {
            c.step(&ident, 0x3f, true);
        }
        assert!(c.collecting());
        c.finish().unwrap();
        let (_, valid) = c.step(&ident, 0x3f, false);
        assert_eq!(valid, 0x3f);
    }

    const TOL: f64 = 1e-12;
    const X: [f64; 3] = [1.0, 0.0, 0.0];
    const Z: [f64; 3] = [0.0, 0.0, 1.0];
    const IDENTITY: [f64; 4] = [1.0, 0.0, 0.0, 0.0];

    /// Quaternion [w, x, y, z] of a rotation by `angle` about the unit `axis`.
    fn axis_angle(axis: [f64; 3], angle: f64) -> [f64; 4] {
        let (s, c) = (0.5 * angle).sin_cos();
        [c, axis[0] * s, axis[1] * s, axis[2] * s]
    }

    /// Hamilton product a ⊗ b (apply b first, then a).
    fn mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
        let [aw, ax, ay, az] = a;
        let [bw, bx, by, bz] = b;
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    }

    /// Rodrigues' formula: an independent check of `rotate`.
    fn rodrigues(axis: [f64; 3], angle: f64, v: [f64; 3]) -> [f64; 3] {
        let (s, c) = angle.sin_cos();
        let k = axis;
        let kxv = [
            k[1] * v[2] - k[2] * v[1],
            k[2] * v[0] - k[0] * v[2],
            k[0] * v[1] - k[1] * v[0],
        ];
        let kv = k[0] * v[0] + k[1] * v[1] + k[2] * v[2];
        [0, 1, 2].map(|i| v[i] * c + kxv[i] * s + k[i] * kv * (1.0 - c))
    }

    /// Pitch by `a` about −y (the subject's right-pointing axis): seen from
    /// the right, this swings a hanging segment's distal end forward.
    fn forward(a: f64) -> [f64; 4] {
        axis_angle([0.0, -1.0, 0.0], a)
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn rotate_matches_rodrigues() {
        let axis = [0.48, -0.6, 0.64];
        for angle in [-2.0, -0.3, 0.0, 0.7, 3.0] {
            let v = [0.3, -1.2, 0.5];
            let a = rotate(axis_angle(axis, angle), v);
            let b = rodrigues(axis, angle, v);
            for i in 0..3 {
                assert!((a[i] - b[i]).abs() < TOL);
            }
        }
    }

    #[test]
    fn forward_pitch_moves_distal_end_forward() {
        // Guards the test helper itself against the convention.
        let d = rodrigues([0.0, -1.0, 0.0], 0.4, [0.0, 0.0, -1.0]);
        assert!(d[0] > 0.0 && d[2] < 0.0);
        let toe = rodrigues([0.0, -1.0, 0.0], 0.4, X);
        assert!(toe[2] > 0.0, "a forward pitch lifts the toes");
    }

    #[test]
    fn the_heading_turns_the_hub_world_to_the_walking_direction() {
        // The hub's world faces 0.6 rad left of the walking direction: the
        // whole suit is turned by that about +z as the hub reports it.
        let h = 0.6;
        let turn = axis_angle(Z, h);
        let heading = Heading::new(h).unwrap();
        let m = SegmentMount::LEG_DEFAULT;
        for phi in [-0.5, 0.0, 0.3, 1.0] {
            let q = mul(turn, forward(phi));
            assert!(close(sagittal_angle_facing(q, &m, heading).unwrap(), phi));
        }
        // Without the heading the same swing reads smaller (cos h of it).
        let q = mul(turn, forward(0.3));
        let unaligned = sagittal_angle(q, &m).unwrap();
        assert!(
            close(unaligned, (0.3f64.tan() * h.cos()).atan()),
            "{unaligned}"
        );
        // A quarter turn: the swing is all across the hub's x axis.
        let quarter = Heading::new(FRAC_PI_2).unwrap();
        let q = mul(axis_angle(Z, FRAC_PI_2), forward(0.3));
        assert!(close(sagittal_angle_facing(q, &m, quarter).unwrap(), 0.3));
        assert!(close(sagittal_angle(q, &m).unwrap(), 0.0));
    }

    #[test]
    fn the_configured_mount_axis_is_the_one_measured() {
        // A thigh sensor strapped with its +x axis down the thigh: standing,
        // its orientation takes x to −z (a quarter pitch about +y).
        let strap = axis_angle([0.0, 1.0, 0.0], FRAC_PI_2);
        let along_x = Mounting::new(
            [
                [1.0, 0.0, 0.0],
                [0.0, 0.0, -1.0],
                [1.0, 0.0, 0.0],
                [0.0, 0.0, -1.0],
                [0.0, 0.0, -1.0],
                [1.0, 0.0, 0.0],
            ],
            0.0,
        )
        .unwrap();
        let mut conv = ImuToJoints::new(along_x, Calibration::default());
        let mut q = [IDENTITY; N_SEGMENTS];
        q[0] = mul(forward(0.4), strap);
        let (t, valid) = conv.step(&q, ALL_SEGMENTS);
        assert_eq!(valid, tandem_contract::sample::ALL_JOINTS);
        assert!(close(t[0], 0.4) && close(t[1], 0.4), "{t:?}");
        // The default mount reads that sensor as pointing forward, 90° off.
        let (t, _) = ImuToJoints::default().step(&q, ALL_SEGMENTS);
        assert!((t[0] - 0.4).abs() > 1.0, "{t:?}");
        assert_eq!(conv.mounting().mounts[0].axis_in_sensor, [1.0, 0.0, 0.0]);
    }

    #[test]
    fn a_bad_mounting_is_refused_with_the_fix() {
        let mut axes = DEFAULT_MOUNTS.map(|m| m.axis_in_sensor);
        axes[4] = [0.0, 0.0, 0.0];
        let e = Mounting::new(axes, 0.0).unwrap_err();
        assert_eq!(e, ImuError::BadMountAxis([0.0; 3]));
        assert!(e.to_string().contains("distal"));
        let e = Mounting::new(DEFAULT_MOUNTS.map(|m| m.axis_in_sensor), f64::NAN).unwrap_err();
        assert!(matches!(e, ImuError::BadHeading(h) if h.is_nan()));
        assert!(e.to_string().contains("walking direction"));
        assert_eq!(
            Mounting::new(DEFAULT_MOUNTS.map(|m| m.axis_in_sensor), 0.0).unwrap(),
            Mounting::DEFAULT
        );
    }

    #[test]
    fn a_calibration_asked_again_replaces_the_offsets_or_keeps_the_old_ones() {
        let tilted = |a: f64| {
            let mut q = [IDENTITY; N_SEGMENTS];
            q[0] = forward(a);
            q
        };
        let mut c = StandingCalibration::new(5, 0.01);
        for _ in 0..5 {
            c.step(&tilted(0.1), ALL_SEGMENTS, true);
        }
        c.finish().unwrap();
        assert!(close(c.converter().calibration().offset_rad()[0], 0.1));
        assert_eq!(c.outcomes(), (1, 0));

        // Asked again: the strap slipped to 0.2 rad; accepted.
        c.recalibrate();
        assert!(c.collecting() && c.has_fallback());
        for _ in 0..5 {
            c.step(&tilted(0.2), ALL_SEGMENTS, true);
        }
        c.finish().unwrap();
        assert!(close(c.converter().calibration().offset_rad()[0], 0.2));
        assert!(!c.has_fallback());

        // Asked again, but the teacher moves: refused, the 0.2 rad offsets
        // stay and the teacher stays valid.
        c.recalibrate();
        for k in 0..6 {
            c.step(&tilted(0.2 + 0.05 * (k % 2) as f64), ALL_SEGMENTS, true);
        }
        let e = c.finish().unwrap_err();
        assert!(matches!(e, CalibrationError::TeacherMoved { .. }), "{e:?}");
        assert_eq!(c.state(), &CalibrationState::Done);
        assert!(close(c.converter().calibration().offset_rad()[0], 0.2));
        let (t, valid) = c.step(&tilted(0.2), ALL_SEGMENTS, false);
        assert_eq!(valid, tandem_contract::sample::ALL_JOINTS);
        assert!(close(t[0], 0.0));
        assert_eq!(c.outcomes(), (2, 1));
    }

    #[test]
    fn a_refusal_survives_the_status_wire() {
        let moved = CalibrationError::TeacherMoved {
            joint: Joint::LeftKnee,
            spread_rad: 0.125,
            max_spread_rad: 0.0625,
        };
        let large = CalibrationError::OffsetTooLarge {
            joint: Joint::RightAnkle,
            offset_rad: -1.0,
        };
        let few = CalibrationError::TooFewSamples { got: 12, need: 200 };
        for e in [moved, large, few] {
            let (code, joint, v, l) = e.to_wire();
            assert_eq!(CalibrationError::from_wire(code, joint, v, l), Some(e));
        }
        let (code, joint, v, l) = CalibrationError::NonFiniteSample.to_wire();
        assert!(matches!(
            CalibrationError::from_wire(code, joint, v, l),
            Some(CalibrationError::NonFiniteValue { .. })
        ));
        assert_eq!(CalibrationError::from_wire(0, 0, 0.0, 0.0), None);
        assert_eq!(CalibrationError::from_wire(1, 6, 0.0, 0.0), None);
    }

    #[test]
    fn identity_is_standing_posture() {
        assert_eq!(
            sagittal_angle(IDENTITY, &SegmentMount::LEG_DEFAULT),
            Some(0.0)
        );
        let foot = sagittal_angle(IDENTITY, &SegmentMount::FOOT_DEFAULT).unwrap();
        assert!(close(foot, FRAC_PI_2));
        let mut conv = ImuToJoints::default();
        let (theta, valid) = conv.step(&[IDENTITY; 6], ALL_SEGMENTS);
        assert_eq!(valid, ALL_SEGMENTS);
        for v in theta {
            assert!(v.abs() < TOL);
        }
    }

    #[test]
    fn segment_angle_sign() {
        let m = SegmentMount::LEG_DEFAULT;
        assert!(close(sagittal_angle(forward(0.4), &m).unwrap(), 0.4));
        assert!(close(sagittal_angle(forward(-0.3), &m).unwrap(), -0.3));
        let foot = SegmentMount::FOOT_DEFAULT;
        assert!(close(
            sagittal_angle(forward(0.2), &foot).unwrap(),
            FRAC_PI_2 + 0.2
        ));
    }

    fn leg_quats(thigh: [f64; 4], shank: [f64; 4], foot: [f64; 4]) -> [[f64; 4]; 6] {
        [thigh, shank, foot, thigh, shank, foot]
    }

    fn joints(q: [[f64; 4]; 6]) -> JointArray {
        let (theta, valid) = ImuToJoints::default().step(&q, ALL_SEGMENTS);
        assert_eq!(valid, ALL_SEGMENTS);
        theta
    }

    #[test]
    fn hip_flexion_is_thigh_forward() {
        let t = joints(leg_quats(forward(0.5), IDENTITY, IDENTITY));
        for b in [0, 3] {
            assert!(close(t[b], 0.5), "hip {t:?}");
            // Shank left vertical behind a flexed thigh: the knee is flexed.
            assert!(close(t[b + 1], 0.5));
            assert!(close(t[b + 2], 0.0));
        }
    }

    #[test]
    fn knee_flexion_is_shank_behind_thigh() {
        // Thigh vertical, shank and foot swung back together (ankle rigid).
        let back = forward(-0.7);
        let t = joints(leg_quats(IDENTITY, back, back));
        for b in [0, 3] {
            assert!(close(t[b], 0.0));
            assert!(close(t[b + 1], 0.7), "knee {t:?}");
            assert!(close(t[b + 2], 0.0));
        }
    }

    #[test]
    fn dorsiflexion_is_toes_up_over_vertical_shank() {
        let t = joints(leg_quats(IDENTITY, IDENTITY, forward(0.3)));
        assert!(close(t[2], 0.3) && close(t[5], 0.3), "{t:?}");
        let t = joints(leg_quats(IDENTITY, IDENTITY, forward(-0.25)));
        assert!(close(t[2], -0.25), "plantarflexion negative: {t:?}");
    }

    #[test]
    fn forward_leaning_shank_over_flat_foot_is_dorsiflexion() {
        // Late stance: whole leg behind the body, foot flat.
        let lean = forward(-0.3);
        let t = joints(leg_quats(lean, lean, IDENTITY));
        assert!(close(t[0], -0.3), "hip extension {t:?}");
        assert!(close(t[1], 0.0));
        assert!(close(t[2], 0.3), "dorsiflexion {t:?}");
    }

    #[test]
    fn legs_are_independent() {
        let q = [
            forward(0.2),
            IDENTITY,
            IDENTITY,
            IDENTITY,
            forward(-0.4),
            forward(-0.4),
        ];
        let t = joints(q);
        let expected = [0.2, 0.2, 0.0, 0.0, 0.4, 0.0];
        for (a, e) in t.iter().zip(expected) {
            assert!(close(*a, e), "{t:?}");
        }
    }

    #[test]
    fn rotation_about_the_segment_axis_does_not_change_the_angle() {
        // A strap turned around the thigh, then the thigh flexed.
        let q = mul(forward(0.5), axis_angle(Z, 0.9));
        assert!(close(
            sagittal_angle(q, &SegmentMount::LEG_DEFAULT).unwrap(),
            0.5
        ));
    }

    #[test]
    fn abduction_is_not_flexion_and_far_out_of_plane_is_refused() {
        let m = SegmentMount::LEG_DEFAULT;
        assert!(close(sagittal_angle(axis_angle(X, 0.4), &m).unwrap(), 0.0));
        assert_eq!(sagittal_angle(axis_angle(X, 1.4), &m), None);
        let foot_sideways = axis_angle(Z, FRAC_PI_2);
        assert_eq!(
            sagittal_angle(foot_sideways, &SegmentMount::FOOT_DEFAULT),
            None
        );
    }

    #[test]
    fn custom_mount_axis() {
        // IMU strapped with its +y axis running down the shank: standing
        // orientation is a −90° roll about x.
        let mount = SegmentMount::new([0.0, 2.0, 0.0]).unwrap();
        let standing = axis_angle(X, -FRAC_PI_2);
        assert!(close(sagittal_angle(standing, &mount).unwrap(), 0.0));
        let swung = mul(forward(0.6), standing);
        assert!(close(sagittal_angle(swung, &mount).unwrap(), 0.6));
        assert!(SegmentMount::new([0.0; 3]).is_err());
        let err = SegmentMount::new([f64::NAN, 0.0, 1.0]).unwrap_err();
        assert!(err.to_string().contains("mount axis"));
        let bad = SegmentMount {
            axis_in_sensor: [0.0; 3],
        };
        assert_eq!(sagittal_angle(IDENTITY, &bad), None);
    }

    #[test]
    fn quaternion_scale_nan_and_sign() {
        let m = SegmentMount::LEG_DEFAULT;
        let q = forward(0.4);
        let scaled = q.map(|c| c * 1.05);
        assert!(close(sagittal_angle(scaled, &m).unwrap(), 0.4));
        assert_eq!(sagittal_angle(q.map(|c| c * 1.5), &m), None);
        assert_eq!(sagittal_angle([0.0; 4], &m), None);
        assert_eq!(sagittal_angle([f64::NAN, 0.0, 0.0, 1.0], &m), None);
        assert_eq!(sagittal_angle([f64::INFINITY, 0.0, 0.0, 0.0], &m), None);
        // q and −q are the same rotation.
        assert!(close(sagittal_angle(q.map(|c| -c), &m).unwrap(), 0.4));
    }

    #[test]
    fn from_segment_angles_formulas_and_wrap() {
        let phi = [0.3, -0.2, FRAC_PI_2 + 0.1, -0.1, -0.5, FRAC_PI_2 - 0.2];
        let t = from_segment_angles(phi);
        let expected = [0.3, 0.5, 0.3, -0.1, 0.4, 0.3];
        for (a, e) in t.iter().zip(expected) {
            assert!(close(*a, e), "{t:?}");
        }
        // Differences across the ±π seam stay small.
        let t = from_segment_angles([PI - 0.05, -PI + 0.05, FRAC_PI_2, 0.0, 0.0, FRAC_PI_2]);
        assert!(close(t[1], -0.1), "{t:?}");
    }

    #[test]
    fn dropouts_invalidate_dependent_joints_and_hold() {
        let mut conv = ImuToJoints::default();
        let first = leg_quats(forward(0.3), forward(-0.2), forward(0.1));
        let (held, valid) = conv.step(&first, ALL_SEGMENTS);
        assert_eq!(valid, ALL_SEGMENTS);
        let moved = leg_quats(forward(0.6), forward(0.0), forward(0.0));

        // Right thigh missing: right hip and knee invalid, right ankle valid.
        let (t, valid) = conv.step(&moved, ALL_SEGMENTS & !(1 << Segment::RightThigh as u8));
        assert_eq!(valid, ALL_SEGMENTS & !0b011);
        assert_eq!(t[0], held[0]);
        assert_eq!(t[1], held[1]);
        assert!(close(t[2], 0.0));
        assert!(close(t[3], 0.6));
        assert_eq!(conv.missing_segments(), 1);

        // Left shank NaN: left knee and ankle invalid, left hip valid.
        let mut q = moved;
        q[Segment::LeftShank.index()][2] = f64::NAN;
        let (t, valid) = conv.step(&q, ALL_SEGMENTS);
        assert_eq!(valid, ALL_SEGMENTS & !0b110_000);
        assert!(close(t[3], 0.6));
        // Left knee and ankle hold the previous step's values (0.6 and 0).
        assert!(close(t[4], 0.6));
        assert!(close(t[5], 0.0));
        // The right thigh is back: its joints follow again.
        assert!(close(t[0], 0.6) && close(t[1], 0.6));
        assert_eq!(conv.rejected_segments(), 1);
        assert!(t.iter().all(|v| v.is_finite()));

        // Foot missing only affects the ankle.
        let (_, valid) = conv.step(&moved, ALL_SEGMENTS & !(1 << Segment::RightFoot as u8));
        assert_eq!(valid, ALL_SEGMENTS & !0b100);
    }

    #[test]
    fn segments_needed_matches_formulas() {
        assert_eq!(segments_needed(Joint::RightHip), 0b000_001);
        assert_eq!(segments_needed(Joint::RightKnee), 0b000_011);
        assert_eq!(segments_needed(Joint::RightAnkle), 0b000_110);
        assert_eq!(segments_needed(Joint::LeftHip), 0b001_000);
        assert_eq!(segments_needed(Joint::LeftKnee), 0b011_000);
        assert_eq!(segments_needed(Joint::LeftAnkle), 0b110_000);
    }

    #[test]
    fn step_segment_angles_validates() {
        let mut conv = ImuToJoints::default();
        let phi = [0.2, -0.1, FRAC_PI_2, 0.0, 0.0, f64::NAN];
        let (t, valid) = conv.step_segment_angles(&phi, ALL_SEGMENTS);
        assert_eq!(valid, ALL_SEGMENTS & !(1 << 5));
        assert!(close(t[0], 0.2) && close(t[1], 0.3) && close(t[2], 0.1));
        assert_eq!(t[5], 0.0);
        assert_eq!(conv.rejected_segments(), 1);
    }

    fn standing_builder(offset: JointArray, noise: f64, n: usize) -> CalibrationBuilder {
        let mut b = CalibrationBuilder::default();
        for k in 0..n {
            let wobble = if k % 2 == 0 { noise } else { -noise };
            b.add(&offset.map(|o| o + wobble)).unwrap();
        }
        b
    }

    const OFFSET: JointArray = [0.05, -0.08, 0.12, -0.03, 0.02, 0.1];

    #[test]
    fn calibration_removes_standing_offsets() {
        let b = standing_builder(OFFSET, 0.004, 200);
        assert!(b.spread_rad().iter().all(|s| close(*s, 0.008)));
        let cal = b.finish([0.0; 6], 0.02).unwrap();
        for (o, e) in cal.offset_rad().iter().zip(OFFSET) {
            assert!(close(*o, e));
        }
        let raw = [0.5, 0.4, 0.3, 0.2, 0.1, 0.0];
        let out = cal.apply(&raw);
        for ((o, r), off) in out.iter().zip(raw).zip(OFFSET) {
            assert!(close(*o, r - off));
        }
        // A non-zero expected stance reads back as itself.
        let expected = [0.0, 0.05, 0.0, 0.0, 0.05, 0.0];
        let cal = b.finish(expected, 0.02).unwrap();
        let standing = cal.apply(&OFFSET);
        for (s, e) in standing.iter().zip(expected) {
            assert!(close(*s, e));
        }
    }

    #[test]
    fn imu_to_joints_applies_calibration() {
        let mut conv = ImuToJoints::default();
        let q = leg_quats(forward(0.1), IDENTITY, IDENTITY);
        let (raw, _) = conv.step(&q, ALL_SEGMENTS);
        assert_eq!(conv.raw_rad(), raw);
        let mut b = CalibrationBuilder::new(5);
        for _ in 0..5 {
            conv.step(&q, ALL_SEGMENTS);
            b.add(&conv.raw_rad()).unwrap();
        }
        conv.set_calibration(b.finish([0.0; 6], 0.01).unwrap());
        let (t, _) = conv.step(&q, ALL_SEGMENTS);
        assert!(t.iter().all(|v| v.abs() < 1e-12), "{t:?}");
        assert!(close(conv.raw_rad()[0], 0.1));
    }

    #[test]
    fn standing_calibration_takes_only_standing_all_valid_frames() {
        let mut c = StandingCalibration::new(3, 0.01);
        let tilted = leg_quats(forward(0.1), IDENTITY, IDENTITY);
        // A frame with a shank missing, and frames the caller says are not
        // standing, are not collected.
        c.step(&tilted, ALL_SEGMENTS & !0b10, true);
        c.step(
            &leg_quats(forward(0.5), IDENTITY, IDENTITY),
            ALL_SEGMENTS,
            false,
        );
        assert_eq!(c.collected(), 0);
        for _ in 0..3 {
            let (t, _) = c.step(&tilted, ALL_SEGMENTS, true);
            assert!(close(t[0], 0.1), "uncalibrated while collecting: {t:?}");
        }
        assert_eq!(c.collected(), 3);
        assert_eq!(c.finish(), Ok(()));
        assert_eq!(c.state(), &CalibrationState::Done);
        let (t, _) = c.step(&tilted, ALL_SEGMENTS, true);
        assert!(t.iter().all(|v| v.abs() < 1e-12), "calibrated: {t:?}");
        assert_eq!(c.collected(), 0, "nothing collected once done");
        assert_eq!(c.finish(), Ok(()), "finishing again changes nothing");
    }

    #[test]
    fn a_refused_standing_calibration_leaves_the_angles_raw() {
        let mut short = StandingCalibration::new(5, 0.01);
        short.step(
            &leg_quats(forward(0.1), IDENTITY, IDENTITY),
            ALL_SEGMENTS,
            true,
        );
        let e = short.finish().unwrap_err();
        assert!(matches!(
            e,
            CalibrationError::TooFewSamples { got: 1, need: 5 }
        ));
        assert_eq!(short.state(), &CalibrationState::Refused(e));
        assert!(!short.collecting());
        let mut moved = StandingCalibration::new(2, 0.01);
        moved.step(
            &leg_quats(forward(0.1), IDENTITY, IDENTITY),
            ALL_SEGMENTS,
            true,
        );
        moved.step(
            &leg_quats(forward(0.3), IDENTITY, IDENTITY),
            ALL_SEGMENTS,
            true,
        );
        assert!(matches!(
            moved.finish(),
            Err(CalibrationError::TeacherMoved { .. })
        ));
        let (t, _) = moved.step(
            &leg_quats(forward(0.2), IDENTITY, IDENTITY),
            ALL_SEGMENTS,
            true,
        );
        assert!(close(t[0], 0.2), "no offset applied: {t:?}");
    }

    #[test]
    fn calibration_refusals_say_why() {
        let err = standing_builder(OFFSET, 0.0, 37)
            .finish([0.0; 6], 0.05)
            .unwrap_err();
        assert_eq!(err, CalibrationError::TooFewSamples { got: 37, need: 200 });
        assert!(err.to_string().contains("200") && err.to_string().contains("37"));

        let mut b = standing_builder(OFFSET, 0.001, 250);
        let mut moved = OFFSET;
        moved[4] += 0.2; // left knee bends
        b.add(&moved).unwrap();
        let err = b.finish([0.0; 6], 0.05).unwrap_err();
        assert!(matches!(
            err,
            CalibrationError::TeacherMoved {
                joint: Joint::LeftKnee,
                ..
            }
        ));
        let msg = err.to_string();
        assert!(
            msg.contains("left_knee") && msg.contains("stand still"),
            "{msg}"
        );

        assert_eq!(
            b.add(&[f64::NAN; 6]),
            Err(CalibrationError::NonFiniteSample)
        );
        assert_eq!(b.rejected(), 1);
        assert_eq!(b.len(), 251);
        assert!(matches!(
            b.finish([0.0; 6], 0.0),
            Err(CalibrationError::BadMaxSpread(_))
        ));
        let mut nan_expected = [0.0; 6];
        nan_expected[2] = f64::NAN;
        assert!(matches!(
            b.finish(nan_expected, 0.5),
            Err(CalibrationError::NonFiniteValue {
                joint: Joint::RightAnkle
            })
        ));

        let far = standing_builder([0.0, 0.0, 1.2, 0.0, 0.0, 0.0], 0.0, 200);
        let err = far.finish([0.0; 6], 0.05).unwrap_err();
        assert!(matches!(
            err,
            CalibrationError::OffsetTooLarge {
                joint: Joint::RightAnkle,
                ..
            }
        ));
        assert!(err.to_string().contains("mount"));
        assert!(CalibrationBuilder::default().mean_rad().is_none());
        assert!(Calibration::new([0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]).is_err());
    }

    proptest! {
        #[test]
        fn pitch_round_trip(
            thigh in -1.5..1.5f64, shank in -1.5..1.5f64, foot in -1.0..1.0f64,
            twist in -PI..PI,
        ) {
            // Foot pitched by `foot` from flat; a twist about each segment's own axis is irrelevant.
            let qt = mul(forward(thigh), axis_angle(Z, twist));
            let qs = mul(forward(shank), axis_angle(Z, -twist));
            let qf = mul(forward(foot), axis_angle(X, twist));
            let t = joints(leg_quats(qt, qs, qf));
            prop_assert!((t[0] - thigh).abs() < 1e-9);
            prop_assert!((t[1] - (thigh - shank)).abs() < 1e-9);
            prop_assert!((t[2] - (foot - shank)).abs() < 1e-9);
        }

        #[test]
        fn outputs_always_finite(
            quats in proptest::array::uniform6(proptest::array::uniform4(prop_oneof![
                6 => -1.0..1.0f64, 1 => Just(f64::NAN), 1 => Just(f64::INFINITY), 1 => any::<f64>(),
            ])),
            mask in any::<u8>(),
        ) {
            let mut conv = ImuToJoints::default();
            let (t, valid) = conv.step(&quats, mask);
            prop_assert!(t.iter().all(|v| v.is_finite()));
            prop_assert_eq!(valid & !ALL_SEGMENTS, 0);
            for joint in Joint::ALL {
                if valid & (1 << joint.index()) != 0 {
                    prop_assert_eq!(mask & segments_needed(joint), segments_needed(joint));
                }
            }
        }
    }
}
