//! Views that Foxglove renders without plugins, written beside the CDR channels of a plain
//! MCAP bag: JSON messages with `jsonschema` schemas, two of them Foxglove's own well-known
//! types (recognised by schema name).
//!
//! - `/cardiotwin/ecg_plot`: one message per ECG sample of the baseline electrode set, with a
//!   numeric field per lead (`I`, `II`, ..., `V6`) and the sample's simulated time `t_ms`, so a
//!   Plot panel plots `/cardiotwin/ecg_plot.V2` against `.t_ms` (or against log time).
//! - `/cardiotwin/heart`: `foxglove.PointCloud` of the anatomy's cells (metres, frame `heart`)
//!   with float fields `activation_ms` (NaN until an ActivationMap arrives) and `vm_mv` (from
//!   recorded VmFrames; NaN before the first), so the 3D panel colours by either.
//! - `/cardiotwin/electrodes_scene`: `foxglove.SceneUpdate` with a labelled sphere per electrode of
//!   the baseline placement.
//!
//! rosbags refuses a file that holds a JSON channel, so these views are never written into the
//! rosbag2 layout.

use cardiotwin_msgs::vm_frame::VmFrameView;
use cardiotwin_msgs::{ActivationMap, Anatomy, EcgBlock, ElectrodeSets};
use serde_json::{Value, json};

use crate::bag::BagWriter;
use crate::error::BagError;

pub const ECG_PLOT_TOPIC: &str = "/cardiotwin/ecg_plot";
pub const HEART_TOPIC: &str = "/cardiotwin/heart";
/// Not `/cardiotwin/electrodes`: that is the recorded ElectrodeSets channel itself.
pub const ELECTRODES_TOPIC: &str = "/cardiotwin/electrodes_scene";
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
        "description": "One twelve-lead ECG sample of the baseline electrode set",
        "type": "object",
        "properties": props,
    })
    .to_string()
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

/// The view channels of one bag and what they remember between messages.
#[derive(Debug)]
pub struct Views {
    ecg_plot: u16,
    heart: u16,
    electrodes: u16,
    /// Cell centres in metres, once the anatomy has arrived.
    points: Option<Vec<[f32; 3]>>,
    activation: Option<Vec<f32>>,
    vm: Option<Vec<f32>>,
    /// Which electrode set the ECG plot shows (the one named "baseline", else the first).
    baseline_id: Option<u32>,
    /// A heart cloud is written for one in this many recorded VmFrames.
    heart_vm_stride: u64,
    vm_frames: u64,
}

impl Views {
    pub fn new(bag: &mut BagWriter, heart_vm_stride: u64) -> Result<Self, BagError> {
        Ok(Self {
            ecg_plot: bag.add_json_channel(
                ECG_PLOT_TOPIC,
                "cardiotwin.EcgSample",
                &ecg_plot_schema(&LEADS),
            )?,
            heart: bag.add_json_channel(
                HEART_TOPIC,
                "foxglove.PointCloud",
                &point_cloud_schema(),
            )?,
            electrodes: bag.add_json_channel(
                ELECTRODES_TOPIC,
                "foxglove.SceneUpdate",
                &scene_update_schema(),
            )?,
            points: None,
            activation: None,
            vm: None,
            baseline_id: None,
            heart_vm_stride: heart_vm_stride.max(1),
            vm_frames: 0,
        })
    }

    fn write_json(
        bag: &mut BagWriter,
        channel: u16,
        seq: u32,
        t: u64,
        v: &Value,
    ) -> Result<(), BagError> {
        bag.write(channel, seq, t, t, v.to_string().as_bytes())
    }

    pub fn on_anatomy(&mut self, bag: &mut BagWriter, a: &Anatomy, t: u64) -> Result<(), BagError> {
        let s = a.spacing_mm;
        let points: Vec<[f32; 3]> = a
            .ijk
            .chunks_exact(3)
            .map(|c| {
                let p = |k: usize| ((a.origin_mm[k] + f64::from(c[k]) * s) / 1000.0) as f32;
                [p(0), p(1), p(2)]
            })
            .collect();
        self.points = Some(points);
        self.activation = None;
        self.vm = None;
        self.write_heart(bag, t)
    }

    pub fn on_activation(
        &mut self,
        bag: &mut BagWriter,
        m: &ActivationMap,
        t: u64,
    ) -> Result<(), BagError> {
        self.activation = Some(m.activation_ms.clone());
        self.write_heart(bag, t)
    }

    pub fn on_vm(
        &mut self,
        bag: &mut BagWriter,
        v: &VmFrameView<'_>,
        t: u64,
    ) -> Result<(), BagError> {
        let due = self.vm_frames.is_multiple_of(self.heart_vm_stride) || v.final_frame;
        self.vm_frames += 1;
        if due {
            self.vm = Some(v.vm_mv().into_owned());
            self.write_heart(bag, t)?;
        }
        Ok(())
    }

    /// One point cloud of the current state (skipped until the anatomy is known).
    fn write_heart(&mut self, bag: &mut BagWriter, t: u64) -> Result<(), BagError> {
        let Some(points) = &self.points else {
            return Ok(());
        };
        let value = |field: &Option<Vec<f32>>, i: usize| {
            field
                .as_ref()
                .and_then(|v| v.get(i).copied())
                .unwrap_or(f32::NAN)
        };
        let mut data = Vec::with_capacity(points.len() * 20);
        for (i, p) in points.iter().enumerate() {
            for x in [
                p[0],
                p[1],
                p[2],
                value(&self.activation, i),
                value(&self.vm, i),
            ] {
                data.extend_from_slice(&x.to_le_bytes());
            }
        }
        let f32_field =
            |name: &str, offset: u32| json!({"name": name, "offset": offset, "type": 7});
        let msg = json!({
            "timestamp": stamp(t),
            "frame_id": FRAME,
            "pose": identity_pose(0.0, 0.0, 0.0),
            "point_stride": 20,
            "fields": [
                f32_field("x", 0), f32_field("y", 4), f32_field("z", 8),
                f32_field("activation_ms", 12), f32_field("vm_mv", 16),
            ],
            "data": base64(&data),
        });
        let seq = u32::try_from(self.vm_frames).unwrap_or(u32::MAX);
        Self::write_json(bag, self.heart, seq, t, &msg)
    }

    pub fn on_electrodes(
        &mut self,
        bag: &mut BagWriter,
        m: &ElectrodeSets,
        t: u64,
    ) -> Result<(), BagError> {
        let Some(set) = m
            .sets
            .iter()
            .find(|s| s.name == "baseline")
            .or_else(|| m.sets.first())
        else {
            return Ok(());
        };
        self.baseline_id = Some(set.id);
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
        Self::write_json(bag, self.electrodes, 0, t, &msg)
    }

    /// One plot message per sample of the baseline set; sample i is logged i ms after the
    /// block's own log time, so the samples of a block keep their order on the timeline.
    pub fn on_ecg(&mut self, bag: &mut BagWriter, b: &EcgBlock, t: u64) -> Result<(), BagError> {
        let set_index = self
            .baseline_id
            .and_then(|id| b.electrode_set_ids.iter().position(|&s| s == id))
            .unwrap_or(0);
        let name = match self.baseline_id {
            Some(id) if b.electrode_set_ids.get(set_index) == Some(&id) => "baseline".to_string(),
            _ => format!(
                "set {}",
                b.electrode_set_ids.get(set_index).copied().unwrap_or(0)
            ),
        };
        let leads: Vec<Option<&[f32]>> = (0..b.leads.len()).map(|l| b.lead(set_index, l)).collect();
        let dt_ms = if b.sample_rate_hz > 0.0 {
            1000.0 / b.sample_rate_hz
        } else {
            1.0
        };
        for i in 0..b.n_samples as usize {
            let mut m = serde_json::Map::new();
            let t_ms = b.t0_ms + i as f64 * dt_ms;
            m.insert("t_ms".into(), json!(t_ms));
            m.insert("electrode_set".into(), json!(name));
            for (name, lead) in b.leads.iter().zip(&leads) {
                if let Some(v) = lead.and_then(|l| l.get(i)) {
                    m.insert(name.clone(), json!(f64::from(*v)));
                }
            }
            let at = t + (i as f64 * dt_ms * 1e6) as u64;
            let seq = u32::try_from(i).unwrap_or(u32::MAX);
            Self::write_json(bag, self.ecg_plot, seq, at, &Value::Object(m))?;
        }
        Ok(())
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
        ] {
            let v: Value = serde_json::from_str(&s).expect("valid JSON schema");
            assert_eq!(v["type"], "object");
        }
    }
}
