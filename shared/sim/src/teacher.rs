//! The teacher: a therapist walking on a treadmill in the six-IMU suit
//! (paper, Methods, "IMU suit" and "IMU-Exoskeleton Human-Robot-Human
//! Interaction"), as the 200 Hz stream the hub would send.
//!
//! # Frames, angles and mounts
//! The same as `tandem_control::imu`, which consumes this stream: world x
//! forward (walking direction), y left, z up; sagittal plane x–z seen from
//! the subject's right. Segment angle φ from the downward vertical, positive
//! when the distal end is forward; hip = φ_thigh (trunk vertical), knee =
//! φ_thigh − φ_shank, ankle = φ_foot − π/2 − φ_shank. With the default mounts
//! (thigh/shank sensor −z down the segment, foot sensor +x toward the toes)
//! the identity orientation is the standing posture; a segment pitched by
//! `a` is the rotation by `a` about world −y. Quaternions are (w, x, y, z),
//! sensor → world.
//!
//! # The walking model
//! Each leg follows the normative cycle ([`GaitCycle::normative`], Fukuchi
//! et al. 2018, CC BY 4.0), smoothed to a 20-harmonic Fourier series so that
//! rates and accelerations exist everywhere (the table is linear between its
//! 101 points); the legs are half a cycle apart. Stride time is
//! [`stride_time_s`] at the speed divided by `cadence_scale`, drawn afresh
//! each right stride with `stride_time_cv`; each stride also scales each
//! joint's excursion by 1 ± `amplitude_cv`, blended smoothly across the
//! stride so the angles stay continuous. The trunk is vertical and the hip
//! fixed in x (treadmill); the hip height follows from the feet: the lowest
//! point of the two feet is the ground.
//!
//! The run starts with `standing_s` of quiet standing (all joints at 0: the
//! pipeline's standing calibration), then the gait fades in over
//! [`WALK_RAMP_S`].
use crate::gait::{GaitCycle, kmh_to_m_s, stride_time_s};
use crate::rng::Rng;
use core::f64::consts::{FRAC_PI_2, PI};
use std::fmt;
use tandem_contract::{JointArray, Leg, N_JOINTS};
use tandem_control::imu::rotate;

/// Number of IMUs; order RightThigh, RightShank, RightFoot, LeftThigh,
/// LeftShank, LeftFoot (as `tandem_control::imu::Segment`).
pub const N_IMUS: usize = 6;

/// Standard gravity, m/s².
pub const GRAVITY_M_S2: f64 = 9.80665;

/// Time over which the gait fades in from standing, s: one step's worth, so
/// the first stride does not start with a 25° jump of the hip.
pub const WALK_RAMP_S: f64 = 1.0;

/// Harmonics of the Fourier fit of the normative cycle: 20 keeps every
/// joint within about 0.5° of the table (tested) while smoothing its corners.
const HARMONICS: usize = 20;

/// Gait phase of the stepping leg where the step-over bump starts: just
/// before toe-off (≈ 60 % of the cycle in slow walking); it ends at heel
/// strike (100 %) with zero value and slope, so the foot lands as usual.
const OBSTACLE_WINDOW_START: f64 = 0.58;

/// Step-over synergy, rad per unit of bump gain (hip, knee, ankle): hip and
/// knee flexion carry the foot over, a little dorsiflexion keeps the toes up.
const OBSTACLE_SYNERGY: [f64; 3] = [1.0, 1.2, 0.3];

/// Ankle height above the sole as a fraction of body height (Winter).
const ANKLE_HEIGHT_FRACTION: f64 = 0.039;

/// Share of the foot length behind the ankle (heel) — the rest is in front.
const HEEL_SHARE: f64 = 0.25;

/// Where the IMUs sit: thigh and shank halfway down the segment, foot on the
/// dorsum this far along the foot from the ankle (fraction of foot length).
const SEGMENT_IMU_FRACTION: f64 = 0.5;
const FOOT_IMU_FRACTION: f64 = 0.3;

/// Half-width of the central difference for segment rates, s.
const RATE_H_S: f64 = 1e-4;
/// Half-width of the central difference for accelerations, s: half an IMU
/// period, standing in for the sensor's anti-alias filter at the ground
/// contact changes (the lowest foot point switches heel → toe → other foot).
const ACCEL_H_S: f64 = 2.5e-3;

/// Length scale of the smooth ground contact used for accelerations, m.
const GROUND_SMOOTHING_M: f64 = 0.01;

/// Most obstacle strides recorded (a 3-min session at 0.7 km/h has ~55
/// strides); later ones still happen but are counted, not stored.
pub const MAX_OBSTACLE_INTERVALS: usize = 512;

/// Which gait the teacher walks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GaitMode {
    /// The normative cycle on both legs.
    Normal,
    /// The left leg with a larger range of motion (paper, second scenario):
    /// each left joint's curve is stretched about its minimum so that its
    /// peak flexion exceeds the right's by `asymmetry_peak_diff_rad` while
    /// its peak extension stays.
    Asymmetric,
    /// Step-overs of physical obstacles at random stride intervals (paper,
    /// third scenario) by `obstacle_leg`.
    Obstacles,
}

/// The teacher and the suit. Defaults: [`TeacherParams::default`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeacherParams {
    /// Body mass, kg (default 70). Kept for per-kg normalisation in the
    /// analysis; the kinematics do not depend on it.
    pub body_mass_kg: f64,
    /// Body height, m (default 1.75); segment lengths are Winter's fractions
    /// of it (thigh 0.245, shank 0.246, foot 0.152, ankle height 0.039).
    pub height_m: f64,
    /// Treadmill speed, km/h (default 1.1, the paper's first scenario).
    pub speed_kmh: f64,
    /// Gait (default [`GaitMode::Normal`]).
    pub mode: GaitMode,
    /// The teacher's own cadence relative to the speed's typical one, > 1
    /// faster (default 1.03): stride time = `stride_time_s(speed)` / this.
    /// Not synchronised with the student.
    pub cadence_scale: f64,
    /// Suit output rate, Hz (default 200, the Tech-HUB V3's); at most 1000,
    /// the caller's step rate.
    pub imu_rate_hz: f64,
    /// Quiet standing before walking, s (default 2.0) for the standing calibration.
    pub standing_s: f64,
    /// Orientation noise, rad (default 0.007): white, per axis, on each
    /// delivered quaternion (a world-frame rotation error).
    pub orientation_noise_rad: f64,
    /// Gyroscope noise, rad/s, per axis (default 0.02).
    pub gyro_noise_rad_s: f64,
    /// Accelerometer noise, m/s², per axis (default 0.05).
    pub accel_noise_m_s2: f64,
    /// Single-sample dropout probability per sample per IMU (default 0.002).
    pub dropout_probability: f64,
    /// Probability per sample that the whole suit drops out for
    /// `dropout_burst_samples` samples (hub link loss; default 2e-4, about
    /// one burst every 25 s).
    pub dropout_burst_probability: f64,
    /// Length of a suit-wide dropout burst, samples (default 20 = 100 ms).
    pub dropout_burst_samples: u32,
    /// Fixed misalignment of each IMU on its segment, rad (default 0.05):
    /// a rotation by this angle about a random axis per IMU, drawn from the
    /// seed. For sagittal motion it shifts each segment angle by a constant,
    /// which the standing calibration removes.
    pub mounting_error_rad: f64,
    /// Strides of the stepping leg between obstacles, inclusive range
    /// (default (3, 6)); [`GaitMode::Obstacles`] only.
    pub obstacle_interval_strides: (u32, u32),
    /// Extra foot clearance of a step-over above a normal stride's maximum
    /// foot height, m (default 0.20; paper: teacher 20–21 cm).
    pub obstacle_clearance_m: f64,
    /// Leg that steps over the obstacles (default right, as in the paper's
    /// Fig. 7).
    pub obstacle_leg: Leg,
    /// Asymmetric mode: left − right peak flexion, rad (hip, knee, ankle;
    /// default 40°, 16°, 23°: the paper's teacher).
    pub asymmetry_peak_diff_rad: [f64; 3],
    /// Stride-to-stride coefficient of variation of stride time (default 0.02).
    pub stride_time_cv: f64,
    /// Stride-to-stride coefficient of variation of each joint's excursion
    /// (default 0.03).
    pub amplitude_cv: f64,
    /// Soft-tissue artefact per segment kind (thigh, shank, foot), rad
    /// (default 0: none): skin and muscle move under each IMU with the
    /// gait, so its orientation's pitch errs by this amplitude in a pattern
    /// of the leg's gait phase (first and second harmonic, phases drawn per
    /// IMU from the seed), faded in with the walk. Largest on the thigh:
    /// soft-tissue artefacts reach several degrees on the thigh, less on
    /// the shank (Leardini, Chiari, Della Croce & Cappozzo 2005, Gait &
    /// Posture 21(2) 212–225).
    pub soft_tissue_artefact_rad: [f64; 3],
    /// SD of each fused orientation's slow pitch drift, rad (default 0:
    /// none), an Ornstein–Uhlenbeck process per IMU started from its
    /// stationary spread (the standing calibration removes its value at
    /// the time, not what it wanders to later).
    pub orientation_drift_rad: f64,
    /// Time constant of that drift, s (default 30).
    pub orientation_drift_time_s: f64,
    /// Seed of every random draw (default 1).
    pub seed: u64,
}

impl Default for TeacherParams {
    fn default() -> TeacherParams {
        TeacherParams {
            body_mass_kg: 70.0,
            height_m: 1.75,
            speed_kmh: 1.1,
            mode: GaitMode::Normal,
            cadence_scale: 1.03,
            imu_rate_hz: 200.0,
            standing_s: 2.0,
            orientation_noise_rad: 0.007,
            gyro_noise_rad_s: 0.02,
            accel_noise_m_s2: 0.05,
            dropout_probability: 0.002,
            dropout_burst_probability: 2e-4,
            dropout_burst_samples: 20,
            mounting_error_rad: 0.05,
            obstacle_interval_strides: (3, 6),
            obstacle_clearance_m: 0.20,
            obstacle_leg: Leg::Right,
            asymmetry_peak_diff_rad: [40f64.to_radians(), 16f64.to_radians(), 23f64.to_radians()],
            stride_time_cv: 0.02,
            amplitude_cv: 0.03,
            soft_tissue_artefact_rad: [0.0; 3],
            orientation_drift_rad: 0.0,
            orientation_drift_time_s: 30.0,
            seed: 1,
        }
    }
}

/// A parameter out of range; Display names the field, the value and the fix
/// in one line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeacherError {
    pub field: &'static str,
    pub value: f64,
    pub fix: &'static str,
}

impl fmt::Display for TeacherError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "teacher {} = {}: {}", self.field, self.value, self.fix)
    }
}

impl std::error::Error for TeacherError {}

fn check(
    field: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    fix: &'static str,
) -> Result<(), TeacherError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(TeacherError { field, value, fix })
    }
}

impl TeacherParams {
    /// Checks every field; the first bad one is reported.
    pub fn validate(&self) -> Result<(), TeacherError> {
        check(
            "body_mass_kg",
            self.body_mass_kg,
            20.0,
            300.0,
            "give the teacher's mass in kg, e.g. 70",
        )?;
        check(
            "height_m",
            self.height_m,
            1.0,
            2.5,
            "give the teacher's height in m, e.g. 1.75",
        )?;
        check(
            "speed_kmh",
            self.speed_kmh,
            0.1,
            6.0,
            "give a treadmill speed in km/h between 0.1 and 6, e.g. 1.1",
        )?;
        check(
            "cadence_scale",
            self.cadence_scale,
            0.5,
            2.0,
            "use a factor near 1 (0.5 to 2), e.g. 1.03",
        )?;
        check(
            "imu_rate_hz",
            self.imu_rate_hz,
            1.0,
            1000.0,
            "use 1 to 1000 Hz (the caller steps at 1 kHz), e.g. 200",
        )?;
        check(
            "standing_s",
            self.standing_s,
            0.0,
            3600.0,
            "give the standing time in s, e.g. 2 (calibration needs 1 s of samples)",
        )?;
        check(
            "orientation_noise_rad",
            self.orientation_noise_rad,
            0.0,
            0.2,
            "use a non-negative angle below 0.2 rad, e.g. 0.007",
        )?;
        check(
            "gyro_noise_rad_s",
            self.gyro_noise_rad_s,
            0.0,
            10.0,
            "use a non-negative rate below 10 rad/s, e.g. 0.02",
        )?;
        check(
            "accel_noise_m_s2",
            self.accel_noise_m_s2,
            0.0,
            50.0,
            "use a non-negative value below 50 m/s², e.g. 0.05",
        )?;
        check(
            "dropout_probability",
            self.dropout_probability,
            0.0,
            0.5,
            "use a probability per sample from 0 to 0.5, e.g. 0.002",
        )?;
        check(
            "dropout_burst_probability",
            self.dropout_burst_probability,
            0.0,
            0.05,
            "use a probability per sample from 0 to 0.05, e.g. 0.0002",
        )?;
        check(
            "dropout_burst_samples",
            self.dropout_burst_samples as f64,
            1.0,
            10_000.0,
            "use a burst length of 1 to 10000 samples, e.g. 20",
        )?;
        check(
            "mounting_error_rad",
            self.mounting_error_rad,
            0.0,
            0.5,
            "use a misalignment from 0 to 0.5 rad (calibration accepts up to 45° per joint), e.g. 0.05",
        )?;
        let (lo, hi) = self.obstacle_interval_strides;
        check(
            "obstacle_interval_strides.0",
            lo as f64,
            1.0,
            1000.0,
            "use at least 1 stride between obstacles, e.g. (3, 6)",
        )?;
        check(
            "obstacle_interval_strides.1",
            hi as f64,
            lo as f64,
            1000.0,
            "the maximum must be at least the minimum, e.g. (3, 6)",
        )?;
        check(
            "obstacle_clearance_m",
            self.obstacle_clearance_m,
            0.0,
            0.35,
            "use an extra clearance from 0 to 0.35 m, e.g. 0.20",
        )?;
        for (k, &d) in self.asymmetry_peak_diff_rad.iter().enumerate() {
            check(
                [
                    "asymmetry_peak_diff_rad.hip",
                    "asymmetry_peak_diff_rad.knee",
                    "asymmetry_peak_diff_rad.ankle",
                ][k],
                d,
                0.0,
                1.0,
                "use a peak difference from 0 to 1 rad, e.g. 0.70 (40°) for the hip",
            )?;
        }
        check(
            "stride_time_cv",
            self.stride_time_cv,
            0.0,
            0.2,
            "use a coefficient of variation from 0 to 0.2, e.g. 0.02",
        )?;
        check(
            "amplitude_cv",
            self.amplitude_cv,
            0.0,
            0.2,
            "use a coefficient of variation from 0 to 0.2, e.g. 0.03",
        )?;
        for (k, &a) in self.soft_tissue_artefact_rad.iter().enumerate() {
            check(
                [
                    "soft_tissue_artefact_rad.thigh",
                    "soft_tissue_artefact_rad.shank",
                    "soft_tissue_artefact_rad.foot",
                ][k],
                a,
                0.0,
                0.2,
                "use an artefact amplitude from 0 to 0.2 rad, e.g. 0.035 (2°) on the thigh",
            )?;
        }
        check(
            "orientation_drift_rad",
            self.orientation_drift_rad,
            0.0,
            0.2,
            "use a drift SD from 0 to 0.2 rad, e.g. 0.017 (1°)",
        )?;
        check(
            "orientation_drift_time_s",
            self.orientation_drift_time_s,
            1.0,
            3600.0,
            "use a time constant from 1 to 3600 s, e.g. 30",
        )?;
        Ok(())
    }

    /// Nominal stride time, s: [`stride_time_s`] at the speed / `cadence_scale`.
    pub fn stride_time_s(&self) -> f64 {
        stride_time_s(kmh_to_m_s(self.speed_kmh)) / self.cadence_scale
    }

    /// Expected fraction of samples missing per IMU: single dropouts plus bursts.
    pub fn expected_dropout_fraction(&self) -> f64 {
        let burst = self.dropout_burst_probability * self.dropout_burst_samples as f64;
        let burst_fraction = burst / (1.0 + burst);
        burst_fraction + (1.0 - burst_fraction) * self.dropout_probability
    }
}

/// One 200 Hz sample of the suit. Fixed size, `Copy`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuFrame {
    /// Time of the sample, s of simulation time (the step's `now_s`).
    pub stamp_s: f64,
    /// Sample slot k (slot time k / `imu_rate_hz`, the latest one due at
    /// `stamp_s`); a gap means slots the caller stepped over (skipped, not
    /// replayed).
    pub seq: u64,
    /// Bit s set = IMU s delivered; a cleared bit is a dropout, and that
    /// IMU's fields then hold its last delivered values.
    pub present_mask: u8,
    /// Orientation, (w, x, y, z), sensor → world, unit norm; with mounting
    /// error and orientation noise.
    pub quat: [[f64; 4]; N_IMUS],
    /// Angular rate of the sensor relative to the world, in the sensor
    /// frame, rad/s, with noise.
    pub gyro_rad_s: [[f64; 3]; N_IMUS],
    /// Specific force (acceleration minus gravity: +9.81 m/s² up when at
    /// rest) in the sensor frame, m/s², with noise.
    pub accel_m_s2: [[f64; 3]; N_IMUS],
}

/// Time span of one obstacle stride of the stepping leg, heel strike to
/// heel strike, s; `end_s` is NaN while the stride is under way.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstacleInterval {
    pub start_s: f64,
    pub end_s: f64,
}

/// Lengths of the teacher's leg, m, from height (Winter's fractions).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentLengths {
    pub thigh_m: f64,
    pub shank_m: f64,
    pub foot_m: f64,
    /// Ankle joint above the sole, m.
    pub ankle_height_m: f64,
}

impl SegmentLengths {
    pub fn from_height(height_m: f64) -> SegmentLengths {
        SegmentLengths {
            thigh_m: 0.245 * height_m,
            shank_m: 0.246 * height_m,
            foot_m: 0.152 * height_m,
            ankle_height_m: ANKLE_HEIGHT_FRACTION * height_m,
        }
    }
}

/// A joint curve over the cycle: mean + Σ a_k cos(2πk p) + b_k sin(2πk p).
#[derive(Debug, Clone, Copy)]
struct Fourier {
    mean: f64,
    a: [f64; HARMONICS],
    b: [f64; HARMONICS],
}

impl Fourier {
    fn fit(f: impl Fn(f64) -> f64) -> Fourier {
        const N: usize = 400;
        let mut out = Fourier {
            mean: 0.0,
            a: [0.0; HARMONICS],
            b: [0.0; HARMONICS],
        };
        for i in 0..N {
            let p = i as f64 / N as f64;
            let v = f(p);
            out.mean += v / N as f64;
            for k in 0..HARMONICS {
                let (s, c) = (2.0 * PI * (k + 1) as f64 * p).sin_cos();
                out.a[k] += 2.0 * v * c / N as f64;
                out.b[k] += 2.0 * v * s / N as f64;
            }
        }
        out
    }

    fn eval(&self, p: f64) -> f64 {
        let (s1, c1) = (2.0 * PI * p).sin_cos();
        let (mut s, mut c) = (s1, c1);
        let mut v = self.mean;
        for k in 0..HARMONICS {
            v += self.a[k] * c + self.b[k] * s;
            // Angle addition: harmonic k+2 from k+1 without another sin_cos.
            (s, c) = (s * c1 + c * s1, c * c1 - s * s1);
        }
        v
    }

    fn min_max(&self) -> (f64, f64) {
        (0..1000)
            .map(|i| self.eval(i as f64 / 1000.0))
            .fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)))
    }
}

/// Per-leg, per-stride state.
#[derive(Debug, Clone, Copy)]
struct LegStride {
    /// Stride number of this leg (heel strikes since walking began).
    index: i64,
    /// Excursion scale per joint at the start of this stride and at the next.
    amp_now: [f64; 3],
    amp_next: [f64; 3],
    obstacle: bool,
}

/// Where one leg is at an instant: sagittal points, m, hip frame (x fwd, z up).
#[derive(Debug, Clone, Copy)]
struct LegPoints {
    /// IMU positions: thigh, shank, foot.
    imu: [[f64; 2]; 3],
    /// Lowest point of the foot (heel or toe), z.
    sole_z: f64,
    /// Heel and toe, z.
    contact_z: [f64; 2],
}

/// The walking teacher and the suit's signal chain. See the module doc.
#[derive(Debug, Clone)]
pub struct Teacher {
    params: TeacherParams,
    lengths: SegmentLengths,
    curves: [Fourier; 3],
    /// Per leg and joint: θ = anchor + scale·amp·(curve − anchor).
    anchor: [[f64; 3]; 2],
    scale: [[f64; 3]; 2],
    /// Step-over bump gain, rad per unit synergy (solved at construction).
    obstacle_gain: f64,
    mount_q: [[f64; 4]; N_IMUS],
    rng_gait: Rng,
    rng_orient: Rng,
    rng_gyro: Rng,
    rng_accel: Rng,
    rng_drop: Rng,
    // Gait state.
    t_s: f64,
    /// Cycles walked by the right leg since walking began (0 while standing).
    c: f64,
    stride_time_now_s: f64,
    legs: [LegStride; 2],
    next_obstacle_stride: i64,
    heel_strike: [bool; 2],
    // Ground truth at t_s.
    joints: JointArray,
    foot_height_m: [f64; 2],
    // Suit.
    next_sample: u64,
    burst_left: u32,
    last_frame: ImuFrame,
    obstacle_log: [ObstacleInterval; MAX_OBSTACLE_INTERVALS],
    obstacle_log_len: usize,
    obstacle_log_dropped: u64,
    rejected_steps: u64,
    /// Suit errors: the artefact's harmonic phases per IMU (rad), each
    /// IMU's pitch drift (rad), and their noise stream.
    artefact_phase: [[f64; 2]; N_IMUS],
    drift: [f64; N_IMUS],
    rng_suit: Rng,
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Rotation by `angle` about the unit `axis`, (w, x, y, z).
fn axis_angle(axis: [f64; 3], angle: f64) -> [f64; 4] {
    let (s, c) = (angle / 2.0).sin_cos();
    [c, axis[0] * s, axis[1] * s, axis[2] * s]
}

/// Hamilton product a ⊗ b.
fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

fn conj(q: [f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// A segment pitched forward by `a` (distal end forward / toes up): the
/// rotation by `a` about world −y.
fn pitch_quat(a: f64) -> [f64; 4] {
    axis_angle([0.0, -1.0, 0.0], a)
}

/// Rotation by the rotation vector `v` (rad).
fn rotvec_quat(v: [f64; 3]) -> [f64; 4] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n < 1e-15 {
        return [1.0, 0.0, 0.0, 0.0];
    }
    axis_angle([v[0] / n, v[1] / n, v[2] / n], n)
}

/// Segment pitches of a leg from its joints: thigh φ, shank φ, foot pitch
/// from flat (φ_foot − π/2); inverse of the module-doc formulas.
fn leg_pitches(hip: f64, knee: f64, ankle: f64) -> [f64; 3] {
    let shank = hip - knee;
    [hip, shank, ankle + shank]
}

fn leg_points(l: &SegmentLengths, hip: f64, knee: f64, ankle: f64) -> LegPoints {
    let [pt, ps, pf] = leg_pitches(hip, knee, ankle);
    let dir = |phi: f64| [phi.sin(), -phi.cos()];
    let (dt, ds) = (dir(pt), dir(ps));
    let knee_p = [l.thigh_m * dt[0], l.thigh_m * dt[1]];
    let ankle_p = [knee_p[0] + l.shank_m * ds[0], knee_p[1] + l.shank_m * ds[1]];
    // Foot frame (x toe-ward, z up) pitched by pf: toes up for pf > 0.
    let (s, c) = pf.sin_cos();
    let foot_pt = |x: f64, z: f64| [ankle_p[0] + x * c - z * s, ankle_p[1] + x * s + z * c];
    let heel = foot_pt(-HEEL_SHARE * l.foot_m, -l.ankle_height_m);
    let toe = foot_pt((1.0 - HEEL_SHARE) * l.foot_m, -l.ankle_height_m);
    let f = SEGMENT_IMU_FRACTION;
    LegPoints {
        imu: [
            [f * knee_p[0], f * knee_p[1]],
            [
                knee_p[0] + f * l.shank_m * ds[0],
                knee_p[1] + f * l.shank_m * ds[1],
            ],
            foot_pt(FOOT_IMU_FRACTION * l.foot_m, 0.0),
        ],
        sole_z: heel[1].min(toe[1]),
        contact_z: [heel[1], toe[1]],
    }
}

impl Teacher {
    /// Validates `params`, fits the gait, draws the mounting errors and
    /// solves the step-over gain. Errors name the field and the fix.
    pub fn new(params: TeacherParams) -> Result<Teacher, TeacherError> {
        params.validate()?;
        let g = GaitCycle::normative();
        let curves = [0, 1, 2].map(|k| Fourier::fit(|p| g.sample(p)[k]));
        let mut anchor = [[0.0; 3]; 2];
        let mut scale = [[1.0; 3]; 2];
        for k in 0..3 {
            anchor[0][k] = curves[k].mean;
            anchor[1][k] = curves[k].mean;
            if params.mode == GaitMode::Asymmetric {
                // Stretch about the minimum: peak rises by (s − 1)·ROM.
                let (lo, hi) = curves[k].min_max();
                anchor[1][k] = lo;
                scale[1][k] = 1.0 + params.asymmetry_peak_diff_rad[k] / (hi - lo);
            }
        }
        let mut mount_rng = Rng::stream(params.seed, 5);
        let mount_q = [(); N_IMUS].map(|_| {
            let v = [mount_rng.normal(), mount_rng.normal(), mount_rng.normal()];
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-12);
            axis_angle([v[0] / n, v[1] / n, v[2] / n], params.mounting_error_rad)
        });
        let stride0 = params.stride_time_s();
        let leg0 = LegStride {
            index: 0,
            amp_now: [1.0; 3],
            amp_next: [1.0; 3],
            obstacle: false,
        };
        let mut t = Teacher {
            params,
            lengths: SegmentLengths::from_height(params.height_m),
            curves,
            anchor,
            scale,
            obstacle_gain: 0.0,
            mount_q,
            rng_gait: Rng::stream(params.seed, 0),
            rng_orient: Rng::stream(params.seed, 1),
            rng_gyro: Rng::stream(params.seed, 2),
            rng_accel: Rng::stream(params.seed, 3),
            rng_drop: Rng::stream(params.seed, 4),
            t_s: 0.0,
            c: 0.0,
            stride_time_now_s: stride0,
            legs: [leg0; 2],
            next_obstacle_stride: i64::MAX,
            heel_strike: [false; 2],
            joints: [0.0; N_JOINTS],
            foot_height_m: [0.0; 2],
            next_sample: 0,
            burst_left: 0,
            last_frame: ImuFrame {
                stamp_s: 0.0,
                seq: 0,
                present_mask: 0,
                quat: [[1.0, 0.0, 0.0, 0.0]; N_IMUS],
                gyro_rad_s: [[0.0; 3]; N_IMUS],
                accel_m_s2: [[0.0; 3]; N_IMUS],
            },
            obstacle_log: [ObstacleInterval {
                start_s: f64::NAN,
                end_s: f64::NAN,
            }; MAX_OBSTACLE_INTERVALS],
            obstacle_log_len: 0,
            obstacle_log_dropped: 0,
            rejected_steps: 0,
            artefact_phase: [[0.0; 2]; N_IMUS],
            drift: [0.0; N_IMUS],
            rng_suit: Rng::stream(params.seed, 6),
        };
        if params.soft_tissue_artefact_rad.iter().any(|&a| a > 0.0) {
            for s in 0..N_IMUS {
                t.artefact_phase[s] = [0, 1].map(|_| t.rng_suit.range(0.0, 2.0 * PI));
            }
        }
        if params.orientation_drift_rad > 0.0 {
            for s in 0..N_IMUS {
                t.drift[s] = params.orientation_drift_rad * t.rng_suit.normal();
            }
        }
        if params.mode == GaitMode::Obstacles {
            t.obstacle_gain = t.solve_obstacle_gain()?;
            let draw = t.draw_obstacle_interval();
            // The first step-over comes after the fade-in stride.
            t.next_obstacle_stride = 1 + draw;
        }
        for leg in 0..2 {
            t.legs[leg].amp_next = t.draw_amplitudes();
        }
        t.update_truth();
        // The standing posture's specific force, so a frame dropped before
        // any delivery holds a sane value.
        for s in 0..N_IMUS {
            t.last_frame.quat[s] = t.mount_q[s];
            t.last_frame.accel_m_s2[s] = rotate(conj(t.mount_q[s]), [0.0, 0.0, GRAVITY_M_S2]);
        }
        Ok(t)
    }

    fn draw_amplitudes(&mut self) -> [f64; 3] {
        let cv = self.params.amplitude_cv;
        [(); 3].map(|_| 1.0 + cv * self.rng_gait.normal().clamp(-3.0, 3.0))
    }

    fn draw_obstacle_interval(&mut self) -> i64 {
        let (lo, hi) = self.params.obstacle_interval_strides;
        let n = (hi - lo + 1) as f64;
        lo as i64 + ((self.rng_gait.uniform() * n) as i64).min((hi - lo) as i64)
    }

    fn draw_stride_time(&mut self) -> f64 {
        let cv = self.params.stride_time_cv;
        self.params.stride_time_s() * (1.0 + cv * self.rng_gait.normal().clamp(-3.0, 3.0))
    }

    /// Phase offset of `leg` from the right leg's cycle count: the left
    /// strikes half a cycle later.
    fn leg_offset(leg: usize) -> f64 {
        if leg == 0 { 0.0 } else { 0.5 }
    }

    /// Joint angles of one leg at right-leg cycle count `c` (not wrapped:
    /// the stride's own parameters are extrapolated a little beyond it for
    /// derivatives), with fade-in factor `ramp`.
    fn leg_angles(
        &self,
        leg: usize,
        st: &LegStride,
        c: f64,
        ramp: f64,
        obstacle_gain: f64,
    ) -> [f64; 3] {
        let p = c + Self::leg_offset(leg) - st.index as f64;
        let blend = smoothstep(p);
        let bump = if st.obstacle && p > OBSTACLE_WINDOW_START {
            let x = ((p - OBSTACLE_WINDOW_START) / (1.0 - OBSTACLE_WINDOW_START)).min(1.0);
            (PI * x).sin().powi(2) * obstacle_gain
        } else {
            0.0
        };
        let mut out = [0.0; 3];
        for k in 0..3 {
            let amp = st.amp_now[k] + (st.amp_next[k] - st.amp_now[k]) * blend;
            let a = self.anchor[leg][k];
            let v = a + self.scale[leg][k] * amp * (self.curves[k].eval(p) - a);
            out[k] = ramp * (v + bump * OBSTACLE_SYNERGY[k]);
        }
        out
    }

    /// All joints at `dt_s` from now (the current stride parameters held).
    fn joints_at(&self, dt_s: f64) -> JointArray {
        let t = self.t_s + dt_s;
        let walk = t - self.params.standing_s;
        if walk <= 0.0 {
            return [0.0; N_JOINTS];
        }
        let c = if self.t_s >= self.params.standing_s {
            self.c + dt_s / self.stride_time_now_s
        } else {
            walk / self.stride_time_now_s
        };
        let ramp = smoothstep(walk / WALK_RAMP_S);
        let r = self.leg_angles(0, &self.legs[0], c, ramp, self.obstacle_gain);
        let l = self.leg_angles(1, &self.legs[1], c, ramp, self.obstacle_gain);
        [r[0], r[1], r[2], l[0], l[1], l[2]]
    }

    /// IMU positions in world (x, z), m, and each foot's height above ground.
    /// `soft_ground` puts the ground at a smooth minimum of the four contact
    /// points instead of the exact one: the exact minimum switches between
    /// heel, toe and the other foot with a kink that a second difference
    /// turns into 10–15 g spikes on every IMU at once; a body's soft tissue
    /// and the shoe round that corner over a few centimetres.
    fn world_points(&self, j: &JointArray, soft_ground: bool) -> ([[f64; 2]; N_IMUS], [f64; 2]) {
        let r = leg_points(&self.lengths, j[0], j[1], j[2]);
        let l = leg_points(&self.lengths, j[3], j[4], j[5]);
        let hard = r.sole_z.min(l.sole_z);
        let ground = if soft_ground {
            let sum: f64 = r
                .contact_z
                .iter()
                .chain(&l.contact_z)
                .map(|z| (-(z - hard) / GROUND_SMOOTHING_M).exp())
                .sum();
            hard - GROUND_SMOOTHING_M * sum.ln()
        } else {
            hard
        };
        let mut p = [[0.0; 2]; N_IMUS];
        for (s, pt) in r.imu.iter().chain(l.imu.iter()).enumerate() {
            p[s] = [pt[0], pt[1] - ground];
        }
        (p, [r.sole_z - hard, l.sole_z - hard])
    }

    fn segment_pitches(j: &JointArray) -> [f64; N_IMUS] {
        let r = leg_pitches(j[0], j[1], j[2]);
        let l = leg_pitches(j[3], j[4], j[5]);
        [r[0], r[1], r[2], l[0], l[1], l[2]]
    }

    /// Gain that lifts the swing foot's maximum by `obstacle_clearance_m`
    /// over a normal stride's (bisection on the teacher's own kinematics).
    fn solve_obstacle_gain(&mut self) -> Result<f64, TeacherError> {
        let leg = self.params.obstacle_leg as usize;
        let saved = self.legs;
        self.legs[leg].obstacle = true;
        let max_height = |t: &Teacher, gain: f64| -> f64 {
            let mut best = f64::MIN;
            for i in 0..400 {
                // Right-leg cycle count with the stepping leg's phase i/400.
                let c = i as f64 / 400.0 - Self::leg_offset(leg);
                let mut j = [0.0; N_JOINTS];
                for (lg, chunk) in j.chunks_mut(3).enumerate() {
                    let mut st = t.legs[lg];
                    st.index = (c + Self::leg_offset(lg)).floor() as i64;
                    chunk.copy_from_slice(&t.leg_angles(lg, &st, c, 1.0, gain));
                }
                let (_, h) = t.world_points(&j, false);
                best = best.max(h[leg]);
            }
            best
        };
        let base = max_height(self, 0.0);
        let target = base + self.params.obstacle_clearance_m;
        let (mut lo, mut hi) = (0.0, 1.2);
        if max_height(self, hi) < target {
            self.legs = saved;
            return Err(TeacherError {
                field: "obstacle_clearance_m",
                value: self.params.obstacle_clearance_m,
                fix: "this clearance needs more flexion than the leg has: lower it or raise height_m",
            });
        }
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if max_height(self, mid) < target {
                lo = mid
            } else {
                hi = mid
            }
        }
        self.legs = saved;
        Ok(0.5 * (lo + hi))
    }

    /// Starts stride `index` of `leg` at simulation time `at_s`.
    fn begin_stride(&mut self, leg: usize, at_s: f64) {
        let obstacle_leg = self.params.obstacle_leg as usize;
        let was_obstacle = self.legs[leg].obstacle;
        let st = &mut self.legs[leg];
        st.index += 1;
        st.amp_now = st.amp_next;
        st.obstacle = false;
        let index = st.index;
        self.legs[leg].amp_next = self.draw_amplitudes();
        self.heel_strike[leg] = true;
        if leg == obstacle_leg && self.params.mode == GaitMode::Obstacles {
            if was_obstacle && self.obstacle_log_len > 0 {
                self.obstacle_log[self.obstacle_log_len - 1].end_s = at_s;
            }
            if index == self.next_obstacle_stride {
                self.legs[leg].obstacle = true;
                self.next_obstacle_stride = index + self.draw_obstacle_interval();
                if self.obstacle_log_len < MAX_OBSTACLE_INTERVALS {
                    self.obstacle_log[self.obstacle_log_len] = ObstacleInterval {
                        start_s: at_s,
                        end_s: f64::NAN,
                    };
                    self.obstacle_log_len += 1;
                } else {
                    self.obstacle_log_dropped += 1;
                }
            }
        }
    }

    /// Advances the gait to `now_s` (> t_s), splitting at heel strikes.
    fn advance(&mut self, now_s: f64) {
        let stand = self.params.standing_s;
        let mut t = self.t_s.max(stand);
        while t < now_s {
            // Next boundary in cycle count: right strikes at integers, left at halves.
            let next_r = self.legs[0].index as f64 + 1.0;
            let next_l = self.legs[1].index as f64 + 0.5;
            let (next_c, leg) = if next_r <= next_l {
                (next_r, 0)
            } else {
                (next_l, 1)
            };
            let t_cross = t + (next_c - self.c) * self.stride_time_now_s;
            if t_cross > now_s {
                self.c += (now_s - t) / self.stride_time_now_s;
                break;
            }
            self.c = next_c;
            t = t_cross;
            if leg == 0 {
                self.stride_time_now_s = self.draw_stride_time();
            }
            self.begin_stride(leg, t);
        }
        self.t_s = now_s;
    }

    fn update_truth(&mut self) {
        self.joints = self.joints_at(0.0);
        self.foot_height_m = self.world_points(&self.joints, false).1;
    }

    /// Advances to `now_s` (s, the caller's 1 kHz clock) and returns a frame
    /// when a sample slot k / `imu_rate_hz` is due. Slots stepped over are
    /// skipped, not replayed. A non-finite `now_s` or one before the last
    /// accepted time is rejected: counted in [`Teacher::rejected_steps`],
    /// the state held, None returned. Allocates nothing.
    pub fn step(&mut self, now_s: f64) -> Option<ImuFrame> {
        if !now_s.is_finite() || now_s < self.t_s {
            self.rejected_steps += 1;
            return None;
        }
        self.heel_strike = [false; 2];
        if now_s > self.t_s {
            self.advance(now_s);
        }
        self.update_truth();
        let period = 1.0 / self.params.imu_rate_hz;
        let due = self.next_sample as f64 * period;
        if now_s + 1e-9 < due {
            return None;
        }
        // The latest slot due; older ones the caller stepped over are skipped.
        let seq = ((now_s + 1e-9) / period).floor() as u64;
        self.next_sample = seq + 1;
        Some(self.make_frame(now_s, seq))
    }

    fn make_frame(&mut self, now_s: f64, seq: u64) -> ImuFrame {
        let p = self.params;
        let j0 = self.joints;
        let pitch0 = Self::segment_pitches(&j0);
        let pitch_p = Self::segment_pitches(&self.joints_at(RATE_H_S));
        let pitch_m = Self::segment_pitches(&self.joints_at(-RATE_H_S));
        let pos0 = self.world_points(&j0, true).0;
        let pos_p = self.world_points(&self.joints_at(ACCEL_H_S), true).0;
        let pos_m = self.world_points(&self.joints_at(-ACCEL_H_S), true).0;
        let err = self.suit_errors();

        // Suit-wide bursts (hub link), then single-IMU losses.
        let mut mask = tandem_control::imu::ALL_SEGMENTS;
        if self.burst_left > 0 {
            self.burst_left -= 1;
            mask = 0;
        } else if p.dropout_burst_probability > 0.0
            && self.rng_drop.chance(p.dropout_burst_probability)
        {
            self.burst_left = p.dropout_burst_samples - 1;
            mask = 0;
        }
        let mut frame = self.last_frame;
        frame.stamp_s = now_s;
        frame.seq = seq;
        for s in 0..N_IMUS {
            // Draw every stream every sample so a dropout does not shift later noise.
            let single_drop = self.rng_drop.chance(p.dropout_probability);
            let n_o = [(); 3].map(|_| self.rng_orient.normal() * p.orientation_noise_rad);
            let n_g = [(); 3].map(|_| self.rng_gyro.normal() * p.gyro_noise_rad_s);
            let n_a = [(); 3].map(|_| self.rng_accel.normal() * p.accel_noise_m_s2);
            if single_drop {
                mask &= !(1 << s);
            }
            if mask & (1 << s) == 0 {
                continue;
            }
            let q_sensor = qmul(pitch_quat(pitch0[s]), self.mount_q[s]);
            let q_inv = conj(q_sensor);
            let q_seen = if err[s] != 0.0 {
                qmul(pitch_quat(pitch0[s] + err[s]), self.mount_q[s])
            } else {
                q_sensor
            };
            frame.quat[s] = qmul(rotvec_quat(n_o), q_seen);
            let rate = (pitch_p[s] - pitch_m[s]) / (2.0 * RATE_H_S);
            let w = rotate(q_inv, [0.0, -rate, 0.0]);
            frame.gyro_rad_s[s] = [w[0] + n_g[0], w[1] + n_g[1], w[2] + n_g[2]];
            let h2 = ACCEL_H_S * ACCEL_H_S;
            let ax = (pos_p[s][0] - 2.0 * pos0[s][0] + pos_m[s][0]) / h2;
            let az = (pos_p[s][1] - 2.0 * pos0[s][1] + pos_m[s][1]) / h2;
            let f = rotate(q_inv, [ax, 0.0, az + GRAVITY_M_S2]);
            frame.accel_m_s2[s] = [f[0] + n_a[0], f[1] + n_a[1], f[2] + n_a[2]];
        }
        frame.present_mask = mask;
        self.last_frame = frame;
        frame
    }

    /// This sample's pitch error of each IMU's orientation, rad: the
    /// soft-tissue artefact at the leg's gait phase plus the drift, which
    /// advances one sample. Zero with both off.
    fn suit_errors(&mut self) -> [f64; N_IMUS] {
        let p = self.params;
        let mut e = [0.0; N_IMUS];
        if p.orientation_drift_rad > 0.0 {
            let a = (1.0 / p.imu_rate_hz / p.orientation_drift_time_s).min(1.0);
            let w = p.orientation_drift_rad * (2.0 * a).sqrt();
            for (s, d) in self.drift.iter_mut().enumerate() {
                *d += -a * *d + w * self.rng_suit.normal();
                e[s] = *d;
            }
        }
        if p.soft_tissue_artefact_rad.iter().any(|&a| a > 0.0) && self.walking() {
            let ramp = smoothstep((self.t_s - p.standing_s) / WALK_RAMP_S);
            for (s, es) in e.iter_mut().enumerate() {
                let leg = s / 3;
                let phase = (self.c + Self::leg_offset(leg)).rem_euclid(1.0);
                let [p1, p2] = self.artefact_phase[s];
                let shape = 0.5 * ((2.0 * PI * phase + p1).sin() + (4.0 * PI * phase + p2).sin());
                *es += ramp * p.soft_tissue_artefact_rad[s % 3] * shape;
            }
        }
        e
    }

    /// The parameters in use.
    pub fn params(&self) -> &TeacherParams {
        &self.params
    }

    /// Segment lengths, m.
    pub fn segment_lengths(&self) -> SegmentLengths {
        self.lengths
    }

    /// Simulation time of the last accepted step, s.
    pub fn time_s(&self) -> f64 {
        self.t_s
    }

    /// True once the standing phase is over.
    pub fn walking(&self) -> bool {
        self.t_s >= self.params.standing_s
    }

    /// The teacher's true joint angles at the last step, rad, Joint order
    /// (RH, RK, RA, LH, LK, LA), flexion / dorsiflexion positive.
    pub fn true_joint_angles(&self) -> JointArray {
        self.joints
    }

    /// True sagittal segment angles φ, rad, IMU order (feet: π/2 when flat).
    pub fn true_segment_angles(&self) -> [f64; N_IMUS] {
        let mut p = Self::segment_pitches(&self.joints);
        p[2] += FRAC_PI_2;
        p[5] += FRAC_PI_2;
        p
    }

    /// Gait phase of `leg` in [0, 1), 0 at its heel strike; 0 while standing.
    pub fn phase(&self, leg: Leg) -> f64 {
        if !self.walking() {
            return 0.0;
        }
        (self.c + Self::leg_offset(leg as usize)).rem_euclid(1.0)
    }

    /// True when `leg`'s heel struck during the last step.
    pub fn heel_strike(&self, leg: Leg) -> bool {
        self.heel_strike[leg as usize]
    }

    /// Height of `leg`'s lowest foot point above the ground, m (the ground is
    /// the lowest point of the two feet; trunk vertical).
    pub fn foot_height_m(&self, leg: Leg) -> f64 {
        self.foot_height_m[leg as usize]
    }

    /// True during an obstacle stride of the stepping leg (heel strike to
    /// heel strike).
    pub fn in_obstacle_stride(&self) -> bool {
        self.legs[self.params.obstacle_leg as usize].obstacle
    }

    /// Obstacle strides so far, oldest first (at most [`MAX_OBSTACLE_INTERVALS`]).
    pub fn obstacle_intervals(&self) -> &[ObstacleInterval] {
        &self.obstacle_log[..self.obstacle_log_len]
    }

    /// Obstacle strides not recorded because the log was full.
    pub fn obstacle_intervals_dropped(&self) -> u64 {
        self.obstacle_log_dropped
    }

    /// Current stride time, s (the right leg's stride under way).
    pub fn stride_time_now_s(&self) -> f64 {
        self.stride_time_now_s
    }

    /// Steps refused for a non-finite or backwards time.
    pub fn rejected_steps(&self) -> u64 {
        self.rejected_steps
    }

    /// The fixed mounting misalignment of each IMU, (w, x, y, z), segment →
    /// sensor: sensor orientation = segment orientation ⊗ this.
    pub fn mounting_quats(&self) -> [[f64; 4]; N_IMUS] {
        self.mount_q
    }
}

#[cfg(test)]
mod tests;
