//! The rosbag2 layout: a folder `<name>/` with `<name>_0.mcap` and a `metadata.yaml` in
//! rosbag2's format, version 8 (Jazzy's; QoS profiles as a YAML string, numeric enums), which
//! `ros2 bag info` and Python `rosbags` open.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::bag::ChannelStats;
use crate::error::BagError;

/// rosbag2 metadata version written.
pub const METADATA_VERSION: u32 = 8;

/// The folder and MCAP file of a rosbag2 bag named by `path` (a trailing `.mcap` is dropped).
pub fn layout(path: &Path) -> (PathBuf, PathBuf) {
    let dir = if path.extension().is_some_and(|e| e == "mcap") {
        path.with_extension("")
    } else {
        path.to_path_buf()
    };
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "bag".into());
    let file = dir.join(format!("{name}_0.mcap"));
    (dir, file)
}

/// A YAML double-quoted scalar: safe for any text (newlines, colons, quotes).
fn quoted(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            c if c.is_control() => {
                let _ = write!(out, "\\u{:04x}", u32::from(c));
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// metadata.yaml for one MCAP file of `channels`, messages between `start_ns` and `end_ns`.
pub fn metadata_yaml(
    file_name: &str,
    channels: &[ChannelStats],
    start_ns: Option<u64>,
    end_ns: Option<u64>,
) -> String {
    let count: u64 = channels.iter().map(|c| c.messages).sum();
    let start = start_ns.unwrap_or(0);
    let duration = end_ns.unwrap_or(start).saturating_sub(start);
    let mut y = String::new();
    let _ = writeln!(y, "rosbag2_bagfile_information:");
    let _ = writeln!(y, "  version: {METADATA_VERSION}");
    let _ = writeln!(y, "  storage_identifier: mcap");
    let _ = writeln!(y, "  duration:\n    nanoseconds: {duration}");
    let _ = writeln!(y, "  starting_time:\n    nanoseconds_since_epoch: {start}");
    let _ = writeln!(y, "  message_count: {count}");
    let _ = writeln!(y, "  topics_with_message_count:");
    for c in channels {
        let _ = writeln!(y, "    - topic_metadata:");
        let _ = writeln!(y, "        name: {}", quoted(&c.topic));
        let _ = writeln!(y, "        type: {}", quoted(&c.type_name));
        let _ = writeln!(y, "        serialization_format: cdr");
        let _ = writeln!(
            y,
            "        offered_qos_profiles: {}",
            quoted(&c.offered_qos)
        );
        let _ = writeln!(y, "        type_description_hash: \"\"");
        let _ = writeln!(y, "      message_count: {}", c.messages);
    }
    if channels.is_empty() {
        y.truncate(y.len() - 1);
        y.push_str(" []\n");
    }
    let _ = writeln!(y, "  compression_format: \"\"");
    let _ = writeln!(y, "  compression_mode: \"\"");
    let _ = writeln!(y, "  relative_file_paths:\n    - {}", quoted(file_name));
    let _ = writeln!(y, "  files:");
    let _ = writeln!(y, "    - path: {}", quoted(file_name));
    let _ = writeln!(
        y,
        "      starting_time:\n        nanoseconds_since_epoch: {start}"
    );
    let _ = writeln!(y, "      duration:\n        nanoseconds: {duration}");
    let _ = writeln!(y, "      message_count: {count}");
    let _ = writeln!(y, "  custom_data: ~");
    let _ = writeln!(y, "  ros_distro: \"\"");
    y
}

/// Writes `metadata.yaml` into `dir`.
pub fn write_metadata(
    dir: &Path,
    file_name: &str,
    channels: &[ChannelStats],
    start_ns: Option<u64>,
    end_ns: Option<u64>,
) -> Result<PathBuf, BagError> {
    let path = dir.join("metadata.yaml");
    std::fs::write(&path, metadata_yaml(file_name, channels, start_ns, end_ns))
        .map_err(|e| BagError::io(&path, "writing rosbag2 metadata", e))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_names_folder_and_file() {
        let (d, f) = layout(Path::new("bags/demo.mcap"));
        assert_eq!(d, Path::new("bags/demo"));
        assert_eq!(f, Path::new("bags/demo/demo_0.mcap"));
        let (d, f) = layout(Path::new("bags/run"));
        assert_eq!(d, Path::new("bags/run"));
        assert_eq!(f, Path::new("bags/run/run_0.mcap"));
    }

    #[test]
    fn metadata_counts_every_topic() {
        let c = vec![ChannelStats {
            topic: "/cardiotwin/ecg".into(),
            type_name: "cardiotwin_msgs/msg/EcgBlock".into(),
            offered_qos: cardiotwin_msgs::topics::offered_qos_yaml(cardiotwin_msgs::Qos {
                latched: false,
                lossless: true,
                large: false,
            }),
            messages: 7,
        }];
        let y = metadata_yaml("x_0.mcap", &c, Some(100), Some(350));
        assert!(y.contains("message_count: 7"), "{y}");
        assert!(y.contains("nanoseconds: 250"), "{y}");
        assert!(y.contains("name: \"/cardiotwin/ecg\""), "{y}");
        assert!(y.contains("offered_qos_profiles: \"- history: 1\\n"), "{y}");
    }
}
