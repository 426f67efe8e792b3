//! `mate._core`: the compiled half of the `mate` Python package.
//!
//! Thin wrappers only: arguments are converted and checked while holding the GIL, then the
//! environment work runs with the GIL released, writing straight into numpy buffers that Python
//! owns. Game rules live in `mate-envs`; Python adapters (PettingZoo, the vector wrapper) live in
//! `python/mate/envs.py`.

mod errors;

use errors::{BufferError, ConfigError, IntoPy, InvalidActionError, StateError, TaskFileError};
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
use pyo3::types::{PyBytes, PyDict, PyList};
use serde_json::json;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, OnceLock};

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
fn task_info<'py>(py: Python<'py>, task_id: &str) -> PyResult<Bound<'py, PyDict>> {
    task_dict(py, &*lookup(task_id)?)
}

/// Register the tasks of a `.toml` or `.json` task file (all or none); returns their ids.
#[pyfunction]
fn register_task_file(path: PathBuf) -> PyResult<Vec<String>> {
    registry().lock().expect("registry lock").load_task_file(&path).py()
}

/// Register tasks from text in `format` ("toml" or "json"); returns their ids.
#[pyfunction]
#[pyo3(signature = (text, format = "toml"))]
fn register_tasks(text: &str, format: &str) -> PyResult<Vec<String>> {
    let fmt = match format {
        "toml" => TaskFileFormat::Toml,
        "json" => TaskFileFormat::Json,
        other => return Err(TaskFileError::new_err(format!("unknown task format {other:?}; use \"toml\" or \"json\""))),
    };
    registry().lock().expect("registry lock").load_task_text(text, fmt, "<text>").py()
}

/// Write RGB frames (each an (H, W, 3) uint8 array, all the same size) as a looping GIF.
#[pyfunction]
#[pyo3(signature = (path, frames, delay_cs = 10))]
fn save_gif(path: PathBuf, frames: Vec<PyReadonlyArrayDyn<'_, u8>>, delay_cs: u16) -> PyResult<()> {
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

/// A single environment instance of a task.
#[pyclass(module = "mate._core", name = "Env")]
struct PyEnv {
    inner: TaskEnv,
    rewards: Vec<f64>,
}

#[pymethods]
impl PyEnv {
    #[new]
    #[pyo3(signature = (task_id, seed = None, variant = None))]
    fn new(task_id: &str, seed: Option<u64>, variant: Option<usize>) -> PyResult<Self> {
        let task = lookup(task_id)?;
        let n = task.dims.n_agents;
        let mut inner = TaskEnv::new(task, Rng::new(seed_or_random(seed))).py()?;
        inner.set_fixed_variant(variant).py()?;
        Ok(PyEnv { inner, rewards: vec![0.0; n] })
    }

    /// Task id.
    #[getter]
    fn task_id(&self) -> String {
        self.inner.task().id.clone()
    }
    #[getter]
    fn n_agents(&self) -> usize {
        self.inner.dims().n_agents
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.inner.dims().obs_dim
    }
    #[getter]
    fn n_actions(&self) -> usize {
        self.inner.dims().n_actions
    }
    #[getter]
    fn episode_limit(&self) -> u32 {
        self.inner.dims().episode_limit
    }
    /// Variant index of the current episode.
    #[getter]
    fn variant(&self) -> usize {
        self.inner.variant()
    }
    /// Steps in the current episode.
    #[getter]
    fn episode_length(&self) -> u32 {
        self.inner.episode_length()
    }
    /// Per-agent returns of the current episode.
    #[getter]
    fn episode_returns(&self) -> Vec<f64> {
        self.inner.episode_returns().to_vec()
    }

    /// Start an episode (re-seeding if `seed` is given); returns observations (N, D) float32.
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        if let Some(s) = seed {
            self.inner.reseed(Rng::new(s)).py()?;
        }
        self.inner.reset().py()?;
        self.obs(py)
    }

    /// Current observations (N, D) float32.
    fn obs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let d = self.inner.dims();
        let mut buf = vec![0f32; d.n_agents * d.obs_dim];
        self.inner.write_obs(&mut buf).py()?;
        Ok(Array2::from_shape_vec((d.n_agents, d.obs_dim), buf).expect("shape").into_pyarray(py))
    }

    /// Apply a joint action (N integers); returns (obs (N, D) f32, rewards (N,) f64,
    /// terminated, truncated). Invalid input raises and leaves the env unchanged.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyArray2<f32>>, Bound<'py, PyArray1<f64>>, bool, bool)> {
        let acts = actions_from(actions, &[self.inner.dims().n_agents])?;
        let status = self.inner.step(&acts, &mut self.rewards).py()?;
        let obs = self.obs(py)?;
        Ok((obs, Array1::from_vec(self.rewards.clone()).into_pyarray(py), status.terminated, status.truncated))
    }

    /// Like `step`, but the in-step random decisions are scripted: `picks` are the shelves that
    /// become new RWARE requests (in delivery order), `orders` the BPUSH agent orders. Raises
    /// StateError if the script does not fit what the env asked for.
    #[allow(clippy::type_complexity)]
    #[pyo3(signature = (actions, picks = Vec::new(), orders = Vec::new()))]
    fn step_scripted<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
        picks: Vec<u32>,
        orders: Vec<Vec<usize>>,
    ) -> PyResult<(Bound<'py, PyArray2<f32>>, Bound<'py, PyArray1<f64>>, bool, bool)> {
        let acts = actions_from(actions, &[self.inner.dims().n_agents])?;
        let mut chance = mate_envs::ScriptedChance::new(picks, orders);
        let status = self.inner.step_with_chance(&acts, &mut chance, &mut self.rewards).py()?;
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
        let obs = self.obs(py)?;
        Ok((obs, Array1::from_vec(self.rewards.clone()).into_pyarray(py), status.terminated, status.truncated))
    }

    /// Put the env into an explicit domain state (the golden-fixture schema of
    /// `tests/golden/README.md`) and mark the episode running.
    fn set_env_state(&mut self, py: Python<'_>, state: &Bound<'_, PyAny>) -> PyResult<()> {
        let v = py_to_json(py, state)?;
        self.inner.set_env_state(&v).py()
    }

    /// (H, W, 3) uint8 picture of the current state.
    fn render_rgb<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        Ok(frame_to_numpy(py, self.inner.render_rgb().py()?))
    }
    /// Text picture of the current state.
    fn render_text(&self) -> PyResult<String> {
        self.inner.render_text().py()
    }
    /// Pickle support: the task definition and the full state (generator, variant, episode
    /// statistics, lifecycle phase), so the unpickled env continues exactly as this one would.
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let payload = json!({"format": ENV_PICKLE_FORMAT, "task": task_payload(self.inner.task()), "state": self.inner.state()});
        let restore = py.import("mate._core")?.getattr("_restore_env")?;
        Ok((restore, (PyBytes::new(py, &serde_json::to_vec(&payload).expect("json")),)))
    }
    /// An independent copy (a shallow copy would share the native env, so both copies are deep).
    fn __copy__(&self) -> Self {
        PyEnv { inner: self.inner.clone(), rewards: self.rewards.clone() }
    }
    /// An independent copy with the same full state.
    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> Self {
        self.__copy__()
    }
    /// The full state (task, variant, generator, episode statistics, env state) as a dict.
    fn get_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        json_to_py(py, &self.inner.state())
    }
    /// Restore a state from `get_state`; raises StateError and changes nothing if invalid.
    fn set_state(&mut self, py: Python<'_>, state: &Bound<'_, PyAny>) -> PyResult<()> {
        let v = py_to_json(py, state)?;
        self.inner.set_state(&v).py()
    }
    /// The domain env's own state (the golden-fixture schema).
    fn get_env_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        json_to_py(py, &mate_envs::Env::state(self.inner.env()))
    }
    /// Close; later calls raise LifecycleError.
    fn close(&mut self) {
        self.inner.close();
    }
}

/// E instances of a task, stepped together into caller-owned numpy buffers.
#[pyclass(module = "mate._core", name = "VecEnv")]
struct PyVecEnv {
    inner: VecEnv,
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
            "{name} shares memory with another buffer of this call (for example final_obs = obs); give each buffer its own array"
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
    #[pyo3(signature = (task_id, num_envs, seed = None, autoreset = true))]
    fn new(task_id: &str, num_envs: usize, seed: Option<u64>, autoreset: bool) -> PyResult<Self> {
        let task = lookup(task_id)?;
        let mode = if autoreset { AutoReset::SameStep } else { AutoReset::Disabled };
        Ok(PyVecEnv { inner: VecEnv::new(task, num_envs, seed_or_random(seed), mode).py()? })
    }
    #[getter]
    fn task_id(&self) -> String {
        self.inner.envs()[0].task().id.clone()
    }
    #[getter]
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }
    #[getter]
    fn n_agents(&self) -> usize {
        self.inner.dims().n_agents
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.inner.dims().obs_dim
    }
    #[getter]
    fn n_actions(&self) -> usize {
        self.inner.dims().n_actions
    }
    #[getter]
    fn episode_limit(&self) -> u32 {
        self.inner.dims().episode_limit
    }
    #[getter]
    fn autoreset(&self) -> bool {
        self.inner.autoreset() == AutoReset::SameStep
    }

    /// Reset all envs into `obs` (E, N, D) float32, re-seeding if `seed` is given.
    #[pyo3(signature = (obs, seed = None))]
    fn reset(&mut self, py: Python<'_>, obs: &Bound<'_, PyAny>, seed: Option<u64>) -> PyResult<()> {
        let d = self.inner.dims();
        let mut obs = out_buffer::<f32, Ix3>(obs, "obs", "float32", &[self.inner.num_envs(), d.n_agents, d.obs_dim])?;
        let o = slice_of(&mut obs, "obs")?;
        let inner = &mut self.inner;
        py.detach(|| inner.reset(seed, o)).py()
    }

    /// Write every env's current observations into `obs` (E, N, D) float32.
    fn write_obs(&self, obs: &Bound<'_, PyAny>) -> PyResult<()> {
        let d = self.inner.dims();
        let mut obs = out_buffer::<f32, Ix3>(obs, "obs", "float32", &[self.inner.num_envs(), d.n_agents, d.obs_dim])?;
        self.inner.write_obs(slice_of(&mut obs, "obs")?).py()
    }

    /// Reset env `index` and write its (N, D) observation into `obs_row`.
    fn reset_env(&mut self, index: usize, obs_row: &Bound<'_, PyAny>) -> PyResult<()> {
        let d = self.inner.dims();
        let mut row = out_buffer::<f32, Ix2>(obs_row, "obs_row", "float32", &[d.n_agents, d.obs_dim])?;
        self.inner.reset_env(index, slice_of(&mut row, "obs_row")?).py()
    }

    /// Step all envs with `actions` (E, N) integers, writing every output in place. The GIL is
    /// released while the envs step. Invalid input (actions or buffers) raises before any env
    /// moves or any buffer is written.
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        py: Python<'_>,
        actions: &Bound<'_, PyAny>,
        obs: &Bound<'_, PyAny>,
        rewards: &Bound<'_, PyAny>,
        terminated: &Bound<'_, PyAny>,
        truncated: &Bound<'_, PyAny>,
        final_obs: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let d = self.inner.dims();
        let e = self.inner.num_envs();
        let acts = actions_from(actions, &[e, d.n_agents])?;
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
        let inner = &mut self.inner;
        py.detach(|| inner.step(&acts, bufs)).py()
    }

    /// Variant index of each env's current episode.
    fn variants(&self) -> Vec<usize> {
        self.inner.variants()
    }
    /// Pin (or with None release) the variant of all following episodes.
    #[pyo3(signature = (variant = None))]
    fn set_fixed_variant(&mut self, variant: Option<usize>) -> PyResult<()> {
        self.inner.set_fixed_variant(variant).py()
    }
    /// Episodes finished since the last call, as dicts.
    fn pop_episodes<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let eps = self.inner.pop_episodes();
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
        json_to_py(py, &serde_json::Value::Array(self.inner.state()))
    }
    /// Restore per-env states (all or nothing).
    fn set_state(&mut self, py: Python<'_>, states: &Bound<'_, PyAny>) -> PyResult<()> {
        let v = py_to_json(py, states)?;
        let arr = v.as_array().ok_or_else(|| StateError::new_err("vector env state must be a list"))?;
        self.inner.set_state(arr).py()
    }
    /// (H, W, 3) uint8 picture of env `index`.
    #[pyo3(signature = (index = 0))]
    fn render_rgb<'py>(&self, py: Python<'py>, index: usize) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let env = self.inner.envs().get(index).ok_or_else(|| ConfigError::new_err(format!("env index {index} out of range")))?;
        Ok(frame_to_numpy(py, env.render_rgb().py()?))
    }
    /// Text picture of env `index`.
    #[pyo3(signature = (index = 0))]
    fn render_text(&self, index: usize) -> PyResult<String> {
        let env = self.inner.envs().get(index).ok_or_else(|| ConfigError::new_err(format!("env index {index} out of range")))?;
        env.render_text().py()
    }
    /// Pickle support: the task definition, the autoreset mode, every env's full state and the
    /// finished episodes not yet popped.
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let task = self.inner.envs()[0].task();
        let payload = json!({"format": VEC_PICKLE_FORMAT, "task": task_payload(task), "state": self.inner.snapshot()});
        let restore = py.import("mate._core")?.getattr("_restore_vec_env")?;
        Ok((restore, (PyBytes::new(py, &serde_json::to_vec(&payload).expect("json")),)))
    }
    /// An independent copy (never a second handle on the same envs).
    fn __copy__(&self) -> Self {
        PyVecEnv { inner: self.inner.clone() }
    }
    /// An independent copy with the same full state.
    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> Self {
        self.__copy__()
    }
    /// Close all envs.
    fn close(&mut self) {
        self.inner.close();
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

/// Rebuild an `Env` from its `__reduce__` payload (used by pickle).
#[pyfunction]
fn _restore_env(payload: &[u8]) -> PyResult<PyEnv> {
    let (task, state) = parse_pickle(payload, ENV_PICKLE_FORMAT)?;
    let n = task.dims.n_agents;
    Ok(PyEnv { inner: TaskEnv::from_snapshot(task, &state).py()?, rewards: vec![0.0; n] })
}

/// Rebuild a `VecEnv` from its `__reduce__` payload (used by pickle).
#[pyfunction]
fn _restore_vec_env(payload: &[u8]) -> PyResult<PyVecEnv> {
    let (task, state) = parse_pickle(payload, VEC_PICKLE_FORMAT)?;
    Ok(PyVecEnv { inner: VecEnv::from_snapshot(task, &state).py()? })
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
    m.add_function(wrap_pyfunction!(save_gif, m)?)?;
    m.add_function(wrap_pyfunction!(_restore_env, m)?)?;
    m.add_function(wrap_pyfunction!(_restore_vec_env, m)?)?;
    m.add("MAX_NUM_ENVS", mate_envs::vector::MAX_NUM_ENVS)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
