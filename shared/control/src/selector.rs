//! Trajectory ("partner") selector (paper, Methods, Fig. 2 "trajectory
//! selector"): decides what the student's exoskeleton follows — the live IMU
//! teacher, the pre-recorded "virtual teacher", or nothing (transparent,
//! τ_des = 0) — and switches between them without a bump.
//!
//! # Output contract
//! [`SelectorOutput::gain`] multiplies the interaction torque downstream
//! (τ_interaction = gain · Z(s)·(θ_des − θ_act)). Transparent is gain 0 *and*
//! θ_des = θ_act, so the impedance sees zero tracking error as well.
//!
//! # Fades (all share one raised-cosine ramp over `fade_s`, see [`raised_cosine`])
//! - transparent → source: gain 0 → 1, θ_des from the new source at once
//!   (harmless: the torque is scaled by a gain that starts at 0 with zero slope);
//! - source → transparent: gain 1 → 0 holding the old source's θ_des; once the
//!   gain is exactly 0, θ_des = θ_act;
//! - IMU ↔ playback: θ_des = (1 − s)·old + s·new with both sources live;
//! - a request in the middle of a fade starts a new fade from the current
//!   blended output (gain and mixture), so nothing jumps.
//!
//! Internally θ_des is a convex mixture of three live or held signals: the IMU
//! teacher, the playback, and a *held* snapshot. Whenever a signal would jump
//! while it contributes (teacher lost and later recovered, playback phase
//! re-aligned, virtual teacher replaced), its share is moved into the held
//! snapshot and a fade back to the target is started; this is what keeps every
//! path bumpless with fixed-size state.
//!
//! # Live teacher staleness (docs/architecture.md, "Safety layers": a stale teacher fades to transparent)
//! The teacher is *stale* when no valid sample is held, or the newest valid
//! sample is older than `teacher_stale_after_s` (or stamped more than that in
//! the future: a clock fault). A sample with any joint flagged invalid or any
//! value non-finite is refused and counted, never rendered: partial coupling
//! (some joints following the teacher, others not) would have a therapist
//! drive the knee against an unrelated hip. A refused sample is a gap like a
//! missing one: the last valid sample is held for up to
//! `teacher_stale_after_s` (a suit drops single packets; one lost packet must
//! not fade the coupling out), then the teacher is stale. While IMU is requested and the
//! teacher is stale, the selector fades to transparent holding the last valid
//! teacher angles; it fades back in after `teacher_recover_after_s` of
//! continuously fresh data.
use crate::JointArray;
use crate::N_JOINTS;
use std::f64::consts::{FRAC_PI_2, PI};
use std::fmt;
use tandem_contract::ALL_JOINTS;

/// Number of points per joint in a [`VirtualTeacher`] cycle: 0, 1, …, 100 % of
/// the gait cycle (the paper's percent-of-gait-cycle normalisation).
pub const CYCLE_POINTS: usize = 101;

/// Steepest slope of [`raised_cosine`], at w = 1/2: one step of `dt` moves a
/// fade by at most `RAMP_MAX_SLOPE · dt / fade_s` of its total change.
pub const RAMP_MAX_SLOPE: f64 = FRAC_PI_2;

/// Raised-cosine ramp s(w) = (1 − cos πw) / 2, w clamped to [0, 1].
///
/// Chosen over a linear ramp because its slope is zero at both ends: neither
/// the gain nor θ_des gets a velocity step when a fade starts or ends, which a
/// stiff high-frequency impedance (k_high) would otherwise turn into a torque
/// kick. Its maximum slope is [`RAMP_MAX_SLOPE`] = π/2.
pub fn raised_cosine(w: f64) -> f64 {
    let w = if w.is_nan() { 0.0 } else { w.clamp(0.0, 1.0) };
    0.5 - 0.5 * (PI * w).cos()
}

/// Finite and within ±π rad: anything else is not a joint angle (often
/// degrees passed as radians).
fn is_joint_angle(v: f64) -> bool {
    v.is_finite() && v.abs() <= PI
}

/// Wraps a finite phase to [0, 1).
fn wrap_phase(phase: f64) -> f64 {
    let r = phase - phase.floor();
    // `-1e-17 - floor` rounds to exactly 1.0.
    if r >= 1.0 { 0.0 } else { r }
}

/// Where θ_des comes from (the wire code lives in the contract).
pub use tandem_contract::codes::ReferenceSource;

/// Bad parameter or request; Display names the problem and the fix in one line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SelectorError {
    /// `fade_s` outside [`SelectorParams::FADE_S_RANGE`].
    FadeOutOfRange(f64),
    /// `teacher_stale_after_s` outside [`SelectorParams::STALE_AFTER_S_RANGE`].
    StaleAfterOutOfRange(f64),
    /// `teacher_recover_after_s` outside [`SelectorParams::RECOVER_AFTER_S_RANGE`].
    RecoverAfterOutOfRange(f64),
    /// Virtual teacher stride outside [`VirtualTeacher::STRIDE_S_RANGE`].
    StrideOutOfRange(f64),
    /// Virtual teacher angle not finite or beyond ±π rad.
    BadCyclePoint { joint: usize, point: usize },
    /// Non-finite phase or phase offset.
    NonFinitePhase(f64),
    /// Playback requested with no virtual teacher loaded.
    NoVirtualTeacher,
}

impl fmt::Display for SelectorError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use SelectorError::*;
        let (lo_f, hi_f) = SelectorParams::FADE_S_RANGE;
        let (lo_s, hi_s) = SelectorParams::STALE_AFTER_S_RANGE;
        let (lo_r, hi_r) = SelectorParams::RECOVER_AFTER_S_RANGE;
        let (lo_t, hi_t) = VirtualTeacher::STRIDE_S_RANGE;
        match *self {
            FadeOutOfRange(v) => write!(
                f,
                "fade_s = {v} s is outside {lo_f}..={hi_f} s: set a fade of at least one control period (default 1.0 s)"
            ),
            StaleAfterOutOfRange(v) => write!(
                f,
                "teacher_stale_after_s = {v} s is outside ({lo_s}, {hi_s}] s: set it to a few IMU periods (default 0.05 s)"
            ),
            RecoverAfterOutOfRange(v) => write!(
                f,
                "teacher_recover_after_s = {v} s is outside {lo_r}..={hi_r} s: set a short confirmation time (default 0.2 s)"
            ),
            StrideOutOfRange(v) => write!(
                f,
                "virtual teacher stride = {v} s is outside {lo_t}..={hi_t} s: give the gait-cycle duration (heel strike to heel strike) in seconds"
            ),
            BadCyclePoint { joint, point } => write!(
                f,
                "virtual teacher angle for joint {joint} at {point} % of the cycle is not finite or beyond ±π rad: re-export the recorded average cycle in radians"
            ),
            NonFinitePhase(v) => write!(
                f,
                "gait phase {v} is not finite: pass a phase as a fraction of the gait cycle (0..1)"
            ),
            NoVirtualTeacher => write!(
                f,
                "playback requested but no virtual teacher is loaded: load a recorded trajectory before selecting playback"
            ),
        }
    }
}

impl std::error::Error for SelectorError {}

/// The pre-recorded trajectory (paper, "Validation of Interaction Impedance
/// Control": the average of the student's transparent-mode gait cycles).
///
/// # Phase
/// Phase is the fraction of the gait cycle (0 = heel strike, 1 = next heel
/// strike) of the cycle that segments the table. Joint j is sampled at
/// `phase` for the right joints and at `phase + left_phase_offset` for the left
/// joints (wrapped). If the table already holds both legs on one common time
/// base (segmented by right heel strikes), keep the offset at 0 (default). If
/// each leg's columns were segmented by that leg's own heel strikes (the
/// paper's analysis), set 0.5: the left leg then trails the right by half a
/// cycle.
///
/// # Wrap-around
/// Point 100 and point 0 of the next cycle are the same instant but an
/// averaged recording rarely closes exactly. The closure gap
/// g = cycle[100] − cycle[0] is removed by a linear correction spread over the
/// whole cycle, `sample = interp(phase) − (phase − ½)·g`, so both ends meet at
/// the mean of the two points and the curve stays continuous across the wrap
/// with its slope changed by only g per cycle everywhere (no local kink). No
/// recorded point moves by more than |g|/2; with a closed table (g = 0) the
/// table points are reproduced exactly.
#[derive(Debug, Clone, PartialEq)]
pub struct VirtualTeacher {
    cycle_rad: [[f64; CYCLE_POINTS]; N_JOINTS],
    stride_s: f64,
    left_phase_offset: f64,
}

impl VirtualTeacher {
    /// Accepted gait-cycle durations, s (treadmill walking at 0.5–1.5 km/h
    /// takes roughly 1.5–3 s per cycle; the range leaves margin both ways).
    pub const STRIDE_S_RANGE: (f64, f64) = (0.5, 10.0);

    /// `cycle_rad[j][k]`: joint j (in [`crate::Joint`] order) at k % of the
    /// gait cycle, rad, flexion / dorsiflexion positive. `stride_s`: duration
    /// of one gait cycle, s. Left phase offset 0.
    pub fn new(
        cycle_rad: [[f64; CYCLE_POINTS]; N_JOINTS],
        stride_s: f64,
    ) -> Result<VirtualTeacher, SelectorError> {
        let (lo, hi) = Self::STRIDE_S_RANGE;
        if !(lo..=hi).contains(&stride_s) {
            return Err(SelectorError::StrideOutOfRange(stride_s));
        }
        for (joint, row) in cycle_rad.iter().enumerate() {
            if let Some(point) = row.iter().position(|v| !is_joint_angle(*v)) {
                return Err(SelectorError::BadCyclePoint { joint, point });
            }
        }
        Ok(VirtualTeacher {
            cycle_rad,
            stride_s,
            left_phase_offset: 0.0,
        })
    }

    /// Sets the left joints' phase offset, fraction of a cycle (any finite
    /// value, wrapped to [0, 1)); see the type's doc for when to use 0.5.
    pub fn with_left_phase_offset(mut self, offset: f64) -> Result<VirtualTeacher, SelectorError> {
        if !offset.is_finite() {
            return Err(SelectorError::NonFinitePhase(offset));
        }
        self.left_phase_offset = wrap_phase(offset);
        Ok(self)
    }

    /// Table as given, rad.
    pub fn cycle_rad(&self) -> &[[f64; CYCLE_POINTS]; N_JOINTS] {
        &self.cycle_rad
    }

    /// Duration of one gait cycle, s.
    pub fn stride_s(&self) -> f64 {
        self.stride_s
    }

    /// Left joints' phase offset, fraction of a cycle in [0, 1).
    pub fn left_phase_offset(&self) -> f64 {
        self.left_phase_offset
    }

    /// Desired joint angles, rad, at `phase` (fraction of the gait cycle; any
    /// finite value, wrapped). Non-finite phase is treated as 0.
    pub fn sample(&self, phase: f64) -> JointArray {
        let phase = if phase.is_finite() {
            wrap_phase(phase)
        } else {
            0.0
        };
        let left = wrap_phase(phase + self.left_phase_offset);
        let mut out = [0.0; N_JOINTS];
        for (j, o) in out.iter_mut().enumerate() {
            *o = self.sample_joint(j, if j < 3 { phase } else { left });
        }
        out
    }

    /// `phase` in [0, 1).
    fn sample_joint(&self, joint: usize, phase: f64) -> f64 {
        let c = &self.cycle_rad[joint];
        let p = phase * (CYCLE_POINTS - 1) as f64;
        let i = (p.floor() as usize).min(CYCLE_POINTS - 2);
        let frac = p - i as f64;
        let interp = c[i] + (c[i + 1] - c[i]) * frac;
        interp - (phase - 0.5) * (c[CYCLE_POINTS - 1] - c[0])
    }
}

/// Selector tuning. Check with [`SelectorParams::validate`] (done by
/// [`Selector::new`] and [`Selector::set_params`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelectorParams {
    /// Duration of every bumpless fade (gain and crossfade), s. Default 1.0.
    pub fade_s: f64,
    /// The live teacher is stale when its newest sample is older than this, s.
    /// Default 0.05 = 10 IMU samples at the suit's 200 Hz (paper, "IMU suit").
    pub teacher_stale_after_s: f64,
    /// Continuously fresh teacher data needed before fading back in, s.
    /// Default 0.2: a flickering link does not make the coupling flicker.
    pub teacher_recover_after_s: f64,
}

impl SelectorParams {
    /// Accepted `fade_s`, s: at least one 100 Hz control period (a shorter fade
    /// is a step), at most a minute.
    pub const FADE_S_RANGE: (f64, f64) = (crate::DT_CONTROL_S, 60.0);
    /// Accepted `teacher_stale_after_s`, s (exclusive lower bound): coupling to
    /// a teacher more than a second old is no longer interaction.
    pub const STALE_AFTER_S_RANGE: (f64, f64) = (0.0, 1.0);
    /// Accepted `teacher_recover_after_s`, s.
    pub const RECOVER_AFTER_S_RANGE: (f64, f64) = (0.0, 10.0);

    /// Checks every field against its range.
    pub fn validate(&self) -> Result<(), SelectorError> {
        let (lo, hi) = Self::FADE_S_RANGE;
        if !(lo..=hi).contains(&self.fade_s) {
            return Err(SelectorError::FadeOutOfRange(self.fade_s));
        }
        let (lo, hi) = Self::STALE_AFTER_S_RANGE;
        if !(self.teacher_stale_after_s > lo && self.teacher_stale_after_s <= hi) {
            return Err(SelectorError::StaleAfterOutOfRange(
                self.teacher_stale_after_s,
            ));
        }
        let (lo, hi) = Self::RECOVER_AFTER_S_RANGE;
        if !(lo..=hi).contains(&self.teacher_recover_after_s) {
            return Err(SelectorError::RecoverAfterOutOfRange(
                self.teacher_recover_after_s,
            ));
        }
        Ok(())
    }
}

impl Default for SelectorParams {
    fn default() -> Self {
        SelectorParams {
            fade_s: 1.0,
            teacher_stale_after_s: 0.05,
            teacher_recover_after_s: 0.2,
        }
    }
}

/// One live teacher sample (from imu-ingest).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeacherSample {
    /// Teacher joint angles, rad, [`crate::Joint`] order, flexion /
    /// dorsiflexion positive, calibration already applied.
    pub theta_rad: JointArray,
    /// When the IMU sample was taken, s, on the same monotonic clock as
    /// [`SelectorInput::now_s`].
    pub stamp_s: f64,
    /// Bit i set = joint i valid. All six bits are required (partial coupling
    /// is refused, see the module doc); bits 6 and 7 are ignored. A sample
    /// with any angle non-finite or beyond ±π rad is refused as well.
    pub valid_mask: u8,
}

/// Input of one selector step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelectorInput {
    /// Start time of this control cycle, s, monotonic. Fades and the playback
    /// phase advance by the difference to the previous step's `now_s`, not by
    /// step count, so a missed cycle does not stretch them.
    pub now_s: f64,
    /// Student's measured joint angles, rad, [`crate::Joint`] order.
    pub theta_act_rad: JointArray,
    /// Newest live teacher sample the caller holds, if any. Passing the same
    /// sample again, or `None`, is fine: staleness is judged from its stamp.
    pub teacher: Option<TeacherSample>,
}

/// Output of one selector step. Every value is finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelectorOutput {
    /// Desired joint angles, rad, [`crate::Joint`] order (before ROM clamping
    /// by the safety module). Equals θ_act when fully transparent.
    pub theta_des_rad: JointArray,
    /// In [0, 1]: multiplies the interaction torque; 0 = transparent.
    pub gain: f64,
    /// What the operator requested.
    pub source: ReferenceSource,
    /// What the output is rendering or converging to once staleness is taken
    /// into account: `Transparent` while IMU is requested but the teacher is
    /// not usable. `blend` tells how far the fade towards it has progressed.
    pub active: ReferenceSource,
    /// Progress of the current fade, raised-cosine weight in [0, 1]; 1 when
    /// no fade is running.
    pub blend: f64,
    /// The live teacher data is stale right now (see the module doc),
    /// whatever source is requested.
    pub teacher_stale: bool,
    /// `now_s` − stamp of the newest valid teacher sample, s (negative if the
    /// stamp is slightly ahead of the cycle start). With no valid sample yet:
    /// time since the selector's first step.
    pub teacher_age_s: f64,
}

// Slots of the θ_des mixture.
const SLOT_IMU: usize = 0;
const SLOT_PLAY: usize = 1;
const SLOT_HELD: usize = 2;
const N_SLOTS: usize = 3;

fn unit_weights(slot: usize) -> [f64; N_SLOTS] {
    let mut w = [0.0; N_SLOTS];
    w[slot] = 1.0;
    w
}

/// The trajectory selector. Construct once; call [`Selector::step`] every
/// control cycle. `step` does not allocate.
#[derive(Debug, Clone)]
pub struct Selector {
    params: SelectorParams,
    virtual_teacher: Option<VirtualTeacher>,
    requested: ReferenceSource,
    /// Effective target (requested, or Transparent when the teacher is unusable).
    target: ReferenceSource,

    // Current fade, from (gain_from, w_from) to (gain_to, w_to).
    fade_elapsed_s: f64,
    gain_from: f64,
    gain_to: f64,
    w_from: [f64; N_SLOTS],
    w_to: [f64; N_SLOTS],
    // Values of the last step.
    gain: f64,
    w: [f64; N_SLOTS],
    blend: f64,

    theta_imu: JointArray,
    theta_play: JointArray,
    theta_held: JointArray,
    playback_phase: f64,
    pending_phase: Option<f64>,

    teacher_stamp_s: Option<f64>,
    teacher_fresh_since_s: Option<f64>,
    teacher_usable: bool,

    now_s: f64,
    start_s: Option<f64>,
    theta_act_last: JointArray,

    stale_events: u64,
    rejected_teacher_samples: u64,
    rejected_theta_act: u64,
    rejected_time: u64,
}

impl Selector {
    /// Starts transparent (gain 0) with the playback phase at 0.
    pub fn new(
        params: SelectorParams,
        virtual_teacher: Option<VirtualTeacher>,
    ) -> Result<Selector, SelectorError> {
        params.validate()?;
        let theta_play = virtual_teacher
            .as_ref()
            .map_or([0.0; N_JOINTS], |vt| vt.sample(0.0));
        let held = unit_weights(SLOT_HELD);
        Ok(Selector {
            params,
            virtual_teacher,
            requested: ReferenceSource::Transparent,
            target: ReferenceSource::Transparent,
            fade_elapsed_s: params.fade_s,
            gain_from: 0.0,
            gain_to: 0.0,
            w_from: held,
            w_to: held,
            gain: 0.0,
            w: held,
            blend: 1.0,
            theta_imu: [0.0; N_JOINTS],
            theta_play,
            theta_held: [0.0; N_JOINTS],
            playback_phase: 0.0,
            pending_phase: None,
            teacher_stamp_s: None,
            teacher_fresh_since_s: None,
            teacher_usable: false,
            now_s: 0.0,
            start_s: None,
            theta_act_last: [0.0; N_JOINTS],
            stale_events: 0,
            rejected_teacher_samples: 0,
            rejected_theta_act: 0,
            rejected_time: 0,
        })
    }

    /// Requests a source; the switch is applied bumplessly from the next step.
    /// Playback needs a loaded virtual teacher.
    pub fn request(&mut self, source: ReferenceSource) -> Result<(), SelectorError> {
        if source == ReferenceSource::Playback && self.virtual_teacher.is_none() {
            return Err(SelectorError::NoVirtualTeacher);
        }
        self.requested = source;
        Ok(())
    }

    /// Sets the playback phase (fraction of the gait cycle, wrapped) as of
    /// the next step, e.g. to line the virtual teacher up with the student's
    /// heel strike. If playback contributes to θ_des, its current value is
    /// held and faded into the re-aligned playback over `fade_s`.
    pub fn align_playback_phase(&mut self, phase: f64) -> Result<(), SelectorError> {
        if !phase.is_finite() {
            return Err(SelectorError::NonFinitePhase(phase));
        }
        self.pending_phase = Some(wrap_phase(phase));
        Ok(())
    }

    /// Loads or replaces the virtual teacher (construction-time operation).
    /// If the old one contributes to θ_des, its current value is held and
    /// faded into the new one over `fade_s`.
    pub fn set_virtual_teacher(&mut self, teacher: VirtualTeacher) {
        if self.hold_slot(SLOT_PLAY) {
            self.restart_fade();
        }
        self.theta_play = teacher.sample(self.playback_phase);
        self.virtual_teacher = Some(teacher);
    }

    /// Replaces the parameters. A running fade keeps its progress (as a
    /// fraction), so the output stays continuous.
    pub fn set_params(&mut self, params: SelectorParams) -> Result<(), SelectorError> {
        params.validate()?;
        let progress = (self.fade_elapsed_s / self.params.fade_s).min(1.0);
        self.fade_elapsed_s = progress * params.fade_s;
        self.params = params;
        Ok(())
    }

    pub fn params(&self) -> &SelectorParams {
        &self.params
    }

    pub fn virtual_teacher(&self) -> Option<&VirtualTeacher> {
        self.virtual_teacher.as_ref()
    }

    /// Last requested source.
    pub fn requested(&self) -> ReferenceSource {
        self.requested
    }

    /// Playback phase of the last step, fraction of the gait cycle in [0, 1).
    pub fn playback_phase(&self) -> f64 {
        self.playback_phase
    }

    /// Times the live teacher went stale while IMU was requested (each one
    /// starts a fade to transparent).
    pub fn stale_events(&self) -> u64 {
        self.stale_events
    }

    /// Teacher samples refused (invalid joint, non-finite angle or stamp);
    /// counted each time such a sample is passed.
    pub fn rejected_teacher_samples(&self) -> u64 {
        self.rejected_teacher_samples
    }

    /// Non-finite θ_act values replaced by the joint's last finite value
    /// (0 rad before the first finite one), counted per joint value.
    pub fn rejected_theta_act(&self) -> u64 {
        self.rejected_theta_act
    }

    /// Steps whose `now_s` was non-finite or earlier than the previous one;
    /// such a step holds the previous time (dt = 0).
    pub fn rejected_time(&self) -> u64 {
        self.rejected_time
    }

    /// One control cycle. Never allocates; every output is finite.
    pub fn step(&mut self, input: &SelectorInput) -> SelectorOutput {
        let dt = self.advance_time(input.now_s);
        let now = self.now_s;

        for (j, &v) in input.theta_act_rad.iter().enumerate() {
            if v.is_finite() {
                self.theta_act_last[j] = v;
            } else {
                self.rejected_theta_act += 1;
            }
        }
        let theta_act = self.theta_act_last;

        // Live teacher.
        let stale = self.ingest_teacher(input.teacher.as_ref(), now);
        let was_usable = self.teacher_usable;
        if stale {
            self.teacher_fresh_since_s = None;
            self.teacher_usable = false;
        } else {
            let since = *self.teacher_fresh_since_s.get_or_insert(now);
            if now - since >= self.params.teacher_recover_after_s {
                self.teacher_usable = true;
            }
        }

        // Playback phase advances from the time base.
        if let Some(vt) = &self.virtual_teacher {
            self.playback_phase = wrap_phase(self.playback_phase + dt / vt.stride_s);
            self.theta_play = vt.sample(self.playback_phase);
        }

        // Progress the running fade up to `now`.
        self.fade_elapsed_s = (self.fade_elapsed_s + dt).min(self.params.fade_s);
        self.evaluate_fade();

        let target = match self.requested {
            ReferenceSource::Imu if !self.teacher_usable => ReferenceSource::Transparent,
            r => r,
        };
        let mut restart = target != self.target;
        self.target = target;
        if let Some(phase) = self.pending_phase.take() {
            restart |= self.hold_slot(SLOT_PLAY);
            self.playback_phase = phase;
            if let Some(vt) = &self.virtual_teacher {
                self.theta_play = vt.sample(phase);
            }
        }
        if was_usable && !self.teacher_usable {
            if self.requested == ReferenceSource::Imu {
                self.stale_events += 1;
            }
            // The IMU slot follows fresh data again before the teacher is
            // usable; hold what it contributes now.
            restart |= self.hold_slot(SLOT_IMU);
        }
        if restart {
            self.restart_fade();
        }

        let theta_des_rad = if self.target == ReferenceSource::Transparent && self.gain == 0.0 {
            theta_act
        } else {
            self.render()
        };

        // Clamped: two finite times far apart can differ by more than f64::MAX.
        let teacher_age_s = match self.teacher_stamp_s {
            Some(stamp) => now - stamp,
            None => now - self.start_s.unwrap_or(now),
        }
        .clamp(-f64::MAX, f64::MAX);

        SelectorOutput {
            theta_des_rad,
            gain: self.gain,
            source: self.requested,
            active: self.target,
            blend: self.blend,
            teacher_stale: stale,
            teacher_age_s,
        }
    }

    /// Returns dt ≥ 0 and updates `now_s`.
    fn advance_time(&mut self, now_s: f64) -> f64 {
        if !now_s.is_finite() {
            self.rejected_time += 1;
            return 0.0;
        }
        match self.start_s {
            None => {
                self.start_s = Some(now_s);
                self.now_s = now_s;
                0.0
            }
            Some(_) if now_s < self.now_s => {
                self.rejected_time += 1;
                0.0
            }
            Some(_) => {
                let dt = now_s - self.now_s;
                if !dt.is_finite() {
                    self.rejected_time += 1;
                    return 0.0;
                }
                self.now_s = now_s;
                dt
            }
        }
    }

    /// Takes the newest sample (if any) and returns whether the teacher is stale.
    fn ingest_teacher(&mut self, sample: Option<&TeacherSample>, now: f64) -> bool {
        if let Some(s) = sample {
            let ok = s.valid_mask & ALL_JOINTS == ALL_JOINTS
                && s.stamp_s.is_finite()
                && s.theta_rad.iter().all(|v| is_joint_angle(*v));
            if ok {
                // A sample older than the one held is a re-delivery or a
                // reordering: keep the newer one.
                if self.teacher_stamp_s.is_none_or(|t| s.stamp_s >= t) {
                    self.theta_imu = s.theta_rad;
                    self.teacher_stamp_s = Some(s.stamp_s);
                }
            } else {
                self.rejected_teacher_samples += 1;
            }
        }
        let limit = self.params.teacher_stale_after_s;
        match self.teacher_stamp_s {
            None => true,
            Some(stamp) => {
                let age = now - stamp;
                age > limit || age < -limit
            }
        }
    }

    fn evaluate_fade(&mut self) {
        if self.fade_elapsed_s >= self.params.fade_s {
            self.gain = self.gain_to;
            self.w = self.w_to;
            self.gain_from = self.gain_to;
            self.w_from = self.w_to;
            self.blend = 1.0;
            return;
        }
        let s = raised_cosine(self.fade_elapsed_s / self.params.fade_s);
        self.gain = (self.gain_from + (self.gain_to - self.gain_from) * s).clamp(0.0, 1.0);
        for k in 0..N_SLOTS {
            self.w[k] = self.w_from[k] + (self.w_to[k] - self.w_from[k]) * s;
        }
        self.blend = s;
    }

    /// Starts a fade from the current output towards `self.target`.
    fn restart_fade(&mut self) {
        self.fade_elapsed_s = 0.0;
        self.blend = 0.0;
        self.gain_from = self.gain;
        self.w_from = self.w;
        let slot = match self.target {
            ReferenceSource::Transparent => {
                self.gain_to = 0.0;
                self.w_to = self.w_from;
                return;
            }
            ReferenceSource::Imu => SLOT_IMU,
            ReferenceSource::Playback => SLOT_PLAY,
        };
        self.gain_to = 1.0;
        self.w_to = unit_weights(slot);
        if self.gain == 0.0 {
            // Nothing is rendered yet: the gain ramp alone makes it bumpless.
            self.w = self.w_to;
            self.w_from = self.w_to;
        }
    }

    /// Moves `slot`'s share of θ_des into the held snapshot (at its current
    /// value), so `slot` may jump without moving θ_des. Returns whether
    /// anything moved: the caller must then restart the fade.
    fn hold_slot(&mut self, slot: usize) -> bool {
        let moved = self.w[slot];
        if moved <= 0.0 {
            return false;
        }
        let kept = self.w[SLOT_HELD];
        let total = kept + moved;
        let source = if slot == SLOT_IMU {
            self.theta_imu
        } else {
            self.theta_play
        };
        for (h, s) in self.theta_held.iter_mut().zip(source) {
            *h = (kept * *h + moved * s) / total;
        }
        self.w[SLOT_HELD] = total;
        self.w[slot] = 0.0;
        true
    }

    fn render(&self) -> JointArray {
        let mut out = [0.0; N_JOINTS];
        for (j, o) in out.iter_mut().enumerate() {
            *o = self.w[SLOT_IMU] * self.theta_imu[j]
                + self.w[SLOT_PLAY] * self.theta_play[j]
                + self.w[SLOT_HELD] * self.theta_held[j];
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::DT_CONTROL_S;
    use proptest::prelude::*;

    const DT: f64 = DT_CONTROL_S;
    const EPS: f64 = 1e-12;

    fn constant_teacher(theta: JointArray, stride_s: f64) -> VirtualTeacher {
        let mut cycle = [[0.0; CYCLE_POINTS]; N_JOINTS];
        for (row, v) in cycle.iter_mut().zip(theta) {
            *row = [v; CYCLE_POINTS];
        }
        VirtualTeacher::new(cycle, stride_s).unwrap()
    }

    /// Joint j rises linearly by `slope` rad per point, open at the wrap.
    fn ramp_teacher(slope: f64) -> VirtualTeacher {
        let mut cycle = [[0.0; CYCLE_POINTS]; N_JOINTS];
        for (j, row) in cycle.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v = 0.1 * j as f64 + slope * k as f64;
            }
        }
        VirtualTeacher::new(cycle, 2.0).unwrap()
    }

    /// One sine period over the cycle plus a drift that leaves the table open
    /// by `WAVY_GAP` rad at the wrap. Stride 2 s.
    fn wavy_teacher() -> VirtualTeacher {
        let mut cycle = [[0.0; CYCLE_POINTS]; N_JOINTS];
        for (j, row) in cycle.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v = 0.1 * j as f64
                    + (2.0 * PI * k as f64 / 100.0).sin()
                    + WAVY_GAP * k as f64 / 100.0;
            }
        }
        VirtualTeacher::new(cycle, 2.0).unwrap()
    }
    const WAVY_GAP: f64 = 0.3;
    /// Largest change of the closure-corrected wavy curve in one 10 ms step:
    /// 0.005 cycle per step times the sine's slope 2π rad per cycle (the
    /// drift is removed exactly by the correction).
    const WAVY_PER_STEP: f64 = 2.0 * PI * 0.005 + 1e-9;

    fn teacher_at(theta: JointArray, stamp_s: f64) -> Option<TeacherSample> {
        Some(TeacherSample {
            theta_rad: theta,
            stamp_s,
            valid_mask: ALL_JOINTS,
        })
    }

    fn input(now_s: f64, theta_act: JointArray, teacher: Option<TeacherSample>) -> SelectorInput {
        SelectorInput {
            now_s,
            theta_act_rad: theta_act,
            teacher,
        }
    }

    fn max_abs_diff(a: &JointArray, b: &JointArray) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    /// Bound of one step of a fade whose total change is `span`.
    fn step_bound(span: f64, fade_s: f64) -> f64 {
        RAMP_MAX_SLOPE * DT / fade_s * span + EPS
    }

    const ACT: JointArray = [0.05, 0.1, -0.05, 0.02, 0.12, 0.0];
    const IMU_THETA: JointArray = [0.4, 0.6, 0.1, -0.2, 0.3, -0.1];
    const PLAY_THETA: JointArray = [-0.1, 0.2, -0.2, 0.3, 0.9, 0.15];

    /// Steps `n` cycles with a fresh constant IMU teacher; returns outputs.
    struct Rig {
        sel: Selector,
        t: f64,
    }

    impl Rig {
        fn new() -> Rig {
            let sel = Selector::new(
                SelectorParams::default(),
                Some(constant_teacher(PLAY_THETA, 2.0)),
            )
            .unwrap();
            Rig { sel, t: 0.0 }
        }
        fn step(&mut self, teacher: Option<TeacherSample>) -> SelectorOutput {
            let out = self.sel.step(&input(self.t, ACT, teacher));
            self.t += DT;
            out
        }
        fn fresh(&mut self) -> SelectorOutput {
            let t = self.t;
            self.step(teacher_at(IMU_THETA, t))
        }
        fn run_fresh(&mut self, n: usize) -> Vec<SelectorOutput> {
            (0..n).map(|_| self.fresh()).collect()
        }
    }

    fn assert_bumpless(outs: &[SelectorOutput], theta_span: f64, fade_s: f64) {
        for pair in outs.windows(2) {
            let dg = (pair[1].gain - pair[0].gain).abs();
            assert!(dg <= step_bound(1.0, fade_s), "gain step {dg}");
            let dth = max_abs_diff(&pair[1].theta_des_rad, &pair[0].theta_des_rad);
            assert!(dth <= step_bound(theta_span, fade_s), "theta step {dth}");
        }
    }

    #[test]
    fn raised_cosine_ends_and_max_slope() {
        assert_eq!(raised_cosine(0.0), 0.0);
        assert_eq!(raised_cosine(1.0), 1.0);
        assert!((raised_cosine(0.5) - 0.5).abs() < EPS);
        let n = 10_000;
        let max_step = (0..n)
            .map(|i| raised_cosine((i + 1) as f64 / n as f64) - raised_cosine(i as f64 / n as f64))
            .fold(0.0, f64::max);
        assert!(max_step <= RAMP_MAX_SLOPE / n as f64 + EPS);
        assert!(max_step > 0.99 * RAMP_MAX_SLOPE / n as f64);
        assert_eq!(raised_cosine(f64::NAN), 0.0);
    }

    #[test]
    fn params_validation_names_the_field() {
        assert!(SelectorParams::default().validate().is_ok());
        let bad = [
            SelectorParams {
                fade_s: 0.0,
                ..Default::default()
            },
            SelectorParams {
                fade_s: f64::NAN,
                ..Default::default()
            },
            SelectorParams {
                teacher_stale_after_s: 0.0,
                ..Default::default()
            },
            SelectorParams {
                teacher_stale_after_s: f64::INFINITY,
                ..Default::default()
            },
            SelectorParams {
                teacher_recover_after_s: -0.1,
                ..Default::default()
            },
        ];
        let names = [
            "fade_s",
            "fade_s",
            "teacher_stale_after_s",
            "teacher_stale_after_s",
            "teacher_recover_after_s",
        ];
        for (p, name) in bad.iter().zip(names) {
            let err = p.validate().unwrap_err();
            assert!(err.to_string().contains(name), "{err}");
            assert!(Selector::new(*p, None).is_err());
        }
        let mut sel = Selector::new(SelectorParams::default(), None).unwrap();
        assert!(sel.set_params(bad[0]).is_err());
        assert_eq!(*sel.params(), SelectorParams::default());
    }

    #[test]
    fn virtual_teacher_validation() {
        let ok = [[0.0; CYCLE_POINTS]; N_JOINTS];
        assert!(matches!(
            VirtualTeacher::new(ok, 0.2),
            Err(SelectorError::StrideOutOfRange(_))
        ));
        assert!(VirtualTeacher::new(ok, f64::NAN).is_err());
        let mut bad = ok;
        bad[4][37] = f64::NAN;
        assert_eq!(
            VirtualTeacher::new(bad, 2.0),
            Err(SelectorError::BadCyclePoint {
                joint: 4,
                point: 37
            })
        );
        bad[4][37] = 0.0;
        bad[0][3] = 30.0; // degrees
        assert_eq!(
            VirtualTeacher::new(bad, 2.0),
            Err(SelectorError::BadCyclePoint { joint: 0, point: 3 })
        );
        let vt = VirtualTeacher::new(ok, 2.0).unwrap();
        assert!(vt.clone().with_left_phase_offset(f64::NAN).is_err());
        assert_eq!(
            vt.with_left_phase_offset(1.25).unwrap().left_phase_offset(),
            0.25
        );
    }

    #[test]
    fn closed_table_reproduces_points_and_interpolates() {
        let mut cycle = [[0.0; CYCLE_POINTS]; N_JOINTS];
        for (j, row) in cycle.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v = 0.2 * (j as f64 + 1.0) * (2.0 * PI * k as f64 / 100.0).sin();
            }
        }
        let vt = VirtualTeacher::new(cycle, 1.5).unwrap();
        for k in [0usize, 13, 50, 99] {
            let s = vt.sample(k as f64 / 100.0);
            for j in 0..N_JOINTS {
                assert!((s[j] - cycle[j][k]).abs() < 1e-12);
            }
        }
        let mid = vt.sample(0.135);
        for j in 0..N_JOINTS {
            assert!((mid[j] - 0.5 * (cycle[j][13] + cycle[j][14])).abs() < 1e-12);
        }
        // Phases outside 0..1 wrap.
        assert_eq!(vt.sample(1.135), vt.sample(0.135));
        assert_eq!(vt.sample(-0.865), vt.sample(0.135));
    }

    #[test]
    fn open_table_is_continuous_across_the_wrap() {
        let slope = 0.01; // 1 rad over the cycle: a large closure gap
        let vt = ramp_teacher(slope);
        let eps = 1e-9;
        let before = vt.sample(1.0 - eps);
        let after = vt.sample(0.0);
        for j in 0..N_JOINTS {
            let mean = 0.5 * (vt.cycle_rad()[j][0] + vt.cycle_rad()[j][100]);
            assert!((after[j] - mean).abs() < 1e-12);
            assert!(
                (before[j] - after[j]).abs() < 1e-6,
                "joint {j} jumps at the wrap"
            );
        }
        // No recorded point moves by more than half the gap.
        for k in 0..CYCLE_POINTS {
            let s = vt.sample(k as f64 / 100.0);
            for (sj, row) in s.iter().zip(vt.cycle_rad()) {
                assert!((sj - row[k]).abs() <= 0.5 * slope * 100.0 + 1e-12);
            }
        }
    }

    #[test]
    fn left_joints_sampled_half_a_cycle_later() {
        let mut cycle = [[0.0; CYCLE_POINTS]; N_JOINTS];
        for row in cycle.iter_mut() {
            for (k, v) in row.iter_mut().enumerate() {
                *v = (2.0 * PI * k as f64 / 100.0).cos();
            }
        }
        let vt = VirtualTeacher::new(cycle, 2.0)
            .unwrap()
            .with_left_phase_offset(0.5)
            .unwrap();
        for phase in [0.0, 0.2, 0.7] {
            let a = vt.sample(phase);
            let b = vt.sample(phase + 0.5);
            for k in 0..3 {
                assert!((a[3 + k] - b[k]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn starts_transparent_with_zero_error() {
        let mut rig = Rig::new();
        for out in rig.run_fresh(30) {
            assert_eq!(out.gain, 0.0);
            assert_eq!(out.theta_des_rad, ACT);
            assert_eq!(out.active, ReferenceSource::Transparent);
        }
    }

    #[test]
    fn transparent_to_imu_ramps_gain_with_teacher_reference() {
        let mut rig = Rig::new();
        rig.run_fresh(30); // teacher has been fresh longer than recover_after
        rig.sel.request(ReferenceSource::Imu).unwrap();
        let outs = rig.run_fresh(120);
        assert_eq!(outs[0].active, ReferenceSource::Imu);
        for (k, out) in outs.iter().enumerate() {
            assert_eq!(out.theta_des_rad, IMU_THETA, "step {k}");
        }
        let error_span = max_abs_diff(&IMU_THETA, &ACT);
        for pair in outs.windows(2) {
            assert!((pair[1].gain - pair[0].gain).abs() <= step_bound(1.0, 1.0));
            // Torque proxy gain·(θ_des − θ_act) is bounded the same way.
            let e = |o: &SelectorOutput| o.gain * max_abs_diff(&o.theta_des_rad, &ACT);
            assert!((e(&pair[1]) - e(&pair[0])).abs() <= step_bound(error_span, 1.0));
        }
        assert_eq!(outs.last().unwrap().gain, 1.0);
        assert_eq!(outs.last().unwrap().blend, 1.0);
        // Mid-fade the gain is neither 0 nor 1: it really is a ramp.
        assert!(outs[50].gain > 0.3 && outs[50].gain < 0.7);
    }

    #[test]
    fn to_transparent_holds_reference_then_gain_exactly_zero() {
        let mut rig = Rig::new();
        rig.run_fresh(30);
        rig.sel.request(ReferenceSource::Imu).unwrap();
        rig.run_fresh(120);
        rig.sel.request(ReferenceSource::Transparent).unwrap();
        let outs = rig.run_fresh(120);
        assert_bumpless(&outs[..100], 0.0, 1.0);
        for out in &outs[..100] {
            assert_eq!(out.theta_des_rad, IMU_THETA);
        }
        let last = outs.last().unwrap();
        assert_eq!(last.gain, 0.0);
        assert_eq!(last.theta_des_rad, ACT);
        assert_eq!(last.active, ReferenceSource::Transparent);
    }

    #[test]
    fn imu_to_playback_crossfades_within_bound() {
        let mut rig = Rig::new();
        rig.run_fresh(30);
        rig.sel.request(ReferenceSource::Imu).unwrap();
        rig.run_fresh(120);
        rig.sel.request(ReferenceSource::Playback).unwrap();
        let mut outs = vec![rig.fresh()];
        outs.extend(rig.run_fresh(120));
        let span = max_abs_diff(&IMU_THETA, &PLAY_THETA);
        assert_bumpless(&outs, span, 1.0);
        let max_step = outs
            .windows(2)
            .map(|p| max_abs_diff(&p[1].theta_des_rad, &p[0].theta_des_rad))
            .fold(0.0, f64::max);
        // Close to the bound: a raised cosine, not a slower or a stepped ramp.
        assert!(max_step > 0.95 * step_bound(span, 1.0));
        let last = outs.last().unwrap();
        assert!(max_abs_diff(&last.theta_des_rad, &PLAY_THETA) < 1e-12);
        assert_eq!(last.gain, 1.0);
        assert_eq!(last.active, ReferenceSource::Playback);
    }

    #[test]
    fn mid_fade_re_requests_do_not_jump() {
        let mut rig = Rig::new();
        rig.run_fresh(30);
        rig.sel.request(ReferenceSource::Imu).unwrap();
        let mut outs = rig.run_fresh(40); // gain mid-ramp
        rig.sel.request(ReferenceSource::Playback).unwrap();
        outs.extend(rig.run_fresh(45)); // crossfade mid-way
        rig.sel.request(ReferenceSource::Transparent).unwrap();
        outs.extend(rig.run_fresh(30)); // gain falling
        rig.sel.request(ReferenceSource::Imu).unwrap();
        outs.extend(rig.run_fresh(150));
        // θ_des may legitimately jump only while the gain is 0; from the
        // first nonzero gain on, both must stay within the fade bound.
        let first = outs.iter().position(|o| o.gain > 0.0).unwrap();
        let span = max_abs_diff(&IMU_THETA, &PLAY_THETA);
        assert_bumpless(&outs[first..], span, 1.0);
        let last = outs.last().unwrap();
        assert_eq!(last.gain, 1.0);
        assert!(max_abs_diff(&last.theta_des_rad, &IMU_THETA) < 1e-12);
    }

    #[test]
    fn playback_without_teacher_is_refused() {
        let mut sel = Selector::new(SelectorParams::default(), None).unwrap();
        let err = sel.request(ReferenceSource::Playback).unwrap_err();
        assert_eq!(err, SelectorError::NoVirtualTeacher);
        assert!(err.to_string().contains("virtual teacher"));
        assert_eq!(sel.requested(), ReferenceSource::Transparent);
    }

    fn stale_rig() -> Rig {
        let mut rig = Rig::new();
        rig.run_fresh(30);
        rig.sel.request(ReferenceSource::Imu).unwrap();
        let outs = rig.run_fresh(120);
        assert_eq!(outs.last().unwrap().gain, 1.0);
        rig
    }

    fn assert_fades_out_holding(outs: &[SelectorOutput], held: JointArray) {
        assert!(outs.iter().take(10).any(|o| o.teacher_stale));
        assert_eq!(outs.last().unwrap().active, ReferenceSource::Transparent);
        assert_eq!(outs.last().unwrap().source, ReferenceSource::Imu);
        assert_eq!(outs.last().unwrap().gain, 0.0);
        assert_eq!(outs.last().unwrap().theta_des_rad, ACT);
        assert_bumpless(&outs[..100], 0.0, 1.0);
        for out in outs.iter().filter(|o| o.gain > 0.0) {
            assert_eq!(out.theta_des_rad, held);
        }
    }

    #[test]
    fn stale_by_age() {
        let mut rig = stale_rig();
        let old = rig.t;
        let outs: Vec<_> = (0..130)
            .map(|_| rig.step(teacher_at(IMU_THETA, old)))
            .collect();
        // Stale once the age exceeds 0.05 s: not before the 5th step.
        let first_stale = outs.iter().position(|o| o.teacher_stale).unwrap();
        assert!((outs[first_stale].teacher_age_s - 0.05).abs() < DT + EPS);
        assert!(outs[first_stale].teacher_age_s > 0.05);
        assert!(!outs[first_stale - 1].teacher_stale);
        assert_fades_out_holding(&outs, IMU_THETA);
        assert_eq!(rig.sel.stale_events(), 1);
    }

    #[test]
    fn stale_by_missing_sample() {
        let mut rig = stale_rig();
        let outs: Vec<_> = (0..130).map(|_| rig.step(None)).collect();
        assert!(!outs[0].teacher_stale);
        assert_fades_out_holding(&outs, IMU_THETA);
        assert_eq!(rig.sel.stale_events(), 1);
    }

    #[test]
    fn never_received_teacher_keeps_imu_transparent() {
        let mut sel = Selector::new(SelectorParams::default(), None).unwrap();
        sel.request(ReferenceSource::Imu).unwrap();
        for k in 0..50 {
            let out = sel.step(&input(k as f64 * DT, ACT, None));
            assert!(out.teacher_stale);
            assert_eq!(out.gain, 0.0);
            assert_eq!(out.theta_des_rad, ACT);
            assert!((out.teacher_age_s - k as f64 * DT).abs() < 1e-9);
        }
    }

    #[test]
    fn stale_by_invalid_mask_and_nan() {
        for bad in 0..2 {
            let mut rig = stale_rig();
            let rejected_before = rig.sel.rejected_teacher_samples();
            let outs: Vec<_> = (0..130)
                .map(|_| {
                    let t = rig.t;
                    let mut s = teacher_at([1.0; N_JOINTS], t).unwrap();
                    if bad == 0 {
                        s.valid_mask = ALL_JOINTS & !(1 << 4); // left knee missing
                    } else {
                        s.theta_rad[2] = f64::NAN;
                    }
                    rig.step(Some(s))
                })
                .collect();
            // Refused samples are a gap: the last valid one is held until it
            // is older than teacher_stale_after_s (0.05 s), then stale.
            let first_stale = outs.iter().position(|o| o.teacher_stale).unwrap();
            assert!(outs[first_stale].teacher_age_s > 0.05);
            assert!(outs[first_stale].teacher_age_s < 0.05 + DT + EPS);
            assert!(!outs[first_stale - 1].teacher_stale);
            // The refused sample never becomes θ_des: the last valid one is held.
            assert_fades_out_holding(&outs, IMU_THETA);
            assert_eq!(rig.sel.rejected_teacher_samples() - rejected_before, 130);
            assert_eq!(rig.sel.stale_events(), 1);
        }
    }

    #[test]
    fn single_refused_samples_in_a_valid_stream_keep_the_coupling() {
        let mut rig = stale_rig();
        let rejected_before = rig.sel.rejected_teacher_samples();
        let outs: Vec<_> = (0..200)
            .map(|k| {
                let t = rig.t;
                let mut s = teacher_at(IMU_THETA, t).unwrap();
                if k % 3 == 0 {
                    s.valid_mask = ALL_JOINTS & !(1 << 2); // right ankle dropped
                }
                rig.step(Some(s))
            })
            .collect();
        assert!(outs.iter().all(|o| !o.teacher_stale && o.gain == 1.0));
        assert!(outs.iter().all(|o| o.theta_des_rad == IMU_THETA));
        assert_eq!(rig.sel.rejected_teacher_samples() - rejected_before, 67);
        assert_eq!(rig.sel.stale_events(), 0);
    }

    #[test]
    fn recovers_after_fresh_data_and_fades_in_bumplessly() {
        let mut rig = stale_rig();
        let stale: Vec<_> = (0..20).map(|_| rig.step(None)).collect(); // gain falling
        let moved: JointArray = [0.2, 0.9, 0.0, 0.1, 0.1, 0.2];
        // Keep the last stale output: the first fresh sample must not jump either.
        let mut outs = vec![*stale.last().unwrap()];
        for _ in 0..200 {
            let t = rig.t;
            outs.push(rig.step(teacher_at(moved, t)));
        }
        // Fresh data for less than recover_after: still fading out.
        let recovered = outs
            .iter()
            .position(|o| o.active == ReferenceSource::Imu)
            .unwrap();
        let fresh_time = (recovered - 1) as f64 * DT;
        assert!(
            (0.2 - EPS..0.2 + 2.0 * DT).contains(&fresh_time),
            "{fresh_time}"
        );
        assert!(outs[..recovered].windows(2).all(|p| p[1].gain <= p[0].gain));
        // The held angles fade into the moved teacher: no jump although the
        // gain never reached 0.
        assert!(outs[recovered].gain > 0.0);
        let span = max_abs_diff(&IMU_THETA, &moved);
        assert_bumpless(&outs, span, 1.0);
        let last = outs.last().unwrap();
        assert_eq!(last.gain, 1.0);
        assert!(max_abs_diff(&last.theta_des_rad, &moved) < 1e-12);
        assert_eq!(rig.sel.stale_events(), 1);
    }

    #[test]
    fn playback_phase_follows_time_not_step_count() {
        let mut sel = Selector::new(SelectorParams::default(), Some(ramp_teacher(0.001))).unwrap();
        sel.request(ReferenceSource::Playback).unwrap();
        let times = [10.0, 10.01, 10.03, 10.031, 10.5, 11.7, 12.9];
        for &t in &times {
            sel.step(&input(t, ACT, None));
            let expected = ((t - times[0]) / 2.0).fract();
            assert!((sel.playback_phase() - expected).abs() < 1e-9);
        }
        sel.align_playback_phase(0.25).unwrap();
        sel.step(&input(13.0, ACT, None));
        assert!((sel.playback_phase() - 0.25).abs() < 1e-12);
        sel.step(&input(13.2, ACT, None));
        assert!((sel.playback_phase() - 0.35).abs() < 1e-9);
        assert!(sel.align_playback_phase(f64::NAN).is_err());
    }

    #[test]
    fn playback_is_continuous_through_the_cycle_wrap() {
        let mut sel = Selector::new(SelectorParams::default(), Some(wavy_teacher())).unwrap();
        sel.request(ReferenceSource::Playback).unwrap();
        let mut prev = sel.step(&input(0.0, ACT, None));
        let mut wraps = 0;
        for k in 1..600 {
            let out = sel.step(&input(k as f64 * DT, ACT, None));
            let d = max_abs_diff(&out.theta_des_rad, &prev.theta_des_rad);
            // Without the closure correction the wrap would jump by WAVY_GAP.
            assert!(d <= WAVY_PER_STEP, "step {k}: {d}");
            if sel.playback_phase() < 0.004 {
                wraps += 1;
            }
            prev = out;
        }
        assert!(wraps >= 2);
    }

    #[test]
    fn realigning_phase_during_playback_is_bumpless() {
        let mut sel = Selector::new(SelectorParams::default(), Some(wavy_teacher())).unwrap();
        sel.request(ReferenceSource::Playback).unwrap();
        let mut outs = Vec::new();
        for k in 0..400 {
            if k == 150 {
                // Phase 0.75 (sine at −1) re-aligned to 0.25 (sine at +1).
                sel.align_playback_phase(0.25).unwrap();
            }
            outs.push(sel.step(&input(k as f64 * DT, ACT, None)));
        }
        assert!((sel.playback_phase() - (0.25 + 249.0 * 0.005)).rem_euclid(1.0) < 1e-9);
        // Held value and playback differ by at most the curve's range (2 rad).
        let span = 2.0;
        for p in outs[110..].windows(2) {
            let d = max_abs_diff(&p[1].theta_des_rad, &p[0].theta_des_rad);
            assert!(d <= step_bound(span, 1.0) + WAVY_PER_STEP, "{d}");
        }
        // It does reach the re-aligned playback.
        let vt = wavy_teacher();
        let last = outs.last().unwrap();
        assert!(max_abs_diff(&last.theta_des_rad, &vt.sample(sel.playback_phase())) < 1e-12);
    }

    #[test]
    fn non_finite_theta_act_is_replaced_and_counted() {
        let mut sel = Selector::new(SelectorParams::default(), None).unwrap();
        sel.step(&input(0.0, ACT, None));
        let mut bad = ACT;
        bad[1] = f64::NAN;
        bad[5] = f64::NEG_INFINITY;
        let out = sel.step(&input(DT, bad, None));
        assert_eq!(out.theta_des_rad, ACT);
        assert_eq!(sel.rejected_theta_act(), 2);
        let out = sel.step(&input(f64::NAN, ACT, None));
        assert_eq!(sel.rejected_time(), 1);
        assert!(out.teacher_age_s.is_finite());
        sel.step(&input(-5.0, ACT, None));
        assert_eq!(sel.rejected_time(), 2);
    }

    #[test]
    fn same_inputs_give_same_outputs() {
        let run = || {
            let mut rig = Rig::new();
            rig.sel.request(ReferenceSource::Imu).unwrap();
            let mut v = rig.run_fresh(80);
            rig.sel.request(ReferenceSource::Playback).unwrap();
            v.extend(rig.run_fresh(80));
            v
        };
        assert_eq!(run(), run());
    }

    #[derive(Debug, Clone)]
    enum Op {
        Step {
            dt: f64,
            act: JointArray,
            teacher: Option<(JointArray, f64, u8)>,
        },
        Request(u8),
        Align(f64),
    }

    fn any_f64() -> BoxedStrategy<f64> {
        prop_oneof![
            8 => -3.0..3.0f64,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
            1 => any::<f64>(),
        ]
        .boxed()
    }

    fn any_op() -> impl Strategy<Value = Op> {
        let arr = proptest::array::uniform6(any_f64());
        prop_oneof![
            10 => (
                prop_oneof![4 => 0.0..0.05f64, 1 => any_f64()],
                arr.clone(),
                proptest::option::of((arr, prop_oneof![3 => -0.1..0.1f64, 1 => any_f64()], any::<u8>())),
            )
                .prop_map(|(dt, act, teacher)| Op::Step { dt, act, teacher }),
            1 => (0u8..3).prop_map(Op::Request),
            1 => any_f64().prop_map(Op::Align),
        ]
    }

    proptest! {
        #[test]
        fn outputs_finite_and_gain_in_range(ops in proptest::collection::vec(any_op(), 1..300)) {
            let mut sel = Selector::new(SelectorParams::default(), Some(ramp_teacher(0.01))).unwrap();
            let mut t = 0.0;
            for op in ops {
                match op {
                    Op::Request(s) => sel.request(ReferenceSource::from_u8(s).unwrap()).unwrap(),
                    Op::Align(p) => { let _ = sel.align_playback_phase(p); }
                    Op::Step { dt, act, teacher } => {
                        let now = t + dt;
                        if now.is_finite() { t = now; }
                        let teacher = teacher.map(|(theta, age, mask)| TeacherSample {
                            theta_rad: theta, stamp_s: t - age, valid_mask: mask,
                        });
                        let out = sel.step(&input(now, act, teacher));
                        prop_assert!(out.theta_des_rad.iter().all(|v| v.is_finite()));
                        prop_assert!((0.0..=1.0).contains(&out.gain));
                        prop_assert!((0.0..=1.0).contains(&out.blend));
                        prop_assert!(out.teacher_age_s.is_finite());
                        if out.active == ReferenceSource::Transparent && out.blend == 1.0 {
                            prop_assert_eq!(out.gain, 0.0);
                        }
                    }
                }
            }
        }
    }
}
