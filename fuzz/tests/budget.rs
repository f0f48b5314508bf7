//! The CI budget of every fuzz target: the committed corpus (`fuzz/corpus/<target>/`, where
//! every crash found becomes a regression input), seeds built from real inputs of the project,
//! then a fixed, seeded number of mutations. An input that panics fails the test and is saved
//! to `target/fuzz-findings/` with how to replay it; so does one that takes over a second (a
//! hang) or asks for a single allocation over [`MAX_ALLOCATION`] (a size read from the input
//! and trusted: Linux would grant the address space and the test would not notice otherwise).

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use cardiotwin_fuzz::{Rng, TARGETS, mutate};
use cardiotwin_msgs::{
    Anatomy, Diagnosis, EcgBlock, ElectrodeSet, ElectrodeSets, Header, LeadMeasurement, Message,
    NodeStatus, ParamAck, ParamChange, ParamDecl, Params, SweepCommand, VmFrame,
};

/// The largest single allocation an input may cause: far above any seed's needs.
const MAX_ALLOCATION: usize = 256 << 20;

/// The largest allocation over [`MAX_ALLOCATION`] since it was last reset (0: none).
static OVERSIZED: AtomicUsize = AtomicUsize::new(0);

/// The system allocator, noting every allocation over [`MAX_ALLOCATION`].
struct Watched;

// SAFETY: every call goes to `System` unchanged; the size check only reads the layout.
unsafe impl GlobalAlloc for Watched {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > MAX_ALLOCATION {
            OVERSIZED.fetch_max(layout.size(), Ordering::Relaxed);
        }
        // SAFETY: the caller's contract for `alloc` is passed on as is.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.size() > MAX_ALLOCATION {
            OVERSIZED.fetch_max(layout.size(), Ordering::Relaxed);
        }
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System` through this allocator with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > MAX_ALLOCATION {
            OVERSIZED.fetch_max(new_size, Ordering::Relaxed);
        }
        // SAFETY: as for `dealloc`, and `new_size` is the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Watched = Watched;

/// Mutations per target in CI; `CARDIOTWIN_FUZZ_RUNS` runs more by hand.
const RUNS: usize = 2500;
/// The slowest a single input may be.
const HANG: Duration = Duration::from_secs(1);

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn stamped<M: Message>(mut m: M) -> Vec<u8> {
    m.header_mut().schema = M::schema_id();
    m.header_mut().session = "fuzz".into();
    m.encode()
}

fn header() -> Header {
    Header::default()
}

fn message_seeds() -> Vec<Vec<u8>> {
    vec![
        stamped(Anatomy {
            subject_id: "s".into(),
            sex: "F".into(),
            spacing_mm: 2.0,
            dims: [2, 1, 1],
            ijk: vec![0, 0, 0, 1, 0, 0],
            fibre: vec![1.0, 0.0, 0.0, 1.0, 0.0, 0.0],
            cell_type: vec![0, 1],
            zone: vec![0, 2],
            stimulus_cells: vec![0],
            stimulus_times_ms: vec![0.0],
            stimulus_from_schedule: vec![0],
            ..Anatomy::default()
        }),
        stamped(ElectrodeSets {
            header: header(),
            electrode_names: vec!["V1".into(), "V2".into()],
            sets: vec![ElectrodeSet {
                id: 0,
                name: "baseline".into(),
                positions_mm: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
                ..ElectrodeSet::default()
            }],
        }),
        stamped(VmFrame {
            beat: 1,
            vm_mv: vec![-85.0, 20.0, 0.5],
            ..VmFrame::default()
        }),
        stamped(EcgBlock {
            sample_rate_hz: 1000.0,
            n_samples: 2,
            unit: "mV".into(),
            leads: vec!["I".into(), "II".into()],
            electrode_set_ids: vec![0],
            samples: vec![0.1, 0.2, 0.3, 0.4],
            ..EcgBlock::default()
        }),
        stamped(Diagnosis {
            sex: "M".into(),
            leads: vec![LeadMeasurement {
                lead: "V2".into(),
                st_mv: 0.3,
                flags: vec!["flat_lead".into()],
                ..LeadMeasurement::default()
            }],
            elevated_leads: vec!["V2".into()],
            thresholds_mv: vec![0.2],
            ..Diagnosis::default()
        }),
        stamped(Params {
            node: "solver".into(),
            params: vec![ParamDecl {
                name: "dt_ms".into(),
                value_json: "0.02".into(),
                ..ParamDecl::default()
            }],
            ..Params::default()
        }),
        stamped(ParamChange {
            target_node: "solver".into(),
            name: "dt_ms".into(),
            value_json: "0.01".into(),
            ..ParamChange::default()
        }),
        stamped(ParamAck::default()),
        stamped(SweepCommand {
            sweep_id: "s".into(),
            action: "job".into(),
            spec_json: "{}".into(),
            ..SweepCommand::default()
        }),
        stamped(NodeStatus {
            node: "w".into(),
            state: "running".into(),
            ..NodeStatus::default()
        }),
    ]
}

fn files(dir: &Path, ext: &str) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    if let Ok(entries) = std::fs::read_dir(dir) {
        let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        paths.sort();
        for p in paths {
            if p.extension().is_some_and(|e| e == ext)
                && let Ok(b) = std::fs::read(&p)
            {
                out.push(b);
            }
        }
    }
    out
}

fn head(path: &Path, bytes: usize) -> Vec<u8> {
    let mut b = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    b.truncate(bytes);
    b
}

fn ecg_csv_seed() -> Vec<u8> {
    let mut s = String::from("t_ms,I,II,V1,V2,V3,V4,V5,V6\n");
    for i in 0..400 {
        let t = f64::from(i);
        let qrs = (-(t - 50.0).powi(2) / 60.0).exp();
        let tw = 0.3 * (-(t - 280.0).powi(2) / 900.0).exp();
        let v = qrs + tw;
        s.push_str(&format!("{t},{v},{v},{},{v},{v},{v},{v},{v}\n", -v));
    }
    s.into_bytes()
}

fn small_bag() -> Vec<u8> {
    use cardiotwin_msgs::topics::type_for_topic;
    use cardiotwin_node_recorder::bag::BagWriter;
    let path =
        std::env::temp_dir().join(format!("cardiotwin-fuzz-seed-{}.mcap", std::process::id()));
    let mut bag = BagWriter::create(&path).expect("bag");
    let info = type_for_topic("status").expect("status");
    let ch = bag
        .add_cdr_channel("cardiotwin/fuzz/status", "status", &info)
        .expect("channel");
    for i in 0..3u32 {
        let payload = stamped(NodeStatus {
            node: format!("n{i}"),
            ..NodeStatus::default()
        });
        bag.write(ch, i, u64::from(i) * 1000, u64::from(i) * 1000, &payload)
            .expect("write");
    }
    bag.finish().expect("finish");
    let bytes = std::fs::read(&path).expect("read");
    let _ = std::fs::remove_file(&path);
    bytes
}

fn seeds(target: &str) -> Vec<Vec<u8>> {
    let data = root().join("data");
    let mut s = files(&root().join("fuzz/corpus").join(target), "bin");
    match target {
        "messages" => s.extend(message_seeds()),
        "launch_toml" | "sweep_toml" => s.extend(files(&root().join("launch_configs"), "toml")),
        "ecg_csv" => s.push(ecg_csv_seed()),
        "wfdb" => {
            for rec in ["sel100", "sele0104"] {
                let mut b = head(&data.join(format!("qtdb-dev/{rec}.hea")), 4096);
                b.push(0);
                b.extend(head(&data.join(format!("qtdb-dev/{rec}.dat")), 3000));
                s.push(b);
                s.push(head(&data.join(format!("qtdb-dev/{rec}.q1c")), 2000));
            }
        }
        "vtp" => {
            s.extend(files(&root().join("fuzz/corpus/vtp"), "vtp"));
            s.push(head(&data.join("cobiveco-geo1/heart.vtp"), 6000));
        }
        "dti_table" => {
            s.push(head(&data.join("dti004/DTI004_coarse_xyz.csv"), 2000));
            s.push(head(
                &data.join("dti004/DTI004_coarse_nodefield_ab.csv"),
                500,
            ));
        }
        "mcap" => s.push(small_bag()),
        _ => {}
    }
    s.push(Vec::new());
    s
}

fn save(target: &str, n: usize, input: &[u8]) -> PathBuf {
    let dir = root().join("target/fuzz-findings");
    let _ = std::fs::create_dir_all(&dir);
    let p = dir.join(format!("{target}-{n}.bin"));
    let _ = std::fs::write(&p, input);
    p
}

fn run_target(name: &str, f: fn(&[u8]), runs: usize) -> Result<usize, String> {
    let corpus = seeds(name);
    let mut rng = Rng::new(0xC0FFEE ^ name.len() as u64);
    let mut execs = 0;
    let one = |n: usize, input: &[u8]| -> Result<(), String> {
        let started = Instant::now();
        OVERSIZED.store(0, Ordering::Relaxed);
        let outcome = std::panic::catch_unwind(|| f(input));
        let took = started.elapsed();
        let oversized = OVERSIZED.swap(0, Ordering::Relaxed);
        if outcome.is_err() || took > HANG || oversized > 0 {
            let p = save(name, n, input);
            let what = if outcome.is_err() {
                "panicked".to_string()
            } else if oversized > 0 {
                format!("asked for {oversized} bytes at once")
            } else {
                format!("took {took:?}")
            };
            return Err(format!(
                "fuzz target {name}: input {n} ({} bytes) {what}; saved to {}: copy it to fuzz/corpus/{name}/ as a .bin file to replay it",
                input.len(),
                p.display()
            ));
        }
        Ok(())
    };
    for (i, s) in corpus.iter().enumerate() {
        one(i, s)?;
        execs += 1;
    }
    for n in 0..runs {
        let a = &corpus[rng.below(corpus.len())];
        let b = &corpus[rng.below(corpus.len())];
        let input = mutate(&mut rng, a, b);
        one(corpus.len() + n, &input)?;
        execs += 1;
    }
    Ok(execs)
}

#[test]
fn every_target_survives_its_corpus_and_budget() {
    let runs = std::env::var("CARDIOTWIN_FUZZ_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(RUNS);
    // Panics are expected to be caught here; keep their messages out of the test output
    // unless one fails the run.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut failures = Vec::new();
    let mut report = Vec::new();
    for (name, f) in TARGETS {
        let started = Instant::now();
        match run_target(name, f, runs) {
            Ok(execs) => report.push(format!(
                "{name}: {execs} inputs in {:.1} s",
                started.elapsed().as_secs_f64()
            )),
            Err(e) => failures.push(e),
        }
    }
    std::panic::set_hook(hook);
    for r in &report {
        eprintln!("{r}");
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The mutator is deterministic for a seed, and it does change inputs.
#[test]
fn mutations_are_seeded() {
    let input = b"0123456789abcdef".to_vec();
    let a: Vec<Vec<u8>> = {
        let mut r = Rng::new(7);
        (0..50).map(|_| mutate(&mut r, &input, b"xyz")).collect()
    };
    let b: Vec<Vec<u8>> = {
        let mut r = Rng::new(7);
        (0..50).map(|_| mutate(&mut r, &input, b"xyz")).collect()
    };
    assert_eq!(a, b);
    assert!(a.iter().filter(|m| **m != input).count() > 40);
}
