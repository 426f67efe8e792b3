//! `mate-rt inspect`: a bundle's manifest and its checks (hashes, contract, and unless
//! `--no-load` the models in both backends), with what each model file says of itself.

use crate::cli::{BackendArg, InspectArgs};
use anyhow::Result;
use mate_runtime::{ActionSelection, Backend, Bundle, Team};
use serde_json::json;
use std::io::Write;

pub fn run(args: InspectArgs) -> Result<()> {
    let InspectArgs { bundle: dir, no_load, backend, json: as_json } = args;
    let bundle = Bundle::open(&dir)?;
    let wants = |b: BackendArg| !no_load && backend.is_none_or(|x| x == b);
    let loaded = if wants(BackendArg::Ort) {
        Team::load_with(&bundle, 2, ActionSelection::Greedy, Backend::OnnxRuntime)?;
        Some(mate_runtime::loaded_library().map(|p| p.display().to_string()).unwrap_or_default())
    } else {
        None
    };
    // Only an explicit `--backend native` makes a native failure an error: an operator outside
    // its set does not make the bundle invalid.
    let native = if !wants(BackendArg::Native) {
        None
    } else {
        match Team::load_with(&bundle, 2, ActionSelection::Greedy, Backend::Native) {
            Ok(_) => Some("ok".to_string()),
            Err(e) if backend.is_none() => Some(format!("not supported: {e}")),
            Err(e) => return Err(e.into()),
        }
    };
    let m = bundle.manifest();
    // what each file says of itself (checked against the manifest on the way); with --no-load a
    // file that cannot be decoded is reported, not fatal: only the hashes are checked then
    let infos: Vec<std::result::Result<mate_runtime::ModelInfo, String>> =
        m.models.iter().map(|e| bundle.model_info(e).map_err(|err| err.to_string())).collect();
    if as_json {
        let models = if loaded.is_some() || native.as_deref() == Some("ok") { "ok" } else { "not loaded" };
        let described: Vec<_> = m
            .models
            .iter()
            .zip(&infos)
            .map(|(e, i)| {
                let i = match i {
                    Ok(i) => i,
                    Err(err) => return json!({"file": e.file, "error": err}),
                };
                let docs = |v: &[(String, String)]| v.iter().map(|(n, d)| json!({"name": n, "doc": d})).collect::<Vec<_>>();
                json!({
                    "file": e.file, "doc": i.doc, "graph_doc": i.graph_doc, "producer": i.producer, "ir_version": i.ir_version,
                    "opset": i.opset, "inputs": docs(&i.inputs), "outputs": docs(&i.outputs),
                    "metadata": i.metadata.iter().map(|(k, v)| (k.clone(), json!(v))).collect::<serde_json::Map<String, serde_json::Value>>(),
                })
            })
            .collect();
        let out = json!({"bundle": dir, "format_version": m.format_version, "manifest": m, "manifest_sha256": bundle.manifest_sha256(),
            "manifest_sha256_of": bundle.manifest_sha256_of(), "files": described,
            "checks": {"manifest": "ok", "sha256": "ok", "models": models, "native": native}, "onnxruntime": loaded});
        writeln!(std::io::stdout(), "{}", serde_json::to_string_pretty(&out)?)?;
        return Ok(());
    }
    writeln!(std::io::stdout(), "bundle {}: {} team (algorithm {}) for {}", dir.display(), m.variant, m.algorithm, m.task)?;
    writeln!(
        std::io::stdout(),
        "  agents {}, obs {}, actions {}, actor hidden {}, encoder hidden {}, latent {}, embedding {}, opset {}",
        m.n_agents,
        m.obs_dim,
        m.n_actions,
        m.actor_hidden,
        m.encoder_hidden,
        m.latent_dim,
        m.embedding_dim,
        m.opset
    )?;
    writeln!(
        std::io::stdout(),
        "  {}; encoder state {:?}, embedding after an episode ends {:?}",
        if m.decentralised {
            "decentralised: every agent runs on its own observation, action and reward"
        } else {
            "NOT decentralised: one team-level encoder reads every agent's transition"
        },
        m.runtime.encoder_state,
        m.runtime.embedding_after_done
    )?;
    let p = &m.provenance;
    writeln!(std::io::stdout(), "  provenance: run {}, step {}, profile {}", p["run"], p["step"], p["profile"])?;
    let hashes = if m.format_version == 1 { "legacy: model hashes in the manifest" } else { "model hashes in SHA256SUMS" };
    writeln!(std::io::stdout(), "  format {} version {} ({hashes})", m.format, m.format_version)?;
    writeln!(std::io::stdout(), "  manifest sha256 ({}) {}", bundle.manifest_sha256_of(), bundle.manifest_sha256())?;
    for (e, info) in m.models.iter().zip(&infos) {
        let who = e.agent.map(|a| format!(" agent {a}")).unwrap_or_default();
        writeln!(
            std::io::stdout(),
            "  {:<16} {:?}{who}: ({}) -> ({})  sha256 {}",
            e.file,
            e.role,
            mate_runtime::describe(&e.inputs),
            mate_runtime::describe(&e.outputs),
            bundle.sha256(e).get(..16).unwrap_or_default()
        )?;
        describe_model(info)?;
    }
    match (&loaded, &native) {
        (Some(lib), _) => {
            writeln!(std::io::stdout(), "checks: manifest ok, sha256 ok, every model loads and matches the manifest (ONNX Runtime {lib})")?
        }
        (None, Some(n)) if n == "ok" => {
            writeln!(std::io::stdout(), "checks: manifest ok, sha256 ok, every model loads and matches the manifest (native backend)")?
        }
        _ => writeln!(std::io::stdout(), "checks: manifest ok, sha256 ok (models not loaded: --no-load)")?,
    }
    if let (Some(n), Some(_)) = (&native, &loaded) {
        writeln!(std::io::stdout(), "native backend: {n}")?;
    }
    Ok(())
}

/// The doc strings and metadata a model file carries, indented under its manifest line.
fn describe_model(info: &std::result::Result<mate_runtime::ModelInfo, String>) -> Result<()> {
    let mut out = std::io::stdout();
    let info = match info {
        Ok(info) => info,
        Err(e) => {
            writeln!(out, "      cannot read its description: {e}")?;
            return Ok(());
        }
    };
    if info.metadata.is_empty() && info.graph_doc.is_empty() {
        writeln!(out, "      (no description in the file: exported before models described themselves)")?;
        return Ok(());
    }
    if !info.graph_doc.is_empty() {
        writeln!(out, "      {}", info.graph_doc)?;
    }
    for (kind, tensors) in [("in", &info.inputs), ("out", &info.outputs)] {
        for (name, doc) in tensors.iter().filter(|(_, d)| !d.is_empty()) {
            writeln!(out, "      {kind:>3} {name}: {doc}")?;
        }
    }
    if !info.metadata.is_empty() {
        let pairs: Vec<String> = info.metadata.iter().map(|(k, v)| format!("{k}={v}")).collect();
        writeln!(out, "      metadata: {}", pairs.join(", "))?;
    }
    writeln!(out, "      producer {}, IR {}, opset {}", info.producer, info.ir_version, info.opset)?;
    Ok(())
}
