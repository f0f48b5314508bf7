//! `cardiotwin bag info`: what a bag holds, as text for people and JSON for scripts.

use std::fmt::Write as _;

use serde::Serialize;

use crate::read::BagScan;

/// One channel's line of the report.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub schema: String,
    pub schema_encoding: String,
    pub message_encoding: String,
    pub messages: u64,
    pub bus_key: Option<String>,
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct BagInfo {
    pub path: String,
    pub bytes: u64,
    pub profile: String,
    pub library: String,
    /// Summary, footer and closing magic present.
    pub complete: bool,
    /// Why the file ends early, when it does.
    pub unfinished: Option<String>,
    pub messages: u64,
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
    pub duration_s: f64,
    pub channels: Vec<ChannelInfo>,
    /// Metadata records by name (`session`, `parameters`).
    pub metadata: std::collections::BTreeMap<String, std::collections::BTreeMap<String, String>>,
}

impl BagInfo {
    pub fn from_scan(s: &BagScan) -> Self {
        let channels = s
            .channels
            .values()
            .map(|c| {
                let schema = s.schema_of(c);
                ChannelInfo {
                    id: c.id,
                    topic: c.topic.clone(),
                    schema: schema.map(|x| x.name.clone()).unwrap_or_default(),
                    schema_encoding: schema.map(|x| x.encoding.clone()).unwrap_or_default(),
                    message_encoding: c.message_encoding.clone(),
                    messages: s.counts.get(&c.id).copied().unwrap_or(0),
                    bus_key: c.metadata.get("bus_key").cloned(),
                }
            })
            .collect();
        let duration_s = match (s.start_ns, s.end_ns) {
            (Some(a), Some(b)) => b.saturating_sub(a) as f64 / 1e9,
            _ => 0.0,
        };
        Self {
            path: s.path.display().to_string(),
            bytes: s.file_bytes,
            profile: s.profile.clone(),
            library: s.library.clone(),
            complete: s.complete,
            unfinished: s.unfinished.clone(),
            messages: s.messages,
            start_ns: s.start_ns,
            end_ns: s.end_ns,
            duration_s,
            channels,
            metadata: s
                .metadata
                .iter()
                .map(|m| (m.name.clone(), m.metadata.clone()))
                .collect(),
        }
    }

    /// The report for a terminal.
    pub fn to_text(&self) -> String {
        let mut o = String::new();
        let state = if self.complete {
            "complete".to_string()
        } else {
            format!(
                "UNFINISHED ({}): readable up to its last complete chunk; `cardiotwin bag repair` completes it",
                self.unfinished.as_deref().unwrap_or("no summary")
            )
        };
        let _ = writeln!(o, "file:      {}", self.path);
        let _ = writeln!(o, "state:     {state}");
        let _ = writeln!(
            o,
            "size:      {:.2} MiB ({} bytes), profile {:?}, written by {}",
            self.bytes as f64 / f64::from(1 << 20),
            self.bytes,
            self.profile,
            self.library
        );
        let _ = writeln!(o, "messages:  {}", self.messages);
        match (self.start_ns, self.end_ns) {
            (Some(a), Some(b)) => {
                let _ = writeln!(
                    o,
                    "time:      {} .. {} ({:.3} s)",
                    utc(a),
                    utc(b),
                    self.duration_s
                );
            }
            _ => {
                let _ = writeln!(o, "time:      (no messages)");
            }
        }
        let _ = writeln!(o, "channels:  {}", self.channels.len());
        let width = self
            .channels
            .iter()
            .map(|c| c.topic.len())
            .max()
            .unwrap_or(0);
        for c in &self.channels {
            let _ = writeln!(
                o,
                "  {:<width$}  {:>7}  {} ({} / {})",
                c.topic, c.messages, c.schema, c.schema_encoding, c.message_encoding
            );
        }
        for (name, m) in &self.metadata {
            let _ = writeln!(o, "metadata {name}:");
            for (k, v) in m {
                let shown = match v.lines().count() {
                    0 | 1 if v.len() <= 100 => v.clone(),
                    n => format!(
                        "{}... ({n} lines, {} bytes)",
                        v.lines()
                            .next()
                            .unwrap_or("")
                            .chars()
                            .take(60)
                            .collect::<String>(),
                        v.len()
                    ),
                };
                let _ = writeln!(o, "  {k} = {shown}");
            }
        }
        o
    }
}

/// `2026-12-13T14:05:09.123Z` from ns since the Unix epoch (civil-from-days, no time crate).
pub fn utc(ns: u64) -> String {
    let secs = ns / 1_000_000_000;
    let ms = (ns % 1_000_000_000) / 1_000_000;
    let days = i64::try_from(secs / 86_400).unwrap_or(0);
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{ms:03}Z",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    #[test]
    fn utc_formats_known_instants() {
        assert_eq!(super::utc(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(
            super::utc(1_700_000_000_123_000_000),
            "2023-11-14T22:13:20.123Z"
        );
    }
}
