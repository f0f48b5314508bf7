//! The ros2 node: a cardiotwin session seen by ROS 2 tools with no code written for it.
//!
//! It subscribes to the session like the recorder does and
//! - over DDS (ros2-client on RustDDS) mirrors the chosen topics as `/cardiotwin/<topic>`
//!   with their ROS 2 types (`cardiotwin_msgs/msg/EcgBlock`, ...), reliable and
//!   transient-local for the latched ones, and stands up a ROS 2 node `/cardiotwin/<node>` per
//!   cardiotwin node declaring its parameters: `ros2 param set` becomes a ParamChange that the
//!   node validates, and a refusal comes back as the service's failure reason;
//! - over Zenoh, when `rmw_zenoh` is on, publishes the same topics with rmw_zenoh's key
//!   expressions, attachments, liveliness tokens and type hashes (see [`rmw_zenoh`]), so ROS 2
//!   nodes on `rmw_zenoh_cpp` receive them directly.
//!
//! The payloads are the bus's CDR bytes unchanged: the `.msg` files under `msgs/ros/` are the
//! types, and `msgs` tests that the Rust fields agree with them.
//!
//! Both sides stay on loopback unless the launch file names other interfaces or endpoints.

pub mod dds;
pub mod rmw_zenoh;

use std::collections::{BTreeMap, BTreeSet};
use std::net::IpAddr;
use std::time::Duration;

use cardiotwin_msgs::params::NodeParams;
use cardiotwin_msgs::topics::{PARAMS_PREFIX, TypeInfo, all_types, channel_topic, type_for_topic};
use cardiotwin_msgs::{Message, NodeStatus, Params};
use cardiotwin_runtime::bus::{ZenohConfig, ZenohMode, check_name};
use cardiotwin_runtime::readers::{DRAIN_LIMIT, Incoming, Readers};
use cardiotwin_runtime::{
    NodeContext, NodeError, NodeProgress, NodeState, ParamClient, ParamSpec, comma_list,
};

use crate::dds::{DdsBridge, Declared};
use crate::rmw_zenoh::{RmwZenoh, TopicType};

pub const KIND: &str = "ros2";

/// The ROS 2 namespace every cardiotwin name lives under.
pub const NAMESPACE: &str = "/cardiotwin";

/// The bus topics mirrored unless the launch file says otherwise (Vm frames are megabytes a
/// frame: ask for `vm` by name).
pub const DEFAULT_TOPICS: &str = "anatomy,electrodes,activation,ecg,diagnosis,status";

cardiotwin_msgs::node_params! {
    /// The ROS 2 bridge's parameters.
    pub struct Ros2Params for "ros2" {
        /// comma-separated bus topics mirrored to ROS 2 as /cardiotwin/<topic>
        topics: String = DEFAULT_TOPICS, Restart;
        /// the ROS 2 distribution of the peers: jazzy or kilted (the conventions this build
        /// speaks: 16-byte GIDs, REP-2016 type hashes); humble is refused
        distro: String = "kilted", Restart;
        /// ROS_DOMAIN_ID of the peers
        domain_id: i64 = 0, Restart, min 0, max 232;
        /// mirror over DDS (ros2-client) and serve the nodes' parameters as ROS 2 parameters
        dds: bool = true, Restart;
        /// comma-separated addresses of the interfaces DDS discovers and sends on; 127.0.0.1
        /// keeps ROS 2 traffic on this host
        dds_interfaces: String = "127.0.0.1", Restart;
        /// also publish the topics the way rmw_zenoh does (key expressions, attachments,
        /// liveliness tokens, type hashes)
        rmw_zenoh: bool = false, Restart;
        /// comma-separated Zenoh endpoints to connect to for rmw_zenoh (its router listens on
        /// 7447)
        zenoh_connect: String = "tcp/127.0.0.1:7447", Restart;
        /// comma-separated Zenoh endpoints to listen on for rmw_zenoh peers; empty: none
        zenoh_listen: String = "", Restart;
    }
}

pub fn param_specs() -> Vec<ParamSpec> {
    Ros2Params::specs()
}

/// A cardiotwin node's parameters on DDS and the mirrored topics, or why the settings are wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    pub topics: Vec<String>,
    pub domain_id: u32,
    pub dds_interfaces: Option<Vec<IpAddr>>,
    pub rmw_zenoh: Option<ZenohConfig>,
}

fn input(what: &str, reason: String) -> NodeError {
    NodeError::Input {
        what: format!("parameter {what}"),
        reason,
    }
}

/// Whether peers of `distro` speak what this build speaks.
pub fn check_distro(distro: &str) -> Result<(), String> {
    match distro {
        "iron" | "jazzy" | "kilted" | "lyrical" | "rolling" => Ok(()),
        "humble" | "galactic" => Err(format!(
            "{distro} uses 24-byte GIDs and no type hashes; this build speaks the Jazzy/Kilted conventions (ros2-client's kilted feature)"
        )),
        other => Err(format!(
            "{other:?} is no ROS 2 distribution this node knows: expected jazzy or kilted"
        )),
    }
}

impl Settings {
    pub fn from_params(store: &cardiotwin_runtime::ParamStore) -> Result<Self, NodeError> {
        let p: Ros2Params = store.typed()?;
        check_distro(&p.distro).map_err(|r| input("distro", r))?;
        let topics = comma_list(&p.topics);
        if topics.is_empty() {
            return Err(input("topics", "names no topic".into()));
        }
        for t in &topics {
            if type_for_topic(t).is_none() {
                let known: Vec<&str> = all_types().iter().map(|t| t.topic).collect();
                return Err(input(
                    "topics",
                    format!(
                        "{t:?} is no cardiotwin topic: expected some of {}",
                        known.join(", ")
                    ),
                ));
            }
        }
        let domain_id = u32::try_from(p.domain_id)
            .map_err(|_| input("domain_id", format!("{}: expected 0 to 232", p.domain_id)))?;
        let dds_interfaces = if p.dds {
            let addrs = comma_list(&p.dds_interfaces)
                .iter()
                .map(|a| {
                    a.parse::<IpAddr>()
                        .map_err(|e| input("dds_interfaces", format!("{a:?}: {e}")))
                })
                .collect::<Result<Vec<_>, _>>()?;
            if addrs.is_empty() {
                return Err(input("dds_interfaces", "names no interface address".into()));
            }
            Some(addrs)
        } else {
            None
        };
        let rmw_zenoh = p.rmw_zenoh.then(|| ZenohConfig {
            mode: ZenohMode::Peer,
            listen: comma_list(&p.zenoh_listen),
            connect: comma_list(&p.zenoh_connect),
            config_file: None,
            gossip: true,
        });
        if dds_interfaces.is_none() && rmw_zenoh.is_none() {
            return Err(input(
                "dds, rmw_zenoh",
                "both off: the node would mirror nothing".into(),
            ));
        }
        Ok(Self {
            topics,
            domain_id,
            dds_interfaces,
            rmw_zenoh,
        })
    }
}

/// One bus subscription of the node.
struct Sub {
    topic: String,
    info: TypeInfo,
    /// Mirrored to ROS 2 (params-<node> topics are read for their parameters only).
    mirrored: bool,
}

struct Bridge {
    dds: Option<DdsBridge>,
    zenoh: Option<RmwZenoh>,
    subs: Vec<Sub>,
    readers: Readers,
    param_nodes: BTreeSet<String>,
    sent: u64,
    invalid: u64,
    /// Send failures by ROS topic, logged once each.
    failed: BTreeMap<String, u64>,
}

fn dds_err(e: dds::DdsError) -> NodeError {
    NodeError::Compute(e.to_string())
}

impl Bridge {
    fn subscribe(
        &mut self,
        ctx: &NodeContext,
        topic: &str,
        mirrored: bool,
    ) -> Result<(), NodeError> {
        let info = type_for_topic(topic)
            .ok_or_else(|| input("topics", format!("{topic:?} is no cardiotwin topic")))?;
        let raw =
            ctx.bus
                .raw_subscriber(topic, info.qos, if info.qos.large { 1 << 20 } else { 4096 })?;
        if mirrored {
            let ros_topic = channel_topic(topic);
            if let Some(d) = &mut self.dds {
                d.advertise(&ros_topic, info.type_name, info.qos)
                    .map_err(dds_err)?;
            }
            if let Some(z) = &mut self.zenoh {
                let type_hash = type_hash_of(&info)?;
                z.advertise(&TopicType {
                    ros_topic,
                    dds_type: info.dds_type_name(),
                    type_hash,
                    qos: info.qos,
                })?;
            }
        }
        let idx = self.subs.len();
        self.subs.push(Sub {
            topic: topic.to_string(),
            info,
            mirrored,
        });
        self.readers.spawn(idx, raw, None);
        Ok(())
    }

    fn subscribe_params_of(&mut self, ctx: &NodeContext, node: &str) -> Result<(), NodeError> {
        let topic = format!("{PARAMS_PREFIX}{node}");
        if self.dds.is_none()
            || check_name(&topic).is_err()
            || self.readers.is_stopped()
            || !self.param_nodes.insert(node.to_string())
        {
            return Ok(());
        }
        self.subscribe(ctx, &topic, false)
    }

    fn handle(&mut self, ctx: &NodeContext, m: Incoming) -> Result<(), NodeError> {
        let Some(sub) = self.subs.get(m.sub) else {
            return Ok(());
        };
        let (topic, info, mirrored) = (sub.topic.clone(), sub.info, sub.mirrored);
        let header = match info.header_of(&m.bytes) {
            Ok(h) => h,
            Err(why) => {
                self.invalid += 1;
                tracing::warn!(
                    topic,
                    "skipped a payload that is not a valid message: {why}"
                );
                return Ok(());
            }
        };
        match info.type_name {
            "NodeStatus" => {
                if let Ok(s) = NodeStatus::decode(&m.bytes) {
                    self.subscribe_params_of(ctx, &s.node)?;
                }
            }
            "Params" => {
                if let (Ok(p), Some(d)) = (Params::decode(&m.bytes), &mut self.dds) {
                    d.declare(&p).map_err(dds_err)?;
                }
            }
            _ => {}
        }
        if !mirrored {
            return Ok(());
        }
        let ros_topic = channel_topic(&topic);
        if let Some(d) = &self.dds
            && let Err(e) = d.publish(&ros_topic, &m.bytes)
        {
            self.note_failure(&ros_topic, &e.to_string());
        }
        if let Some(z) = &mut self.zenoh
            && let Err(e) = z.publish(&ros_topic, &m.bytes, header.wall_time_ns)
        {
            self.note_failure(&ros_topic, &e.to_string());
        }
        self.sent += 1;
        Ok(())
    }

    fn note_failure(&mut self, ros_topic: &str, why: &str) {
        let n = self.failed.entry(ros_topic.to_string()).or_default();
        *n += 1;
        if *n == 1 {
            tracing::warn!(
                topic = ros_topic,
                "not sent to ROS 2: {why} (counted in the status from now on)"
            );
        }
    }
}

fn type_hash_of(info: &TypeInfo) -> Result<String, NodeError> {
    info.type_hash()
        .map_err(|e| NodeError::Compute(format!("{}: no type hash: {e}", info.schema_name())))
}

/// Mirrors the session to ROS 2 until shutdown.
pub fn run(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let settings = Settings::from_params(&ctx.params)?;
    let declared: Declared = Declared::default();
    let dds = match &settings.dds_interfaces {
        Some(interfaces) => {
            let domain = u16::try_from(settings.domain_id).unwrap_or_default();
            let client = ParamClient::new(&ctx.bus)?;
            let mut d = DdsBridge::new(domain, interfaces, NAMESPACE, client, declared.clone())
                .map_err(dds_err)?;
            // RustDDS binds its UDP sockets to 0.0.0.0 whatever `with_only_networks` says (it
            // only limits what the participant announces and where it multicasts); ros2-client
            // offers no bind address. Say so: this is the one socket of a session off loopback.
            tracing::warn!(
                "DDS receives on every interface: RustDDS binds its discovery and data UDP ports (domain {domain}) to 0.0.0.0; dds = false keeps the node on loopback (rmw_zenoh only), or run it in a network namespace"
            );
            let mut own = ctx.params.to_msg();
            own.node = ctx.name().to_string();
            d.declare_own(&own).map_err(dds_err)?;
            Some(d)
        }
        None => None,
    };
    let zenoh = match &settings.rmw_zenoh {
        Some(config) => {
            let session = rmw_zenoh::open_session(config)?;
            Some(RmwZenoh::new(
                session,
                settings.domain_id,
                NAMESPACE,
                &dds::ros_node_name(ctx.name()),
            )?)
        }
        None => None,
    };
    let mut bridge = Bridge {
        dds,
        zenoh,
        subs: Vec::new(),
        readers: Readers::default(),
        param_nodes: BTreeSet::new(),
        sent: 0,
        invalid: 0,
        failed: BTreeMap::new(),
    };
    let result = serve(ctx, &mut bridge, &settings);
    let mut readers = std::mem::replace(&mut bridge.readers, Readers::stopped());
    let left = readers.drain(DRAIN_LIMIT, |m| {
        if let Err(e) = bridge.handle(ctx, m) {
            tracing::warn!("while stopping: {e}");
        }
    });
    if left > 0 {
        tracing::warn!("{left} reader(s) still busy when the ros2 node stopped");
    }
    result
}

fn serve(ctx: &mut NodeContext, bridge: &mut Bridge, settings: &Settings) -> Result<(), NodeError> {
    for t in &settings.topics {
        bridge.subscribe(ctx, t, true)?;
    }
    if !settings.topics.iter().any(|t| t == "status") {
        bridge.subscribe(ctx, "status", false)?;
    }
    let own = ctx.name().to_string();
    bridge.param_nodes.insert(own);
    let sides = match (&bridge.dds, &bridge.zenoh) {
        (Some(_), Some(_)) => "DDS and rmw_zenoh",
        (Some(_), None) => "DDS",
        _ => "rmw_zenoh",
    };
    let what = format!(
        "mirroring {} topics to ROS 2 over {sides} (domain {})",
        settings.topics.len(),
        settings.domain_id
    );
    tracing::info!("{what}: {}", settings.topics.join(", "));
    ctx.report(
        NodeState::Running,
        NodeProgress {
            message: what.clone(),
            ..NodeProgress::default()
        },
    )?;
    while !ctx.should_stop() {
        if let Some(m) = bridge.readers.recv(Duration::from_millis(50)) {
            bridge.handle(ctx, m)?;
        }
        bridge.readers.check()?;
        let (sent, failed, invalid) = (
            bridge.sent,
            bridge.failed.values().sum::<u64>(),
            bridge.invalid,
        );
        let nodes = bridge.dds.as_ref().map_or(0, |d| d.node_names().len());
        ctx.tick(
            || NodeProgress {
                message: format!(
                    "{what}: {sent} messages, {failed} sends failed, {invalid} invalid payloads, {nodes} nodes' parameters"
                ),
                ..NodeProgress::default()
            },
            Duration::from_secs(1),
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use cardiotwin_runtime::ParamStore;
    use serde_json::json;

    fn store(values: serde_json::Value) -> ParamStore {
        let map = values.as_object().cloned().unwrap_or_default();
        ParamStore::new("ros2", param_specs())
            .with_values(&map)
            .expect("valid values")
    }

    #[test]
    fn settings_default_to_dds_on_loopback() {
        let s = Settings::from_params(&store(json!({}))).expect("defaults");
        assert_eq!(s.dds_interfaces, Some(vec![IpAddr::from([127, 0, 0, 1])]));
        assert!(s.rmw_zenoh.is_none());
        assert!(s.topics.contains(&"ecg".to_string()));
        let z = Settings::from_params(&store(json!({"rmw_zenoh": true, "dds": false})))
            .expect("zenoh only");
        let c = z.rmw_zenoh.expect("zenoh");
        assert_eq!(c.connect, ["tcp/127.0.0.1:7447"]);
        assert!(c.listen.is_empty());
    }

    #[test]
    fn bad_settings_are_named() {
        let e = |v| {
            Settings::from_params(&store(v))
                .expect_err("refused")
                .to_string()
        };
        assert!(e(json!({"topics": "ecg,heartbeat"})).contains("heartbeat"));
        assert!(e(json!({"distro": "humble"})).contains("humble"));
        assert!(e(json!({"distro": "hydro"})).contains("hydro"));
        assert!(e(json!({"dds_interfaces": "lo"})).contains("dds_interfaces"));
        assert!(e(json!({"dds": false})).contains("mirror nothing"));
        assert!(e(json!({"topics": " , "})).contains("topics"));
    }
}
