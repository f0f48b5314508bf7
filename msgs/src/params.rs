//! Parameters a node declares with type, unit, range and when a change takes effect; launch
//! files and ParamChange messages go through the same validation.

use std::collections::BTreeMap;

use crate::{Header, ParamAck, ParamChange, ParamDecl, Params};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::Value;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ParamKind {
    F64,
    I64,
    Bool,
    String,
}

/// A declared parameter's value typed by its declaration: what a parameter panel or a ROS 2
/// parameter shows, and what comes back from one as a ParamChange's JSON.
#[derive(Debug, Clone, PartialEq)]
pub enum TypedValue {
    F64(f64),
    I64(i64),
    Bool(bool),
    Text(String),
}

impl TypedValue {
    /// The declaration's value as its type says, or None when the JSON is not of that type.
    pub fn of(d: &ParamDecl) -> Option<Self> {
        let v: Value = serde_json::from_str(&d.value_json).ok()?;
        match d.type_.as_str() {
            "f64" => v.as_f64().map(Self::F64),
            "i64" => v.as_i64().map(Self::I64),
            "bool" => v.as_bool().map(Self::Bool),
            _ => v.as_str().map(|s| Self::Text(s.to_string())),
        }
    }

    /// The JSON a ParamChange carries; None for a number JSON cannot hold (NaN, infinity).
    pub fn to_json(&self) -> Option<Value> {
        match self {
            Self::F64(f) => serde_json::Number::from_f64(*f).map(Value::Number),
            Self::I64(i) => Some(Value::from(*i)),
            Self::Bool(b) => Some(Value::Bool(*b)),
            Self::Text(s) => Some(Value::String(s.clone())),
        }
    }
}

/// When a change takes effect; stated in every acknowledgement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AppliesAt {
    NextStep,
    NextBeat,
    Restart,
}

impl AppliesAt {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::NextStep => "next_step",
            Self::NextBeat => "next_beat",
            Self::Restart => "restart",
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct ParamSpec {
    pub name: &'static str,
    pub kind: ParamKind,
    pub default: Value,
    pub unit: &'static str,
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub applies_at: AppliesAt,
    pub description: &'static str,
}

impl ParamSpec {
    fn check(&self, v: &Value) -> Result<Value, String> {
        let in_range = |x: f64| {
            if let Some(min) = self.min
                && x < min
            {
                return Err(format!("{x} is below the minimum {min} {}", self.unit));
            }
            if let Some(max) = self.max
                && x > max
            {
                return Err(format!("{x} is above the maximum {max} {}", self.unit));
            }
            Ok(())
        };
        match self.kind {
            ParamKind::F64 => {
                let x = v
                    .as_f64()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| format!("expected a number, got {v}"))?;
                in_range(x)?;
                Ok(Value::from(x))
            }
            ParamKind::I64 => {
                let x = v
                    .as_i64()
                    .ok_or_else(|| format!("expected an integer, got {v}"))?;
                in_range(x as f64)?;
                Ok(Value::from(x))
            }
            ParamKind::Bool => v
                .as_bool()
                .map(Value::from)
                .ok_or_else(|| format!("expected true or false, got {v}")),
            ParamKind::String => v
                .as_str()
                .map(Value::from)
                .ok_or_else(|| format!("expected a string, got {v}")),
        }
    }
}

/// A node's parameters as one typed struct: declared once with [`node_params!`], which
/// generates the struct, its defaults and the declarations the bus publishes, so a node reads
/// `params.spacing_mm` and a misspelt name fails to compile instead of reading NaN.
pub trait NodeParams: Serialize + DeserializeOwned + Default + Clone + std::fmt::Debug {
    /// The node kind these parameters belong to (`anatomy`, `solver`, ...).
    const NODE: &'static str;
    /// The declarations, in field order.
    fn specs() -> Vec<ParamSpec>;
    /// A store of the declarations with the defaults, for a node named `node`.
    fn store(node: &str) -> ParamStore {
        ParamStore::new(node, Self::specs())
    }
    /// The parameters `given` sets over the defaults (launch file or job values), each
    /// checked against its declaration: an unknown or invalid name is an error.
    fn from_values(given: &serde_json::Map<String, Value>) -> Result<Self, ParamError> {
        Self::store(Self::NODE).with_values(given)?.typed()
    }
}

/// A Rust type a parameter can have, and its kind on the bus.
pub trait ParamType {
    const KIND: ParamKind;
    fn to_json(&self) -> Value;
}

impl ParamType for f64 {
    const KIND: ParamKind = ParamKind::F64;
    fn to_json(&self) -> Value {
        Value::from(*self)
    }
}

impl ParamType for i64 {
    const KIND: ParamKind = ParamKind::I64;
    fn to_json(&self) -> Value {
        Value::from(*self)
    }
}

impl ParamType for bool {
    const KIND: ParamKind = ParamKind::Bool;
    fn to_json(&self) -> Value {
        Value::from(*self)
    }
}

impl ParamType for String {
    const KIND: ParamKind = ParamKind::String;
    fn to_json(&self) -> Value {
        Value::from(self.as_str())
    }
}

/// A comma-separated parameter's items, blanks dropped (`"ecg, recorder"`).
pub fn comma_list(text: &str) -> Vec<String> {
    text.split(',')
        .map(str::trim)
        .filter(|x| !x.is_empty())
        .map(String::from)
        .collect()
}

/// An optional unit of [`node_params!`]: none is "".
#[doc(hidden)]
#[macro_export]
macro_rules! __param_unit {
    () => {
        ""
    };
    ($unit:literal) => {
        $unit
    };
}

/// An optional bound of [`node_params!`].
#[doc(hidden)]
#[macro_export]
macro_rules! __param_bound {
    () => {
        None
    };
    ($bound:expr) => {
        Some(($bound) as f64)
    };
}

/// Declares a node's parameters once: a struct with public fields, its `Default`, and its
/// [`NodeParams`] declarations. Each field: its doc comment (the description the bus
/// publishes), `name: type = default, AppliesAt variant`, then optionally `unit "mm"`,
/// `min x`, `max x`.
///
/// ```
/// cardiotwin_msgs::node_params! {
///     /// The example node's parameters.
///     pub struct ExampleParams for "example" {
///         /// voxel spacing
///         spacing_mm: f64 = 2.0, NextStep, unit "mm", min 0.2, max 5.0;
///         /// female or male
///         subject: String = "female", NextStep;
///     }
/// }
/// use cardiotwin_msgs::params::NodeParams;
/// assert_eq!(ExampleParams::default().spacing_mm, 2.0);
/// assert_eq!(ExampleParams::specs()[1].description, "female or male");
/// ```
#[macro_export]
macro_rules! node_params {
    (
        $(#[$meta:meta])*
        pub struct $name:ident for $node:literal {
            $(
                $(#[doc = $doc:literal])+
                $field:ident : $ty:ty = $default:expr, $applies:ident
                    $(, unit $unit:literal)? $(, min $min:expr)? $(, max $max:expr)?;
            )*
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        pub struct $name {
            $( $(#[doc = $doc])+ pub $field: $ty, )*
        }

        impl Default for $name {
            fn default() -> Self {
                Self { $( $field: <$ty>::from($default), )* }
            }
        }

        impl $crate::params::NodeParams for $name {
            const NODE: &'static str = $node;
            fn specs() -> Vec<$crate::params::ParamSpec> {
                vec![$(
                    $crate::params::ParamSpec {
                        name: stringify!($field),
                        kind: <$ty as $crate::params::ParamType>::KIND,
                        default: $crate::params::ParamType::to_json(&<$ty>::from($default)),
                        unit: $crate::__param_unit!($($unit)?),
                        min: $crate::__param_bound!($($min)?),
                        max: $crate::__param_bound!($($max)?),
                        applies_at: $crate::params::AppliesAt::$applies,
                        description: concat!($($doc),+).trim(),
                    },
                )*]
            }
        }
    };
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("node {node}: unknown parameter {name:?} (known: {known})")]
    Unknown {
        node: String,
        name: String,
        known: String,
    },
    #[error("node {node}: parameter {name}: {reason}")]
    Invalid {
        node: String,
        name: String,
        reason: String,
    },
}

/// The declared parameters of one node and their current values.
#[derive(Debug, Clone)]
pub struct ParamStore {
    node: String,
    specs: Vec<ParamSpec>,
    values: BTreeMap<&'static str, Value>,
    /// Answers to the latest requests: a control node resends a change until it hears back,
    /// and a repeated request id gets the same answer without being applied twice.
    answered: std::collections::VecDeque<ParamAck>,
}

impl ParamStore {
    pub fn new(node: &str, specs: Vec<ParamSpec>) -> Self {
        let values = specs.iter().map(|s| (s.name, s.default.clone())).collect();
        Self {
            node: node.to_string(),
            specs,
            values,
            answered: Default::default(),
        }
    }

    /// Applies the values given at start-up (launch file `[node.params]`); any unknown or
    /// invalid one is an error before the node does anything.
    pub fn with_values(
        mut self,
        given: &serde_json::Map<String, Value>,
    ) -> Result<Self, ParamError> {
        for (k, v) in given {
            self.set(k, v)?;
        }
        Ok(self)
    }

    fn spec(&self, name: &str) -> Result<&ParamSpec, ParamError> {
        self.specs
            .iter()
            .find(|s| s.name == name)
            .ok_or_else(|| ParamError::Unknown {
                node: self.node.clone(),
                name: name.to_string(),
                known: self
                    .specs
                    .iter()
                    .map(|s| s.name)
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// Validates and stores a value; returns when it takes effect.
    pub fn set(&mut self, name: &str, value: &Value) -> Result<AppliesAt, ParamError> {
        let spec = self.spec(name)?;
        let checked = spec.check(value).map_err(|reason| ParamError::Invalid {
            node: self.node.clone(),
            name: name.to_string(),
            reason,
        })?;
        let (key, applies) = (spec.name, spec.applies_at);
        self.values.insert(key, checked);
        Ok(applies)
    }

    pub fn get(&self, name: &str) -> Option<&Value> {
        self.values.get(name)
    }

    /// Every value as the node's typed parameters: the struct the declarations came from.
    pub fn typed<P: NodeParams>(&self) -> Result<P, ParamError> {
        // A node may declare two structs' parameters (the solver takes the ecg ones too).
        let names: Vec<&str> = P::specs().iter().map(|s| s.name).collect();
        let map: serde_json::Map<String, Value> = self
            .values
            .iter()
            .filter(|(k, _)| names.contains(k))
            .map(|(k, v)| ((*k).to_string(), v.clone()))
            .collect();
        serde_json::from_value(Value::Object(map)).map_err(|e| ParamError::Invalid {
            node: self.node.clone(),
            name: P::NODE.to_string(),
            reason: format!("not the node's parameters: {e}"),
        })
    }

    /// Handles a ParamChange addressed to this node; `None` when it is for another node.
    /// Whether this request was already answered (a control node's resend).
    pub fn is_repeat(&self, change: &ParamChange) -> bool {
        self.answered.iter().any(|a| {
            a.request_id == change.request_id
                && a.name == change.name
                && a.node == change.target_node
        })
    }

    pub fn apply(&mut self, change: &ParamChange) -> Option<ParamAck> {
        if change.target_node != self.node {
            return None;
        }
        if let Some(done) = self
            .answered
            .iter()
            .find(|a| a.request_id == change.request_id && a.name == change.name)
        {
            return Some(done.clone());
        }
        let parsed: Result<Value, String> =
            serde_json::from_str(&change.value_json).map_err(|e| format!("value is not JSON: {e}"));
        let result = parsed.and_then(|v| self.set(&change.name, &v).map_err(|e| e.to_string()));
        let applies = self
            .spec(&change.name)
            .map(|s| s.applies_at.as_str())
            .unwrap_or("");
        let ack = ParamAck {
            header: Header::default(),
            request_id: change.request_id,
            node: self.node.clone(),
            name: change.name.clone(),
            accepted: result.is_ok(),
            applies_at: applies.to_string(),
            reason: result.err().unwrap_or_default(),
        };
        if self.answered.len() == 64 {
            self.answered.pop_front();
        }
        self.answered.push_back(ack.clone());
        Some(ack)
    }

    /// The declaration message (latched on the `params` topic).
    pub fn to_msg(&self) -> Params {
        Params {
            header: Header::default(),
            node: self.node.clone(),
            params: self
                .specs
                .iter()
                .map(|s| ParamDecl {
                    name: s.name.to_string(),
                    type_: serde_json::to_value(s.kind)
                        .ok()
                        .and_then(|v| v.as_str().map(String::from))
                        .unwrap_or_default(),
                    value_json: self
                        .values
                        .get(s.name)
                        .map(Value::to_string)
                        .unwrap_or_default(),
                    unit: s.unit.to_string(),
                    min: s.min.unwrap_or(f64::NAN),
                    max: s.max.unwrap_or(f64::NAN),
                    applies_at: s.applies_at.as_str().to_string(),
                    description: s.description.to_string(),
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    crate::node_params! {
        /// A small solver's parameters.
        pub struct TestParams for "solver" {
            /// time step
            dt_ms: f64 = 0.02, Restart, unit "ms", min 0.001, max 0.1;
            /// beats to run
            beats: i64 = 1, NextBeat, min 1;
        }
    }

    fn store() -> ParamStore {
        TestParams::store("solver")
    }

    #[test]
    fn the_struct_reads_back_what_was_set() {
        let mut s = store();
        s.set("beats", &Value::from(3)).expect("valid");
        let p: TestParams = s.typed().expect("typed");
        assert_eq!((p.dt_ms, p.beats), (0.02, 3));
        assert_eq!(TestParams::specs()[1].max, None);
    }

    #[test]
    fn values_are_validated_by_type_and_range() {
        let mut s = store();
        assert_eq!(s.set("beats", &Value::from(3)), Ok(AppliesAt::NextBeat));
        assert_eq!(s.get("beats"), Some(&Value::from(3)));
        assert!(matches!(
            s.set("dt_ms", &Value::from(1.0)),
            Err(ParamError::Invalid { .. })
        ));
        assert!(matches!(
            s.set("beats", &Value::from("x")),
            Err(ParamError::Invalid { .. })
        ));
        let e = s.set("nope", &Value::from(1)).expect_err("unknown");
        assert!(e.to_string().contains("known: dt_ms, beats"), "{e}");
    }

    #[test]
    fn changes_are_acknowledged_with_when_they_apply() {
        let mut s = store();
        let change = |name: &str, v: &str| ParamChange {
            header: Header::default(),
            target_node: "solver".into(),
            name: name.into(),
            value_json: v.into(),
            request_id: 5,
        };
        let ack = s.apply(&change("beats", "4")).expect("for this node");
        assert!(ack.accepted && ack.applies_at == "next_beat");
        let ack = s.apply(&change("dt_ms", "{")).expect("for this node");
        assert!(!ack.accepted && ack.reason.contains("not JSON"));
        let mut other = change("beats", "2");
        other.target_node = "ecg".into();
        assert!(s.apply(&other).is_none());
        assert_eq!(s.to_msg().params[1].value_json, "4");
    }

    #[test]
    fn declarations_are_typed_by_their_type() {
        let d = |t: &str, v: &str| ParamDecl {
            type_: t.into(),
            value_json: v.into(),
            ..ParamDecl::default()
        };
        assert_eq!(TypedValue::of(&d("f64", "2.5")), Some(TypedValue::F64(2.5)));
        assert_eq!(TypedValue::of(&d("f64", "2")), Some(TypedValue::F64(2.0)));
        assert_eq!(TypedValue::of(&d("i64", "3")), Some(TypedValue::I64(3)));
        assert_eq!(TypedValue::of(&d("i64", "3.5")), None);
        assert_eq!(
            TypedValue::of(&d("bool", "true")),
            Some(TypedValue::Bool(true))
        );
        assert_eq!(
            TypedValue::of(&d("string", "\"male\"")),
            Some(TypedValue::Text("male".into()))
        );
        assert_eq!(TypedValue::of(&d("string", "not json")), None);
        assert_eq!(TypedValue::F64(f64::NAN).to_json(), None);
        assert_eq!(TypedValue::I64(4).to_json(), Some(Value::from(4)));
    }
}
