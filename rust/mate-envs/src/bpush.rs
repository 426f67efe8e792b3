//! BPUSH: boulder push, as LukasSchaefer/boulderpush @ `bed5f77` (`bpush-{size}-2ag-v0`) runs in
//! the MATE paper, with MATE's `TimeLimit` folded in.
//!
//! N agents on an S×S grid must push a straight boulder of N cells to the grid edge it faces.
//! The boulder only moves when all N agents stand in the N cells directly behind it and all
//! choose its push direction; then the boulder and every agent shift one cell. Otherwise agents
//! move one at a time in a random order and an agent walking into the boulder is penalised.
//! The rules are written up in `docs/environments.md#bpush` (state, reset, actions, step, rewards,
//! observation, rendering and quirks each have a section there); the JSON state schema is in
//! `tests/golden/README.md`, "BPUSH".
//!
//! Reproduced quirks ("BPUSH quirks"): there is no no-op; a push needs the whole team; any walk into the
//! boulder is penalised, also a correct-side push that failed because a teammate did something
//! else; free movement is sequential in a random order (drawn from [`StepChance::order`] on
//! every non-push step), so an agent can follow a teammate only if the teammate moved first;
//! rewards are computed in float32 (the goal step gives `float32(0.1) + 1.0`) and only widened to
//! f64 when returned; the episode limit (MATE's `TimeLimit`) is reported as `truncated`.
//!
//! Only square grids exist (the reference mixes width and height), so one `size` is
//! configured. The env keeps MATE's elapsed-step counter as its own step counter.

use crate::chance::StepChance;
use crate::env::{Dims, Env, StepStatus};
use crate::error::{EnvError, Result};
use crate::grid::{check_square_size, copy_window, parse_step, parse_xy};
use crate::render::{Color, Frame};
use crate::rng::Rng;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

/// Parameters of one BPUSH variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BpushConfig {
    /// Grid side S (square grid).
    pub size: usize,
    /// Number of agents (also the boulder length).
    #[serde(default = "default_agents")]
    pub n_agents: usize,
    /// View radius (4: 9×9 windows).
    #[serde(default = "default_sensor")]
    pub sensor_range: usize,
    /// Penalty for walking into the boulder.
    #[serde(default)]
    pub penalty: f32,
    /// Reward to every agent per push.
    #[serde(default = "default_incentive")]
    pub incentive: f32,
    /// Fixed push direction (0 N, 1 S, 2 W, 3 E); random per episode if absent.
    #[serde(default)]
    pub push_direction: Option<u8>,
    /// Episode length (the MATE TimeLimit).
    #[serde(default = "default_max_steps")]
    pub max_steps: u32,
}
fn default_agents() -> usize {
    2
}
fn default_sensor() -> usize {
    4
}
fn default_incentive() -> f32 {
    0.1
}
fn default_max_steps() -> u32 {
    50
}

/// Largest accepted grid side.
const MAX_SIZE: usize = 1024;
/// Largest accepted sensor range.
const MAX_SENSOR: usize = 64;
/// Direction names in enum order (actions and push direction share the numbering).
const DIR_NAMES: [&str; 4] = ["NORTH", "SOUTH", "WEST", "EAST"];

/// Unit step of direction `d`: 0 NORTH (−y), 1 SOUTH (+y), 2 WEST (−x), 3 EAST (+x).
#[inline]
fn delta(d: u32) -> (i32, i32) {
    match d {
        0 => (0, -1),
        1 => (0, 1),
        2 => (-1, 0),
        _ => (1, 0),
    }
}

/// A BPUSH instance. `step` and `write_obs` use only buffers allocated at construction.
#[derive(Debug, Clone)]
pub struct Bpush {
    cfg: BpushConfig,
    /// Grid side S.
    size: usize,
    /// Push direction = boulder orientation (0 N, 1 S, 2 W, 3 E).
    dir: u8,
    /// Top/left boulder cell. NORTH/SOUTH boulders are horizontal, WEST/EAST vertical.
    boulder: (i32, i32),
    /// Agent positions (x, y).
    agents: Vec<(i32, i32)>,
    /// Side of the observation planes: the grid padded by `sensor_range` zero cells per side.
    pw: usize,
    /// Derived observation planes, each `pw × pw` (row-major, padded): agents (1.0 where an
    /// agent stands; also the occupancy test of the movement rules), then boulder. Kept up to
    /// date incrementally so that an observation is 2 × side row copies.
    planes: Vec<f32>,
    /// MATE TimeLimit elapsed steps.
    step: u32,
    /// Scratch: the processing order of the current free-movement step.
    order: Vec<usize>,
    /// Scratch: float32 rewards, as the reference computes them.
    rew: Vec<f32>,
}

impl Bpush {
    /// Build from a configuration, validating it. The instance starts in a placeholder episode
    /// drawn from a fixed seed; call [`Env::reset`] or [`Env::set_state`] before use.
    pub fn new(cfg: &BpushConfig) -> Result<Self> {
        validate(cfg)?;
        let n = cfg.n_agents;
        let pw = cfg.size + 2 * cfg.sensor_range;
        let mut env = Bpush {
            cfg: cfg.clone(),
            size: cfg.size,
            dir: cfg.push_direction.unwrap_or(0),
            boulder: (0, 1),
            agents: vec![(0, 0); n],
            pw,
            planes: vec![0.0; 2 * pw * pw],
            step: 0,
            order: (0..n).collect(),
            rew: vec![0.0; n],
        };
        env.reset(&mut Rng::new(0));
        Ok(env)
    }

    /// The configuration this instance was built from.
    pub fn config(&self) -> &BpushConfig {
        &self.cfg
    }

    #[inline]
    fn inside(&self, x: i32, y: i32) -> bool {
        x >= 0 && y >= 0 && (x as usize) < self.size && (y as usize) < self.size
    }

    /// Index of grid cell (x, y) in a padded observation plane.
    #[inline]
    fn pidx(&self, x: i32, y: i32) -> usize {
        (y as usize + self.cfg.sensor_range) * self.pw + x as usize + self.cfg.sensor_range
    }

    /// Whether an agent stands on grid cell (x, y) (which must be inside the grid).
    #[inline]
    fn occupied(&self, x: i32, y: i32) -> bool {
        self.planes[self.pidx(x, y)] != 0.0
    }

    #[inline]
    fn set_agent_plane(&mut self, (x, y): (i32, i32), v: f32) {
        let q = self.pidx(x, y);
        self.planes[q] = v;
    }

    #[inline]
    fn set_boulder_plane(&mut self, v: f32) {
        let pp = self.pw * self.pw;
        for k in 0..self.agents.len() {
            let (x, y) = self.boulder_cell(k);
            let q = self.pidx(x, y);
            self.planes[pp + q] = v;
        }
    }

    /// Unit vector along the boulder (horizontal for NORTH/SOUTH, vertical for WEST/EAST).
    #[inline]
    fn along(dir: u8) -> (i32, i32) {
        if dir < 2 {
            (1, 0)
        } else {
            (0, 1)
        }
    }

    /// Whether (x, y) is a boulder cell.
    #[inline]
    fn is_boulder(&self, x: i32, y: i32) -> bool {
        let (bx, by) = self.boulder;
        let n = self.agents.len() as i32;
        if self.dir < 2 {
            y == by && x >= bx && x < bx + n
        } else {
            x == bx && y >= by && y < by + n
        }
    }

    /// The boulder's k-th cell.
    #[inline]
    fn boulder_cell(&self, k: usize) -> (i32, i32) {
        let (ax, ay) = Self::along(self.dir);
        (self.boulder.0 + ax * k as i32, self.boulder.1 + ay * k as i32)
    }

    /// The goal cell aligned with the boulder's k-th cell on the edge it faces ("BPUSH reset").
    fn goal_cell(&self, k: usize) -> (i32, i32) {
        let (x, y) = self.boulder_cell(k);
        let last = self.size as i32 - 1;
        match self.dir {
            0 => (x, 0),
            1 => (x, last),
            2 => (0, y),
            _ => (last, y),
        }
    }

    /// The boulder covers the goal iff it lies on the edge it faces (the goal is aligned with it
    /// and it only ever moves along the push direction).
    fn at_goal(&self) -> bool {
        let last = self.size as i32 - 1;
        let (bx, by) = self.boulder;
        match self.dir {
            0 => by == 0,
            1 => by == last,
            2 => bx == 0,
            _ => bx == last,
        }
    }

    /// Rebuild both observation planes from the agents and the boulder.
    fn rebuild_planes(&mut self) {
        self.planes.fill(0.0);
        for i in 0..self.agents.len() {
            self.set_agent_plane(self.agents[i], 1.0);
        }
        self.set_boulder_plane(1.0);
    }

    /// "BPUSH step", push: every cell directly behind the boulder holds an agent, every agent chose the
    /// push direction, and (a guard for loaded states only) the boulder stays on the grid.
    fn is_push(&self, actions: &[u32]) -> bool {
        let d = self.dir as u32;
        if actions.iter().any(|&a| a != d) {
            return false;
        }
        let (dx, dy) = delta(d);
        for k in 0..self.agents.len() {
            let (x, y) = self.boulder_cell(k);
            let (bx, by) = (x - dx, y - dy);
            if !self.inside(bx, by) || !self.occupied(bx, by) {
                return false;
            }
        }
        let (fx, fy) = self.boulder_cell(0);
        let (lx, ly) = self.boulder_cell(self.agents.len() - 1);
        self.inside(fx + dx, fy + dy) && self.inside(lx + dx, ly + dy)
    }
}

fn validate(cfg: &BpushConfig) -> Result<()> {
    let err = |m: String| Err(EnvError::config("bpush", m));
    if cfg.n_agents == 0 {
        return err("n_agents must be at least 1".into());
    }
    if cfg.size < cfg.n_agents + 2 || cfg.size > MAX_SIZE {
        return err(format!(
            "size must be in {}..={MAX_SIZE} (at least n_agents + 2, so that the {}-cell boulder, its goal edge and the agents fit), got {}",
            cfg.n_agents + 2,
            cfg.n_agents,
            cfg.size
        ));
    }
    if cfg.sensor_range == 0 || cfg.sensor_range > MAX_SENSOR {
        return err(format!("sensor_range must be in 1..={MAX_SENSOR}, got {}", cfg.sensor_range));
    }
    if let Some(d) = cfg.push_direction {
        if d > 3 {
            return err(format!("push_direction must be 0 (NORTH), 1 (SOUTH), 2 (WEST) or 3 (EAST), got {d}"));
        }
    }
    if !cfg.penalty.is_finite() || cfg.penalty < 0.0 {
        return err(format!("penalty must be a finite number >= 0, got {}", cfg.penalty));
    }
    if !cfg.incentive.is_finite() {
        return err(format!("incentive must be finite, got {}", cfg.incentive));
    }
    if cfg.max_steps == 0 {
        return err("max_steps must be at least 1".into());
    }
    Ok(())
}

impl Env for Bpush {
    fn dims(&self) -> Dims {
        let side = 2 * self.cfg.sensor_range + 1;
        Dims { n_agents: self.cfg.n_agents, obs_dim: 4 + 2 * side * side, n_actions: 4, episode_limit: self.cfg.max_steps }
    }

    /// "BPUSH reset": orientation, boulder position (never on its goal edge), then agents on cells with
    /// neither agent nor boulder (goal cells allowed), in index order.
    fn reset(&mut self, rng: &mut Rng) {
        let s = self.size as i64;
        let n = self.agents.len() as i64;
        self.dir = match self.cfg.push_direction {
            Some(d) => d,
            None => rng.range_inclusive(0, 3) as u8,
        };
        self.boulder = if self.dir < 2 {
            (rng.range_inclusive(0, s - n) as i32, rng.range_inclusive(1, s - 2) as i32)
        } else {
            (rng.range_inclusive(1, s - 2) as i32, rng.range_inclusive(0, s - n) as i32)
        };
        self.planes.fill(0.0);
        for i in 0..self.agents.len() {
            loop {
                let x = rng.range_inclusive(0, s - 1) as i32;
                let y = rng.range_inclusive(0, s - 1) as i32;
                if !self.occupied(x, y) && !self.is_boulder(x, y) {
                    self.agents[i] = (x, y);
                    self.set_agent_plane((x, y), 1.0);
                    break;
                }
            }
        }
        self.set_boulder_plane(1.0);
        self.step = 0;
    }

    /// "BPUSH step": the push test, else free movement in the chance's order; float32 rewards.
    fn step(&mut self, actions: &[u32], chance: &mut dyn StepChance, rewards: &mut [f64]) -> StepStatus {
        let n = self.agents.len();
        debug_assert_eq!(actions.len(), n);
        debug_assert_eq!(rewards.len(), n);
        self.step += 1;
        self.rew.fill(0.0);
        let mut done = false;
        if self.is_push(actions) {
            let (dx, dy) = delta(self.dir as u32);
            self.set_boulder_plane(0.0);
            self.boulder = (self.boulder.0 + dx, self.boulder.1 + dy);
            self.set_boulder_plane(1.0);
            for i in 0..n {
                self.set_agent_plane(self.agents[i], 0.0);
            }
            for i in 0..n {
                let (x, y) = self.agents[i];
                self.agents[i] = (x + dx, y + dy);
                self.set_agent_plane(self.agents[i], 1.0);
            }
            for r in self.rew.iter_mut() {
                *r += self.cfg.incentive;
            }
            done = self.at_goal();
        } else {
            chance.order(&mut self.order);
            for k in 0..n {
                let i = self.order[k];
                let (x, y) = self.agents[i];
                let (dx, dy) = delta(actions[i]);
                let (tx, ty) = (x + dx, y + dy);
                if !self.inside(tx, ty) || self.occupied(tx, ty) {
                    continue;
                }
                if self.is_boulder(tx, ty) {
                    self.rew[i] -= self.cfg.penalty;
                } else {
                    self.set_agent_plane((x, y), 0.0);
                    self.set_agent_plane((tx, ty), 1.0);
                    self.agents[i] = (tx, ty);
                }
            }
        }
        if done {
            for r in self.rew.iter_mut() {
                *r += 1.0f32;
            }
        }
        for (out, &r) in rewards.iter_mut().zip(&self.rew) {
            *out = r as f64;
        }
        StepStatus { terminated: done, truncated: !done && self.step >= self.cfg.max_steps }
    }

    /// "BPUSH observation": push-direction one-hot, then the agents window, then the boulder window
    /// (rows y−r..y+r, columns x−r..x+r); zero outside the grid.
    fn write_obs(&self, out: &mut [f32]) {
        let side = 2 * self.cfg.sensor_range + 1;
        let plane = side * side;
        let dim = 4 + 2 * plane;
        let (pw, pp) = (self.pw, self.pw * self.pw);
        debug_assert_eq!(out.len(), self.agents.len() * dim);
        for (&(ax, ay), o) in self.agents.iter().zip(out.chunks_exact_mut(dim)) {
            let (head, rest) = o.split_at_mut(4);
            head.fill(0.0);
            head[self.dir as usize] = 1.0;
            // The window's top-left grid cell (x − r, y − r) is padded cell (x, y).
            let base = ay as usize * pw + ax as usize;
            for (ch, dst) in rest.chunks_exact_mut(plane).enumerate() {
                copy_window(dst, &self.planes[ch * pp + base..], pw, side);
            }
        }
    }

    fn step_count(&self) -> u32 {
        self.step
    }

    fn state(&self) -> Value {
        let n = self.agents.len();
        let mut goal: Vec<(i32, i32)> = (0..n).map(|k| self.goal_cell(k)).collect();
        goal.sort_by_key(|&(x, y)| (y, x));
        let agents: Vec<Value> = self.agents.iter().map(|&(x, y)| json!({"pos": [x, y]})).collect();
        let cells: Vec<Value> = (0..n)
            .map(|k| {
                let (x, y) = self.boulder_cell(k);
                json!([x, y])
            })
            .collect();
        json!({
            "width": self.size,
            "height": self.size,
            "push_direction": self.dir,
            "goal": goal.iter().map(|&(x, y)| json!([x, y])).collect::<Vec<_>>(),
            "step": self.step,
            "agents": agents,
            "boulder": {"pos": [self.boulder.0, self.boulder.1], "cells": cells},
        })
    }

    /// Accepts the golden schema (`tests/golden/README.md`, "BPUSH"). `width`/`height` are optional
    /// but must match the configuration; `push_direction` is optional (absent: keep the current
    /// one) and must match a fixed configured direction; `goal` and `boulder.cells` are optional
    /// and must agree with the boulder position and direction; `step`, `agents` and `boulder.pos`
    /// are required. A boulder already on its goal edge (a finished episode) is accepted.
    fn set_state(&mut self, state: &Value) -> Result<()> {
        let err = |m: String| EnvError::state("bpush", m);
        let obj = state.as_object().ok_or_else(|| err("state must be a JSON object".into()))?;
        let s = self.size;
        check_square_size(obj, s, "grid").map_err(err)?;
        let dir = match obj.get("push_direction") {
            None => self.dir,
            Some(v) => match v.as_u64() {
                Some(d) if d < 4 => d as u8,
                _ => return Err(err(format!("push_direction must be 0, 1, 2 or 3, got {v}"))),
            },
        };
        if let Some(fixed) = self.cfg.push_direction {
            if dir != fixed {
                return Err(err(format!(
                    "push_direction {dir} ({}) differs from the configured {fixed} ({})",
                    DIR_NAMES[dir as usize], DIR_NAMES[fixed as usize]
                )));
            }
        }
        let step = parse_step(obj, self.cfg.max_steps).map_err(err)?;

        let n = self.agents.len();
        let boulder_v = obj.get("boulder").ok_or_else(|| err("missing field \"boulder\"".into()))?;
        let pos =
            parse_xy(boulder_v.get("pos").ok_or_else(|| err("boulder: missing field \"pos\"".into()))?, "boulder.pos", s).map_err(err)?;
        let (ax, ay) = Self::along(dir);
        let (lx, ly) = (pos.0 + ax * (n as i32 - 1), pos.1 + ay * (n as i32 - 1));
        if lx >= s as i32 || ly >= s as i32 {
            return Err(err(format!(
                "a {n}-cell {} boulder at [{}, {}] does not fit on the {s}×{s} grid",
                if dir < 2 { "horizontal" } else { "vertical" },
                pos.0,
                pos.1
            )));
        }
        // Build the candidate in a copy so that the env stays unchanged on any error below.
        let mut cand = self.clone();
        cand.dir = dir;
        cand.boulder = pos;
        cand.step = step;
        if let Some(cells) = boulder_v.get("cells") {
            let cells = cells.as_array().ok_or_else(|| err("boulder.cells must be a list".into()))?;
            let expected: Vec<(i32, i32)> = (0..n).map(|k| cand.boulder_cell(k)).collect();
            let mut got = Vec::with_capacity(cells.len());
            for (k, c) in cells.iter().enumerate() {
                got.push(parse_xy(c, &format!("boulder.cells[{k}]"), s).map_err(err)?);
            }
            let mut sorted = got.clone();
            sorted.sort_unstable();
            if sorted != expected {
                return Err(err(format!(
                    "boulder.cells {got:?} do not match a {} boulder of {n} cells at {:?} for push direction {}",
                    if dir < 2 { "horizontal" } else { "vertical" },
                    pos,
                    DIR_NAMES[dir as usize]
                )));
            }
        }
        if let Some(goal) = obj.get("goal") {
            let goal = goal.as_array().ok_or_else(|| err("goal must be a list".into()))?;
            let mut got = Vec::with_capacity(goal.len());
            for (k, c) in goal.iter().enumerate() {
                got.push(parse_xy(c, &format!("goal[{k}]"), s).map_err(err)?);
            }
            let mut expected: Vec<(i32, i32)> = (0..n).map(|k| cand.goal_cell(k)).collect();
            got.sort_unstable();
            expected.sort_unstable();
            if got != expected {
                return Err(err(format!(
                    "goal {got:?} is not the {} edge segment aligned with the boulder ({expected:?})",
                    DIR_NAMES[dir as usize]
                )));
            }
        }
        let agents_v = obj
            .get("agents")
            .ok_or_else(|| err("missing field \"agents\"".into()))?
            .as_array()
            .ok_or_else(|| err("agents must be a list".into()))?;
        if agents_v.len() != n {
            return Err(err(format!("expected {n} agents, got {}", agents_v.len())));
        }
        cand.planes.fill(0.0);
        for (i, a) in agents_v.iter().enumerate() {
            let what = format!("agents[{i}]");
            let p = parse_xy(a.get("pos").ok_or_else(|| err(format!("{what}: missing field \"pos\"")))?, &what, s).map_err(err)?;
            if cand.is_boulder(p.0, p.1) {
                return Err(err(format!("{what} at {p:?} stands on the boulder")));
            }
            if cand.occupied(p.0, p.1) {
                return Err(err(format!("{what} at {p:?} shares its cell with another agent")));
            }
            cand.set_agent_plane(p, 1.0);
            cand.agents[i] = p;
        }
        cand.rebuild_planes();
        *self = cand;
        Ok(())
    }

    /// 40-px cells, black grid lines on white; goal edge light green, boulder dark grey with
    /// arrows in front of it showing the push direction, agents as coloured discs with their
    /// index ("BPUSH rendering").
    fn render_rgb(&self) -> Frame {
        const CELL: i64 = 40;
        let s = self.size as i64;
        let mut f = Frame::new((s * CELL + 1) as usize, (s * CELL + 1) as usize, [255, 255, 255]);
        let n = self.agents.len();
        for k in 0..n {
            let (x, y) = self.goal_cell(k);
            f.fill_rect(x as i64 * CELL, y as i64 * CELL, CELL, CELL, [193, 247, 198]);
        }
        for k in 0..n {
            let (x, y) = self.boulder_cell(k);
            f.fill_rect(x as i64 * CELL + 2, y as i64 * CELL + 2, CELL - 3, CELL - 3, [70, 70, 70]);
        }
        // Arrows in the cells just ahead of the boulder, pointing in the push direction.
        let (dx, dy) = delta(self.dir as u32);
        for k in 0..n {
            let (bx, by) = self.boulder_cell(k);
            let (x, y) = (bx + dx, by + dy);
            if !self.inside(x, y) {
                continue;
            }
            let (cx, cy) = (x as f64 * CELL as f64 + CELL as f64 / 2.0, y as f64 * CELL as f64 + CELL as f64 / 2.0);
            let (fx, fy) = (dx as f64, dy as f64);
            let (px, py) = (-fy, fx);
            let h = CELL as f64 * 0.35;
            let tri = [(cx + fx * h, cy + fy * h), (cx + px * h * 0.8, cy + py * h * 0.8), (cx - px * h * 0.8, cy - py * h * 0.8)];
            f.fill_convex_polygon(&tri, [150, 150, 150]);
            f.line((cx, cy), (cx - fx * h, cy - fy * h), 5.0, [150, 150, 150]);
        }
        for k in 0..=s {
            f.fill_rect(k * CELL, 0, 1, s * CELL + 1, [0, 0, 0]);
            f.fill_rect(0, k * CELL, s * CELL + 1, 1, [0, 0, 0]);
        }
        for (i, &(x, y)) in self.agents.iter().enumerate() {
            let (cx, cy) = (x as f64 * CELL as f64 + CELL as f64 / 2.0, y as f64 * CELL as f64 + CELL as f64 / 2.0);
            f.fill_circle(cx, cy, CELL as f64 * 0.34, AGENT_COLORS[i % AGENT_COLORS.len()], 1.0);
            let label = i.to_string();
            let w = Frame::text_width(&label, 2);
            f.text(cx as i64 - w / 2, cy as i64 - 5, &label, 2, [255, 255, 255]);
        }
        f
    }

    /// One character per cell: `.` empty, `g` goal, `#` boulder, agent index (`@` from 10 on).
    fn render_text(&self) -> String {
        let s = self.size;
        let arrow = ['^', 'v', '<', '>'][self.dir as usize];
        let mut out =
            format!("BPUSH {s}x{s}  step {}/{}  push {} ({arrow})\n", self.step, self.cfg.max_steps, DIR_NAMES[self.dir as usize]);
        let n = self.agents.len();
        for y in 0..s as i32 {
            for x in 0..s as i32 {
                if x > 0 {
                    out.push(' ');
                }
                let ch = if let Some(i) = self.agents.iter().position(|&p| p == (x, y)) {
                    char::from_digit(i as u32, 10).unwrap_or('@')
                } else if self.is_boulder(x, y) {
                    '#'
                } else if (0..n).any(|k| self.goal_cell(k) == (x, y)) {
                    'g'
                } else {
                    '.'
                };
                out.push(ch);
            }
            out.push('\n');
        }
        out
    }
}

const AGENT_COLORS: [Color; 6] = [[230, 120, 20], [40, 110, 220], [150, 40, 170], [0, 160, 150], [220, 50, 90], [110, 160, 40]];
