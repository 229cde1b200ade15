//! Joint order, sides and the sign convention shared by every sample and every library.
//!
//! Order is the Exo-H3's own (docs/exo-h3.md): RH, RK, RA, LH, LK, LA, i.e. index
//! `leg * 3 + kind` with right = 0, left = 1 and hip = 0, knee = 1, ankle = 2.
//!
//! Sign convention (internal and device alike): flexion positive for hip and
//! knee, dorsiflexion positive for the ankle. Angles in rad, velocities in
//! rad/s, torques in Nm; a positive torque drives the joint towards positive
//! angle.

/// Number of actuated joints of the Exo-H3.
pub const N_JOINTS: usize = 6;

/// One value per joint in [`Joint`] order.
pub type JointArray = [f64; N_JOINTS];

/// The six joints, in the device's order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Joint {
    RightHip = 0,
    RightKnee = 1,
    RightAnkle = 2,
    LeftHip = 3,
    LeftKnee = 4,
    LeftAnkle = 5,
}

/// Which joint of a leg.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum JointKind {
    Hip = 0,
    Knee = 1,
    Ankle = 2,
}

/// Which leg.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Leg {
    Right = 0,
    Left = 1,
}

impl Joint {
    pub const ALL: [Joint; N_JOINTS] = [
        Joint::RightHip,
        Joint::RightKnee,
        Joint::RightAnkle,
        Joint::LeftHip,
        Joint::LeftKnee,
        Joint::LeftAnkle,
    ];

    pub const fn new(leg: Leg, kind: JointKind) -> Joint {
        Joint::ALL[leg as usize * 3 + kind as usize]
    }

    pub const fn index(self) -> usize {
        self as usize
    }

    pub const fn leg(self) -> Leg {
        if (self as usize) < 3 {
            Leg::Right
        } else {
            Leg::Left
        }
    }

    pub const fn kind(self) -> JointKind {
        match self as usize % 3 {
            0 => JointKind::Hip,
            1 => JointKind::Knee,
            _ => JointKind::Ankle,
        }
    }

    /// Short name used in configs, CLIs and recordings: `right_hip`, ...
    pub const fn name(self) -> &'static str {
        match self {
            Joint::RightHip => "right_hip",
            Joint::RightKnee => "right_knee",
            Joint::RightAnkle => "right_ankle",
            Joint::LeftHip => "left_hip",
            Joint::LeftKnee => "left_knee",
            Joint::LeftAnkle => "left_ankle",
        }
    }

    /// Parses [`Joint::name`] or the device abbreviation (`RH`, `lk`, ...).
    pub fn from_name(s: &str) -> Option<Joint> {
        let lower = s.to_ascii_lowercase();
        Joint::ALL
            .into_iter()
            .find(|j| j.name() == lower || j.abbreviation().eq_ignore_ascii_case(&lower))
    }

    /// Device abbreviation: RH, RK, RA, LH, LK, LA.
    pub const fn abbreviation(self) -> &'static str {
        match self {
            Joint::RightHip => "RH",
            Joint::RightKnee => "RK",
            Joint::RightAnkle => "RA",
            Joint::LeftHip => "LH",
            Joint::LeftKnee => "LK",
            Joint::LeftAnkle => "LA",
        }
    }
}

impl JointKind {
    pub const ALL: [JointKind; 3] = [JointKind::Hip, JointKind::Knee, JointKind::Ankle];

    pub const fn name(self) -> &'static str {
        match self {
            JointKind::Hip => "hip",
            JointKind::Knee => "knee",
            JointKind::Ankle => "ankle",
        }
    }
}

impl Leg {
    pub const ALL: [Leg; 2] = [Leg::Right, Leg::Left];

    pub const fn name(self) -> &'static str {
        match self {
            Leg::Right => "right",
            Leg::Left => "left",
        }
    }
}

/// A set of joints on the wire: bit `i` set = joint `i` (in [`Joint`]
/// order) is in it (valid, fresh, clamped, limited, selected — the
/// field's doc says which). The one mask type of every sample and step.
pub type JointMask = u8;

/// Every joint: the six low bits.
pub const ALL_JOINTS: JointMask = (1 << N_JOINTS) - 1;

impl Joint {
    /// This joint's bit in a [`JointMask`].
    ///
    /// ```
    /// use tandem_contract::{ALL_JOINTS, Joint};
    /// assert_eq!(Joint::ALL.iter().fold(0, |m, j| m | j.bit()), ALL_JOINTS);
    /// ```
    pub const fn bit(self) -> JointMask {
        1 << self.index()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_is_leg_times_three_plus_kind() {
        for j in Joint::ALL {
            assert_eq!(j.index(), j.leg() as usize * 3 + j.kind() as usize);
            assert_eq!(Joint::new(j.leg(), j.kind()), j);
        }
    }

    #[test]
    fn names_round_trip() {
        for j in Joint::ALL {
            assert_eq!(Joint::from_name(j.name()), Some(j));
            assert_eq!(Joint::from_name(j.abbreviation()), Some(j));
            assert_eq!(Joint::from_name(&j.abbreviation().to_lowercase()), Some(j));
        }
        assert_eq!(Joint::from_name("elbow"), None);
    }
}
