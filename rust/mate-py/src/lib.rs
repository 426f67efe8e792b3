//! `mate._core`: the compiled half of the `mate` Python package.
//!
//! Thin wrappers only: arguments are converted and checked while holding the GIL, then the
//! environment work runs with the GIL released, writing straight into numpy buffers that Python
//! owns. Game rules live in `mate-envs`; Python adapters (PettingZoo, the vector wrapper) live in
//! `python/mate/envs.py`.

mod errors;

use errors::{BufferError, ConfigError, IntoPy, InvalidActionError, LifecycleError, StateError, TaskFileError, UnknownTaskError};
use mate_envs::registry::TaskFileFormat;
use mate_envs::registry::Variant;
use mate_envs::vector::StepBuffers;
use mate_envs::{AutoReset, Frame, Registry, Rng, TaskEnv, TaskSpec, VecEnv};
use numpy::ndarray::{Array1, Array2, Array3, Dimension};
use numpy::prelude::*;
use numpy::{
    BorrowError, Element, Ix1, Ix2, Ix3, PyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArrayDyn, PyReadwriteArray, PyUntypedArray,
};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyInt, PyList, PyString};
use serde_json::json;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard, OnceLock, TryLockError};

/// The process-wide registry: built-in tasks plus those registered from task files.
fn registry() -> &'static Mutex<Registry> {
    static R: OnceLock<Mutex<Registry>> = OnceLock::new();
    R.get_or_init(|| Mutex::new(Registry::builtin()))
}

fn lookup(task_id: &str) -> PyResult<Arc<TaskSpec>> {
    registry().lock().expect("registry lock").get(task_id).py()
}

fn seed_or_random(seed: Option<u64>) -> u64 {
    seed.unwrap_or_else(|| {
        let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0);
        Rng::new(t ^ (std::process::id() as u64) << 32).next_u64()
    })
}

/// Read an integer actions array of any integer dtype into i64, rejecting other dtypes, and
/// check its shape.
fn actions_from(obj: &Bound<'_, PyAny>, shape: &[usize]) -> PyResult<Vec<i64>> {
    macro_rules! try_dtype {
        ($($t:ty),*) => {$(
            if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'_, $t>>() {
                if a.shape() != shape {
                    return Err(InvalidActionError::new_err(format!("actions have shape {:?}, expected {:?}", a.shape(), shape)));
                }
                // Saturate so that huge unsigned values are reported as such, not wrapped.
                return Ok(a.as_array().iter().map(|&v| (v as i128).clamp(i64::MIN as i128, i64::MAX as i128) as i64).collect());
            }
        )*};
    }
    try_dtype!(i64, i32, u8, i8, u16, i16, u32, u64);
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'_, bool>>() {
        return Err(InvalidActionError::new_err(format!("actions must be integers, got a bool array of shape {:?}", a.shape())));
    }
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'_, f64>>() {
        return Err(InvalidActionError::new_err(format!("actions must be integers, got a float64 array of shape {:?}", a.shape())));
    }
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'_, f32>>() {
        return Err(InvalidActionError::new_err(format!("actions must be integers, got a float32 array of shape {:?}", a.shape())));
    }
    if let Ok(v) = obj.extract::<Vec<i64>>() {
        if shape.len() == 1 && v.len() == shape[0] {
            return Ok(v);
        }
        return Err(InvalidActionError::new_err(format!("actions have {} entries, expected shape {:?}", v.len(), shape)));
    }
    let ty = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into());
    Err(InvalidActionError::new_err(format!("actions must be an integer numpy array of shape {shape:?}, got {ty}")))
}

fn frame_to_numpy(py: Python<'_>, f: Frame) -> Bound<'_, PyArray3<u8>> {
    Array3::from_shape_vec((f.height, f.width, 3), f.data).expect("frame size").into_pyarray(py)
}

fn json_to_py<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    let s = serde_json::to_string(v).expect("json");
    py.import("json")?.call_method1("loads", (s,))
}

fn py_to_json(py: Python<'_>, obj: &Bound<'_, PyAny>) -> PyResult<serde_json::Value> {
    let s: String = py
        .import("json")?
        .call_method1("dumps", (obj,))
        .map_err(|e| StateError::new_err(format!("state must hold only JSON data (dicts, lists, numbers, strings): {e}")))?
        .extract()?;
    serde_json::from_str(&s).map_err(|e| StateError::new_err(format!("state is not valid JSON data: {e}")))
}

fn task_dict<'py>(py: Python<'py>, t: &TaskSpec) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("id", &t.id)?;
    d.set_item("family", t.family)?;
    d.set_item("description", &t.description)?;
    d.set_item("n_agents", t.dims.n_agents)?;
    d.set_item("obs_dim", t.dims.obs_dim)?;
    d.set_item("n_actions", t.dims.n_actions)?;
    d.set_item("episode_limit", t.dims.episode_limit)?;
    d.set_item("variants", t.variants.iter().map(|v| v.label.clone()).collect::<Vec<_>>())?;
    d.set_item(
        "variant_configs",
        json_to_py(py, &serde_json::to_value(t.variants.iter().map(|v| &v.config).collect::<Vec<_>>()).expect("json"))?,
    )?;
    d.set_item("source", &t.source)?;
    d.set_item("definition", t.definition.as_deref())?;
    let (lo, hi) = t.obs_bounds();
    d.set_item("obs_low", lo)?;
    d.set_item("obs_high", hi)?;
    Ok(d)
}

/// Every registered task as a dict (id, family, description, sizes, variant labels, source).
#[pyfunction]
fn list_tasks(py: Python<'_>) -> PyResult<Bound<'_, PyList>> {
    let reg = registry().lock().expect("registry lock").clone();
    let items = reg.tasks().map(|t| task_dict(py, t)).collect::<PyResult<Vec<_>>>()?;
    PyList::new(py, items)
}

/// The team-bundle contract (`models/contract.json`, compiled in): the file the Rust runtime
/// reads too, so Python's exporter and reader restate none of it.
#[pyfunction]
fn bundle_contract() -> &'static str {
    include_str!("../../../models/contract.json")
}

/// One task's dict; raises UnknownTaskError listing the valid ids.
#[pyfunction]
fn task_info<'py>(py: Python<'py>, task_id: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyDict>> {
    task_dict(py, &*task_arg(task_id)?)
}

/// `type repr` of an argument, for messages.
fn describe(obj: &Bound<'_, PyAny>) -> String {
    let ty = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into());
    let shown = obj.repr().map(|r| r.to_string()).unwrap_or_else(|_| "?".into());
    format!("{ty} {shown}")
}

/// A path argument: a `str` or an `os.PathLike`; anything else (None) is a ConfigError.
struct PathArg(PathBuf);

impl<'py> FromPyObject<'py> for PathArg {
    fn extract_bound(ob: &Bound<'py, PyAny>) -> PyResult<Self> {
        if ob.is_instance_of::<PyString>() || ob.hasattr("__fspath__")? {
            if let Ok(p) = ob.extract::<PathBuf>() {
                return Ok(PathArg(p));
            }
        }
        Err(ConfigError::new_err(format!("a path must be a str or an os.PathLike, got {}", describe(ob))))
    }
}

/// The text of a task definition: a `str`, else a TaskFileError.
struct TextArg(String);

impl<'py> FromPyObject<'py> for TextArg {
    fn extract_bound(ob: &Bound<'py, PyAny>) -> PyResult<Self> {
        match ob.downcast::<PyString>() {
            Ok(s) => Ok(TextArg(s.to_str()?.to_string())),
            Err(_) => Err(TaskFileError::new_err(format!("task text must be a str, got {}", describe(ob)))),
        }
    }
}

/// The `format` of task text: `"toml"` or `"json"`, else a TaskFileError.
struct FormatArg(TaskFileFormat);

impl<'py> FromPyObject<'py> for FormatArg {
    fn extract_bound(ob: &Bound<'py, PyAny>) -> PyResult<Self> {
        match ob.downcast::<PyString>().ok().map(|s| s.to_string()).as_deref() {
            Some("toml") => Ok(FormatArg(TaskFileFormat::Toml)),
            Some("json") => Ok(FormatArg(TaskFileFormat::Json)),
            _ => Err(TaskFileError::new_err(format!("unknown task format {}; use \"toml\" or \"json\"", describe(ob)))),
        }
    }
}

/// A frame delay in hundredths of a second: an integer in `0..=65535`.
struct DelayArg(u16);

impl<'py> FromPyObject<'py> for DelayArg {
    fn extract_bound(ob: &Bound<'py, PyAny>) -> PyResult<Self> {
        Ok(DelayArg(int_arg(ob, "delay_cs", (0, u64::from(u16::MAX)), "0..=65535")? as u16))
    }
}

/// A flag: `True` or `False` (numpy's bools too), never an int or None.
struct FlagArg(bool);

impl<'py> FromPyObject<'py> for FlagArg {
    fn extract_bound(ob: &Bound<'py, PyAny>) -> PyResult<Self> {
        let ty = ob.get_type().name().map(|n| n.to_string()).unwrap_or_default();
        if ob.is_instance_of::<PyBool>() || ty == "bool" || ty == "bool_" {
            return Ok(FlagArg(ob.is_truthy()?));
        }
        Err(ConfigError::new_err(format!("autoreset must be True or False, got {}", describe(ob))))
    }
}

/// Register the tasks of a `.toml` or `.json` task file (all or none); returns their ids.
#[pyfunction]
fn register_task_file(path: PathArg) -> PyResult<Vec<String>> {
    registry().lock().expect("registry lock").load_task_file(&path.0).py()
}

/// Register tasks from text in `format` ("toml" or "json"); returns their ids.
#[pyfunction]
#[pyo3(signature = (text, format = FormatArg(TaskFileFormat::Toml)), text_signature = "(text, format='toml')")]
fn register_tasks(text: TextArg, format: FormatArg) -> PyResult<Vec<String>> {
    registry().lock().expect("registry lock").load_task_text(&text.0, format.0, "<text>").py()
}

/// Register the one task of a definition (`TaskInfo.definition`, a bundle's `task_definition`)
/// unless the same task is registered; returns its id. `source` names it in errors.
#[pyfunction]
#[pyo3(signature = (definition, source = "<definition>".to_string()), text_signature = "(definition, source='<definition>')")]
fn register_task_definition(definition: TextArg, source: String) -> PyResult<String> {
    registry().lock().expect("registry lock").add_definition(&definition.0, &source).py()
}

/// Write RGB frames (each an (H, W, 3) uint8 array, all the same size) as a looping GIF.
#[pyfunction]
#[pyo3(signature = (path, frames, delay_cs = DelayArg(10)), text_signature = "(path, frames, delay_cs=10)")]
fn save_gif(path: PathArg, frames: Vec<PyReadonlyArrayDyn<'_, u8>>, delay_cs: DelayArg) -> PyResult<()> {
    let (path, delay_cs) = (path.0, delay_cs.0);
    let mut fs = Vec::with_capacity(frames.len());
    for (k, a) in frames.iter().enumerate() {
        let s = a.shape();
        if s.len() != 3 || s[2] != 3 {
            return Err(BufferError::new_err(format!("frame {k} has shape {s:?}, expected (H, W, 3)")));
        }
        fs.push(Frame { width: s[1], height: s[0], data: a.as_array().iter().copied().collect() });
    }
    mate_envs::render::write_gif(&path, &fs, delay_cs).py()
}

/// The message of every call on an env that another call is still using.
const IN_USE: &str =
    "this env is in use by another thread (a call on it has not returned); envs are not thread-safe: use one env per thread";

/// Take the lock of an env's state without waiting: a second thread (or a re-entrant call from
/// a callback) gets a LifecycleError instead of blocking or of pyo3's bare "Already borrowed".
fn lock<T>(m: &Mutex<T>) -> PyResult<MutexGuard<'_, T>> {
    match m.try_lock() {
        Ok(guard) => Ok(guard),
        Err(TryLockError::WouldBlock) => Err(LifecycleError::new_err(IN_USE)),
        Err(TryLockError::Poisoned(_)) => Err(LifecycleError::new_err("an internal error left this env unusable; create a new one")),
    }
}

/// An integer argument: a Python int or anything with `__index__` (numpy integers), within
/// `min..=max`. A bool (an int to Python, but `seed=True` is a slip), a float, a string or an
/// out-of-range value is a ConfigError naming the argument, what it got and `valid` (the range
/// to state; it may be narrower than `min..=max` when a later check gives its own message).
fn int_arg(obj: &Bound<'_, PyAny>, name: &str, (min, max): (u64, u64), valid: &str) -> PyResult<u64> {
    let shown = || obj.repr().map(|r| r.to_string()).unwrap_or_else(|_| "?".into());
    let ty = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into());
    // Python's bool, numpy's bool_ (named `bool` since numpy 2)
    if obj.is_instance_of::<PyBool>() || ty == "bool" || ty == "bool_" {
        return Err(ConfigError::new_err(format!("{name} must be an integer in {valid}, got the bool {}", shown())));
    }
    let int = if obj.is_instance_of::<PyInt>() {
        obj.clone()
    } else {
        let index = obj.py().import("operator")?.getattr("index")?;
        index.call1((obj,)).map_err(|_| ConfigError::new_err(format!("{name} must be an integer in {valid}, got {ty} {}", shown())))?
    };
    match int.extract::<u64>() {
        Ok(v) if (min..=max).contains(&v) => Ok(v),
        _ => Err(ConfigError::new_err(format!("{name} must be in {valid}, got {}", shown()))),
    }
}

/// An optional [`int_arg`] (`None` passes).
fn opt_int_arg(obj: Option<&Bound<'_, PyAny>>, name: &str, bounds: (u64, u64), valid: &str) -> PyResult<Option<u64>> {
    obj.map(|o| int_arg(o, name, bounds, valid)).transpose()
}

/// A seed: any integer in `0..=2^64 - 1`.
fn seed_arg(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<u64>> {
    opt_int_arg(obj, "seed", (0, u64::MAX), "0..=18446744073709551615")
}

/// A list of [`int_arg`]s (`name[i]` in messages).
fn int_list(obj: &Bound<'_, PyAny>, name: &str, bounds: (u64, u64), valid: &str) -> PyResult<Vec<u64>> {
    let items: Vec<Bound<'_, PyAny>> =
        obj.extract().map_err(|_| ConfigError::new_err(format!("{name} must be a list of integers in {valid}")))?;
    items.iter().enumerate().map(|(i, x)| int_arg(x, &format!("{name}[{i}]"), bounds, valid)).collect()
}

/// The registered task a task-id argument names. Anything but a string (`make(None)`) is an
/// UnknownTaskError too, listing the ids.
fn task_arg(obj: &Bound<'_, PyAny>) -> PyResult<Arc<TaskSpec>> {
    if let Ok(id) = obj.downcast::<PyString>() {
        return lookup(id.to_str()?);
    }
    let ty = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into());
    let shown = obj.repr().map(|r| r.to_string()).unwrap_or_else(|_| "?".into());
    let ids = registry().lock().expect("registry lock").ids();
    Err(UnknownTaskError::new_err(format!(
        "a task id must be a string, got {ty} {shown}; valid task ids are: {} (mate.envs.list_tasks() lists them with their sizes)",
        ids.join(", ")
    )))
}

/// A single environment instance of a task.
///
/// Not thread-safe: use one env per thread. A call made while another call on the same env has
/// not returned (from another thread) raises LifecycleError ("in use by another thread") and
/// changes nothing.
#[pyclass(module = "mate._core", name = "Env", frozen)]
struct PyEnv {
    /// The task, fixed for the instance's life: sizes are read without the lock.
    task: Arc<TaskSpec>,
    state: Mutex<EnvState>,
}

/// What a [`PyEnv`] changes, behind its lock.
struct EnvState {
    env: TaskEnv,
    rewards: Vec<f64>,
}

impl PyEnv {
    fn wrap(env: TaskEnv) -> PyEnv {
        let n = env.dims().n_agents;
        PyEnv { task: env.task().clone(), state: Mutex::new(EnvState { env, rewards: vec![0.0; n] }) }
    }
    fn lock(&self) -> PyResult<MutexGuard<'_, EnvState>> {
        lock(&self.state)
    }
}

/// The (N, D) observation array of `buf`.
fn obs_array(py: Python<'_>, d: mate_envs::Dims, buf: Vec<f32>) -> Bound<'_, PyArray2<f32>> {
    Array2::from_shape_vec((d.n_agents, d.obs_dim), buf).expect("shape").into_pyarray(py)
}

/// Current observations of `env`, copied out (so no numpy object is made under the lock).
fn obs_of(env: &TaskEnv) -> PyResult<Vec<f32>> {
    let d = env.dims();
    let mut buf = vec![0f32; d.n_agents * d.obs_dim];
    env.write_obs(&mut buf).py()?;
    Ok(buf)
}

type StepResult<'py> = (Bound<'py, PyArray2<f32>>, Bound<'py, PyArray1<f64>>, bool, bool);

#[pymethods]
impl PyEnv {
    #[new]
    #[pyo3(signature = (task_id, seed = None, variant = None))]
    fn new(task_id: &Bound<'_, PyAny>, seed: Option<&Bound<'_, PyAny>>, variant: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let task = task_arg(task_id)?;
        let seed = seed_arg(seed)?;
        let valid = format!("0..={}", task.variants.len() - 1);
        let variant = opt_int_arg(variant, "variant", (0, u64::MAX), &valid)?;
        let mut env = TaskEnv::new(task, Rng::new(seed_or_random(seed))).py()?;
        env.set_fixed_variant(variant.map(|v| usize::try_from(v).unwrap_or(usize::MAX))).py()?;
        Ok(PyEnv::wrap(env))
    }

    /// Task id.
    #[getter]
    fn task_id(&self) -> String {
        self.task.id.clone()
    }
    #[getter]
    fn n_agents(&self) -> usize {
        self.task.dims.n_agents
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.task.dims.obs_dim
    }
    #[getter]
    fn n_actions(&self) -> usize {
        self.task.dims.n_actions
    }
    #[getter]
    fn episode_limit(&self) -> u32 {
        self.task.dims.episode_limit
    }
    /// Variant index of the current episode.
    #[getter]
    fn variant(&self) -> PyResult<usize> {
        Ok(self.lock()?.env.variant())
    }
    /// Steps in the current episode.
    #[getter]
    fn episode_length(&self) -> PyResult<u32> {
        Ok(self.lock()?.env.episode_length())
    }
    /// Per-agent returns of the current episode.
    #[getter]
    fn episode_returns(&self) -> PyResult<Vec<f64>> {
        Ok(self.lock()?.env.episode_returns().to_vec())
    }

    /// Start an episode; returns observations (N, D) float32. With a seed (an integer in
    /// 0..=2^64 - 1) the episode is a function of the seed alone: the instance starts over as a
    /// fresh one built with that seed would, whatever it did before.
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(&self, py: Python<'py>, seed: Option<&Bound<'py, PyAny>>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let seed = seed_arg(seed)?;
        let buf = {
            let mut s = self.lock()?;
            match seed {
                Some(seed) => s.env.reset_seeded(Rng::new(seed)).py()?,
                None => s.env.reset().py()?,
            }
            obs_of(&s.env)?
        };
        Ok(obs_array(py, self.task.dims, buf))
    }

    /// Current observations (N, D) float32.
    fn obs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let buf = obs_of(&self.lock()?.env)?;
        Ok(obs_array(py, self.task.dims, buf))
    }

    /// Apply a joint action (N integers); returns (obs (N, D) f32, rewards (N,) f64,
    /// terminated, truncated). Invalid input raises and leaves the env unchanged.
    fn step<'py>(&self, py: Python<'py>, actions: &Bound<'py, PyAny>) -> PyResult<StepResult<'py>> {
        let acts = actions_from(actions, &[self.task.dims.n_agents])?;
        let (buf, rewards, status) = {
            let mut s = self.lock()?;
            let EnvState { env, rewards } = &mut *s;
            let status = env.step(&acts, rewards).py()?;
            (obs_of(env)?, rewards.clone(), status)
        };
        Ok((obs_array(py, self.task.dims, buf), Array1::from_vec(rewards).into_pyarray(py), status.terminated, status.truncated))
    }

    /// Like `step`, but the in-step random decisions are scripted: `picks` are the shelves that
    /// become new RWARE requests (in delivery order), `orders` the BPUSH agent orders. Raises
    /// StateError if the script does not fit what the env asked for.
    #[pyo3(signature = (actions, picks = None, orders = None))]
    fn step_scripted<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
        picks: Option<&Bound<'py, PyAny>>,
        orders: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<StepResult<'py>> {
        let acts = actions_from(actions, &[self.task.dims.n_agents])?;
        let u32s = (0, u64::from(u32::MAX));
        let picks: Vec<u32> = match picks {
            Some(p) => int_list(p, "picks", u32s, "0..=4294967295")?.into_iter().map(|v| v as u32).collect(),
            None => Vec::new(),
        };
        let mut order_lists = Vec::new();
        if let Some(o) = orders {
            let lists: Vec<Bound<'py, PyAny>> =
                o.extract().map_err(|_| ConfigError::new_err("orders must be a list of lists of agent indices"))?;
            // whether each is a permutation of the agents is the script's check (a StateError)
            let valid = format!("0..={}", self.task.dims.n_agents - 1);
            for (i, l) in lists.iter().enumerate() {
                let order = int_list(l, &format!("orders[{i}]"), (0, usize::MAX as u64), &valid)?;
                order_lists.push(order.into_iter().map(|v| v as usize).collect::<Vec<usize>>());
            }
        }
        let mut chance = mate_envs::ScriptedChance::new(picks, order_lists);
        let (buf, rewards, status) = {
            let mut s = self.lock()?;
            let EnvState { env, rewards } = &mut *s;
            let status = env.step_with_chance(&acts, &mut chance, rewards).py()?;
            (obs_of(env)?, rewards.clone(), status)
        };
        if let Some(e) = chance.error {
            return Err(StateError::new_err(format!("scripted step: {e}")));
        }
        if !chance.picks.is_empty() || !chance.orders.is_empty() {
            return Err(StateError::new_err(format!(
                "scripted step left {} picks and {} orders unused",
                chance.picks.len(),
                chance.orders.len()
            )));
        }
        Ok((obs_array(py, self.task.dims, buf), Array1::from_vec(rewards).into_pyarray(py), status.terminated, status.truncated))
    }

    /// Put the env into an explicit domain state (the golden-fixture schema of
    /// `tests/golden/README.md`) and mark the episode running. Raises StateError and changes
    /// nothing if the state is invalid.
    fn set_env_state(&self, py: Python<'_>, state: &Bound<'_, PyAny>) -> PyResult<()> {
        let v = py_to_json(py, state)?;
        self.lock()?.env.set_env_state(&v).py()
    }

    /// (H, W, 3) uint8 picture of the current state.
    fn render_rgb<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let frame = self.lock()?.env.render_rgb().py()?;
        Ok(frame_to_numpy(py, frame))
    }
    /// Text picture of the current state.
    fn render_text(&self) -> PyResult<String> {
        self.lock()?.env.render_text().py()
    }
    /// Pickle support: the task definition and the full state (generator, variant, episode
    /// statistics, lifecycle phase), so the unpickled env continues exactly as this one would.
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let state = self.lock()?.env.state();
        let payload = json!({"format": ENV_PICKLE_FORMAT, "task": task_payload(&self.task), "state": state});
        let restore = py.import("mate._core")?.getattr("_restore_env")?;
        Ok((restore, (PyBytes::new(py, &serde_json::to_vec(&payload).expect("json")),)))
    }
    /// An independent copy (a shallow copy would share the native env, so both copies are deep).
    fn __copy__(&self) -> PyResult<Self> {
        let s = self.lock()?;
        Ok(PyEnv { task: self.task.clone(), state: Mutex::new(EnvState { env: s.env.clone(), rewards: s.rewards.clone() }) })
    }
    /// An independent copy with the same full state.
    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> PyResult<Self> {
        self.__copy__()
    }
    /// The full state (task, variant, generator, episode statistics, env state) as a dict.
    fn get_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let state = self.lock()?.env.state();
        json_to_py(py, &state)
    }
    /// Restore a state from `get_state`. Every field is checked first (the episode length
    /// against the task's episode limit, positions and counts against the task's sizes); an
    /// invalid state raises StateError and leaves the env exactly as it was.
    fn set_state(&self, py: Python<'_>, state: &Bound<'_, PyAny>) -> PyResult<()> {
        let v = py_to_json(py, state)?;
        self.lock()?.env.set_state(&v).py()
    }
    /// The domain env's own state (the golden-fixture schema).
    fn get_env_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let state = mate_envs::Env::state(self.lock()?.env.env());
        json_to_py(py, &state)
    }
    /// Close; later calls raise LifecycleError.
    fn close(&self) -> PyResult<()> {
        self.lock()?.env.close();
        Ok(())
    }
}

/// E instances of a task, stepped together into caller-owned numpy buffers.
///
/// Not thread-safe: use one vector env per thread. `step` and `reset` release the GIL while the
/// envs run; a call made meanwhile from another thread raises LifecycleError ("in use by
/// another thread") and changes nothing.
#[pyclass(module = "mate._core", name = "VecEnv", frozen)]
struct PyVecEnv {
    /// The task and the sizes, fixed for the vector env's life: read without the lock.
    task: Arc<TaskSpec>,
    num_envs: usize,
    autoreset: bool,
    inner: Mutex<VecEnv>,
}

impl PyVecEnv {
    fn wrap(inner: VecEnv) -> PyVecEnv {
        PyVecEnv {
            task: inner.envs()[0].task().clone(),
            num_envs: inner.num_envs(),
            autoreset: inner.autoreset() == AutoReset::SameStep,
            inner: Mutex::new(inner),
        }
    }
    fn lock(&self) -> PyResult<MutexGuard<'_, VecEnv>> {
        lock(&self.inner)
    }
    /// An env index argument: an integer in `0..num_envs`.
    fn index_arg(&self, index: &Bound<'_, PyAny>) -> PyResult<usize> {
        let last = self.num_envs as u64 - 1;
        Ok(int_arg(index, "index", (0, last), &format!("0..={last} (the env indices)"))? as usize)
    }
}

/// A caller-owned output buffer, checked before anything is written: a numpy array of dtype `T`,
/// exactly `shape`, C-contiguous (a Fortran-ordered array is contiguous too, but its element
/// order would scramble the rows), writable, and not overlapping another buffer of the same call.
fn out_buffer<'py, T: Element, D: Dimension>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    dtype: &str,
    shape: &[usize],
) -> PyResult<PyReadwriteArray<'py, T, D>> {
    let Ok(untyped) = obj.downcast::<PyUntypedArray>() else {
        let ty = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into());
        return Err(BufferError::new_err(format!("{name} must be a numpy array of dtype {dtype} and shape {shape:?}, got {ty}")));
    };
    let got_dtype = untyped.dtype().to_string();
    if untyped.shape() != shape || got_dtype != dtype {
        return Err(BufferError::new_err(format!(
            "{name} must have dtype {dtype} and shape {shape:?}, got dtype {got_dtype} and shape {:?}",
            untyped.shape()
        )));
    }
    if !untyped.is_c_contiguous() {
        return Err(BufferError::new_err(format!(
            "{name} must be C-contiguous (row-major); got a Fortran-ordered or strided array; pass np.ascontiguousarray(...) or a fresh np.zeros({shape:?}, dtype={dtype})"
        )));
    }
    let typed = obj
        .downcast::<PyArray<T, D>>()
        .map_err(|_| BufferError::new_err(format!("{name} must have dtype {dtype} and shape {shape:?}, got dtype {got_dtype}")))?;
    typed.try_readwrite().map_err(|e| match e {
        BorrowError::NotWriteable => {
            BufferError::new_err(format!("{name} is read-only (its WRITEABLE flag is off); pass a writable array of dtype {dtype}"))
        }
        _ => BufferError::new_err(format!(
            "{name} shares memory with another buffer of this call (for example final_obs = obs), or another call is writing into it right now; give each buffer its own array"
        )),
    })
}

fn slice_of<'a, T: Element, D: Dimension>(a: &'a mut PyReadwriteArray<'_, T, D>, name: &str) -> PyResult<&'a mut [T]> {
    // Checked C-contiguous by `out_buffer`, so this cannot fail; keep the error typed anyway.
    a.as_slice_mut().map_err(|_| BufferError::new_err(format!("{name} must be C-contiguous")))
}

#[pymethods]
impl PyVecEnv {
    #[new]
    #[pyo3(signature = (task_id, num_envs, seed = None, autoreset = FlagArg(true)), text_signature = "(task_id, num_envs, seed=None, autoreset=True)")]
    fn new(task_id: &Bound<'_, PyAny>, num_envs: &Bound<'_, PyAny>, seed: Option<&Bound<'_, PyAny>>, autoreset: FlagArg) -> PyResult<Self> {
        let autoreset = autoreset.0;
        let task = task_arg(task_id)?;
        // zero and counts over the limit get the vector env's own messages
        let valid = format!("1..={}", mate_envs::vector::MAX_NUM_ENVS);
        let num_envs = usize::try_from(int_arg(num_envs, "num_envs", (0, u64::MAX), &valid)?).unwrap_or(usize::MAX);
        let seed = seed_arg(seed)?;
        let mode = if autoreset { AutoReset::SameStep } else { AutoReset::Disabled };
        Ok(PyVecEnv::wrap(VecEnv::new(task, num_envs, seed_or_random(seed), mode).py()?))
    }
    #[getter]
    fn task_id(&self) -> String {
        self.task.id.clone()
    }
    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }
    #[getter]
    fn n_agents(&self) -> usize {
        self.task.dims.n_agents
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.task.dims.obs_dim
    }
    #[getter]
    fn n_actions(&self) -> usize {
        self.task.dims.n_actions
    }
    #[getter]
    fn episode_limit(&self) -> u32 {
        self.task.dims.episode_limit
    }
    #[getter]
    fn autoreset(&self) -> bool {
        self.autoreset
    }

    /// Reset all envs into `obs` (E, N, D) float32. With a seed (an integer in 0..=2^64 - 1),
    /// env `i` starts over from stream `i` of the seed, as in a fresh vector env.
    #[pyo3(signature = (obs, seed = None))]
    fn reset(&self, py: Python<'_>, obs: &Bound<'_, PyAny>, seed: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        let seed = seed_arg(seed)?;
        let d = self.task.dims;
        let mut inner = self.lock()?;
        let mut obs = out_buffer::<f32, Ix3>(obs, "obs", "float32", &[self.num_envs, d.n_agents, d.obs_dim])?;
        let o = slice_of(&mut obs, "obs")?;
        let inner = &mut *inner;
        py.detach(|| inner.reset(seed, o)).py()
    }

    /// Write every env's current observations into `obs` (E, N, D) float32.
    fn write_obs(&self, obs: &Bound<'_, PyAny>) -> PyResult<()> {
        let d = self.task.dims;
        let inner = self.lock()?;
        let mut obs = out_buffer::<f32, Ix3>(obs, "obs", "float32", &[self.num_envs, d.n_agents, d.obs_dim])?;
        inner.write_obs(slice_of(&mut obs, "obs")?).py()
    }

    /// Reset env `index` and write its (N, D) observation into `obs_row`.
    fn reset_env(&self, index: &Bound<'_, PyAny>, obs_row: &Bound<'_, PyAny>) -> PyResult<()> {
        let index = self.index_arg(index)?;
        let d = self.task.dims;
        let mut inner = self.lock()?;
        let mut row = out_buffer::<f32, Ix2>(obs_row, "obs_row", "float32", &[d.n_agents, d.obs_dim])?;
        inner.reset_env(index, slice_of(&mut row, "obs_row")?).py()
    }

    /// Step all envs with `actions` (E, N) integers, writing every output in place. The GIL is
    /// released while the envs step. Invalid input (actions or buffers) raises before any env
    /// moves or any buffer is written.
    #[allow(clippy::too_many_arguments)]
    fn step(
        &self,
        py: Python<'_>,
        actions: &Bound<'_, PyAny>,
        obs: &Bound<'_, PyAny>,
        rewards: &Bound<'_, PyAny>,
        terminated: &Bound<'_, PyAny>,
        truncated: &Bound<'_, PyAny>,
        final_obs: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let d = self.task.dims;
        let e = self.num_envs;
        let acts = actions_from(actions, &[e, d.n_agents])?;
        // the env first: a second thread stepping the same env with the same buffers is told
        // the env is in use, not that its buffers overlap
        let mut inner = self.lock()?;
        let (obs_shape, rew_shape) = ([e, d.n_agents, d.obs_dim], [e, d.n_agents]);
        let mut obs = out_buffer::<f32, Ix3>(obs, "obs", "float32", &obs_shape)?;
        let mut rewards = out_buffer::<f32, Ix2>(rewards, "rewards", "float32", &rew_shape)?;
        let mut terminated = out_buffer::<bool, Ix1>(terminated, "terminated", "bool", &[e])?;
        let mut truncated = out_buffer::<bool, Ix1>(truncated, "truncated", "bool", &[e])?;
        let mut final_obs = out_buffer::<f32, Ix3>(final_obs, "final_obs", "float32", &obs_shape)?;
        let bufs = StepBuffers {
            obs: slice_of(&mut obs, "obs")?,
            rewards: slice_of(&mut rewards, "rewards")?,
            terminated: slice_of(&mut terminated, "terminated")?,
            truncated: slice_of(&mut truncated, "truncated")?,
            final_obs: slice_of(&mut final_obs, "final_obs")?,
        };
        let inner = &mut *inner;
        py.detach(|| inner.step(&acts, bufs)).py()
    }

    /// Variant index of each env's current episode.
    fn variants(&self) -> PyResult<Vec<usize>> {
        Ok(self.lock()?.variants())
    }
    /// Pin (or with None release) the variant of all following episodes.
    #[pyo3(signature = (variant = None))]
    fn set_fixed_variant(&self, variant: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        let valid = format!("0..={}", self.task.variants.len() - 1);
        let variant = opt_int_arg(variant, "variant", (0, u64::MAX), &valid)?;
        self.lock()?.set_fixed_variant(variant.map(|v| usize::try_from(v).unwrap_or(usize::MAX))).py()
    }
    /// Episodes finished since the last call, as dicts.
    fn pop_episodes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let eps = self.lock()?.pop_episodes();
        let items = eps
            .into_iter()
            .map(|e| {
                let d = PyDict::new(py);
                d.set_item("env", e.env)?;
                d.set_item("return", e.agent_returns.iter().sum::<f64>())?;
                d.set_item("agent_returns", e.agent_returns)?;
                d.set_item("length", e.length)?;
                d.set_item("variant", e.variant)?;
                d.set_item("terminated", e.terminated)?;
                Ok(d)
            })
            .collect::<PyResult<Vec<_>>>()?;
        PyList::new(py, items)
    }
    /// Per-env states (list of dicts).
    fn get_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let states = self.lock()?.state();
        json_to_py(py, &serde_json::Value::Array(states))
    }
    /// Restore per-env states (all or nothing: every field of every state is checked first, and
    /// on StateError no env has changed).
    fn set_state(&self, py: Python<'_>, states: &Bound<'_, PyAny>) -> PyResult<()> {
        let v = py_to_json(py, states)?;
        let arr = v.as_array().ok_or_else(|| StateError::new_err("vector env state must be a list"))?;
        self.lock()?.set_state(arr).py()
    }
    /// (H, W, 3) uint8 picture of env `index`.
    #[pyo3(signature = (index = None))]
    fn render_rgb<'py>(&self, py: Python<'py>, index: Option<&Bound<'py, PyAny>>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let index = index.map(|i| self.index_arg(i)).transpose()?.unwrap_or(0);
        let frame = self.lock()?.envs()[index].render_rgb().py()?;
        Ok(frame_to_numpy(py, frame))
    }
    /// Text picture of env `index`.
    #[pyo3(signature = (index = None))]
    fn render_text(&self, index: Option<&Bound<'_, PyAny>>) -> PyResult<String> {
        let index = index.map(|i| self.index_arg(i)).transpose()?.unwrap_or(0);
        self.lock()?.envs()[index].render_text().py()
    }
    /// Pickle support: the task definition, the autoreset mode, every env's full state and the
    /// finished episodes not yet popped.
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let snapshot = self.lock()?.snapshot();
        let payload = json!({"format": VEC_PICKLE_FORMAT, "task": task_payload(&self.task), "state": snapshot});
        let restore = py.import("mate._core")?.getattr("_restore_vec_env")?;
        Ok((restore, (PyBytes::new(py, &serde_json::to_vec(&payload).expect("json")),)))
    }
    /// An independent copy (never a second handle on the same envs).
    fn __copy__(&self) -> PyResult<Self> {
        let inner = self.lock()?.clone();
        Ok(PyVecEnv::wrap(inner))
    }
    /// An independent copy with the same full state.
    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> PyResult<Self> {
        self.__copy__()
    }
    /// Close all envs.
    fn close(&self) -> PyResult<()> {
        self.lock()?.close();
        Ok(())
    }
}

const ENV_PICKLE_FORMAT: &str = "mate-env-pickle-v1";
const VEC_PICKLE_FORMAT: &str = "mate-vecenv-pickle-v1";

/// What a pickle stores about its task: enough to register it in a fresh process (a task from a
/// task file, unpickled in a spawned worker) and to notice a different task under the same id.
fn task_payload(t: &TaskSpec) -> serde_json::Value {
    json!({"id": t.id, "description": t.description, "variants": t.variants, "source": t.source})
}

/// The task a pickle refers to: the registered one if it has the same variants, registered from
/// the pickle if the id is unknown here, a StateError if the id names a different task.
fn task_from_payload(v: &serde_json::Value) -> PyResult<Arc<TaskSpec>> {
    let bad = |m: String| StateError::new_err(format!("cannot unpickle the env: {m}"));
    let id = v.get("id").and_then(|x| x.as_str()).ok_or_else(|| bad("the task has no id".into()))?;
    let variants: Vec<Variant> = serde_json::from_value(v.get("variants").cloned().unwrap_or_default())
        .map_err(|e| bad(format!("task {id:?} has unreadable variants: {e}")))?;
    let mut reg = registry().lock().expect("registry lock");
    if let Ok(t) = reg.get(id) {
        if t.variants != variants {
            return Err(bad(format!(
                "task {id:?} is registered in this process with different variants than the pickled env's; register the same task definition"
            )));
        }
        return Ok(t);
    }
    let description = v.get("description").and_then(|x| x.as_str()).unwrap_or_default();
    let source = v.get("source").and_then(|x| x.as_str()).unwrap_or("pickle");
    reg.add(TaskSpec::new(id, description, variants, source).py()?).py()?;
    reg.get(id).py()
}

fn parse_pickle(payload: &[u8], format: &str) -> PyResult<(Arc<TaskSpec>, serde_json::Value)> {
    let bad = |m: String| StateError::new_err(format!("cannot unpickle the env: {m}"));
    let mut v: serde_json::Value = serde_json::from_slice(payload).map_err(|e| bad(format!("the payload is not valid JSON ({e})")))?;
    let got = v.get("format").and_then(|f| f.as_str()).unwrap_or("<none>");
    if got != format {
        return Err(bad(format!("format {got:?}, expected {format:?} (pickled by a different mate version?)")));
    }
    let task = task_from_payload(v.get("task").ok_or_else(|| bad("no task".into()))?)?;
    Ok((task, v.get_mut("state").map(serde_json::Value::take).unwrap_or_default()))
}

/// The bytes of a pickle payload; anything else is a StateError.
fn pickle_bytes<'a>(payload: &'a Bound<'_, PyAny>) -> PyResult<&'a [u8]> {
    match payload.downcast::<PyBytes>() {
        Ok(b) => Ok(b.as_bytes()),
        Err(_) => Err(StateError::new_err(format!("cannot unpickle the env: the payload must be bytes, got {}", describe(payload)))),
    }
}

/// Rebuild an `Env` from its `__reduce__` payload (used by pickle).
#[pyfunction]
fn _restore_env(payload: &Bound<'_, PyAny>) -> PyResult<PyEnv> {
    let (task, state) = parse_pickle(pickle_bytes(payload)?, ENV_PICKLE_FORMAT)?;
    Ok(PyEnv::wrap(TaskEnv::from_snapshot(task, &state).py()?))
}

/// Rebuild a `VecEnv` from its `__reduce__` payload (used by pickle).
#[pyfunction]
fn _restore_vec_env(payload: &Bound<'_, PyAny>) -> PyResult<PyVecEnv> {
    let (task, state) = parse_pickle(pickle_bytes(payload)?, VEC_PICKLE_FORMAT)?;
    Ok(PyVecEnv::wrap(VecEnv::from_snapshot(task, &state).py()?))
}

/// The compiled module.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::check_classes(m.py())?;
    m.add_class::<PyEnv>()?;
    m.add_class::<PyVecEnv>()?;
    m.add_function(wrap_pyfunction!(list_tasks, m)?)?;
    m.add_function(wrap_pyfunction!(task_info, m)?)?;
    m.add_function(wrap_pyfunction!(bundle_contract, m)?)?;
    m.add_function(wrap_pyfunction!(register_task_file, m)?)?;
    m.add_function(wrap_pyfunction!(register_tasks, m)?)?;
    m.add_function(wrap_pyfunction!(register_task_definition, m)?)?;
    m.add_function(wrap_pyfunction!(save_gif, m)?)?;
    m.add_function(wrap_pyfunction!(_restore_env, m)?)?;
    m.add_function(wrap_pyfunction!(_restore_vec_env, m)?)?;
    m.add("MAX_NUM_ENVS", mate_envs::vector::MAX_NUM_ENVS)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
