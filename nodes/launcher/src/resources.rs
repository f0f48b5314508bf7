//! What a node process uses, sampled from /proc while it runs, and whether it grows: the
//! soak test's measure of a long session.

use serde::Serialize;

/// A node's RSS (KiB) and open file descriptors, from /proc.
pub fn sample(pid: i32) -> Option<(u64, u64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as u64;
    Some((rss, fds))
}

/// One node's life in one session, as sampled.
#[derive(Debug, Clone, Serialize)]
pub struct NodeTrend {
    pub session: u32,
    pub node: String,
    pub pid: i32,
    pub samples: usize,
    /// RSS once the node has warmed up (a quarter into its sampled life), and at the end.
    pub rss_settled_kib: u64,
    pub rss_last_kib: u64,
    pub rss_max_kib: u64,
    pub fds_settled: u64,
    pub fds_last: u64,
    /// Why this node counts as growing, if it does.
    pub growth: Option<String>,
}

/// A node's trend over its samples (RSS KiB, file descriptors) in one session.
pub fn trend(session: u32, node: &str, pid: i32, s: &[(u64, u64)]) -> NodeTrend {
    let settled = s[s.len() / 4];
    let last = s[s.len() - 1];
    let rss_max = s.iter().map(|x| x.0).max().unwrap_or(0);
    // Growth: more than 10% and 8 MiB of resident memory, or 4 file descriptors, over the
    // settled level; a short life (fewer than 8 samples) shows nothing either way.
    let growth = if s.len() < 8 {
        None
    } else if last.0 > settled.0 + settled.0 / 10 && last.0 > settled.0 + 8 * 1024 {
        Some(format!("RSS {} KiB -> {} KiB", settled.0, last.0))
    } else if last.1 > settled.1 + 4 {
        Some(format!("file descriptors {} -> {}", settled.1, last.1))
    } else {
        None
    };
    NodeTrend {
        session,
        node: node.to_string(),
        pid,
        samples: s.len(),
        rss_settled_kib: settled.0,
        rss_last_kib: last.0,
        rss_max_kib: rss_max,
        fds_settled: settled.1,
        fds_last: last.1,
        growth,
    }
}
