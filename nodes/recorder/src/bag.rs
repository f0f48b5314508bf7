//! Writing a bag: one MCAP file, zstd chunks that are written whole and flushed as they fill
//! (or after a second), so a recorder killed at any moment leaves a file readable up to its
//! last complete chunk. A clean finish adds the summary section (indexes, statistics).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use mcap::records::MessageHeader;
use serde::Serialize;

use crate::error::BagError;
use cardiotwin_msgs::topics::{TypeInfo, channel_topic, offered_qos_yaml};

/// Uncompressed bytes after which the open chunk is closed, written and flushed.
pub const CHUNK_BYTES: usize = 1 << 20;
/// A chunk is also closed this long after its first message, so a quiet topic (a diagnosis
/// at the end of a beat) reaches the disk within a second even when little else is flowing.
pub const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// The writer options every bag this crate writes uses.
pub fn write_options(profile: &str) -> mcap::WriteOptions {
    mcap::WriteOptions::new()
        .profile(profile)
        .library(concat!(
            "cardiotwin ",
            env!("CARGO_PKG_VERSION"),
            " (mcap-rust 0.26)"
        ))
        .compression(Some(mcap::Compression::Zstd))
        // Chunks are closed by `BagWriter` itself (size or age), then flushed; the writer's
        // own size trigger would close chunks without flushing them to the file.
        .chunk_size(None)
        // Buffered chunks: a chunk reaches the file in one piece, never half-written with a
        // length to be patched in later, which is what keeps a killed recording readable.
        .disable_seeking(true)
        // The recorder shares two cores with the solver: compress on the writing thread.
        .compression_threads(0)
}

/// Messages and QoS of one CDR channel, for rosbag2's metadata.yaml.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelStats {
    pub topic: String,
    pub type_name: String,
    pub offered_qos: String,
    pub messages: u64,
}

/// An open bag.
pub struct BagWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    stats: BTreeMap<u16, ChannelStats>,
    unflushed: usize,
    chunk_opened: Option<Instant>,
    start_ns: Option<u64>,
    end_ns: Option<u64>,
    messages: u64,
}

impl std::fmt::Debug for BagWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagWriter")
            .field("path", &self.path)
            .field("messages", &self.messages)
            .finish()
    }
}

impl BagWriter {
    /// Creates (or replaces) the file at `path`, its folder included.
    pub fn create(path: &Path) -> Result<Self, BagError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .map_err(|e| BagError::io(dir, "creating the bag folder", e))?;
        }
        let file = File::create(path).map_err(|e| BagError::io(path, "creating the bag", e))?;
        let writer = write_options("ros2")
            .create(BufWriter::with_capacity(1 << 16, file))
            .map_err(|e| BagError::mcap(path, "starting the bag", e))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            stats: BTreeMap::new(),
            unflushed: 0,
            chunk_opened: None,
            start_ns: None,
            end_ns: None,
            messages: 0,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn err(&self, op: &'static str) -> impl FnOnce(mcap::McapError) -> BagError + '_ {
        move |e| BagError::mcap(&self.path, op, e)
    }

    /// A channel for a bus topic: `ros2msg` schema, `cdr` messages, bus key in the metadata.
    pub fn add_cdr_channel(
        &mut self,
        bus_key: &str,
        bus_topic: &str,
        info: &TypeInfo,
    ) -> Result<u16, BagError> {
        let schema = self
            .writer
            .add_schema(
                &info.schema_name(),
                "ros2msg",
                info.schema_text().as_bytes(),
            )
            .map_err(|e| BagError::mcap(&self.path, "writing a schema", e))?;
        let qos = offered_qos_yaml(info.qos);
        let metadata = BTreeMap::from([
            ("bus_key".to_string(), bus_key.to_string()),
            ("bus_topic".to_string(), bus_topic.to_string()),
            ("schema_id".to_string(), info.schema_id()),
            ("latched".to_string(), info.qos.latched.to_string()),
            // What rosbag2's own MCAP plugin stores, so `ros2 bag play` offers the same QoS.
            ("offered_qos_profiles".to_string(), qos.clone()),
        ]);
        let topic = channel_topic(bus_topic);
        let id = self
            .writer
            .add_channel(schema, &topic, "cdr", &metadata)
            .map_err(|e| BagError::mcap(&self.path, "writing a channel", e))?;
        self.stats.insert(
            id,
            ChannelStats {
                topic,
                type_name: info.schema_name(),
                offered_qos: qos,
                messages: 0,
            },
        );
        Ok(id)
    }

    /// A `json` channel with a `jsonschema` schema (the Foxglove views).
    pub fn add_json_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: &str,
    ) -> Result<u16, BagError> {
        let schema_id = self
            .writer
            .add_schema(schema_name, "jsonschema", schema.as_bytes())
            .map_err(|e| BagError::mcap(&self.path, "writing a schema", e))?;
        self.writer
            .add_channel(schema_id, topic, "json", &BTreeMap::new())
            .map_err(|e| BagError::mcap(&self.path, "writing a channel", e))
    }

    /// Appends one message; closes and flushes the chunk when it is full or old enough.
    pub fn write(
        &mut self,
        channel_id: u16,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> Result<(), BagError> {
        let header = MessageHeader {
            channel_id,
            sequence,
            log_time,
            publish_time,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| BagError::mcap(&self.path, "writing a message", e))?;
        if let Some(s) = self.stats.get_mut(&channel_id) {
            s.messages += 1;
        }
        self.messages += 1;
        self.start_ns = Some(self.start_ns.map_or(log_time, |t| t.min(log_time)));
        self.end_ns = Some(self.end_ns.map_or(log_time, |t| t.max(log_time)));
        self.unflushed += data.len() + 31;
        self.chunk_opened.get_or_insert_with(Instant::now);
        if self.unflushed >= CHUNK_BYTES {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the chunk if it has been open for [`FLUSH_EVERY`]; call it when idle.
    pub fn flush_if_due(&mut self) -> Result<(), BagError> {
        if self
            .chunk_opened
            .is_some_and(|t| t.elapsed() >= FLUSH_EVERY)
        {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the open chunk and hands everything to the operating system: from here on the
    /// bytes survive the recorder being killed.
    pub fn flush(&mut self) -> Result<(), BagError> {
        self.writer.flush().map_err(self.err("flushing a chunk"))?;
        self.unflushed = 0;
        self.chunk_opened = None;
        Ok(())
    }

    /// A metadata record (written outside chunks, so it is on disk at once).
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), BagError> {
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: name.to_string(),
                metadata,
            })
            .map_err(|e| BagError::mcap(&self.path, "writing metadata", e))?;
        self.flush()
    }

    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Writes the summary section and closes the file.
    pub fn finish(mut self) -> Result<FinishedBag, BagError> {
        self.writer
            .finish()
            .map_err(|e| BagError::mcap(&self.path, "finishing the bag", e))?;
        let mut inner = self.writer.into_inner();
        std::io::Write::flush(&mut inner)
            .map_err(|e| BagError::io(&self.path, "writing the summary", e))?;
        let file = inner
            .into_inner()
            .map_err(|e| BagError::io(&self.path, "writing the summary", e.into_error()))?;
        file.sync_all()
            .map_err(|e| BagError::io(&self.path, "syncing the bag", e))?;
        let bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
        Ok(FinishedBag {
            path: self.path,
            bytes,
            messages: self.messages,
            start_ns: self.start_ns,
            end_ns: self.end_ns,
            channels: self.stats.into_values().collect(),
        })
    }
}

/// A bag closed cleanly.
#[derive(Debug, Clone, Serialize)]
pub struct FinishedBag {
    pub path: PathBuf,
    pub bytes: u64,
    pub messages: u64,
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
    /// The CDR channels (not the JSON views).
    pub channels: Vec<ChannelStats>,
}
