//! Whole-body gravity model of the Exo-H3 (paper, Methods, "Whole Body
//! Control of Exoskeleton").
//!
//! The exoskeleton is a floating-base seven-link mechanism in the sagittal
//! plane: backpack/pelvis, two thighs, two shanks, two feet, six active
//! joints. Masses are lumped as in the paper: the thigh mass at the hip joint
//! and the shank mass at the knee joint (the actuators outweigh the links),
//! the backpack at its centre of mass above and in front of the hip axis, each
//! foot at its centre of mass forward of and below the ankle.
//!
//! # Conventions
//!
//! * Plane: x forward, z up, viewed from the subject's right, so a positive
//!   (counter-clockwise) rotation turns +x towards +z.
//! * A segment's absolute angle φ is measured from the downward vertical,
//!   positive when its distal end is forward: the segment points along
//!   `(sin φ, −cos φ)`. A positive φ is a counter-clockwise rotation.
//! * Trunk (pelvis/backpack) frame: rotated by φ_trunk from upright; a
//!   positive φ_trunk leans the trunk backwards (counter-clockwise).
//! * Hip flexion moves the knee forward: φ_thigh = φ_trunk + hip.
//! * Knee flexion moves the ankle back: φ_shank = φ_thigh − knee.
//! * The foot points forward (toe direction +x) at ankle 0 with the shank
//!   vertical; dorsiflexion lifts the toe: the foot's pitch above the
//!   horizontal is ψ_foot = φ_shank + ankle. With the foot flat (ψ_foot = 0)
//!   a forward-leaning shank (knee ahead of the ankle, φ_shank < 0) is
//!   dorsiflexion.
//! * Gravity torque τ_g\[j\] is the joint torque, Nm, the motor must add to
//!   hold the configuration statically, i.e. it cancels gravity; positive
//!   towards flexion/dorsiflexion, as everywhere in tandem.
//!
//! # Which joint carries what
//!
//! * A *swing* leg hangs from the trunk, assumed vertical (φ_trunk = 0, the
//!   same assumption as the IMU suit's hip angle). Each joint holds the links
//!   distal to it: the hip holds the knee mass and the foot, the knee holds
//!   the foot only (the shank mass sits on the knee axis), the ankle holds the
//!   foot. The thigh mass sits on the hip axis and loads no swing joint.
//! * A *stance* leg is referenced to the ground with its foot flat (heel/toe
//!   contact); the chain is walked from the foot upward and each joint holds
//!   everything proximal to it: the ankle holds this leg's knee and hip masses
//!   and all above, the knee holds this leg's hip mass and all above, the hip
//!   holds the backpack and, in single stance, the whole swing leg (its thigh
//!   mass at the hip, its knee mass and its foot). The trunk pitch follows
//!   from the stance leg: φ_trunk = knee − ankle − hip. The stance foot rests
//!   on the ground and loads no joint.
//! * The swing leg's own joint torques always use the vertical trunk, even in
//!   single stance: they then do not depend on the foot-flat assumption of the
//!   other leg, which is wrong at heel strike and toe-off. The stance leg sees
//!   the swing leg's masses where they hang from the stance-derived trunk.
//! * Double stance: the closed chain is statically indeterminate, so the
//!   backpack's weight is split by `right_share` (right leg carries
//!   `right_share`, left leg `1 − right_share`); each leg carries its own
//!   thigh and shank masses. Torques are linear in `right_share`, so a
//!   continuous share (from the foot pressures) gives continuous torques.
//! * No contact (exoskeleton lifted): both legs are swing legs.
//!
//! # Method
//!
//! τ = Σ_i J_iᵀ · m_i · (0, g) over the masses each chain supports, where J_i
//! is the 2×3 Jacobian of mass i's position with respect to the chain's three
//! joint angles. Every position is a sum of rigid offsets `R(α_k)·c_k` whose
//! angle α_k is affine in the joint angles (α_k = α_k0 + a_k·q), so
//! J_i = Σ_k R(α_k + π/2)·c_k · a_k, exact, with no numerical differentiation.

use core::f64::consts::FRAC_PI_2;

use nalgebra::{Matrix2, Matrix2x3, RowVector3, Vector2, Vector3};

use super::{Stance, WeccError};
use crate::{Joint, JointArray, JointKind, Leg, N_JOINTS};

/// Lumped-mass sagittal model of the Exo-H3 as fitted to one user.
///
/// Link lengths are measured on the fitted exoskeleton (paper: "link lengths
/// were measured after fitting the exoskeleton to the user's legs").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GravityModel {
    /// Hip axis to knee axis, m.
    pub thigh_length_m: f64,
    /// Knee axis to ankle axis, m.
    pub shank_length_m: f64,
    /// Backpack + pelvis frame (+ battery if fitted), kg.
    pub backpack_mass_kg: f64,
    /// Backpack centre of mass above the hip axis in the trunk frame, m
    /// (positive up when the trunk is upright).
    pub backpack_com_up_m: f64,
    /// Backpack centre of mass forward of the hip axis in the trunk frame, m
    /// (negative: behind the hip axis, where the Exo-H3 backpack sits).
    pub backpack_com_forward_m: f64,
    /// Thigh segment incl. hip actuator, one leg, lumped at the hip axis, kg.
    pub thigh_mass_kg: f64,
    /// Shank segment incl. knee actuator, one leg, lumped at the knee axis, kg.
    pub shank_mass_kg: f64,
    /// Foot plate incl. ankle actuator and pressure sensors, one leg, kg.
    pub foot_mass_kg: f64,
    /// Foot centre of mass forward of the ankle axis along the foot, m.
    pub foot_com_forward_m: f64,
    /// Foot centre of mass below the ankle axis, perpendicular to the foot, m.
    pub foot_com_down_m: f64,
    /// Gravitational acceleration, m/s².
    pub g_m_s2: f64,
}

impl Default for GravityModel {
    /// The Exo-H3 at a typical adult fit, 17.0 kg with battery (14.2 kg
    /// without, Technaid's figures). The split is an estimate, not a
    /// measurement: backpack 3.0 kg + battery 2.8 kg = 5.8 kg, hip actuator
    /// and thigh 2.5 kg per leg, knee actuator and shank 2.2 kg per leg, foot
    /// with ankle actuator 0.9 kg per leg (5.8 + 2·(2.5 + 2.2 + 0.9) = 17.0).
    /// Thigh and shank 0.42 m. Replace the lengths with the fitted values.
    fn default() -> Self {
        GravityModel {
            thigh_length_m: 0.42,
            shank_length_m: 0.42,
            backpack_mass_kg: 5.8,
            backpack_com_up_m: 0.12,
            backpack_com_forward_m: -0.10,
            thigh_mass_kg: 2.5,
            shank_mass_kg: 2.2,
            foot_mass_kg: 0.9,
            foot_com_forward_m: 0.05,
            foot_com_down_m: 0.05,
            g_m_s2: 9.81,
        }
    }
}

fn check(
    field: &'static str,
    value: f64,
    ok: bool,
    expected: &'static str,
) -> Result<(), WeccError> {
    if value.is_finite() && ok {
        Ok(())
    } else {
        Err(WeccError::InvalidParameter {
            field,
            joint: None,
            value,
            expected,
        })
    }
}

impl GravityModel {
    /// Checks every field. The ranges are wide but catch unit slips (cm or
    /// mm typed as m, g typed as grams).
    pub fn validate(&self) -> Result<(), WeccError> {
        const LENGTH: &str =
            "a length in (0, 1] m, measured axis to axis on the fitted exoskeleton";
        const MASS: &str = "a mass in (0, 50] kg";
        const OFFSET: &str = "an offset in [-0.5, 0.5] m from the joint axis";
        let length = |v: f64| v > 0.0 && v <= 1.0;
        let mass = |v: f64| v > 0.0 && v <= 50.0;
        let offset = |v: f64| v.abs() <= 0.5;
        check(
            "gravity.thigh_length_m",
            self.thigh_length_m,
            length(self.thigh_length_m),
            LENGTH,
        )?;
        check(
            "gravity.shank_length_m",
            self.shank_length_m,
            length(self.shank_length_m),
            LENGTH,
        )?;
        check(
            "gravity.backpack_mass_kg",
            self.backpack_mass_kg,
            mass(self.backpack_mass_kg),
            MASS,
        )?;
        check(
            "gravity.backpack_com_up_m",
            self.backpack_com_up_m,
            offset(self.backpack_com_up_m),
            OFFSET,
        )?;
        check(
            "gravity.backpack_com_forward_m",
            self.backpack_com_forward_m,
            offset(self.backpack_com_forward_m),
            OFFSET,
        )?;
        check(
            "gravity.thigh_mass_kg",
            self.thigh_mass_kg,
            mass(self.thigh_mass_kg),
            MASS,
        )?;
        check(
            "gravity.shank_mass_kg",
            self.shank_mass_kg,
            mass(self.shank_mass_kg),
            MASS,
        )?;
        check(
            "gravity.foot_mass_kg",
            self.foot_mass_kg,
            mass(self.foot_mass_kg),
            MASS,
        )?;
        check(
            "gravity.foot_com_forward_m",
            self.foot_com_forward_m,
            offset(self.foot_com_forward_m),
            OFFSET,
        )?;
        check(
            "gravity.foot_com_down_m",
            self.foot_com_down_m,
            offset(self.foot_com_down_m),
            OFFSET,
        )?;
        check(
            "gravity.g_m_s2",
            self.g_m_s2,
            self.g_m_s2 > 0.0 && self.g_m_s2 <= 20.0,
            "an acceleration in (0, 20] m/s² (9.81 on Earth)",
        )?;
        Ok(())
    }

    /// Mass of the whole exoskeleton, kg.
    pub fn total_mass_kg(&self) -> f64 {
        self.backpack_mass_kg + 2.0 * (self.thigh_mass_kg + self.shank_mass_kg + self.foot_mass_kg)
    }

    /// Upward force, N, that holds mass `m_kg` against gravity.
    fn support(&self, m_kg: f64) -> Vector2<f64> {
        Vector2::new(0.0, m_kg * self.g_m_s2)
    }
}

/// Counter-clockwise rotation by `angle` rad.
fn rot(angle: f64) -> Matrix2<f64> {
    let (s, c) = angle.sin_cos();
    Matrix2::new(c, -s, s, c)
}

/// One rigid offset `R(angle)·offset` of a kinematic chain, whose angle is
/// affine in the chain's joint angles q = (hip, knee, ankle) with slope `rate`.
struct Link {
    angle: f64,
    rate: RowVector3<f64>,
    offset: Vector2<f64>,
}

impl Link {
    /// ∂(R(angle)·offset)/∂q = R(angle + π/2)·offset · rate.
    fn jacobian(&self) -> Matrix2x3<f64> {
        (rot(self.angle + FRAC_PI_2) * self.offset) * self.rate
    }
}

/// (hip, knee, ankle) of one leg, rad.
type LegAngles = [f64; 3];

fn leg_angles(theta: &JointArray, leg: Leg) -> LegAngles {
    JointKind::ALL.map(|kind| theta[Joint::new(leg, kind).index()])
}

/// The three links of a leg hanging from the hip with thigh angle
/// `phi_thigh`; `rate` is the slope of the thigh angle with respect to the
/// chain's joints, `own` the slopes added by this leg's own joints.
fn hanging_leg(
    model: &GravityModel,
    phi_thigh: f64,
    q: LegAngles,
    rate: RowVector3<f64>,
    own: [RowVector3<f64>; 3],
) -> [Link; 3] {
    let [_, knee, ankle] = q;
    [
        Link {
            angle: phi_thigh,
            rate: rate + own[0],
            offset: Vector2::new(0.0, -model.thigh_length_m),
        },
        Link {
            angle: phi_thigh - knee,
            rate: rate + own[1],
            offset: Vector2::new(0.0, -model.shank_length_m),
        },
        // Angle is the foot pitch ψ = φ_shank + ankle; offset in the foot frame.
        Link {
            angle: phi_thigh - knee + ankle,
            rate: rate + own[2],
            offset: Vector2::new(model.foot_com_forward_m, -model.foot_com_down_m),
        },
    ]
}

/// Swing leg, trunk vertical: the joints hold the distal masses.
fn swing_leg(model: &GravityModel, q: LegAngles) -> Vector3<f64> {
    let [thigh, shank, foot] = hanging_leg(
        model,
        q[0],
        q,
        RowVector3::zeros(),
        [
            RowVector3::new(1.0, 0.0, 0.0),
            RowVector3::new(1.0, -1.0, 0.0),
            RowVector3::new(1.0, -1.0, 1.0),
        ],
    );
    let j_knee = thigh.jacobian();
    let j_foot = j_knee + shank.jacobian() + foot.jacobian();
    // The thigh mass sits on the hip axis: its Jacobian is zero.
    j_knee.transpose() * model.support(model.shank_mass_kg)
        + j_foot.transpose() * model.support(model.foot_mass_kg)
}

/// Stance leg, foot flat, walked from the ankle upward: the joints hold the
/// proximal masses. `other` is the other leg's angles when it swings (it then
/// hangs from this leg's pelvis), `None` in double stance.
fn stance_leg(
    model: &GravityModel,
    q: LegAngles,
    other: Option<LegAngles>,
    backpack_share: f64,
) -> Vector3<f64> {
    let [hip, knee, ankle] = q;
    // Foot flat: ψ_foot = 0, so φ_shank = −ankle, φ_thigh = knee − ankle,
    // φ_trunk = φ_thigh − hip.
    let shank = Link {
        angle: -ankle,
        rate: RowVector3::new(0.0, 0.0, -1.0),
        offset: Vector2::new(0.0, model.shank_length_m),
    };
    let thigh = Link {
        angle: knee - ankle,
        rate: RowVector3::new(0.0, 1.0, -1.0),
        offset: Vector2::new(0.0, model.thigh_length_m),
    };
    let trunk_rate = RowVector3::new(-1.0, 1.0, -1.0);
    let phi_trunk = knee - ankle - hip;
    let trunk = Link {
        angle: phi_trunk,
        rate: trunk_rate,
        offset: Vector2::new(model.backpack_com_forward_m, model.backpack_com_up_m),
    };

    let j_knee = shank.jacobian();
    let j_hip = j_knee + thigh.jacobian();
    let j_backpack = j_hip + trunk.jacobian();

    let mut tau = j_knee.transpose() * model.support(model.shank_mass_kg)
        + j_hip.transpose() * model.support(model.thigh_mass_kg)
        + j_backpack.transpose() * model.support(backpack_share * model.backpack_mass_kg);

    if let Some(o) = other {
        // The swing leg moves rigidly with the pelvis as far as this chain's
        // joints are concerned: its link angles have the trunk's slope.
        let no_own = [RowVector3::zeros(); 3];
        let [o_thigh, o_shank, o_foot] =
            hanging_leg(model, phi_trunk + o[0], o, trunk_rate, no_own);
        let j_o_knee = j_hip + o_thigh.jacobian();
        let j_o_foot = j_o_knee + o_shank.jacobian() + o_foot.jacobian();
        tau += j_hip.transpose() * model.support(model.thigh_mass_kg)
            + j_o_knee.transpose() * model.support(model.shank_mass_kg)
            + j_o_foot.transpose() * model.support(model.foot_mass_kg);
    }
    tau
}

/// Joint torques, Nm, that hold the exoskeleton still against gravity in
/// configuration `theta_rad` (joint angles, rad, [`Joint`] order) for the
/// given stance; see the module docs for the model and conventions.
///
/// `right_share` is the fraction in \[0, 1\] of the backpack weight carried by
/// the right leg in [`Stance::Double`] (ignored otherwise); it is clamped, and
/// a non-finite share counts as 0.5. A non-finite angle gives zero torques
/// (no compensation rather than a wrong one); callers that must hold a value
/// check the angles first, as [`super::Wecc::step`] does.
pub fn gravity_torques(
    model: &GravityModel,
    theta_rad: &JointArray,
    stance: Stance,
    right_share: f64,
) -> JointArray {
    if theta_rad.iter().any(|t| !t.is_finite()) {
        return [0.0; N_JOINTS];
    }
    let share = if right_share.is_finite() {
        right_share.clamp(0.0, 1.0)
    } else {
        0.5
    };
    let right = leg_angles(theta_rad, Leg::Right);
    let left = leg_angles(theta_rad, Leg::Left);
    let (tau_right, tau_left) = match stance {
        Stance::None => (swing_leg(model, right), swing_leg(model, left)),
        Stance::Right => (
            stance_leg(model, right, Some(left), 1.0),
            swing_leg(model, left),
        ),
        Stance::Left => (
            swing_leg(model, right),
            stance_leg(model, left, Some(right), 1.0),
        ),
        Stance::Double => (
            stance_leg(model, right, None, share),
            stance_leg(model, left, None, 1.0 - share),
        ),
    };
    let mut tau = [0.0; N_JOINTS];
    for (leg, t) in [(Leg::Right, tau_right), (Leg::Left, tau_left)] {
        for kind in JointKind::ALL {
            tau[Joint::new(leg, kind).index()] = t[kind as usize];
        }
    }
    // An unvalidated model (NaN mass) must not push NaN into the drive.
    if tau.iter().any(|t| !t.is_finite()) {
        return [0.0; N_JOINTS];
    }
    tau
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const TOL: f64 = 1e-9;

    /// A point mass in the plane: position (x forward, z up), m, and mass, kg.
    #[derive(Clone, Copy)]
    struct Mass {
        x: f64,
        z: f64,
        kg: f64,
    }

    /// 2-D cross product r × f (counter-clockwise positive).
    fn cross(r: (f64, f64), f: (f64, f64)) -> f64 {
        r.0 * f.1 - r.1 * f.0
    }

    /// Torque the motor must apply to the supported part about pivot
    /// (px, pz) so that it balances gravity: −Σ (r − p) × (0, −m·g), times
    /// `sign` = +1 when a positive joint angle turns the supported part
    /// counter-clockwise, −1 otherwise.
    fn holding_torque(g: f64, px: f64, pz: f64, sign: f64, masses: &[Mass]) -> f64 {
        let gravity_moment: f64 = masses
            .iter()
            .map(|m| cross((m.x - px, m.z - pz), (0.0, -m.kg * g)))
            .sum();
        -sign * gravity_moment
    }

    /// Positions of the knee point, ankle point and foot centre of mass of a
    /// leg hanging from the hip at (hx, hz) with thigh absolute angle `phi_t`.
    fn hanging(
        m: &GravityModel,
        hx: f64,
        hz: f64,
        phi_t: f64,
        knee: f64,
        ankle: f64,
    ) -> [(f64, f64); 3] {
        let k = (
            hx + m.thigh_length_m * phi_t.sin(),
            hz - m.thigh_length_m * phi_t.cos(),
        );
        let phi_s = phi_t - knee;
        let a = (
            k.0 + m.shank_length_m * phi_s.sin(),
            k.1 - m.shank_length_m * phi_s.cos(),
        );
        // Foot pitch above horizontal; toe direction and upward normal.
        let psi = phi_s + ankle;
        let toe = (psi.cos(), psi.sin());
        let up = (-psi.sin(), psi.cos());
        let f = (
            a.0 + m.foot_com_forward_m * toe.0 - m.foot_com_down_m * up.0,
            a.1 + m.foot_com_forward_m * toe.1 - m.foot_com_down_m * up.1,
        );
        [k, a, f]
    }

    /// Swing leg torques (hip, knee, ankle) by moment sums, trunk vertical.
    fn reference_swing(m: &GravityModel, q: [f64; 3]) -> [f64; 3] {
        let [h, k, a] = q;
        let [kp, ap, fp] = hanging(m, 0.0, 0.0, h, k, a);
        let g = m.g_m_s2;
        let knee_mass = Mass {
            x: kp.0,
            z: kp.1,
            kg: m.shank_mass_kg,
        };
        let foot_mass = Mass {
            x: fp.0,
            z: fp.1,
            kg: m.foot_mass_kg,
        };
        [
            // Hip flexion turns thigh, shank and foot counter-clockwise.
            holding_torque(g, 0.0, 0.0, 1.0, &[knee_mass, foot_mass]),
            // Knee flexion turns shank and foot clockwise.
            holding_torque(g, kp.0, kp.1, -1.0, &[foot_mass]),
            // Dorsiflexion turns the foot counter-clockwise.
            holding_torque(g, ap.0, ap.1, 1.0, &[foot_mass]),
        ]
    }

    /// Stance leg torques by moment sums, ankle at the origin, foot flat.
    fn reference_stance(
        m: &GravityModel,
        q: [f64; 3],
        other: Option<[f64; 3]>,
        share: f64,
    ) -> [f64; 3] {
        let [h, k, a] = q;
        // Shank from the ankle up: the knee is forward when dorsiflexed.
        let kp = (m.shank_length_m * a.sin(), m.shank_length_m * a.cos());
        let phi_th = k - a;
        let hp = (
            kp.0 - m.thigh_length_m * phi_th.sin(),
            kp.1 + m.thigh_length_m * phi_th.cos(),
        );
        let phi_tr = phi_th - h;
        let bp = (
            hp.0 + m.backpack_com_forward_m * phi_tr.cos() - m.backpack_com_up_m * phi_tr.sin(),
            hp.1 + m.backpack_com_forward_m * phi_tr.sin() + m.backpack_com_up_m * phi_tr.cos(),
        );
        let mut above_hip = vec![Mass {
            x: bp.0,
            z: bp.1,
            kg: share * m.backpack_mass_kg,
        }];
        if let Some([oh, ok, oa]) = other {
            let [okp, _, ofp] = hanging(m, hp.0, hp.1, phi_tr + oh, ok, oa);
            above_hip.push(Mass {
                x: hp.0,
                z: hp.1,
                kg: m.thigh_mass_kg,
            });
            above_hip.push(Mass {
                x: okp.0,
                z: okp.1,
                kg: m.shank_mass_kg,
            });
            above_hip.push(Mass {
                x: ofp.0,
                z: ofp.1,
                kg: m.foot_mass_kg,
            });
        }
        let mut above_knee = above_hip.clone();
        above_knee.push(Mass {
            x: hp.0,
            z: hp.1,
            kg: m.thigh_mass_kg,
        });
        let mut above_ankle = above_knee.clone();
        above_ankle.push(Mass {
            x: kp.0,
            z: kp.1,
            kg: m.shank_mass_kg,
        });
        let g = m.g_m_s2;
        [
            // φ_trunk = φ_thigh − hip: hip flexion turns the trunk clockwise.
            holding_torque(g, hp.0, hp.1, -1.0, &above_hip),
            // φ_thigh = φ_shank + knee: counter-clockwise.
            holding_torque(g, kp.0, kp.1, 1.0, &above_knee),
            // φ_shank = −ankle with the foot flat: clockwise.
            holding_torque(g, 0.0, 0.0, -1.0, &above_ankle),
        ]
    }

    fn reference(m: &GravityModel, theta: &JointArray, stance: Stance, share: f64) -> JointArray {
        let r = [theta[0], theta[1], theta[2]];
        let l = [theta[3], theta[4], theta[5]];
        let (tr, tl) = match stance {
            Stance::None => (reference_swing(m, r), reference_swing(m, l)),
            Stance::Right => (reference_stance(m, r, Some(l), 1.0), reference_swing(m, l)),
            Stance::Left => (reference_swing(m, r), reference_stance(m, l, Some(r), 1.0)),
            Stance::Double => (
                reference_stance(m, r, None, share),
                reference_stance(m, l, None, 1.0 - share),
            ),
        };
        [tr[0], tr[1], tr[2], tl[0], tl[1], tl[2]]
    }

    fn assert_close(a: &JointArray, b: &JointArray, what: &str) {
        for j in 0..N_JOINTS {
            assert!(
                (a[j] - b[j]).abs() < TOL,
                "{what}: joint {j}: model {} vs reference {}",
                a[j],
                b[j]
            );
        }
    }

    const CASES: [(Stance, f64); 5] = [
        (Stance::None, 0.5),
        (Stance::Left, 0.5),
        (Stance::Right, 0.5),
        (Stance::Double, 0.5),
        (Stance::Double, 0.3),
    ];

    fn deg(d: f64) -> f64 {
        d.to_radians()
    }

    #[test]
    fn matches_moment_sums_at_named_configurations() {
        let m = GravityModel::default();
        let configs: [(&str, JointArray); 4] = [
            ("zero", [0.0; 6]),
            // Right leg in mid-stance, left leg in mid-swing.
            (
                "mid-stance right / mid-swing left",
                [
                    deg(5.0),
                    deg(12.0),
                    deg(6.0),
                    deg(25.0),
                    deg(60.0),
                    deg(-5.0),
                ],
            ),
            // Right leg in mid-swing, left leg in mid-stance.
            (
                "mid-swing right / mid-stance left",
                [
                    deg(25.0),
                    deg(60.0),
                    deg(-5.0),
                    deg(5.0),
                    deg(12.0),
                    deg(6.0),
                ],
            ),
            (
                "crouch",
                [
                    deg(40.0),
                    deg(70.0),
                    deg(25.0),
                    deg(35.0),
                    deg(65.0),
                    deg(20.0),
                ],
            ),
        ];
        for (name, theta) in configs {
            for (stance, share) in CASES {
                let got = gravity_torques(&m, &theta, stance, share);
                let want = reference(&m, &theta, stance, share);
                assert_close(&got, &want, &format!("{name}, {stance:?} share {share}"));
            }
        }
    }

    fn model_strategy() -> impl Strategy<Value = GravityModel> {
        (
            (
                0.25..0.6f64,
                0.25..0.6f64,
                1.0..10.0f64,
                -0.3..0.3f64,
                -0.3..0.3f64,
            ),
            (
                0.5..5.0f64,
                0.5..5.0f64,
                0.2..2.0f64,
                -0.2..0.2f64,
                -0.2..0.2f64,
            ),
            9.0..10.0f64,
        )
            .prop_map(
                |((lt, ls, mb, up, fw), (mt, ms, mf, ffw, fdn), g)| GravityModel {
                    thigh_length_m: lt,
                    shank_length_m: ls,
                    backpack_mass_kg: mb,
                    backpack_com_up_m: up,
                    backpack_com_forward_m: fw,
                    thigh_mass_kg: mt,
                    shank_mass_kg: ms,
                    foot_mass_kg: mf,
                    foot_com_forward_m: ffw,
                    foot_com_down_m: fdn,
                    g_m_s2: g,
                },
            )
    }

    fn theta_strategy() -> impl Strategy<Value = JointArray> {
        // Beyond the Exo-H3 ROM on purpose: the model must hold everywhere.
        proptest::array::uniform6(-2.0..2.0f64)
    }

    proptest! {
        #[test]
        fn matches_moment_sums_for_any_configuration(
            m in model_strategy(),
            theta in theta_strategy(),
            case in 0usize..5,
            share in 0.0..=1.0f64,
        ) {
            let (stance, fixed_share) = CASES[case];
            let share = if case == 3 || case == 4 { share } else { fixed_share };
            let got = gravity_torques(&m, &theta, stance, share);
            let want = reference(&m, &theta, stance, share);
            for j in 0..N_JOINTS {
                prop_assert!((got[j] - want[j]).abs() < TOL, "{:?} joint {}: {} vs {}", stance, j, got[j], want[j]);
            }
        }

        #[test]
        fn output_is_finite_for_any_angles(
            theta in proptest::array::uniform6(proptest::num::f64::ANY),
            code in 0u8..4,
            share in proptest::num::f64::ANY,
        ) {
            let stance = Stance::from_u8(code).unwrap();
            let tau = gravity_torques(&GravityModel::default(), &theta, stance, share);
            prop_assert!(tau.iter().all(|t| t.is_finite()));
        }

        #[test]
        fn double_stance_is_linear_and_continuous_in_share(
            theta in theta_strategy(),
            s in 0.0..=1.0f64,
        ) {
            let m = GravityModel::default();
            let at = |s| gravity_torques(&m, &theta, Stance::Double, s);
            let (t0, t1, ts) = (at(0.0), at(1.0), at(s));
            for j in 0..N_JOINTS {
                prop_assert!((ts[j] - (s * t1[j] + (1.0 - s) * t0[j])).abs() < TOL);
            }
        }
    }

    #[test]
    fn swing_leg_with_foot_com_under_the_ankle_needs_no_torque_when_straight() {
        let m = GravityModel {
            foot_com_forward_m: 0.0,
            ..GravityModel::default()
        };
        let tau = gravity_torques(&m, &[0.0; 6], Stance::None, 0.5);
        for t in tau {
            assert!(t.abs() < TOL, "{tau:?}");
        }
    }

    #[test]
    fn straight_swing_leg_holds_a_forward_foot_com() {
        // Foot COM `fwd` ahead of the ankle, which is straight under the
        // knee and hip: the foot's weight plantarflexes the ankle, flexes the
        // knee and extends the hip, so the motors need dorsiflexion, knee
        // extension and hip flexion of the same magnitude.
        let m = GravityModel::default();
        let w = m.foot_mass_kg * m.g_m_s2 * m.foot_com_forward_m;
        let tau = gravity_torques(&m, &[0.0; 6], Stance::None, 0.5);
        for leg in [0, 3] {
            assert!((tau[leg] - w).abs() < TOL);
            assert!((tau[leg + 1] + w).abs() < TOL);
            assert!((tau[leg + 2] - w).abs() < TOL);
        }
    }

    #[test]
    fn swing_hip_flexed_thirty_degrees_needs_flexion_torque() {
        let m = GravityModel::default();
        let h = deg(30.0);
        let theta = [h, 0.0, 0.0, 0.0, 0.0, 0.0];
        let tau = gravity_torques(&m, &theta, Stance::Left, 0.5);
        // Knee mass L_t·sin h ahead of the hip; foot COM further ahead.
        let foot_x = (m.thigh_length_m + m.shank_length_m) * h.sin()
            + m.foot_com_forward_m * h.cos()
            + m.foot_com_down_m * h.sin();
        let want =
            m.g_m_s2 * (m.shank_mass_kg * m.thigh_length_m * h.sin() + m.foot_mass_kg * foot_x);
        assert!(tau[0] > 0.0);
        assert!((tau[0] - want).abs() < TOL, "{} vs {want}", tau[0]);
    }

    #[test]
    fn stance_shank_leaning_forward_needs_plantarflexion_torque() {
        // Knee ahead of the ankle, leg straight, trunk upright over the leg:
        // everything above the ankle is ahead of it and would fall forward,
        // which dorsiflexes the ankle further; the motor must plantarflex.
        let m = GravityModel::default();
        let a = deg(10.0);
        // Hip and knee straight: the trunk leans forward with the shank.
        let theta = [0.0, 0.0, a, 0.0, 0.0, 0.0];
        for stance in [Stance::Right, Stance::Double] {
            let tau = gravity_torques(&m, &theta, stance, 0.5);
            assert!(tau[2] < 0.0, "{stance:?}: {tau:?}");
        }
    }

    #[test]
    fn stance_knee_in_a_crouch_needs_extension_torque() {
        // Hip 15°, knee 30°, ankle 15°: trunk upright, hip straight above the
        // ankle and behind the knee; the body weight flexes the knee.
        let m = GravityModel::default();
        let theta = [
            deg(15.0),
            deg(30.0),
            deg(15.0),
            deg(15.0),
            deg(30.0),
            deg(15.0),
        ];
        for (stance, share) in CASES.into_iter().filter(|(s, _)| *s != Stance::None) {
            let tau = gravity_torques(&m, &theta, stance, share);
            if stance.has_contact(Leg::Right) {
                assert!(tau[1] < 0.0, "{stance:?}: {tau:?}");
            }
            if stance.has_contact(Leg::Left) {
                assert!(tau[4] < 0.0, "{stance:?}: {tau:?}");
            }
        }
    }

    #[test]
    fn upright_stance_hip_holds_the_backpack_and_the_swing_leg() {
        let m = GravityModel::default();
        let g = m.g_m_s2;
        // Double stance, everything straight: only the backpack's offset
        // loads the hips; behind the hip it tips the trunk back (extension),
        // so the hips must flex.
        let tau = gravity_torques(&m, &[0.0; 6], Stance::Double, 0.3);
        let bp = -m.backpack_mass_kg * g * m.backpack_com_forward_m;
        assert!(bp > 0.0);
        assert!((tau[0] - 0.3 * bp).abs() < TOL);
        assert!((tau[3] - 0.7 * bp).abs() < TOL);
        // Right stance: the right hip also holds the straight left leg,
        // whose only offset mass is the foot COM ahead of the hip.
        let tau = gravity_torques(&m, &[0.0; 6], Stance::Right, 0.5);
        let foot = -m.foot_mass_kg * g * m.foot_com_forward_m;
        assert!((tau[0] - (bp + foot)).abs() < TOL);
    }

    #[test]
    fn swing_leg_torques_do_not_depend_on_the_other_leg() {
        let m = GravityModel::default();
        let theta = [
            deg(5.0),
            deg(12.0),
            deg(6.0),
            deg(25.0),
            deg(60.0),
            deg(-5.0),
        ];
        let none = gravity_torques(&m, &theta, Stance::None, 0.5);
        let right = gravity_torques(&m, &theta, Stance::Right, 0.5);
        let left = gravity_torques(&m, &theta, Stance::Left, 0.5);
        assert_eq!(&none[3..], &right[3..]);
        assert_eq!(&none[..3], &left[..3]);
        // ...while the stance leg does carry the swing leg.
        assert_ne!(&none[..3], &right[..3]);
    }

    #[test]
    fn double_stance_is_mirror_symmetric() {
        let m = GravityModel::default();
        let q = [deg(10.0), deg(20.0), deg(8.0)];
        let theta = [q[0], q[1], q[2], q[0], q[1], q[2]];
        let a = gravity_torques(&m, &theta, Stance::Double, 0.3);
        let b = gravity_torques(&m, &theta, Stance::Double, 0.7);
        for k in 0..3 {
            assert!((a[k] - b[k + 3]).abs() < TOL);
        }
    }

    #[test]
    fn share_is_clamped_and_nan_share_is_half() {
        let m = GravityModel::default();
        let theta = [
            deg(10.0),
            deg(20.0),
            deg(8.0),
            deg(3.0),
            deg(15.0),
            deg(5.0),
        ];
        let at = |s| gravity_torques(&m, &theta, Stance::Double, s);
        assert_eq!(at(1.7), at(1.0));
        assert_eq!(at(-0.2), at(0.0));
        assert_eq!(at(f64::NAN), at(0.5));
    }

    #[test]
    fn non_finite_angle_gives_zero_torque() {
        let m = GravityModel::default();
        let mut theta = [deg(10.0); 6];
        theta[4] = f64::INFINITY;
        assert_eq!(gravity_torques(&m, &theta, Stance::Right, 0.5), [0.0; 6]);
    }

    #[test]
    fn default_model_is_valid_and_weighs_seventeen_kilograms() {
        let m = GravityModel::default();
        m.validate().unwrap();
        assert!((m.total_mass_kg() - 17.0).abs() < 1e-9);
        assert!((m.total_mass_kg() - 2.8 - 14.2).abs() < 1e-9);
    }

    #[test]
    fn validate_names_the_bad_field() {
        let d = GravityModel::default();
        let bad: [(GravityModel, &str); 5] = [
            (
                GravityModel {
                    thigh_length_m: 42.0,
                    ..d
                },
                "gravity.thigh_length_m",
            ),
            (
                GravityModel {
                    shank_length_m: 0.0,
                    ..d
                },
                "gravity.shank_length_m",
            ),
            (
                GravityModel {
                    foot_mass_kg: f64::NAN,
                    ..d
                },
                "gravity.foot_mass_kg",
            ),
            (
                GravityModel {
                    backpack_com_up_m: 12.0,
                    ..d
                },
                "gravity.backpack_com_up_m",
            ),
            (GravityModel { g_m_s2: -9.81, ..d }, "gravity.g_m_s2"),
        ];
        for (m, field) in bad {
            let msg = m.validate().unwrap_err().to_string();
            assert!(msg.contains(field), "{msg}");
            assert!(!msg.contains('\n'), "{msg}");
        }
    }
}
