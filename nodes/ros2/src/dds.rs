//! The DDS side, through ros2-client: a ROS 2 node per cardiotwin node (`/cardiotwin/<node>`),
//! each declaring that node's parameters and serving the six `rcl_interfaces` parameter
//! services, so `ros2 param set /cardiotwin/solver conductivity_scale 2.0` reaches the node
//! through the same validated path as `cardiotwin param set`; and this node's publishers, one
//! per mirrored topic, which send the bus's CDR bytes unchanged.

use std::collections::BTreeMap;
use std::net::IpAddr;
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;

use cardiotwin_msgs::{ParamDecl, Params, Qos};
use cardiotwin_runtime::{ParamClient, TypedValue};
use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::qos::{Durability, History, QosProfile, Reliability, WhenFull};
use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, ParameterValue, Publisher,
};
use serde::ser::{Serialize, SerializeTuple, Serializer};
use serde_json::Value;

/// How long a `ros2 param set` waits for the cardiotwin node's answer.
const PARAM_TIMEOUT: Duration = Duration::from_secs(5);

/// Why the DDS side could not start or publish.
#[derive(Debug, thiserror::Error)]
pub enum DdsError {
    #[error("DDS participant on domain {domain_id}: {reason}")]
    Participant { domain_id: u16, reason: String },
    #[error("ROS 2 node {node}: {reason}")]
    Node { node: String, reason: String },
    #[error("ROS 2 topic {topic}: {reason}")]
    Topic { topic: String, reason: String },
}

/// A CDR body as the bus already encoded it. RustDDS writes the encapsulation header; serde
/// then writes these bytes one by one (a tuple has no length prefix in CDR), so the sample on
/// the wire is the bus payload unchanged.
pub struct CdrBody(pub Vec<u8>);

impl std::fmt::Debug for CdrBody {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "CdrBody({} bytes)", self.0.len())
    }
}

impl Serialize for CdrBody {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(self.0.len())?;
        for b in &self.0 {
            t.serialize_element(b)?;
        }
        t.end()
    }
}

/// The ROS 2 QoS a bus topic is offered with: latched topics reliable and transient-local
/// with depth 1, lossless ones reliable, the rest best effort (what the recorder's rosbag2
/// metadata says too).
pub fn profile(qos: Qos) -> QosProfile {
    let reliability = if qos.lossless {
        Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(200)),
        }
    } else {
        Reliability::BestEffort
    };
    let durability = if qos.latched {
        Durability::TransientLocal
    } else {
        Durability::Volatile
    };
    QosProfile::publisher_default()
        .reliability(reliability)
        .durability(durability)
        .history(History::KeepLast {
            depth: crate::rmw_zenoh::history_depth(qos),
        })
}

/// A ROS 2 node name for a cardiotwin node: ROS allows letters, digits and `_` only.
pub fn ros_node_name(node: &str) -> String {
    let s: String = node
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    if s.starts_with(|c: char| c.is_ascii_digit()) {
        format!("n{s}")
    } else {
        s
    }
}

/// A declared parameter as a ROS 2 value (None: the declaration's JSON is not of its type).
pub fn to_ros(d: &ParamDecl) -> Option<ParameterValue> {
    Some(match TypedValue::of(d)? {
        TypedValue::F64(f) => ParameterValue::Double(f),
        TypedValue::I64(i) => ParameterValue::Integer(i),
        TypedValue::Bool(b) => ParameterValue::Boolean(b),
        TypedValue::Text(s) => ParameterValue::String(s),
    })
}

/// A ROS 2 value as the JSON a ParamChange carries, or why it cannot be one.
pub fn to_json(v: &ParameterValue) -> Result<Value, String> {
    let typed = match v {
        ParameterValue::Integer(i) => TypedValue::I64(*i),
        ParameterValue::Double(f) => TypedValue::F64(*f),
        ParameterValue::Boolean(b) => TypedValue::Bool(*b),
        ParameterValue::String(s) => TypedValue::Text(s.clone()),
        other => {
            return Err(format!(
                "{other:?}: cardiotwin parameters are numbers, booleans or strings"
            ));
        }
    };
    typed
        .to_json()
        .ok_or_else(|| format!("{v:?} is not a finite number"))
}

/// Every node's declared parameters as last published, shared with the ROS 2 callbacks.
pub type Declared = Arc<Mutex<BTreeMap<String, Params>>>;

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A ROS 2 `set_parameters` request for `node.name`: a no-op when the value is the one the
/// node already holds (ros2-client also calls this for the initial values), else a
/// ParamChange, answered by the node's ParamAck.
fn forward(
    client: &Mutex<ParamClient>,
    declared: &Declared,
    node: &str,
    name: &str,
    value: &ParameterValue,
) -> Result<(), String> {
    let current = lock(declared)
        .get(node)
        .and_then(|p| p.params.iter().find(|d| d.name == name).cloned());
    let Some(current) = current else {
        // ROS 2's own parameters (use_sim_time) are ros2-client's to keep.
        return Ok(());
    };
    if to_ros(&current).as_ref() == Some(value) {
        return Ok(());
    }
    let json = to_json(value)?;
    let ack = lock(client)
        .set(node, name, &json, PARAM_TIMEOUT)
        .map_err(|e| format!("sending the change to {node}: {e}"))?;
    match ack {
        Some(a) if a.accepted => {
            tracing::info!(node, param = name, %json, "set from ROS 2, applies at {}", a.applies_at);
            if let Some(d) = lock(declared)
                .get_mut(node)
                .and_then(|p| p.params.iter_mut().find(|d| d.name == name))
            {
                d.value_json = json.to_string();
            }
            Ok(())
        }
        Some(a) => Err(format!("{node} refused {name} = {json}: {}", a.reason)),
        None => Err(format!(
            "{node} did not answer within {} s",
            PARAM_TIMEOUT.as_secs()
        )),
    }
}

/// One ROS 2 node standing for a cardiotwin node, with the thread that runs its spinner
/// (parameter services, parameter events).
struct RosNode {
    node: Node,
    spinner: Option<JoinHandle<()>>,
}

/// The DDS participant with a ROS 2 node per cardiotwin node and the mirrored topics'
/// publishers on this node's own ROS 2 node.
pub struct DdsBridge {
    context: Context,
    namespace: String,
    own: String,
    nodes: BTreeMap<String, RosNode>,
    publishers: BTreeMap<String, Publisher<CdrBody>>,
    client: Arc<Mutex<ParamClient>>,
    declared: Declared,
}

impl std::fmt::Debug for DdsBridge {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DdsBridge")
            .field("nodes", &self.nodes.keys().collect::<Vec<_>>())
            .field("publishers", &self.publishers.keys().collect::<Vec<_>>())
            .finish()
    }
}

impl DdsBridge {
    /// A participant on `domain_id` that discovers and sends only on `interfaces` (RustDDS
    /// otherwise multicasts on every interface).
    pub fn new(
        domain_id: u16,
        interfaces: &[IpAddr],
        namespace: &str,
        client: ParamClient,
        declared: Declared,
    ) -> Result<Self, DdsError> {
        let participant = DomainParticipantBuilder::new(domain_id)
            .with_only_networks(interfaces.iter().copied())
            .build()
            .map_err(|e| DdsError::Participant {
                domain_id,
                reason: e.to_string(),
            })?;
        let context =
            Context::from_domain_participant(participant).map_err(|e| DdsError::Participant {
                domain_id,
                reason: e.to_string(),
            })?;
        Ok(Self {
            context,
            namespace: namespace.to_string(),
            own: String::new(),
            nodes: BTreeMap::new(),
            publishers: BTreeMap::new(),
            client: Arc::new(Mutex::new(client)),
            declared,
        })
    }

    /// The ROS 2 node of `params.node` with its parameters, created on first sight; later
    /// calls bring the ROS 2 values up to date with the node's.
    pub fn declare(&mut self, params: &Params) -> Result<(), DdsError> {
        let node = params.node.clone();
        let previous = lock(&self.declared).insert(node.clone(), params.clone());
        if let Some(ros) = self.nodes.get(&node) {
            for d in &params.params {
                let Some(v) = to_ros(d) else { continue };
                let unchanged = previous
                    .as_ref()
                    .and_then(|p| p.params.iter().find(|x| x.name == d.name))
                    .is_some_and(|x| x.value_json == d.value_json);
                if !unchanged && ros.node.get_parameter(&d.name).as_ref() != Some(&v) {
                    // The declared map holds the new value already, so the set action is a no-op.
                    if let Err(e) = ros.node.set_parameter(&d.name, v) {
                        tracing::warn!(node, param = d.name, "ROS 2 value not updated: {e}");
                    }
                }
            }
            return Ok(());
        }
        let mut options = NodeOptions::new().enable_rosout(false);
        for d in &params.params {
            match to_ros(d) {
                Some(v) => options = options.declare_parameter(&d.name, v),
                None => tracing::warn!(
                    node,
                    param = d.name,
                    "not declared to ROS 2: value {} is not a {}",
                    d.value_json,
                    d.type_
                ),
            }
        }
        let (client, declared, target) = (self.client.clone(), self.declared.clone(), node.clone());
        options = options.parameter_set_action(Box::new(move |name, value| {
            forward(&client, &declared, &target, name, value)
        }));
        let ros_name = ros_node_name(&node);
        let name = NodeName::new(&self.namespace, &ros_name).map_err(|e| DdsError::Node {
            node: node.clone(),
            reason: format!("{ros_name:?} is no ROS 2 node name: {e}"),
        })?;
        let mut ros = self
            .context
            .new_node(name, options)
            .map_err(|e| DdsError::Node {
                node: node.clone(),
                reason: format!("{e:?}"),
            })?;
        let spinner = ros.spinner().map_err(|e| DdsError::Node {
            node: node.clone(),
            reason: format!("spinner: {e}"),
        })?;
        let thread = std::thread::Builder::new()
            .name(format!("ros2-spin-{ros_name}"))
            .spawn(move || {
                if let Err(e) = futures::executor::block_on(spinner.spin()) {
                    tracing::warn!("ROS 2 spinner stopped: {e:?}");
                }
            })
            .map_err(|e| DdsError::Node {
                node: node.clone(),
                reason: format!("spinner thread: {e}"),
            })?;
        tracing::info!(
            "ROS 2 node {}/{ros_name} with {} parameters",
            self.namespace,
            params.params.len()
        );
        self.nodes.insert(
            node,
            RosNode {
                node: ros,
                spinner: Some(thread),
            },
        );
        Ok(())
    }

    /// Makes `params.node` this bridge's own ROS 2 node, the one that publishes.
    pub fn declare_own(&mut self, params: &Params) -> Result<(), DdsError> {
        self.own = params.node.clone();
        self.declare(params)
    }

    /// A publisher for `ros_topic` (`/cardiotwin/ecg`) of type `cardiotwin_msgs/msg/<type_name>`.
    pub fn advertise(
        &mut self,
        ros_topic: &str,
        type_name: &str,
        qos: Qos,
    ) -> Result<(), DdsError> {
        if self.publishers.contains_key(ros_topic) {
            return Ok(());
        }
        let terr = |reason: String| DdsError::Topic {
            topic: ros_topic.to_string(),
            reason,
        };
        let (ns, base) = ros_topic
            .rsplit_once('/')
            .ok_or_else(|| terr("not an absolute ROS 2 name".into()))?;
        let name = Name::new(if ns.is_empty() { "/" } else { ns }, base)
            .map_err(|e| terr(format!("{e}")))?;
        let own = self
            .nodes
            .get_mut(&self.own)
            .ok_or_else(|| terr("the bridge's own ROS 2 node is not declared".into()))?;
        let profile = profile(qos);
        let topic = own
            .node
            .create_topic(
                &name,
                MessageTypeName::new("cardiotwin_msgs", type_name),
                &profile,
            )
            .map_err(|e| terr(e.to_string()))?;
        let publisher = own
            .node
            .create_publisher(&topic, Some(profile))
            .map_err(|e| terr(e.to_string()))?;
        self.publishers.insert(ros_topic.to_string(), publisher);
        Ok(())
    }

    /// Sends one bus payload (CDR with its 4-byte encapsulation header) on `ros_topic`.
    pub fn publish(&self, ros_topic: &str, cdr: &[u8]) -> Result<(), DdsError> {
        let p = self
            .publishers
            .get(ros_topic)
            .ok_or_else(|| DdsError::Topic {
                topic: ros_topic.to_string(),
                reason: "never advertised".into(),
            })?;
        let body = cdr.get(4..).unwrap_or_default().to_vec();
        p.publish(CdrBody(body)).map_err(|e| DdsError::Topic {
            topic: ros_topic.to_string(),
            reason: format!("write: {e}"),
        })
    }

    /// The ROS 2 nodes standing for cardiotwin nodes, by cardiotwin name.
    pub fn node_names(&self) -> Vec<String> {
        self.nodes.keys().cloned().collect()
    }
}

impl Drop for DdsBridge {
    fn drop(&mut self) {
        self.publishers.clear();
        // Dropping a node tells its spinner to stop; then the thread can be joined.
        for (_, RosNode { node, spinner }) in std::mem::take(&mut self.nodes) {
            drop(node);
            if let Some(t) = spinner {
                let _ = t.join();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decl(name: &str, type_: &str, value_json: &str) -> ParamDecl {
        ParamDecl {
            name: name.into(),
            type_: type_.into(),
            value_json: value_json.into(),
            ..ParamDecl::default()
        }
    }

    #[test]
    fn declarations_become_typed_ros_values() {
        assert_eq!(
            to_ros(&decl("s", "f64", "2.5")),
            Some(ParameterValue::Double(2.5))
        );
        assert_eq!(
            to_ros(&decl("n", "i64", "3")),
            Some(ParameterValue::Integer(3))
        );
        assert_eq!(
            to_ros(&decl("b", "bool", "true")),
            Some(ParameterValue::Boolean(true))
        );
        assert_eq!(
            to_ros(&decl("t", "string", "\"female\"")),
            Some(ParameterValue::String("female".into()))
        );
        assert_eq!(to_ros(&decl("bad", "i64", "\"x\"")), None);
        assert_eq!(to_json(&ParameterValue::Double(1.5)), Ok(Value::from(1.5)));
        assert!(to_json(&ParameterValue::Double(f64::NAN)).is_err());
        assert!(to_json(&ParameterValue::BooleanArray(vec![true])).is_err());
    }

    #[test]
    fn node_names_are_ros_names() {
        assert_eq!(ros_node_name("worker-1"), "worker_1");
        assert_eq!(ros_node_name("2nd"), "n2nd");
        assert_eq!(ros_node_name("solver"), "solver");
    }

    #[test]
    fn profiles_follow_the_bus_qos() {
        let latched = profile(Qos {
            latched: true,
            lossless: true,
            large: false,
        });
        assert_eq!(latched.durability, Durability::TransientLocal);
        assert_eq!(latched.history, History::KeepLast { depth: 1 });
        let status = profile(Qos {
            latched: false,
            lossless: false,
            large: false,
        });
        assert_eq!(status.reliability, Reliability::BestEffort);
    }
}
