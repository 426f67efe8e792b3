//! Movement-conflict resolution (`docs/environments.md#rware-step`, "Movement conflicts") and the
//! CPython set-order emulation it needs for exact tie-breaking
//! (`docs/environments.md#appendix-hash-order-emulation`).
//!
//! The reference builds a networkx `DiGraph` with one edge start → target per agent and commits
//! agents component by component. Because every occupied cell has exactly one outgoing edge, the
//! graph is a *functional graph* (out-degree ≤ 1) and each weakly connected component either
//! contains exactly one cycle or drains into exactly one empty "sink" cell. We exploit that:
//! following out-pointers labels every node with its component root in O(nodes), with no hash
//! maps and no allocation (all buffers live in [`Resolver`] and are reused every step).
//!
//! Why the set emulation: for tree components, equal-length chains contesting the sink are
//! resolved by networkx's predecessor order, which follows the node order of the component's
//! subgraph view. When the component holds fewer than half of all graph nodes, that order is the
//! iteration order of a Python `set` of `(x, y)` tuples, i.e. it depends on CPython's tuple hash
//! and open-addressing probe sequence. We reproduce it exactly, but only in that rare case.

/// Marker for "no node / no agent".
const NONE: u32 = u32::MAX;

/// CPython ≥ 3.8 `hash((x, y))` for small non-negative ints (64-bit build), spec B.1.
pub fn cpython_tuple_hash(x: u64, y: u64) -> u64 {
    const P1: u64 = 11_400_714_785_074_694_791;
    const P2: u64 = 14_029_467_366_897_019_727;
    const P5: u64 = 2_870_177_450_012_600_261;
    let mut acc = P5;
    for lane in [x, y] {
        acc = acc.wrapping_add(lane.wrapping_mul(P2));
        acc = acc.rotate_left(31);
        acc = acc.wrapping_mul(P1);
    }
    acc = acc.wrapping_add(2 ^ (P5 ^ 3_527_539));
    if acc == u64::MAX {
        1_546_275_796
    } else {
        acc
    }
}

/// An emulated CPython `set` of node ids (no deletions), spec B.2. Keys are compared by id and
/// placed by their precomputed hash; iteration order is slot order, as in CPython.
#[derive(Debug, Clone)]
struct PySet {
    table: Vec<u32>,
    spare: Vec<u32>,
    mask: usize,
    fill: usize,
}

/// CPython's `LINEAR_PROBES`.
const LINEAR_PROBES: usize = 9;

impl PySet {
    /// A set whose table never needs to reallocate for up to `max_keys` keys.
    fn with_capacity(max_keys: usize) -> Self {
        let mut slots = 8;
        while slots <= 4 * max_keys {
            slots <<= 1;
        }
        PySet { table: Vec::with_capacity(slots), spare: Vec::with_capacity(slots), mask: 7, fill: 0 }
    }

    fn clear(&mut self) {
        self.table.clear();
        self.table.resize(8, NONE);
        self.mask = 7;
        self.fill = 0;
    }

    /// `set.add(key)`: probe for the key or the first empty slot (no deletions ever happen, so
    /// there are no dummies), then grow like `set_add_entry` does.
    fn insert(&mut self, key: u32, hashes: &[u64]) {
        let h = hashes[key as usize];
        let mask = self.mask;
        let mut i = (h as usize) & mask;
        let mut perturb = h;
        loop {
            let probes = if i + LINEAR_PROBES <= mask { LINEAR_PROBES } else { 0 };
            for j in i..=i + probes {
                let k = self.table[j];
                if k == key {
                    return;
                }
                if k == NONE {
                    self.table[j] = key;
                    self.fill += 1;
                    if self.fill * 5 >= mask * 3 {
                        self.resize(self.fill * 4, hashes);
                    }
                    return;
                }
            }
            perturb >>= 5;
            i = (i.wrapping_mul(5).wrapping_add(1).wrapping_add(perturb as usize)) & mask;
        }
    }

    /// `set_table_resize`: the smallest power of two strictly greater than `minused`, entries
    /// re-inserted in old-slot order with `set_insert_clean`.
    fn resize(&mut self, minused: usize, hashes: &[u64]) {
        let mut size = 8usize;
        while size <= minused {
            size <<= 1;
        }
        std::mem::swap(&mut self.table, &mut self.spare);
        self.table.clear();
        self.table.resize(size, NONE);
        self.mask = size - 1;
        for s in 0..self.spare.len() {
            let key = self.spare[s];
            if key != NONE {
                Self::insert_clean(&mut self.table, self.mask, key, hashes[key as usize]);
            }
        }
    }

    fn insert_clean(table: &mut [u32], mask: usize, key: u32, h: u64) {
        let mut i = (h as usize) & mask;
        let mut perturb = h;
        loop {
            let probes = if i + LINEAR_PROBES <= mask { LINEAR_PROBES } else { 0 };
            for slot in &mut table[i..=i + probes] {
                if *slot == NONE {
                    *slot = key;
                    return;
                }
            }
            perturb >>= 5;
            i = (i.wrapping_mul(5).wrapping_add(1).wrapping_add(perturb as usize)) & mask;
        }
    }

    fn is_empty(&self) -> bool {
        self.fill == 0
    }
}

/// Reusable buffers for resolving one step's moves. Sized for `n_agents` agents (at most
/// `2·n_agents` graph nodes) on a grid of `n_cells` cells.
#[derive(Debug, Clone)]
pub struct Resolver {
    /// Per grid cell: its node id this step, or NONE (reset to NONE after every step).
    node_of_cell: Vec<u32>,
    /// Per node: its cell.
    node_cell: Vec<u32>,
    /// Per node: the node its single outgoing edge points to, or NONE for an empty sink cell.
    out: Vec<u32>,
    /// Per node: the agent standing there (NONE for sinks).
    agent_of_node: Vec<u32>,
    /// Per agent: its start node.
    agent_node: Vec<u32>,
    /// Per node: its component root (the sink, or the cycle node where the cycle was found).
    root: Vec<u32>,
    /// Per node: 0 unvisited, 1 on the current walk, 2 labelled.
    mark: Vec<u8>,
    walk: Vec<u32>,
    /// Per root: cycle length (0 for tree components).
    cycle_len: Vec<u32>,
    /// Per root: number of nodes in the component.
    comp_size: Vec<u32>,
    /// Per node: length of the longest directed path ending there (tree components only).
    depth: Vec<u32>,
    /// Predecessor lists in edge-creation (= agent index) order, CSR layout.
    pred_start: Vec<u32>,
    pred_list: Vec<u32>,
    pred_fill: Vec<u32>,
    /// Set-order emulation scratch (rare path only).
    rank: Vec<u32>,
    hashes: Vec<u64>,
    visited: Vec<bool>,
    bfs: Vec<u32>,
    frontier: PySet,
    next: PySet,
    c1: PySet,
    c2: PySet,
    n_nodes: usize,
}

impl Resolver {
    /// Buffers for `n_agents` agents on a grid with `n_cells` cells.
    pub fn new(n_cells: usize, n_agents: usize) -> Self {
        let m = 2 * n_agents;
        Resolver {
            node_of_cell: vec![NONE; n_cells],
            node_cell: vec![0; m],
            out: vec![NONE; m],
            agent_of_node: vec![NONE; m],
            agent_node: vec![0; n_agents],
            root: vec![0; m],
            mark: vec![0; m],
            walk: Vec::with_capacity(m),
            cycle_len: vec![0; m],
            comp_size: vec![0; m],
            depth: vec![0; m],
            pred_start: vec![0; m + 1],
            pred_list: vec![0; n_agents],
            pred_fill: vec![0; m],
            rank: vec![0; m],
            hashes: vec![0; m],
            visited: vec![false; m],
            bfs: Vec::with_capacity(m),
            frontier: PySet::with_capacity(m),
            next: PySet::with_capacity(m),
            c1: PySet::with_capacity(m),
            c2: PySet::with_capacity(m),
            n_nodes: 0,
        }
    }

    fn node(&mut self, cell: u32) -> u32 {
        let id = self.node_of_cell[cell as usize];
        if id != NONE {
            return id;
        }
        let id = self.n_nodes as u32;
        self.node_of_cell[cell as usize] = id;
        self.node_cell[self.n_nodes] = cell;
        let k = self.n_nodes;
        self.out[k] = NONE;
        self.agent_of_node[k] = NONE;
        self.mark[k] = 0;
        self.depth[k] = 0;
        self.comp_size[k] = 0;
        self.pred_fill[k] = 0;
        self.n_nodes += 1;
        id
    }

    /// Decide which agents' moves are committed. `starts[i]` / `targets[i]` are agent i's cell
    /// and requested cell (equal unless it requested FORWARD and was not carry-cancelled); cells
    /// are `y * width + x`; starts must be distinct. Sets `committed[i]` for every agent whose
    /// action executes; the others must have requested FORWARD and become NOOP.
    pub fn resolve(&mut self, width: usize, starts: &[u32], targets: &[u32], committed: &mut [bool]) {
        let n_agents = starts.len();
        // Build the graph; nodes are registered in first-seen order (s_i before t_i), which is
        // networkx's node order for G.
        self.n_nodes = 0;
        for i in 0..n_agents {
            let s = self.node(starts[i]);
            let t = self.node(targets[i]);
            self.out[s as usize] = t;
            self.agent_of_node[s as usize] = i as u32;
            self.agent_node[i] = s;
        }
        let n = self.n_nodes;

        // Label components by following out-pointers (functional graph). Per-node scratch
        // (mark, depth, comp_size, pred_fill) was zeroed when the node was registered.
        for v0 in 0..n as u32 {
            if self.mark[v0 as usize] != 0 {
                continue;
            }
            self.walk.clear();
            let mut v = v0;
            let root = loop {
                match self.mark[v as usize] {
                    2 => break self.root[v as usize],
                    1 => {
                        // Found the component's cycle; v is on it.
                        let pos = self.walk.iter().position(|&w| w == v).unwrap_or(0);
                        self.cycle_len[v as usize] = (self.walk.len() - pos) as u32;
                        break v;
                    }
                    _ => {}
                }
                self.mark[v as usize] = 1;
                self.walk.push(v);
                let next = self.out[v as usize];
                if next == NONE {
                    self.cycle_len[v as usize] = 0;
                    break v;
                }
                v = next;
            };
            for &w in &self.walk {
                self.mark[w as usize] = 2;
                self.root[w as usize] = root;
            }
        }
        for v in 0..n {
            self.comp_size[self.root[v] as usize] += 1;
        }

        committed[..n_agents].fill(false);

        // Cyclic components: commit the cycle unless it is a head-on swap (length 2).
        for r in 0..n {
            if self.root[r] as usize != r || self.out[r] == NONE {
                continue;
            }
            if self.cycle_len[r] == 2 {
                continue;
            }
            let mut w = r as u32;
            loop {
                committed[self.agent_of_node[w as usize] as usize] = true;
                w = self.out[w as usize];
                if w as usize == r {
                    break;
                }
            }
        }

        // Tree components: longest path ending at each node (walk forward from every node).
        let mut any_tree = false;
        for u in 0..n {
            if self.out[self.root[u] as usize] != NONE {
                continue; // cyclic component
            }
            any_tree = true;
            let (mut w, mut k) = (u, 0u32);
            loop {
                if self.depth[w] < k {
                    self.depth[w] = k;
                }
                let nx = self.out[w];
                if nx == NONE {
                    break;
                }
                w = nx as usize;
                k += 1;
            }
        }
        if !any_tree {
            self.clear_cells();
            return;
        }

        // Predecessor lists in edge-creation (agent) order.
        for i in 0..n_agents {
            let v = self.out[self.agent_node[i] as usize];
            self.pred_fill[v as usize] += 1;
        }
        self.pred_start[0] = 0;
        for v in 0..n {
            self.pred_start[v + 1] = self.pred_start[v] + self.pred_fill[v];
            self.pred_fill[v] = self.pred_start[v];
        }
        for i in 0..n_agents {
            let u = self.agent_node[i];
            let v = self.out[u as usize] as usize;
            self.pred_list[self.pred_fill[v] as usize] = u;
            self.pred_fill[v] += 1;
        }

        // From each sink, follow the predecessor with the longest chain (ties: component order).
        for r in 0..n {
            if self.root[r] as usize != r || self.out[r] != NONE {
                continue;
            }
            let mut ranked = false;
            let mut cur = r;
            loop {
                let (a, b) = (self.pred_start[cur] as usize, self.pred_start[cur + 1] as usize);
                if a == b {
                    break;
                }
                let mut best = self.pred_list[a];
                let mut tie = false;
                for k in a + 1..b {
                    let u = self.pred_list[k];
                    if self.depth[u as usize] > self.depth[best as usize] {
                        best = u;
                        tie = false;
                    } else if self.depth[u as usize] == self.depth[best as usize] {
                        tie = true;
                    }
                }
                if tie {
                    // The subgraph view iterates G's node order unless the component is small
                    // relative to G (networkx FilterAtlas: 2·|C| < |G|), then the set's order.
                    let set_order = 2 * (self.comp_size[r] as usize) < n;
                    if set_order && !ranked {
                        self.rank_by_set_order(r as u32, width);
                        ranked = true;
                    }
                    let key = |s: &Self, u: u32| if set_order { s.rank[u as usize] } else { u };
                    let dmax = self.depth[best as usize];
                    for k in a..b {
                        let u = self.pred_list[k];
                        if self.depth[u as usize] == dmax && key(self, u) < key(self, best) {
                            best = u;
                        }
                    }
                }
                committed[self.agent_of_node[best as usize] as usize] = true;
                cur = best as usize;
            }
        }
        self.clear_cells();
    }

    fn clear_cells(&mut self) {
        for v in 0..self.n_nodes {
            self.node_of_cell[self.node_cell[v] as usize] = NONE;
        }
    }

    /// Compute `rank[v]` for the nodes of component `r` as their position in the iteration
    /// order of the set networkx 2.8 ends up iterating (Appendix B.3): BFS over frontier sets
    /// (`_plain_bfs`), the component set built from the BFS order, and the subgraph's
    /// `show_nodes` set built from the component set's iteration order.
    fn rank_by_set_order(&mut self, r: u32, width: usize) {
        let n = self.n_nodes;
        for v in 0..n {
            let c = self.node_cell[v] as usize;
            self.hashes[v] = cpython_tuple_hash((c % width) as u64, (c / width) as u64);
        }
        let v0 = (0..n as u32).find(|&v| self.root[v as usize] == r).unwrap_or(r);
        self.visited[..n].fill(false);
        self.bfs.clear();
        self.frontier.clear();
        self.frontier.insert(v0, &self.hashes);
        while !self.frontier.is_empty() {
            self.next.clear();
            for s in 0..self.frontier.table.len() {
                let v = self.frontier.table[s];
                if v == NONE || self.visited[v as usize] {
                    continue;
                }
                self.visited[v as usize] = true;
                self.bfs.push(v);
                let succ = self.out[v as usize];
                if succ != NONE {
                    self.next.insert(succ, &self.hashes);
                }
                for k in self.pred_start[v as usize]..self.pred_start[v as usize + 1] {
                    let u = self.pred_list[k as usize];
                    self.next.insert(u, &self.hashes);
                }
            }
            std::mem::swap(&mut self.frontier, &mut self.next);
        }
        self.c1.clear();
        for k in 0..self.bfs.len() {
            self.c1.insert(self.bfs[k], &self.hashes);
        }
        self.c2.clear();
        for s in 0..self.c1.table.len() {
            let v = self.c1.table[s];
            if v != NONE {
                self.c2.insert(v, &self.hashes);
            }
        }
        let mut k = 0;
        for s in 0..self.c2.table.len() {
            let v = self.c2.table[s];
            if v != NONE {
                self.rank[v as usize] = k;
                k += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tuple_hash_matches_cpython() {
        // Values computed with CPython 3.11: hash((0, 0)), hash((1, 2)), hash((7, 3)).
        assert_eq!(cpython_tuple_hash(0, 0) as i64, -8_458_139_203_682_520_985);
        assert_eq!(cpython_tuple_hash(1, 2) as i64, -3_550_055_125_485_641_917);
        assert_eq!(cpython_tuple_hash(7, 3) as i64, 8_082_331_787_402_686_543);
    }

    fn run(width: usize, starts: &[u32], targets: &[u32]) -> Vec<bool> {
        let mut r = Resolver::new(100, starts.len());
        let mut c = vec![false; starts.len()];
        r.resolve(width, starts, targets, &mut c);
        c
    }

    #[test]
    fn basic_cases() {
        // Head-on swap: both frozen.
        assert_eq!(run(10, &[0, 1], &[1, 0]), vec![false, false]);
        // Train: 0 -> 1 -> 2 (empty): both move.
        assert_eq!(run(10, &[0, 1], &[1, 2]), vec![true, true]);
        // Contest for cell 5 from 4 and 6: the earlier-registered wins.
        assert_eq!(run(10, &[6, 4], &[5, 5]), vec![true, false]);
        // 2x2 rotation (cells 0,1,11,10 on width 10).
        assert_eq!(run(10, &[0, 1, 11, 10], &[1, 11, 10, 0]), vec![true; 4]);
        // Longest chain wins: 3 -> 4 -> 5 contested by 6 -> 5; agent order puts 6 first.
        assert_eq!(run(10, &[6, 4, 3], &[5, 5, 4]), vec![false, true, true]);
    }

    fn set_order(cells: &[(u64, u64)], seq: &[u32]) -> Vec<(u64, u64)> {
        let hashes: Vec<u64> = cells.iter().map(|&(x, y)| cpython_tuple_hash(x, y)).collect();
        let mut s = PySet::with_capacity(cells.len());
        s.clear();
        for &k in seq {
            s.insert(k, &hashes);
        }
        s.table.iter().filter(|&&k| k != NONE).map(|&k| cells[k as usize]).collect()
    }

    #[test]
    fn set_iteration_order_matches_cpython() {
        // Expected orders printed by CPython 3.11: `s = set(); [s.add(c) for c in cells + [cells[0]]]`,
        // then `list(s)` and `list(set(iter(list(s))))`.
        type Cells = &'static [(u64, u64)];
        let cases: [(Cells, Cells, Cells); 3] = [
            (
                &[(4, 5), (8, 8), (9, 4), (8, 3), (6, 7)],
                &[(8, 8), (6, 7), (8, 3), (4, 5), (9, 4)],
                &[(8, 8), (6, 7), (4, 5), (8, 3), (9, 4)],
            ),
            (
                &[(0, 3), (5, 9), (9, 9), (3, 1), (8, 3), (0, 6), (2, 0)],
                &[(9, 9), (3, 1), (0, 3), (2, 0), (0, 6), (8, 3), (5, 9)],
                &[(9, 9), (3, 1), (0, 3), (2, 0), (0, 6), (8, 3), (5, 9)],
            ),
            (
                &[(1, 4), (4, 7), (6, 0), (3, 1), (4, 8), (6, 9), (1, 3), (7, 3), (0, 1), (9, 3), (2, 7), (5, 2)],
                &[(0, 1), (1, 3), (9, 3), (2, 7), (3, 1), (1, 4), (7, 3), (4, 8), (6, 0), (6, 9), (4, 7), (5, 2)],
                &[(0, 1), (2, 7), (9, 3), (3, 1), (6, 9), (1, 4), (7, 3), (4, 8), (6, 0), (1, 3), (4, 7), (5, 2)],
            ),
        ];
        for (cells, first, second) in cases {
            let mut seq: Vec<u32> = (0..cells.len() as u32).collect();
            seq.push(0);
            let got = set_order(cells, &seq);
            assert_eq!(got, first);
            let again: Vec<u32> = got.iter().map(|c| cells.iter().position(|d| d == c).unwrap() as u32).collect();
            assert_eq!(set_order(cells, &again), second);
        }
    }
}
