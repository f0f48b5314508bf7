//! Shared pieces of the end-to-end tests: one sample of every message type, and helpers to
//! give each test its own session and loopback port.

use cardiotwin_msgs::*;

/// One message of every type, with values that exercise every field kind.
pub fn one_of_each() -> Vec<(&'static str, serde_json::Value, Vec<u8>)> {
    fn entry<M: Message>(m: M) -> (&'static str, serde_json::Value, Vec<u8>) {
        (
            M::TOPIC,
            serde_json::to_value(&m).unwrap_or_default(),
            m.encode(),
        )
    }
    let h = |schema: String| Header {
        schema,
        session: String::new(),
        sequence: 0,
        sim_time_ms: 1.5,
        wall_time_ns: 0,
        source_node: String::new(),
    };
    vec![
        entry(Anatomy {
            header: h(Anatomy::schema_id()),
            subject_id: "slab".into(),
            sex: "F".into(),
            age_years: 50.0,
            spacing_mm: 1.0,
            origin_mm: [0.0; 3],
            dims: [2, 1, 1],
            myocardial_volume_ml: 0.002,
            centre_mm: [0.5, 0.0, 0.0],
            orientation_deg: [0.0; 3],
            electrodes_mm: vec![],
            ijk: vec![0, 0, 0, 1, 0, 0],
            fibre: vec![1.0, 0.0, 0.0, 1.0, 0.0, 0.0],
            sheet: vec![0.0, 1.0, 0.0, 0.0, 1.0, 0.0],
            normal: vec![0.0, 0.0, 1.0, 0.0, 0.0, 1.0],
            cell_type: vec![0, 2],
            zone: vec![0, 0],
            conductivity_multiplier: vec![1.0, 1.0],
            iks_scale: vec![1.0, 1.0],
            uvc: vec![],
            stimulus_cells: vec![0],
            stimulus_times_ms: vec![0.0],
            stimulus_from_schedule: vec![0],
        }),
        entry(ElectrodeSets {
            header: h(ElectrodeSets::schema_id()),
            electrode_names: vec!["RA".into()],
            sets: vec![ElectrodeSet {
                id: 0,
                name: "baseline".into(),
                positions_mm: vec![1.0, 2.0, 3.0],
                ..Default::default()
            }],
        }),
        entry(VmFrame {
            header: h(VmFrame::schema_id()),
            beat: 0,
            final_frame: false,
            vm_mv: vec![-85.0, 10.0],
        }),
        entry(ActivationMap {
            header: h(ActivationMap::schema_id()),
            beat: 0,
            activation_ms: vec![0.0, 2.0],
            repolarisation_ms: vec![250.0, 251.0],
        }),
        entry(EcgBlock {
            header: h(EcgBlock::schema_id()),
            sample_rate_hz: 1000.0,
            t0_ms: 0.0,
            n_samples: 1,
            unit: "mV".into(),
            scale: "physical".into(),
            scale_factor: 0.2,
            leads: vec!["I".into()],
            electrode_set_ids: vec![0],
            final_block: true,
            samples: vec![0.5],
        }),
        entry(Diagnosis {
            header: h(Diagnosis::schema_id()),
            sex: "M".into(),
            age_years: 45.0,
            guideline: "fourth-universal-2018".into(),
            leads: vec![LeadMeasurement {
                lead: "V2".into(),
                st_mv: 0.3,
                ..Default::default()
            }],
            st_elevation: true,
            elevated_leads: vec!["V2".into(), "V3".into()],
            contiguous_pairs: vec!["V2-V3".into()],
            thresholds_mv: vec![0.2],
            ..Default::default()
        }),
        entry(Params {
            header: h(Params::schema_id()),
            node: "solver".into(),
            params: vec![ParamDecl {
                name: "beats".into(),
                type_: "i64".into(),
                value_json: "1".into(),
                ..Default::default()
            }],
        }),
        entry(ParamChange {
            header: h(ParamChange::schema_id()),
            target_node: "solver".into(),
            name: "beats".into(),
            value_json: "2".into(),
            request_id: 1,
        }),
        entry(ParamAck {
            header: h(ParamAck::schema_id()),
            request_id: 1,
            node: "solver".into(),
            name: "beats".into(),
            accepted: true,
            applies_at: "next_beat".into(),
            reason: String::new(),
        }),
        entry(SweepCommand {
            header: h(SweepCommand::schema_id()),
            sweep_id: "s".into(),
            action: "start".into(),
            spec_json: "{}".into(),
        }),
        entry(NodeStatus {
            header: h(NodeStatus::schema_id()),
            node: "x".into(),
            kind: "x".into(),
            state: "running".into(),
            ..Default::default()
        }),
    ]
}

/// A session name unique to this test process and tag, so parallel tests never meet.
pub fn unique_session(tag: &str) -> String {
    format!("t{}-{}", std::process::id(), tag)
}

/// A free loopback TCP port, found by binding port 0.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or(17447)
}
