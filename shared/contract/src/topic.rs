//! Topic names and their quality of service: one place for both.
//!
//! Each topic is an iceoryx2 publish-subscribe service and, for the topics
//! that wake the next stage, an event service of the same name.
use core::fmt::Debug;

use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use crate::layout::{LAYOUT_ATTRIBUTE, LayoutMismatch, layout_tag};

/// A topic: its name and the settings every process opens it with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topic {
    pub name: &'static str,
    /// Samples a late subscriber receives on connect.
    pub history: usize,
    /// Samples a subscriber may queue before the oldest is overwritten.
    pub buffer: usize,
    pub max_publishers: usize,
    pub max_subscribers: usize,
}

const fn topic(name: &'static str, max_publishers: usize) -> Topic {
    Topic {
        name,
        history: 1,
        buffer: 4,
        max_publishers,
        // next stage, recorder, status monitor, analysis tools, spare
        max_subscribers: 8,
    }
}

/// `JointState`, can-io → all, 100 Hz (one per cycle).
pub const JOINT_STATE: Topic = topic("tandem/joint_state", 1);
/// `TeacherAngles`, imu-ingest → trajectory, 200 Hz.
pub const TEACHER_ANGLES: Topic = topic("tandem/teacher_angles", 1);
/// `Reference`, trajectory → controller, 100 Hz.
pub const REFERENCE: Topic = topic("tandem/reference", 1);
/// `InteractionTorque`, controller(s) → wecc, 100 Hz. Several controllers may
/// publish; wecc renders the selected one.
pub const INTERACTION_TORQUE: Topic = topic("tandem/interaction_torque", 4);
/// `DriveCommand`, wecc → can-io, 100 Hz.
pub const DRIVE_COMMAND: Topic = topic("tandem/drive_command", 1);
/// `OperatorCommand`, CLI → services, on demand.
pub const OPERATOR_COMMAND: Topic = Topic {
    name: "tandem/operator_command",
    history: 4,
    buffer: 16,
    max_publishers: 8,
    max_subscribers: 16,
};
/// `Status`, every service → supervisor and `tandem status`, ≈10 Hz each.
pub const STATUS: Topic = Topic {
    name: "tandem/status",
    history: 16,
    buffer: 64,
    max_publishers: 16,
    max_subscribers: 8,
};

/// `ImuSample`, IMU source (hub or simulator) → imu-ingest, 200 Hz.
pub const IMU_RAW: Topic = topic("tandem/imu_raw", 1);
/// `CanBatch`, can-io → simulated main controller, 1 kHz (the simulated bus).
pub const SIM_CAN_TO_DEVICE: Topic = Topic {
    name: "tandem/sim/can_to_device",
    history: 0,
    buffer: 64,
    max_publishers: 2,
    max_subscribers: 4,
};
/// `CanBatch`, simulated main controller → can-io, 1 kHz.
pub const SIM_CAN_TO_HOST: Topic = Topic {
    name: "tandem/sim/can_to_host",
    history: 0,
    buffer: 64,
    max_publishers: 2,
    max_subscribers: 4,
};

/// Every topic, for listings and cleanup.
pub const ALL: [Topic; 10] = [
    JOINT_STATE,
    TEACHER_ANGLES,
    REFERENCE,
    INTERACTION_TORQUE,
    DRIVE_COMMAND,
    OPERATOR_COMMAND,
    STATUS,
    IMU_RAW,
    SIM_CAN_TO_DEVICE,
    SIM_CAN_TO_HOST,
];

/// Why a topic could not be opened.
#[derive(Debug)]
pub enum TopicError {
    Layout(LayoutMismatch),
    Other { topic: &'static str, reason: String },
}

impl core::fmt::Display for TopicError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            TopicError::Layout(m) => core::fmt::Display::fmt(m, f),
            TopicError::Other { topic, reason } => write!(
                f,
                "cannot open topic `{topic}`: {reason}; if a tandem process crashed, `tandem run` cleans up its resources on start"
            ),
        }
    }
}

impl std::error::Error for TopicError {}

fn layout_key() -> AttributeKey {
    AttributeKey::new(LAYOUT_ATTRIBUTE.as_bytes()).expect("attribute key is short and non-empty")
}

/// Opens (or creates) `topic` for payload `T` on `node`, requiring this
/// build's layout. A peer of another layout is a [`TopicError::Layout`]
/// that says what it speaks.
pub fn open<S: Service, T: Debug + ZeroCopySend + 'static>(
    node: &Node<S>,
    topic: &Topic,
) -> Result<PortFactory<S, T, ()>, TopicError> {
    let other = |reason: String| TopicError::Other {
        topic: topic.name,
        reason,
    };
    let name = ServiceName::new(topic.name).map_err(|e| other(format!("{e:?}")))?;
    let tag = layout_tag();
    let value = AttributeValue::new(tag.as_bytes()).map_err(|e| other(format!("{e:?}")))?;
    let verifier = AttributeVerifier::new()
        .require(&layout_key(), &value)
        .map_err(|e| other(format!("{e:?}")))?;
    let result = node
        .service_builder(&name)
        .publish_subscribe::<T>()
        .history_size(topic.history)
        .subscriber_max_buffer_size(topic.buffer)
        .max_publishers(topic.max_publishers)
        .max_subscribers(topic.max_subscribers)
        .enable_safe_overflow(true)
        .open_or_create_with_attributes(&verifier);
    match result {
        Ok(f) => Ok(f),
        Err(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            PublishSubscribeOpenError::IncompatibleAttributes
            | PublishSubscribeOpenError::IncompatibleTypes,
        )) => Err(TopicError::Layout(LayoutMismatch {
            topic: topic.name.to_string(),
            found: announced_layout::<S>(node, &name),
        })),
        Err(e) => Err(other(format!("{e:?}"))),
    }
}

/// The layout tag the existing service announces, if it can be read.
fn announced_layout<S: Service>(node: &Node<S>, name: &ServiceName) -> Option<String> {
    let details = S::details(name, node.config(), MessagingPattern::PublishSubscribe).ok()??;
    let value = details
        .static_details
        .attributes()
        .key_value(&layout_key(), 0)?;
    Some(String::from_utf8_lossy(value.as_bytes()).into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sample::{DriveCommand, JointState};
    use iceoryx2::service::attribute::AttributeSpecifier;

    fn test_node(tag: &str) -> (Node<local::Service>, String) {
        let mut config = Config::default();
        let prefix = format!("tdmt_{}_{tag}_", std::process::id());
        config.global.prefix = FileName::new(prefix.as_bytes()).unwrap();
        let node = NodeBuilder::new()
            .config(&config)
            .create::<local::Service>()
            .unwrap();
        (node, prefix)
    }

    #[test]
    fn same_build_opens_twice_and_exchanges_a_sample() {
        let (node, _) = test_node("same");
        let a = open::<_, JointState>(&node, &JOINT_STATE).unwrap();
        let b = open::<_, JointState>(&node, &JOINT_STATE).unwrap();
        let publisher = a.publisher_builder().create().unwrap();
        let subscriber = b.subscriber_builder().create().unwrap();
        let mut s = JointState {
            header: crate::sample::Header::new(7, 123),
            ..crate::sample::tests_support::zero_joint_state()
        };
        s.theta_rad[2] = 0.25;
        publisher.send_copy(s).unwrap();
        let got = subscriber.receive().unwrap().unwrap();
        assert_eq!(got.header.cycle, 7);
        assert_eq!(got.theta_rad[2], 0.25);
    }

    #[test]
    fn a_service_of_another_layout_is_refused_with_what_it_speaks() {
        let (node, _) = test_node("attr");
        // A peer of another build: same name and type, another layout tag.
        let name = ServiceName::new(DRIVE_COMMAND.name).unwrap();
        let foreign = AttributeValue::new(b"v0-00000000deadbeef").unwrap();
        let _peer = node
            .service_builder(&name)
            .publish_subscribe::<DriveCommand>()
            .history_size(DRIVE_COMMAND.history)
            .subscriber_max_buffer_size(DRIVE_COMMAND.buffer)
            .max_publishers(DRIVE_COMMAND.max_publishers)
            .max_subscribers(DRIVE_COMMAND.max_subscribers)
            .create_with_attributes(
                &AttributeSpecifier::new()
                    .define(&layout_key(), &foreign)
                    .unwrap(),
            )
            .unwrap();
        let err = open::<_, DriveCommand>(&node, &DRIVE_COMMAND).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, TopicError::Layout(_)), "{msg}");
        assert!(msg.contains("v0-00000000deadbeef"), "{msg}");
        assert!(msg.contains(&layout_tag()), "{msg}");
    }

    #[test]
    fn a_service_of_another_type_is_refused_as_a_layout_mismatch() {
        let (node, _) = test_node("type");
        let _peer = open::<_, JointState>(&node, &REFERENCE).unwrap();
        let err = open::<_, crate::sample::Reference>(&node, &REFERENCE).unwrap_err();
        assert!(matches!(err, TopicError::Layout(_)), "{err}");
    }
}
