//! The pre-paced cell states on disk: pacing ToR-ORd 100 beats takes seconds per cell class,
//! so a tissue run (and every worker of a sweep) starts from the states paced once.

use std::path::{Path, PathBuf};

use crate::PipelineError;
use cardiotwin_solver::single_cell::PrepaceCache;

/// The file name inside the cache folder; the version changes with the cache's layout.
pub const FILE_NAME: &str = "prepace-v1.json";

/// The cache file: `given` when not empty, else `prepace-v1.json` in `$CARDIOTWIN_CACHE_DIR`,
/// `$XDG_CACHE_HOME/cardiotwin` or `~/.cache/cardiotwin`.
pub fn cache_path(given: &str) -> Result<PathBuf, PipelineError> {
    if !given.is_empty() {
        return Ok(PathBuf::from(given));
    }
    let var = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty());
    let dir = var("CARDIOTWIN_CACHE_DIR")
        .map(PathBuf::from)
        .or_else(|| var("XDG_CACHE_HOME").map(|d| PathBuf::from(d).join("cardiotwin")))
        .or_else(|| var("HOME").map(|h| PathBuf::from(h).join(".cache/cardiotwin")))
        .ok_or_else(|| PipelineError::Input {
            what: "parameter prepace_cache".into(),
            reason:
                "empty, and none of CARDIOTWIN_CACHE_DIR, XDG_CACHE_HOME, HOME is set: name a file"
                    .into(),
        })?;
    Ok(dir.join(FILE_NAME))
}

/// The cached states; a missing file is an empty cache, and so is an unreadable one (it is
/// only a cache: the states are paced again and the file rewritten), with a warning.
pub fn load(path: &Path) -> PrepaceCache {
    match std::fs::read(path) {
        Ok(bytes) => serde_json::from_slice(&bytes).unwrap_or_else(|e| {
            tracing::warn!(
                "{}: not a pre-pacing cache ({e}); pacing again",
                path.display()
            );
            PrepaceCache::default()
        }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => PrepaceCache::default(),
        Err(e) => {
            tracing::warn!("{}: {e}; pacing again", path.display());
            PrepaceCache::default()
        }
    }
}

/// Writes the cache, keeping entries another process added meanwhile; written to a temporary
/// file and renamed, so a reader never sees half a file.
pub fn save(path: &Path, cache: &PrepaceCache) -> Result<(), PipelineError> {
    let io = |e: std::io::Error| PipelineError::Input {
        what: format!("pre-pacing cache {}", path.display()),
        reason: e.to_string(),
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let mut merged = load(path);
    for e in &cache.entries {
        merged
            .entries
            .retain(|o| !(o.spec == e.spec && o.condition == e.condition && o.bcl_ms == e.bcl_ms));
        merged.entries.push(e.clone());
    }
    let json = serde_json::to_vec(&merged).map_err(|e| PipelineError::Compute(e.to_string()))?;
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    std::fs::write(&tmp, json).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;
    use cardiotwin_solver::ionic::CellCondition;
    use cardiotwin_solver::mesh::CellType;
    use cardiotwin_solver::monodomain::CellModelKind;
    use cardiotwin_solver::single_cell::CellSpec;

    #[test]
    fn a_corrupt_cache_is_empty_and_saving_merges() {
        let dir = std::env::temp_dir().join(format!("ct-prepace-{}", std::process::id()));
        let path = dir.join(FILE_NAME);
        std::fs::create_dir_all(&dir).expect("dir");
        std::fs::write(&path, b"{ not json").expect("write");
        assert!(load(&path).entries.is_empty());
        let mut a = PrepaceCache::default();
        let spec = CellSpec {
            model: CellModelKind::MitchellSchaeffer,
            cell_type: CellType::Endo,
        };
        a.get_or_pace(spec, CellCondition::Healthy, 500.0, 2, 0.05)
            .expect("paces");
        save(&path, &a).expect("saves");
        let mut b = PrepaceCache::default();
        b.get_or_pace(spec, CellCondition::Healthy, 600.0, 2, 0.05)
            .expect("paces");
        save(&path, &b).expect("saves");
        let both = load(&path);
        assert_eq!(
            both.entries.len(),
            2,
            "the second save kept the first entry"
        );
        assert!(both.get(spec, CellCondition::Healthy, 500.0).is_some());
        std::fs::remove_dir_all(&dir).ok();
    }
}
