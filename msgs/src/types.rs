//! The message types of the data flow (the README's diagram): one per topic family.

use crate::codec::{CdrStruct, cdr_struct, message};

cdr_struct! {
    /// Common header of every message.
    pub struct Header {
        /// `cardiotwin_msgs/msg/<Type>@<version>`; set by the publisher.
        pub schema: String,
        pub session: String,
        pub sequence: u64,
        pub sim_time_ms: f64,
        /// Unix time of publication.
        pub wall_time_ns: i64,
        pub source_node: String,
    }
}

message! {
    /// The heart the solver runs on (latched).
    pub struct Anatomy [topic = "anatomy", version = 2, latched = true, lossless = true, large = true, deps = []] {
        pub header: Header,
        pub subject_id: String,
        /// "F", "M", or "" when unknown.
        pub sex: String,
        pub age_years: f64,
        pub spacing_mm: f64,
        pub origin_mm: [f64; 3],
        pub dims: [u32; 3],
        pub myocardial_volume_ml: f64,
        pub centre_mm: [f64; 3],
        /// Spin, verticality and tilt, degrees.
        pub orientation_deg: [f64; 3],
        /// The subject's own electrodes (RA, LA, LL, RL, V1..V6), 3 values each, or empty.
        pub electrodes_mm: Vec<f64>,
        /// Three per cell.
        pub ijk: Vec<u32>,
        pub fibre: Vec<f32>,
        pub sheet: Vec<f32>,
        pub normal: Vec<f32>,
        pub cell_type: Vec<u8>,
        pub zone: Vec<u8>,
        pub conductivity_multiplier: Vec<f32>,
        pub iks_scale: Vec<f32>,
        /// Four per cell (tm, ab, rt, tv) or empty.
        pub uvc: Vec<f32>,
        pub stimulus_cells: Vec<u32>,
        pub stimulus_times_ms: Vec<f32>,
        /// One per stimulus cell: 1 where the endocardial schedule stimulates it (at the cell
        /// model's own pacing amplitude), 0 at a root site (the paper's 120 uA/uF).
        pub stimulus_from_schedule: Vec<u8>,
    }
}

impl Anatomy {
    pub fn cell_count(&self) -> usize {
        self.cell_type.len()
    }
}

cdr_struct! {
    /// One placement of the ten electrodes relative to the heart.
    pub struct ElectrodeSet {
        pub id: u32,
        pub name: String,
        pub translation_mm: [f64; 3],
        pub spin_deg: f64,
        pub verticality_deg: f64,
        pub tilt_deg: f64,
        /// Three per electrode, heart frame, in `ElectrodeSets::electrode_names` order.
        pub positions_mm: Vec<f64>,
    }
}

impl CdrStruct for ElectrodeSet {
    const MIN_SIZE: usize = 4 + 5 + 24 + 24 + 4;
}

message! {
    /// Every electrode set of the session (latched).
    pub struct ElectrodeSets [topic = "electrodes", version = 1, latched = true, lossless = true, large = false, deps = [ElectrodeSet]] {
        pub header: Header,
        pub electrode_names: Vec<String>,
        pub sets: Vec<ElectrodeSet>,
    }
}

message! {
    /// Vm of every cell at one instant; see `vm_frame` for the zero-copy path.
    pub struct VmFrame [topic = "vm", version = 1, latched = false, lossless = true, large = true, deps = []] {
        pub header: Header,
        pub beat: u32,
        pub final_frame: bool,
        pub vm_mv: Vec<f32>,
    }
}

message! {
    /// Activation and repolarisation times of one beat.
    pub struct ActivationMap [topic = "activation", version = 1, latched = false, lossless = true, large = true, deps = []] {
        pub header: Header,
        pub beat: u32,
        pub activation_ms: Vec<f32>,
        pub repolarisation_ms: Vec<f32>,
    }
}

message! {
    /// A block of twelve-lead samples for every electrode set, `[set][lead][sample]`.
    pub struct EcgBlock [topic = "ecg", version = 1, latched = false, lossless = true, large = false, deps = []] {
        pub header: Header,
        pub sample_rate_hz: f64,
        pub t0_ms: f64,
        pub n_samples: u32,
        pub unit: String,
        pub scale: String,
        pub scale_factor: f64,
        pub leads: Vec<String>,
        pub electrode_set_ids: Vec<u32>,
        pub final_block: bool,
        pub samples: Vec<f32>,
    }
}

impl EcgBlock {
    /// The samples of one lead of one set (indices into `electrode_set_ids` and `leads`).
    pub fn lead(&self, set_index: usize, lead_index: usize) -> Option<&[f32]> {
        let n = self.n_samples as usize;
        let start = (set_index * self.leads.len() + lead_index) * n;
        self.samples.get(start..start + n)
    }
}

cdr_struct! {
    /// Fiducials and amplitudes of one lead; NaN is "not found".
    pub struct LeadMeasurement {
        pub lead: String,
        pub qrs_onset_ms: f64,
        pub qrs_offset_ms: f64,
        pub qrs_duration_ms: f64,
        pub t_peak_ms: f64,
        pub t_end_ms: f64,
        pub tpte_ms: f64,
        pub qt_ms: f64,
        pub st_mv: f64,
        pub t_amplitude_mv: f64,
        pub flags: Vec<String>,
    }
}

impl CdrStruct for LeadMeasurement {
    const MIN_SIZE: usize = 5 + 9 * 8 + 4;
}

message! {
    /// The clinical reading of one beat for one electrode set.
    pub struct Diagnosis [topic = "diagnosis", version = 1, latched = false, lossless = true, large = false, deps = [LeadMeasurement]] {
        pub header: Header,
        pub electrode_set_id: u32,
        pub beat: u32,
        pub sex: String,
        pub age_years: f64,
        pub guideline: String,
        pub leads: Vec<LeadMeasurement>,
        pub st_elevation: bool,
        pub elevated_leads: Vec<String>,
        pub contiguous_pairs: Vec<String>,
        pub thresholds_mv: Vec<f64>,
        pub st_depression: bool,
        pub qrs_prolonged: bool,
        pub max_qrs_duration_ms: f64,
        pub tpte_prolonged: bool,
        pub flags: Vec<String>,
    }
}

cdr_struct! {
    /// A parameter a node declares.
    pub struct ParamDecl {
        pub name: String,
        /// "f64", "i64", "bool" or "string".
        #[serde(rename = "type")]
        pub type_: String,
        pub value_json: String,
        pub unit: String,
        pub min: f64,
        pub max: f64,
        /// "next_step", "next_beat" or "restart".
        pub applies_at: String,
        pub description: String,
    }
}

impl CdrStruct for ParamDecl {
    const MIN_SIZE: usize = 5 * 6 + 16;
}

message! {
    /// The parameters of one node (latched).
    pub struct Params [topic = "params", version = 1, latched = true, lossless = true, large = false, deps = [ParamDecl]] {
        pub header: Header,
        pub node: String,
        pub params: Vec<ParamDecl>,
    }
}

message! {
    /// A request to change one parameter of one node.
    pub struct ParamChange [topic = "param_change", version = 1, latched = false, lossless = true, large = false, deps = []] {
        pub header: Header,
        pub target_node: String,
        pub name: String,
        pub value_json: String,
        pub request_id: u64,
    }
}

message! {
    /// A node's answer to a ParamChange.
    pub struct ParamAck [topic = "param_ack", version = 1, latched = false, lossless = true, large = false, deps = []] {
        pub header: Header,
        pub request_id: u64,
        pub node: String,
        pub name: String,
        pub accepted: bool,
        pub applies_at: String,
        pub reason: String,
    }
}

message! {
    /// Starts, cancels or hands out work of a sweep.
    pub struct SweepCommand [topic = "sweep", version = 1, latched = false, lossless = true, large = false, deps = []] {
        pub header: Header,
        pub sweep_id: String,
        /// "start", "cancel" or "job".
        pub action: String,
        pub spec_json: String,
    }
}

message! {
    /// Liveness and progress of one node.
    pub struct NodeStatus [topic = "status", version = 1, latched = false, lossless = false, large = false, deps = []] {
        pub header: Header,
        pub node: String,
        pub kind: String,
        pub host: String,
        pub pid: u32,
        /// "starting", "running", "done", "failed" or "stopping".
        pub state: String,
        pub progress: f64,
        pub beats_done: u32,
        pub sim_time_ms: f64,
        pub cell_steps_per_s: f64,
        pub eta_s: f64,
        pub message: String,
    }
}

/// Topic names of every message type, for tools that list or record a whole session.
pub const ALL_TOPICS: &[&str] = &[
    "anatomy",
    "electrodes",
    "vm",
    "activation",
    "ecg",
    "diagnosis",
    "params",
    "param_change",
    "param_ack",
    "sweep",
    "status",
];
