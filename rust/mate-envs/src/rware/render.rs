//! Pictures of the warehouse: an RGB frame in the reference viewer's style
//! (`docs/environments.md#rware-rendering`) and a compact text grid for terminals, logs and tests.

use super::{Cell, Rware, FACING, NONE};
use crate::render::{Color, Frame};
use std::fmt::Write;

/// Cell size in pixels (the reference viewer's 30 px), plus 1-px grid lines.
const CELL: i64 = 30;
const WHITE: Color = [255, 255, 255];
const BLACK: Color = [0, 0, 0];
const GOAL: Color = [60, 60, 60];
const SHELF: Color = [72, 61, 139];
const REQUESTED: Color = [0, 128, 128];
const AGENT: Color = [255, 140, 0];
const AGENT_LOADED: Color = [255, 0, 0];

impl Rware {
    pub(super) fn render_frame(&self) -> Frame {
        let st = &*self.st;
        let (w, h) = (st.width as i64, st.height as i64);
        let pitch = CELL + 1;
        let mut f = Frame::new((w * pitch + 1) as usize, (h * pitch + 1) as usize, WHITE);
        for k in 0..=w {
            f.fill_rect(k * pitch, 0, 1, h * pitch + 1, BLACK);
        }
        for k in 0..=h {
            f.fill_rect(0, k * pitch, w * pitch + 1, 1, BLACK);
        }
        let origin = |cell: u32| {
            let (x, y) = self.xy(cell);
            (x as i64 * pitch + 1, y as i64 * pitch + 1)
        };
        for &g in &st.goals {
            let (x0, y0) = origin(g);
            f.fill_rect(x0, y0, CELL, CELL, GOAL);
            let scale = 3;
            let (tw, th) = (Frame::text_width("G", scale), 5 * scale);
            f.text(x0 + (CELL - tw) / 2, y0 + (CELL - th) / 2, "G", scale, WHITE);
        }
        for (k, &c) in self.shelf_cell.iter().enumerate() {
            let (x0, y0) = origin(c);
            let colour = if self.req_slot[k] != NONE { REQUESTED } else { SHELF };
            f.fill_rect(x0 + 2, y0 + 2, CELL - 4, CELL - 4, colour);
        }
        for i in 0..st.n_agents {
            let (x0, y0) = origin(self.agent_cell[i]);
            let (cx, cy) = (x0 as f64 + CELL as f64 / 2.0, y0 as f64 + CELL as f64 / 2.0);
            let r = 10.0;
            let hex: Vec<(f64, f64)> = (0..6)
                .map(|k| {
                    let a = std::f64::consts::PI / 3.0 * k as f64;
                    (cx + r * a.cos(), cy + r * a.sin())
                })
                .collect();
            let colour = if self.carrying[i] != NONE { AGENT_LOADED } else { AGENT };
            f.fill_convex_polygon(&hex, colour);
            let (dx, dy) = FACING[self.agent_dir[i] as usize];
            f.line((cx, cy), (cx + dx as f64 * r, cy + dy as f64 * r), 2.0, BLACK);
        }
        f
    }

    pub(super) fn render_chars(&self) -> String {
        let st = &*self.st;
        let mut grid: Vec<char> = st.layout.cells.iter().map(|c| if *c == Cell::Goal { 'g' } else { '.' }).collect();
        for (k, &c) in self.shelf_cell.iter().enumerate() {
            grid[c as usize] = if self.req_slot[k] != NONE { 'X' } else { 'x' };
        }
        for i in 0..st.n_agents {
            let loaded = self.carrying[i] != NONE;
            let d = self.agent_dir[i] as usize;
            let ch = if loaded { ['U', 'D', 'L', 'R'][d] } else { ['^', 'v', '<', '>'][d] };
            grid[self.agent_cell[i] as usize] = ch;
        }
        let mut s = String::new();
        let _ = writeln!(s, "step {}/{}  requests {:?}", self.step, st.max_steps, self.queue);
        for row in grid.chunks(st.width) {
            s.extend(row);
            s.push('\n');
        }
        for i in 0..st.n_agents {
            let (x, y) = self.xy(self.agent_cell[i]);
            let dir = ["UP", "DOWN", "LEFT", "RIGHT"][self.agent_dir[i] as usize];
            let _ = write!(s, "agent {i} at ({x},{y}) facing {dir}");
            if self.carrying[i] != NONE {
                let _ = write!(s, " carrying shelf {}", self.carrying[i]);
            }
            s.push('\n');
        }
        s.push_str("legend: x shelf, X requested shelf, g goal, . corridor/free shelf location, ^v<> agent (facing), UDLR agent carrying a shelf\n");
        s
    }
}
