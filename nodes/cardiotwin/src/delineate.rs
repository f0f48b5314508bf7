//! `cardiotwin delineate` (a recorded record, every beat; or one simulated beat) and
//! `cardiotwin bench delineation` (scores against annotated WFDB records).

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use cardiotwin_clinical::score::{
    FiducialSummary, RecordErrors, annotated_beats, beat_detection, score_record, summarise,
};
use cardiotwin_clinical::wfdb::{read_annotations, read_record};
use cardiotwin_clinical::{
    DiagnosisConfig, RecordConfig, RecordDelineation, RecordedEcg, RecordedLead, Sex,
    delineate_record, diagnose,
};

/// What the signal is, which picks the method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SignalKind {
    /// A recorded ECG (clinical, Holter, PhysioNet): every beat detected and delineated
    /// (noise-aware, P waves), a median beat per lead.
    Recorded,
    /// One noise-free beat of the twin (a `bag export` or `ecg` CSV): the paper's method, as
    /// the diagnosis node uses.
    Simulated,
}

/// How the beats of a recorded ECG are printed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BeatsFormat {
    /// No per-beat lines: the summary only.
    None,
    /// One CSV row per beat (the fused leads).
    Csv,
    /// One JSON object per beat, every lead.
    Jsonl,
}

#[derive(Debug, clap::Args)]
#[command(group = clap::ArgGroup::new("input").required(true).args(["csv", "wfdb"]))]
pub struct DelineateArgs {
    /// CSV: a `t_ms` column, then one column per lead in mV (any names; `--lead` picks and
    /// renames).
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// WFDB record: the path without extension (`data/qtdb-dev/sel100` reads sel100.hea and
    /// its .dat); every signal is a lead, by its description.
    #[arg(long)]
    pub wfdb: Option<PathBuf>,
    /// NAME=COLUMN: lead NAME is the column (or WFDB signal description) COLUMN; repeat it.
    /// Without it every column is a lead of its own name.
    #[arg(long = "lead", value_name = "NAME=COLUMN")]
    pub leads: Vec<String>,
    /// The kind of signal, which picks the method.
    #[arg(long, value_enum, default_value = "recorded")]
    pub signal: SignalKind,
    /// F or M: with --age, the ST-elevation diagnosis (V2-V3 cut-points); required for
    /// --signal simulated.
    #[arg(long)]
    pub sex: Option<Sex>,
    /// Age in years (men under 40 have a higher V2-V3 cut-point).
    #[arg(long)]
    pub age: Option<f64>,
    /// --signal simulated: start of the beat on the CSV's t_ms axis (default: the last beat).
    #[arg(long)]
    pub beat_start_ms: Option<f64>,
    /// --signal recorded: print every beat as CSV rows or JSON lines instead of the summary.
    #[arg(long, value_enum, default_value = "none")]
    pub beats: BeatsFormat,
    /// Print JSON: the whole delineation (every beat, the median beat, the diagnosis).
    #[arg(long)]
    pub json: bool,
}

/// Writes to stdout; a reader that went away (`| head`) ends the command quietly.
fn emit(text: &str) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => r.context("writing to stdout"),
    }
}

fn lead_map(specs: &[String]) -> anyhow::Result<Vec<(String, String)>> {
    specs
        .iter()
        .map(|s| match s.split_once('=') {
            Some((n, c)) if !n.trim().is_empty() && !c.trim().is_empty() => {
                Ok((n.trim().to_string(), c.trim().to_string()))
            }
            _ => bail!("--lead {s:?}: expected NAME=COLUMN, e.g. --lead II=MLII"),
        })
        .collect()
}

/// The record named by the arguments, with its leads picked and renamed.
fn recorded_ecg(a: &DelineateArgs) -> anyhow::Result<RecordedEcg> {
    let map = lead_map(&a.leads)?;
    if let Some(path) = &a.csv {
        return csv_ecg(path, &map);
    }
    let Some(base) = &a.wfdb else {
        bail!("give --csv FILE or --wfdb RECORD");
    };
    wfdb_ecg(base, &map)
}

/// A CSV's leads, picked and renamed by `map` (every column when it is empty).
fn csv_ecg(path: &Path, map: &[(String, String)]) -> anyhow::Result<RecordedEcg> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let (ecg, ignored) = cardiotwin_clinical::csv::parse_recorded_csv(&text, map)
        .with_context(|| format!("{}", path.display()))?;
    if !ignored.is_empty() {
        eprintln!(
            "warning: {}: columns not read (no --lead names them): {}",
            path.display(),
            ignored.join(", ")
        );
    }
    Ok(ecg)
}

/// A WFDB record's signals as leads, by their descriptions, picked and renamed by `map`.
fn wfdb_ecg(base: &Path, map: &[(String, String)]) -> anyhow::Result<RecordedEcg> {
    let r = read_record(base).with_context(|| format!("WFDB record {}", base.display()))?;
    let names: Vec<String> = r
        .header
        .signals
        .iter()
        .enumerate()
        .map(|(i, s)| {
            if s.description.trim().is_empty() {
                format!("signal{i}")
            } else {
                s.description.trim().to_string()
            }
        })
        .collect();
    for (_, column) in map {
        if !names.contains(column) {
            bail!(
                "--lead: record {} has no signal {column:?} (it has {})",
                base.display(),
                names.join(", ")
            );
        }
    }
    let mut leads = Vec::new();
    for (i, name) in names.iter().enumerate() {
        let renamed = if map.is_empty() {
            Some(name.clone())
        } else {
            map.iter().find(|(_, c)| c == name).map(|(n, _)| n.clone())
        };
        let Some(renamed) = renamed else {
            eprintln!(
                "warning: {}: signal {name:?} not read (no --lead names it)",
                base.display()
            );
            continue;
        };
        let samples_mv = r
            .signal_mv(i)
            .with_context(|| format!("WFDB record {} signal {name}", base.display()))?;
        leads.push(RecordedLead {
            name: renamed,
            samples_mv,
        });
    }
    Ok(RecordedEcg {
        rate_hz: r.header.sample_rate_hz,
        leads,
    })
}

pub fn run(a: &DelineateArgs) -> anyhow::Result<i32> {
    match a.signal {
        SignalKind::Simulated => simulated(a),
        SignalKind::Recorded => recorded(a),
    }
}

fn recorded(a: &DelineateArgs) -> anyhow::Result<i32> {
    if a.beat_start_ms.is_some() {
        bail!(
            "--beat-start-ms is for --signal simulated: a recorded ECG is delineated beat by beat"
        );
    }
    let ecg = recorded_ecg(a)?;
    let what = a
        .csv
        .as_deref()
        .or(a.wfdb.as_deref())
        .map(Path::display)
        .map(|d| d.to_string())
        .unwrap_or_default();
    let d = delineate_record(&ecg, &RecordConfig::default()).with_context(|| what.clone())?;
    if d.beats.is_empty() {
        bail!(
            "{what}: no beat found in {:.1} s of signal",
            d.duration_ms / 1000.0
        );
    }
    let diagnosis = match (a.sex, a.age, &d.median_beat) {
        (Some(sex), Some(age), Some(m)) => {
            let measures = m.measures();
            if measures.is_empty() {
                eprintln!(
                    "warning: no lead has a standard name (I, II, V1...): no diagnosis; map them with --lead"
                );
                None
            } else {
                Some(diagnose(&measures, sex, age, &DiagnosisConfig::default())?)
            }
        }
        (Some(_), None, _) | (None, Some(_), _) => bail!("--sex and --age go together"),
        _ => None,
    };
    match (a.json, a.beats) {
        (true, _) => {
            let j = serde_json::json!({
                "source": what,
                "method": "recorded: Pan-Tompkins beats, noise-aware delineation, P waves",
                "heart_rate_bpm": d.heart_rate_bpm(),
                "delineation": d,
                "diagnosis": diagnosis,
            });
            emit(&format!("{}\n", serde_json::to_string_pretty(&j)?))?;
        }
        (false, BeatsFormat::Jsonl) => {
            let mut text = String::new();
            for b in &d.beats {
                text.push_str(&serde_json::to_string(b)?);
                text.push('\n');
            }
            emit(&text)?;
        }
        (false, BeatsFormat::Csv) => emit(&beats_csv(&d))?,
        (false, BeatsFormat::None) => emit(&summary_text(&what, &d, diagnosis.as_ref()))?,
    }
    Ok(0)
}

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |v| format!("{v:.1}"))
}

fn beats_csv(d: &RecordDelineation) -> String {
    let mut s = String::from(
        "beat,r_peak_ms,rr_ms,p_onset_ms,p_peak_ms,p_offset_ms,qrs_onset_ms,qrs_offset_ms,t_peak_ms,t_end_ms,qrs_ms,pr_ms,qt_ms,st_mv,flags\n",
    );
    for b in &d.beats {
        let f = &b.fused;
        let mut flags: Vec<String> = b
            .leads
            .iter()
            .flat_map(|l| l.flags.iter().map(move |x| format!("{}:{x:?}", l.lead)))
            .collect();
        flags.dedup();
        s.push_str(&format!(
            "{},{:.1},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            b.index,
            b.r_peak_ms,
            opt(b.rr_ms),
            opt(f.p_onset_ms),
            opt(f.p_peak_ms),
            opt(f.p_offset_ms),
            opt(f.qrs_onset_ms),
            opt(f.qrs_offset_ms),
            opt(f.t_peak_ms),
            opt(f.t_end_ms),
            opt(f.qrs_duration_ms()),
            opt(f.pr_interval_ms()),
            opt(f.qt_ms()),
            f.st_mv.map_or(String::new(), |v| format!("{v:.3}")),
            flags.join(" ")
        ));
    }
    s
}

fn summary_text(
    what: &str,
    d: &RecordDelineation,
    diagnosis: Option<&cardiotwin_clinical::Diagnosis>,
) -> String {
    let mut s = format!(
        "{what}: {} leads ({}), {:.1} s at {} Hz, {} beats, heart rate {} bpm\n",
        d.leads.len(),
        d.leads.join(", "),
        d.duration_ms / 1000.0,
        d.rate_hz,
        d.beats.len(),
        d.heart_rate_bpm().map_or("-".into(), |v| format!("{v:.0}"))
    );
    let with_p = d
        .beats
        .iter()
        .filter(|b| b.fused.p_peak_ms.is_some())
        .count();
    s.push_str(&format!(
        "P waves in {with_p} of {} beats; --beats csv or --beats jsonl lists every beat\n",
        d.beats.len()
    ));
    if let Some(m) = &d.median_beat {
        s.push_str(&format!(
            "median beat of {} beats (RR {:.0} ms), ms from the R peak:\n",
            m.beats_used, m.rr_ms
        ));
        for l in &m.leads {
            let f = &l.fiducials;
            s.push_str(&format!(
                "  {:>6}: P {}..{}  QRS {}..{} ({} ms)  T peak {} end {}  PR {} QT {}  ST {} mV{}\n",
                l.lead,
                opt(f.p_onset_ms),
                opt(f.p_offset_ms),
                opt(f.qrs_onset_ms),
                opt(f.qrs_offset_ms),
                opt(f.qrs_duration_ms()),
                opt(f.t_peak_ms),
                opt(f.t_end_ms),
                opt(f.pr_interval_ms()),
                opt(f.qt_ms()),
                f.st_mv.map_or("-".into(), |v| format!("{v:.3}")),
                if l.flags.is_empty() {
                    String::new()
                } else {
                    format!("  flags {:?}", l.flags)
                }
            ));
        }
    }
    if let Some(dx) = diagnosis {
        s.push_str(&format!(
            "ST elevation (median beat): {} (leads {:?}); ST depression: {}\n",
            dx.st_elevation,
            dx.elevated_leads
                .iter()
                .map(|l| l.name())
                .collect::<Vec<_>>(),
            dx.st_depression
        ));
    }
    s
}

/// One simulated beat, the paper's method: what the diagnosis node does, from a CSV.
fn simulated(a: &DelineateArgs) -> anyhow::Result<i32> {
    let (Some(csv), Some(sex), Some(age)) = (&a.csv, a.sex, a.age) else {
        bail!(
            "--signal simulated reads one beat of a twelve-lead CSV: give --csv FILE --sex F|M --age YEARS"
        );
    };
    if !a.leads.is_empty() {
        bail!("--lead is for --signal recorded: a simulated CSV names the standard leads");
    }
    let text =
        std::fs::read_to_string(csv).with_context(|| format!("reading {}", csv.display()))?;
    let report = cardiotwin_clinical::delineate_csv(&text, sex, age, a.beat_start_ms)
        .with_context(|| format!("{}", csv.display()))?;
    if a.json {
        emit(&format!("{}\n", report.to_json_pretty()?))?;
        return Ok(0);
    }
    let d = &report.diagnosis;
    let mut s = format!(
        "ST elevation: {} (leads {:?})\nQRS prolonged: {}, max QRS {:?} ms; TpTe prolonged: {}\n",
        d.st_elevation,
        d.elevated_leads
            .iter()
            .map(|l| l.name())
            .collect::<Vec<_>>(),
        d.qrs_prolonged,
        d.max_qrs_duration_ms,
        d.tpte_prolonged
    );
    for (l, r) in &report.leads {
        s.push_str(&format!(
            "  {:>4}: QRS {:?}..{:?} ms, ST {:?} mV, T end {:?} ms\n",
            l.name(),
            r.qrs_onset_ms,
            r.qrs_offset_ms,
            r.st_mv,
            r.t_end_ms
        ));
    }
    emit(&s)?;
    Ok(0)
}

#[derive(Debug, clap::Args)]
pub struct DelineationBenchArgs {
    /// A folder of WFDB records with wave annotations (`.q1c`, the QT Database's first
    /// cardiologist) and, where there are, reference beat labels (`.atr`).
    pub dir: PathBuf,
    /// The wave annotation extension.
    #[arg(long, default_value = "q1c")]
    pub annotator: String,
    /// Score the fused leads instead of the best lead of each beat.
    #[arg(long)]
    pub fused: bool,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Scores `delineate --signal recorded` on every annotated record of a folder.
pub fn bench(a: &DelineationBenchArgs) -> anyhow::Result<i32> {
    let mut names: Vec<String> = std::fs::read_dir(&a.dir)
        .with_context(|| format!("reading {}", a.dir.display()))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let p = e.path();
            (p.extension().and_then(|x| x.to_str()) == Some(a.annotator.as_str()))
                .then(|| p.file_stem()?.to_str().map(String::from))
                .flatten()
        })
        .collect();
    names.sort();
    if names.is_empty() {
        bail!(
            "{}: no record has a .{} annotation file",
            a.dir.display(),
            a.annotator
        );
    }
    let cfg = RecordConfig::default();
    let mut scored: Vec<RecordErrors> = Vec::new();
    let (mut matched, mut annotated, mut detected) = (0, 0, 0);
    let mut seconds = 0.0;
    let mut signal_s = 0.0;
    let bar = indicatif::ProgressBar::new(names.len() as u64);
    for name in &names {
        bar.set_message(name.clone());
        let base = a.dir.join(name);
        let ecg = wfdb_ecg(&base, &[])?;
        let started = std::time::Instant::now();
        let d = delineate_record(&ecg, &cfg).with_context(|| format!("{}", base.display()))?;
        seconds += started.elapsed().as_secs_f64();
        signal_s += d.duration_ms / 1000.0;
        let rate = ecg.rate_hz;
        let ms = |s: u64| s as f64 * 1000.0 / rate;
        if let Ok(atr) = read_annotations(&base.with_extension("atr")) {
            let ann: Vec<f64> = atr
                .iter()
                .filter(|x| x.is_beat())
                .map(|x| ms(x.sample))
                .collect();
            let det: Vec<f64> = d.beats.iter().map(|b| b.r_peak_ms).collect();
            let (m, n_ann, n_det) = beat_detection(&det, &ann);
            matched += m;
            annotated += n_ann;
            detected += n_det;
        }
        let q = read_annotations(&base.with_extension(&a.annotator))
            .with_context(|| format!("{name}.{}", a.annotator))?;
        scored.push(score_record(name, &d, &annotated_beats(&q, rate)));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let table = summarise(&scored, !a.fused);
    let protocol = if a.fused {
        "fused leads"
    } else {
        "best lead of each beat (Martinez et al. 2004)"
    };
    if a.json {
        let j = serde_json::json!({
            "records": names,
            "protocol": protocol,
            "beats": {"annotated": annotated, "detected": detected, "matched": matched},
            "fiducials": table,
            "delineation_seconds": seconds,
            "signal_seconds": signal_s,
        });
        emit(&format!("{}\n", serde_json::to_string_pretty(&j)?))?;
        return Ok(0);
    }
    let mut s = format!(
        "{} records, {protocol}; errors = delineator - annotation, ms\n",
        names.len()
    );
    if annotated > 0 {
        s.push_str(&format!(
            "beats: sensitivity {:.2}% ({matched} of {annotated}), positive predictivity {:.2}% (of {detected})\n",
            100.0 * matched as f64 / annotated as f64,
            100.0 * matched as f64 / detected.max(1) as f64
        ));
    }
    s.push_str("| fiducial | found | mean +- SD | mean within-record SD |\n|---|---|---|---|\n");
    for FiducialSummary {
        fiducial,
        marked,
        found,
        mean_ms,
        sd_ms,
        within_record_sd_ms,
    } in &table
    {
        s.push_str(&format!(
            "| {} | {found} of {marked} | {mean_ms:+.1} +- {sd_ms:.1} | {within_record_sd_ms:.1} |\n",
            fiducial.name()
        ));
    }
    s.push_str(&format!(
        "delineation: {seconds:.2} s for {:.0} min of signal ({:.2} s per 15 min)\n",
        signal_s / 60.0,
        seconds / (signal_s / 900.0).max(1e-9)
    ));
    emit(&s)?;
    Ok(0)
}
