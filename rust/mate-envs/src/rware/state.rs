//! The state as JSON, in the golden schema (`tests/golden/README.md`, "RWARE"):
//! `width, height, layout, goals` (static) and `step, agents [{pos, dir, carrying}], shelves,
//! requests` (dynamic). Positions are `[x, y]`; shelves and requests are 0-based shelf indices.
//!
//! `set_state` parses and validates everything into temporaries first and only then writes, so a
//! rejected state leaves the environment untouched.

use super::{Rware, NONE};
use crate::error::{EnvError, Result};
use serde_json::{json, Map, Value};

fn bad(msg: impl Into<String>) -> EnvError {
    EnvError::state("rware", msg)
}

fn uint(v: &Value, what: &str) -> Result<u64> {
    v.as_u64().ok_or_else(|| bad(format!("{what} must be a non-negative integer, got {v}")))
}

impl Rware {
    fn pos_json(&self, cell: u32) -> Value {
        let (x, y) = self.xy(cell);
        json!([x, y])
    }

    pub(super) fn state_json(&self) -> Value {
        let st = &*self.st;
        let agents: Vec<Value> = (0..st.n_agents)
            .map(|i| {
                let carrying = if self.carrying[i] == NONE { Value::Null } else { json!(self.carrying[i]) };
                json!({ "pos": self.pos_json(self.agent_cell[i]), "dir": self.agent_dir[i], "carrying": carrying })
            })
            .collect();
        let shelves: Vec<Value> = self.shelf_cell.iter().map(|&c| self.pos_json(c)).collect();
        let goals: Vec<Value> = st.layout.goals.iter().map(|&(x, y)| json!([x, y])).collect();
        let mut m = Map::new();
        m.insert("width".into(), json!(st.width));
        m.insert("height".into(), json!(st.height));
        m.insert("layout".into(), json!(st.layout.rows()));
        m.insert("goals".into(), Value::Array(goals));
        m.insert("step".into(), json!(self.step));
        m.insert("agents".into(), Value::Array(agents));
        m.insert("shelves".into(), Value::Array(shelves));
        m.insert("requests".into(), json!(self.queue));
        Value::Object(m)
    }

    /// Parse `[x, y]` into a cell index, checking bounds.
    fn parse_pos(&self, v: &Value, what: &str) -> Result<u32> {
        let st = &*self.st;
        let arr = v.as_array().filter(|a| a.len() == 2).ok_or_else(|| bad(format!("{what} must be [x, y], got {v}")))?;
        let x = uint(&arr[0], &format!("{what}[0] (x)"))?;
        let y = uint(&arr[1], &format!("{what}[1] (y)"))?;
        if x >= st.width as u64 || y >= st.height as u64 {
            return Err(bad(format!("{what} = [{x}, {y}] is outside the {}x{} grid", st.width, st.height)));
        }
        Ok((y as usize * st.width + x as usize) as u32)
    }

    fn check_static(&self, obj: &Map<String, Value>) -> Result<()> {
        let st = &*self.st;
        if let Some(v) = obj.get("width") {
            if v.as_u64() != Some(st.width as u64) {
                return Err(bad(format!("width {v} does not match this env's layout width {}", st.width)));
            }
        }
        if let Some(v) = obj.get("height") {
            if v.as_u64() != Some(st.height as u64) {
                return Err(bad(format!("height {v} does not match this env's layout height {}", st.height)));
            }
        }
        if let Some(v) = obj.get("layout") {
            let ours = st.layout.rows();
            let theirs: Option<Vec<&str>> = v.as_array().and_then(|a| a.iter().map(Value::as_str).collect());
            let same = theirs.as_ref().is_some_and(|t| t.len() == ours.len() && t.iter().zip(&ours).all(|(a, b)| a == b));
            if !same {
                return Err(bad(format!("layout {v} does not match this env's layout {ours:?}")));
            }
        }
        if let Some(v) = obj.get("goals") {
            let ours: Vec<Value> = st.layout.goals.iter().map(|&(x, y)| json!([x, y])).collect();
            if *v != Value::Array(ours.clone()) {
                return Err(bad(format!("goals {v} do not match this env's goals {}", Value::Array(ours))));
            }
        }
        Ok(())
    }

    pub(super) fn set_state_json(&mut self, s: &Value) -> Result<()> {
        let st = self.st.clone();
        let obj = s.as_object().ok_or_else(|| bad("the state must be a JSON object"))?;
        self.check_static(obj)?;
        let field = |k: &str| obj.get(k).ok_or_else(|| bad(format!("missing field {k:?}")));

        let step = uint(field("step")?, "step")?;
        if step > st.max_steps as u64 {
            return Err(bad(format!("step {step} is beyond the episode limit {}", st.max_steps)));
        }

        let agents = field("agents")?.as_array().ok_or_else(|| bad("agents must be a list"))?;
        if agents.len() != st.n_agents {
            return Err(bad(format!("agents has {} entries, this env has {} agents", agents.len(), st.n_agents)));
        }
        let mut cells = Vec::with_capacity(st.n_agents);
        let mut dirs = Vec::with_capacity(st.n_agents);
        let mut carrying = Vec::with_capacity(st.n_agents);
        for (i, a) in agents.iter().enumerate() {
            let a = a.as_object().ok_or_else(|| bad(format!("agents[{i}] must be an object {{pos, dir, carrying}}")))?;
            let pos = a.get("pos").ok_or_else(|| bad(format!("agents[{i}] is missing \"pos\"")))?;
            let cell = self.parse_pos(pos, &format!("agents[{i}].pos"))?;
            if let Some(j) = cells.iter().position(|&c| c == cell) {
                return Err(bad(format!("agents {j} and {i} are both at {pos}; agents need distinct cells")));
            }
            let dir = uint(a.get("dir").ok_or_else(|| bad(format!("agents[{i}] is missing \"dir\"")))?, &format!("agents[{i}].dir"))?;
            if dir > 3 {
                return Err(bad(format!("agents[{i}].dir = {dir}; valid directions are 0 UP, 1 DOWN, 2 LEFT, 3 RIGHT")));
            }
            let carry = match a.get("carrying") {
                None | Some(Value::Null) => NONE,
                Some(v) => {
                    let k = uint(v, &format!("agents[{i}].carrying"))?;
                    if k >= st.n_shelves as u64 {
                        return Err(bad(format!("agents[{i}].carrying = {k}, but there are only {} shelves", st.n_shelves)));
                    }
                    if let Some(j) = carrying.iter().position(|&c| c == k as u32) {
                        return Err(bad(format!("agents {j} and {i} both carry shelf {k}")));
                    }
                    k as u32
                }
            };
            cells.push(cell);
            dirs.push(dir as u8);
            carrying.push(carry);
        }

        let shelves = field("shelves")?.as_array().ok_or_else(|| bad("shelves must be a list of [x, y]"))?;
        if shelves.len() != st.n_shelves {
            return Err(bad(format!("shelves has {} entries, this layout has {} shelves", shelves.len(), st.n_shelves)));
        }
        let mut shelf_cells = Vec::with_capacity(st.n_shelves);
        let mut owner = vec![NONE; st.width * st.height];
        for (k, v) in shelves.iter().enumerate() {
            let cell = self.parse_pos(v, &format!("shelves[{k}]"))?;
            if owner[cell as usize] != NONE {
                return Err(bad(format!("shelves {} and {k} are both at {v}; shelves need distinct cells", owner[cell as usize])));
            }
            owner[cell as usize] = k as u32;
            shelf_cells.push(cell);
        }
        for k in 0..st.n_shelves {
            let carrier = carrying.iter().position(|&c| c == k as u32);
            match carrier {
                Some(i) if cells[i] != shelf_cells[k] => {
                    return Err(bad(format!(
                        "shelf {k} is carried by agent {i} but is at {}, not at the agent's {}",
                        shelves[k], agents[i]["pos"]
                    )))
                }
                None if st.highway[shelf_cells[k] as usize] => {
                    return Err(bad(format!(
                        "shelf {k} stands at {} on a corridor/goal cell without a carrier; shelves can only be put down on shelf locations",
                        shelves[k]
                    )))
                }
                _ => {}
            }
        }

        let requests = field("requests")?.as_array().ok_or_else(|| bad("requests must be a list of shelf indices"))?;
        if requests.len() != st.queue_size {
            return Err(bad(format!("requests has {} entries, the request queue has {} slots", requests.len(), st.queue_size)));
        }
        let mut queue = Vec::with_capacity(st.queue_size);
        for (slot, v) in requests.iter().enumerate() {
            let k = uint(v, &format!("requests[{slot}]"))?;
            if k >= st.n_shelves as u64 {
                return Err(bad(format!("requests[{slot}] = {k}, but there are only {} shelves", st.n_shelves)));
            }
            if queue.contains(&(k as u32)) {
                return Err(bad(format!("shelf {k} is requested twice; requests must be distinct")));
            }
            queue.push(k as u32);
        }

        // Everything is valid: commit.
        self.step = step as u32;
        self.agent_cell.copy_from_slice(&cells);
        self.agent_dir.copy_from_slice(&dirs);
        self.carrying.copy_from_slice(&carrying);
        self.shelf_cell.copy_from_slice(&shelf_cells);
        self.queue.copy_from_slice(&queue);
        self.effective.fill(super::action::NOOP);
        self.rebuild_grids();
        Ok(())
    }
}
