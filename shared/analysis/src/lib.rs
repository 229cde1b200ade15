//! The paper's "Data Recording and Analysis" (Methods): the 100 Hz signals
//! of a session are segmented at the heel strikes of each leg, every step is
//! expressed over 101 points of gait cycle, and the results are measured on
//! the steps: transparency, effective stiffness, torque rate, teacher–student
//! correlation, asymmetry and foot clearance.
//!
//! Pure functions over a [`Recording`]; a signal the recording lacks makes the
//! metrics that need it absent (listed in [`Metrics::missing`]), never an
//! error. Joints are reported per kind (`hip`, `knee`, `ankle`), pooling the
//! steps of both legs, as the paper does; feet per leg (`left`, `right`).
use serde_json::{Value, json};
use tandem_contract::{JointArray, N_JOINTS};

/// A rendered torque this far from τ_des, Nm, counts as held back by the
/// guard (the device's torque resolution is 0.1 Nm).
pub const GUARD_TOLERANCE_NM: f64 = 1.0;

/// Points of a normalized gait cycle (0..100 %).
pub const CYCLE_POINTS: usize = 101;
/// Joint kinds as they appear in the outputs, index = `JointKind`.
pub const JOINT_NAMES: [&str; 3] = ["hip", "knee", "ankle"];
/// Legs as they appear in the outputs, index = `Leg` (right = 0, left = 1).
pub const LEG_NAMES: [&str; 2] = ["right", "left"];

/// Heel pressure (normalized) that marks a heel strike on its way up, and
/// the level it must fall below before the next one.
pub const HEEL_ON: f64 = 0.3;
pub const HEEL_OFF: f64 = 0.1;

/// Indices where `heel` rises through `on` after having been below `off`.
pub fn heel_strikes(heel: &[f64], on: f64, off: f64) -> Vec<usize> {
    let mut out = Vec::new();
    let mut armed = false;
    for (i, &p) in heel.iter().enumerate() {
        if p < off {
            armed = true;
        } else if armed && p > on {
            out.push(i);
            armed = false;
        }
    }
    out
}

/// Strides between consecutive strikes whose length is within 0.6..1.6 of
/// the median (a missed or doubled strike is not a stride).
pub fn strides(strikes: &[usize]) -> Vec<(usize, usize)> {
    let mut lens: Vec<usize> = strikes.windows(2).map(|w| w[1] - w[0]).collect();
    if lens.is_empty() {
        return Vec::new();
    }
    lens.sort_unstable();
    let median = lens[lens.len() / 2] as f64;
    strikes
        .windows(2)
        .filter(|w| {
            let l = (w[1] - w[0]) as f64;
            l >= 0.6 * median && l <= 1.6 * median
        })
        .map(|w| (w[0], w[1]))
        .collect()
}

/// `signal[a..=b]` resampled to 101 points of gait cycle (linear).
pub fn normalize(signal: &[f64], a: usize, b: usize) -> [f64; CYCLE_POINTS] {
    let mut out = [0.0; CYCLE_POINTS];
    let span = (b - a) as f64;
    for (k, o) in out.iter_mut().enumerate() {
        let x = a as f64 + span * k as f64 / (CYCLE_POINTS - 1) as f64;
        let i = (x.floor() as usize).min(b.saturating_sub(1)).max(a);
        let f = x - i as f64;
        *o = signal[i] * (1.0 - f) + signal[(i + 1).min(b)] * f;
    }
    out
}

pub use tandem_record::Recording;

/// How to analyse.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    /// Body mass of the student, kg, for the Nm/kg metrics.
    pub body_mass_kg: f64,
    /// Seconds at the start left out (standing, engaging, settling), s.
    pub skip_s: f64,
    /// The student's leg in the exoskeleton, for the foot clearance.
    pub student_leg: LegGeometry,
    /// The teacher's leg, for the teacher's foot clearance.
    pub teacher_leg: LegGeometry,
}

/// A leg in the sagittal plane for forward kinematics, m. The hip angle
/// is the thigh's angle from the downward vertical (trunk assumed
/// vertical), positive forward; knee flexion turns the shank back; ankle
/// dorsiflexion turns the toe up. At zero angles the leg stands straight
/// with the foot flat.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegGeometry {
    /// Hip to knee, m.
    pub thigh_m: f64,
    /// Knee to ankle, m.
    pub shank_m: f64,
    /// Heel to toe along the sole, m.
    pub foot_m: f64,
    /// Ankle axis above the sole, m.
    pub ankle_height_m: f64,
    /// Heel behind the ankle along the sole, m.
    pub heel_back_m: f64,
}

impl LegGeometry {
    /// Winter's anthropometric fractions of body height (thigh 0.245,
    /// shank 0.246, foot 0.152, ankle height 0.039; heel a quarter of the
    /// foot behind the ankle), with the thigh and shank replaced by
    /// `links` (the exoskeleton's fitted link lengths) when given.
    pub fn from_height(height_m: f64, links: Option<(f64, f64)>) -> LegGeometry {
        let (thigh_m, shank_m) = links.unwrap_or((0.245 * height_m, 0.246 * height_m));
        let foot_m = 0.152 * height_m;
        LegGeometry {
            thigh_m,
            shank_m,
            foot_m,
            ankle_height_m: 0.039 * height_m,
            heel_back_m: 0.25 * foot_m,
        }
    }

    /// Height of the lowest sole point (heel or toe) relative to the hip,
    /// m (negative, below the hip), for `[hip, knee, ankle]` angles, rad.
    pub fn sole_low_z(&self, q: [f64; 3]) -> f64 {
        let phi_t = q[0];
        let phi_s = q[0] - q[1];
        let psi = phi_s + q[2];
        let ankle_z = -self.thigh_m * phi_t.cos() - self.shank_m * phi_s.cos();
        // A point `along` the sole (forward of the ankle) and
        // `ankle_height` below the ankle axis, in the foot's frame.
        let z = |along: f64| ankle_z + along * psi.sin() - self.ankle_height_m * psi.cos();
        z(-self.heel_back_m).min(z(self.foot_m - self.heel_back_m))
    }

    /// Height of each foot's lowest sole point above the ground, m,
    /// `[right, left]`, for a joint array (contract order): the ground is
    /// the lower of the two feet (the one in stance), so the pelvis' drop
    /// between double and single stance does not count as clearance.
    pub fn foot_heights(&self, theta: &JointArray) -> [f64; 2] {
        let z = [0, 1]
            .map(|leg| self.sole_low_z([theta[3 * leg], theta[3 * leg + 1], theta[3 * leg + 2]]));
        let ground = z[0].min(z[1]);
        [z[0] - ground, z[1] - ground]
    }
}

/// Mean and sample standard deviation of `n` values.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MeanSd {
    pub mean: f64,
    pub sd: f64,
    pub n: usize,
}

impl MeanSd {
    pub fn of(v: &[f64]) -> MeanSd {
        let n = v.len();
        if n == 0 {
            return MeanSd {
                mean: f64::NAN,
                sd: f64::NAN,
                n,
            };
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let sd = if n > 1 {
            (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        MeanSd { mean, sd, n }
    }

    fn json(&self) -> Value {
        json!({"mean": finite(self.mean), "sd": finite(self.sd), "n": self.n})
    }
}

fn finite(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

/// Mean ± SD of a signal over normalized steps.
#[derive(Debug, Clone, PartialEq)]
pub struct Cycle {
    pub mean: [f64; CYCLE_POINTS],
    pub sd: [f64; CYCLE_POINTS],
    pub steps: usize,
}

/// Mean ± SD over 101 points of the steps `(a, b)` of one signal.
pub fn cycle(signal: &[f64], steps: &[(usize, usize)]) -> Option<Cycle> {
    if steps.is_empty() {
        return None;
    }
    let norm: Vec<[f64; CYCLE_POINTS]> = steps
        .iter()
        .map(|&(a, b)| normalize(signal, a, b))
        .collect();
    let mut mean = [0.0; CYCLE_POINTS];
    let mut sd = [0.0; CYCLE_POINTS];
    for k in 0..CYCLE_POINTS {
        let col: Vec<f64> = norm.iter().map(|n| n[k]).collect();
        let m = MeanSd::of(&col);
        mean[k] = m.mean;
        sd[k] = m.sd;
    }
    Some(Cycle {
        mean,
        sd,
        steps: steps.len(),
    })
}

/// Steps of both legs, `[right, left]`, as sample index pairs (heel strike
/// to next heel strike of the same leg).
pub type LegSteps = [Vec<(usize, usize)>; 2];

/// Student steps from the heel pressure (rising through `HEEL_ON` after
/// falling below `HEEL_OFF`), starting at sample `first`.
pub fn student_steps(heel: &[[f64; 2]], first: usize) -> LegSteps {
    let per_leg = |leg: usize| {
        let p: Vec<f64> = heel.iter().skip(first).map(|h| h[leg]).collect();
        let s: Vec<usize> = heel_strikes(&p, HEEL_ON, HEEL_OFF)
            .into_iter()
            .map(|i| i + first)
            .collect();
        strides(&s)
    };
    [per_leg(0), per_leg(1)]
}

/// Teacher steps from the foot IMU's heel-strike flags, from sample `first`.
pub fn teacher_steps(flags: &[u8], first: usize) -> LegSteps {
    let per_leg = |leg: usize| {
        let s: Vec<usize> = flags
            .iter()
            .enumerate()
            .skip(first)
            .filter(|(_, f)| *f & (1 << leg) != 0)
            .map(|(i, _)| i)
            .collect();
        strides(&s)
    };
    [per_leg(0), per_leg(1)]
}

/// Half-width of the window in which a teacher heel strike must be the
/// foot's most forward point, s: shorter than half the shortest stride the
/// simulator walks (≈1 s at 3 km/h).
pub const KINEMATIC_STRIKE_WINDOW_S: f64 = 0.3;

/// Teacher steps from the joint angles when the recording has no
/// heel-strike flags (the running pipeline): a heel strike is where the
/// ankle is farthest forward of the hip (Zeni, Richards & Higginson 2008,
/// with the hip standing in for the sacrum and the trunk vertical), a
/// sample that is the maximum of the `window` samples either side and
/// ahead of the hip. From sample `first`.
pub fn kinematic_teacher_steps(
    theta: &[JointArray],
    g: &LegGeometry,
    window: usize,
    first: usize,
) -> LegSteps {
    let per_leg = |leg: usize| {
        let x: Vec<f64> = theta
            .iter()
            .map(|a| {
                let (h, k) = (a[3 * leg], a[3 * leg + 1]);
                g.thigh_m * h.sin() + g.shank_m * (h - k).sin()
            })
            .collect();
        let w = window.max(1);
        let strikes: Vec<usize> = (first.max(w)..x.len().saturating_sub(w))
            .filter(|&i| {
                x[i] > 0.0
                    && x[i - w..i].iter().all(|&v| v < x[i])
                    && x[i + 1..=i + w].iter().all(|&v| v <= x[i])
            })
            .collect();
        strides(&strikes)
    };
    [per_leg(0), per_leg(1)]
}

/// Slope of the least-squares line y = a + b·x; None for fewer than two
/// points or no spread in x.
pub fn ls_slope(x: &[f64], y: &[f64]) -> Option<f64> {
    let n = x.len().min(y.len());
    if n < 2 {
        return None;
    }
    let mx = x[..n].iter().sum::<f64>() / n as f64;
    let my = y[..n].iter().sum::<f64>() / n as f64;
    let sxy: f64 = (0..n).map(|i| (x[i] - mx) * (y[i] - my)).sum();
    let sxx: f64 = (0..n).map(|i| (x[i] - mx).powi(2)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

/// Pearson correlation; None for fewer than two points or a constant side.
pub fn pearson(x: &[f64], y: &[f64]) -> Option<f64> {
    let n = x.len().min(y.len());
    if n < 2 {
        return None;
    }
    let mx = x[..n].iter().sum::<f64>() / n as f64;
    let my = y[..n].iter().sum::<f64>() / n as f64;
    let sxy: f64 = (0..n).map(|i| (x[i] - mx) * (y[i] - my)).sum();
    let sxx: f64 = (0..n).map(|i| (x[i] - mx).powi(2)).sum();
    let syy: f64 = (0..n).map(|i| (y[i] - my).powi(2)).sum();
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

fn joint(v: &[JointArray], j: usize) -> Vec<f64> {
    v.iter().map(|a| a[j]).collect()
}

/// Foot clearance of one leg: the maximum height of every step, from the
/// forward kinematics of the recorded joint angles ([`LegGeometry`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Clearance {
    pub per_step: MeanSd,
    pub max_m: f64,
    /// (start time s, max height m, an obstacle step) per step.
    pub steps: Vec<(f64, f64, bool)>,
    /// Steps during which the teacher stepped over an obstacle.
    pub obstacle: MeanSd,
    pub normal: MeanSd,
}

/// Everything [`analyze`] finds; `None` where the signals were missing or
/// no complete step was found.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Metrics {
    /// Complete steps [right, left].
    pub student_steps: [usize; 2],
    pub teacher_steps: [usize; 2],
    /// Mean |interaction torque| per step, Nm/kg, per joint kind.
    pub transparency: Option<[MeanSd; 3]>,
    /// τ_des against θ_e, Nm/rad, per joint kind.
    pub effective_stiffness_nm_per_rad: Option<[f64; 3]>,
    /// Peak |dτ_des/dt| of the mean gait cycle, Nm/(kg·s), per joint kind.
    pub max_torque_rate_nm_per_kg_s: Option<[f64; 3]>,
    /// Peak |τ_des| of the mean gait cycle, Nm/kg (to compare torque rates
    /// at equal peak torque).
    pub peak_torque_nm_per_kg: Option<[f64; 3]>,
    /// Per-step Pearson r of teacher against student angle, per joint kind.
    pub correlation: Option<[MeanSd; 3]>,
    /// Left − right peak flexion of the mean cycle, deg, per joint kind.
    pub asymmetry_teacher_deg: Option<[f64; 3]>,
    pub asymmetry_student_deg: Option<[f64; 3]>,
    /// [right, left].
    pub clearance_teacher: Option<[Clearance; 2]>,
    pub clearance_student: Option<[Clearance; 2]>,
    /// The same from the recording's own foot-height channels when it has
    /// them (the simulator's truth): a check on the forward kinematics.
    pub clearance_teacher_recorded: Option<[Clearance; 2]>,
    pub clearance_student_recorded: Option<[Clearance; 2]>,
    /// Share of step samples, 0..1, per joint kind, in which the rendered
    /// interaction torque differed from τ_des by more than
    /// [`GUARD_TOLERANCE_NM`] (wecc's rate or magnitude guard, or a gain
    /// ramp, held it back).
    pub guard_limited_fraction: Option<[f64; 3]>,
    /// Stride time, s, over the complete steps of both legs.
    pub student_stride_s: Option<MeanSd>,
    pub teacher_stride_s: Option<MeanSd>,
    /// Mean ± SD cycles, per joint (contract order): student angle, teacher
    /// angle, interaction torque (Nm/kg), τ_des and θ_e.
    pub cycles_student_rad: Option<Vec<Cycle>>,
    pub cycles_teacher_rad: Option<Vec<Cycle>>,
    pub cycles_interaction_nm_per_kg: Option<Vec<Cycle>>,
    pub cycles_tau_des_nm: Option<Vec<Cycle>>,
    pub cycles_theta_e_rad: Option<Vec<Cycle>>,
    /// One line per metric that could not be computed: what is missing.
    pub missing: Vec<String>,
}

impl Metrics {
    /// True when at least one metric was computed.
    pub fn any(&self) -> bool {
        self.transparency.is_some()
            || self.effective_stiffness_nm_per_rad.is_some()
            || self.max_torque_rate_nm_per_kg_s.is_some()
            || self.correlation.is_some()
            || self.asymmetry_teacher_deg.is_some()
            || self.asymmetry_student_deg.is_some()
            || self.clearance_teacher.is_some()
            || self.clearance_student.is_some()
    }

    /// `metrics.json`: exactly the paper's metrics; a metric that could not be
    /// computed is `null`, and `missing` says why.
    pub fn to_json(&self) -> Value {
        let per_joint = |v: &[f64; 3]| json!({"hip": finite(v[0]), "knee": finite(v[1]), "ankle": finite(v[2])});
        let per_joint_msd = |v: &[MeanSd; 3]| json!({"hip": v[0].json(), "knee": v[1].json(), "ankle": v[2].json()});
        let clearance = |c: &[Clearance; 2]| {
            let leg = |c: &Clearance| {
                json!({
                    "mean": finite(c.per_step.mean), "sd": finite(c.per_step.sd),
                    "n": c.per_step.n, "max": finite(c.max_m),
                    "obstacle_steps": c.obstacle.json(), "normal_steps": c.normal.json(),
                })
            };
            json!({"left": leg(&c[1]), "right": leg(&c[0])})
        };
        json!({
            "steps": {
                "student": {"left": self.student_steps[1], "right": self.student_steps[0]},
                "teacher": {"left": self.teacher_steps[1], "right": self.teacher_steps[0]},
            },
            "transparency": self.transparency.as_ref().map(per_joint_msd),
            "effective_stiffness_nm_per_rad": self.effective_stiffness_nm_per_rad.as_ref().map(per_joint),
            "max_torque_rate_nm_per_kg_s": self.max_torque_rate_nm_per_kg_s.as_ref().map(per_joint),
            "correlation": self.correlation.as_ref().map(per_joint_msd),
            "asymmetry_deg": {
                "teacher": self.asymmetry_teacher_deg.as_ref().map(per_joint),
                "student": self.asymmetry_student_deg.as_ref().map(per_joint),
            },
            "foot_clearance_m": {
                "teacher": self.clearance_teacher.as_ref().map(clearance),
                "student": self.clearance_student.as_ref().map(clearance),
            },
            "missing": self.missing,
        })
    }
}

/// For each joint kind, the values of `f(leg, joint index, step)` over the
/// steps of both legs.
fn pooled(
    steps: &LegSteps,
    mut f: impl FnMut(usize, (usize, usize)) -> Option<f64>,
) -> [Vec<f64>; 3] {
    let mut out: [Vec<f64>; 3] = Default::default();
    for (leg, st) in steps.iter().enumerate() {
        for (kind, o) in out.iter_mut().enumerate() {
            for &s in st {
                if let Some(v) = f(leg * 3 + kind, s) {
                    o.push(v);
                }
            }
        }
    }
    out
}

fn cycles(signal: &[JointArray], steps: &LegSteps, scale: f64) -> Option<Vec<Cycle>> {
    let mut out = Vec::with_capacity(N_JOINTS);
    for j in 0..N_JOINTS {
        let s: Vec<f64> = signal.iter().map(|a| a[j] * scale).collect();
        out.push(cycle(&s, &steps[j / 3])?);
    }
    Some(out)
}

fn peak_flexion_asymmetry_deg(c: &[Cycle]) -> [f64; 3] {
    let peak = |j: usize| c[j].mean.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    // Left joints are 3..6, right 0..3 (contract order).
    [0, 1, 2].map(|k| (peak(3 + k) - peak(k)).to_degrees())
}

/// Whether every one of `signals` (name, present) is there; if not, notes
/// in `m.missing` which ones `what` lacks.
fn note_missing(m: &mut Metrics, what: &str, signals: &[(&str, bool)]) -> bool {
    let absent: Vec<&str> = signals.iter().filter(|s| !s.1).map(|s| s.0).collect();
    if absent.is_empty() {
        true
    } else {
        m.missing
            .push(format!("{what}: missing {}", absent.join(", ")));
        false
    }
}

/// The signal `(name, value)` that `what` needs, or `None` after noting
/// its absence in `m.missing`.
fn need<'a, T: ?Sized>(
    m: &mut Metrics,
    what: &str,
    signal: (&str, Option<&'a T>),
) -> Option<&'a T> {
    note_missing(m, what, &[(signal.0, signal.1.is_some())]);
    signal.1
}

/// Both signals `(name, value)` that `what` needs, or `None` after noting
/// in `m.missing` which ones are absent.
fn need_both<'a, A: ?Sized, B: ?Sized>(
    m: &mut Metrics,
    what: &str,
    a: (&str, Option<&'a A>),
    b: (&str, Option<&'a B>),
) -> Option<(&'a A, &'a B)> {
    if note_missing(m, what, &[(a.0, a.1.is_some()), (b.0, b.1.is_some())]) {
        Some((a.1?, b.1?))
    } else {
        None
    }
}

/// What one subject's own joint angles give; the student and the teacher
/// get the same treatment.
struct Gait {
    /// Mean joint-angle cycles, rad.
    cycles: Option<Vec<Cycle>>,
    /// Peak-flexion asymmetry left − right, deg.
    asymmetry_deg: Option<[f64; 3]>,
    /// Foot clearance modelled from the angles with the leg geometry.
    clearance: Option<[Clearance; 2]>,
    /// Foot clearance from the recorded foot heights, when there are any.
    clearance_recorded: Option<[Clearance; 2]>,
}

/// [`Gait`] of the subject `who` from `angles` (rad, contract order; named
/// `angles_name` in the notes), cut into `steps`; `foot_m` are the recorded
/// foot heights (m, `[right, left]`), `obstacle` the per-sample flags.
#[allow(clippy::too_many_arguments)]
fn gait(
    m: &mut Metrics,
    who: &str,
    angles_name: &str,
    angles: Option<&[JointArray]>,
    steps: &LegSteps,
    leg: &LegGeometry,
    foot_m: Option<&[[f64; 2]]>,
    t_s: &[f64],
    obstacle: Option<&[u8]>,
) -> Gait {
    let mut g = Gait {
        cycles: None,
        asymmetry_deg: None,
        clearance: None,
        clearance_recorded: None,
    };
    if let Some(a) = need(m, &format!("{who} asymmetry"), (angles_name, angles)) {
        g.cycles = cycles(a, steps, 1.0);
        g.asymmetry_deg = g.cycles.as_deref().map(peak_flexion_asymmetry_deg);
    }
    if let Some(a) = need(m, &format!("{who} foot clearance"), (angles_name, angles)) {
        let h: Vec<[f64; 2]> = a.iter().map(|a| leg.foot_heights(a)).collect();
        g.clearance = Some(clearance(&h, steps, t_s, obstacle));
        g.clearance_recorded = foot_m.map(|h| clearance(h, steps, t_s, obstacle));
    }
    g
}

fn clearance(
    height: &[[f64; 2]],
    steps: &LegSteps,
    t: &[f64],
    obstacle: Option<&[u8]>,
) -> [Clearance; 2] {
    [0, 1].map(|leg| {
        let mut c = Clearance::default();
        let (mut all, mut obs, mut normal) = (Vec::new(), Vec::new(), Vec::new());
        for &(a, b) in &steps[leg] {
            let m = height[a..=b]
                .iter()
                .map(|h| h[leg])
                .fold(f64::NEG_INFINITY, f64::max);
            all.push(m);
            // Most of the step within an obstacle stride: a step that only
            // touches one at its heel strike (the sample they share) is not
            // an obstacle step.
            let over =
                obstacle.is_some_and(|o| 2 * o[a..b].iter().filter(|&&x| x != 0).count() > b - a);
            c.steps.push((t[a], m, over));
            if over {
                obs.push(m);
            } else {
                normal.push(m);
            }
        }
        c.per_step = MeanSd::of(&all);
        c.max_m = all.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        c.obstacle = MeanSd::of(&obs);
        c.normal = MeanSd::of(&normal);
        c
    })
}

fn count(s: &LegSteps) -> [usize; 2] {
    [s[0].len(), s[1].len()]
}

fn no_steps(s: &LegSteps) -> bool {
    s[0].is_empty() && s[1].is_empty()
}

/// The analysis of one recording.
pub fn analyze(r: &Recording, p: &Params) -> Metrics {
    let mut m = Metrics::default();
    let n = r.t_s.len();
    let first = r
        .t_s
        .iter()
        .position(|&t| t >= r.t_s.first().copied().unwrap_or(0.0) + p.skip_s)
        .unwrap_or(n);
    let dt = if n > 1 {
        (r.t_s[n - 1] - r.t_s[0]) / (n - 1) as f64
    } else {
        0.01
    };
    let mass = p.body_mass_kg;

    let student = r.heel.as_ref().map(|h| student_steps(h, first));
    let window = (KINEMATIC_STRIKE_WINDOW_S / dt).round() as usize;
    let teacher = match (&r.teacher_heel_strike, &r.teacher_rad) {
        (Some(f), _) => Some(teacher_steps(f, first)),
        (None, Some(t)) => {
            m.missing.push(
                "teacher steps: no heel-strike flags in the recording; taken where the teacher's ankle is farthest forward of the hip (from the IMU angles)".into(),
            );
            Some(kinematic_teacher_steps(t, &p.teacher_leg, window, first))
        }
        (None, None) => None,
    };
    match &student {
        None => m.missing.push(
            "student steps: no heel pressure (channel `state`, field `heel_pressure`); transparency, stiffness, torque rate, correlation and student asymmetry/clearance need it".into(),
        ),
        Some(s) if no_steps(s) => m.missing.push(format!(
            "student steps: no complete step in {:.1} s after the first {} s (the heel pressure never rose through {HEEL_ON} twice)",
            n as f64 * dt, p.skip_s
        )),
        Some(s) => m.student_steps = count(s),
    }
    match &teacher {
        None => m.missing.push(
            "teacher steps: neither heel-strike flags (`teacher.heel_strike`) nor teacher angles (`teacher.theta_rad`); teacher asymmetry and clearance need one".into(),
        ),
        Some(s) if no_steps(s) => m.missing.push(format!(
            "teacher steps: no complete teacher step after the first {} s",
            p.skip_s
        )),
        Some(s) => m.teacher_steps = count(s),
    }
    let student = student.filter(|s| !no_steps(s));
    let teacher = teacher.filter(|s| !no_steps(s));
    let strides = |s: &LegSteps| {
        let v: Vec<f64> = s
            .iter()
            .flatten()
            .map(|&(a, b)| r.t_s[b] - r.t_s[a])
            .collect();
        MeanSd::of(&v)
    };
    m.student_stride_s = student.as_ref().map(strides);
    m.teacher_stride_s = teacher.as_ref().map(strides);

    if let Some(st) = &student {
        // Transparency: the interaction torque the strain gauges see.
        if let Some((tj, tg)) = need_both(
            &mut m,
            "transparency",
            (
                "joint torque (`state.tau_joint_nm`)",
                r.tau_joint_nm.as_deref(),
            ),
            (
                "gravity torque (`command.tau_gravity_nm`)",
                r.tau_gravity_nm.as_deref(),
            ),
        ) {
            let inter: Vec<JointArray> = tj
                .iter()
                .zip(tg)
                .map(|(a, g)| std::array::from_fn(|j| a[j] - g[j]))
                .collect();
            let per = pooled(st, |j, (a, b)| {
                let s: f64 = inter[a..=b].iter().map(|x| x[j].abs()).sum();
                Some(s / (b - a + 1) as f64 / mass)
            });
            m.transparency = Some(per.map(|v| MeanSd::of(&v)));
            m.cycles_interaction_nm_per_kg = cycles(&inter, st, 1.0 / mass);
        }
        if let Some((td, te)) = need_both(
            &mut m,
            "effective stiffness and torque rate",
            ("τ_des (`torque.tau_des_nm`)", r.tau_des_nm.as_deref()),
            ("θ_e (`torque.theta_e_rad`)", r.theta_e_rad.as_deref()),
        ) {
            let mut k = [f64::NAN; 3];
            for (kind, kv) in k.iter_mut().enumerate() {
                let (mut x, mut y) = (Vec::new(), Vec::new());
                for (leg, steps) in st.iter().enumerate() {
                    let j = leg * 3 + kind;
                    for &(a, b) in steps {
                        x.extend(te[a..=b].iter().map(|v| v[j]));
                        y.extend(td[a..=b].iter().map(|v| v[j]));
                    }
                }
                *kv = ls_slope(&x, &y).unwrap_or(f64::NAN);
            }
            m.effective_stiffness_nm_per_rad = Some(k);
            if let Some(ti) = &r.tau_interaction_nm {
                let per = pooled(st, |j, (a, b)| {
                    let n = (a..=b)
                        .filter(|&i| (ti[i][j] - td[i][j]).abs() > GUARD_TOLERANCE_NM)
                        .count();
                    Some(n as f64 / (b - a + 1) as f64)
                });
                m.guard_limited_fraction = Some(per.map(|v| MeanSd::of(&v).mean));
            }
            m.cycles_tau_des_nm = cycles(td, st, 1.0);
            m.cycles_theta_e_rad = cycles(te, st, 1.0);
            if let Some(c) = &m.cycles_tau_des_nm {
                // Rate and peak of the mean cycle: one step's time base is
                // its own stride, so use the mean stride of that leg.
                let stride_s = |leg: usize| {
                    st[leg]
                        .iter()
                        .map(|&(a, b)| (b - a) as f64 * dt)
                        .sum::<f64>()
                        / st[leg].len().max(1) as f64
                };
                let mut rate = [0.0f64; 3];
                let mut peak = [0.0f64; 3];
                for j in 0..N_JOINTS {
                    if st[j / 3].is_empty() {
                        continue;
                    }
                    let h = stride_s(j / 3) / (CYCLE_POINTS - 1) as f64;
                    let mc = &c[j].mean;
                    let r = mc
                        .windows(2)
                        .map(|w| (w[1] - w[0]).abs() / h)
                        .fold(0.0, f64::max);
                    let pk = mc.iter().map(|v| v.abs()).fold(0.0, f64::max);
                    rate[j % 3] = rate[j % 3].max(r / mass);
                    peak[j % 3] = peak[j % 3].max(pk / mass);
                }
                m.max_torque_rate_nm_per_kg_s = Some(rate);
                m.peak_torque_nm_per_kg = Some(peak);
            }
        }
        if let Some((s, t)) = need_both(
            &mut m,
            "correlation",
            (
                "student angles (`state.theta_rad`)",
                r.theta_act_rad.as_deref(),
            ),
            (
                "teacher angles (`teacher.theta_rad`)",
                r.teacher_rad.as_deref(),
            ),
        ) {
            let per = pooled(st, |j, (a, b)| {
                pearson(&joint(&t[a..=b], j), &joint(&s[a..=b], j))
            });
            m.correlation = Some(per.map(|v| MeanSd::of(&v)));
        }
        let g = gait(
            &mut m,
            "student",
            "student angles (`state.theta_rad`)",
            r.theta_act_rad.as_deref(),
            st,
            &p.student_leg,
            r.student_foot_m.as_deref(),
            &r.t_s,
            r.teacher_obstacle.as_deref(),
        );
        m.cycles_student_rad = g.cycles;
        m.asymmetry_student_deg = g.asymmetry_deg;
        m.clearance_student = g.clearance;
        m.clearance_student_recorded = g.clearance_recorded;
    }
    if let Some(tt) = &teacher {
        let g = gait(
            &mut m,
            "teacher",
            "teacher angles (`teacher.theta_rad`)",
            r.teacher_rad.as_deref(),
            tt,
            &p.teacher_leg,
            r.teacher_foot_m.as_deref(),
            &r.t_s,
            r.teacher_obstacle.as_deref(),
        );
        m.cycles_teacher_rad = g.cycles;
        m.asymmetry_teacher_deg = g.asymmetry_deg;
        m.clearance_teacher = g.clearance;
        m.clearance_teacher_recorded = g.clearance_recorded;
    }
    m
}

/// `report.md` for one recording.
pub fn report_md(title: &str, m: &Metrics, p: &Params) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let f = |x: f64, d: usize| {
        if x.is_finite() {
            format!("{x:.d$}")
        } else {
            "–".into()
        }
    };
    let _ = writeln!(s, "# {title}\n");
    let _ = writeln!(
        s,
        "Body mass {} kg; first {} s left out. Complete steps: student R {} / L {}, teacher R {} / L {}.\n",
        p.body_mass_kg,
        p.skip_s,
        m.student_steps[0],
        m.student_steps[1],
        m.teacher_steps[0],
        m.teacher_steps[1]
    );
    let _ = writeln!(s, "| metric | hip | knee | ankle |\n|---|---|---|---|");
    let msd = |v: &Option<[MeanSd; 3]>, d: usize| match v {
        Some(v) => v
            .iter()
            .map(|x| format!("{} ± {}", f(x.mean, d), f(x.sd, d)))
            .collect::<Vec<_>>(),
        None => vec!["–".into(); 3],
    };
    let num = |v: &Option<[f64; 3]>, d: usize| match v {
        Some(v) => v.iter().map(|x| f(*x, d)).collect::<Vec<_>>(),
        None => vec!["–".into(); 3],
    };
    for (name, cells) in [
        (
            "mean \\|interaction torque\\|, Nm/kg",
            msd(&m.transparency, 3),
        ),
        (
            "effective stiffness, Nm/rad",
            num(&m.effective_stiffness_nm_per_rad, 1),
        ),
        (
            "max torque rate (mean cycle), Nm/(kg·s)",
            num(&m.max_torque_rate_nm_per_kg_s, 3),
        ),
        (
            "peak \\|τ_des\\| (mean cycle), Nm/kg",
            num(&m.peak_torque_nm_per_kg, 3),
        ),
        ("teacher–student correlation r", msd(&m.correlation, 2)),
        (
            "share of samples the wecc guard held τ back",
            num(&m.guard_limited_fraction, 3),
        ),
        (
            "asymmetry L−R peak flexion, teacher, deg",
            num(&m.asymmetry_teacher_deg, 1),
        ),
        (
            "asymmetry L−R peak flexion, student, deg",
            num(&m.asymmetry_student_deg, 1),
        ),
    ] {
        let _ = writeln!(s, "| {name} | {} | {} | {} |", cells[0], cells[1], cells[2]);
    }
    let stride = |x: &Option<MeanSd>| {
        x.map_or("–".to_string(), |x| {
            format!("{} ± {}", f(x.mean, 2), f(x.sd, 2))
        })
    };
    let _ = writeln!(
        s,
        "\nStride time, s: student {}, teacher {}.",
        stride(&m.student_stride_s),
        stride(&m.teacher_stride_s)
    );
    let _ = writeln!(
        s,
        "\nFoot clearance (per-step maximum height of the lowest sole point above the other foot's, from the joint angles, m):\n\n| who | leg | mean ± SD | max | obstacle steps | other steps |\n|---|---|---|---|---|---|"
    );
    for (who, c) in [
        ("teacher", &m.clearance_teacher),
        ("student", &m.clearance_student),
        (
            "teacher (recorded foot height)",
            &m.clearance_teacher_recorded,
        ),
        (
            "student (recorded foot height)",
            &m.clearance_student_recorded,
        ),
    ] {
        if let Some(c) = c {
            for leg in [1, 0] {
                let c = &c[leg];
                let _ = writeln!(
                    s,
                    "| {who} | {} | {} ± {} | {} | {} (n={}) | {} (n={}) |",
                    LEG_NAMES[leg],
                    f(c.per_step.mean, 3),
                    f(c.per_step.sd, 3),
                    f(c.max_m, 3),
                    f(c.obstacle.mean, 3),
                    c.obstacle.n,
                    f(c.normal.mean, 3),
                    c.normal.n
                );
            }
        }
    }
    if !m.missing.is_empty() {
        let _ = writeln!(s, "\nNot computed:\n");
        for x in &m.missing {
            let _ = writeln!(s, "- {x}");
        }
    }
    s
}

#[cfg(test)]
mod tests;
