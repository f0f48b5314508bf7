//! Fuzz targets: every decoder and parser that takes outside input, each a function from
//! arbitrary bytes that must return (an error is fine) and never panic, hang or allocate
//! without bound. Run them two ways:
//! - `cargo test -p cardiotwin-fuzz`: the committed corpus, then a seeded, fixed budget of
//!   mutations of it ([`mutate`]); what CI runs, on stable.
//! - `cargo fuzz run --fuzz-dir fuzz/libfuzzer <target>`: libFuzzer, coverage-guided, as long
//!   as you like (needs cargo-fuzz and a nightly toolchain).
//!
//! A crash found either way is saved, fixed, and its input committed to `corpus/<target>/`,
//! which makes it a regression test.

use std::path::Path;

use cardiotwin_msgs::cdr::CdrReader;
use cardiotwin_msgs::vm_frame::VmFrameView;
use cardiotwin_msgs::{
    ActivationMap, Anatomy, Diagnosis, EcgBlock, ElectrodeSets, Message, NodeStatus, ParamAck,
    ParamChange, Params, SweepCommand, VmFrame,
};

/// A target: its name (the corpus folder) and its function.
pub type Target = (&'static str, fn(&[u8]));

/// Every target.
pub const TARGETS: [Target; 8] = [
    ("messages", messages),
    ("launch_toml", launch_toml),
    ("sweep_toml", sweep_toml),
    ("ecg_csv", ecg_csv),
    ("wfdb", wfdb),
    ("vtp", vtp),
    ("dti_table", dti_table),
    ("mcap", mcap),
];

/// Decodes as `M` (with and without the schema check); what decodes must encode to bytes that
/// decode again to the same encoding.
fn message<M: Message>(data: &[u8]) {
    if let Ok(m) = M::decode(data) {
        let bytes = m.encode();
        let again = M::decode(&bytes).unwrap_or_else(|e| {
            panic!(
                "{}: a decoded message re-encodes to bytes that do not decode: {e}",
                M::TYPE_NAME
            )
        });
        assert_eq!(
            bytes,
            again.encode(),
            "{}: encoding is not stable",
            M::TYPE_NAME
        );
    }
    if let Ok(mut r) = CdrReader::new(data) {
        let _ = M::read_cdr(&mut r);
    }
}

/// Every bus message type, and the zero-copy VmFrame view.
pub fn messages(data: &[u8]) {
    message::<Anatomy>(data);
    message::<ElectrodeSets>(data);
    message::<VmFrame>(data);
    message::<ActivationMap>(data);
    message::<EcgBlock>(data);
    message::<Diagnosis>(data);
    message::<Params>(data);
    message::<ParamChange>(data);
    message::<ParamAck>(data);
    message::<SweepCommand>(data);
    message::<NodeStatus>(data);
    if let Ok(v) = VmFrameView::parse(data) {
        let owned = v.to_owned_frame();
        assert_eq!(owned.vm_mv.len(), v.len());
    }
}

fn text(data: &[u8]) -> Option<&str> {
    std::str::from_utf8(data).ok()
}

/// Launch files.
pub fn launch_toml(data: &[u8]) {
    if let Some(t) = text(data) {
        let _ = cardiotwin_launcher::LaunchFile::from_str(t, "fuzz.toml");
    }
}

/// Sweep and study files (the same TOML: the sweep's tables and `[study]`).
pub fn sweep_toml(data: &[u8]) {
    if let Some(t) = text(data) {
        let path = Path::new("fuzz.toml");
        if let Ok(spec) = cardiotwin_node_control::SweepSpec::parse(t, path) {
            // Every job of an accepted file must build its parameters.
            for job in spec.jobs().iter().take(64) {
                let _ = job.check();
            }
        }
        let _ = cardiotwin_analysis::StudyConfig::parse(t, path, Path::new("out"));
    }
}

/// Twelve-lead CSV input, then delineation and diagnosis of what parses.
pub fn ecg_csv(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let Ok(ecg) = cardiotwin_clinical::parse_csv(t) else {
        return;
    };
    // Bounded work: a parsed ECG longer than 20 s is not delineated here.
    if ecg.duration_ms() <= 20_000.0 {
        let _ = cardiotwin_clinical::report_for_ecg(
            &ecg,
            cardiotwin_clinical::Sex::Female,
            50.0,
            cardiotwin_clinical::BeatSelection::Last,
            None,
        );
    }
}

/// WFDB: the bytes split at the first NUL into a header and a signal file; both also as an
/// annotation file.
pub fn wfdb(data: &[u8]) {
    use cardiotwin_clinical::wfdb::{decode_signals, parse_annotations, parse_header};
    let _ = parse_annotations(data);
    let (head, dat) = match data.iter().position(|b| *b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[][..]),
    };
    if let Some(t) = text(head)
        && let Ok(h) = parse_header(t)
        && let Ok(r) = decode_signals(&h, dat)
    {
        for i in 0..r.header.signals.len() {
            let _ = r.signal_mv(i);
            let _ = r.checksum_matches(i);
        }
    }
}

/// VTK XML PolyData surfaces (the biventricular surface import).
pub fn vtp(data: &[u8]) {
    let _ = cardiotwin_anatomy::vtp::VtpSurface::parse("fuzz.vtp", data);
}

/// The DTI004 tables (numbers, comma separated, a fixed column count).
pub fn dti_table(data: &[u8]) {
    if let Some(t) = text(data) {
        for cols in [1, 3] {
            let _ = cardiotwin_anatomy::dti::parse_table("fuzz.csv", t, cols);
        }
    }
}

/// MCAP bags: scanned as `bag info` does, and repaired as `bag repair` does.
pub fn mcap(data: &[u8]) {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let dir = std::env::temp_dir().join(format!("cardiotwin-fuzz-mcap-{}", std::process::id()));
    if std::fs::create_dir_all(&dir).is_err() {
        return;
    }
    let n = N.fetch_add(1, Ordering::Relaxed);
    let input = dir.join(format!("{n}.mcap"));
    let output = dir.join(format!("{n}-repaired.mcap"));
    if std::fs::write(&input, data).is_ok() {
        let _ = cardiotwin_node_recorder::read::scan(
            &input,
            &mut cardiotwin_node_recorder::read::NoVisit,
        );
        if cardiotwin_node_recorder::read::repair(&input, &output).is_ok() {
            // A repaired bag is complete.
            let again = cardiotwin_node_recorder::read::scan(
                &output,
                &mut cardiotwin_node_recorder::read::NoVisit,
            );
            assert!(
                again.as_ref().is_ok_and(|s| s.complete),
                "a repaired bag does not read back complete: {again:?}"
            );
        }
    }
    let _ = std::fs::remove_file(&input);
    let _ = std::fs::remove_file(&output);
}

/// A small, seeded pseudo-random generator (splitmix64): the CI budget is the same every run.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n` > 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
}

/// Values that break parsers more often than random ones.
const INTERESTING: [&[u8]; 10] = [
    &[0],
    &[0xff],
    &[0x7f],
    &[0x80],
    &[0xff, 0xff, 0xff, 0xff],
    &[0xff, 0xff, 0xff, 0x7f],
    &[0, 0, 0, 0x80],
    b"-1",
    b"nan",
    b"1e308",
];

/// One to four random edits of `input` (bit flips, byte sets, inserts, deletes, duplicated or
/// spliced ranges, interesting values, truncation), the way libFuzzer's default mutators work.
pub fn mutate(rng: &mut Rng, input: &[u8], other: &[u8]) -> Vec<u8> {
    let mut v = input.to_vec();
    for _ in 0..1 + rng.below(4) {
        let len = v.len();
        match rng.below(8) {
            0 if len > 0 => {
                let i = rng.below(len);
                v[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = rng.below(len);
                v[i] = rng.next_u64() as u8;
            }
            2 => {
                let i = rng.below(len + 1);
                let n = 1 + rng.below(8);
                let bytes: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
                v.splice(i..i, bytes);
            }
            3 if len > 0 => {
                let i = rng.below(len);
                let n = 1 + rng.below((len - i).min(16));
                v.drain(i..i + n);
            }
            4 if len > 0 => {
                let i = rng.below(len);
                let n = 1 + rng.below((len - i).min(64));
                let copy = v[i..i + n].to_vec();
                let at = rng.below(len + 1);
                v.splice(at..at, copy);
            }
            5 if !other.is_empty() => {
                let i = rng.below(other.len());
                let n = 1 + rng.below((other.len() - i).min(64));
                let at = rng.below(len + 1);
                v.splice(at..at, other[i..i + n].iter().copied());
            }
            6 => {
                let value = INTERESTING[rng.below(INTERESTING.len())];
                let at = rng.below(len + 1);
                let end = (at + value.len()).min(len);
                v.splice(at..end, value.iter().copied());
            }
            7 if len > 0 => v.truncate(rng.below(len)),
            _ => {}
        }
    }
    v
}
