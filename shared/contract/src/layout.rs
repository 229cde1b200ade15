//! The layout version: builds whose samples differ refuse to talk.
//!
//! Two guards, both checked when a port is opened (never per sample):
//! - every sample's iceoryx2 `type_name` ends in `.v<LAYOUT_VERSION>` and
//!   iceoryx2 compares it together with size and alignment;
//! - every service carries the attribute `tandem.layout` =
//!   [`layout_tag`] (version and a fingerprint of every sample's size and
//!   alignment), which [`crate::topic::open`] requires.
//!
//! The header's `layout_version` lets a reader also tell a foreign sample
//! apart in a recording.
use crate::sample::*;
use core::mem::{align_of, size_of};

/// Bump on any change of a sample's fields, order, type or meaning.
pub const LAYOUT_VERSION: u32 = 1;

/// Key of the service attribute that carries [`layout_tag`].
pub const LAYOUT_ATTRIBUTE: &str = "tandem.layout";

const fn mix(h: u64, v: u64) -> u64 {
    // FNV-1a over the 8 bytes of `v`: stable across builds and platforms.
    let mut h = h;
    let mut i = 0;
    while i < 8 {
        h ^= (v >> (i * 8)) & 0xff;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
        i += 1;
    }
    h
}

/// A fingerprint of the size and alignment of every sample.
pub const LAYOUT_FINGERPRINT: u64 = {
    let sizes = [
        (size_of::<Header>(), align_of::<Header>()),
        (size_of::<JointState>(), align_of::<JointState>()),
        (size_of::<TeacherAngles>(), align_of::<TeacherAngles>()),
        (size_of::<Reference>(), align_of::<Reference>()),
        (
            size_of::<InteractionTorque>(),
            align_of::<InteractionTorque>(),
        ),
        (size_of::<DriveCommand>(), align_of::<DriveCommand>()),
        (size_of::<OperatorCommand>(), align_of::<OperatorCommand>()),
        (size_of::<Status>(), align_of::<Status>()),
        (size_of::<WireCanFrame>(), align_of::<WireCanFrame>()),
        (size_of::<CanBatch>(), align_of::<CanBatch>()),
        (size_of::<ImuSample>(), align_of::<ImuSample>()),
    ];
    let mut h = mix(0xcbf2_9ce4_8422_2325, LAYOUT_VERSION as u64);
    let mut i = 0;
    while i < sizes.len() {
        h = mix(h, sizes[i].0 as u64);
        h = mix(h, sizes[i].1 as u64);
        i += 1;
    }
    h
};

/// The value of the [`LAYOUT_ATTRIBUTE`] this build requires, e.g. `v1-3f2a…`.
pub fn layout_tag() -> String {
    format!("v{LAYOUT_VERSION}-{LAYOUT_FINGERPRINT:016x}")
}

/// Another build's layout was found on a topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LayoutMismatch {
    pub topic: String,
    /// What the peer announced, when it could be read.
    pub found: Option<String>,
}

impl core::fmt::Display for LayoutMismatch {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "topic `{}` speaks tandem layout {} but this build speaks {}: all tandem processes must come from one build; stop them all and start again with the same `tandem` (`tandem run` does this)",
            self.topic,
            self.found.as_deref().unwrap_or("of another build"),
            layout_tag()
        )
    }
}

impl std::error::Error for LayoutMismatch {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_carry_the_layout_version() {
        use iceoryx2::prelude::ZeroCopySend;
        let suffix = format!(".v{LAYOUT_VERSION}");
        // SAFETY: type_name is a plain accessor; unsafe only by trait contract.
        let names = unsafe {
            [
                Header::type_name(),
                JointState::type_name(),
                TeacherAngles::type_name(),
                Reference::type_name(),
                InteractionTorque::type_name(),
                DriveCommand::type_name(),
                OperatorCommand::type_name(),
                Status::type_name(),
                ImpedanceWire::type_name(),
                WireCanFrame::type_name(),
                CanBatch::type_name(),
                ImuSample::type_name(),
            ]
        };
        for n in names {
            assert!(n.starts_with("tandem."), "{n}");
            assert!(n.ends_with(&suffix), "{n} must end in {suffix}");
        }
    }

    #[test]
    fn tag_fits_an_iceoryx2_attribute_and_names_the_version() {
        let tag = layout_tag();
        assert!(tag.starts_with(&format!("v{LAYOUT_VERSION}-")));
        assert!(tag.len() < 64);
    }

    #[test]
    fn mismatch_message_names_both_sides_and_the_fix() {
        let m = LayoutMismatch {
            topic: "tandem/joint_state".into(),
            found: Some("v0-0000000000000000".into()),
        };
        let s = m.to_string();
        assert!(s.contains("tandem/joint_state"));
        assert!(s.contains("v0-0000000000000000"));
        assert!(s.contains(&layout_tag()));
        assert!(s.contains("same `tandem`"));
        assert!(!s.contains('\n'));
    }
}
