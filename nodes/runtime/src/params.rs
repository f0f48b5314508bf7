//! Parameters a node declares with type, unit, range and when a change takes effect; launch
//! files and ParamChange messages go through the same validation.

use std::collections::BTreeMap;

use cardiotwin_msgs::{Header, ParamAck, ParamChange, ParamDecl, Params};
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
    pub fn f64(
        name: &'static str,
        default: f64,
        unit: &'static str,
        range: (Option<f64>, Option<f64>),
        applies_at: AppliesAt,
        description: &'static str,
    ) -> Self {
        Self {
            name,
            kind: ParamKind::F64,
            default: Value::from(default),
            unit,
            min: range.0,
            max: range.1,
            applies_at,
            description,
        }
    }

    pub fn i64(
        name: &'static str,
        default: i64,
        unit: &'static str,
        range: (Option<f64>, Option<f64>),
        applies_at: AppliesAt,
        description: &'static str,
    ) -> Self {
        Self {
            name,
            kind: ParamKind::I64,
            default: Value::from(default),
            unit,
            min: range.0,
            max: range.1,
            applies_at,
            description,
        }
    }

    pub fn string(
        name: &'static str,
        default: &str,
        applies_at: AppliesAt,
        description: &'static str,
    ) -> Self {
        Self {
            name,
            kind: ParamKind::String,
            default: Value::from(default),
            unit: "",
            min: None,
            max: None,
            applies_at,
            description,
        }
    }

    pub fn bool(
        name: &'static str,
        default: bool,
        applies_at: AppliesAt,
        description: &'static str,
    ) -> Self {
        Self {
            name,
            kind: ParamKind::Bool,
            default: Value::from(default),
            unit: "",
            min: None,
            max: None,
            applies_at,
            description,
        }
    }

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

    pub fn f64(&self, name: &str) -> f64 {
        self.get(name).and_then(Value::as_f64).unwrap_or(f64::NAN)
    }

    pub fn i64(&self, name: &str) -> i64 {
        self.get(name).and_then(Value::as_i64).unwrap_or(0)
    }

    pub fn bool(&self, name: &str) -> bool {
        self.get(name).and_then(Value::as_bool).unwrap_or(false)
    }

    pub fn string(&self, name: &str) -> String {
        self.get(name)
            .and_then(Value::as_str)
            .unwrap_or("")
            .to_string()
    }

    /// A comma-separated string parameter as its items, blanks dropped ("ecg, recorder").
    pub fn list(&self, name: &str) -> Vec<String> {
        self.string(name)
            .split(',')
            .map(str::trim)
            .filter(|x| !x.is_empty())
            .map(String::from)
            .collect()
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

    fn store() -> ParamStore {
        ParamStore::new(
            "solver",
            vec![
                ParamSpec::f64(
                    "dt_ms",
                    0.02,
                    "ms",
                    (Some(0.001), Some(0.1)),
                    AppliesAt::Restart,
                    "time step",
                ),
                ParamSpec::i64(
                    "beats",
                    1,
                    "",
                    (Some(1.0), None),
                    AppliesAt::NextBeat,
                    "beats to run",
                ),
            ],
        )
    }

    #[test]
    fn values_are_validated_by_type_and_range() {
        let mut s = store();
        assert_eq!(s.set("beats", &Value::from(3)), Ok(AppliesAt::NextBeat));
        assert_eq!(s.i64("beats"), 3);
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
