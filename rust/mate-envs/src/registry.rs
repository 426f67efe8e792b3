//! The task registry: the single source of truth for task ids and their parameters.
//!
//! A *task* is a named, non-empty list of environment *variants* (for example the eight column
//! heights of `rware-tiny-2ag`). Every variant of a task has the same agent count, observation
//! size, action count and episode limit, so one policy fits all of them; an episode draws one
//! variant uniformly from the instance's own generator.
//!
//! Built-in tasks are every task of the paper (docs/environments.md, "Task table"). Users add their own
//! from TOML or JSON task files ([`Registry::load_task_file`]), without recompiling.

use crate::bpush::BpushConfig;
use crate::domains::EnvConfig;
use crate::env::{Dims, Env};
use crate::error::{EnvError, Result};
use crate::lbf::LbfConfig;
use crate::mpe::MpeConfig;
use crate::rware::{RwareConfig, RwareLayout};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;
use std::sync::{Arc, OnceLock};

/// Largest task file [`Registry::load_task_file`] reads, in bytes (1 MiB). Real task files are a
/// few KiB; the cap keeps a wrong path (`/dev/zero`, a huge or growing file) from being read into
/// memory. Larger definitions can be split over several files.
pub const MAX_TASK_FILE_BYTES: u64 = 1 << 20;

/// One variant of a task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Variant {
    /// Short label, stable across versions (e.g. `ch3`, `k2`, `left-h3`).
    pub label: String,
    /// The environment configuration.
    pub config: EnvConfig,
}

/// A registered task.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskSpec {
    /// Stable id, e.g. `rware-tiny-2ag`.
    pub id: String,
    /// Environment family: `rware`, `lbf`, `bpush` or `mpe`.
    pub family: &'static str,
    /// One line for people.
    pub description: String,
    /// The variants, in a fixed order (the variant index refers to it).
    pub variants: Vec<Variant>,
    /// Sizes shared by all variants.
    pub dims: Dims,
    /// `builtin` or the task file it came from.
    pub source: String,
    /// For a task of a task file: its definition, as the JSON text of a task file that defines
    /// this one task (description filled in), which [`Registry::add_definition`] takes back.
    /// `mate export` copies it into a bundle's manifest (`task_definition`), so a bundle of a
    /// custom task plays without its task file. None for the built-in tasks.
    pub definition: Option<String>,
}

impl TaskSpec {
    /// Validate the variants (each must build, all must share sizes and family) and derive the
    /// task's sizes.
    pub fn new(id: &str, description: &str, variants: Vec<Variant>, source: &str) -> Result<Self> {
        let loc = || Some(format!("task {id:?}"));
        if id.is_empty() || !id.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
            return Err(EnvError::TaskFile {
                location: Some(source.to_string()),
                message: format!("task id {id:?} must be non-empty and use only letters, digits, '-', '_' and '.'"),
            });
        }
        let first =
            variants.first().ok_or_else(|| EnvError::TaskFile { location: loc(), message: "a task needs at least one variant".into() })?;
        let family = first.config.family();
        // Building each variant validates it; say which variant a layout problem is in.
        let build = |k: usize, v: &Variant| {
            v.config.build().map_err(|e| match e {
                EnvError::Layout { line, column, message } => {
                    EnvError::Layout { line, column, message: format!("{source}, task {id:?}, variant {k} ({}): {message}", v.label) }
                }
                other => other,
            })
        };
        let dims = build(0, first)?.dims();
        for (k, v) in variants.iter().enumerate().skip(1) {
            if v.config.family() != family {
                return Err(EnvError::TaskFile {
                    location: loc(),
                    message: format!("variant {k} is {} but variant 0 is {family}; a task has one family", v.config.family()),
                });
            }
            let d = build(k, v)?.dims();
            if d != dims {
                return Err(EnvError::TaskFile {
                    location: loc(),
                    message: format!("variant {k} ({}) has sizes {d:?} but variant 0 has {dims:?}; all variants must agree", v.label),
                });
            }
        }
        Ok(TaskSpec {
            id: id.to_string(),
            family,
            description: description.to_string(),
            variants,
            dims,
            source: source.to_string(),
            definition: None,
        })
    }
}

impl TaskSpec {
    /// Lower and upper bounds of every observation value (for Gymnasium `Box` spaces).
    pub fn obs_bounds(&self) -> (f32, f32) {
        match &self.variants[0].config {
            EnvConfig::Rware(_) | EnvConfig::Bpush(_) => (0.0, 1.0),
            // The reference's Box: player levels <= 3, food levels <= 3·N, access <= 1.
            EnvConfig::Lbf(c) => (0.0, (3 * c.players.max(1)) as f32),
            EnvConfig::Mpe(_) => (f32::NEG_INFINITY, f32::INFINITY),
        }
    }
}

/// A set of tasks by id: the built-in ones plus any loaded from task files.
#[derive(Debug, Clone, Default)]
pub struct Registry {
    tasks: BTreeMap<String, Arc<TaskSpec>>,
}

impl Registry {
    /// A registry holding exactly the built-in tasks.
    pub fn builtin() -> Registry {
        static BUILTIN: OnceLock<Registry> = OnceLock::new();
        BUILTIN
            .get_or_init(|| {
                let mut r = Registry::default();
                for t in builtin_tasks() {
                    let spec = TaskSpec::new(&t.0, &t.1, t.2, "builtin").expect("built-in tasks are valid");
                    r.tasks.insert(spec.id.clone(), Arc::new(spec));
                }
                r
            })
            .clone()
    }

    /// Look a task up by id.
    pub fn get(&self, id: &str) -> Result<Arc<TaskSpec>> {
        self.tasks.get(id).cloned().ok_or_else(|| EnvError::UnknownTask { id: id.to_string(), valid: self.ids() })
    }

    /// All ids, sorted.
    pub fn ids(&self) -> Vec<String> {
        self.tasks.keys().cloned().collect()
    }

    /// All tasks, sorted by id.
    pub fn tasks(&self) -> impl Iterator<Item = &Arc<TaskSpec>> {
        self.tasks.values()
    }

    /// Add a task; its id must be new.
    pub fn add(&mut self, spec: TaskSpec) -> Result<()> {
        if let Some(old) = self.tasks.get(&spec.id) {
            return Err(EnvError::TaskFile {
                location: Some(spec.source.clone()),
                message: format!("task id {:?} is already registered (from {}); choose another id", spec.id, old.source),
            });
        }
        self.tasks.insert(spec.id.clone(), Arc::new(spec));
        Ok(())
    }

    /// Parse a task file (`.toml` or `.json`, by extension) and add all its tasks. Either every
    /// task is added or none (the registry is unchanged on error). Returns the new ids.
    ///
    /// The file must be a regular file (a link to one is fine) of at most
    /// [`MAX_TASK_FILE_BYTES`]; a FIFO, a device, a folder or a larger file is refused without
    /// blocking or reading it.
    pub fn load_task_file(&mut self, path: &Path) -> Result<Vec<String>> {
        let text = read_task_file(path)?;
        let format = match path.extension().and_then(|e| e.to_str()) {
            Some("json") => TaskFileFormat::Json,
            Some("toml") => TaskFileFormat::Toml,
            other => {
                return Err(EnvError::TaskFile {
                    location: Some(path.display().to_string()),
                    message: format!("unknown extension {other:?}; task files end in .toml or .json"),
                })
            }
        };
        self.load_task_text(&text, format, &path.display().to_string())
    }

    /// Parse task definitions from text and add them (all or none). `source` names the origin in
    /// error messages.
    pub fn load_task_text(&mut self, text: &str, format: TaskFileFormat, source: &str) -> Result<Vec<String>> {
        let specs = parse_task_text(text, format, source)?;
        let mut next = self.clone();
        let mut ids = Vec::new();
        for s in specs {
            ids.push(s.id.clone());
            next.add(s)?;
        }
        *self = next;
        Ok(ids)
    }

    /// Register the task of a definition ([`TaskSpec::definition`]: JSON task-file text of one
    /// task, e.g. a bundle's `task_definition`) unless a task of that id with the same variants
    /// is registered already; returns the id. A registered task of that id with other variants
    /// is an error (the definition is not the task the registry knows by that name).
    pub fn add_definition(&mut self, definition: &str, source: &str) -> Result<String> {
        let mut specs = parse_task_text(definition, TaskFileFormat::Json, source)?;
        if specs.len() != 1 {
            return Err(EnvError::TaskFile {
                location: Some(source.to_string()),
                message: format!("a task definition defines exactly one task, this one {}", specs.len()),
            });
        }
        let spec = specs.remove(0);
        if let Some(old) = self.tasks.get(&spec.id) {
            if old.variants == spec.variants {
                return Ok(spec.id);
            }
            return Err(EnvError::TaskFile {
                location: Some(source.to_string()),
                message: format!(
                    "its task {:?} is not the task of that id registered from {} (other variants); register neither twice",
                    spec.id, old.source
                ),
            });
        }
        let id = spec.id.clone();
        self.add(spec)?;
        Ok(id)
    }
}

/// The text of a task file: a regular file of at most [`MAX_TASK_FILE_BYTES`], in UTF-8.
///
/// The type is checked on the path before opening (opening a FIFO for reading blocks until a
/// writer appears), the file is opened without blocking where the platform allows, checked again
/// on the open handle (the path may have been swapped in between), and at most the cap plus one
/// byte is read, so a file that grows while it is read is still bounded.
fn read_task_file(path: &Path) -> Result<String> {
    let refuse = |message: String| EnvError::TaskFile { location: Some(path.display().to_string()), message };
    let cannot = |e: std::io::Error| refuse(format!("cannot read: {e}"));
    let check = |meta: &std::fs::Metadata| {
        if !meta.is_file() {
            return Err(refuse(format!(
                "a task file must be a regular file, this is {}; pass the path of a .toml or .json file",
                file_kind(meta)
            )));
        }
        if meta.len() > MAX_TASK_FILE_BYTES {
            return Err(refuse(format!(
                "the file is {} bytes, more than the limit of {MAX_TASK_FILE_BYTES} bytes for a task file; split its tasks over several files",
                meta.len()
            )));
        }
        Ok(())
    };
    check(&std::fs::metadata(path).map_err(cannot)?)?;
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(libc::O_NONBLOCK);
    }
    let file = options.open(path).map_err(cannot)?;
    let meta = file.metadata().map_err(cannot)?;
    check(&meta)?;
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(MAX_TASK_FILE_BYTES + 1).read_to_end(&mut bytes).map_err(cannot)?;
    if bytes.len() as u64 > MAX_TASK_FILE_BYTES {
        return Err(refuse(format!(
            "the file grew while it was read, to more than the limit of {MAX_TASK_FILE_BYTES} bytes for a task file"
        )));
    }
    String::from_utf8(bytes).map_err(|e| refuse(format!("not UTF-8 text: {e}")))
}

/// What a file that is not a regular file is, for error messages.
fn file_kind(meta: &std::fs::Metadata) -> &'static str {
    let t = meta.file_type();
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a folder"
    } else {
        "not a regular file"
    }
}

/// The syntax of a task file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskFileFormat {
    /// TOML: an array of tables `[[task]]`.
    Toml,
    /// JSON: `{"task": [ {...}, ... ]}`.
    Json,
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct TaskFile {
    task: Vec<TaskEntry>,
}

/// One `[[task]]` entry. Fields are per family; unknown fields are rejected so typos surface.
#[derive(Deserialize, Serialize, Clone)]
#[serde(tag = "env", rename_all = "lowercase", deny_unknown_fields)]
enum TaskEntry {
    Rware {
        id: String,
        #[serde(default)]
        description: Option<String>,
        n_agents: usize,
        /// Layout strings, one variant each.
        #[serde(default)]
        layouts: Option<Vec<String>>,
        /// `tiny`, `small`, `medium` or `large` (with `column_heights`).
        #[serde(default)]
        size: Option<String>,
        #[serde(default)]
        column_heights: Option<Vec<usize>>,
        #[serde(default)]
        sensor_range: Option<usize>,
        #[serde(default)]
        request_queue_size: Option<usize>,
        #[serde(default)]
        max_steps: Option<u32>,
    },
    Lbf {
        id: String,
        #[serde(default)]
        description: Option<String>,
        size: usize,
        players: usize,
        foods: usize,
        #[serde(default)]
        coop: bool,
        #[serde(default)]
        penalty: f64,
        #[serde(default)]
        sight: Option<usize>,
        #[serde(default)]
        max_steps: Option<u32>,
    },
    Bpush {
        id: String,
        #[serde(default)]
        description: Option<String>,
        size: usize,
        #[serde(default)]
        n_agents: Option<usize>,
        #[serde(default)]
        penalty: f32,
        #[serde(default)]
        push_direction: Option<u8>,
        #[serde(default)]
        max_steps: Option<u32>,
    },
    Mpe {
        id: String,
        #[serde(default)]
        description: Option<String>,
        collision_pen: f64,
        #[serde(default)]
        n_agents: Option<usize>,
        #[serde(default)]
        max_steps: Option<u32>,
    },
}

fn shelf_grid(size: &str) -> Option<(usize, usize)> {
    Some(match size {
        "tiny" => (1, 3),
        "small" => (2, 3),
        "medium" => (2, 5),
        "large" => (3, 5),
        _ => return None,
    })
}

/// Parse task definitions without registering them.
pub fn parse_task_text(text: &str, format: TaskFileFormat, source: &str) -> Result<Vec<TaskSpec>> {
    let file_err = |message: String| EnvError::TaskFile { location: Some(source.to_string()), message };
    let file: TaskFile = match format {
        TaskFileFormat::Toml => toml::from_str(text).map_err(|e| file_err(e.to_string().trim_end().to_string()))?,
        TaskFileFormat::Json => serde_json::from_str(text).map_err(|e| file_err(e.to_string()))?,
    };
    if file.task.is_empty() {
        return Err(file_err("the file defines no tasks; add at least one [[task]] entry".into()));
    }
    let mut out = Vec::new();
    for entry in file.task {
        let mut spec = entry_to_spec(entry.clone(), source)?;
        let own = TaskFile { task: vec![entry.with_description(&spec.description)] };
        spec.definition = Some(serde_json::to_string(&own).expect("a task entry serialises"));
        out.push(spec);
    }
    Ok(out)
}

impl TaskEntry {
    /// The entry with its description set (a defaulted one names the file it came from, which a
    /// copy of the definition elsewhere should keep saying).
    fn with_description(mut self, text: &str) -> TaskEntry {
        let (TaskEntry::Rware { description, .. }
        | TaskEntry::Lbf { description, .. }
        | TaskEntry::Bpush { description, .. }
        | TaskEntry::Mpe { description, .. }) = &mut self;
        *description = Some(text.to_string());
        self
    }
}

fn entry_to_spec(entry: TaskEntry, source: &str) -> Result<TaskSpec> {
    let task_err = |id: &str, message: String| EnvError::TaskFile { location: Some(format!("{source}, task {id:?}")), message };
    let (id, description, variants) = match entry {
        TaskEntry::Rware { id, description, n_agents, layouts, size, column_heights, sensor_range, request_queue_size, max_steps } => {
            let make = |layout| {
                EnvConfig::Rware(RwareConfig {
                    layout,
                    n_agents,
                    sensor_range: sensor_range.unwrap_or(2),
                    request_queue_size,
                    max_steps: max_steps.unwrap_or(500),
                })
            };
            let variants = match (layouts, column_heights) {
                (Some(ls), None) => {
                    if size.is_some() {
                        return Err(task_err(&id, "`size` only applies to generated layouts (`column_heights`), not to `layouts`".into()));
                    }
                    ls.into_iter()
                        .enumerate()
                        .map(|(k, text)| Variant { label: format!("layout{k}"), config: make(RwareLayout::Text(text)) })
                        .collect()
                }
                (None, Some(chs)) => {
                    let size = size.unwrap_or_else(|| "tiny".to_string());
                    let (shelf_rows, shelf_columns) = shelf_grid(&size)
                        .ok_or_else(|| task_err(&id, format!("unknown size {size:?}; use tiny, small, medium or large")))?;
                    chs.into_iter()
                        .map(|ch| Variant {
                            label: format!("ch{ch}"),
                            config: make(RwareLayout::Generated { shelf_rows, shelf_columns, column_height: ch }),
                        })
                        .collect()
                }
                _ => {
                    return Err(task_err(
                        &id,
                        "give exactly one of `layouts` (layout strings) or `column_heights` (generated layouts)".into(),
                    ))
                }
            };
            (id, description, variants)
        }
        TaskEntry::Lbf { id, description, size, players, foods, coop, penalty, sight, max_steps } => {
            let config = EnvConfig::Lbf(LbfConfig {
                size,
                players,
                max_food: foods,
                sight: sight.unwrap_or(2),
                force_coop: coop,
                penalty,
                max_episode_steps: max_steps.unwrap_or(50),
            });
            (id, description, vec![Variant { label: "default".into(), config }])
        }
        TaskEntry::Bpush { id, description, size, n_agents, penalty, push_direction, max_steps } => {
            let config = EnvConfig::Bpush(BpushConfig {
                size,
                n_agents: n_agents.unwrap_or(2),
                sensor_range: 4,
                penalty,
                incentive: 0.1,
                push_direction,
                max_steps: max_steps.unwrap_or(50),
            });
            (id, description, vec![Variant { label: "default".into(), config }])
        }
        TaskEntry::Mpe { id, description, collision_pen, n_agents, max_steps } => {
            let config = EnvConfig::Mpe(MpeConfig {
                n_agents: n_agents.unwrap_or(3),
                collision_pen,
                local_ratio: 0.5,
                landmark_range: 2.0,
                max_steps: max_steps.unwrap_or(25),
            });
            (id, description, vec![Variant { label: "default".into(), config }])
        }
    };
    let description = description.unwrap_or_else(|| format!("user task from {source}"));
    TaskSpec::new(&id, &description, variants, source).map_err(|e| match e {
        EnvError::Config { env, message } => task_err(&id, format!("invalid {env} parameters: {message}")),
        other => other,
    })
}

// ---------------------------------------------------------------------------------------------
// Built-in tasks (docs/environments.md, "Task table").

/// The corridor layout with `k` inner rows (k = 1..8): W = 5, H = k + 5, one goal.
pub fn corridor_layout(k: usize) -> String {
    let mut rows = vec![".....".to_string(), "xx.xx".to_string()];
    rows.extend(std::iter::repeat_n("x...x".to_string(), k));
    rows.extend(["xx.xx".to_string(), ".....".to_string(), "..g..".to_string()]);
    rows.join("\n")
}

/// The 20-wide layouts with shelf columns of height `h`: `left`, `right` or both sides.
pub fn wide_layout(h: usize, left: bool, right: bool) -> String {
    let row: String = (0..20).map(|x| if (left && (x == 1 || x == 2)) || (right && (x == 17 || x == 18)) { 'x' } else { '.' }).collect();
    let mut rows = vec![".".repeat(20)];
    rows.extend(std::iter::repeat_n(row, h));
    rows.push(".".repeat(20));
    rows.push(format!("{}gg{}", ".".repeat(9), ".".repeat(9)));
    rows.join("\n")
}

type BuiltinTask = (String, String, Vec<Variant>);

fn builtin_tasks() -> Vec<BuiltinTask> {
    let mut tasks: Vec<BuiltinTask> = Vec::new();
    let rware = |n_agents: usize, layout: RwareLayout| {
        EnvConfig::Rware(RwareConfig { layout, n_agents, sensor_range: 2, request_queue_size: None, max_steps: 500 })
    };
    for (size, rows) in [("tiny", 1), ("small", 2)] {
        for n in [2, 4] {
            let variants = (3..=10)
                .map(|ch| Variant {
                    label: format!("ch{ch}"),
                    config: rware(n, RwareLayout::Generated { shelf_rows: rows, shelf_columns: 3, column_height: ch }),
                })
                .collect();
            tasks.push((
                format!("rware-{size}-{n}ag"),
                format!("RWARE {size} warehouse, {n} agents, column heights 3..10 (8 layouts)"),
                variants,
            ));
        }
    }
    for n in [2, 4] {
        let variants =
            (1..=8).map(|k| Variant { label: format!("k{k}"), config: rware(n, RwareLayout::Text(corridor_layout(k))) }).collect();
        tasks.push((
            format!("rware-corridor-{n}ag"),
            format!("RWARE corridor warehouses, {n} agents, 1..8 inner rows (8 layouts)"),
            variants,
        ));
    }
    let mut onesided = Vec::new();
    for (side, left) in [("left", true), ("right", false)] {
        for h in 3..=10 {
            onesided.push(Variant { label: format!("{side}-h{h}"), config: rware(2, RwareLayout::Text(wide_layout(h, left, !left))) });
        }
    }
    tasks.push((
        "rware-wide-onesided".into(),
        "RWARE 20-wide warehouse, shelves on one side (left or right), heights 3..10 (16 layouts), 2 agents".into(),
        onesided,
    ));
    let both =
        (3..=10).map(|h| Variant { label: format!("h{h}"), config: rware(2, RwareLayout::Text(wide_layout(h, true, true))) }).collect();
    tasks.push((
        "rware-wide-both".into(),
        "RWARE 20-wide warehouse, shelves on both sides, heights 3..10 (8 layouts), 2 agents".into(),
        both,
    ));

    for (s, p, f, coop, pen) in [
        (8, 2, 2, false, false),
        (8, 4, 4, false, false),
        (10, 2, 2, true, false),
        (10, 4, 2, true, false),
        (15, 2, 4, false, false),
        (15, 2, 2, false, true),
        (15, 4, 6, false, false),
        (15, 4, 4, false, true),
    ] {
        let suffix = if coop {
            "-coop"
        } else if pen {
            "-pen"
        } else {
            ""
        };
        let config = EnvConfig::Lbf(LbfConfig {
            size: s,
            players: p,
            max_food: f,
            sight: 2,
            force_coop: coop,
            penalty: if pen { 0.1 } else { 0.0 },
            max_episode_steps: 50,
        });
        let what = if coop {
            ", cooperative food"
        } else if pen {
            ", penalty 0.1 for failed loads"
        } else {
            ""
        };
        tasks.push((
            format!("lbf-{s}x{s}-{p}p-{f}f{suffix}"),
            format!("LBF {s}x{s} field, {p} players, {f} foods{what}"),
            vec![Variant { label: "default".into(), config }],
        ));
    }
    for (name, s, pen) in
        [("small", 8, false), ("small-pen", 8, true), ("medium", 12, false), ("medium-pen", 12, true), ("large", 20, false)]
    {
        let config = EnvConfig::Bpush(BpushConfig {
            size: s,
            n_agents: 2,
            sensor_range: 4,
            penalty: if pen { 0.01 } else { 0.0 },
            incentive: 0.1,
            push_direction: None,
            max_steps: 50,
        });
        let what = if pen { ", penalty 0.01 for bumping the boulder" } else { "" };
        tasks.push((
            format!("bpush-{name}-2ag"),
            format!("BPUSH {s}x{s} grid, 2 agents{what}"),
            vec![Variant { label: "default".into(), config }],
        ));
    }
    for pen in [1u32, 5, 50] {
        let config =
            EnvConfig::Mpe(MpeConfig { n_agents: 3, collision_pen: pen as f64, local_ratio: 0.5, landmark_range: 2.0, max_steps: 25 });
        tasks.push((
            format!("mpe-navigation-pen{pen}"),
            format!("MPE cooperative navigation, 3 agents, collision penalty {pen}"),
            vec![Variant { label: "default".into(), config }],
        ));
    }
    tasks
}
