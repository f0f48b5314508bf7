//! Views of the messages that Foxglove renders without plugins: JSON messages with
//! `jsonschema` schemas, three of them Foxglove's own well-known types (recognised by schema
//! name). The recorder writes them beside the CDR channels of a plain MCAP bag; the live view
//! serves the same messages over Foxglove's WebSocket protocol. [`Views`] turns bus messages into [`ViewMessage`]s and
//! knows nothing of where they go.
//!
//! - `/cardiotwin/ecg_plot`: one message per ECG sample of the baseline electrode set, with a
//!   numeric field per lead (`I`, `II`, ..., `V6`) and the sample's simulated time `t_ms`, so a
//!   Plot panel plots `/cardiotwin/ecg_plot.V2` against `.t_ms` (or against log time).
//!   With [`EcgPlots::EverySet`] each electrode set also gets `/cardiotwin/ecg_plot/<set>`.
//! - `/cardiotwin/heart`: `foxglove.PointCloud` of the anatomy's cells (metres, frame `heart`)
//!   with float fields `activation_ms` (NaN until an ActivationMap arrives) and `vm_mv` (from
//!   recorded VmFrames; NaN before the first), so the 3D panel colours by either.
//! - `/cardiotwin/electrodes_scene`: `foxglove.SceneUpdate` with a labelled sphere per electrode of
//!   the baseline placement.
//! - `/cardiotwin/diagnosis_log`: `foxglove.Log`, a line per Diagnosis (warning when the ST
//!   elevation criteria are met), for the Log panel.
//!
//! rosbags refuses a file that holds a JSON channel, so these views are never written into the
//! rosbag2 layout.

use std::collections::{BTreeMap, BTreeSet};

use crate::vm_frame::VmFrameView;
use crate::{ActivationMap, Anatomy, Diagnosis, EcgBlock, ElectrodeSets, Message};
use serde_json::{Value, json};

pub const ECG_PLOT_TOPIC: &str = "/cardiotwin/ecg_plot";
pub const HEART_TOPIC: &str = "/cardiotwin/heart";
/// Not `/cardiotwin/electrodes`: that is the recorded ElectrodeSets channel itself.
pub const ELECTRODES_TOPIC: &str = "/cardiotwin/electrodes_scene";
pub const DIAGNOSIS_LOG_TOPIC: &str = "/cardiotwin/diagnosis_log";

pub const ECG_SAMPLE_SCHEMA: &str = "cardiotwin.EcgSample";
pub const POINT_CLOUD_SCHEMA: &str = "foxglove.PointCloud";
pub const SCENE_UPDATE_SCHEMA: &str = "foxglove.SceneUpdate";
pub const LOG_SCHEMA: &str = "foxglove.Log";
/// The frame every 3D view is drawn in: the anatomy's own coordinates, in metres.
pub const FRAME: &str = "heart";

const TIME_SCHEMA: &str = r#"{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0}}}"#;
const VEC3_SCHEMA: &str = r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}}"#;
const QUAT_SCHEMA: &str = r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}"#;
const COLOR_SCHEMA: &str = r#"{"type":"object","properties":{"r":{"type":"number"},"g":{"type":"number"},"b":{"type":"number"},"a":{"type":"number"}}}"#;

fn pose_schema() -> String {
    format!(
        r#"{{"type":"object","properties":{{"position":{VEC3_SCHEMA},"orientation":{QUAT_SCHEMA}}}}}"#
    )
}

/// JSON schema of `foxglove.PointCloud` (JSON encoding: `data` is base64).
pub fn point_cloud_schema() -> String {
    format!(
        r#"{{"title":"foxglove.PointCloud","description":"A collection of N-dimensional points","type":"object","properties":{{"timestamp":{TIME_SCHEMA},"frame_id":{{"type":"string"}},"pose":{pose},"point_stride":{{"type":"integer","minimum":0}},"fields":{{"type":"array","items":{{"type":"object","properties":{{"name":{{"type":"string"}},"offset":{{"type":"integer","minimum":0}},"type":{{"type":"integer","enum":[0,1,2,3,4,5,6,7,8]}}}}}}}},"data":{{"type":"string","contentEncoding":"base64"}}}}}}"#,
        pose = pose_schema()
    )
}

/// JSON schema of `foxglove.SceneUpdate`, with the sphere and text primitives used here.
pub fn scene_update_schema() -> String {
    let pose = pose_schema();
    let arr = r#"{"type":"array","items":{"type":"object"}}"#;
    format!(
        r#"{{"title":"foxglove.SceneUpdate","description":"An update to the entities displayed in a 3D scene","type":"object","properties":{{"deletions":{arr},"entities":{{"type":"array","items":{{"type":"object","properties":{{"timestamp":{TIME_SCHEMA},"frame_id":{{"type":"string"}},"id":{{"type":"string"}},"lifetime":{TIME_SCHEMA},"frame_locked":{{"type":"boolean"}},"metadata":{arr},"arrows":{arr},"cubes":{arr},"spheres":{{"type":"array","items":{{"type":"object","properties":{{"pose":{pose},"size":{VEC3_SCHEMA},"color":{COLOR_SCHEMA}}}}}}},"cylinders":{arr},"lines":{arr},"triangles":{arr},"texts":{{"type":"array","items":{{"type":"object","properties":{{"pose":{pose},"billboard":{{"type":"boolean"}},"font_size":{{"type":"number"}},"scale_invariant":{{"type":"boolean"}},"color":{COLOR_SCHEMA},"text":{{"type":"string"}}}}}}}},"models":{arr}}}}}}}}}}}"#
    )
}

/// JSON schema of one ECG sample: simulated time and one number per lead (mV).
pub fn ecg_plot_schema(leads: &[&str]) -> String {
    let mut props = serde_json::Map::new();
    props.insert(
        "t_ms".into(),
        json!({"type": "number", "description": "simulated time of the sample, ms"}),
    );
    props.insert(
        "electrode_set".into(),
        json!({"type": "string", "description": "the electrode placement plotted"}),
    );
    for l in leads {
        props.insert(
            (*l).to_string(),
            json!({"type": "number", "description": "mV"}),
        );
    }
    json!({
        "title": "cardiotwin.EcgSample",
        "description": "One twelve-lead ECG sample of one electrode set",
        "type": "object",
        "properties": props,
    })
    .to_string()
}

/// JSON schema of `foxglove.Log`.
pub fn log_schema() -> String {
    format!(
        r#"{{"title":"foxglove.Log","description":"A log message","type":"object","properties":{{"timestamp":{TIME_SCHEMA},"level":{{"type":"integer","enum":[0,1,2,3,4,5]}},"message":{{"type":"string"}},"name":{{"type":"string"}},"file":{{"type":"string"}},"line":{{"type":"integer","minimum":0}}}}}}"#
    )
}

/// The JSON schema of a view schema name, as [`ViewMessage::schema_name`] gives it.
pub fn schema_of(schema_name: &str) -> Option<String> {
    Some(match schema_name {
        ECG_SAMPLE_SCHEMA => ecg_plot_schema(&LEADS),
        POINT_CLOUD_SCHEMA => point_cloud_schema(),
        SCENE_UPDATE_SCHEMA => scene_update_schema(),
        LOG_SCHEMA => log_schema(),
        _ => return None,
    })
}

/// The twelve leads in EcgBlock order, for the plot schema.
pub const LEADS: [&str; 12] = [
    "I", "II", "III", "aVR", "aVL", "aVF", "V1", "V2", "V3", "V4", "V5", "V6",
];

/// Standard base64 with padding (Foxglove's JSON encoding of `bytes` fields).
pub fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let b = [
            c[0],
            c.get(1).copied().unwrap_or(0),
            c.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for (i, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            if i <= c.len() {
                out.push(char::from(A[((n >> shift) & 63) as usize]));
            } else {
                out.push('=');
            }
        }
    }
    out
}

fn stamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn identity_pose(x: f64, y: f64, z: f64) -> Value {
    json!({"position": {"x": x, "y": y, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}})
}

/// A `foxglove.PointCloud` (JSON) of `points` (metres, frame `heart`) with f32 fields
/// `x`, `y`, `z` and then one per `(name, values)`, each value per point (NaN where missing).
pub fn point_cloud_json(points: &[[f32; 3]], fields: &[(&str, &[f32])], t: u64) -> Value {
    let stride = 4 * (3 + fields.len());
    let mut data = Vec::with_capacity(points.len() * stride);
    for (i, p) in points.iter().enumerate() {
        for x in p {
            data.extend_from_slice(&x.to_le_bytes());
        }
        for (_, values) in fields {
            let v = values.get(i).copied().unwrap_or(f32::NAN);
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    let f32_field = |name: &str, offset: usize| json!({"name": name, "offset": offset, "type": 7});
    let mut described = vec![f32_field("x", 0), f32_field("y", 4), f32_field("z", 8)];
    for (k, (name, _)) in fields.iter().enumerate() {
        described.push(f32_field(name, 12 + 4 * k));
    }
    json!({
        "timestamp": stamp(t),
        "frame_id": FRAME,
        "pose": identity_pose(0.0, 0.0, 0.0),
        "point_stride": stride,
        "fields": described,
        "data": base64(&data),
    })
}

/// One view message, ready for a bag channel or a live channel of the same topic.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewMessage {
    pub topic: String,
    /// One of the names [`schema_of`] knows.
    pub schema_name: &'static str,
    pub log_time_ns: u64,
    pub sequence: u32,
    /// A latest-value view (the heart, the electrodes): a viewer that joins late needs the last
    /// one, not the history.
    pub latched: bool,
    pub json: String,
}

/// Which electrode sets get ECG plots.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EcgPlots {
    /// The baseline placement only, on `/cardiotwin/ecg_plot` (bags: 43 plots per sample
    /// would dwarf the data).
    Baseline,
    /// The baseline on `/cardiotwin/ecg_plot` and every set on `/cardiotwin/ecg_plot/<set>`.
    EverySet,
}

/// The ECG plot topic of one electrode set: its name with anything but `[A-Za-z0-9_-]` as `_`.
pub fn ecg_plot_topic(set_name: &str) -> String {
    let clean: String = set_name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    format!("{ECG_PLOT_TOPIC}/{clean}")
}

/// What the views of one heart combine: its cell positions, its last activation map and Vm
/// frame, its electrode set names.
#[derive(Debug, Default)]
struct Heart {
    /// Cell centres in metres, once the anatomy has arrived.
    points: Option<Vec<[f32; 3]>>,
    activation: Option<Vec<f32>>,
    vm: Option<Vec<f32>>,
    /// Which electrode set the main ECG plot shows (the one named "baseline", else the first).
    baseline_id: Option<u32>,
    /// Electrode set id -> name, from the last ElectrodeSets.
    set_names: Vec<(u32, String)>,
    /// Whether the node that published this heart's anatomy placed its electrodes too (a
    /// sweep worker does; a pipeline's anatomy node does not).
    own_electrodes: bool,
    vm_frames: u64,
}

/// The set the main ECG plot and the electrode scene show: "baseline", else the first.
fn baseline_set(m: &ElectrodeSets) -> Option<&crate::ElectrodeSet> {
    m.sets
        .iter()
        .find(|s| s.name == "baseline")
        .or_else(|| m.sets.first())
}

impl Heart {
    /// Takes the names of `m`'s sets; `own`: published by the node of this heart's anatomy.
    fn place(&mut self, m: &ElectrodeSets, own: bool) {
        self.set_names = m.sets.iter().map(|s| (s.id, s.name.clone())).collect();
        self.baseline_id = baseline_set(m).map(|s| s.id);
        self.own_electrodes = own;
    }
}

/// Turns bus messages into view messages, remembering what a view combines, per heart.
///
/// A heart is named by the node that published its anatomy. A sweep's workers each publish
/// their job's anatomy, electrodes, frames and ECGs, so two workers' hearts never mix (a Vm
/// frame of the male heart is never drawn on the female's cells); in a pipeline the anatomy,
/// electrodes, solver and ecg are separate nodes, and a message from a node that published no
/// anatomy belongs to the heart whose anatomy came last.
#[derive(Debug)]
pub struct Views {
    ecg_plots: EcgPlots,
    hearts: BTreeMap<String, Heart>,
    /// The node whose anatomy came last ("" before any).
    latest_heart: String,
    /// Electrode sets of a node that has published them but not yet its anatomy, while the
    /// latest heart places its own: a worker's sets read before its anatomy (the recorder
    /// reads each topic on its own thread) wait here for that anatomy.
    early_sets: BTreeMap<String, ElectrodeSets>,
    /// A heart cloud is made for one in this many VmFrames (of each heart).
    heart_vm_stride: u64,
    heart_seq: u32,
    diagnosis_seq: u32,
}

impl Views {
    pub fn new(heart_vm_stride: u64, ecg_plots: EcgPlots) -> Self {
        Self {
            ecg_plots,
            hearts: BTreeMap::new(),
            latest_heart: String::new(),
            early_sets: BTreeMap::new(),
            heart_vm_stride: heart_vm_stride.max(1),
            heart_seq: 0,
            diagnosis_seq: 0,
        }
    }

    /// The name of the heart a message of `source` belongs to.
    fn heart_key(&self, source: &str) -> String {
        if self.hearts.contains_key(source) {
            source.to_string()
        } else {
            self.latest_heart.clone()
        }
    }

    fn heart_mut(&mut self, source: &str) -> &mut Heart {
        let key = self.heart_key(source);
        self.hearts.entry(key).or_default()
    }

    fn heart_of(&self, source: &str) -> Option<&Heart> {
        self.hearts.get(&self.heart_key(source))
    }

    /// The topics there are views on now, with their schema names: the fixed ones, and with
    /// [`EcgPlots::EverySet`] one ECG plot per known electrode set.
    pub fn topics(&self) -> Vec<(String, &'static str)> {
        let mut t = vec![
            (ECG_PLOT_TOPIC.to_string(), ECG_SAMPLE_SCHEMA),
            (HEART_TOPIC.to_string(), POINT_CLOUD_SCHEMA),
            (ELECTRODES_TOPIC.to_string(), SCENE_UPDATE_SCHEMA),
            (DIAGNOSIS_LOG_TOPIC.to_string(), LOG_SCHEMA),
        ];
        if self.ecg_plots == EcgPlots::EverySet {
            let names: BTreeSet<&String> = self
                .hearts
                .values()
                .flat_map(|h| h.set_names.iter().map(|(_, n)| n))
                .collect();
            for name in names {
                t.push((ecg_plot_topic(name), ECG_SAMPLE_SCHEMA));
            }
        }
        t
    }

    pub fn on_anatomy(&mut self, a: &Anatomy, t: u64) -> Option<ViewMessage> {
        let s = a.spacing_mm;
        let points: Vec<[f32; 3]> = a
            .ijk
            .chunks_exact(3)
            .map(|c| {
                let p = |k: usize| ((a.origin_mm[k] + f64::from(c[k]) * s) / 1000.0) as f32;
                [p(0), p(1), p(2)]
            })
            .collect();
        let source = a.header.source_node.clone();
        if !self.hearts.contains_key(&source) {
            // Electrode sets that came before any anatomy belong to this heart.
            let early = self.hearts.remove("").unwrap_or_default();
            self.hearts.insert(source.clone(), early);
        }
        self.latest_heart = source.clone();
        let early_sets = self.early_sets.remove(&source);
        let heart = self.heart_mut(&source);
        heart.points = Some(points);
        heart.activation = None;
        heart.vm = None;
        if let Some(sets) = early_sets {
            heart.place(&sets, true);
        }
        self.heart(&source, t)
    }

    pub fn on_activation(&mut self, m: &ActivationMap, t: u64) -> Option<ViewMessage> {
        let source = &m.header.source_node;
        self.heart_mut(source).activation = Some(m.activation_ms.clone());
        self.heart(source, t)
    }

    /// A heart cloud for one in `heart_vm_stride` frames of its heart, and for the final one.
    pub fn on_vm(&mut self, v: &VmFrameView<'_>, t: u64) -> Option<ViewMessage> {
        let stride = self.heart_vm_stride;
        let source = &v.header.source_node;
        let heart = self.heart_mut(source);
        let due = heart.vm_frames.is_multiple_of(stride) || v.final_frame;
        heart.vm_frames += 1;
        if !due {
            return None;
        }
        heart.vm = Some(v.vm_mv().into_owned());
        self.heart(source, t)
    }

    /// One point cloud of the current state of `source`'s heart (none until its anatomy is
    /// known).
    fn heart(&mut self, source: &str, t: u64) -> Option<ViewMessage> {
        let heart = self.heart_of(source)?;
        let points = heart.points.as_ref()?;
        let value = |field: &Option<Vec<f32>>, i: usize| {
            field
                .as_ref()
                .and_then(|v| v.get(i).copied())
                .unwrap_or(f32::NAN)
        };
        let activation: Vec<f32> = (0..points.len())
            .map(|i| value(&heart.activation, i))
            .collect();
        let vm: Vec<f32> = (0..points.len()).map(|i| value(&heart.vm, i)).collect();
        let msg = point_cloud_json(points, &[("activation_ms", &activation), ("vm_mv", &vm)], t);
        self.heart_seq = self.heart_seq.wrapping_add(1);
        Some(ViewMessage {
            topic: HEART_TOPIC.to_string(),
            schema_name: POINT_CLOUD_SCHEMA,
            log_time_ns: t,
            sequence: self.heart_seq,
            latched: true,
            json: msg.to_string(),
        })
    }

    pub fn on_electrodes(&mut self, m: &ElectrodeSets, t: u64) -> Option<ViewMessage> {
        let source = &m.header.source_node;
        let latest_places_its_own = self
            .hearts
            .get(&self.latest_heart)
            .is_some_and(|h| h.own_electrodes);
        let has_heart = self.hearts.contains_key(source);
        if !has_heart && latest_places_its_own {
            self.early_sets.insert(source.clone(), m.clone());
        } else {
            self.heart_mut(source).place(m, has_heart);
        }
        let set = baseline_set(m)?;
        let colour = json!({"r": 1.0, "g": 0.75, "b": 0.1, "a": 1.0});
        let white = json!({"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0});
        let mut spheres = Vec::new();
        let mut texts = Vec::new();
        for (i, p) in set.positions_mm.chunks_exact(3).enumerate() {
            let (x, y, z) = (p[0] / 1000.0, p[1] / 1000.0, p[2] / 1000.0);
            spheres.push(json!({
                "pose": identity_pose(x, y, z),
                "size": {"x": 0.012, "y": 0.012, "z": 0.012},
                "color": colour,
            }));
            let name = m
                .electrode_names
                .get(i)
                .cloned()
                .unwrap_or_else(|| format!("E{i}"));
            texts.push(json!({
                "pose": identity_pose(x, y, z + 0.012),
                "billboard": true,
                "font_size": 14.0,
                "scale_invariant": true,
                "color": white,
                "text": name,
            }));
        }
        let msg = json!({
            "deletions": [],
            "entities": [{
                "timestamp": stamp(t),
                "frame_id": FRAME,
                "id": format!("electrodes-{}", set.name),
                "lifetime": {"sec": 0, "nsec": 0},
                "frame_locked": true,
                "metadata": [],
                "arrows": [], "cubes": [], "spheres": spheres, "cylinders": [],
                "lines": [], "triangles": [], "texts": texts, "models": [],
            }],
        });
        Some(ViewMessage {
            topic: ELECTRODES_TOPIC.to_string(),
            schema_name: SCENE_UPDATE_SCHEMA,
            log_time_ns: t,
            sequence: 0,
            latched: true,
            json: msg.to_string(),
        })
    }

    /// The name of electrode set `id` of `source`'s heart.
    fn set_name(&self, source: &str, id: u32) -> String {
        self.heart_of(source)
            .and_then(|h| h.set_names.iter().find(|(i, _)| *i == id))
            .map_or_else(|| format!("set {id}"), |(_, n)| n.clone())
    }

    /// One plot message per sample and plotted set; sample i is logged i ms after the block's
    /// own log time, so the samples of a block keep their order on the timeline. `wants` says
    /// whether anyone takes a topic, so unwatched plots cost nothing.
    pub fn on_ecg(&self, b: &EcgBlock, t: u64, wants: &dyn Fn(&str) -> bool) -> Vec<ViewMessage> {
        let mut plots: Vec<(String, usize)> = Vec::new();
        let source = &b.header.source_node;
        let baseline_index = self
            .heart_of(source)
            .and_then(|h| h.baseline_id)
            .and_then(|id| b.electrode_set_ids.iter().position(|&s| s == id))
            .unwrap_or(0);
        if wants(ECG_PLOT_TOPIC) && !b.electrode_set_ids.is_empty() {
            plots.push((ECG_PLOT_TOPIC.to_string(), baseline_index));
        }
        if self.ecg_plots == EcgPlots::EverySet {
            for (index, id) in b.electrode_set_ids.iter().enumerate() {
                let topic = ecg_plot_topic(&self.set_name(source, *id));
                if wants(&topic) {
                    plots.push((topic, index));
                }
            }
        }
        let dt_ms = if b.sample_rate_hz > 0.0 {
            1000.0 / b.sample_rate_hz
        } else {
            1.0
        };
        let mut out = Vec::new();
        for (topic, set_index) in plots {
            let name = b
                .electrode_set_ids
                .get(set_index)
                .map_or_else(String::new, |id| self.set_name(source, *id));
            let leads: Vec<Option<&[f32]>> =
                (0..b.leads.len()).map(|l| b.lead(set_index, l)).collect();
            for i in 0..b.n_samples as usize {
                let mut m = serde_json::Map::new();
                m.insert("t_ms".into(), json!(b.t0_ms + i as f64 * dt_ms));
                m.insert("electrode_set".into(), json!(name));
                for (lead_name, lead) in b.leads.iter().zip(&leads) {
                    if let Some(v) = lead.and_then(|l| l.get(i)) {
                        m.insert(lead_name.clone(), json!(f64::from(*v)));
                    }
                }
                out.push(ViewMessage {
                    topic: topic.clone(),
                    schema_name: ECG_SAMPLE_SCHEMA,
                    log_time_ns: t + (i as f64 * dt_ms * 1e6) as u64,
                    sequence: u32::try_from(i).unwrap_or(u32::MAX),
                    latched: false,
                    json: Value::Object(m).to_string(),
                });
            }
        }
        out
    }

    /// A log line for the Log panel: which set, which beat, what the criteria found.
    pub fn on_diagnosis(&mut self, d: &Diagnosis, t: u64) -> ViewMessage {
        let set = self.set_name(&d.header.source_node, d.electrode_set_id);
        let who = if d.sex.is_empty() {
            String::new()
        } else {
            format!(" ({} {:.0} y, {})", d.sex, d.age_years, d.guideline)
        };
        let finding = if d.st_elevation {
            format!(
                "ST elevation criteria met in {} (contiguous {})",
                d.elevated_leads.join(", "),
                d.contiguous_pairs.join(", ")
            )
        } else {
            "no ST elevation".to_string()
        };
        let mut extra = Vec::new();
        if d.st_depression {
            extra.push("ST depression".to_string());
        }
        if d.qrs_prolonged {
            extra.push("QRS prolonged".to_string());
        }
        if d.tpte_prolonged {
            extra.push("Tpeak-Tend prolonged".to_string());
        }
        extra.extend(d.flags.iter().cloned());
        let extra = if extra.is_empty() {
            String::new()
        } else {
            format!("; {}", extra.join(", "))
        };
        let message = format!(
            "set {set}, beat {}{who}: {finding}; max QRS {:.0} ms{extra}",
            d.beat, d.max_qrs_duration_ms
        );
        // foxglove.Log levels: 2 INFO, 3 WARNING.
        let level = if d.st_elevation { 3 } else { 2 };
        let msg = json!({
            "timestamp": stamp(t),
            "level": level,
            "message": message,
            "name": if d.header.source_node.is_empty() { "diagnosis".to_string() } else { d.header.source_node.clone() },
            "file": "",
            "line": 0,
        });
        self.diagnosis_seq = self.diagnosis_seq.wrapping_add(1);
        ViewMessage {
            topic: DIAGNOSIS_LOG_TOPIC.to_string(),
            schema_name: LOG_SCHEMA,
            log_time_ns: t,
            sequence: self.diagnosis_seq,
            latched: false,
            json: msg.to_string(),
        }
    }
}

/// The view messages one bus payload of type `type_name` makes (none for types without a
/// view, or a payload that does not decode: the caller has checked and counted those).
pub fn view_messages(
    views: &mut Views,
    type_name: &str,
    bytes: &[u8],
    t: u64,
    wants: &dyn Fn(&str) -> bool,
) -> Vec<ViewMessage> {
    let one = |m: Option<ViewMessage>| m.into_iter().collect();
    match type_name {
        "Anatomy" => {
            Anatomy::decode(bytes).map_or_else(|_| Vec::new(), |a| one(views.on_anatomy(&a, t)))
        }
        "ElectrodeSets" => ElectrodeSets::decode(bytes)
            .map_or_else(|_| Vec::new(), |e| one(views.on_electrodes(&e, t))),
        "ActivationMap" => ActivationMap::decode(bytes)
            .map_or_else(|_| Vec::new(), |a| one(views.on_activation(&a, t))),
        "VmFrame" => {
            VmFrameView::parse(bytes).map_or_else(|_| Vec::new(), |f| one(views.on_vm(&f, t)))
        }
        "EcgBlock" => {
            EcgBlock::decode(bytes).map_or_else(|_| Vec::new(), |b| views.on_ecg(&b, t, wants))
        }
        "Diagnosis" => Diagnosis::decode(bytes)
            .map_or_else(|_| Vec::new(), |d| vec![views.on_diagnosis(&d, t)]),
        _ => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_the_standard_alphabet() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
        assert_eq!(base64(&[0xff, 0xfe]), "//4=");
    }

    #[test]
    fn schemas_are_json() {
        for s in [
            point_cloud_schema(),
            scene_update_schema(),
            ecg_plot_schema(&LEADS),
            log_schema(),
        ] {
            let v: Value = serde_json::from_str(&s).expect("valid JSON schema");
            assert_eq!(v["type"], "object");
        }
        for name in [
            ECG_SAMPLE_SCHEMA,
            POINT_CLOUD_SCHEMA,
            SCENE_UPDATE_SCHEMA,
            LOG_SCHEMA,
        ] {
            assert!(schema_of(name).is_some(), "{name}");
        }
        assert!(schema_of("nope").is_none());
    }

    fn anatomy(source: &str, cells: u32) -> Anatomy {
        let mut a = Anatomy {
            spacing_mm: 2.0,
            ijk: (0..cells).flat_map(|i| [i, 0, 0]).collect(),
            ..Anatomy::default()
        };
        a.header.schema = Anatomy::schema_id();
        a.header.source_node = source.into();
        a
    }

    fn vm(source: &str, cells: usize, value: f32) -> Vec<u8> {
        let mut f = crate::VmFrame {
            vm_mv: vec![value; cells],
            ..crate::VmFrame::default()
        };
        f.header.schema = crate::VmFrame::schema_id();
        f.header.source_node = source.into();
        f.encode()
    }

    /// The points of a heart cloud and its Vm field, decoded from the view's JSON.
    fn cloud(m: &ViewMessage) -> (usize, Vec<f32>) {
        let v: Value = serde_json::from_str(&m.json).expect("JSON");
        let stride = v["point_stride"].as_u64().expect("stride") as usize;
        let data = v["data"].as_str().expect("data");
        let bytes = base64_decode(data);
        let n = bytes.len() / stride;
        let vm = (0..n)
            .map(|i| {
                let o = i * stride + stride - 4;
                f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]])
            })
            .collect();
        (n, vm)
    }

    fn base64_decode(s: &str) -> Vec<u8> {
        const A: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let digits: Vec<u32> = s
            .bytes()
            .filter(|&c| c != b'=')
            .map(|c| A.iter().position(|&a| a == c).expect("base64 digit") as u32)
            .collect();
        digits
            .chunks(4)
            .flat_map(|q| {
                let n = q.iter().fold(0u32, |acc, d| (acc << 6) | d) << (6 * (4 - q.len()));
                let b = n.to_be_bytes();
                b[1..q.len()].to_vec()
            })
            .collect()
    }

    /// Two sweep workers stream two hearts at once: each frame is drawn on its own heart's
    /// cells; a pipeline's solver (no anatomy of its own) draws on the latest anatomy.
    #[test]
    fn a_workers_sets_read_before_its_anatomy_stay_its_own() {
        let mut v = Views::new(1, EcgPlots::EverySet);
        let sets = |source: &str, name: &str| {
            let mut m = ElectrodeSets {
                sets: vec![crate::ElectrodeSet {
                    id: 0,
                    name: name.into(),
                    positions_mm: vec![0.0; 30],
                    ..Default::default()
                }],
                ..ElectrodeSets::default()
            };
            m.header.source_node = source.into();
            m
        };
        v.on_anatomy(&anatomy("worker-1", 3), 0);
        v.on_electrodes(&sets("worker-1", "baseline"), 0);
        // worker-2's sets come in before its anatomy: they are not worker-1's.
        v.on_electrodes(&sets("worker-2", "moved"), 1);
        assert_eq!(v.set_name("worker-1", 0), "baseline");
        v.on_anatomy(&anatomy("worker-2", 5), 2);
        assert_eq!(v.set_name("worker-2", 0), "moved");
        assert_eq!(v.set_name("worker-1", 0), "baseline");
        // A pipeline: the electrodes node places the sets of the anatomy node's heart.
        let mut p = Views::new(1, EcgPlots::EverySet);
        p.on_anatomy(&anatomy("anatomy", 3), 0);
        p.on_electrodes(&sets("electrodes", "baseline"), 1);
        assert_eq!(p.set_name("ecg", 0), "baseline");
    }

    #[test]
    fn two_workers_hearts_never_mix() {
        let mut v = Views::new(1, EcgPlots::Baseline);
        let wants = |_: &str| true;
        let frame = |v: &mut Views, bytes: &[u8]| {
            view_messages(v, "VmFrame", bytes, 1, &wants)
                .first()
                .map(cloud)
                .expect("a heart cloud")
        };
        let a = anatomy("worker-1", 3).encode();
        let b = anatomy("worker-2", 5).encode();
        assert_eq!(view_messages(&mut v, "Anatomy", &a, 0, &wants).len(), 1);
        assert_eq!(view_messages(&mut v, "Anatomy", &b, 0, &wants).len(), 1);
        assert_eq!(
            frame(&mut v, &vm("worker-1", 3, -80.0)),
            (3, vec![-80.0; 3])
        );
        assert_eq!(frame(&mut v, &vm("worker-2", 5, 20.0)), (5, vec![20.0; 5]));
        // worker-1's next frame still has its own three cells.
        assert_eq!(frame(&mut v, &vm("worker-1", 3, 10.0)), (3, vec![10.0; 3]));
        // A solver that published no anatomy: the latest heart (worker-2's five cells).
        assert_eq!(frame(&mut v, &vm("solver", 5, 1.0)), (5, vec![1.0; 5]));
    }

    #[test]
    fn set_names_become_topic_safe_plot_topics() {
        assert_eq!(ecg_plot_topic("baseline"), "/cardiotwin/ecg_plot/baseline");
        assert_eq!(
            ecg_plot_topic("up 2cm/rot+10"),
            "/cardiotwin/ecg_plot/up_2cm_rot_10"
        );
    }
}
