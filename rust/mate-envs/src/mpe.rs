//! MPE cooperative navigation ("zone spread" / "penalty spread"), bit-exact with the paper's code.
//!
//! # What
//!
//! N agents (discs of radius 0.15, mass 1) move on an unbounded plane with N fixed landmarks.
//! Every agent is rewarded with the (shared) negative sum, over landmarks, of the distance to the
//! closest agent, mixed with a local penalty for every agent it overlaps. The paper uses N = 3,
//! landmarks in U[−2, 2]² and a collision penalty of 1 (`pz-mpe-zone-spread-v4`), 5
//! (`pz-mpe-penalty-spread-v1`) or 50 (`pz-mpe-penalty-spread-v2`); episodes are cut at 25 steps
//! by MATE's `TimeLimit` (`docs/environments.md#mpe`, "Task table").
//!
//! # Why it looks the way it does
//!
//! The goal is bit-for-bit agreement with the reference (PettingZoo fork @ `cf105400`), checked
//! against the golden trajectories in `tests/golden/mpe-*.json.gz` (schema:
//! `tests/golden/README.md`, "MPE"). So every quantity is float64 and every expression below is
//! evaluated in the reference's order ("MPE step"):
//!
//! 1. action force `f_i = 5·u_i (+ 0.0)`, with the reference's action index order ("MPE actions"):
//!    0 no-op, 1 −x, 2 +x, 3 −y, 4 +y;
//! 2. contact forces for agent pairs `a < b` (landmarks never collide): `δ = p_a − p_b`,
//!    `dist = sqrt(δx·δx + δy·δy)`, `pen = logaddexp(0, −(dist − 0.3)/k)·k` with numpy's
//!    `logaddexp` branch structure, `F = ((100·δ)/dist)·pen`, `f_a := F + f_a`,
//!    `f_b := (−F) + f_b`. The softplus never vanishes mathematically, so far-apart agents feel
//!    forces like 1e−158; the golden files record the resulting velocities and so do we;
//! 3. velocity-first semi-implicit Euler: `v := v·0.75; v := v + f·0.1; p := p + v·0.1`
//!    ("MPE quirks": modern PettingZoo / mpe2 update the position first);
//! 4. rewards: `g = −Σ_l min_a ‖p_a − l‖` accumulated landmark by landmark from 0; the local term
//!    subtracts the penalty once per agent within distance < 0.3, **the agent itself included**
//!    ("MPE rewards"), so every agent pays at least `local_ratio · pen` each step;
//!    `r_i = g·(1 − local_ratio) + local_i·local_ratio`;
//! 5. the 4N + 2 observation (14 for N = 3; "MPE observation") is computed in float64 and cast to
//!    float32.
//!
//! `exp` and `log1p` come from the platform's libm through `f64::exp` / `f64::ln_1p`, which is
//! what numpy's scalar `logaddexp` loop calls as well; the golden replay confirms agreement.
//!
//! Performance: `step` and `write_obs` never allocate. A pair whose softplus argument is below
//! −746 has `exp(z) = 0` exactly, so its force is an exact zero and the transcendental calls are
//! skipped without changing any bit; when `exp(z) < 2⁻⁵⁴`, `log1p(exp(z))` rounds to `exp(z)`
//! (and glibc returns exactly that), so far pairs cost a single `exp`. The global reward takes
//! one square root per landmark (of the minimal squared distance; sqrt is monotonic, so the bits
//! equal the reference's minimum of square roots).
//!
//! # Deliberate deviations
//!
//! * Two agents at *exactly* the same position: the reference divides 0/0 and fills the world with
//!   NaN; here the pair exerts no force (the direction is undefined). This cannot happen from a
//!   random reset in practice and never occurs in the golden data.
//! * The reference's own frame limit (`max_frames + 2` = 52 steps) is not modelled: the
//!   episode length is `max_steps` (the MATE `TimeLimit`), signalled as truncation. `env_steps` is
//!   kept as state only.
//! * The render camera never shrinks within an episode (the reference viewer keeps its zoom for
//!   its whole life, across episodes).
//! * The reference is seeded from OS entropy; here resets draw from the instance's
//!   [`Rng`] in the reference's order (agents x then y, then landmarks x then y).

use crate::chance::StepChance;
use crate::env::{Dims, Env, StepStatus};
use crate::error::{EnvError, Result};
use crate::render::{Color, Frame};
use crate::rng::Rng;
use serde::{Deserialize, Serialize};
use serde_json::{json, Map, Value};
use std::fmt::Write as _;

/// Integration time step (`World.dt`).
pub const DT: f64 = 0.1;
/// Velocity damping per step (`World.damping`); velocities are multiplied by `1 − DAMPING`.
pub const DAMPING: f64 = 0.25;
/// Contact force scale (`World.contact_force`).
pub const CONTACT_FORCE: f64 = 100.0;
/// Softness of the contact force (`World.contact_margin`).
pub const CONTACT_MARGIN: f64 = 0.001;
/// Agent disc radius.
pub const AGENT_SIZE: f64 = 0.15;
/// Landmark disc radius (landmarks never collide; it only matters for rendering).
pub const LANDMARK_SIZE: f64 = 0.05;
/// Agent mass.
pub const AGENT_MASS: f64 = 1.0;
/// Action force multiplier (`SimpleEnv._set_action`'s sensitivity).
pub const SENSITIVITY: f64 = 5.0;
/// Agents start in U[−AGENT_RANGE, AGENT_RANGE]².
pub const AGENT_RANGE: f64 = 1.0;
/// Number of discrete actions.
pub const N_ACTIONS: usize = 5;
/// Largest supported number of agents (pairwise physics is O(N²)).
pub const MAX_AGENTS: usize = 1024;
/// Side of the square frame drawn by [`Env::render_rgb`] (the reference viewer is 700×700).
pub const RENDER_SIZE: usize = 700;

/// Unit force direction of each action, in the reference's index order ("MPE actions").
const ACTION_U: [[f64; 2]; N_ACTIONS] = [[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]];

/// Below this softplus argument `exp(z)` is exactly 0.0 (the smallest subnormal is e^−744.4), so
/// the contact force is an exact zero and may be skipped.
const SOFTPLUS_ZERO_BELOW: f64 = -746.0;

/// Parameters of one MPE cooperative-navigation variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MpeConfig {
    /// Number of agents (and landmarks).
    #[serde(default = "default_agents")]
    pub n_agents: usize,
    /// Collision penalty per colliding agent (self included, as in the reference).
    pub collision_pen: f64,
    /// Weight of the local (collision) term; the global term gets 1 - local_ratio.
    #[serde(default = "default_local_ratio")]
    pub local_ratio: f64,
    /// Landmarks are drawn from U[-r, r]².
    #[serde(default = "default_landmark_range")]
    pub landmark_range: f64,
    /// Episode length (the MATE TimeLimit).
    #[serde(default = "default_max_steps")]
    pub max_steps: u32,
}
fn default_agents() -> usize {
    3
}
fn default_local_ratio() -> f64 {
    0.5
}
fn default_landmark_range() -> f64 {
    2.0
}
fn default_max_steps() -> u32 {
    25
}

impl Default for MpeConfig {
    /// The paper's cooperative navigation task (`pz-mpe-zone-spread-v4`: penalty 1).
    fn default() -> Self {
        MpeConfig {
            n_agents: default_agents(),
            collision_pen: 1.0,
            local_ratio: default_local_ratio(),
            landmark_range: default_landmark_range(),
            max_steps: default_max_steps(),
        }
    }
}

impl MpeConfig {
    /// Check every parameter, with a message naming the field and the allowed values.
    pub fn validate(&self) -> Result<()> {
        let err = |m: String| Err(EnvError::config("mpe", m));
        if self.n_agents == 0 || self.n_agents > MAX_AGENTS {
            return err(format!("n_agents must be between 1 and {MAX_AGENTS}, got {}", self.n_agents));
        }
        if !(self.collision_pen.is_finite() && self.collision_pen >= 0.0) {
            return err(format!("collision_pen must be a finite number >= 0, got {}", self.collision_pen));
        }
        if !(0.0..=1.0).contains(&self.local_ratio) {
            return err(format!("local_ratio must be in [0, 1], got {}", self.local_ratio));
        }
        if !(self.landmark_range.is_finite() && self.landmark_range > 0.0) {
            return err(format!("landmark_range must be a finite number > 0, got {}", self.landmark_range));
        }
        if self.max_steps == 0 {
            return err("max_steps must be at least 1".into());
        }
        Ok(())
    }
}

/// One agent's physical state plus per-step scratch (kept together so a clone is one allocation).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Agent {
    pos: [f64; 2],
    vel: [f64; 2],
    /// Scratch: accumulated force of the current step.
    force: [f64; 2],
    /// Agents within collision distance after the last step, itself included (`collisions` in
    /// the golden files).
    collisions: u32,
}

/// A cooperative-navigation instance. Cloning copies two small vectors.
#[derive(Debug, Clone)]
pub struct Mpe {
    cfg: MpeConfig,
    agents: Vec<Agent>,
    landmarks: Vec<[f64; 2]>,
    /// MATE TimeLimit elapsed steps.
    step: u32,
    /// The scenario's own frame counter (`SimpleEnv.steps`); state only.
    env_steps: u64,
    /// Render camera half-width: max |coordinate| + 1 seen so far in this episode.
    cam_range: f64,
}

/// The logaddexp(0, z) of numpy, with its branch structure (`npy_logaddexp` with x = 0).
#[inline]
fn softplus(z: f64) -> f64 {
    if z == 0.0 {
        std::f64::consts::LN_2
    } else if z < 0.0 {
        log1p_small(z.exp())
    } else if z > 0.0 {
        z + (-z).exp().ln_1p()
    } else {
        z // NaN
    }
}

/// `log1p(e)` for `e = exp(z) ∈ [0, 1]`. Below 2⁻⁵⁴ the exact result rounds to `e` itself, which
/// is also what glibc's (fdlibm-derived) `log1p` returns there; skipping the call keeps the
/// result bit-identical to the reference while far-apart pairs (z < −37.4) cost one `exp` only.
#[inline]
fn log1p_small(e: f64) -> f64 {
    const TINY: f64 = 1.0 / (1u64 << 54) as f64;
    if e < TINY {
        e
    } else {
        e.ln_1p()
    }
}

#[inline]
fn norm(dx: f64, dy: f64) -> f64 {
    (dx * dx + dy * dy).sqrt()
}

fn max_abs(p: [f64; 2]) -> f64 {
    p[0].abs().max(p[1].abs())
}

impl Mpe {
    /// Build from a configuration (validated). The state is all zeros until the first
    /// [`Env::reset`] or [`Env::set_state`].
    pub fn new(cfg: &MpeConfig) -> Result<Self> {
        cfg.validate()?;
        let n = cfg.n_agents;
        Ok(Mpe { cfg: cfg.clone(), agents: vec![Agent::default(); n], landmarks: vec![[0.0; 2]; n], step: 0, env_steps: 0, cam_range: 1.0 })
    }

    /// The configuration.
    pub fn config(&self) -> &MpeConfig {
        &self.cfg
    }

    /// Position `[x, y]` of agent `i` (panics if `i >= n_agents`).
    pub fn agent_pos(&self, i: usize) -> [f64; 2] {
        self.agents[i].pos
    }

    /// Velocity `[vx, vy]` of agent `i` (panics if `i >= n_agents`).
    pub fn agent_vel(&self, i: usize) -> [f64; 2] {
        self.agents[i].vel
    }

    /// Position `[x, y]` of landmark `k` (panics if `k >= n_agents`).
    pub fn landmark_pos(&self, k: usize) -> [f64; 2] {
        self.landmarks[k]
    }

    /// Number of agents within collision distance (< 0.3) of agent `i` after the last step,
    /// agent `i` itself included (0 before the first step). The local reward term is
    /// `−collision_pen` times this count.
    pub fn collision_count(&self, i: usize) -> u32 {
        self.agents[i].collisions
    }

    /// The scenario's internal frame counter (reference `SimpleEnv.steps`).
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    fn refresh_cam_range(&mut self) {
        let mut m = 0.0f64;
        for a in &self.agents {
            m = m.max(max_abs(a.pos));
        }
        for l in &self.landmarks {
            m = m.max(max_abs(*l));
        }
        self.cam_range = if m.is_finite() { m + 1.0 } else { 1.0 };
    }

    /// Collision counts of the current positions (self included), as the reference's
    /// `is_collision` computes them.
    fn count_collisions(&mut self) {
        let dist_min = AGENT_SIZE + AGENT_SIZE;
        let n = self.agents.len();
        for a in self.agents.iter_mut() {
            // ‖p − p‖ = 0 < 0.3 unless the position is not finite (then NaN, as in the reference).
            a.collisions = u32::from(a.pos[0].is_finite() && a.pos[1].is_finite());
        }
        for i in 0..n {
            for j in i + 1..n {
                let (pi, pj) = (self.agents[i].pos, self.agents[j].pos);
                // (p_j − p_i)² = (p_i − p_j)² exactly, so one distance serves both agents.
                if norm(pj[0] - pi[0], pj[1] - pi[1]) < dist_min {
                    self.agents[i].collisions += 1;
                    self.agents[j].collisions += 1;
                }
            }
        }
    }

    /// Render into a `size`×`size` frame (see [`Env::render_rgb`]).
    pub fn render_rgb_sized(&self, size: usize) -> Frame {
        const WHITE: Color = [255, 255, 255];
        const AGENT: Color = [89, 89, 217]; // (0.35, 0.35, 0.85)
        const LANDMARK: Color = [64, 64, 64]; // (0.25, 0.25, 0.25)
        let size = size.max(16);
        let mut f = Frame::new(size, size, WHITE);
        let cam = self.cam_range;
        let scale = size as f64 / (2.0 * cam);
        let to_px = |p: [f64; 2]| ((p[0] + cam) * scale, (cam - p[1]) * scale);
        // Reference draw order: agents, then landmarks on top.
        for a in &self.agents {
            let (x, y) = to_px(a.pos);
            f.fill_circle(x, y, AGENT_SIZE * scale, AGENT, 0.5);
        }
        for l in &self.landmarks {
            let (x, y) = to_px(*l);
            f.fill_circle(x, y, (LANDMARK_SIZE * scale).max(1.5), LANDMARK, 1.0);
        }
        let text_scale = ((size / 350) as i64).max(1);
        for (i, a) in self.agents.iter().enumerate() {
            let (x, y) = to_px(a.pos);
            let label = i.to_string();
            let w = Frame::text_width(&label, text_scale);
            f.text(x as i64 - w / 2, y as i64 - 5 * text_scale / 2, &label, text_scale, [20, 20, 90]);
        }
        f.text(4 * text_scale, 4 * text_scale, &self.step.to_string(), 2 * text_scale, [120, 120, 120]);
        f
    }
}

/// Read `v[key]` as a finite 2-vector.
fn parse_vec2(obj: &Map<String, Value>, key: &str, at: &str) -> Result<[f64; 2]> {
    let bad = |m: String| EnvError::state("mpe", m);
    let v = obj.get(key).ok_or_else(|| bad(format!("{at}.{key} is missing (expected [x, y])")))?;
    let arr = v.as_array().filter(|a| a.len() == 2).ok_or_else(|| bad(format!("{at}.{key} must be a list of 2 numbers, got {v}")))?;
    let mut out = [0.0; 2];
    for (k, x) in arr.iter().enumerate() {
        out[k] = x.as_f64().filter(|f| f.is_finite()).ok_or_else(|| bad(format!("{at}.{key}[{k}] must be a finite number, got {x}")))?;
    }
    Ok(out)
}

/// Read a non-negative integer counter (integral floats such as `3.0` are accepted).
fn parse_counter(v: &Value, at: &str) -> Result<u64> {
    if let Some(u) = v.as_u64() {
        return Ok(u);
    }
    match v.as_f64() {
        Some(f) if f >= 0.0 && f.fract() == 0.0 && f < 9.0e15 => Ok(f as u64),
        _ => Err(EnvError::state("mpe", format!("{at} must be a non-negative integer, got {v}"))),
    }
}

fn parse_bodies<'a>(state: &'a Map<String, Value>, key: &str, n: usize) -> Result<&'a Vec<Value>> {
    let list = state
        .get(key)
        .ok_or_else(|| EnvError::state("mpe", format!("`{key}` is missing (expected a list of {n} objects)")))?
        .as_array()
        .ok_or_else(|| EnvError::state("mpe", format!("`{key}` must be a list of {n} objects")))?;
    if list.len() != n {
        return Err(EnvError::state("mpe", format!("`{key}` has {} entries, but this env has {n}", list.len())));
    }
    Ok(list)
}

fn as_object<'a>(v: &'a Value, at: &str) -> Result<&'a Map<String, Value>> {
    v.as_object().ok_or_else(|| EnvError::state("mpe", format!("{at} must be an object, got {v}")))
}

impl Env for Mpe {
    fn dims(&self) -> Dims {
        let n = self.cfg.n_agents;
        Dims { n_agents: n, obs_dim: 4 + 2 * n + 2 * (n - 1), n_actions: N_ACTIONS, episode_limit: self.cfg.max_steps }
    }

    fn reset(&mut self, rng: &mut Rng) {
        for a in self.agents.iter_mut() {
            let x = rng.uniform_range(-AGENT_RANGE, AGENT_RANGE);
            let y = rng.uniform_range(-AGENT_RANGE, AGENT_RANGE);
            *a = Agent { pos: [x, y], ..Agent::default() };
        }
        let r = self.cfg.landmark_range;
        for l in self.landmarks.iter_mut() {
            let x = rng.uniform_range(-r, r);
            let y = rng.uniform_range(-r, r);
            *l = [x, y];
        }
        self.step = 0;
        self.env_steps = 0;
        self.refresh_cam_range();
    }

    /// One step, in the reference's exact float64 evaluation order (module docs, "MPE step").
    /// Actions `>= 5` (which the task layer rejects before they get here) act as no-ops.
    fn step(&mut self, actions: &[u32], _chance: &mut dyn StepChance, rewards: &mut [f64]) -> StepStatus {
        debug_assert_eq!(actions.len(), self.agents.len());
        debug_assert_eq!(rewards.len(), self.agents.len());
        let n = self.agents.len();

        // 1. Action forces: u·sensitivity + 0.0 (no motor noise).
        for (i, a) in self.agents.iter_mut().enumerate() {
            let u = actions.get(i).and_then(|&k| ACTION_U.get(k as usize)).unwrap_or(&ACTION_U[0]);
            a.force = [u[0] * SENSITIVITY + 0.0, u[1] * SENSITIVITY + 0.0];
        }

        // 2. Contact forces, pairs a < b (agents only: landmarks do not collide).
        let dist_min = AGENT_SIZE + AGENT_SIZE;
        for a in 0..n {
            for b in a + 1..n {
                let (pa, pb) = (self.agents[a].pos, self.agents[b].pos);
                let (dx, dy) = (pa[0] - pb[0], pa[1] - pb[1]);
                let dist = norm(dx, dy);
                let z = -(dist - dist_min) / CONTACT_MARGIN;
                if z < SOFTPLUS_ZERO_BELOW || dist == 0.0 {
                    // Exact zero force (or, for coincident agents, an undefined direction).
                    continue;
                }
                let pen = softplus(z) * CONTACT_MARGIN;
                let fx = CONTACT_FORCE * dx / dist * pen;
                let fy = CONTACT_FORCE * dy / dist * pen;
                let fa = &mut self.agents[a].force;
                *fa = [fx + fa[0], fy + fa[1]];
                let fb = &mut self.agents[b].force;
                *fb = [-fx + fb[0], -fy + fb[1]];
            }
        }

        // 3. Integrate: damping, then velocity, then position.
        let keep = 1.0 - DAMPING;
        let mut cam = self.cam_range;
        for a in self.agents.iter_mut() {
            for k in 0..2 {
                a.vel[k] *= keep;
                a.vel[k] += (a.force[k] / AGENT_MASS) * DT;
                a.pos[k] += a.vel[k] * DT;
            }
            cam = cam.max(max_abs(a.pos) + 1.0);
        }
        if cam.is_finite() {
            self.cam_range = cam;
        }
        self.step = self.step.saturating_add(1);
        self.env_steps = self.env_steps.saturating_add(1);

        // 4. Rewards.
        let mut global = 0.0f64;
        for l in &self.landmarks {
            // Python's min() over the distances: the first element, replaced by any strictly
            // smaller one. sqrt is correctly rounded, hence monotonic, so the minimum of the
            // square roots is the square root of the minimal squared distance: one sqrt per
            // landmark gives the same bits (NaN included).
            let mut best = f64::NAN;
            for (j, a) in self.agents.iter().enumerate() {
                let (dx, dy) = (a.pos[0] - l[0], a.pos[1] - l[1]);
                let d2 = dx * dx + dy * dy;
                if j == 0 || d2 < best {
                    best = d2;
                }
            }
            global -= best.sqrt();
        }
        self.count_collisions();
        let (pen, lr) = (self.cfg.collision_pen, self.cfg.local_ratio);
        let global_part = global * (1.0 - lr);
        for (r, a) in rewards.iter_mut().zip(&self.agents) {
            let mut local = 0.0f64;
            for _ in 0..a.collisions {
                local -= pen;
            }
            *r = global_part + local * lr;
        }

        StepStatus { terminated: false, truncated: self.step >= self.cfg.max_steps }
    }

    fn write_obs(&self, out: &mut [f32]) {
        let n = self.agents.len();
        let d = 4 * n + 2;
        debug_assert_eq!(out.len(), d * n);
        for (i, (row, me)) in out.chunks_exact_mut(d).zip(&self.agents).enumerate() {
            let p = me.pos;
            let (head, rest) = row.split_at_mut(4);
            head.copy_from_slice(&[me.vel[0] as f32, me.vel[1] as f32, p[0] as f32, p[1] as f32]);
            let (lms, others) = rest.split_at_mut(2 * n);
            for (o, l) in lms.chunks_exact_mut(2).zip(&self.landmarks) {
                o.copy_from_slice(&[(l[0] - p[0]) as f32, (l[1] - p[1]) as f32]);
            }
            let (before, after) = self.agents.split_at(i);
            for (o, a) in others.chunks_exact_mut(2).zip(before.iter().chain(&after[1..])) {
                o.copy_from_slice(&[(a.pos[0] - p[0]) as f32, (a.pos[1] - p[1]) as f32]);
            }
        }
    }

    fn step_count(&self) -> u32 {
        self.step
    }

    fn state(&self) -> Value {
        let agents: Vec<Value> = self.agents.iter().map(|a| json!({ "pos": a.pos, "vel": a.vel })).collect();
        let landmarks: Vec<Value> = self.landmarks.iter().map(|l| json!({ "pos": l })).collect();
        // `camera` is render-only (the zoom never shrinks within an episode, so it depends on the
        // episode's history); it is saved so that a restored copy draws the same pictures.
        json!({ "step": self.step, "env_steps": self.env_steps, "agents": agents, "landmarks": landmarks, "camera": self.cam_range })
    }

    /// Load `{step, env_steps?, agents: [{pos, vel}], landmarks: [{pos}], camera?}`
    /// (`tests/golden/README.md`, "MPE"). `step` must be at most `max_steps`; `env_steps`
    /// defaults to `step`; `camera` (render zoom, from [`Env::state`]) defaults to what the
    /// positions need; other keys are ignored. Numbers are read as float64 exactly (signed zeros
    /// kept). On error nothing changes.
    fn set_state(&mut self, state: &Value) -> Result<()> {
        let n = self.cfg.n_agents;
        let obj = as_object(state, "the state")?;
        let step = parse_counter(obj.get("step").ok_or_else(|| EnvError::state("mpe", "`step` is missing"))?, "`step`")?;
        if step > u64::from(self.cfg.max_steps) {
            return Err(EnvError::state("mpe", format!("`step` is {step}, beyond the episode limit {}", self.cfg.max_steps)));
        }
        let env_steps = match obj.get("env_steps") {
            Some(v) => parse_counter(v, "`env_steps`")?,
            None => step,
        };
        let mut agents = Vec::with_capacity(n);
        for (i, v) in parse_bodies(obj, "agents", n)?.iter().enumerate() {
            let at = format!("agents[{i}]");
            let o = as_object(v, &at)?;
            agents.push(Agent { pos: parse_vec2(o, "pos", &at)?, vel: parse_vec2(o, "vel", &at)?, ..Agent::default() });
        }
        let mut landmarks = Vec::with_capacity(n);
        for (k, v) in parse_bodies(obj, "landmarks", n)?.iter().enumerate() {
            let at = format!("landmarks[{k}]");
            landmarks.push(parse_vec2(as_object(v, &at)?, "pos", &at)?);
        }
        let camera = match obj.get("camera") {
            None => None,
            Some(v) => Some(v.as_f64().filter(|c| c.is_finite() && *c >= 1.0).ok_or_else(|| {
                EnvError::state("mpe", format!("`camera` must be a finite number of at least 1 (the render zoom), got {v}"))
            })?),
        };
        self.agents = agents;
        self.landmarks = landmarks;
        self.step = step as u32;
        self.env_steps = env_steps;
        self.refresh_cam_range();
        if let Some(c) = camera {
            self.cam_range = self.cam_range.max(c);
        }
        // Collision counts are derived from the positions (0 before the first step, as after reset).
        if self.step > 0 {
            self.count_collisions();
        }
        Ok(())
    }

    /// A 700×700 picture like the reference viewer's: white background, agents as translucent
    /// blue discs of their physical size (labelled with their index), landmarks as dark grey
    /// dots, y pointing up; the camera spans ±(max |coordinate| + 1), never shrinking within an
    /// episode. The step number is drawn in the top-left corner.
    fn render_rgb(&self) -> Frame {
        self.render_rgb_sized(RENDER_SIZE)
    }

    /// A coarse character plot (agents as their index `0`-`9`, then `a`-`z`, `#` beyond;
    /// landmarks `*`), followed by exact positions and velocities.
    fn render_text(&self) -> String {
        const W: usize = 41;
        const H: usize = 21;
        let cam = self.cam_range;
        let mut grid = [[' '; W]; H];
        let cell = |p: [f64; 2]| -> Option<(usize, usize)> {
            let c = ((p[0] + cam) / (2.0 * cam) * (W - 1) as f64).round();
            let r = ((cam - p[1]) / (2.0 * cam) * (H - 1) as f64).round();
            (c >= 0.0 && r >= 0.0 && c < W as f64 && r < H as f64).then_some((r as usize, c as usize))
        };
        for l in &self.landmarks {
            if let Some((r, c)) = cell(*l) {
                grid[r][c] = '*';
            }
        }
        for (i, a) in self.agents.iter().enumerate() {
            if let Some((r, c)) = cell(a.pos) {
                grid[r][c] = match i {
                    0..=9 => (b'0' + i as u8) as char,
                    10..=35 => (b'a' + (i - 10) as u8) as char,
                    _ => '#',
                };
            }
        }
        let mut s = String::new();
        let _ = writeln!(s, "MPE step {}/{}  (view ±{:.2}, y up)", self.step, self.cfg.max_steps, cam);
        let border = "-".repeat(W);
        let _ = writeln!(s, "+{border}+");
        for row in &grid {
            let line: String = row.iter().collect();
            let _ = writeln!(s, "|{line}|");
        }
        let _ = writeln!(s, "+{border}+");
        for (i, a) in self.agents.iter().enumerate() {
            let _ = writeln!(
                s,
                "agent {i}: pos ({:+.4}, {:+.4}) vel ({:+.4}, {:+.4}) collisions {}",
                a.pos[0], a.pos[1], a.vel[0], a.vel[1], a.collisions
            );
        }
        for (k, l) in self.landmarks.iter().enumerate() {
            let _ = writeln!(s, "landmark {k}: pos ({:+.4}, {:+.4})", l[0], l[1]);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn softplus_branches() {
        assert_eq!(softplus(0.0), std::f64::consts::LN_2);
        assert!((softplus(5.0) - 5.006715348489118).abs() < 1e-15);
        assert!((softplus(-5.0) - 0.006715348489118068).abs() < 1e-17);
        assert_eq!(softplus(SOFTPLUS_ZERO_BELOW), 0.0);
        assert!(softplus(f64::NAN).is_nan());
    }

    #[test]
    fn dims_of_the_paper_task() {
        let env = Mpe::new(&MpeConfig::default()).unwrap();
        assert_eq!(env.dims(), Dims { n_agents: 3, obs_dim: 14, n_actions: 5, episode_limit: 25 });
    }
}
