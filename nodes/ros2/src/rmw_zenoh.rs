//! Publishing the way ROS 2's Zenoh middleware (rmw_zenoh, Jazzy and later) does, so ROS 2
//! nodes running `RMW_IMPLEMENTATION=rmw_zenoh_cpp` receive cardiotwin topics with no bridge:
//! - data on `<domain>/<topic>/<dds type>/<RIHS01 hash>` (the topic without its leading `/`),
//!   as CDR with the encapsulation header;
//! - each sample with an attachment of 33 bytes: sequence number (i64 LE), source timestamp
//!   (i64 LE, ns since the epoch), 16 (the GID's length as Zenoh's serializer writes it) and
//!   the publisher's 16-byte GID;
//! - the graph as liveliness tokens under `@ros2_lv/<domain>/<zid>/...`: one `NN` per node,
//!   one `MP` per publisher with its type, hash and QoS;
//! - zenoh-ext advanced publishers, the latched topics with a cache of their last sample, so a
//!   transient-local subscriber that joins later still gets the anatomy and the electrodes.
//!
//! The key layout and token grammar follow rmw_zenoh's design document; the pure parts are
//! here so they are unit-tested without a session.

use std::collections::HashMap;

use cardiotwin_msgs::Qos;
use cardiotwin_runtime::BusError;
use cardiotwin_runtime::bus::ZenohConfig;
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::qos::CongestionControl;
use zenoh_ext::{AdvancedPublisher, AdvancedPublisherBuilderExt, CacheConfig};

/// rmw_zenoh's liveliness admin space.
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// A name in a liveliness key: `/` becomes `%`, and an empty name is `%` (Zenoh key chunks
/// cannot be empty).
pub fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".into()
    } else {
        name.replace('/', "%")
    }
}

/// `<domain>/<topic>/<dds type>/<hash>`, the key a topic's samples are put on.
pub fn topic_key(domain_id: u32, ros_topic: &str, dds_type: &str, type_hash: &str) -> String {
    format!(
        "{domain_id}/{}/{dds_type}/{type_hash}",
        ros_topic.trim_matches('/')
    )
}

/// rmw_zenoh's QoS string: `<reliability>:<durability>:<history>,<depth>:<deadline>:
/// <lifespan>:<liveliness>,<lease>`, each policy left empty when it is rmw's default
/// (reliable, volatile, keep-last, infinite durations, automatic liveliness); the depth is
/// always written.
pub fn qos_string(qos: Qos) -> String {
    let reliability = if qos.lossless { "" } else { "2" };
    let durability = if qos.latched { "1" } else { "" };
    format!("{reliability}:{durability}:,{}:,:,:,,", history_depth(qos))
}

/// The keep-last depth a topic is offered with (the recorder's rosbag2 metadata says the same).
pub fn history_depth(qos: Qos) -> usize {
    if qos.latched { 1 } else { 10 }
}

/// The 33-byte attachment of every sample.
pub fn attachment(sequence: i64, timestamp_ns: i64, gid: &[u8; 16]) -> Vec<u8> {
    let mut a = Vec::with_capacity(33);
    a.extend_from_slice(&sequence.to_le_bytes());
    a.extend_from_slice(&timestamp_ns.to_le_bytes());
    a.push(16);
    a.extend_from_slice(gid);
    a
}

/// Who a token belongs to: the session, the node within it, the ROS names.
#[derive(Debug, Clone)]
pub struct NodeIds {
    pub domain_id: u32,
    /// The Zenoh session id, as the session prints it.
    pub zid: String,
    pub node_id: u64,
    /// `/cardiotwin`.
    pub namespace: String,
    pub node_name: String,
}

impl NodeIds {
    /// `@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>`.
    pub fn node_token(&self) -> String {
        format!(
            "{ADMIN_SPACE}/{}/{}/{}/{}/NN/%/{}/{}",
            self.domain_id,
            self.zid,
            self.node_id,
            self.node_id,
            mangle(&self.namespace),
            mangle(&self.node_name)
        )
    }

    /// `.../<nid>/<eid>/MP/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>`.
    pub fn publisher_token(
        &self,
        entity_id: u64,
        ros_topic: &str,
        dds_type: &str,
        type_hash: &str,
        qos: Qos,
    ) -> String {
        format!(
            "{ADMIN_SPACE}/{}/{}/{}/{entity_id}/MP/%/{}/{}/{}/{dds_type}/{type_hash}/{}",
            self.domain_id,
            self.zid,
            self.node_id,
            mangle(&self.namespace),
            mangle(&self.node_name),
            mangle(ros_topic),
            qos_string(qos)
        )
    }
}

/// A 16-byte GID unique to this session's entity: the session id's bytes, then the entity id.
pub fn gid(zid: &[u8], entity_id: u64) -> [u8; 16] {
    let mut g = [0u8; 16];
    for (i, b) in zid.iter().take(8).enumerate() {
        g[i] = *b;
    }
    g[8..].copy_from_slice(&entity_id.to_le_bytes());
    g
}

/// A session configured as rmw_zenoh configures its own: `config`'s endpoints (multicast
/// scouting off) and timestamping on, which the advanced publishers' caches need.
pub fn open_session(config: &ZenohConfig) -> Result<zenoh::Session, BusError> {
    let mut c = config.to_zenoh()?;
    c.insert_json5("timestamping/enabled", "true")
        .map_err(|e| BusError::ZenohConfig(format!("timestamping/enabled: {e}")))?;
    zenoh::open(c)
        .wait()
        .map_err(|e| BusError::ZenohConfig(format!("opening a session with {config:?}: {e}")))
}

/// One topic published rmw_zenoh's way.
struct RmwPublisher {
    publisher: AdvancedPublisher<'static>,
    _token: zenoh::liveliness::LivelinessToken,
    gid: [u8; 16],
    sequence: i64,
}

/// What a topic needs to be published: its ROS name, DDS type, hash and QoS.
#[derive(Debug, Clone)]
pub struct TopicType {
    pub ros_topic: String,
    pub dds_type: String,
    pub type_hash: String,
    pub qos: Qos,
}

/// A Zenoh session that speaks rmw_zenoh: a node token and a publisher per mirrored topic.
pub struct RmwZenoh {
    session: zenoh::Session,
    ids: NodeIds,
    _node_token: zenoh::liveliness::LivelinessToken,
    publishers: HashMap<String, RmwPublisher>,
    next_entity: u64,
}

fn zerr(op: &'static str, topic: &str, e: impl std::fmt::Display) -> BusError {
    BusError::Zenoh {
        op,
        topic: topic.to_string(),
        reason: e.to_string(),
    }
}

impl std::fmt::Debug for RmwZenoh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RmwZenoh")
            .field("ids", &self.ids)
            .field("publishers", &self.publishers.keys().collect::<Vec<_>>())
            .finish()
    }
}

impl RmwZenoh {
    /// Declares the node on `session` (its `NN` token).
    pub fn new(
        session: zenoh::Session,
        domain_id: u32,
        namespace: &str,
        node_name: &str,
    ) -> Result<Self, BusError> {
        let ids = NodeIds {
            domain_id,
            zid: session.zid().to_string(),
            node_id: 0,
            namespace: namespace.to_string(),
            node_name: node_name.to_string(),
        };
        let key = ids.node_token();
        let token = session
            .liveliness()
            .declare_token(key.clone())
            .wait()
            .map_err(|e| zerr("declare liveliness token", &key, e))?;
        Ok(Self {
            session,
            ids,
            _node_token: token,
            publishers: HashMap::new(),
            next_entity: 1,
        })
    }

    pub fn ids(&self) -> &NodeIds {
        &self.ids
    }

    /// Declares `topic`'s publisher and its `MP` token (once per ROS topic).
    pub fn advertise(&mut self, t: &TopicType) -> Result<(), BusError> {
        if self.publishers.contains_key(&t.ros_topic) {
            return Ok(());
        }
        let entity_id = self.next_entity;
        self.next_entity += 1;
        let key = topic_key(self.ids.domain_id, &t.ros_topic, &t.dds_type, &t.type_hash);
        let congestion = if t.qos.lossless {
            CongestionControl::Block
        } else {
            CongestionControl::Drop
        };
        // An advanced publisher, as rmw_zenoh declares them: transient-local subscribers find
        // it (publisher detection) and query its cache for what they missed.
        let builder = self
            .session
            .declare_publisher(key.clone())
            .congestion_control(congestion)
            .publisher_detection();
        let builder = if t.qos.latched {
            builder.cache(CacheConfig::default().max_samples(history_depth(t.qos)))
        } else {
            builder
        };
        let publisher = builder
            .wait()
            .map_err(|e| zerr("declare publisher", &key, e))?;
        let token_key =
            self.ids
                .publisher_token(entity_id, &t.ros_topic, &t.dds_type, &t.type_hash, t.qos);
        let token = self
            .session
            .liveliness()
            .declare_token(token_key.clone())
            .wait()
            .map_err(|e| zerr("declare liveliness token", &token_key, e))?;
        let zid = self.session.zid().to_le_bytes();
        self.publishers.insert(
            t.ros_topic.clone(),
            RmwPublisher {
                publisher,
                _token: token,
                gid: gid(&zid, entity_id),
                sequence: 0,
            },
        );
        Ok(())
    }

    /// Puts one CDR payload (with its encapsulation header) on an advertised topic.
    pub fn publish(
        &mut self,
        ros_topic: &str,
        cdr: &[u8],
        timestamp_ns: i64,
    ) -> Result<(), BusError> {
        let Some(p) = self.publishers.get_mut(ros_topic) else {
            return Err(zerr("publish", ros_topic, "topic was never advertised"));
        };
        p.sequence += 1;
        let a = attachment(p.sequence, timestamp_ns, &p.gid);
        p.publisher
            .put(cdr.to_vec())
            .attachment(ZBytes::from(a))
            .wait()
            .map_err(|e| zerr("put", ros_topic, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LATCHED: Qos = Qos {
        latched: true,
        lossless: true,
        large: false,
    };
    const STREAM: Qos = Qos {
        latched: false,
        lossless: false,
        large: false,
    };

    #[test]
    fn keys_follow_rmw_zenoh() {
        assert_eq!(
            topic_key(
                0,
                "/cardiotwin/ecg",
                "cardiotwin_msgs::msg::dds_::EcgBlock_",
                "RIHS01_ab"
            ),
            "0/cardiotwin/ecg/cardiotwin_msgs::msg::dds_::EcgBlock_/RIHS01_ab"
        );
        let ids = NodeIds {
            domain_id: 3,
            zid: "aac3178e".into(),
            node_id: 0,
            namespace: "/cardiotwin".into(),
            node_name: "ros2".into(),
        };
        assert_eq!(
            ids.node_token(),
            "@ros2_lv/3/aac3178e/0/0/NN/%/%cardiotwin/ros2"
        );
        assert_eq!(
            ids.publisher_token(2, "/cardiotwin/anatomy", "T_", "RIHS01_cd", LATCHED),
            "@ros2_lv/3/aac3178e/0/2/MP/%/%cardiotwin/ros2/%cardiotwin%anatomy/T_/RIHS01_cd/:1:,1:,:,:,,"
        );
    }

    #[test]
    fn qos_strings_leave_defaults_empty() {
        assert_eq!(qos_string(LATCHED), ":1:,1:,:,:,,");
        assert_eq!(qos_string(STREAM), "2::,10:,:,:,,");
        let reliable = Qos {
            lossless: true,
            ..STREAM
        };
        assert_eq!(qos_string(reliable), "::,10:,:,:,,");
    }

    #[test]
    fn attachment_is_33_bytes_little_endian() {
        let a = attachment(5, 1_700_000_000_000_000_000, &[7; 16]);
        assert_eq!(a.len(), 33);
        assert_eq!(&a[..8], &5i64.to_le_bytes());
        assert_eq!(&a[8..16], &1_700_000_000_000_000_000i64.to_le_bytes());
        assert_eq!(a[16], 16);
        assert_eq!(&a[17..], &[7; 16]);
        let g = gid(&[1, 2, 3, 4, 5, 6, 7, 8, 9], 2);
        assert_eq!(&g[..8], &[1, 2, 3, 4, 5, 6, 7, 8]);
        assert_eq!(&g[8..], &2u64.to_le_bytes());
        assert_eq!(mangle(""), "%");
    }
}
