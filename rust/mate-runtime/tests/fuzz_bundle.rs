//! A bounded-time fuzz target for bundle folders, run by `cargo test` (and so in CI): random
//! edits of the manifest (byte flips, truncations, fields removed or given other JSON values),
//! of the model files (byte flips, truncations, a file replaced by a folder, an empty file,
//! a link to a device) and, for bundles rewritten as format version 2, of `SHA256SUMS` (byte
//! flips, truncations, lines dropped, repeated or swapped), then `Bundle::open`, `Team::load_with` on both backends and a few steps of
//! acting. Every outcome must be a typed error or a team that runs: never a panic, a hang or an
//! allocation failure. Seeded, so a failure names a case that replays.

use mate_runtime::{ActionSelection, Backend, Bundle, Team};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Wall-clock budget of the whole target (it stops early at `CASES`).
const BUDGET: Duration = Duration::from_secs(20);
const CASES: u64 = 1500;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tiny_bundle").join(name)
}

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        // xorshift64*
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn random_json(rng: &mut Rng) -> Value {
    match rng.below(9) {
        0 => Value::Null,
        1 => Value::Bool(rng.below(2) == 0),
        2 => (rng.next() as i64).into(),
        3 => [0, 1, 2, -1, 1 << 40, i64::MAX][rng.below(6)].into(),
        4 => [0.5, -1e300, 1e-7, f64::MAX][rng.below(4)].into(),
        5 => ["", "batch", "none", "mix-mate", "../x", "policy_0.onnx", "ppo"][rng.below(7)].into(),
        6 => Value::Array(vec![]),
        7 => serde_json::json!({"name": "obs", "shape": ["batch", 14], "dtype": "float32"}),
        _ => Value::Object(Default::default()),
    }
}

/// Some value of the tree, chosen uniformly along a random path.
fn random_slot<'a>(v: &'a mut Value, rng: &mut Rng) -> &'a mut Value {
    let depth = rng.below(5);
    let mut cur = v;
    for _ in 0..depth {
        let len = match &*cur {
            Value::Object(m) => m.len(),
            Value::Array(a) => a.len(),
            _ => 0,
        };
        if len == 0 {
            break;
        }
        let i = rng.below(len);
        cur = match cur {
            Value::Object(m) => m.values_mut().nth(i).unwrap(),
            Value::Array(a) => &mut a[i],
            _ => unreachable!(),
        };
    }
    cur
}

fn mutate_manifest(dir: &Path, rng: &mut Rng) {
    let path = dir.join("manifest.json");
    let text = std::fs::read(&path).unwrap();
    let out = match rng.below(4) {
        0 => {
            let mut b = text.clone();
            for _ in 0..1 + rng.below(4) {
                let at = rng.below(b.len());
                b[at] = rng.next() as u8;
            }
            b
        }
        1 => text[..rng.below(text.len())].to_vec(),
        _ => {
            let mut v: Value = serde_json::from_slice(&text).unwrap();
            for _ in 0..1 + rng.below(3) {
                let slot = random_slot(&mut v, rng);
                if rng.below(3) == 0 {
                    if let Value::Object(m) = slot {
                        if let Some(k) = m.keys().nth(rng.below(m.len())).cloned() {
                            m.remove(&k);
                            continue;
                        }
                    }
                }
                *slot = random_json(rng);
            }
            serde_json::to_vec_pretty(&v).unwrap()
        }
    };
    std::fs::write(&path, out).unwrap();
}

/// Edit one model file and (usually) record its new hash, so that the edit reaches the decoder.
fn mutate_model(dir: &Path, rng: &mut Rng) {
    let manifest: Value = serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap();
    let models = manifest["models"].as_array().unwrap();
    let file = models[rng.below(models.len())]["file"].as_str().unwrap().to_string();
    let path = dir.join(&file);
    let bytes = std::fs::read(&path).unwrap();
    match rng.below(10) {
        0 => {
            std::fs::remove_file(&path).unwrap();
            std::fs::create_dir(&path).unwrap();
            return;
        }
        1 => {
            std::fs::remove_file(&path).unwrap();
            #[cfg(unix)]
            std::os::unix::fs::symlink("/dev/zero", &path).unwrap();
            return;
        }
        2 => std::fs::write(&path, b"").unwrap(),
        3 => std::fs::write(&path, &bytes[..rng.below(bytes.len())]).unwrap(),
        _ => {
            let mut b = bytes;
            for _ in 0..1 + rng.below(3) {
                let at = rng.below(b.len());
                b[at] = rng.next() as u8;
            }
            std::fs::write(&path, b).unwrap();
        }
    }
    if rng.below(8) != 0 {
        if dir.join("SHA256SUMS").exists() {
            write_sums(dir);
            return;
        }
        let digest = mate_runtime::sha256_file(&path).unwrap();
        let mut manifest = manifest;
        for m in manifest["models"].as_array_mut().unwrap() {
            if m["file"] == file.as_str() {
                m["sha256"] = digest.clone().into();
            }
        }
        std::fs::write(dir.join("manifest.json"), serde_json::to_vec_pretty(&manifest).unwrap()).unwrap();
    }
}

/// `SHA256SUMS` for the model files of the bundle in `dir` (every one a regular file).
fn write_sums(dir: &Path) {
    let manifest: Value = serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap();
    let mut files: Vec<String> = manifest["models"].as_array().unwrap().iter().map(|m| m["file"].as_str().unwrap().to_string()).collect();
    files.sort();
    let text: String = files.iter().map(|f| format!("{}  {f}\n", mate_runtime::sha256_file(&dir.join(f)).unwrap())).collect();
    std::fs::write(dir.join("SHA256SUMS"), text).unwrap();
}

/// Rewrite the bundle in `dir` as format version 2 (no hashes in the manifest, `SHA256SUMS`).
fn to_v2(dir: &Path) {
    let path = dir.join("manifest.json");
    let mut manifest: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    manifest["format_version"] = 2.into();
    for m in manifest["models"].as_array_mut().unwrap() {
        m.as_object_mut().unwrap().remove("sha256");
    }
    std::fs::write(&path, serde_json::to_vec_pretty(&manifest).unwrap()).unwrap();
    write_sums(dir);
}

/// Edit `SHA256SUMS`: flip bytes, cut it, or drop, repeat or swap lines.
fn mutate_sums(dir: &Path, rng: &mut Rng) {
    let path = dir.join("SHA256SUMS");
    let text = std::fs::read(&path).unwrap();
    let mut lines: Vec<Vec<u8>> = text.split_inclusive(|&b| b == b'\n').map(<[u8]>::to_vec).collect();
    let out = match rng.below(5) {
        0 => {
            let mut b = text.clone();
            for _ in 0..1 + rng.below(3) {
                let at = rng.below(b.len());
                b[at] = rng.next() as u8;
            }
            b
        }
        1 => text[..rng.below(text.len())].to_vec(),
        2 => {
            lines.remove(rng.below(lines.len()));
            lines.concat()
        }
        3 => {
            let i = rng.below(lines.len());
            let line = lines[i].clone();
            lines.insert(rng.below(lines.len() + 1), line);
            lines.concat()
        }
        _ => {
            let (i, j) = (rng.below(lines.len()), rng.below(lines.len()));
            lines.swap(i, j);
            lines.concat()
        }
    };
    std::fs::write(&path, out).unwrap();
}

/// Open, load and run: `Ok(true)` when a team ran, `Ok(false)` when an error was returned.
fn exercise(dir: &Path, backend: Backend) -> bool {
    let Ok(bundle) = Bundle::open(dir) else { return false };
    let m = bundle.manifest().clone();
    let Ok(mut team) = Team::load_with(&bundle, 2, ActionSelection::Sample { seed: 1 }, backend) else { return false };
    let mut obs = vec![0.25f32; 2 * m.n_agents * m.obs_dim];
    let mut actions = vec![0i64; 2 * m.n_agents];
    let rewards = vec![1.0f32; 2 * m.n_agents];
    for t in 0..3 {
        obs.iter_mut().enumerate().for_each(|(i, o)| *o = ((i + t) % 7) as f32 * 0.3 - 1.0);
        if team.act(&obs, &mut actions).is_err() || team.observe(&obs, &actions, &rewards, &[t == 1, false]).is_err() {
            return false;
        }
    }
    true
}

#[test]
fn bundle_folders_fuzzed_give_errors_or_teams_that_run_never_panics() {
    let start = Instant::now();
    let (mut ran, mut refused, mut cases) = (0u32, 0u32, 0u64);
    let names = ["mix", "cen", "ind"];
    while cases < CASES && start.elapsed() < BUDGET {
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15 ^ (cases + 1).wrapping_mul(0xD1B5_4A32_D192_ED03));
        let name = names[rng.below(names.len())];
        let dir = tempfile::tempdir().unwrap();
        for entry in std::fs::read_dir(fixture(name)).unwrap() {
            let p = entry.unwrap().path();
            std::fs::copy(&p, dir.path().join(p.file_name().unwrap())).unwrap();
        }
        let v2 = rng.below(2) == 0;
        if v2 {
            to_v2(dir.path());
        }
        // models first, while the manifest still names them; then, in some cases, the manifest;
        // or (version 2) the checksum file alone
        let what = rng.below(if v2 { 4 } else { 3 });
        if what == 0 || what == 2 {
            mutate_model(dir.path(), &mut rng);
        }
        if what == 1 || what == 2 {
            mutate_manifest(dir.path(), &mut rng);
        }
        if what == 3 {
            mutate_sums(dir.path(), &mut rng);
        }
        // ONNX Runtime sessions cost milliseconds: every fourth case also runs it
        let backends: &[Backend] = if cases % 4 == 0 { &Backend::ALL } else { &[Backend::Native] };
        for &backend in backends {
            let outcome = std::panic::catch_unwind(|| exercise(dir.path(), backend));
            match outcome {
                Ok(true) => ran += 1,
                Ok(false) => refused += 1,
                Err(_) => panic!("case {cases} ({name}, {backend}) panicked; rerun it by its seed"),
            }
        }
        cases += 1;
    }
    eprintln!("fuzzed {cases} bundle folders in {:.1} s: {ran} ran, {refused} refused", start.elapsed().as_secs_f64());
    assert!(cases >= 100, "only {cases} cases ran within {BUDGET:?}");
    assert!(ran > 0 && refused > 0, "ran {ran}, refused {refused}: the edits must reach both outcomes");
}
