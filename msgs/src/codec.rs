//! The `Cdr` trait and its implementations for the field types messages use, in the order and
//! alignment the ROS 2 `.msg` definitions imply.

use crate::DecodeError;
use crate::cdr::{CdrReader, CdrWriter};

/// A value with a CDR encoding (a message field or a whole message).
pub trait Cdr: Sized {
    fn write_cdr(&self, w: &mut CdrWriter);
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, DecodeError>;
}

macro_rules! scalar {
    ($t:ty, $m:ident) => {
        impl Cdr for $t {
            fn write_cdr(&self, w: &mut CdrWriter) {
                w.$m(*self);
            }
            fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, DecodeError> {
                r.$m()
            }
        }
    };
}
scalar!(u8, u8);
scalar!(bool, bool);
scalar!(u32, u32);
scalar!(i32, i32);
scalar!(u64, u64);
scalar!(i64, i64);
scalar!(f32, f32);
scalar!(f64, f64);

impl Cdr for String {
    fn write_cdr(&self, w: &mut CdrWriter) {
        w.string(self);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, DecodeError> {
        r.string()
    }
}

macro_rules! sequence {
    ($t:ty, $wm:ident, $rm:ident) => {
        impl Cdr for Vec<$t> {
            fn write_cdr(&self, w: &mut CdrWriter) {
                w.$wm(self);
            }
            fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, DecodeError> {
                r.$rm()
            }
        }
    };
}
sequence!(u8, seq_u8, seq_u8);
sequence!(u32, seq_u32, seq_u32);
sequence!(f32, seq_f32, seq_f32);
sequence!(f64, seq_f64, seq_f64);
sequence!(String, seq_string, seq_string);

impl<const N: usize> Cdr for [f64; N] {
    fn write_cdr(&self, w: &mut CdrWriter) {
        w.array_f64(self);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, DecodeError> {
        r.array_f64::<N>()
    }
}

impl<const N: usize> Cdr for [u32; N] {
    fn write_cdr(&self, w: &mut CdrWriter) {
        for &x in self {
            w.u32(x);
        }
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, DecodeError> {
        let mut a = [0; N];
        for x in &mut a {
            *x = r.u32()?;
        }
        Ok(a)
    }
}

/// Sequences of nested structs (ElectrodeSet, LeadMeasurement, ParamDecl).
pub trait CdrStruct: Cdr {
    /// The fewest bytes one element can take, to bound a sequence length before allocating.
    const MIN_SIZE: usize;
}

impl<T: CdrStruct> Cdr for Vec<T> {
    fn write_cdr(&self, w: &mut CdrWriter) {
        w.seq_len(self.len());
        for v in self {
            v.write_cdr(w);
        }
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, DecodeError> {
        let n = r.seq_len(T::MIN_SIZE)?;
        (0..n).map(|_| T::read_cdr(r)).collect()
    }
}

/// Declares a struct whose fields are encoded in declaration order, matching its `.msg` file.
macro_rules! cdr_struct {
    (
        $(#[$meta:meta])*
        pub struct $name:ident { $( $(#[$fmeta:meta])* pub $field:ident : $ty:ty ),* $(,)? }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
        pub struct $name { $( $(#[$fmeta])* pub $field: $ty ),* }

        impl $crate::codec::Cdr for $name {
            fn write_cdr(&self, w: &mut $crate::cdr::CdrWriter) {
                $( $crate::codec::Cdr::write_cdr(&self.$field, w); )*
            }
            fn read_cdr(r: &mut $crate::cdr::CdrReader<'_>) -> Result<Self, $crate::DecodeError> {
                Ok(Self { $( $field: $crate::codec::Cdr::read_cdr(r)? ),* })
            }
        }

        impl $name {
            /// Field names in wire order, checked against the `.msg` file by a test.
            pub const FIELD_NAMES: &'static [&'static str] = &[$(stringify!($field)),*];
        }
    };
}
pub(crate) use cdr_struct;

/// Declares a message: a `cdr_struct` with its schema, topic, QoS and `.msg` text.
macro_rules! message {
    (
        $(#[$meta:meta])*
        pub struct $name:ident [topic = $topic:literal, version = $ver:literal, latched = $latched:literal, lossless = $lossless:literal, large = $large:literal, deps = [$($dep:ident),*]]
        { $( $(#[$fmeta:meta])* pub $field:ident : $ty:ty ),* $(,)? }
    ) => {
        $crate::codec::cdr_struct! {
            $(#[$meta])*
            pub struct $name { $( $(#[$fmeta])* pub $field : $ty ),* }
        }

        impl $crate::Message for $name {
            const TYPE_NAME: &'static str = stringify!($name);
            const SCHEMA_VERSION: u32 = $ver;
            const TOPIC: &'static str = $topic;
            const QOS: $crate::Qos = $crate::Qos { latched: $latched, lossless: $lossless, large: $large };
            const MSG_DEFINITION: &'static str =
                include_str!(concat!("../ros/cardiotwin_msgs/msg/", stringify!($name), ".msg"));
            const DEPENDENCIES: &'static [(&'static str, &'static str)] = &[
                ("cardiotwin_msgs/Header", include_str!("../ros/cardiotwin_msgs/msg/Header.msg")),
                $( (concat!("cardiotwin_msgs/", stringify!($dep)),
                    include_str!(concat!("../ros/cardiotwin_msgs/msg/", stringify!($dep), ".msg"))) ),*
            ];
            fn header(&self) -> &$crate::Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut $crate::Header {
                &mut self.header
            }
        }
    };
}
pub(crate) use message;
