//! Reading bags back, finished or not. One linear pass over the file serves `bag info`, `bag
//! repair` and replay alike: it needs no summary section, so it reads a bag whose recorder was
//! killed up to its last complete chunk, and it tells a truncated file (unfinished: it simply
//! ends early) from a damaged one (a bad CRC, a record that does not parse).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read};
use std::path::{Path, PathBuf};

use mcap::McapError;
pub use mcap::records::MessageHeader;
use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::Serialize;

use crate::error::BagError;

/// A schema record.
#[derive(Debug, Clone, Serialize)]
pub struct SchemaRec {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    #[serde(skip)]
    pub data: Vec<u8>,
}

/// A channel record.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelRec {
    pub id: u16,
    pub topic: String,
    pub schema_id: u16,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

/// A metadata record (`session`, `parameters`).
#[derive(Debug, Clone, Serialize)]
pub struct MetadataRec {
    pub name: String,
    pub metadata: BTreeMap<String, String>,
}

/// What a linear pass found.
#[derive(Debug, Clone, Serialize)]
pub struct BagScan {
    pub path: PathBuf,
    pub file_bytes: u64,
    pub profile: String,
    pub library: String,
    pub schemas: BTreeMap<u16, SchemaRec>,
    pub channels: BTreeMap<u16, ChannelRec>,
    /// Messages per channel id.
    pub counts: BTreeMap<u16, u64>,
    pub messages: u64,
    /// Earliest and latest message log time, ns since the Unix epoch.
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
    pub metadata: Vec<MetadataRec>,
    /// The file ends with its summary, footer and closing magic.
    pub complete: bool,
    /// Why reading stopped before a footer, when it did (the file is unfinished).
    pub unfinished: Option<String>,
}

impl BagScan {
    /// The channel a message of `channel_id` belongs to.
    pub fn channel(&self, channel_id: u16) -> Option<&ChannelRec> {
        self.channels.get(&channel_id)
    }

    /// The schema of a channel, if it has one.
    pub fn schema_of(&self, channel: &ChannelRec) -> Option<&SchemaRec> {
        self.schemas.get(&channel.schema_id)
    }

    /// The metadata record of that name (the first, if several).
    pub fn metadata(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .find(|m| m.name == name)
            .map(|m| &m.metadata)
    }

    /// Errors unless the bag is complete: replay refuses unfinished bags so that a truncated
    /// file is never mistaken for a whole session.
    pub fn require_complete(&self) -> Result<(), BagError> {
        match &self.unfinished {
            Some(reason) if !self.complete => Err(BagError::Unfinished {
                path: self.path.clone(),
                reason: reason.clone(),
            }),
            _ => Ok(()),
        }
    }
}

/// Called for each record of the data section, in file order.
pub trait BagVisitor {
    fn header(&mut self, _profile: &str) -> Result<(), BagError> {
        Ok(())
    }
    fn schema(&mut self, _s: &SchemaRec) -> Result<(), BagError> {
        Ok(())
    }
    fn channel(&mut self, _c: &ChannelRec) -> Result<(), BagError> {
        Ok(())
    }
    fn message(
        &mut self,
        _channel: &ChannelRec,
        _header: &MessageHeader,
        _data: &[u8],
    ) -> Result<(), BagError> {
        Ok(())
    }
    fn metadata(&mut self, _m: &MetadataRec) -> Result<(), BagError> {
        Ok(())
    }
}

/// A visitor that only collects what [`BagScan`] holds.
#[derive(Debug, Default)]
pub struct NoVisit;
impl BagVisitor for NoVisit {}

/// How reading stopped, when it stopped on an error.
enum Stop {
    /// The file ends in the middle of a record or before its footer: a recorder that was
    /// killed, or a copy cut short.
    Eof(String),
    Damaged(String),
}

fn classify(e: &McapError) -> Stop {
    match e {
        McapError::UnexpectedEof => Stop::Eof("the file ends in the middle of a record".into()),
        other => Stop::Damaged(other.to_string()),
    }
}

/// A field of an MCAP record, as the specification lays them out (little endian).
#[derive(Clone, Copy)]
enum Field {
    Fixed(usize),
    /// u32 length, then that many bytes (strings, schema data).
    Bytes32,
    /// u64 length, then that many bytes (chunk records, attachment data).
    Bytes64,
    /// u32 length in bytes, then entries of these fields until it is used up.
    Entries32(&'static [Field]),
    /// Whatever is left (message data).
    Rest,
}

use Field::{Bytes32, Bytes64, Entries32, Fixed, Rest};

/// The layout of each record the reader parses (MCAP specification, records section).
fn layout(opcode: u8) -> Option<&'static [Field]> {
    const STR_STR: &[Field] = &[Bytes32, Bytes32];
    const U16_U64: &[Field] = &[Fixed(2), Fixed(8)];
    const U64_U64: &[Field] = &[Fixed(8), Fixed(8)];
    Some(match opcode {
        0x01 => &[Bytes32, Bytes32],
        0x02 => &[Fixed(20)],
        0x03 => &[Fixed(2), Bytes32, Bytes32, Bytes32],
        0x04 => &[Fixed(4), Bytes32, Bytes32, Entries32(STR_STR)],
        0x05 => &[Fixed(22), Rest],
        0x06 => &[Fixed(28), Bytes32, Bytes64],
        0x07 => &[Fixed(2), Entries32(U64_U64)],
        0x08 => &[Fixed(32), Entries32(U16_U64), Fixed(8), Bytes32, Fixed(16)],
        0x09 => &[Fixed(16), Bytes32, Bytes32, Bytes64, Fixed(4)],
        0x0A => &[Fixed(40), Bytes32, Bytes32],
        0x0B => &[Fixed(42), Entries32(U16_U64)],
        0x0C => &[Bytes32, Entries32(STR_STR)],
        0x0D => &[Fixed(16), Bytes32],
        0x0E => &[Fixed(17)],
        0x0F => &[Fixed(4)],
        _ => return None,
    })
}

fn check_fields(fields: &[Field], data: &[u8], at: &mut usize) -> Result<(), String> {
    let take = |at: &mut usize, n: u64, what: &str| -> Result<(), String> {
        let left = (data.len() - *at) as u64;
        if n > left {
            return Err(format!(
                "{what} of {n} bytes at offset {} runs past the record's end ({left} bytes left)",
                *at
            ));
        }
        *at += n as usize;
        Ok(())
    };
    let read = |at: &mut usize, n: usize| -> Result<u64, String> {
        let b = data
            .get(*at..*at + n)
            .ok_or_else(|| format!("a {n}-byte length at offset {} runs past the record", *at))?;
        *at += n;
        Ok(b.iter().rev().fold(0u64, |v, x| (v << 8) | u64::from(*x)))
    };
    for f in fields {
        match *f {
            Fixed(n) => take(at, n as u64, "a fixed field")?,
            Bytes32 => {
                let n = read(at, 4)?;
                take(at, n, "a length-prefixed field")?;
            }
            Bytes64 => {
                let n = read(at, 8)?;
                take(at, n, "a length-prefixed field")?;
            }
            Entries32(entry) => {
                let n = read(at, 4)?;
                let start = *at;
                take(at, n, "a map or array")?;
                let region = &data[start..*at];
                let mut i = 0;
                while i < region.len() {
                    check_fields(entry, region, &mut i)?;
                }
            }
            Rest => *at = data.len(),
        }
    }
    Ok(())
}

/// Checks every length field of an MCAP record against the record's own size, so no field
/// can make the parser allocate more than the record holds. Unknown opcodes pass (the
/// parser skips them).
pub fn check_lengths(opcode: u8, data: &[u8]) -> Result<(), String> {
    match layout(opcode) {
        Some(fields) => check_fields(fields, data, &mut 0),
        None => Ok(()),
    }
}

/// Reads `path` from start to end, calling `visit` for every record of the data section.
///
/// Returns the scan of what was readable. A file that simply ends early (no footer) is
/// `unfinished`, not an error; a file that is not MCAP, or whose content is corrupt (bad CRC,
/// unparseable record) before its end, is an error naming the file.
pub fn scan(path: &Path, visit: &mut dyn BagVisitor) -> Result<BagScan, BagError> {
    let file = File::open(path).map_err(|e| BagError::io(path, "opening the bag", e))?;
    let file_bytes = file
        .metadata()
        .map_err(|e| BagError::io(path, "reading the file size", e))?
        .len();
    let mut source = BufReader::with_capacity(1 << 20, file);
    let mut reader = checked_reader(file_bytes);
    let mut s = Scan {
        out: BagScan {
            path: path.to_path_buf(),
            file_bytes,
            profile: String::new(),
            library: String::new(),
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            counts: BTreeMap::new(),
            messages: 0,
            start_ns: None,
            end_ns: None,
            metadata: Vec::new(),
            complete: false,
            unfinished: None,
        },
        records: 0,
        saw_footer: false,
        in_summary: false,
    };
    let mut stop: Option<Stop> = None;
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(e) => e,
            Err(e) => {
                stop = Some(classify(&e));
                break;
            }
        };
        match event {
            LinearReadEvent::ReadRequest(need) => {
                let n = loop {
                    match source.read(reader.insert(need)) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(e) => return Err(BagError::io(path, "reading the bag", e)),
                    }
                };
                reader.notify_read(n);
            }
            LinearReadEvent::Record { opcode, data } => {
                if let Some(why) = s.record(opcode, data, visit)? {
                    stop = Some(why);
                    break;
                }
            }
        }
    }
    s.conclude(stop)
}

/// A reader that checks every CRC and bounds every length before it allocates: no record is
/// longer than the file, and no chunk inflates beyond 64x the file (zstd of CDR reaches a few
/// x), with 64 MiB always allowed. A chunk is checked whole before any of its messages is
/// used: a damaged chunk contributes nothing, so repair never copies corrupt messages.
fn checked_reader(file_bytes: u64) -> LinearReader {
    let limit = usize::try_from(file_bytes.saturating_mul(64).clamp(64 << 20, 4 << 30))
        .unwrap_or(usize::MAX);
    LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_record_length_limit(limit),
    )
}

/// What a scan has read so far.
struct Scan {
    out: BagScan,
    records: u64,
    saw_footer: bool,
    in_summary: bool,
}

impl Scan {
    /// One record: handed to the visitor and noted; `Some` when it is damaged and the scan
    /// stops there.
    fn record(
        &mut self,
        opcode: u8,
        data: &[u8],
        visit: &mut dyn BagVisitor,
    ) -> Result<Option<Stop>, BagError> {
        self.records += 1;
        let records = self.records;
        let out = &mut self.out;
        // The mcap crate allocates whatever a length field inside a record claims before
        // reading it: check them against the record first.
        if let Err(why) = check_lengths(opcode, data) {
            return Ok(Some(Stop::Damaged(format!(
                "record {records} (opcode {opcode:#04x}) is malformed: {why}"
            ))));
        }
        let record = match mcap::parse_record(opcode, data) {
            Ok(r) => r,
            Err(e) => {
                return Ok(Some(Stop::Damaged(format!(
                    "record {records} (opcode {opcode:#04x}) does not parse: {e}"
                ))));
            }
        };
        match record {
            Record::Header(h) => {
                visit.header(&h.profile)?;
                out.profile = h.profile;
                out.library = h.library;
            }
            Record::Schema { header, data } if !self.in_summary => {
                let s = SchemaRec {
                    id: header.id,
                    name: header.name,
                    encoding: header.encoding,
                    data: data.into_owned(),
                };
                visit.schema(&s)?;
                out.schemas.insert(s.id, s);
            }
            Record::Channel(c) if !self.in_summary => {
                let c = ChannelRec {
                    id: c.id,
                    topic: c.topic,
                    schema_id: c.schema_id,
                    message_encoding: c.message_encoding,
                    metadata: c.metadata,
                };
                visit.channel(&c)?;
                out.channels.insert(c.id, c);
            }
            Record::Message { header, data } => {
                let Some(channel) = out.channels.get(&header.channel_id) else {
                    return Ok(Some(Stop::Damaged(format!(
                        "message {} refers to channel {} that was never declared",
                        out.messages + 1,
                        header.channel_id
                    ))));
                };
                visit.message(channel, &header, &data)?;
                out.messages += 1;
                *out.counts.entry(header.channel_id).or_default() += 1;
                out.start_ns = Some(
                    out.start_ns
                        .map_or(header.log_time, |t| t.min(header.log_time)),
                );
                out.end_ns = Some(
                    out.end_ns
                        .map_or(header.log_time, |t| t.max(header.log_time)),
                );
            }
            Record::Metadata(m) if !self.in_summary => {
                let m = MetadataRec {
                    name: m.name,
                    metadata: m.metadata,
                };
                visit.metadata(&m)?;
                out.metadata.push(m);
            }
            Record::DataEnd(_) => self.in_summary = true,
            Record::Footer(_) => self.saw_footer = true,
            _ => {}
        }
        Ok(None)
    }

    /// How the bag ended: complete, unfinished (cut short, or a damaged index after every
    /// message), or an error when it is no MCAP or damaged among its messages.
    fn conclude(self, stop: Option<Stop>) -> Result<BagScan, BagError> {
        let Self {
            mut out,
            records,
            saw_footer,
            in_summary,
        } = self;
        let path = out.path.clone();
        let file_bytes = out.file_bytes;
        match stop {
            None => {
                out.complete = saw_footer;
                if !saw_footer {
                    out.unfinished = Some("no footer".into());
                }
            }
            Some(Stop::Eof(reason)) => {
                if records == 0 {
                    return Err(BagError::NotMcap {
                        path: path.clone(),
                        reason: format!("{file_bytes} bytes, too short for the MCAP magic"),
                    });
                }
                out.unfinished = Some(if in_summary {
                    format!("{reason}, inside the summary section")
                } else {
                    format!("{reason}, before the summary section")
                });
            }
            Some(Stop::Damaged(reason)) => {
                if records == 0 {
                    return Err(BagError::NotMcap {
                        path: path.clone(),
                        reason,
                    });
                }
                if in_summary {
                    // Every message was read; only the index after them is bad.
                    out.unfinished = Some(format!("damaged summary section: {reason}"));
                } else {
                    return Err(BagError::Damaged {
                        path: path.clone(),
                        messages: out.messages,
                        reason,
                    });
                }
            }
        }
        Ok(out)
    }
}

/// What `bag repair` did.
#[derive(Debug, Clone, Serialize)]
pub struct RepairReport {
    pub input: PathBuf,
    pub output: PathBuf,
    /// The input was already complete (it is rewritten all the same).
    pub was_complete: bool,
    /// Why reading the input stopped, when it stopped early.
    pub stopped: Option<String>,
    pub messages_recovered: u64,
    pub channels: usize,
    pub metadata_records: usize,
}

/// Copies records into a fresh writer as the scan meets them, keeping ids.
struct Copier {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    messages: u64,
    metadata: usize,
    channels: usize,
}

impl Copier {
    fn writer(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>, BagError> {
        if self.writer.is_none() {
            self.header("ros2")?;
        }
        self.writer.as_mut().ok_or_else(|| BagError::Content {
            path: self.path.clone(),
            what: "the repaired bag could not be started".into(),
        })
    }
}

impl BagVisitor for Copier {
    fn header(&mut self, profile: &str) -> Result<(), BagError> {
        if self.writer.is_some() {
            return Ok(());
        }
        let file = File::create(&self.path)
            .map_err(|e| BagError::io(&self.path, "creating the repaired bag", e))?;
        let w = crate::bag::write_options(profile)
            .create(BufWriter::new(file))
            .map_err(|e| BagError::mcap(&self.path, "starting the repaired bag", e))?;
        self.writer = Some(w);
        Ok(())
    }
    fn schema(&mut self, s: &SchemaRec) -> Result<(), BagError> {
        let path = self.path.clone();
        self.writer()?
            .add_schema_with_id(s.id, &s.name, &s.encoding, &s.data)
            .map_err(|e| BagError::mcap(&path, "writing a schema", e))?;
        Ok(())
    }
    fn channel(&mut self, c: &ChannelRec) -> Result<(), BagError> {
        let path = self.path.clone();
        self.writer()?
            .add_channel_with_id(
                c.id,
                c.schema_id,
                &c.topic,
                &c.message_encoding,
                &c.metadata,
            )
            .map_err(|e| BagError::mcap(&path, "writing a channel", e))?;
        self.channels += 1;
        Ok(())
    }
    fn message(
        &mut self,
        _channel: &ChannelRec,
        header: &MessageHeader,
        data: &[u8],
    ) -> Result<(), BagError> {
        let path = self.path.clone();
        self.writer()?
            .write_to_known_channel(header, data)
            .map_err(|e| BagError::mcap(&path, "writing a message", e))?;
        self.messages += 1;
        Ok(())
    }
    fn metadata(&mut self, m: &MetadataRec) -> Result<(), BagError> {
        let path = self.path.clone();
        self.writer()?
            .write_metadata(&mcap::records::Metadata {
                name: m.name.clone(),
                metadata: m.metadata.clone(),
            })
            .map_err(|e| BagError::mcap(&path, "writing metadata", e))?;
        self.metadata += 1;
        Ok(())
    }
}

/// Rewrites `input` as a complete MCAP file at `output` (which may be `input` itself: the new
/// file is written beside it and renamed over it only once complete). Everything readable up
/// to the first broken record is kept, the rest dropped; chunks are checked whole, so no
/// message of a damaged chunk is copied.
pub fn repair(input: &Path, output: &Path) -> Result<RepairReport, BagError> {
    if let Some(dir) = output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| BagError::io(dir, "creating the folder", e))?;
    }
    let tmp = output.with_extension("repair-tmp");
    let mut copier = Copier {
        path: tmp.clone(),
        writer: None,
        messages: 0,
        metadata: 0,
        channels: 0,
    };
    let result = scan(input, &mut copier);
    let (was_complete, stopped) = match result {
        Ok(s) => (s.complete, s.unfinished),
        // Everything before the damage has been copied already.
        Err(BagError::Damaged { reason, .. }) => (false, Some(reason)),
        Err(e) => {
            drop(copier.writer.take());
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
    };
    copier
        .writer()?
        .finish()
        .map_err(|e| BagError::mcap(&tmp, "finishing the repaired bag", e))?;
    if let Some(w) = copier.writer.take() {
        let mut inner = w.into_inner();
        std::io::Write::flush(&mut inner).map_err(|e| BagError::io(&tmp, "writing", e))?;
    }
    std::fs::rename(&tmp, output).map_err(|e| BagError::io(output, "replacing the bag", e))?;
    Ok(RepairReport {
        input: input.to_path_buf(),
        output: output.to_path_buf(),
        was_complete,
        stopped,
        messages_recovered: copier.messages,
        channels: copier.channels,
        metadata_records: copier.metadata,
    })
}
