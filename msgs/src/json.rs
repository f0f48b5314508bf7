//! Any cardiotwin payload as JSON, for a person reading a topic (`cardiotwin topic echo`):
//! long arrays summarised unless the whole is asked for, a Vm frame read in place.

use serde_json::{Value, json};

use crate::vm_frame::VmFrameView;
use crate::{
    ActivationMap, Anatomy, Diagnosis, EcgBlock, ElectrodeSets, Message, NodeStatus, ParamAck,
    ParamChange, Params, SweepCommand, VmFrame, peek_schema,
};

/// Arrays longer than this are summarised (`{"len", "min", "max", "first"}`) unless `full`.
pub const SUMMARY_THRESHOLD: usize = 16;
/// How many leading elements a summary keeps.
pub const SUMMARY_FIRST: usize = 8;

/// Decodes any cardiotwin payload into JSON, arrays summarised unless `full`.
pub fn payload_json(bytes: &[u8], full: bool) -> Result<Value, String> {
    fn via<M: Message>(bytes: &[u8], full: bool) -> Result<Value, String> {
        let m = M::decode(bytes).map_err(|e| e.to_string())?;
        let v = serde_json::to_value(&m).map_err(|e| e.to_string())?;
        Ok(if full { v } else { summarise(v) })
    }
    let schema = peek_schema(bytes).map_err(|e| format!("not a cardiotwin payload: {e}"))?;
    macro_rules! dispatch {
        ($($t:ty),*) => {
            $( if schema == <$t>::schema_id() { return via::<$t>(bytes, full); } )*
        };
    }
    if schema == VmFrame::schema_id() {
        return vm_frame_json(bytes, full);
    }
    dispatch!(
        Anatomy,
        ElectrodeSets,
        ActivationMap,
        EcgBlock,
        Diagnosis,
        Params,
        ParamChange,
        ParamAck,
        SweepCommand,
        NodeStatus
    );
    Err(format!(
        "schema {schema:?} is not one this cardiotwin knows (a newer version?)"
    ))
}

/// A VmFrame through its zero-copy view: the Vm array is read where it lies (in shared
/// memory on iceoryx2) and only its summary is built, unless `full`.
fn vm_frame_json(bytes: &[u8], full: bool) -> Result<Value, String> {
    let view = VmFrameView::parse(bytes).map_err(|e| e.to_string())?;
    let vm = view.vm_mv();
    let vm_json = if full || vm.len() <= SUMMARY_THRESHOLD {
        Value::from(vm.iter().map(|&x| f64::from(x)).collect::<Vec<_>>())
    } else {
        let (mut min, mut max) = (f64::INFINITY, f64::NEG_INFINITY);
        for &x in vm.iter() {
            let x = f64::from(x);
            if x.is_finite() {
                min = min.min(x);
                max = max.max(x);
            }
        }
        let first = vm
            .iter()
            .take(SUMMARY_FIRST)
            .map(|&x| json!(f64::from(x)))
            .collect();
        summary(
            vm.len(),
            min.is_finite().then(|| (json!(min), json!(max))),
            first,
        )
    };
    Ok(json!({
        "header": serde_json::to_value(&view.header).map_err(|e| e.to_string())?,
        "beat": view.beat,
        "final_frame": view.final_frame,
        "vm_mv": vm_json,
    }))
}

/// Replaces every array of more than [`SUMMARY_THRESHOLD`] elements by its length, range
/// (numbers only) and first elements.
pub fn summarise(v: Value) -> Value {
    match v {
        Value::Array(a) if a.len() > SUMMARY_THRESHOLD => {
            let numbers: Vec<f64> = a.iter().filter_map(Value::as_f64).collect();
            let all_numeric = a.iter().all(|x| x.is_number() || x.is_null());
            let range = (all_numeric && !numbers.is_empty()).then(|| {
                let min = numbers.iter().copied().fold(f64::INFINITY, f64::min);
                let max = numbers.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                (number(min), number(max))
            });
            let len = a.len();
            let first = a.into_iter().take(SUMMARY_FIRST).map(summarise).collect();
            summary(len, range, first)
        }
        Value::Array(a) => Value::Array(a.into_iter().map(summarise).collect()),
        Value::Object(o) => Value::Object(o.into_iter().map(|(k, v)| (k, summarise(v))).collect()),
        other => other,
    }
}

/// A long array's summary: its length, its range when it has one, its first elements.
fn summary(len: usize, range: Option<(Value, Value)>, first: Vec<Value>) -> Value {
    let mut s = serde_json::Map::new();
    s.insert("len".into(), json!(len));
    if let Some((min, max)) = range {
        s.insert("min".into(), min);
        s.insert("max".into(), max);
    }
    s.insert("first".into(), Value::Array(first));
    Value::Object(s)
}

/// Integers stay integers in summaries (cell indices read better that way).
fn number(x: f64) -> Value {
    if x.fract() == 0.0 && x.abs() < 9.0e15 {
        json!(x as i64)
    } else {
        json!(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_arrays_are_summarised_short_ones_kept() {
        let v = json!({"a": (0..40).collect::<Vec<_>>(), "b": [1.5, 2.5], "c": [{"x": (0..20).map(|i| i as f64 * 0.5).collect::<Vec<_>>()}]});
        let s = summarise(v);
        assert_eq!(s["a"]["len"], 40);
        assert_eq!(s["a"]["min"], 0);
        assert_eq!(s["a"]["max"], 39);
        assert_eq!(
            s["a"]["first"].as_array().map(Vec::len),
            Some(SUMMARY_FIRST)
        );
        assert_eq!(s["b"], json!([1.5, 2.5]));
        assert_eq!(s["c"][0]["x"]["max"], 9.5);
    }

    #[test]
    fn vm_frames_are_decoded_in_place_and_garbage_refused() {
        let mut f = VmFrame {
            vm_mv: (0..100).map(|i| i as f32 - 80.0).collect(),
            ..VmFrame::default()
        };
        f.header.schema = VmFrame::schema_id();
        let v = payload_json(&f.encode(), false).expect("decodes");
        assert_eq!(v["vm_mv"]["len"], 100);
        assert_eq!(v["vm_mv"]["min"], -80.0);
        assert_eq!(v["vm_mv"]["max"], 19.0);
        let full = payload_json(&f.encode(), true).expect("decodes");
        assert_eq!(full["vm_mv"].as_array().map(Vec::len), Some(100));
        assert!(payload_json(b"garbage!", false).is_err());
    }
}
