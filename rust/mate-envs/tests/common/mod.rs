//! Shared helpers for the golden-trajectory replay tests. The fixtures live in `tests/golden/`
//! (gzip-compressed JSON; schema in `tests/golden/README.md`).
#![allow(dead_code)]

use flate2::read::GzDecoder;
use serde_json::Value;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The golden folder: `$MATE_GOLDEN_DIR` if set, else the repository's `tests/golden`. Missing
/// fixtures are a test failure, never a silent pass.
pub fn golden_dir() -> PathBuf {
    if let Ok(d) = std::env::var("MATE_GOLDEN_DIR") {
        return PathBuf::from(d);
    }
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden")
}

/// The text of fixture `name` (e.g. `"lbf-8x8-2p-2f.json"`) in `dir`: `name.gz` (the form kept in
/// the repository) or, for an override folder of plain files, `name` itself.
pub fn read_fixture(dir: &Path, name: &str) -> Result<String, String> {
    let gz = dir.join(format!("{name}.gz"));
    if gz.is_file() {
        let file = std::fs::File::open(&gz).map_err(|e| format!("{}: {e}", gz.display()))?;
        let mut text = String::new();
        GzDecoder::new(file).read_to_string(&mut text).map_err(|e| format!("{} is not valid gzip-compressed text: {e}", gz.display()))?;
        return Ok(text);
    }
    let plain = dir.join(name);
    std::fs::read_to_string(&plain)
        .map_err(|e| format!("golden fixture {} (or {}) is missing or unreadable ({e})", gz.display(), plain.display()))
}

/// Load one golden file by name (e.g. `"lbf-8x8-2p-2f.json"`), panicking with a clear message if
/// it is missing.
pub fn load(name: &str) -> Value {
    let dir = golden_dir();
    let text = read_fixture(&dir, name).unwrap_or_else(|e| panic!("{e}; set MATE_GOLDEN_DIR to override the folder"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("golden fixture {name} in {} is not valid JSON: {e}", dir.display()))
}

/// Every golden file whose name starts with `prefix` (e.g. `"rware-"`), as `*.json` names
/// (whether stored compressed or not), sorted and without duplicates. Panics if none.
pub fn files_with_prefix(prefix: &str) -> Vec<String> {
    let dir = golden_dir();
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("golden folder {} is missing ({e}); set MATE_GOLDEN_DIR", dir.display()))
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter_map(|n| n.strip_suffix(".gz").map(str::to_string).or(Some(n)))
        .filter(|n| n.starts_with(prefix) && n.ends_with(".json"))
        .collect();
    names.sort();
    names.dedup();
    assert!(!names.is_empty(), "no golden files starting with {prefix:?} in {}", dir.display());
    names
}

/// Recorded observations as `n_agents` vectors of f32 (exact: the file stores f64 reprs of f32).
pub fn obs_of(v: &Value) -> Vec<Vec<f32>> {
    v.as_array()
        .expect("obs must be a list")
        .iter()
        .map(|row| row.as_array().expect("obs row").iter().map(|x| x.as_f64().expect("number") as f32).collect())
        .collect()
}

/// Recorded per-agent f64 values (rewards).
pub fn f64s(v: &Value) -> Vec<f64> {
    v.as_array().expect("list").iter().map(|x| x.as_f64().expect("number")).collect()
}

/// Recorded bools (dones).
pub fn bools(v: &Value) -> Vec<bool> {
    v.as_array().expect("list").iter().map(|x| x.as_bool().expect("bool")).collect()
}

/// Recorded actions.
pub fn actions(v: &Value) -> Vec<u32> {
    v.as_array().expect("list").iter().map(|x| x.as_u64().expect("action") as u32).collect()
}

/// Bit-exact comparison of one agent's observation (the first `ours.len()` recorded values;
/// any recorded values beyond that must be 0). Returns a description of the first mismatch.
pub fn compare_obs(ours: &[f32], recorded: &[f32]) -> Result<(), String> {
    if recorded.len() < ours.len() {
        return Err(format!("recorded obs has {} values, ours {}", recorded.len(), ours.len()));
    }
    for (i, (a, b)) in ours.iter().zip(recorded).enumerate() {
        if a.to_bits() != b.to_bits() {
            return Err(format!("obs[{i}]: ours {a:?}, recorded {b:?}"));
        }
    }
    for (i, b) in recorded.iter().enumerate().skip(ours.len()) {
        if *b != 0.0 {
            return Err(format!("recorded obs[{i}] = {b} beyond our length is not the constant 0"));
        }
    }
    Ok(())
}

/// Structural JSON equality where numbers compare by value as f64 (so `1` equals `1.0`, but
/// `-0.0` differs from `0.0`) and objects compare on the keys of `recorded` only.
pub fn json_matches(ours: &Value, recorded: &Value, path: &str) -> Result<(), String> {
    match (ours, recorded) {
        (Value::Number(a), Value::Number(b)) => {
            let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
            if a.to_bits() == b.to_bits() {
                Ok(())
            } else {
                Err(format!("{path}: ours {a:?}, recorded {b:?}"))
            }
        }
        (Value::Array(a), Value::Array(b)) => {
            if a.len() != b.len() {
                return Err(format!("{path}: ours has {} entries, recorded {}", a.len(), b.len()));
            }
            for (i, (x, y)) in a.iter().zip(b).enumerate() {
                json_matches(x, y, &format!("{path}[{i}]"))?;
            }
            Ok(())
        }
        (Value::Object(a), Value::Object(b)) => {
            for (k, y) in b {
                let x = a.get(k).ok_or_else(|| format!("{path}.{k}: missing in ours"))?;
                json_matches(x, y, &format!("{path}.{k}"))?;
            }
            Ok(())
        }
        (a, b) if a == b => Ok(()),
        (a, b) => Err(format!("{path}: ours {a}, recorded {b}")),
    }
}
