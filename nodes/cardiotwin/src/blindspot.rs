//! `cardiotwin blindspot`: one simulation, thousands of virtual chest electrodes, and the map
//! of where its ST elevation (and QRS, Tpeak-Tend) can be seen: pictures, tables, a Foxglove
//! point cloud and a summary.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use cardiotwin_analysis::blindspot::svg::{MapField as Field, svg};
use cardiotwin_analysis::blindspot::{
    BlindspotMap, MapOptions, RecordedRun, map_recorded, run_blindspot,
};
use cardiotwin_msgs::foxglove;
use cardiotwin_msgs::{
    ActivationMap, Anatomy, Diagnosis, EcgBlock, ElectrodeSets, Message, VmFrame,
};
use cardiotwin_node_control::{Scenario, SweepSpec};
use cardiotwin_node_recorder::BagWriter;
use cardiotwin_node_recorder::read::{BagVisitor, ChannelRec, MessageHeader, scan};
use serde_json::Value;

#[derive(Debug, clap::Args)]
pub struct BlindspotArgs {
    /// The heart: female, male, cohort:<seed>:<id> or dti004:<folder>, as the anatomy node
    /// takes them.
    #[arg(
        long,
        alias = "subject",
        value_name = "SUBJECT",
        required_unless_present = "bag"
    )]
    pub anatomy: Option<String>,
    /// healthy, ischemia-anteroseptal, ischemia-inferolateral, infarct-anteroseptal or
    /// infarct-inferolateral.
    #[arg(long, required_unless_present = "bag")]
    pub scenario: Option<String>,
    /// Map a recorded session instead of simulating: its anatomy, electrode sets, Vm frames
    /// (recorded with `vm_stride = 1`), ECGs and diagnoses; the last recorded beat is mapped.
    #[arg(long, conflicts_with_all = ["anatomy", "scenario", "sweep", "spacing_mm"])]
    pub bag: Option<PathBuf>,
    /// The sweep file whose node parameters (resolution, cell model, beats, ECG scale) the
    /// simulation takes, its subjects and scenarios replaced by these (default
    /// launch_configs/demo-sweep.toml: ToR-ORd at 1.5 mm, about a minute).
    #[arg(long)]
    pub sweep: Option<PathBuf>,
    /// Overrides the sweep's `[anatomy] spacing_mm`.
    #[arg(long)]
    pub spacing_mm: Option<f64>,
    /// Grid step on the chest, mm (arc length and height).
    #[arg(long, default_value_t = 10.0)]
    pub grid_mm: f64,
    /// Height of the mapped chest, centred on V6, mm.
    #[arg(long, default_value_t = 240.0)]
    pub height_mm: f64,
    /// ST elevation cut-point, mV (the Fourth Universal Definition's outside V2-V3).
    #[arg(long, default_value_t = 0.1)]
    pub cut_mv: f64,
    /// Where the map goes (default bags/blindspot-<anatomy>-<scenario>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

fn scenario(name: &str) -> anyhow::Result<Scenario> {
    serde_json::from_value(Value::String(name.to_string())).map_err(|_| {
        let names: Vec<&str> = Scenario::ALL.iter().map(|s| s.name()).collect();
        anyhow::anyhow!("--scenario {name:?}: expected one of {}", names.join(", "))
    })
}

fn slug(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '-'
            }
        })
        .collect()
}

/// Every message a map needs from a bag.
struct FromBag(RecordedRun);

impl BagVisitor for FromBag {
    fn message(
        &mut self,
        _c: &ChannelRec,
        _h: &MessageHeader,
        data: &[u8],
    ) -> Result<(), cardiotwin_node_recorder::BagError> {
        let Ok(schema) = cardiotwin_msgs::peek_schema(data) else {
            return Ok(());
        };
        let r = &mut self.0;
        if schema == Anatomy::schema_id() && r.anatomy.is_none() {
            r.anatomy = Anatomy::decode(data).ok();
        } else if schema == ElectrodeSets::schema_id() && r.sets.is_none() {
            r.sets = ElectrodeSets::decode(data).ok();
        } else if schema == VmFrame::schema_id() {
            if let Ok(f) = VmFrame::decode(data) {
                r.frames.push((f.header.sim_time_ms, f.beat, f.vm_mv));
            }
        } else if schema == ActivationMap::schema_id() {
            r.activation.extend(ActivationMap::decode(data).ok());
        } else if schema == EcgBlock::schema_id() {
            r.ecg.extend(EcgBlock::decode(data).ok());
        } else if schema == Diagnosis::schema_id() {
            r.diagnoses.extend(Diagnosis::decode(data).ok());
        }
        Ok(())
    }
}

pub fn run(a: &BlindspotArgs) -> anyhow::Result<i32> {
    let options = MapOptions {
        grid_mm: a.grid_mm,
        height_mm: a.height_mm,
        cut_mv: a.cut_mv,
    };
    anyhow::ensure!(
        a.cut_mv.is_finite(),
        "--cut-mv {}: expected a number",
        a.cut_mv
    );
    let map = match &a.bag {
        Some(bag) => {
            let file = crate::bag::mcap_file(bag)?;
            let mut seen = FromBag(RecordedRun::default());
            scan(&file, &mut seen)?;
            let mut frames = seen.0.frames;
            frames.sort_by(|x, y| x.0.total_cmp(&y.0));
            seen.0.frames = frames;
            map_recorded(&seen.0, &options)
                .map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?
        }
        None => simulate(a, &options)?,
    };
    let out = a.out.clone().unwrap_or_else(|| {
        let what = match &a.bag {
            Some(b) => b
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
            None => format!(
                "{}-{}",
                slug(a.anatomy.as_deref().unwrap_or("")),
                map.scenario
            ),
        };
        PathBuf::from(format!("bags/blindspot-{what}"))
    });
    let written = write_outputs(&map, &out)?;
    if a.json {
        let mut v = serde_json::to_value(summary(&map))?;
        v["files"] = written
            .iter()
            .map(|p| Value::from(p.display().to_string()))
            .collect();
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        for l in summary_lines(&map) {
            println!("{l}");
        }
        println!("wrote {}", out.display());
        for p in &written {
            println!("  {}", p.display());
        }
    }
    Ok(0)
}

/// Runs the simulation the sweep file describes for this heart and scenario, and maps it.
fn simulate(a: &BlindspotArgs, options: &MapOptions) -> anyhow::Result<BlindspotMap> {
    let anatomy = a
        .anatomy
        .clone()
        .context("--anatomy is required without --bag")?;
    let scenario = scenario(
        a.scenario
            .as_deref()
            .context("--scenario is required without --bag")?,
    )?;
    let sweep = a
        .sweep
        .clone()
        .unwrap_or_else(|| PathBuf::from("launch_configs/demo-sweep.toml"));
    let mut spec = SweepSpec::load(&sweep)?;
    spec.subjects = vec![anatomy];
    spec.scenarios = vec![scenario];
    if let Some(mm) = a.spacing_mm {
        anyhow::ensure!(
            mm.is_finite() && mm > 0.0,
            "--spacing-mm {mm}: expected a positive number"
        );
        spec.base
            .entry("anatomy".into())
            .or_default()
            .insert("spacing_mm".into(), mm.into());
    }
    let job = spec
        .jobs()
        .into_iter()
        .next()
        .context("the sweep makes no job")?;
    let bar = crate::percent_bar();
    let (map, _) = run_blindspot(&job, options, &|f, what| {
        bar.set_position((f * 1000.0) as u64);
        bar.set_message(what.to_string());
    })?;
    bar.finish_and_clear();
    Ok(map)
}

/// The map without its points (they go to map.csv).
fn summary(map: &BlindspotMap) -> BlindspotMap {
    BlindspotMap {
        points: Vec::new(),
        ..map.clone()
    }
}

fn mv(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.3} mV"))
}

pub fn summary_lines(map: &BlindspotMap) -> Vec<String> {
    let mut l = vec![format!(
        "blind-spot map of {} ({}, {:.0} y), {}, ECG scale {}:",
        map.subject_id, map.sex, map.age_years, map.scenario, map.ecg_scale
    )];
    let where_ = map.max_st_at.map_or_else(String::new, |p| {
        format!(
            " at {:.0} mm {} of the midline, {:.0} mm {} V6",
            p.arc_mm.abs(),
            if p.arc_mm < 0.0 { "right" } else { "left" },
            p.height_mm.abs(),
            if p.height_mm < 0.0 { "below" } else { "above" }
        )
    });
    l.push(format!(
        "  {} chest points every {} mm ({} within a spacing of the heart left out); ST >= {} mV over {:.1}% of the mapped chest; largest ST {}{where_}",
        map.points.len(),
        map.options.grid_mm,
        map.points_in_tissue,
        map.options.cut_mv,
        100.0 * map.elevated_fraction,
        mv(map.max_st_mv)
    ));
    for e in &map.standard {
        let d = match e.distance_to_elevation_mm {
            Some(0.0) => "inside the elevated region".to_string(),
            Some(d) => format!("{d:.0} mm from the elevated region"),
            None => "no point reaches the cut-point".to_string(),
        };
        l.push(format!("  {}: ST {}, {d}", e.electrode, mv(e.st_mv)));
    }
    let stemi = map.placements.iter().filter(|p| p.st_elevation).count();
    l.push(format!(
        "  {} of {} electrode placements meet the STEMI criteria (sex- and age-specific cut-points)",
        stemi,
        map.placements.len()
    ));
    l.push(format!(
        "  the map's traces at V1-V6 against the run's twelve-lead ECG there: largest difference {:.2e} mV",
        map.standard_leads_max_diff_mv
    ));
    l
}

/// Writes the pictures, tables, summary and Foxglove bag; returns the files.
fn write_outputs(map: &BlindspotMap, out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut files = Vec::new();
    let mut put = |name: &str, text: String| -> anyhow::Result<()> {
        let p = out.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
        files.push(p);
        Ok(())
    };
    put("map-st.svg", svg(map, Field::St))?;
    put("map-tpte.svg", svg(map, Field::Tpte))?;
    put("map-qrs.svg", svg(map, Field::Qrs))?;
    let mut csv =
        String::from("arc_mm,height_mm,x_mm,y_mm,z_mm,st_mv,qrs_duration_ms,tpte_ms,st_elevated\n");
    let num = |v: Option<f64>| v.map_or_else(String::new, |v| format!("{v}"));
    for r in &map.points {
        let p = r.point.position_mm;
        let _ = writeln!(
            csv,
            "{:.2},{:.2},{:.2},{:.2},{:.2},{},{},{},{}",
            r.point.arc_mm,
            r.point.height_mm,
            p[0],
            p[1],
            p[2],
            num(r.st_mv),
            num(r.qrs_duration_ms),
            num(r.tpte_ms),
            r.st_mv.is_some_and(|s| s >= map.options.cut_mv)
        );
    }
    put("map.csv", csv)?;
    let mut placements = String::from(
        "set,st_elevation,electrode,arc_mm,height_mm,st_mv,distance_to_elevation_mm\n",
    );
    for s in &map.placements {
        for e in &s.electrodes {
            let _ = writeln!(
                placements,
                "{},{},{},{:.2},{:.2},{},{}",
                s.set_name,
                s.st_elevation,
                e.electrode,
                e.arc_mm,
                e.height_mm,
                num(e.st_mv),
                num(e.distance_to_elevation_mm)
            );
        }
    }
    put("placements.csv", placements)?;
    put(
        "summary.json",
        serde_json::to_string_pretty(&summary(map))? + "\n",
    )?;
    let bag = out.join("blindspot.mcap");
    write_bag(map, &bag)?;
    files.push(bag);
    Ok(files)
}

/// `/cardiotwin/blindspot`: the map as a `foxglove.PointCloud` in the heart's frame (metres)
/// with `st_mv`, `qrs_ms`, `tpte_ms` and `elevated` (1 where ST reaches the cut-point).
fn write_bag(map: &BlindspotMap, path: &Path) -> anyhow::Result<()> {
    let mut bag = BagWriter::create(path)?;
    let channel = bag.add_json_channel(
        "/cardiotwin/blindspot",
        foxglove::POINT_CLOUD_SCHEMA,
        &foxglove::point_cloud_schema(),
    )?;
    let f = |v: Option<f64>| v.map_or(f32::NAN, |v| v as f32);
    let points: Vec<[f32; 3]> = map
        .points
        .iter()
        .map(|r| r.point.position_mm.map(|x| (x / 1000.0) as f32))
        .collect();
    let st: Vec<f32> = map.points.iter().map(|r| f(r.st_mv)).collect();
    let qrs: Vec<f32> = map.points.iter().map(|r| f(r.qrs_duration_ms)).collect();
    let tpte: Vec<f32> = map.points.iter().map(|r| f(r.tpte_ms)).collect();
    let elevated: Vec<f32> = map
        .points
        .iter()
        .map(|r| f32::from(u8::from(r.st_mv.is_some_and(|s| s >= map.options.cut_mv))))
        .collect();
    let t = u64::try_from(cardiotwin_runtime::bus::wall_time_ns()).unwrap_or(0);
    let msg = foxglove::point_cloud_json(
        &points,
        &[
            ("st_mv", &st),
            ("qrs_ms", &qrs),
            ("tpte_ms", &tpte),
            ("elevated", &elevated),
        ],
        t,
    );
    bag.write(channel, 0, t, t, msg.to_string().as_bytes())?;
    bag.finish()?;
    Ok(())
}
