//! REP-2016 type descriptions and their `RIHS01_<sha256>` hashes, computed from the `.msg`
//! definitions.
//!
//! ROS 2 (Iron and later) matches endpoints on these hashes: rmw_zenoh puts the hash in every
//! key expression, so a subscriber whose hash differs from the publisher's receives nothing and
//! says nothing. The hash is the SHA-256 of a JSON rendering of the type and every type it
//! nests (sorted by name), default values left out, with Python `json.dumps` separators
//! (`", "` and `": "`), the form `rosidl_generator_type_description` hashes.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use sha2::{Digest, Sha256};

/// Why a `.msg` definition could not be described.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TypeHashError {
    #[error("{type_name} line {line}: {reason}")]
    Syntax {
        type_name: String,
        line: usize,
        reason: String,
    },
    #[error("{type_name} uses {nested}, whose definition was not given")]
    MissingDependency { type_name: String, nested: String },
}

/// `rosidl` field type ids (type_description_interfaces/msg/FieldType).
const NESTED_TYPE: u8 = 1;
const BOUNDED_STRING: u8 = 21;
/// Added to a value type's id for `T[N]`, `T[<=N]` and `T[]`.
const ARRAY_OFFSET: u8 = 48;
const BOUNDED_SEQUENCE_OFFSET: u8 = 96;
const UNBOUNDED_SEQUENCE_OFFSET: u8 = 144;

/// A `.msg` primitive as rosidl maps it (`char` is `uint8`, `byte` is `octet`).
fn primitive_id(name: &str) -> Option<u8> {
    Some(match name {
        "int8" => 2,
        "uint8" | "char" => 3,
        "int16" => 4,
        "uint16" => 5,
        "int32" => 6,
        "uint32" => 7,
        "int64" => 8,
        "uint64" => 9,
        "float32" => 10,
        "float64" => 11,
        "bool" => 15,
        "byte" => 16,
        "string" => 17,
        "wstring" => 18,
        _ => return None,
    })
}

/// One field's type: `type_description_interfaces/msg/FieldType`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldType {
    pub type_id: u8,
    /// Array size or sequence bound; 0 when unbounded.
    pub capacity: u64,
    /// Bound of a bounded string; 0 otherwise.
    pub string_capacity: u64,
    /// `pkg/msg/Name` of a nested type; empty otherwise.
    pub nested_type_name: String,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    pub name: String,
    pub field_type: FieldType,
}

/// One type without the types it nests: `IndividualTypeDescription`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IndividualTypeDescription {
    /// `pkg/msg/Name`.
    pub type_name: String,
    pub fields: Vec<Field>,
}

/// A type and everything it nests, sorted by name: `TypeDescription`, what is hashed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypeDescription {
    pub type_description: IndividualTypeDescription,
    pub referenced_type_descriptions: Vec<IndividualTypeDescription>,
}

/// `pkg/Name` (a `.msg` reference) or `pkg/msg/Name` as `pkg/msg/Name`; a bare `Name` is in
/// `package`.
fn full_type_name(reference: &str, package: &str) -> String {
    match reference.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, "msg", name] => format!("{pkg}/msg/{name}"),
        [pkg, name] => format!("{pkg}/msg/{name}"),
        _ => format!("{package}/msg/{reference}"),
    }
}

fn is_identifier(s: &str) -> bool {
    s.chars().next().is_some_and(|c| c.is_ascii_alphabetic())
        && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

fn parse_bound(s: &str, what: &str) -> Result<u64, String> {
    s.parse::<u64>()
        .ok()
        .filter(|n| *n > 0)
        .ok_or_else(|| format!("{what} {s:?} is not a positive integer"))
}

/// The type of one `.msg` field, e.g. `float64[3]`, `string<=8[]`, `cardiotwin_msgs/Header`.
fn parse_field_type(spec: &str, package: &str) -> Result<FieldType, String> {
    let (base, offset, capacity) = match spec.find('[') {
        None => (spec, 0, 0),
        Some(open) => {
            let inner = spec[open + 1..]
                .strip_suffix(']')
                .ok_or_else(|| format!("array type {spec:?} lacks its closing ]"))?;
            let (offset, capacity) = if inner.is_empty() {
                (UNBOUNDED_SEQUENCE_OFFSET, 0)
            } else if let Some(n) = inner.strip_prefix("<=") {
                (BOUNDED_SEQUENCE_OFFSET, parse_bound(n, "sequence bound")?)
            } else {
                (ARRAY_OFFSET, parse_bound(inner, "array size")?)
            };
            (&spec[..open], offset, capacity)
        }
    };
    let (value, string_capacity) = match base.split_once("<=") {
        Some((s @ ("string" | "wstring"), n)) => (s, parse_bound(n, "string bound")?),
        Some(_) => return Err(format!("only strings take a <= bound: {spec:?}")),
        None => (base, 0),
    };
    let (type_id, nested_type_name) = match primitive_id(value) {
        // A bounded string's id is 21 (wstring 22), whatever it is nested in.
        Some(id) if string_capacity > 0 => (BOUNDED_STRING + (id - 17), String::new()),
        Some(id) => (id, String::new()),
        None if value.split('/').all(is_identifier) && value.split('/').count() <= 3 => {
            (NESTED_TYPE, full_type_name(value, package))
        }
        None => return Err(format!("unknown field type {value:?}")),
    };
    Ok(FieldType {
        type_id: type_id + offset,
        capacity,
        string_capacity,
        nested_type_name,
    })
}

impl IndividualTypeDescription {
    /// Parses a `.msg` definition: comments, blank lines and constants (`TYPE NAME=VALUE`) are
    /// not fields; a default value after a field's name is not part of its type.
    pub fn from_msg(type_name: &str, msg: &str) -> Result<Self, TypeHashError> {
        let package = type_name.split('/').next().unwrap_or_default();
        let mut fields = Vec::new();
        for (i, raw) in msg.lines().enumerate() {
            let err = |reason: String| TypeHashError::Syntax {
                type_name: type_name.to_string(),
                line: i + 1,
                reason,
            };
            let line = raw.split('#').next().unwrap_or_default().trim();
            if line.is_empty() {
                continue;
            }
            let (spec, after) = line
                .split_once(char::is_whitespace)
                .map(|(s, a)| (s, a.trim_start()))
                .ok_or_else(|| err(format!("{line:?} is not `type name`")))?;
            let name_end = after
                .find(|c: char| c.is_whitespace() || c == '=')
                .unwrap_or(after.len());
            let (name, tail) = after.split_at(name_end);
            if tail.trim_start().starts_with('=') {
                continue; // a constant, `TYPE NAME=VALUE`
            }
            if !is_identifier(name) {
                return Err(err(format!("field name {name:?} is not an identifier")));
            }
            fields.push(Field {
                name: name.to_string(),
                field_type: parse_field_type(spec, package).map_err(err)?,
            });
        }
        Ok(Self {
            type_name: full_type_name(type_name, package),
            fields,
        })
    }

    fn write_json(&self, out: &mut String) {
        // Names are identifiers and `/` (checked while parsing): nothing to escape.
        let _ = write!(
            out,
            "{{\"type_name\": \"{}\", \"fields\": [",
            self.type_name
        );
        for (i, f) in self.fields.iter().enumerate() {
            if i > 0 {
                out.push_str(", ");
            }
            let t = &f.field_type;
            let _ = write!(
                out,
                "{{\"name\": \"{}\", \"type\": {{\"type_id\": {}, \"capacity\": {}, \"string_capacity\": {}, \"nested_type_name\": \"{}\"}}}}",
                f.name, t.type_id, t.capacity, t.string_capacity, t.nested_type_name
            );
        }
        out.push_str("]}");
    }
}

impl TypeDescription {
    /// `type_name` (`pkg/msg/Name` or `pkg/Name`) with its `.msg` text, and the definitions of
    /// the types it nests as (`pkg/Name`, text) pairs, as [`crate::Message::DEPENDENCIES`]
    /// lists them. Types a dependency does not reach are left out.
    pub fn from_msg(
        type_name: &str,
        msg: &str,
        dependencies: &[(&str, &str)],
    ) -> Result<Self, TypeHashError> {
        let root = IndividualTypeDescription::from_msg(type_name, msg)?;
        let mut known = BTreeMap::new();
        for (name, text) in dependencies {
            let d = IndividualTypeDescription::from_msg(name, text)?;
            known.insert(d.type_name.clone(), d);
        }
        let mut referenced = BTreeMap::new();
        let mut queue: Vec<(String, String)> = nested_of(&root);
        while let Some((user, nested)) = queue.pop() {
            if referenced.contains_key(&nested) {
                continue;
            }
            let d = known
                .get(&nested)
                .ok_or_else(|| TypeHashError::MissingDependency {
                    type_name: user,
                    nested: nested.clone(),
                })?;
            queue.extend(nested_of(d));
            referenced.insert(nested, d.clone());
        }
        Ok(Self {
            type_description: root,
            referenced_type_descriptions: referenced.into_values().collect(),
        })
    }

    /// The JSON that is hashed (no default values, Python `json.dumps` separators).
    pub fn hashable_json(&self) -> String {
        let mut out = String::from("{\"type_description\": ");
        self.type_description.write_json(&mut out);
        out.push_str(", \"referenced_type_descriptions\": [");
        for (i, d) in self.referenced_type_descriptions.iter().enumerate() {
            if i > 0 {
                out.push_str(", ");
            }
            d.write_json(&mut out);
        }
        out.push_str("]}");
        out
    }

    /// `RIHS01_` and the lowercase hex SHA-256 of [`Self::hashable_json`].
    pub fn rihs01(&self) -> String {
        let digest = Sha256::digest(self.hashable_json().as_bytes());
        let mut s = String::from("RIHS01_");
        for b in digest {
            let _ = write!(s, "{b:02x}");
        }
        s
    }
}

/// (user, nested type) for every nested field of `d`.
fn nested_of(d: &IndividualTypeDescription) -> Vec<(String, String)> {
    d.fields
        .iter()
        .filter(|f| !f.field_type.nested_type_name.is_empty())
        .map(|f| (d.type_name.clone(), f.field_type.nested_type_name.clone()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn std_msgs_string_has_its_published_hash() {
        // The hash rosidl generates for std_msgs/msg/String, as ROS 2 Jazzy and Kilted ship it.
        let d =
            TypeDescription::from_msg("std_msgs/msg/String", "string data\n", &[]).expect("parses");
        assert_eq!(
            d.hashable_json(),
            "{\"type_description\": {\"type_name\": \"std_msgs/msg/String\", \"fields\": [{\"name\": \"data\", \"type\": {\"type_id\": 17, \"capacity\": 0, \"string_capacity\": 0, \"nested_type_name\": \"\"}}]}, \"referenced_type_descriptions\": []}"
        );
        assert_eq!(
            d.rihs01(),
            "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
    }

    #[test]
    fn field_types_follow_rosidl() {
        let t = |s| parse_field_type(s, "p").expect("a valid type");
        assert_eq!(t("float64[3]").type_id, 11 + 48);
        assert_eq!(t("float64[3]").capacity, 3);
        assert_eq!(t("uint32[]").type_id, 7 + 144);
        assert_eq!(t("uint8[<=4]").type_id, 3 + 96);
        assert_eq!(t("string<=8").type_id, 21);
        assert_eq!(t("string<=8").string_capacity, 8);
        assert_eq!(t("string<=8[]").type_id, 21 + 144);
        assert_eq!(t("char").type_id, 3);
        assert_eq!(t("Header").nested_type_name, "p/msg/Header");
        assert_eq!(t("q/Thing[]").nested_type_name, "q/msg/Thing");
        assert_eq!(t("q/Thing[]").type_id, 1 + 144);
        assert!(parse_field_type("float64[x]", "p").is_err());
        assert!(parse_field_type("float64[", "p").is_err());
        assert!(parse_field_type("uint8<=3", "p").is_err());
        assert!(parse_field_type("a/b/c/d", "p").is_err());
    }

    #[test]
    fn constants_comments_and_defaults_are_not_fields() {
        let d = IndividualTypeDescription::from_msg(
            "p/msg/T",
            "# a comment\nuint8 KIND_A=1\nstring NAME = \"x\"\nint32 count 5  # default 5\n\nfloat64[] values\n",
        )
        .expect("parses");
        let names: Vec<_> = d.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["count", "values"]);
    }

    #[test]
    fn nested_types_are_referenced_once_and_sorted() {
        let d = TypeDescription::from_msg(
            "p/msg/Top",
            "p/B b\np/A[] a\np/B again\n",
            &[
                ("p/A", "p/B inner\n"),
                ("p/B", "int8 x\n"),
                ("p/Unused", "int8 y\n"),
            ],
        )
        .expect("parses");
        let names: Vec<_> = d
            .referenced_type_descriptions
            .iter()
            .map(|t| t.type_name.as_str())
            .collect();
        assert_eq!(names, ["p/msg/A", "p/msg/B"]);
        let missing = TypeDescription::from_msg("p/msg/Top", "p/C c\n", &[]).expect_err("refused");
        assert!(missing.to_string().contains("p/msg/C"), "{missing}");
    }

    #[test]
    fn bad_lines_are_named() {
        let e = IndividualTypeDescription::from_msg("p/msg/T", "int8 ok\nfloat64\n")
            .expect_err("refused");
        assert!(e.to_string().contains("line 2"), "{e}");
        let e =
            IndividualTypeDescription::from_msg("p/msg/T", "int8 9lives\n").expect_err("refused");
        assert!(e.to_string().contains("9lives"), "{e}");
    }
}
