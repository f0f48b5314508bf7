//! What every cardiotwin node stands on: the bus (iceoryx2, Zenoh, in-process), declared
//! parameters, the node context (status, shutdown) and the options every node shares.

pub mod bus;
pub mod introspect;
pub mod node;
pub mod param_client;
pub mod readers;
pub mod stream;

pub use bus::{Bus, BusError, Publisher, Subscriber, TransportKind, ZenohConfig, ZenohMode};
pub use cardiotwin_msgs::params::{
    self as params, AppliesAt, NodeParams, ParamError, ParamKind, ParamSpec, ParamStore,
    TypedValue, comma_list,
};
pub use node::{
    ContextError, LatchedPublisher, NodeContext, NodeError, NodeOptions, NodeProgress, NodeState,
    ShutdownFlag, ZenohArgs, hostname, open_transport,
};
pub use param_client::ParamClient;
pub use stream::{StreamLoss, StreamWatch};
