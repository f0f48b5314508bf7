//! Which message type travels on which bus topic, and what a tool that handles any of them
//! needs to know about it: the ROS 2 schema to embed, the QoS to offer or replay it with, and
//! how to move a payload to another session. One table, so the recorder, the replayer, the live
//! view and the ROS 2 bridge can never disagree.

use crate::cdr::CdrReader;
use crate::type_hash::TypeHashError;
use crate::{
    ActivationMap, Anatomy, Cdr, DecodeError, Diagnosis, EcgBlock, ElectrodeSets, Header, Message,
    NodeStatus, ParamAck, ParamChange, Params, Qos, SweepCommand, VmFrame,
};

/// Everything the bag tools need about one message type.
#[derive(Debug, Clone, Copy)]
pub struct TypeInfo {
    /// `EcgBlock`.
    pub type_name: &'static str,
    /// Default bus topic (`ecg`).
    pub topic: &'static str,
    pub qos: Qos,
    schema_name: fn() -> String,
    schema_id: fn() -> String,
    schema_text: fn() -> String,
    type_hash: fn() -> Result<String, TypeHashError>,
    dds_type_name: fn() -> String,
    restamp: fn(&[u8], &str) -> Result<Vec<u8>, DecodeError>,
}

impl TypeInfo {
    fn of<M: Message>() -> Self {
        Self {
            type_name: M::TYPE_NAME,
            topic: M::TOPIC,
            qos: M::QOS,
            schema_name: M::schema_name,
            schema_id: M::schema_id,
            schema_text: M::ros2msg_schema,
            type_hash: M::type_hash,
            dds_type_name: M::dds_type_name,
            restamp: restamp::<M>,
        }
    }

    /// `cardiotwin_msgs/msg/EcgBlock`, the ROS 2 type name (MCAP schema name).
    pub fn schema_name(&self) -> String {
        (self.schema_name)()
    }

    /// `cardiotwin_msgs/msg/EcgBlock@1`, what every payload's header starts with.
    pub fn schema_id(&self) -> String {
        (self.schema_id)()
    }

    /// The `.msg` text with its dependencies, MCAP's `ros2msg` schema encoding.
    pub fn schema_text(&self) -> String {
        (self.schema_text)()
    }

    /// `RIHS01_...`, the REP-2016 hash ROS 2 matches this type on.
    pub fn type_hash(&self) -> Result<String, TypeHashError> {
        (self.type_hash)()
    }

    /// `cardiotwin_msgs::msg::dds_::EcgBlock_`, the type's DDS name.
    pub fn dds_type_name(&self) -> String {
        (self.dds_type_name)()
    }

    /// The header of a payload on this type's topic, or why it is not one of its messages
    /// (garbage, or another type's schema).
    pub fn header_of(&self, payload: &[u8]) -> Result<Header, String> {
        match CdrReader::new(payload).and_then(|mut r| Header::read_cdr(&mut r)) {
            Ok(h) if h.schema == self.schema_id() => Ok(h),
            Ok(h) => Err(format!("schema {:?}", h.schema)),
            Err(e) => Err(e.to_string()),
        }
    }

    /// Re-encodes `payload` with `header.session` set to `session`, every other field kept.
    pub fn restamp(&self, payload: &[u8], session: &str) -> Result<Vec<u8>, DecodeError> {
        (self.restamp)(payload, session)
    }
}

fn restamp<M: Message>(payload: &[u8], session: &str) -> Result<Vec<u8>, DecodeError> {
    let mut m = M::decode(payload)?;
    m.header_mut().session = session.to_string();
    Ok(m.encode())
}

/// Every message type, in `ALL_TOPICS` order.
pub fn all_types() -> [TypeInfo; 11] {
    [
        TypeInfo::of::<Anatomy>(),
        TypeInfo::of::<ElectrodeSets>(),
        TypeInfo::of::<VmFrame>(),
        TypeInfo::of::<ActivationMap>(),
        TypeInfo::of::<EcgBlock>(),
        TypeInfo::of::<Diagnosis>(),
        TypeInfo::of::<Params>(),
        TypeInfo::of::<ParamChange>(),
        TypeInfo::of::<ParamAck>(),
        TypeInfo::of::<SweepCommand>(),
        TypeInfo::of::<NodeStatus>(),
    ]
}

/// Prefix of the per-node parameter topics (`params-<node>`, published by every node).
pub const PARAMS_PREFIX: &str = "params-";

/// The type on a bus topic: the default topics, and `params-<node>` for Params.
pub fn type_for_topic(topic: &str) -> Option<TypeInfo> {
    if topic.starts_with(PARAMS_PREFIX) {
        return Some(TypeInfo::of::<Params>());
    }
    all_types().into_iter().find(|t| t.topic == topic)
}

/// The type with this MCAP schema name (`cardiotwin_msgs/msg/X`).
pub fn type_for_schema_name(name: &str) -> Option<TypeInfo> {
    all_types().into_iter().find(|t| t.schema_name() == name)
}

/// The MCAP channel topic of a bus topic: ROS 2 style, `/cardiotwin/<topic>`, with `-` made
/// `_` because ROS 2 names allow only letters, digits and underscores. The bus topic itself is
/// kept in the channel's metadata (`bus_topic`), which is what replay uses.
pub fn channel_topic(bus_topic: &str) -> String {
    format!("/cardiotwin/{}", bus_topic.replace('-', "_"))
}

/// The QoS a ROS 2 tool should offer for a topic, in rosbag2's `offered_qos_profiles` YAML
/// (metadata version 8: numeric rmw enums). Latched topics are transient-local with depth 1,
/// lossless ones reliable, the rest best effort.
pub fn offered_qos_yaml(qos: Qos) -> String {
    // rmw enums: history 1 keep-last; reliability 1 reliable, 2 best effort; durability
    // 1 transient local, 2 volatile; liveliness 1 automatic. "Never" is rmw's infinite duration.
    let depth = if qos.latched { 1 } else { 10 };
    let reliability = if qos.lossless { 1 } else { 2 };
    let durability = if qos.latched { 1 } else { 2 };
    let never = "\n    sec: 9223372036\n    nsec: 854775807";
    format!(
        "- history: 1\n  depth: {depth}\n  reliability: {reliability}\n  durability: {durability}\n  deadline:{never}\n  lifespan:{never}\n  liveliness: 1\n  liveliness_lease_duration:{never}\n  avoid_ros_namespace_conventions: false"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_default_topic_has_a_type() {
        for t in crate::ALL_TOPICS {
            let info = type_for_topic(t).expect("type for topic");
            assert_eq!(info.topic, *t);
            assert!(info.schema_text().contains("cardiotwin_msgs/Header header"));
        }
        assert_eq!(
            type_for_topic("params-ecg").map(|t| t.type_name),
            Some("Params")
        );
        assert!(type_for_topic("nonsense").is_none());
        assert_eq!(channel_topic("params-ecg"), "/cardiotwin/params_ecg");
        for t in all_types() {
            let h = t.type_hash().expect("every .msg parses");
            assert!(
                h.starts_with("RIHS01_") && h.len() == 7 + 64,
                "{}: {h}",
                t.type_name
            );
        }
    }

    #[test]
    fn restamp_changes_only_the_session() {
        let mut m = ParamChange {
            target_node: "ecg".into(),
            name: "block_samples".into(),
            value_json: "50".into(),
            request_id: 3,
            ..ParamChange::default()
        };
        m.header.schema = ParamChange::schema_id();
        m.header.session = "a".into();
        m.header.sequence = 9;
        m.header.wall_time_ns = 42;
        let out = type_for_topic("param_change")
            .expect("type")
            .restamp(&m.encode(), "b")
            .expect("restamp");
        let back = ParamChange::decode(&out).expect("decode");
        m.header.session = "b".into();
        assert_eq!(back, m);
    }
}
