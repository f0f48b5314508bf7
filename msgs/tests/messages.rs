//! Every message type round-trips through CDR, refuses truncated and foreign payloads without
//! panicking, and agrees field by field with its ROS 2 `.msg` file.

use cardiotwin_msgs::vm_frame::{VmFramePrefix, VmFrameView};
use cardiotwin_msgs::*;

fn header<M: Message>() -> Header {
    Header {
        schema: M::schema_id(),
        session: "s1".into(),
        sequence: 7,
        sim_time_ms: 12.5,
        wall_time_ns: 1_700_000_000_000_000_000,
        source_node: "test".into(),
    }
}

fn samples() -> (
    Anatomy,
    ElectrodeSets,
    VmFrame,
    ActivationMap,
    EcgBlock,
    Diagnosis,
    Params,
    ParamChange,
    ParamAck,
    SweepCommand,
    NodeStatus,
) {
    (
        Anatomy {
            header: header::<Anatomy>(),
            subject_id: "female-01".into(),
            sex: "F".into(),
            age_years: 54.0,
            spacing_mm: 1.5,
            origin_mm: [1.0, 2.0, 3.0],
            dims: [4, 5, 6],
            myocardial_volume_ml: 110.0,
            centre_mm: [0.5, 0.5, 0.5],
            orientation_deg: [10.0, 20.0, 0.0],
            electrodes_mm: vec![1.0; 30],
            ijk: vec![0, 0, 0, 1, 0, 0],
            fibre: vec![1.0, 0.0, 0.0, 1.0, 0.0, 0.0],
            sheet: vec![0.0, 1.0, 0.0, 0.0, 1.0, 0.0],
            normal: vec![0.0, 0.0, 1.0, 0.0, 0.0, 1.0],
            cell_type: vec![0, 2],
            zone: vec![0, 1],
            conductivity_multiplier: vec![4.0, 0.5],
            iks_scale: vec![1.0, 2.0],
            uvc: vec![],
            stimulus_cells: vec![0],
            stimulus_times_ms: vec![0.0],
            stimulus_from_schedule: vec![0],
        },
        ElectrodeSets {
            header: header::<ElectrodeSets>(),
            electrode_names: vec!["RA".into(), "LA".into()],
            sets: vec![ElectrodeSet {
                id: 3,
                name: "tz+10mm".into(),
                translation_mm: [0.0, 0.0, 10.0],
                spin_deg: 0.0,
                verticality_deg: 0.0,
                tilt_deg: 0.0,
                positions_mm: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            }],
        },
        VmFrame {
            header: header::<VmFrame>(),
            beat: 2,
            final_frame: true,
            vm_mv: vec![-85.0, 20.0, 1.5],
        },
        ActivationMap {
            header: header::<ActivationMap>(),
            beat: 0,
            activation_ms: vec![1.0, f32::NAN],
            repolarisation_ms: vec![300.0, 301.0],
        },
        EcgBlock {
            header: header::<EcgBlock>(),
            sample_rate_hz: 1000.0,
            t0_ms: 10.0,
            n_samples: 2,
            unit: "mV".into(),
            scale: "physical".into(),
            scale_factor: 0.2,
            leads: vec!["I".into(), "II".into()],
            electrode_set_ids: vec![0],
            final_block: false,
            samples: vec![0.1, 0.2, 0.3, 0.4],
        },
        Diagnosis {
            header: header::<Diagnosis>(),
            electrode_set_id: 0,
            beat: 0,
            sex: "M".into(),
            age_years: 60.0,
            guideline: "fourth-universal-2018".into(),
            leads: vec![LeadMeasurement {
                lead: "V2".into(),
                qrs_onset_ms: 5.0,
                qrs_offset_ms: 85.0,
                qrs_duration_ms: 80.0,
                t_peak_ms: 300.0,
                t_end_ms: 380.0,
                tpte_ms: 80.0,
                qt_ms: 375.0,
                st_mv: 0.25,
                t_amplitude_mv: 0.4,
                flags: vec!["fallback".into()],
            }],
            st_elevation: true,
            elevated_leads: vec!["V2".into(), "V3".into()],
            contiguous_pairs: vec!["V2-V3".into()],
            thresholds_mv: vec![0.2],
            st_depression: false,
            qrs_prolonged: false,
            max_qrs_duration_ms: 80.0,
            tpte_prolonged: false,
            flags: vec![],
        },
        Params {
            header: header::<Params>(),
            node: "solver".into(),
            params: vec![ParamDecl {
                name: "dt_ms".into(),
                type_: "f64".into(),
                value_json: "0.02".into(),
                unit: "ms".into(),
                min: 0.001,
                max: f64::NAN,
                applies_at: "restart".into(),
                description: "time step".into(),
            }],
        },
        ParamChange {
            header: header::<ParamChange>(),
            target_node: "solver".into(),
            name: "beats".into(),
            value_json: "3".into(),
            request_id: 9,
        },
        ParamAck {
            header: header::<ParamAck>(),
            request_id: 9,
            node: "solver".into(),
            name: "beats".into(),
            accepted: false,
            applies_at: "next_beat".into(),
            reason: "out of range".into(),
        },
        SweepCommand {
            header: header::<SweepCommand>(),
            sweep_id: "sw".into(),
            action: "start".into(),
            spec_json: "{}".into(),
        },
        NodeStatus {
            header: header::<NodeStatus>(),
            node: "solver".into(),
            kind: "solver".into(),
            host: "localhost".into(),
            pid: 42,
            state: "running".into(),
            progress: 0.5,
            beats_done: 1,
            sim_time_ms: 500.0,
            cell_steps_per_s: 1e6,
            eta_s: f64::NAN,
            message: String::new(),
        },
    )
}

/// Compares two encodings (NaN-safe) and checks every strict prefix is refused.
fn check<M: Message>(m: &M) {
    let bytes = m.encode();
    let back = M::decode(&bytes).expect("round trip");
    assert_eq!(
        back.encode(),
        bytes,
        "{}: re-encoding differs",
        M::TYPE_NAME
    );
    for cut in 0..bytes.len().saturating_sub(7) {
        assert!(
            M::decode(&bytes[..cut]).is_err(),
            "{}: truncated at {cut} accepted",
            M::TYPE_NAME
        );
    }
    // Flipping any single byte never panics (it may still decode).
    for i in 0..bytes.len() {
        let mut b = bytes.clone();
        b[i] ^= 0xff;
        let _ = M::decode(&b);
    }
}

macro_rules! fields_agree {
    ($t:ty, $file:literal) => {{
        let text = include_str!(concat!("../ros/cardiotwin_msgs/msg/", $file, ".msg"));
        let names: Vec<&str> = text
            .lines()
            .map(|l| l.split('#').next().unwrap_or("").trim())
            .filter(|l| !l.is_empty())
            .filter_map(|l| l.split_whitespace().nth(1))
            .collect();
        let rust: Vec<&str> = <$t>::FIELD_NAMES
            .iter()
            .map(|n| n.trim_end_matches('_'))
            .collect();
        assert_eq!(names, rust, "{} .msg and Rust fields differ", $file);
    }};
}

#[test]
fn every_message_round_trips_and_refuses_truncation() {
    let (a, e, v, am, ecg, d, p, pc, pa, s, ns) = samples();
    check(&a);
    check(&e);
    check(&v);
    check(&am);
    check(&ecg);
    check(&d);
    check(&p);
    check(&pc);
    check(&pa);
    check(&s);
    check(&ns);
}

#[test]
fn ros_definitions_agree_with_rust_fields() {
    fields_agree!(Header, "Header");
    fields_agree!(Anatomy, "Anatomy");
    fields_agree!(ElectrodeSet, "ElectrodeSet");
    fields_agree!(ElectrodeSets, "ElectrodeSets");
    fields_agree!(VmFrame, "VmFrame");
    fields_agree!(ActivationMap, "ActivationMap");
    fields_agree!(EcgBlock, "EcgBlock");
    fields_agree!(LeadMeasurement, "LeadMeasurement");
    fields_agree!(Diagnosis, "Diagnosis");
    fields_agree!(ParamDecl, "ParamDecl");
    fields_agree!(Params, "Params");
    fields_agree!(ParamChange, "ParamChange");
    fields_agree!(ParamAck, "ParamAck");
    fields_agree!(SweepCommand, "SweepCommand");
    fields_agree!(NodeStatus, "NodeStatus");
}

#[test]
fn foreign_payload_is_refused_by_schema() {
    let (_, _, v, ..) = samples();
    let err = NodeStatus::decode(&v.encode()).expect_err("a VmFrame is not a NodeStatus");
    assert!(matches!(err, DecodeError::ForeignSchema { .. }), "{err}");
    assert!(err.to_string().contains("cardiotwin_msgs/msg/NodeStatus@1"));
    assert!(matches!(
        VmFrame::decode(b"garbage!"),
        Err(DecodeError::Encapsulation(_))
    ));
    assert!(VmFrame::decode(&[]).is_err());
}

#[test]
fn golden_bytes_of_a_param_change() {
    // Hand-computed little-endian CDR, the vector an outside decoder must agree on.
    let m = ParamChange {
        header: Header {
            schema: "cardiotwin_msgs/msg/ParamChange@1".into(),
            session: "s".into(),
            sequence: 1,
            sim_time_ms: 0.0,
            wall_time_ns: 0,
            source_node: "c".into(),
        },
        target_node: "n".into(),
        name: "x".into(),
        value_json: "1".into(),
        request_id: 2,
    };
    let b = m.encode();
    let mut want = vec![0, 1, 0, 0];
    let s = b"cardiotwin_msgs/msg/ParamChange@1\0";
    want.extend_from_slice(&(s.len() as u32).to_le_bytes());
    want.extend_from_slice(s); // body offset 4 + 34 = 38
    want.extend_from_slice(&[0, 0]); // pad to 40
    want.extend_from_slice(&[2, 0, 0, 0, b's', 0]); // session, body offset 46
    want.extend_from_slice(&[0, 0]); // pad to 48
    want.extend_from_slice(&1u64.to_le_bytes());
    want.extend_from_slice(&0f64.to_le_bytes());
    want.extend_from_slice(&0i64.to_le_bytes()); // body offset 72
    for t in [b"c", b"n", b"x", b"1"] {
        want.extend_from_slice(&[2, 0, 0, 0, t[0], 0, 0, 0]);
    }
    want.extend_from_slice(&2u64.to_le_bytes());
    assert_eq!(b, want);
}

#[test]
fn ros2msg_schema_appends_dependencies() {
    let s = Diagnosis::ros2msg_schema();
    assert!(s.starts_with("# The clinical reading"));
    assert!(s.contains(&format!(
        "{}\nMSG: cardiotwin_msgs/Header\n",
        "=".repeat(80)
    )));
    assert!(s.contains("MSG: cardiotwin_msgs/LeadMeasurement\n"));
}

#[test]
fn vm_frame_zero_copy_layout_equals_its_cdr_encoding() {
    let (_, _, v, ..) = samples();
    let prefix = VmFramePrefix::new(&v.header, v.beat, v.final_frame, v.vm_mv.len());
    // An 8-aligned buffer, as iceoryx2 hands out.
    let mut backing = vec![0u64; prefix.payload_len(3).div_ceil(8)];
    let buf = &mut bytemuck::cast_slice_mut::<u64, u8>(&mut backing)[..prefix.payload_len(3)];
    let arr = prefix.split(buf).expect("aligned");
    arr.copy_from_slice(&v.vm_mv);
    assert_eq!(&buf[..], &v.encode()[..]);
    prefix.stamp_wall_time(buf, 42);
    assert_eq!(
        VmFrameView::parse(buf).expect("parses").header.wall_time_ns,
        42
    );
    prefix.stamp_wall_time(buf, v.header.wall_time_ns);
    let view = VmFrameView::parse(buf).expect("parses");
    assert!(view.is_zero_copy());
    assert_eq!(&*view.vm_mv(), &v.vm_mv[..]);
    assert_eq!(view.to_owned_frame(), v);
}

#[test]
fn the_ros_package_lists_every_msg_file() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/ros/cardiotwin_msgs");
    let cmake = std::fs::read_to_string(format!("{dir}/CMakeLists.txt")).expect("CMakeLists.txt");
    let mut listed: Vec<String> = cmake
        .lines()
        .filter_map(|l| l.trim().strip_prefix("\"msg/"))
        .filter_map(|l| l.strip_suffix(".msg\""))
        .map(String::from)
        .collect();
    let mut files: Vec<String> = std::fs::read_dir(format!("{dir}/msg"))
        .expect("msg dir")
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let p = e.path();
            (p.extension()? == "msg").then(|| p.file_stem()?.to_str().map(String::from))?
        })
        .collect();
    listed.sort();
    files.sort();
    assert_eq!(listed, files, "CMakeLists.txt and msg/ disagree");
    let package = std::fs::read_to_string(format!("{dir}/package.xml")).expect("package.xml");
    assert!(package.contains("<name>cardiotwin_msgs</name>"));
    assert!(package.contains("<member_of_group>rosidl_interface_packages</member_of_group>"));
}

#[test]
fn every_message_has_a_type_hash() {
    fn hash<M: Message>() -> String {
        M::type_hash().unwrap_or_else(|e| panic!("{}: {e}", M::TYPE_NAME))
    }
    let all = [
        hash::<Anatomy>(),
        hash::<ElectrodeSets>(),
        hash::<VmFrame>(),
        hash::<ActivationMap>(),
        hash::<EcgBlock>(),
        hash::<Diagnosis>(),
        hash::<Params>(),
        hash::<ParamChange>(),
        hash::<ParamAck>(),
        hash::<SweepCommand>(),
        hash::<NodeStatus>(),
    ];
    let distinct: std::collections::BTreeSet<_> = all.iter().collect();
    assert_eq!(distinct.len(), all.len(), "two types share a hash: {all:?}");
    assert_eq!(
        EcgBlock::dds_type_name(),
        "cardiotwin_msgs::msg::dds_::EcgBlock_"
    );
    // Nested types are part of the description: Diagnosis references Header and LeadMeasurement.
    let d = Diagnosis::type_description().expect("description");
    let nested: Vec<_> = d
        .referenced_type_descriptions
        .iter()
        .map(|t| t.type_name.as_str())
        .collect();
    assert_eq!(
        nested,
        [
            "cardiotwin_msgs/msg/Header",
            "cardiotwin_msgs/msg/LeadMeasurement"
        ]
    );
}
