//! RWARE: the multi-robot warehouse (`docs/environments.md#rware`), as the MATE paper ran it
//! (`rware-imgdict-*-v1`, 5×5 egocentric image observations).
//!
//! Robots drive around a grid of shelf locations and corridors, pick up shelves, bring the
//! *requested* ones to a goal cell (+1 to the delivering robot) and may put shelves down on any
//! free shelf location. Everything the paper-era reference does is reproduced exactly, including
//! its quirks ("RWARE quirks"): the movement-conflict resolution with networkx's tie-breaking
//! (`movement`), chained deliveries, the "carry-cancel" rule and the cell-type based
//! `on_highway` feature. The only intentional difference is the observation length: the
//! reference's 132nd value is a constant 0 (a gym 0.21 flattening artefact) and is dropped, so an
//! observation has `5·(2s+1)² + 6` values (131 for the paper's sensor range 2).
//!
//! Layout of the code:
//! - [`layout`]: parsing layout strings and generating the parametric layouts;
//! - `movement`: Algorithm R and the CPython set-order emulation;
//! - `obs`: observation writing; `state`: JSON state in the golden schema; `render`: pictures.
//!
//! Performance notes: all grids are flat `Vec`s indexed `y·W + x`; the observation reads a
//! padded grid of per-cell bit flags (no bounds checks, one byte per cell) that `step` keeps up to
//! date incrementally; `step` and `write_obs` never allocate (scratch buffers live in [`Rware`]).
//! Static data (layout and lookup tables) is shared through an `Arc`, so cloning is cheap.

pub mod layout;
mod movement;
mod obs;
mod render;
mod state;

pub use layout::{generate_layout, parse_layout, Cell, Layout};

use crate::chance::StepChance;
use crate::env::{Dims, Env, StepStatus};
use crate::error::{EnvError, Result};
use crate::render::Frame;
use crate::rng::Rng;
use movement::Resolver;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Where an RWARE layout comes from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RwareLayout {
    /// The generated layout of the reference (`_make_layout_from_params`).
    Generated {
        /// Shelf rows (tiny 1, small 2, medium 2, large 3).
        shelf_rows: usize,
        /// Shelf columns, odd (3 for tiny/small, 5 for medium/large).
        shelf_columns: usize,
        /// Shelves per column block.
        column_height: usize,
    },
    /// A layout string: `x` shelf, `.` corridor, `g` goal; one line per row.
    Text(String),
}

impl RwareLayout {
    /// Build the floor plan this describes (errors: [`EnvError::Layout`] for bad strings,
    /// [`EnvError::Config`] for bad generator parameters).
    pub fn build(&self) -> Result<Layout> {
        match self {
            RwareLayout::Generated { shelf_rows, shelf_columns, column_height } => {
                generate_layout(*shelf_rows, *shelf_columns, *column_height)
            }
            RwareLayout::Text(t) => parse_layout(t),
        }
    }
}

/// Parameters of one RWARE variant.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RwareConfig {
    /// The warehouse layout.
    pub layout: RwareLayout,
    /// Number of agents.
    pub n_agents: usize,
    /// Egocentric view radius (2 in the paper: a 5×5 view).
    #[serde(default = "default_sensor_range")]
    pub sensor_range: usize,
    /// Length of the request queue (the paper uses N).
    #[serde(default)]
    pub request_queue_size: Option<usize>,
    /// Episode length.
    #[serde(default = "default_max_steps")]
    pub max_steps: u32,
}

fn default_sensor_range() -> usize {
    2
}
fn default_max_steps() -> u32 {
    500
}

/// Action indices ("RWARE actions").
pub mod action {
    /// Do nothing.
    pub const NOOP: u32 = 0;
    /// Move one cell in the facing direction (clamped at the border).
    pub const FORWARD: u32 = 1;
    /// Rotate counter-clockwise.
    pub const LEFT: u32 = 2;
    /// Rotate clockwise.
    pub const RIGHT: u32 = 3;
    /// Pick up the shelf in the own cell, or put the carried shelf down (not on corridors).
    pub const TOGGLE_LOAD: u32 = 4;
}

/// Direction enum values of the reference (UP = −y).
pub mod direction {
    /// Towards row 0.
    pub const UP: u8 = 0;
    /// Towards the last row.
    pub const DOWN: u8 = 1;
    /// Towards column 0.
    pub const LEFT: u8 = 2;
    /// Towards the last column.
    pub const RIGHT: u8 = 3;
}

/// Marker for "none" in index arrays (no shelf carried, shelf not requested, ...).
const NONE: u32 = u32::MAX;

/// Counter-clockwise rotation UP→LEFT→DOWN→RIGHT→UP, indexed by direction.
const ROT_LEFT: [u8; 4] = [2, 3, 1, 0];
/// Clockwise rotation UP→RIGHT→DOWN→LEFT→UP, indexed by direction.
const ROT_RIGHT: [u8; 4] = [3, 2, 0, 1];
/// Facing vectors (dx, dy) and right-hand vectors per direction ("RWARE observation").
const FACING: [(isize, isize); 4] = [(0, -1), (0, 1), (-1, 0), (1, 0)];
const RIGHT_HAND: [(isize, isize); 4] = [(1, 0), (-1, 0), (0, -1), (0, 1)];

/// Bits of the padded flag grid read by the observation.
mod flag {
    pub const SHELF: u8 = 1;
    pub const REQUEST: u8 = 2;
    pub const AGENT: u8 = 4;
    pub const GOAL: u8 = 8;
    pub const INSIDE: u8 = 16;
}

/// Everything that never changes for a given configuration; shared between clones.
#[derive(Debug)]
struct Static {
    layout: Layout,
    width: usize,
    height: usize,
    n_agents: usize,
    n_shelves: usize,
    queue_size: usize,
    max_steps: u32,
    /// Goal cells in delivery order.
    goals: Vec<u32>,
    /// Shelf home cells in shelf-index order.
    homes: Vec<u32>,
    /// Per cell: corridor or goal.
    highway: Vec<bool>,
    /// `[cell * 4 + dir]`: the clamped neighbour (the cell itself when facing the wall).
    neighbour: Vec<u32>,
    /// Per cell: its index in the padded grid.
    pad_cell: Vec<u32>,
    /// The padded grid's static bits (INSIDE, GOAL).
    static_flags: Vec<u8>,
    /// `[dir * side² + k]`: padded-grid offset of view cell k (row-major) from the agent.
    view: Vec<isize>,
    /// (2s+1)².
    side2: usize,
}

impl Static {
    fn new(cfg: &RwareConfig) -> Result<Static> {
        let layout = cfg.layout.build()?;
        let (w, h) = (layout.width, layout.height);
        let n_cells = w * h;
        if n_cells > layout::MAX_CELLS {
            return Err(EnvError::config("rware", format!("layout of {w}x{h} cells is too large (at most {} cells)", layout::MAX_CELLS)));
        }
        let n_shelves = layout.n_shelves();
        if cfg.n_agents == 0 {
            return Err(EnvError::config("rware", "n_agents must be at least 1"));
        }
        if cfg.n_agents > n_cells {
            return Err(EnvError::config(
                "rware",
                format!(
                    "n_agents = {} does not fit: the {w}x{h} layout has only {n_cells} cells (agents need distinct cells)",
                    cfg.n_agents
                ),
            ));
        }
        if cfg.sensor_range == 0 || cfg.sensor_range > 64 {
            return Err(EnvError::config("rware", format!("sensor_range must be between 1 and 64, got {}", cfg.sensor_range)));
        }
        let queue_size = cfg.request_queue_size.unwrap_or(cfg.n_agents);
        // A delivery replaces the shelf by one that is not requested, so at least one shelf must
        // always be unrequested (the reference would crash on an empty candidate list).
        if queue_size == 0 || queue_size >= n_shelves {
            return Err(EnvError::config(
                "rware",
                format!(
                    "request_queue_size must be between 1 and the number of shelves minus one ({}), got {queue_size}",
                    n_shelves.saturating_sub(1)
                ),
            ));
        }
        if cfg.max_steps == 0 {
            return Err(EnvError::config("rware", "max_steps must be at least 1"));
        }

        let s = cfg.sensor_range;
        let pad_w = w + 2 * s;
        let pad_h = h + 2 * s;
        let mut pad_cell = Vec::with_capacity(n_cells);
        let mut static_flags = vec![0u8; pad_w * pad_h];
        let mut neighbour = Vec::with_capacity(4 * n_cells);
        let mut highway = Vec::with_capacity(n_cells);
        for y in 0..h {
            for x in 0..w {
                let p = (y + s) * pad_w + (x + s);
                pad_cell.push(p as u32);
                let cell = layout.cell(x, y);
                static_flags[p] = flag::INSIDE | if cell == Cell::Goal { flag::GOAL } else { 0 };
                highway.push(cell.is_highway());
                let c = |xx: usize, yy: usize| (yy * w + xx) as u32;
                neighbour.push(c(x, y.saturating_sub(1)));
                neighbour.push(c(x, (y + 1).min(h - 1)));
                neighbour.push(c(x.saturating_sub(1), y));
                neighbour.push(c((x + 1).min(w - 1), y));
            }
        }
        let side = 2 * s + 1;
        let mut view = Vec::with_capacity(4 * side * side);
        for d in 0..4 {
            let (fx, fy) = FACING[d];
            let (rx, ry) = RIGHT_HAND[d];
            for r in 0..side as isize {
                for c in 0..side as isize {
                    let ahead = s as isize - r;
                    let right = c - s as isize;
                    let dx = ahead * fx + right * rx;
                    let dy = ahead * fy + right * ry;
                    view.push(dy * pad_w as isize + dx);
                }
            }
        }
        let goals = layout.goals.iter().map(|&(x, y)| (y * w + x) as u32).collect();
        let homes = layout.shelf_homes().iter().map(|&(x, y)| (y * w + x) as u32).collect();
        Ok(Static {
            width: w,
            height: h,
            n_agents: cfg.n_agents,
            n_shelves,
            queue_size,
            max_steps: cfg.max_steps,
            goals,
            homes,
            highway,
            neighbour,
            pad_cell,
            static_flags,
            view,
            side2: side * side,
            layout,
        })
    }

    fn obs_dim(&self) -> usize {
        5 * self.side2 + 6
    }
}

/// A warehouse instance. Construct with [`Rware::new`]; it starts in a valid state (a reset from
/// seed 0), so observations and `state()` are always defined.
#[derive(Debug, Clone)]
pub struct Rware {
    cfg: RwareConfig,
    st: Arc<Static>,
    step: u32,
    /// Per agent: cell index, direction, carried shelf (or NONE).
    agent_cell: Vec<u32>,
    agent_dir: Vec<u8>,
    carrying: Vec<u32>,
    /// Per shelf: current cell (a carried shelf is at its carrier's cell).
    shelf_cell: Vec<u32>,
    /// The request queue (shelf indices, slot order matters).
    queue: Vec<u32>,
    /// Per shelf: its queue slot, or NONE if not requested.
    req_slot: Vec<u32>,
    /// Per cell: agent index + 1 / shelf index + 1, or 0.
    agent_at: Vec<u32>,
    shelf_at: Vec<u32>,
    /// Padded per-cell bit flags (see `flag`), kept in sync with the grids above.
    flags: Vec<u8>,
    // Step scratch (never reallocated after construction).
    resolver: Resolver,
    targets: Vec<u32>,
    effective: Vec<u32>,
    committed: Vec<bool>,
    moved: Vec<u32>,
    candidates: Vec<u32>,
    perm: Vec<u32>,
}

impl Rware {
    /// Build a warehouse from its configuration, validating it (agent count fits the grid,
    /// shelf_columns odd, column_height ≥ 1, 1 ≤ request queue < shelves, sensor_range ≥ 1,
    /// max_steps ≥ 1; layout strings as in [`parse_layout`]).
    pub fn new(cfg: &RwareConfig) -> Result<Self> {
        let st = Static::new(cfg)?;
        let (n, s, cells) = (st.n_agents, st.n_shelves, st.width * st.height);
        let flags = st.static_flags.clone();
        let mut env = Rware {
            cfg: cfg.clone(),
            step: 0,
            agent_cell: vec![0; n],
            agent_dir: vec![0; n],
            carrying: vec![NONE; n],
            shelf_cell: st.homes.clone(),
            queue: vec![0; st.queue_size],
            req_slot: vec![NONE; s],
            agent_at: vec![0; cells],
            shelf_at: vec![0; cells],
            flags,
            resolver: Resolver::new(cells, n),
            targets: vec![0; n],
            effective: vec![0; n],
            committed: vec![false; n],
            moved: Vec::with_capacity(n),
            candidates: Vec::with_capacity(s),
            perm: Vec::with_capacity(cells.max(s)),
            st: Arc::new(st),
        };
        env.reset(&mut Rng::new(0));
        Ok(env)
    }

    /// The configuration this instance was built from.
    pub fn config(&self) -> &RwareConfig {
        &self.cfg
    }

    /// The static floor plan.
    pub fn layout(&self) -> &Layout {
        &self.st.layout
    }

    /// Number of shelves.
    pub fn n_shelves(&self) -> usize {
        self.st.n_shelves
    }

    /// The actions of the last step as executed: FORWARD moves that were carry-cancelled or lost
    /// a conflict are NOOP (0); a FORWARD into the wall stays FORWARD (the golden
    /// `effective_actions`).
    pub fn effective_actions(&self) -> &[u32] {
        &self.effective
    }

    /// The current request queue (shelf indices, slot order).
    pub fn requests(&self) -> &[u32] {
        &self.queue
    }

    fn xy(&self, cell: u32) -> (usize, usize) {
        (cell as usize % self.st.width, cell as usize / self.st.width)
    }

    /// Recompute the dynamic bits of one cell in the padded flag grid.
    #[inline]
    fn refresh_cell(&mut self, cell: u32) {
        let c = cell as usize;
        let p = self.st.pad_cell[c] as usize;
        let mut f = self.st.static_flags[p];
        if self.agent_at[c] != 0 {
            f |= flag::AGENT;
        }
        let sh = self.shelf_at[c];
        if sh != 0 {
            f |= flag::SHELF;
            if self.req_slot[(sh - 1) as usize] != NONE {
                f |= flag::REQUEST;
            }
        }
        self.flags[p] = f;
    }

    /// Rebuild every derived grid from the agent/shelf/queue arrays (reset and set_state).
    fn rebuild_grids(&mut self) {
        self.agent_at.fill(0);
        self.shelf_at.fill(0);
        self.req_slot.fill(NONE);
        for (slot, &sh) in self.queue.iter().enumerate() {
            self.req_slot[sh as usize] = slot as u32;
        }
        for (i, &c) in self.agent_cell.iter().enumerate() {
            self.agent_at[c as usize] = i as u32 + 1;
        }
        for (k, &c) in self.shelf_cell.iter().enumerate() {
            self.shelf_at[c as usize] = k as u32 + 1;
        }
        self.flags.copy_from_slice(&self.st.static_flags);
        for c in 0..(self.st.width * self.st.height) as u32 {
            self.refresh_cell(c);
        }
    }

    /// True if no mover targets an occupied cell and no two movers share a target (checked
    /// pairwise, so only for small teams; larger teams always take the general path).
    #[inline]
    fn conflict_free(&self) -> bool {
        let n = self.st.n_agents;
        if n > 16 {
            return false;
        }
        for i in 0..n {
            let t = self.targets[i];
            if t == self.agent_cell[i] {
                continue;
            }
            if self.agent_at[t as usize] != 0 || self.targets[..i].contains(&t) {
                return false;
            }
        }
        true
    }

    /// Partial Fisher–Yates: the first `k` entries of a uniform permutation of `0..n` end up in
    /// `self.perm[..k]` (no allocation: `perm` has capacity for the largest `n`).
    fn sample_distinct(&mut self, rng: &mut Rng, n: usize, k: usize) {
        self.perm.clear();
        self.perm.extend(0..n as u32);
        for i in 0..k {
            let j = i + rng.below(n - i);
            self.perm.swap(i, j);
        }
    }
}

impl Env for Rware {
    fn dims(&self) -> Dims {
        Dims { n_agents: self.st.n_agents, obs_dim: self.st.obs_dim(), n_actions: 5, episode_limit: self.st.max_steps }
    }

    /// "RWARE reset" with our own RNG: distinct agent cells (any cell, shelf cells and goals
    /// included), uniform directions, unloaded agents, shelves at home, `queue_size` distinct
    /// requested shelves.
    fn reset(&mut self, rng: &mut Rng) {
        let (n, cells) = (self.st.n_agents, self.st.width * self.st.height);
        self.step = 0;
        self.sample_distinct(rng, cells, n);
        for i in 0..n {
            self.agent_cell[i] = self.perm[i];
        }
        for i in 0..n {
            self.agent_dir[i] = rng.below(4) as u8;
        }
        self.carrying.fill(NONE);
        self.shelf_cell.copy_from_slice(&self.st.homes);
        let (s, q) = (self.st.n_shelves, self.st.queue_size);
        self.sample_distinct(rng, s, q);
        for slot in 0..q {
            self.queue[slot] = self.perm[slot];
        }
        self.effective.fill(action::NOOP);
        self.rebuild_grids();
    }

    /// One step in the reference's order ("RWARE step"): targets with the carry-cancel rule,
    /// Algorithm R, execution, deliveries in goal order (chained), step counter.
    fn step(&mut self, actions: &[u32], chance: &mut dyn StepChance, rewards: &mut [f64]) -> StepStatus {
        let n = self.st.n_agents;
        debug_assert_eq!(actions.len(), n);
        rewards[..n].fill(0.0);

        // 1–2. Targets. A loaded agent may enter a cell holding a shelf only if that shelf is
        // carried by the (loaded) agent standing there, i.e. only when following it.
        for i in 0..n {
            // Actions arrive validated; anything missing or out of range is treated as NOOP.
            let a = actions.get(i).copied().unwrap_or(action::NOOP);
            let s = self.agent_cell[i];
            let mut eff = if a <= action::TOGGLE_LOAD { a } else { action::NOOP };
            let mut t = s;
            if eff == action::FORWARD {
                t = self.st.neighbour[s as usize * 4 + self.agent_dir[i] as usize];
                if self.carrying[i] != NONE && t != s && self.shelf_at[t as usize] != 0 {
                    let other = self.agent_at[t as usize];
                    if other == 0 || self.carrying[(other - 1) as usize] == NONE {
                        eff = action::NOOP;
                        t = s;
                    }
                }
            }
            self.effective[i] = eff;
            self.targets[i] = t;
        }

        // 3. Conflict resolution. Fast path for the common conflict-free step: every mover
        // targets an empty cell that no other agent targets, so each component is a self-loop
        // or a single edge into a sink and everyone commits (Algorithm R gives the same).
        if self.conflict_free() {
            #[cfg(debug_assertions)]
            {
                self.resolver.resolve(self.st.width, &self.agent_cell, &self.targets, &mut self.committed);
                debug_assert!(self.committed.iter().all(|&c| c), "fast path disagrees with Algorithm R");
            }
        } else {
            self.resolver.resolve(self.st.width, &self.agent_cell, &self.targets, &mut self.committed);
            for i in 0..n {
                if !self.committed[i] {
                    debug_assert_eq!(self.effective[i], action::FORWARD);
                    self.effective[i] = action::NOOP;
                }
            }
        }

        // 4. Execution. Movers leave their cells first and then enter the new ones, so that a
        // follower entering its leader's cell is not wiped out by the leader leaving it.
        self.moved.clear();
        for i in 0..n {
            if self.effective[i] == action::FORWARD && self.targets[i] != self.agent_cell[i] {
                let s = self.agent_cell[i] as usize;
                self.agent_at[s] = 0;
                if self.carrying[i] != NONE {
                    self.shelf_at[s] = 0;
                }
                self.moved.push(i as u32);
            }
        }
        for k in 0..self.moved.len() {
            let i = self.moved[k] as usize;
            let old = self.agent_cell[i];
            let t = self.targets[i];
            self.agent_cell[i] = t;
            self.agent_at[t as usize] = i as u32 + 1;
            let sh = self.carrying[i];
            if sh != NONE {
                self.shelf_cell[sh as usize] = t;
                self.shelf_at[t as usize] = sh + 1;
            }
            self.refresh_cell(old);
        }
        for k in 0..self.moved.len() {
            let t = self.targets[self.moved[k] as usize];
            self.refresh_cell(t);
        }
        for i in 0..n {
            match self.effective[i] {
                action::LEFT => self.agent_dir[i] = ROT_LEFT[self.agent_dir[i] as usize],
                action::RIGHT => self.agent_dir[i] = ROT_RIGHT[self.agent_dir[i] as usize],
                action::TOGGLE_LOAD => {
                    let c = self.agent_cell[i] as usize;
                    if self.carrying[i] == NONE {
                        // Nobody can enter or leave a toggling agent's cell, so the current
                        // shelf grid equals the reference's pre-move grid here.
                        if self.shelf_at[c] != 0 {
                            self.carrying[i] = self.shelf_at[c] - 1;
                        }
                    } else if !self.st.highway[c] {
                        // The shelf already stands at the agent's cell; just let go of it.
                        self.carrying[i] = NONE;
                    }
                }
                _ => {}
            }
        }

        // 6. Deliveries, in goal order. The queue is updated in place, so a new request that is
        // sitting on a later goal is delivered in the same step (chained delivery).
        for g in 0..self.st.goals.len() {
            let cell = self.st.goals[g] as usize;
            let sh = self.shelf_at[cell];
            if sh == 0 {
                continue;
            }
            let sh = sh - 1;
            let slot = self.req_slot[sh as usize];
            if slot == NONE {
                continue;
            }
            self.candidates.clear();
            for k in 0..self.st.n_shelves as u32 {
                if self.req_slot[k as usize] == NONE {
                    self.candidates.push(k);
                }
            }
            let mut new = chance.pick(&self.candidates);
            if new as usize >= self.st.n_shelves || self.req_slot[new as usize] != NONE {
                new = self.candidates[0]; // a misbehaving chance source must not break the queue
            }
            self.queue[slot as usize] = new;
            self.req_slot[sh as usize] = NONE;
            self.req_slot[new as usize] = slot;
            self.refresh_cell(cell as u32);
            let new_cell = self.shelf_cell[new as usize];
            self.refresh_cell(new_cell);
            let agent = self.agent_at[cell];
            if agent != 0 {
                rewards[(agent - 1) as usize] += 1.0;
            }
        }

        // 7. Counter; the time limit is reported as truncation.
        self.step = self.step.saturating_add(1);
        StepStatus { terminated: false, truncated: self.step >= self.st.max_steps }
    }

    fn write_obs(&self, out: &mut [f32]) {
        self.write_obs_impl(out);
    }

    fn step_count(&self) -> u32 {
        self.step
    }

    fn state(&self) -> serde_json::Value {
        self.state_json()
    }

    fn set_state(&mut self, s: &serde_json::Value) -> Result<()> {
        self.set_state_json(s)
    }

    fn render_rgb(&self) -> Frame {
        self.render_frame()
    }

    fn render_text(&self) -> String {
        self.render_chars()
    }
}
