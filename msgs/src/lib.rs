//! Every message cardiotwin nodes exchange: one Rust type per topic, a stable schema name and
//! version, serde for JSON views, and a CDR encoding that matches a ROS 2 `.msg` definition
//! (the files under `msgs/ros/cardiotwin_msgs/msg/`, embedded here so there is one source).
//!
//! Large arrays sit at the end of their message, so the CDR bytes of a `VmFrame` are also its
//! zero-copy layout: a fixed prefix followed by the raw little-endian `f32` slice that a
//! subscriber on shared memory reads in place (see [`vm_frame`]).

#[cfg(target_endian = "big")]
compile_error!(
    "cardiotwin-msgs casts little-endian CDR arrays in place and needs a little-endian target"
);

pub mod cdr;
mod codec;
pub mod foxglove;
pub mod json;
pub mod params;
pub mod topics;
pub mod type_hash;
mod types;
pub mod vm_frame;

pub use codec::Cdr;
pub use types::*;

use serde::Serialize;
use serde::de::DeserializeOwned;

/// Why a payload could not be decoded. Decoding never panics on any input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("payload truncated at byte {offset}: {needed} more bytes needed")]
    Truncated { offset: usize, needed: usize },
    #[error("not a little-endian CDR payload: encapsulation header {0:02x?}")]
    Encapsulation([u8; 4]),
    #[error("invalid value at byte {offset}: {what}")]
    Invalid { offset: usize, what: String },
    #[error("foreign payload: expected schema {expected}, found {found:?}")]
    ForeignSchema { expected: String, found: String },
    #[error("{bytes} unexpected bytes after the message")]
    Trailing { bytes: usize },
    #[error("field {field}: {reason}")]
    Field { field: &'static str, reason: String },
}

/// How a topic is delivered: the bus configures each transport from this.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// The last message is kept for subscribers that join later (anatomy, electrodes, params).
    pub latched: bool,
    /// The publisher waits rather than drop when a subscriber falls behind.
    pub lossless: bool,
    /// Megabytes per message (Vm fields, meshes): transports keep fewer of them in flight.
    pub large: bool,
}

/// A message type with its schema, topic and CDR encoding.
pub trait Message:
    Cdr + Serialize + DeserializeOwned + Clone + std::fmt::Debug + Send + 'static
{
    /// The type's name in `cardiotwin_msgs/msg/`.
    const TYPE_NAME: &'static str;
    /// Bumped whenever the wire layout changes; part of the schema id checked on decode.
    const SCHEMA_VERSION: u32;
    /// Default topic name, the last part of `cardiotwin/<session>/<topic>`.
    const TOPIC: &'static str;
    const QOS: Qos;
    /// This type's ROS 2 `.msg` text.
    const MSG_DEFINITION: &'static str;
    /// The nested types this definition uses, as (`cardiotwin_msgs/Name`, `.msg` text).
    const DEPENDENCIES: &'static [(&'static str, &'static str)];

    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;

    /// `cardiotwin_msgs/msg/<Type>`, the ROS 2 type name.
    fn schema_name() -> String {
        format!("cardiotwin_msgs/msg/{}", Self::TYPE_NAME)
    }

    /// `cardiotwin_msgs/msg/<Type>@<version>`, written in every header.
    fn schema_id() -> String {
        format!("{}@{}", Self::schema_name(), Self::SCHEMA_VERSION)
    }

    /// The definition with its dependencies appended, as MCAP's `ros2msg` encoding wants.
    fn ros2msg_schema() -> String {
        let mut s = Self::MSG_DEFINITION.to_string();
        for (name, text) in Self::DEPENDENCIES {
            s.push_str(&"=".repeat(80));
            s.push_str("\nMSG: ");
            s.push_str(name);
            s.push('\n');
            s.push_str(text);
        }
        s
    }

    /// `cardiotwin_msgs::msg::dds_::<Type>_`, the name DDS and rmw_zenoh match on.
    fn dds_type_name() -> String {
        format!("cardiotwin_msgs::msg::dds_::{}_", Self::TYPE_NAME)
    }

    /// This type's REP-2016 description, with the types it nests.
    fn type_description() -> Result<type_hash::TypeDescription, type_hash::TypeHashError> {
        type_hash::TypeDescription::from_msg(
            &Self::schema_name(),
            Self::MSG_DEFINITION,
            Self::DEPENDENCIES,
        )
    }

    /// `RIHS01_<sha256>`: the hash rmw_zenoh subscribers match on (a wrong one is silent
    /// non-delivery).
    fn type_hash() -> Result<String, type_hash::TypeHashError> {
        Ok(Self::type_description()?.rihs01())
    }

    /// CDR bytes with the encapsulation header.
    fn encode(&self) -> Vec<u8> {
        let mut w = cdr::CdrWriter::new();
        self.write_cdr(&mut w);
        w.finish()
    }

    /// Decodes CDR bytes, refusing payloads of another schema or version.
    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let found = peek_schema(bytes)?;
        if found != Self::schema_id() {
            return Err(DecodeError::ForeignSchema {
                expected: Self::schema_id(),
                found,
            });
        }
        let mut r = cdr::CdrReader::new(bytes)?;
        let v = Self::read_cdr(&mut r)?;
        r.finish()?;
        Ok(v)
    }
}

/// The schema id at the start of any cardiotwin payload (the header's first field).
pub fn peek_schema(bytes: &[u8]) -> Result<String, DecodeError> {
    cdr::CdrReader::new(bytes)?.string()
}
