//! WFDB records (the PhysioNet format): `.hea` headers, format 212 and 16 signal files, and
//! MIT-format annotation files (`.atr`, `.q1c`, ...).
//!
//! Parsing works on bytes and text so it can be tested without files; the `*_from_path`
//! helpers add the path to errors. Sizes read from a header are capped before anything is
//! allocated, because a corrupt or hostile header could otherwise ask for gigabytes.

use std::path::Path;

use crate::error::{ClinicalError, WfdbError};

/// Most signals accepted in one record.
pub const MAX_SIGNALS: usize = 64;
/// Most samples per signal accepted (a day at 1 kHz is 8.64e7).
pub const MAX_SAMPLES_PER_SIGNAL: u64 = 100_000_000;
/// Most samples over all signals accepted.
pub const MAX_TOTAL_SAMPLES: u64 = 200_000_000;
/// Most bytes of an annotation file accepted.
pub const MAX_ANNOTATION_BYTES: usize = 64 * 1024 * 1024;

/// WFDB's default gain when a header gives 0 (uncalibrated), adu per mV.
pub const DEFAULT_GAIN: f64 = 200.0;

/// One signal line of a header.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalSpec {
    /// File holding the samples.
    pub file_name: String,
    /// Storage format (212 or 16 are decodable).
    pub format: u32,
    /// Byte offset of the first sample in the file.
    pub byte_offset: u64,
    /// Gain, adu per physical unit (the header's 0 replaced by [`DEFAULT_GAIN`]).
    pub gain_adu_per_unit: f64,
    /// Baseline, adu (the ADC zero when the header gives none).
    pub baseline_adu: i64,
    /// Physical units (mV when the header gives none).
    pub units: String,
    /// ADC resolution, bits.
    pub adc_resolution_bits: u32,
    /// ADC zero, adu.
    pub adc_zero_adu: i64,
    /// First sample value, adu, when given.
    pub initial_value_adu: Option<i64>,
    /// 16-bit checksum of all samples, when given.
    pub checksum: Option<i64>,
    /// Description (the lead name in most databases).
    pub description: String,
}

impl SignalSpec {
    /// Factor from physical units to mV (1 for mV; "uV" and "V" converted).
    fn to_mv(&self) -> f64 {
        match self.units.as_str() {
            "uV" => 1e-3,
            "V" => 1e3,
            _ => 1.0,
        }
    }

    /// Converts a sample in adu to mV.
    pub fn adu_to_mv(&self, adu: i32) -> f64 {
        (f64::from(adu) - self.baseline_adu as f64) / self.gain_adu_per_unit * self.to_mv()
    }
}

/// A parsed header.
#[derive(Debug, Clone, PartialEq)]
pub struct Header {
    /// Record name.
    pub record_name: String,
    /// Sampling frequency per signal, Hz.
    pub sample_rate_hz: f64,
    /// Samples per signal (0 when the header leaves it to the file size).
    pub samples_per_signal: u64,
    /// Signals.
    pub signals: Vec<SignalSpec>,
    /// Comment lines, without the `#`.
    pub comments: Vec<String>,
}

fn bad(line: usize, field: &'static str, value: &str) -> WfdbError {
    WfdbError::BadField {
        line,
        field,
        value: value.to_owned(),
    }
}

/// Parses a `.hea` header.
pub fn parse_header(text: &str) -> Result<Header, WfdbError> {
    let mut comments = Vec::new();
    let mut lines = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if let Some(c) = line.strip_prefix('#') {
            comments.push(c.trim().to_owned());
        } else if !line.is_empty() {
            lines.push((i + 1, line));
        }
    }
    let mut it = lines.into_iter();
    let (rl, record) = it.next().ok_or(WfdbError::NoRecordLine)?;
    let fields: Vec<&str> = record.split_whitespace().collect();
    let name = fields.first().copied().unwrap_or_default();
    if name.contains('/') {
        return Err(WfdbError::MultiSegment { line: rl });
    }
    let nsig_text = fields.get(1).copied().unwrap_or("0");
    let nsig: usize = nsig_text
        .parse()
        .map_err(|_| bad(rl, "number of signals", nsig_text))?;
    if nsig > MAX_SIGNALS {
        return Err(WfdbError::TooLarge {
            what: "number of signals",
            value: nsig as u64,
            cap: MAX_SIGNALS as u64,
        });
    }
    // "250/360(0)": frequency, then optional counter frequency and base counter.
    let fs_text = fields.get(2).copied().unwrap_or("250");
    let fs_main = fs_text.split(['/', '(']).next().unwrap_or_default();
    let sample_rate_hz: f64 = fs_main
        .parse()
        .ok()
        .filter(|f: &f64| f.is_finite() && *f > 0.0)
        .ok_or_else(|| bad(rl, "sampling frequency", fs_text))?;
    let ns_text = fields.get(3).copied().unwrap_or("0");
    let samples_per_signal: u64 = ns_text
        .parse()
        .map_err(|_| bad(rl, "number of samples", ns_text))?;
    if samples_per_signal > MAX_SAMPLES_PER_SIGNAL {
        return Err(WfdbError::TooLarge {
            what: "samples per signal",
            value: samples_per_signal,
            cap: MAX_SAMPLES_PER_SIGNAL,
        });
    }
    if samples_per_signal.saturating_mul(nsig as u64) > MAX_TOTAL_SAMPLES {
        return Err(WfdbError::TooLarge {
            what: "total samples",
            value: samples_per_signal.saturating_mul(nsig as u64),
            cap: MAX_TOTAL_SAMPLES,
        });
    }

    let mut signals = Vec::with_capacity(nsig);
    for (ln, line) in it.by_ref().take(nsig) {
        signals.push(parse_signal_line(ln, line)?);
    }
    if signals.len() < nsig {
        return Err(WfdbError::MissingSignalLines {
            declared: nsig,
            found: signals.len(),
        });
    }
    Ok(Header {
        record_name: name.to_owned(),
        sample_rate_hz,
        samples_per_signal,
        signals,
        comments,
    })
}

fn parse_i64(line: usize, field: &'static str, text: &str) -> Result<i64, WfdbError> {
    text.parse().map_err(|_| bad(line, field, text))
}

fn parse_signal_line(ln: usize, line: &str) -> Result<SignalSpec, WfdbError> {
    let mut f = line.split_whitespace();
    let file_name = f.next().unwrap_or_default().to_owned();
    // "212", "212x2", "212:3", "16+512".
    let fmt_text = f.next().ok_or_else(|| bad(ln, "format", ""))?;
    let (fmt_main, byte_offset) = match fmt_text.split_once('+') {
        Some((a, b)) => (a, b.parse().map_err(|_| bad(ln, "byte offset", fmt_text))?),
        None => (fmt_text, 0u64),
    };
    let fmt_digits: String = fmt_main.chars().take_while(char::is_ascii_digit).collect();
    if fmt_digits.len() != fmt_main.len() {
        // Samples per frame (x) or skew (:) other than the plain form change the layout.
        return Err(bad(
            ln,
            "format (frame multiplicity and skew unsupported)",
            fmt_text,
        ));
    }
    let format: u32 = fmt_digits
        .parse()
        .map_err(|_| bad(ln, "format", fmt_text))?;
    // "200(0)/mV": gain, optional baseline, optional units.
    let gain_text = f.next().unwrap_or("0");
    let (gain_base, units) = match gain_text.split_once('/') {
        Some((g, u)) => (g, u.to_owned()),
        None => (gain_text, "mV".to_owned()),
    };
    let (gain_str, baseline_str) = match gain_base.split_once('(') {
        Some((g, b)) => (g, Some(b.trim_end_matches(')'))),
        None => (gain_base, None),
    };
    let gain: f64 = gain_str.parse().map_err(|_| bad(ln, "gain", gain_text))?;
    if !gain.is_finite() || gain < 0.0 {
        return Err(bad(ln, "gain", gain_text));
    }
    let gain_adu_per_unit = if gain == 0.0 { DEFAULT_GAIN } else { gain };
    let adc_resolution_bits = match f.next() {
        Some(t) => t.parse().map_err(|_| bad(ln, "ADC resolution", t))?,
        None => 12,
    };
    let adc_zero_adu = match f.next() {
        Some(t) => parse_i64(ln, "ADC zero", t)?,
        None => 0,
    };
    let baseline_adu = match baseline_str {
        Some(b) => parse_i64(ln, "baseline", b)?,
        None => adc_zero_adu,
    };
    let initial_value_adu = f
        .next()
        .map(|t| parse_i64(ln, "initial value", t))
        .transpose()?;
    let checksum = f.next().map(|t| parse_i64(ln, "checksum", t)).transpose()?;
    let _block_size = f.next();
    let description = f.collect::<Vec<_>>().join(" ");
    Ok(SignalSpec {
        file_name,
        format,
        byte_offset,
        gain_adu_per_unit,
        baseline_adu,
        units,
        adc_resolution_bits,
        adc_zero_adu,
        initial_value_adu,
        checksum,
        description,
    })
}

/// A decoded record: samples in adu, one vector per signal.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    /// The header.
    pub header: Header,
    /// Samples per signal, adu.
    pub samples_adu: Vec<Vec<i32>>,
}

impl Record {
    /// Signal `i` in mV.
    pub fn signal_mv(&self, i: usize) -> Result<Vec<f64>, WfdbError> {
        let spec = self.header.signals.get(i).ok_or(WfdbError::NoSuchSignal {
            signal: i,
            count: self.header.signals.len(),
        })?;
        Ok(self.samples_adu[i]
            .iter()
            .map(|v| spec.adu_to_mv(*v))
            .collect())
    }

    /// Whether signal `i` matches the header's checksum (the low 16 bits of the sum of all
    /// samples) and initial value; `None` when the header gives neither.
    pub fn checksum_matches(&self, i: usize) -> Option<bool> {
        let spec = self.header.signals.get(i)?;
        let samples = self.samples_adu.get(i)?;
        let sum_ok = spec.checksum.map(|c| {
            let s: i64 = samples.iter().map(|v| i64::from(*v)).sum();
            (s as i16) == (c as i16)
        });
        let init_ok = spec
            .initial_value_adu
            .map(|v| samples.first().is_some_and(|s| i64::from(*s) == v));
        match (sum_ok, init_ok) {
            (None, None) => None,
            (a, b) => Some(a.unwrap_or(true) && b.unwrap_or(true)),
        }
    }
}

/// Decodes the signal file `dat` that holds every signal of `header` (one file, one format:
/// the layout of the QT Database and of most PhysioNet records).
pub fn decode_signals(header: &Header, dat: &[u8]) -> Result<Record, WfdbError> {
    let Some(first) = header.signals.first() else {
        return Ok(Record {
            header: header.clone(),
            samples_adu: Vec::new(),
        });
    };
    if header.signals.iter().any(|s| {
        s.file_name != first.file_name
            || s.format != first.format
            || s.byte_offset != first.byte_offset
    }) {
        return Err(WfdbError::MixedFiles);
    }
    let nsig = header.signals.len() as u64;
    let start = usize::try_from(first.byte_offset)
        .unwrap_or(usize::MAX)
        .min(dat.len());
    let body = &dat[start..];
    let (bits_num, bits_den) = match first.format {
        212 => (3u64, 2u64),
        16 => (2, 1),
        format => return Err(WfdbError::UnsupportedFormat { signal: 0, format }),
    };
    // Samples per signal: from the header, or whatever whole frames the file holds.
    let samples = if header.samples_per_signal > 0 {
        header.samples_per_signal
    } else {
        let total = (body.len() as u64) * bits_den / bits_num;
        (total / nsig).min(MAX_SAMPLES_PER_SIGNAL)
    };
    let total = samples * nsig;
    let needed = (total * bits_num).div_ceil(bits_den);
    if (body.len() as u64) < needed {
        return Err(WfdbError::Truncated {
            needed,
            found: body.len() as u64,
            samples,
        });
    }
    let total = usize::try_from(total).map_err(|_| WfdbError::TooLarge {
        what: "total samples",
        value: total,
        cap: MAX_TOTAL_SAMPLES,
    })?;
    let mut flat: Vec<i32> = Vec::with_capacity(total);
    match first.format {
        212 => {
            // Two 12-bit two's-complement samples in three bytes: low byte of the first, the
            // high nibbles of both in the middle byte (first in the low nibble), low byte of
            // the second.
            for chunk in body.chunks(3) {
                if flat.len() >= total {
                    break;
                }
                let b0 = i32::from(chunk[0]);
                let b1 = i32::from(chunk.get(1).copied().unwrap_or(0));
                let s0 = b0 | ((b1 & 0x0f) << 8);
                flat.push(if s0 >= 2048 { s0 - 4096 } else { s0 });
                if flat.len() < total
                    && let Some(&b2) = chunk.get(2)
                {
                    let s1 = i32::from(b2) | ((b1 & 0xf0) << 4);
                    flat.push(if s1 >= 2048 { s1 - 4096 } else { s1 });
                }
            }
        }
        _ => {
            for chunk in body.chunks_exact(2).take(total) {
                flat.push(i32::from(i16::from_le_bytes([chunk[0], chunk[1]])));
            }
        }
    }
    let nsig = header.signals.len();
    let mut samples_adu = vec![Vec::with_capacity(total / nsig); nsig];
    for (k, v) in flat.into_iter().enumerate() {
        samples_adu[k % nsig].push(v);
    }
    Ok(Record {
        header: header.clone(),
        samples_adu,
    })
}

/// Reads `<base>.hea` and the signal file it names (beside it) and decodes them.
pub fn read_record(base: &Path) -> Result<Record, ClinicalError> {
    let hea_path = base.with_extension("hea");
    let text = std::fs::read_to_string(&hea_path).map_err(|source| ClinicalError::Io {
        path: hea_path.clone(),
        source,
    })?;
    let in_file = |path: &Path, e: WfdbError| ClinicalError::InFile {
        path: path.to_owned(),
        source: Box::new(e.into()),
    };
    let header = parse_header(&text).map_err(|e| in_file(&hea_path, e))?;
    let Some(first) = header.signals.first() else {
        return Ok(Record {
            header,
            samples_adu: Vec::new(),
        });
    };
    let dat_path = hea_path.with_file_name(&first.file_name);
    let dat = std::fs::read(&dat_path).map_err(|source| ClinicalError::Io {
        path: dat_path.clone(),
        source,
    })?;
    decode_signals(&header, &dat).map_err(|e| in_file(&dat_path, e))
}

/// One annotation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Annotation {
    /// Sample index of the annotation.
    pub sample: u64,
    /// Annotation code (MIT `ecgcodes.h`).
    pub code: u8,
    /// Subtype.
    pub sub: i8,
    /// Channel (persists from the previous annotation unless changed, as in WFDB).
    pub chan: u8,
    /// Number field (persists likewise; the QT Database uses it on wave boundaries).
    pub num: i8,
    /// Auxiliary text.
    pub aux: Option<String>,
}

impl Annotation {
    /// The MIT mnemonic of the code: `N` normal beat, `(`/`)` wave onset/offset, `p`/`t`/`u`
    /// waves, and so on; `?` for codes without one.
    pub fn symbol(&self) -> &'static str {
        const SYMBOLS: [&str; 42] = [
            " ", "N", "L", "R", "a", "V", "F", "J", "A", "S", "E", "j", "/", "Q", "~", "?", "|",
            "?", "s", "T", "*", "D", "\"", "=", "p", "B", "^", "t", "+", "u", "?", "!", "[", "]",
            "e", "n", "@", "x", "f", "(", ")", "r",
        ];
        SYMBOLS.get(usize::from(self.code)).copied().unwrap_or("?")
    }

    /// True for beat annotations (codes that label a QRS complex).
    pub fn is_beat(&self) -> bool {
        matches!(self.code, 1..=13 | 25 | 30 | 34 | 35 | 38 | 41)
    }
}

/// Pseudo-annotation codes of the MIT format.
const SKIP: u16 = 59;
const NUM: u16 = 60;
const SUB: u16 = 61;
const CHN: u16 = 62;
const AUX: u16 = 63;

/// Parses an MIT-format annotation file: 16-bit little-endian words, 6 bits of code and 10 of
/// time increment, with SKIP (32-bit increment), NUM, SUB, CHN and AUX pseudo-annotations
/// modifying the annotation they follow (SKIP: precede).
pub fn parse_annotations(bytes: &[u8]) -> Result<Vec<Annotation>, WfdbError> {
    if bytes.len() > MAX_ANNOTATION_BYTES {
        return Err(WfdbError::TooLarge {
            what: "annotation file bytes",
            value: bytes.len() as u64,
            cap: MAX_ANNOTATION_BYTES as u64,
        });
    }
    let word_at = |i: usize| -> Result<u16, WfdbError> {
        match bytes.get(i..i + 2) {
            Some(b) => Ok(u16::from_le_bytes([b[0], b[1]])),
            None => Err(WfdbError::AnnotationTruncated { offset: i }),
        }
    };
    let mut out: Vec<Annotation> = Vec::new();
    let mut time: u64 = 0;
    let (mut chan, mut num) = (0u8, 0i8);
    let mut i = 0;
    while i + 1 < bytes.len() {
        let w = word_at(i)?;
        i += 2;
        if w == 0 {
            break;
        }
        let code = w >> 10;
        let inc = u64::from(w & 0x3ff);
        match code {
            SKIP => {
                let hi = word_at(i)?;
                let lo = word_at(i + 2)?;
                i += 4;
                let skip = (i32::from(hi as i16) << 16) | i32::from(lo);
                time = time.saturating_add_signed(i64::from(skip));
            }
            NUM => {
                num = inc as i8;
                if let Some(a) = out.last_mut() {
                    a.num = num;
                }
            }
            SUB => {
                if let Some(a) = out.last_mut() {
                    a.sub = inc as i8;
                }
            }
            CHN => {
                chan = inc as u8;
                if let Some(a) = out.last_mut() {
                    a.chan = chan;
                }
            }
            AUX => {
                let len = inc as usize;
                let text = bytes
                    .get(i..i + len)
                    .ok_or(WfdbError::AnnotationTruncated { offset: i })?;
                i += len + (len & 1);
                if let Some(a) = out.last_mut() {
                    let s = String::from_utf8_lossy(text);
                    a.aux = Some(s.trim_end_matches('\0').to_owned());
                }
            }
            _ => {
                time += inc;
                out.push(Annotation {
                    sample: time,
                    code: code as u8,
                    sub: 0,
                    chan,
                    num,
                    aux: None,
                });
            }
        }
    }
    Ok(out)
}

/// Reads and parses an annotation file; errors carry the path.
pub fn read_annotations(path: &Path) -> Result<Vec<Annotation>, ClinicalError> {
    let bytes = std::fs::read(path).map_err(|source| ClinicalError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_annotations(&bytes).map_err(|e| ClinicalError::InFile {
        path: path.to_owned(),
        source: Box::new(e.into()),
    })
}
