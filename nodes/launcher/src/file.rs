//! The launch file: its schema, parsing with line and column in every error, and validation.
//!
//! A launch file is parsed twice: once into toml's spanned document tree, which knows where
//! every key and value sits in the text, and once through serde into the typed schema. The
//! typed pass gives good messages ("unknown variant", "missing field") and a byte span; the
//! tree turns that span back into the field's path (`node[2].role`), which toml 0.9 does not
//! expose. Validation afterwards looks fields up in the same tree to report lines too.

use std::collections::HashMap;
use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize};
use toml::de::{DeTable, DeValue};

use crate::error::{InvalidLaunchFile, LaunchError, Problem, ProblemKind};

/// Longest session or node name: names end up in iceoryx2 service names and Zenoh keys
/// (`cardiotwin/<session>/<topic>`), both of which have length limits.
pub const MAX_NAME_LEN: usize = 64;

/// Longest accepted `shutdown_grace_s`: a launcher that waits longer than this for a node to
/// stop looks hung to the person at the terminal.
pub const MAX_GRACE_S: f64 = 600.0;

/// Which bus the session's nodes talk over.
///
/// `inproc` exists in the runtime for unit tests, but it cannot join separate processes, so a
/// launch file that names it is refused with that reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    /// Zero-copy shared memory on one host; needs no server. The default.
    #[default]
    Iceoryx2,
    /// Between hosts; needs a `[zenoh]` table.
    Zenoh,
}

impl<'de> Deserialize<'de> for Transport {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        match s.as_str() {
            "iceoryx2" => Ok(Transport::Iceoryx2),
            "zenoh" => Ok(Transport::Zenoh),
            "inproc" => Err(D::Error::custom(
                "transport \"inproc\" is the in-process bus for unit tests and cannot join \
                 separate processes; use \"iceoryx2\" (one host) or \"zenoh\" (between hosts)",
            )),
            other => Err(D::Error::unknown_variant(other, &["iceoryx2", "zenoh"])),
        }
    }
}

impl fmt::Display for Transport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Zenoh => "zenoh",
        })
    }
}

/// `[session]`: what the whole session shares.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionSpec {
    /// `[a-z0-9_-]+`, at most [`MAX_NAME_LEN`]; the `<session>` in every topic key.
    pub name: String,
    /// Defaults to iceoryx2, the embedded one-host bus that needs no server.
    #[serde(default)]
    pub transport: Transport,
    /// Seconds between SIGTERM and SIGKILL when the session stops; default 5.
    #[serde(default = "default_grace")]
    pub shutdown_grace_s: f64,
    /// Optional wall-clock limit for the whole session, so a CI run can never hang on a node
    /// that never finishes; the session then ends as `TimedOut`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timeout_s: Option<f64>,
}

fn default_grace() -> f64 {
    5.0
}

/// `[zenoh].mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    /// The default.
    #[default]
    Peer,
    Router,
    Client,
}

/// `[zenoh]`: how nodes open their Zenoh sessions; required when `transport = "zenoh"`.
///
/// Endpoints are explicit on purpose: Zenoh's own defaults listen on every interface and scout
/// by multicast, which the runtime turns off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSpec {
    #[serde(default)]
    pub mode: ZenohMode,
    /// Endpoints every node listens on unless it overrides `zenoh_listen`.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Endpoints every node connects to unless it overrides `zenoh_connect`.
    #[serde(default)]
    pub connect: Vec<String>,
    /// A Zenoh JSON5 config file, relative to the launch file; see
    /// [`LaunchFile::zenoh_config_path`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config_file: Option<PathBuf>,
    /// Gossip scouting; `None` leaves Zenoh's default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gossip: Option<bool>,
}

/// `[record]`: record the session to an MCAP bag.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordSpec {
    /// Where to write the bag, as given (relative paths are relative to the working
    /// directory, like any path on a command line).
    pub bag: PathBuf,
    /// Record every n-th Vm frame; default 1 (all of them).
    #[serde(default = "default_stride")]
    pub vm_stride: u32,
}

fn default_stride() -> u32 {
    1
}

/// `[[node]].role`: what the node's exit means to the session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Finite work: the session is done when every task has exited 0.
    Task,
    /// Runs until the session ends; exiting on its own before then fails the session. The
    /// default, since most nodes serve a stream.
    #[default]
    Service,
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Role::Task => "task",
            Role::Service => "service",
        })
    }
}

/// One `[[node]]`: one OS process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec {
    /// Unique within the file, `[a-z0-9_-]+`; prefixes the node's log lines.
    pub name: String,
    /// Which node implementation runs (checked by [`LaunchFile::check_kinds`]).
    pub kind: String,
    #[serde(default)]
    pub role: Role,
    /// Overrides `[zenoh].listen` for this node.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zenoh_listen: Option<Vec<String>>,
    /// Overrides `[zenoh].connect` for this node.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zenoh_connect: Option<Vec<String>>,
    /// Free-form parameters handed to the node; the node validates them.
    #[serde(default)]
    pub params: toml::Table,
}

/// The typed top level as serde sees it; [`LaunchFile`] adds where it came from.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    session: SessionSpec,
    #[serde(default)]
    zenoh: Option<ZenohSpec>,
    #[serde(default)]
    record: Option<RecordSpec>,
    #[serde(default)]
    node: Vec<NodeSpec>,
}

/// A parsed and validated launch file.
///
/// Only [`LaunchFile::from_str`] and [`LaunchFile::from_path`] make one, so holding one means
/// the file was checked; it keeps its path, text and the location of every field so that later
/// checks ([`LaunchFile::check_kinds`]) can still name the line.
#[derive(Debug, Clone, Serialize)]
pub struct LaunchFile {
    pub session: SessionSpec,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub zenoh: Option<ZenohSpec>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub record: Option<RecordSpec>,
    #[serde(rename = "node")]
    pub nodes: Vec<NodeSpec>,
    #[serde(skip)]
    path: PathBuf,
    #[serde(skip)]
    text: String,
    #[serde(skip)]
    locations: Locations,
}

impl LaunchFile {
    /// Parses and validates launch-file `text`; `path` names the file in error messages and
    /// anchors `zenoh.config_file`.
    ///
    /// Every error is an [`LaunchError::Invalid`] whose lines read
    /// `path:line:col: field: message`. Node kinds are not checked here because only the
    /// caller knows which kinds exist: call [`LaunchFile::check_kinds`] (or use
    /// [`LaunchFile::load`]). The one check that touches the file system is that
    /// `zenoh.config_file`, when given, exists relative to `path`.
    #[allow(clippy::should_implement_trait)] // takes a path as well, so it is not FromStr
    pub fn from_str(text: &str, path: impl AsRef<Path>) -> Result<Self, LaunchError> {
        let path = path.as_ref();
        let fail = |problems: Vec<Problem>| {
            LaunchError::Invalid(InvalidLaunchFile {
                file: path.to_path_buf(),
                problems,
            })
        };

        let tree = DeTable::parse(text)
            .map_err(|e| fail(vec![toml_problem(text, None, ProblemKind::Syntax, &e)]))?;
        let mut locations = Locations::default();
        locations.collect_table(tree.get_ref(), &mut String::new(), 0);

        let raw: RawFile = toml::from_str(text).map_err(|e| {
            fail(vec![toml_problem(
                text,
                Some(&locations),
                ProblemKind::Schema,
                &e,
            )])
        })?;

        let file = LaunchFile {
            session: raw.session,
            zenoh: raw.zenoh,
            record: raw.record,
            nodes: raw.node,
            path: path.to_path_buf(),
            text: text.to_owned(),
            locations,
        };
        let problems = file.validate();
        if problems.is_empty() {
            Ok(file)
        } else {
            Err(fail(problems))
        }
    }

    /// Reads, parses and validates the launch file at `path`.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Self, LaunchError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| LaunchError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_str(&text, path)
    }

    /// [`LaunchFile::from_path`] then [`LaunchFile::check_kinds`]: what `cardiotwin launch`
    /// does before starting anything.
    pub fn load(path: impl AsRef<Path>, known_kinds: &[&str]) -> Result<Self, LaunchError> {
        let file = Self::from_path(path)?;
        file.check_kinds(known_kinds)?;
        Ok(file)
    }

    /// Refuses nodes whose `kind` is not in `known_kinds`, naming each one with its line, so
    /// a typo fails before any process starts rather than as a node that exits at once.
    pub fn check_kinds(&self, known_kinds: &[&str]) -> Result<(), LaunchError> {
        let problems: Vec<Problem> = self
            .nodes
            .iter()
            .enumerate()
            .filter(|(_, n)| !known_kinds.contains(&n.kind.as_str()))
            .map(|(i, n)| {
                let known = if known_kinds.is_empty() {
                    "none".to_owned()
                } else {
                    known_kinds.join(", ")
                };
                self.problem(
                    format!("node[{i}].kind"),
                    format!(
                        "node \"{}\": unknown node kind \"{}\" (known kinds: {known})",
                        n.name, n.kind
                    ),
                )
            })
            .collect();
        if problems.is_empty() {
            Ok(())
        } else {
            Err(LaunchError::Invalid(InvalidLaunchFile {
                file: self.path.clone(),
                problems,
            }))
        }
    }

    /// The path the file was loaded from (as given).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file's text as read, for recording it into a bag's session metadata.
    pub fn text(&self) -> &str {
        &self.text
    }

    /// The node called `name`.
    pub fn node(&self, name: &str) -> Option<&NodeSpec> {
        self.nodes.iter().find(|n| n.name == name)
    }

    /// `[zenoh].config_file` resolved against the launch file's folder, so a launch file
    /// works from any working directory.
    pub fn zenoh_config_path(&self) -> Option<PathBuf> {
        let rel = self.zenoh.as_ref()?.config_file.as_ref()?;
        Some(resolve(&self.path, rel))
    }

    /// The endpoints `node` listens on: its own `zenoh_listen`, else `[zenoh].listen`, else
    /// none.
    pub fn zenoh_listen_for<'a>(&'a self, node: &'a NodeSpec) -> &'a [String] {
        match (&node.zenoh_listen, &self.zenoh) {
            (Some(own), _) => own,
            (None, Some(z)) => &z.listen,
            (None, None) => &[],
        }
    }

    /// The endpoints `node` connects to: its own `zenoh_connect`, else `[zenoh].connect`,
    /// else none.
    pub fn zenoh_connect_for<'a>(&'a self, node: &'a NodeSpec) -> &'a [String] {
        match (&node.zenoh_connect, &self.zenoh) {
            (Some(own), _) => own,
            (None, Some(z)) => &z.connect,
            (None, None) => &[],
        }
    }

    /// A validation problem at `field`, located by the parse tree.
    fn problem(&self, field: String, message: String) -> Problem {
        let (line, column) = match self.locations.value_start(&field) {
            Some(offset) => {
                let (l, c) = line_col(&self.text, offset);
                (Some(l), Some(c))
            }
            None => (None, None),
        };
        Problem {
            kind: ProblemKind::Invalid,
            line,
            column,
            field,
            message,
        }
    }

    /// Every check that needs no outside knowledge; returns all problems, not just the first,
    /// so one edit can fix them all.
    fn validate(&self) -> Vec<Problem> {
        let mut out = Vec::new();
        let s = &self.session;
        if let Err(why) = check_name(&s.name) {
            out.push(self.problem("session.name".into(), format!("session name {why}")));
        }
        if !(s.shutdown_grace_s.is_finite()
            && s.shutdown_grace_s > 0.0
            && s.shutdown_grace_s <= MAX_GRACE_S)
        {
            out.push(self.problem(
                "session.shutdown_grace_s".into(),
                format!(
                    "must be a number of seconds above 0 and at most {MAX_GRACE_S}, got {}",
                    s.shutdown_grace_s
                ),
            ));
        }
        if let Some(t) = s.timeout_s
            && !(t.is_finite() && t > 0.0)
        {
            out.push(self.problem(
                "session.timeout_s".into(),
                format!("must be a number of seconds above 0, got {t}"),
            ));
        }

        self.validate_zenoh(&mut out);

        if let Some(r) = &self.record {
            if r.bag.as_os_str().is_empty() {
                out.push(self.problem("record.bag".into(), "must not be empty".into()));
            }
            if r.vm_stride == 0 {
                out.push(self.problem(
                    "record.vm_stride".into(),
                    "must be at least 1 (record every n-th Vm frame)".into(),
                ));
            }
        }

        if self.nodes.is_empty() {
            out.push(Problem {
                kind: ProblemKind::Invalid,
                line: None,
                column: None,
                field: "node".into(),
                message: "no [[node]] tables: a session needs at least one node".into(),
            });
            return out;
        }
        let mut first_seen: HashMap<&str, usize> = HashMap::new();
        for (i, n) in self.nodes.iter().enumerate() {
            if let Err(why) = check_name(&n.name) {
                out.push(self.problem(format!("node[{i}].name"), format!("node name {why}")));
            }
            if let Err(why) = check_name(&n.kind) {
                out.push(self.problem(
                    format!("node[{i}].kind"),
                    format!("node \"{}\": kind {why}", n.name),
                ));
            }
            if let Some(&first) = first_seen.get(n.name.as_str()) {
                let at = self
                    .locations
                    .value_start(&format!("node[{first}].name"))
                    .map(|o| format!(" at line {}", line_col(&self.text, o).0))
                    .unwrap_or_default();
                out.push(self.problem(
                    format!("node[{i}].name"),
                    format!(
                        "duplicate node name \"{}\": already used by node[{first}]{at}",
                        n.name
                    ),
                ));
            } else {
                first_seen.insert(&n.name, i);
            }
        }
        if !self.nodes.iter().any(|n| n.role == Role::Task) {
            out.push(
                self.problem(
                    "node[0].role".into(),
                    "no node has role = \"task\", so the session would never finish: mark the \
                 nodes that do finite work as tasks"
                        .into(),
                ),
            );
        }
        out
    }

    fn validate_zenoh(&self, out: &mut Vec<Problem>) {
        let zenoh = match (&self.zenoh, self.session.transport) {
            (None, Transport::Zenoh) => {
                out.push(self.problem(
                    "session.transport".into(),
                    "transport = \"zenoh\" needs a [zenoh] table (mode, listen, connect)".into(),
                ));
                return;
            }
            (None, Transport::Iceoryx2) => return,
            (Some(z), _) => z,
        };
        for (list, field) in [
            (&zenoh.listen, "zenoh.listen"),
            (&zenoh.connect, "zenoh.connect"),
        ] {
            for (j, e) in list.iter().enumerate() {
                if let Err(why) = check_endpoint(e) {
                    out.push(self.problem(format!("{field}[{j}]"), why));
                }
            }
        }
        for (i, n) in self.nodes.iter().enumerate() {
            for (list, field) in [
                (&n.zenoh_listen, "zenoh_listen"),
                (&n.zenoh_connect, "zenoh_connect"),
            ] {
                for (j, e) in list.iter().flatten().enumerate() {
                    if let Err(why) = check_endpoint(e) {
                        out.push(self.problem(
                            format!("node[{i}].{field}[{j}]"),
                            format!("node \"{}\": {why}", n.name),
                        ));
                    }
                }
            }
            if self.session.transport == Transport::Zenoh
                && zenoh.mode == ZenohMode::Client
                && self.zenoh_connect_for(n).is_empty()
            {
                out.push(self.problem(
                    format!("node[{i}].name"),
                    format!(
                        "node \"{}\": Zenoh client mode needs an endpoint to connect to \
                         ([zenoh].connect or the node's zenoh_connect)",
                        n.name
                    ),
                ));
            }
        }
        if let Some(rel) = &zenoh.config_file {
            let full = resolve(&self.path, rel);
            if !full.is_file() {
                out.push(self.problem(
                    "zenoh.config_file".into(),
                    format!(
                        "no such file: {} (relative paths are relative to the launch file)",
                        full.display()
                    ),
                ));
            }
        }
    }
}

/// `rel` against the folder holding `launch` (absolute paths stay as they are).
fn resolve(launch: &Path, rel: &Path) -> PathBuf {
    match launch.parent() {
        Some(dir) => dir.join(rel),
        None => rel.to_path_buf(),
    }
}

/// Names become parts of topic keys and shared-memory service names, so keep them to a
/// character set every transport and file system accepts.
fn check_name(name: &str) -> Result<(), String> {
    if name.is_empty() {
        return Err("must not be empty".into());
    }
    if name.len() > MAX_NAME_LEN {
        return Err(format!(
            "\"{name}\" is longer than {MAX_NAME_LEN} characters"
        ));
    }
    if let Some(bad) = name
        .chars()
        .find(|c| !(c.is_ascii_lowercase() || c.is_ascii_digit() || *c == '_' || *c == '-'))
    {
        return Err(format!(
            "\"{name}\" has {bad:?}; use only a-z, 0-9, '_' and '-'"
        ));
    }
    Ok(())
}

/// Zenoh's endpoint shape, `<protocol>/<address>`; catching a bare `127.0.0.1:7447` here
/// beats a node failing to open its session after the others started.
fn check_endpoint(e: &str) -> Result<(), String> {
    const PROTOCOLS: &[&str] = &[
        "tcp",
        "udp",
        "tls",
        "quic",
        "ws",
        "unixsock-stream",
        "unixpipe",
        "serial",
        "vsock",
    ];
    match e.split_once('/') {
        Some((proto, addr)) if PROTOCOLS.contains(&proto) && !addr.is_empty() => Ok(()),
        Some((proto, _)) if !PROTOCOLS.contains(&proto) => Err(format!(
            "endpoint \"{e}\": unknown protocol \"{proto}\" (expected one of {})",
            PROTOCOLS.join(", ")
        )),
        _ => Err(format!(
            "endpoint \"{e}\" is not of the form <protocol>/<address>, e.g. \"tcp/127.0.0.1:7447\""
        )),
    }
}

/// A problem from toml's parser or deserializer, located by its span.
fn toml_problem(
    text: &str,
    locations: Option<&Locations>,
    kind: ProblemKind,
    e: &toml::de::Error,
) -> Problem {
    let span = e.span();
    let (line, column) = match &span {
        Some(r) => {
            let (l, c) = line_col(text, r.start);
            (Some(l), Some(c))
        }
        None => (None, None),
    };
    let field = match (locations, span) {
        (Some(locs), Some(r)) => locs.path_at(&r).unwrap_or_default(),
        _ => String::new(),
    };
    Problem {
        kind,
        line,
        column,
        field,
        // serde quotes names with backticks; people and the rest of our messages use quotes.
        message: e.message().trim().replace('`', "\""),
    }
}

/// 1-based line and column (in characters) of byte `offset` in `text`.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let mut offset = offset.min(text.len());
    while !text.is_char_boundary(offset) {
        offset -= 1;
    }
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = text[line_start..offset].chars().count() + 1;
    (line, column)
}

/// Where every key and value of the file sits, by dotted path (`node[1].params.beats`).
#[derive(Debug, Clone, Default)]
struct Locations {
    entries: Vec<Located>,
}

#[derive(Debug, Clone)]
struct Located {
    path: String,
    depth: usize,
    key: Option<Range<usize>>,
    value: Range<usize>,
}

impl Locations {
    fn collect_table(&mut self, table: &DeTable<'_>, prefix: &mut String, depth: usize) {
        for (k, v) in table.iter() {
            let len = prefix.len();
            if !prefix.is_empty() {
                prefix.push('.');
            }
            prefix.push_str(k.get_ref());
            self.entries.push(Located {
                path: prefix.clone(),
                depth: depth + 1,
                key: Some(k.span()),
                value: v.span(),
            });
            self.collect_value(v.get_ref(), prefix, depth + 1);
            prefix.truncate(len);
        }
    }

    fn collect_value(&mut self, value: &DeValue<'_>, prefix: &mut String, depth: usize) {
        match value {
            DeValue::Table(t) => self.collect_table(t, prefix, depth),
            DeValue::Array(items) => {
                for (i, item) in items.iter().enumerate() {
                    let len = prefix.len();
                    prefix.push_str(&format!("[{i}]"));
                    self.entries.push(Located {
                        path: prefix.clone(),
                        depth: depth + 1,
                        key: None,
                        value: item.span(),
                    });
                    self.collect_value(item.get_ref(), prefix, depth + 1);
                    prefix.truncate(len);
                }
            }
            _ => {}
        }
    }

    /// The deepest field whose key or value covers `span`: for an unknown field the span is
    /// the key itself, for a bad value the value, for a missing field the table's header.
    fn path_at(&self, span: &Range<usize>) -> Option<String> {
        if span.is_empty() {
            return None;
        }
        let covers = |r: &Range<usize>| r.start <= span.start && span.end <= r.end;
        self.entries
            .iter()
            .filter(|e| covers(&e.value) || e.key.as_ref().is_some_and(covers))
            .max_by_key(|e| e.depth)
            .map(|e| e.path.clone())
    }

    /// Byte offset of the value at `path` (for a table, its header). A field left out (a
    /// defaulted `role`) has no place of its own, so the nearest enclosing one that exists is
    /// used: `node[0].role` falls back to the `[[node]]` header of `node[0]`.
    fn value_start(&self, path: &str) -> Option<usize> {
        let mut path = path;
        loop {
            if let Some(e) = self.entries.iter().find(|e| e.path == path) {
                return Some(e.value.start);
            }
            let cut = path.rfind(['.', '['])?;
            path = &path[..cut];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_col_counts_characters_from_one() {
        let text = "ab\nc\u{e9}d\n";
        assert_eq!(line_col(text, 0), (1, 1));
        assert_eq!(line_col(text, 3), (2, 1));
        // 'é' is two bytes: 'd' is at byte 6 but column 3.
        assert_eq!(line_col(text, 6), (2, 3));
        assert_eq!(line_col(text, 999), (3, 1));
    }

    #[test]
    fn names_and_endpoints() {
        assert!(check_name("ecg_12-a").is_ok());
        assert!(check_name("").is_err());
        assert!(check_name("Ecg").is_err());
        assert!(check_name("a.b").is_err());
        assert!(check_name(&"a".repeat(MAX_NAME_LEN + 1)).is_err());
        assert!(check_endpoint("tcp/127.0.0.1:7447").is_ok());
        assert!(check_endpoint("127.0.0.1:7447").is_err());
        assert!(check_endpoint("tcp/").is_err());
        assert!(check_endpoint("http/x").is_err());
    }
}
