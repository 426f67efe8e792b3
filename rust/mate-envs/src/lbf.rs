//! LBF: level-based foraging, as lbforaging 1.1.1 (`Foraging-grid-2s-...-v2`) runs it in the
//! MATE paper.
//!
//! N players with levels walk on an S×S field and collect food items with levels. A food item is
//! collected when the players standing next to it (4-neighbourhood) and choosing LOAD in the same
//! step have a summed level at least the food's level; each member then gets a share of the
//! reward proportional to its level, normalised so that collecting all food of an episode sums
//! to 1 over agents and steps. The rules are written up in `docs/environments.md#lbf` (state, reset,
//! actions, step, rewards, observation, rendering and quirks each have a section there); the JSON
//! state schema is in `tests/golden/README.md`, "LBF".
//!
//! Reproduced quirks ("LBF quirks"): player levels are only {1, 2}; non-cooperative food levels lie in
//! `[1, max_level − 1]`, cooperative ones equal the sum of the three lowest player levels;
//! respawning avoids the players' stale positions from the previous episode; movement ignores
//! other players except for same-target conflicts (swaps pass through each other, players can
//! overlap); LOAD without adjacent food is a silent NONE that is never penalised; where players
//! overlap the observation shows the higher-index player's level; the time limit is a plain done
//! (reported here as `truncated`).
//!
//! Knowingly fixed: the reference locates a loader's food with `row > 1` / `col > 1` for north
//! and west, which would crash on food in row or column 0. Reset never puts food on
//! the border, so this only matters for states loaded with [`Env::set_state`]; there the food is
//! found with a plain bounds check. The reference's loading order depends on memory addresses
//! ("LBF step"); with the spawn spacing rule the outcome is order-independent, and we process
//! loaders in index order.

use crate::chance::StepChance;
use crate::env::{Dims, Env, StepStatus};
use crate::error::{EnvError, Result};
use crate::grid::{check_square_size, copy_window, parse_step, parse_xy};
use crate::render::{Color, Frame};
use crate::rng::Rng;
use serde::{Deserialize, Serialize};
use serde_json::{json, Map, Value};

/// Parameters of one LBF variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LbfConfig {
    /// Field side S (the field is S×S).
    pub size: usize,
    /// Number of players N.
    pub players: usize,
    /// Number of foods to place.
    pub max_food: usize,
    /// View radius (2: a 5×5 window).
    #[serde(default = "default_sight")]
    pub sight: usize,
    /// Food level equals the sum of the three lowest player levels (cooperative tasks).
    #[serde(default)]
    pub force_coop: bool,
    /// Penalty for each member of a failed group load.
    #[serde(default)]
    pub penalty: f64,
    /// Episode length.
    #[serde(default = "default_max_steps")]
    pub max_episode_steps: u32,
}
fn default_sight() -> usize {
    2
}
fn default_max_steps() -> u32 {
    50
}

/// Action indices ("LBF actions").
const NONE: u32 = 0;
const LOAD: u32 = 5;

/// Largest accepted field side: keeps cell indices, window arithmetic and the scratch grids small.
const MAX_SIZE: usize = 1024;
/// Largest accepted view radius.
const MAX_SIGHT: usize = 64;
/// Largest level accepted by `set_state` (reset only produces levels 1..=6); keeps every reward
/// product exact in `u64`.
const MAX_LEVEL: u64 = 1 << 20;
/// Placement attempts per player and for all foods together, as in the reference.
const ATTEMPTS: usize = 1000;

/// One player: position (x = column, y = row) and level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Player {
    x: i32,
    y: i32,
    level: u32,
}

/// An LBF instance. All per-step work uses the buffers allocated here, so `step` and
/// `write_obs` never allocate; cloning copies a few small vectors.
#[derive(Debug, Clone)]
pub struct Lbf {
    cfg: LbfConfig,
    /// Field side S.
    size: usize,
    players: Vec<Player>,
    /// Whether `players` hold positions from an earlier episode (or `set_state`) that a respawn
    /// must avoid ("LBF reset", step 1). False right after construction, like the reference's `None`.
    has_positions: bool,
    /// Food level per cell, `[y * S + x]`, 0 = no food.
    food: Vec<u32>,
    /// Number of food items on the field.
    n_food: usize,
    /// Sum of all food levels placed at reset (the reward normaliser).
    food_spawned: u64,
    /// Steps taken in the episode.
    step: u32,
    /// Side of the observation planes: the field padded by `sight` zero cells on every side.
    pw: usize,
    /// Derived observation planes, each `pw × pw` (row-major, padded): player level (of the
    /// highest-index player on the cell), food level, access. Kept up to date incrementally so
    /// that an observation is 3 × side row copies.
    planes: Vec<f32>,
    /// Scratch: the cell each player claims this step.
    claim_cell: Vec<u32>,
    /// Scratch: number of claimants per cell (all zero between steps).
    claims: Vec<u32>,
    /// Scratch: player performs an (effective) LOAD and has not been grouped yet.
    loading: Vec<bool>,
}

impl Lbf {
    /// Build from a configuration, validating it. The instance starts in a placeholder state
    /// (an episode drawn from a fixed seed); call [`Env::reset`] or [`Env::set_state`] before use.
    pub fn new(cfg: &LbfConfig) -> Result<Self> {
        validate(cfg)?;
        let cells = cfg.size * cfg.size;
        let pw = cfg.size + 2 * cfg.sight;
        let mut env = Lbf {
            cfg: cfg.clone(),
            size: cfg.size,
            players: vec![Player { x: 0, y: 0, level: 1 }; cfg.players],
            has_positions: false,
            food: vec![0; cells],
            n_food: 0,
            food_spawned: 0,
            step: 0,
            pw,
            planes: vec![0.0; 3 * pw * pw],
            claim_cell: vec![0; cfg.players],
            claims: vec![0; cells],
            loading: vec![false; cfg.players],
        };
        env.reset(&mut Rng::new(0));
        // The placeholder's positions must not act as stale positions for the first real
        // episode: the reference's players have no position before their first reset.
        env.has_positions = false;
        Ok(env)
    }

    /// The configuration this instance was built from.
    pub fn config(&self) -> &LbfConfig {
        &self.cfg
    }

    #[inline]
    fn idx(&self, x: i32, y: i32) -> usize {
        y as usize * self.size + x as usize
    }

    #[inline]
    fn inside(&self, x: i32, y: i32) -> bool {
        x >= 0 && y >= 0 && (x as usize) < self.size && (y as usize) < self.size
    }

    #[inline]
    fn food_at(&self, x: i32, y: i32) -> u32 {
        if self.inside(x, y) {
            self.food[self.idx(x, y)]
        } else {
            0
        }
    }

    /// The adjacent food cell of a player at (x, y), probing north, south, west, east in the
    /// reference's order (with a correct bounds check, see the module docs).
    fn adjacent_food_cell(&self, x: i32, y: i32) -> Option<(i32, i32)> {
        [(x, y - 1), (x, y + 1), (x - 1, y), (x + 1, y)].into_iter().find(|&(fx, fy)| self.food_at(fx, fy) > 0)
    }

    /// Index of field cell (x, y) in a padded observation plane.
    #[inline]
    fn pidx(&self, x: i32, y: i32) -> usize {
        (y as usize + self.cfg.sight) * self.pw + x as usize + self.cfg.sight
    }

    /// Rebuild the observation planes from the field and the players.
    fn rebuild_planes(&mut self) {
        let pp = self.pw * self.pw;
        self.planes.fill(0.0);
        for y in 0..self.size as i32 {
            for x in 0..self.size as i32 {
                let (c, q) = (self.idx(x, y), self.pidx(x, y));
                let f = self.food[c];
                self.planes[pp + q] = f as f32;
                self.planes[2 * pp + q] = if f == 0 { 1.0 } else { 0.0 };
            }
        }
        self.write_players();
    }

    /// Write every player's level into the planes in index order, so that the later
    /// (higher-index) player wins where players overlap ("LBF observation").
    #[inline]
    fn write_players(&mut self) {
        let pp = self.pw * self.pw;
        for i in 0..self.players.len() {
            let p = self.players[i];
            let q = self.pidx(p.x, p.y);
            self.planes[q] = p.level as f32;
            self.planes[2 * pp + q] = 0.0;
        }
    }

    /// Whether a food may be placed at (x, y) under the spawn spacing rule ("LBF reset", step 3):
    /// no food in the surrounding 3×3 block, none within distance 2 in the same row or column, and
    /// no player on the cell.
    fn food_spot_ok(&self, x: i32, y: i32) -> bool {
        for dy in -1..=1 {
            for dx in -1..=1 {
                if self.food_at(x + dx, y + dy) > 0 {
                    return false;
                }
            }
        }
        for d in -2..=2 {
            if self.food_at(x + d, y) > 0 || self.food_at(x, y + d) > 0 {
                return false;
            }
        }
        !self.players.iter().any(|p| p.x == x && p.y == y)
    }

    /// Effective action and claimed cell of player `i` for requested action `a`, with validity
    /// judged on the pre-step state ("LBF actions"): moves off the grid or into food and LOAD without
    /// adjacent food become NONE.
    #[inline]
    fn effective(&self, i: usize, a: u32) -> (u32, i32, i32) {
        let p = self.players[i];
        let (tx, ty) = match a {
            1 => (p.x, p.y - 1),
            2 => (p.x, p.y + 1),
            3 => (p.x - 1, p.y),
            4 => (p.x + 1, p.y),
            LOAD => {
                return if self.adjacent_food_cell(p.x, p.y).is_some() { (LOAD, p.x, p.y) } else { (NONE, p.x, p.y) };
            }
            _ => return (NONE, p.x, p.y),
        };
        if self.inside(tx, ty) && self.food[self.idx(tx, ty)] == 0 {
            (a, tx, ty)
        } else {
            (NONE, p.x, p.y)
        }
    }

    /// The actions the reference would execute for `actions` (one per player) in the current
    /// state, invalid ones replaced by NONE: the golden files' `effective_actions`. Extra entries
    /// are ignored.
    pub fn effective_actions(&self, actions: &[u32]) -> Vec<u32> {
        actions.iter().take(self.players.len()).enumerate().map(|(i, &a)| self.effective(i, a).0).collect()
    }
}

fn validate(cfg: &LbfConfig) -> Result<()> {
    let err = |m: String| Err(EnvError::config("lbf", m));
    if cfg.size < 3 || cfg.size > MAX_SIZE {
        return err(format!(
            "size must be in 3..={MAX_SIZE} (food spawns only off the border, which needs at least a 3×3 field), got {}",
            cfg.size
        ));
    }
    if cfg.players == 0 {
        return err("players must be at least 1".into());
    }
    if cfg.players > cfg.size * cfg.size {
        return err(format!("{} players do not fit on a {}×{} field ({} cells)", cfg.players, cfg.size, cfg.size, cfg.size * cfg.size));
    }
    let interior = (cfg.size - 2) * (cfg.size - 2);
    if cfg.max_food == 0 || cfg.max_food > interior {
        return err(format!(
            "max_food must be in 1..={interior} (food only spawns on the {interior} non-border cells of a {s}×{s} field), got {}",
            cfg.max_food,
            s = cfg.size
        ));
    }
    if cfg.sight == 0 || cfg.sight > MAX_SIGHT {
        return err(format!("sight must be in 1..={MAX_SIGHT}, got {}", cfg.sight));
    }
    if !cfg.penalty.is_finite() || cfg.penalty < 0.0 {
        return err(format!("penalty must be a finite number >= 0, got {}", cfg.penalty));
    }
    if cfg.max_episode_steps == 0 {
        return err("max_episode_steps must be at least 1".into());
    }
    Ok(())
}

impl Env for Lbf {
    fn dims(&self) -> Dims {
        let side = 2 * self.cfg.sight + 1;
        Dims { n_agents: self.cfg.players, obs_dim: 3 * side * side, n_actions: 6, episode_limit: self.cfg.max_episode_steps }
    }

    /// "LBF reset": players in index order (avoiding food — none yet — and every player's *current*
    /// position, stale ones included), then foods with the spacing rule.
    fn reset(&mut self, rng: &mut Rng) {
        let s = self.size;
        self.food.fill(0);
        self.n_food = 0;
        for i in 0..self.players.len() {
            let mut placed = false;
            for _ in 0..ATTEMPTS {
                // The reference draws the row first, then the column.
                let y = rng.below(s) as i32;
                let x = rng.below(s) as i32;
                let stale = self.has_positions;
                let taken = self.players.iter().enumerate().any(|(j, p)| (j < i || stale) && p.x == x && p.y == y);
                if !taken {
                    // randint(1, max_player_level = 3): exclusive upper bound, so {1, 2} ("LBF quirks").
                    let level = rng.range_inclusive(1, 2) as u32;
                    self.players[i] = Player { x, y, level };
                    placed = true;
                    break;
                }
            }
            if !placed {
                // The reference keeps the old player state. Without one (only possible on an
                // absurdly crowded field) take the first cell no respawned player holds.
                if !self.has_positions {
                    let cell = (0..s * s)
                        .find(|&c| !self.players[..i].iter().any(|p| self.idx(p.x, p.y) == c))
                        .expect("validated: players <= cells");
                    let level = rng.range_inclusive(1, 2) as u32;
                    self.players[i] = Player { x: (cell % s) as i32, y: (cell / s) as i32, level };
                }
            }
        }
        self.has_positions = true;

        // max_level = sum of the three lowest player levels ("LBF reset", step 2).
        let mut low = [u64::MAX; 3];
        for p in &self.players {
            let mut v = p.level as u64;
            for slot in low.iter_mut() {
                if v < *slot {
                    std::mem::swap(&mut v, slot);
                }
            }
        }
        let max_level: u64 = low.iter().filter(|&&v| v != u64::MAX).sum();
        let min_level = if self.cfg.force_coop { max_level } else { 1 };

        let mut attempts = 0;
        while self.n_food < self.cfg.max_food && attempts < ATTEMPTS {
            attempts += 1;
            let y = 1 + rng.below(s - 2) as i32;
            let x = 1 + rng.below(s - 2) as i32;
            if !self.food_spot_ok(x, y) {
                continue;
            }
            // randint(min_level, max_level) has an exclusive upper bound: [1, max_level − 1].
            let level = if min_level == max_level { min_level } else { rng.range_inclusive(min_level as i64, max_level as i64 - 1) as u64 };
            let i = self.idx(x, y);
            self.food[i] = level as u32;
            self.n_food += 1;
        }
        self.food_spawned = self.food.iter().map(|&f| f as u64).sum();
        self.step = 0;
        self.rebuild_planes();
    }

    /// "LBF step": validity on the pre-step state, claims-based movement, grouped loading, penalty,
    /// normalised rewards, then the episode end test.
    fn step(&mut self, actions: &[u32], _chance: &mut dyn StepChance, rewards: &mut [f64]) -> StepStatus {
        let n = self.players.len();
        debug_assert_eq!(actions.len(), n);
        debug_assert_eq!(rewards.len(), n);
        self.step += 1;
        rewards.fill(0.0);

        // Movement: every player claims a cell (its own for NONE and LOAD); a player ends on its
        // claim iff it is the only claimant. No other player blocks a move otherwise ("LBF quirks").
        for (i, &a) in actions.iter().enumerate().take(n) {
            let (eff, tx, ty) = self.effective(i, a);
            let c = self.idx(tx, ty) as u32;
            self.claim_cell[i] = c;
            self.claims[c as usize] += 1;
            self.loading[i] = eff == LOAD;
        }
        let pp = self.pw * self.pw;
        for i in 0..n {
            let c = self.claim_cell[i] as usize;
            let p = self.players[i];
            if self.claims[c] == 1 && c != self.idx(p.x, p.y) {
                // Vacate the old cell in the planes (players never stand on food, so it becomes
                // accessible); `write_players` below restores it if another player is still there.
                let q = self.pidx(p.x, p.y);
                self.planes[q] = 0.0;
                self.planes[2 * pp + q] = 1.0;
                self.players[i].x = (c % self.size) as i32;
                self.players[i].y = (c / self.size) as i32;
            }
        }
        for i in 0..n {
            self.claims[self.claim_cell[i] as usize] = 0;
        }
        self.write_players();

        // Loading (loaders never move: they claim their own cell). Each group is the set of
        // loaders adjacent to one food.
        for i in 0..n {
            if !self.loading[i] {
                continue;
            }
            let p = self.players[i];
            let Some((fx, fy)) = self.adjacent_food_cell(p.x, p.y) else {
                self.loading[i] = false;
                continue;
            };
            let adjacent = |q: &Player| (q.x - fx).abs() + (q.y - fy).abs() == 1;
            let mut group_level: u64 = 0;
            for j in i..n {
                if self.loading[j] && adjacent(&self.players[j]) {
                    group_level += self.players[j].level as u64;
                }
            }
            let fi = self.idx(fx, fy);
            let food_level = self.food[fi] as u64;
            let success = group_level >= food_level;
            // Reference: float(level * food) / float(group_level * food_spawned), one rounding.
            let denom = (group_level * self.food_spawned) as f64;
            for (j, r) in rewards.iter_mut().enumerate().take(n).skip(i) {
                if self.loading[j] && adjacent(&self.players[j]) {
                    self.loading[j] = false;
                    *r = if success { (self.players[j].level as u64 * food_level) as f64 / denom } else { *r - self.cfg.penalty };
                }
            }
            if success {
                self.food[fi] = 0;
                self.n_food -= 1;
                // No player stands on a food cell, so it becomes accessible.
                let q = self.pidx(fx, fy);
                self.planes[pp + q] = 0.0;
                self.planes[2 * pp + q] = 1.0;
            }
        }

        let terminated = self.n_food == 0;
        let truncated = !terminated && self.step >= self.cfg.max_episode_steps;
        StepStatus { terminated, truncated }
    }

    /// "LBF observation": per agent, channels (player level, food level, access) × window rows
    /// (north to south) × window columns (west to east); zero outside the field.
    fn write_obs(&self, out: &mut [f32]) {
        let side = 2 * self.cfg.sight + 1;
        let plane = side * side;
        let dim = 3 * plane;
        let (pw, pp) = (self.pw, self.pw * self.pw);
        debug_assert_eq!(out.len(), self.players.len() * dim);
        for (p, o) in self.players.iter().zip(out.chunks_exact_mut(dim)) {
            // The window's top-left field cell (x − sight, y − sight) is padded cell (x, y).
            let base = p.y as usize * pw + p.x as usize;
            for (ch, dst) in o.chunks_exact_mut(plane).enumerate() {
                copy_window(dst, &self.planes[ch * pp + base..], pw, side);
            }
        }
    }

    fn step_count(&self) -> u32 {
        self.step
    }

    fn state(&self) -> Value {
        let players: Vec<Value> = self.players.iter().map(|p| json!({"pos": [p.x, p.y], "level": p.level})).collect();
        let mut foods = Vec::with_capacity(self.n_food);
        for (c, &f) in self.food.iter().enumerate() {
            if f > 0 {
                foods.push(json!({"pos": [c % self.size, c / self.size], "level": f}));
            }
        }
        json!({
            "width": self.size,
            "height": self.size,
            "food_spawned": self.food_spawned,
            "step": self.step,
            "players": players,
            "foods": foods,
        })
    }

    /// Accepts the golden schema (`tests/golden/README.md`, "LBF"). `width`/`height` are optional
    /// but must match the configuration; `food_spawned` is optional (absent: keep the current
    /// value, or the sum of the given foods if the env has none yet); `step`, `players` and `foods`
    /// are required.
    fn set_state(&mut self, state: &Value) -> Result<()> {
        let err = |m: String| EnvError::state("lbf", m);
        let obj = state.as_object().ok_or_else(|| err("state must be a JSON object".into()))?;
        let s = self.size;
        check_square_size(obj, s, "field").map_err(err)?;
        let step = parse_step(obj, self.cfg.max_episode_steps).map_err(err)?;

        let players_v = get_array(obj, "players").map_err(err)?;
        if players_v.len() != self.players.len() {
            return Err(err(format!("expected {} players, got {}", self.players.len(), players_v.len())));
        }
        let mut players = Vec::with_capacity(players_v.len());
        for (i, pv) in players_v.iter().enumerate() {
            let what = format!("players[{i}]");
            let (x, y) = parse_pos(pv, &what, s).map_err(err)?;
            let level = parse_level(pv, &what).map_err(err)?;
            players.push(Player { x, y, level });
        }

        let foods_v = get_array(obj, "foods").map_err(err)?;
        let mut food = vec![0u32; s * s];
        for (i, fv) in foods_v.iter().enumerate() {
            let what = format!("foods[{i}]");
            let (x, y) = parse_pos(fv, &what, s).map_err(err)?;
            let level = parse_level(fv, &what).map_err(err)?;
            let c = y as usize * s + x as usize;
            if food[c] != 0 {
                return Err(err(format!("{what} at [{x}, {y}] overlaps another food")));
            }
            if let Some(j) = players.iter().position(|p| p.x == x && p.y == y) {
                return Err(err(format!("{what} at [{x}, {y}] lies under players[{j}] (players never stand on food)")));
            }
            food[c] = level;
        }
        let remaining: u64 = food.iter().map(|&f| f as u64).sum();
        let food_spawned = match obj.get("food_spawned") {
            Some(v) => v.as_u64().ok_or_else(|| err("food_spawned must be a non-negative integer".into()))?,
            None if self.food_spawned > 0 => self.food_spawned,
            None => remaining,
        };
        if food_spawned < remaining {
            return Err(err(format!(
                "food_spawned ({food_spawned}{}) is less than the sum of the remaining food levels ({remaining})",
                if obj.contains_key("food_spawned") { "" } else { ", kept from the current episode" }
            )));
        }
        if food_spawned > MAX_LEVEL * (s * s) as u64 {
            return Err(err(format!("food_spawned {food_spawned} is implausibly large")));
        }

        self.players = players;
        self.has_positions = true;
        self.n_food = foods_v.len();
        self.food = food;
        self.food_spawned = food_spawned;
        self.step = step;
        self.rebuild_planes();
        Ok(())
    }

    /// 40-px cells on black with white grid lines (the v1.1.1 look, "LBF rendering"); foods are red
    /// circles with their level, players coloured circles with a round level badge.
    fn render_rgb(&self) -> Frame {
        const CELL: i64 = 40;
        let s = self.size as i64;
        let mut f = Frame::new((s * CELL + 1) as usize, (s * CELL + 1) as usize, [0, 0, 0]);
        for k in 0..=s {
            f.fill_rect(k * CELL, 0, 1, s * CELL + 1, [255, 255, 255]);
            f.fill_rect(0, k * CELL, s * CELL + 1, 1, [255, 255, 255]);
        }
        let centre = |x: i32, y: i32| ((x as i64 * CELL) as f64 + CELL as f64 / 2.0, (y as i64 * CELL) as f64 + CELL as f64 / 2.0);
        for (c, &lvl) in self.food.iter().enumerate() {
            if lvl == 0 {
                continue;
            }
            let (cx, cy) = centre((c % self.size) as i32, (c / self.size) as i32);
            f.fill_circle(cx, cy, CELL as f64 * 0.36, [200, 30, 40], 1.0);
            f.fill_rect(cx as i64 - 1, (cy - CELL as f64 * 0.45) as i64, 3, 5, [60, 160, 60]);
            draw_label(&mut f, cx, cy, &lvl.to_string(), [255, 255, 255]);
        }
        for (i, p) in self.players.iter().enumerate() {
            let (cx, cy) = centre(p.x, p.y);
            f.fill_circle(cx, cy, CELL as f64 * 0.32, PLAYER_COLORS[i % PLAYER_COLORS.len()], 1.0);
            // Level badge: black disc with a white rim in the lower right corner.
            let (bx, by) = (cx + CELL as f64 * 0.25, cy + CELL as f64 * 0.25);
            f.fill_circle(bx, by, 8.0, [255, 255, 255], 1.0);
            f.fill_circle(bx, by, 6.5, [0, 0, 0], 1.0);
            draw_label(&mut f, bx, by, &p.level.to_string(), [255, 255, 255]);
        }
        f
    }

    /// One two-character token per cell: `..` empty, `f<level>` food, `<letter><level>` player
    /// (A = agent 0), `++` several players; then a legend.
    fn render_text(&self) -> String {
        let s = self.size;
        let mut out = format!(
            "LBF {s}x{s}  step {}/{}  food {} left (spawned level sum {})\n",
            self.step, self.cfg.max_episode_steps, self.n_food, self.food_spawned
        );
        for y in 0..s {
            for x in 0..s {
                if x > 0 {
                    out.push(' ');
                }
                let c = y * s + x;
                let here: Vec<usize> = (0..self.players.len()).filter(|&i| self.idx(self.players[i].x, self.players[i].y) == c).collect();
                match (here.as_slice(), self.food[c]) {
                    ([], 0) => out.push_str(".."),
                    ([], f) => {
                        out.push('f');
                        out.push(level_char(f));
                    }
                    ([i], _) => {
                        out.push(agent_char(*i));
                        out.push(level_char(self.players[*i].level));
                    }
                    _ => out.push_str("++"),
                }
            }
            out.push('\n');
        }
        for (i, p) in self.players.iter().enumerate() {
            out.push_str(&format!("{} = agent {i}, level {}, at [{}, {}]\n", agent_char(i), p.level, p.x, p.y));
        }
        out
    }
}

const PLAYER_COLORS: [Color; 6] = [[66, 133, 244], [255, 160, 0], [156, 39, 176], [0, 172, 193], [240, 98, 146], [124, 179, 66]];

/// Draw `text` centred at (cx, cy) with the 3×5 font at scale 2.
fn draw_label(f: &mut Frame, cx: f64, cy: f64, text: &str, c: Color) {
    let w = Frame::text_width(text, 2);
    f.text(cx as i64 - w / 2, cy as i64 - 5, text, 2, c);
}

fn agent_char(i: usize) -> char {
    if i < 26 {
        (b'A' + i as u8) as char
    } else {
        '@'
    }
}

fn level_char(l: u32) -> char {
    char::from_digit(l, 10).unwrap_or('*')
}

fn get_array<'a>(obj: &'a Map<String, Value>, key: &str) -> std::result::Result<&'a Vec<Value>, String> {
    obj.get(key).ok_or_else(|| format!("missing field {key:?}"))?.as_array().ok_or_else(|| format!("{key} must be a list"))
}

/// `{"pos": [x, y], ...}` with the position inside an S×S field.
fn parse_pos(v: &Value, what: &str, s: usize) -> std::result::Result<(i32, i32), String> {
    let pos = v.get("pos").ok_or_else(|| format!("{what}: missing field \"pos\""))?;
    parse_xy(pos, &format!("{what}.pos"), s)
}

fn parse_level(v: &Value, what: &str) -> std::result::Result<u32, String> {
    let l = v.get("level").ok_or_else(|| format!("{what}: missing field \"level\""))?;
    match l.as_u64() {
        Some(l) if (1..=MAX_LEVEL).contains(&l) => Ok(l as u32),
        _ => Err(format!("{what}.level must be an integer in 1..={MAX_LEVEL}, got {l}")),
    }
}
