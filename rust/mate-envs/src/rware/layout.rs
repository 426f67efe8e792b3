//! Warehouse floor plans: parsing layout strings and generating the reference's parametric
//! layouts (`docs/environments.md#rware-layouts`).
//!
//! A [`Layout`] is purely static: which cells are shelf locations, corridors ("highways") or
//! goals, and the goal order. Shelves are created later, one per shelf location, in row-major
//! order; that order defines the shelf indices used everywhere else (state JSON, requests).

use crate::error::{EnvError, Result};

/// The static type of one grid cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Cell {
    /// A shelf location (`x`): a shelf starts here and shelves may be put down here.
    Shelf,
    /// A corridor cell (`.`), a "highway" in the reference.
    Corridor,
    /// A goal (`g`): a delivery point; goals are corridors too (shelves cannot be put down there).
    Goal,
}

impl Cell {
    /// True for corridors and goals (the reference's `_is_highway`).
    pub fn is_highway(self) -> bool {
        !matches!(self, Cell::Shelf)
    }

    /// The character used in layout strings and in the state JSON.
    pub fn as_char(self) -> char {
        match self {
            Cell::Shelf => 'x',
            Cell::Corridor => '.',
            Cell::Goal => 'g',
        }
    }
}

/// A parsed or generated warehouse floor plan.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    /// Number of columns W.
    pub width: usize,
    /// Number of rows H.
    pub height: usize,
    /// Cell types, row-major (`cells[y * width + x]`).
    pub cells: Vec<Cell>,
    /// Goal cells `(x, y)` in delivery-processing order (row-major scan order for strings).
    pub goals: Vec<(usize, usize)>,
}

impl Layout {
    /// The cell at `(x, y)` (panics outside the grid).
    pub fn cell(&self, x: usize, y: usize) -> Cell {
        self.cells[y * self.width + x]
    }

    /// Number of shelf locations, which is also the number of shelves.
    pub fn n_shelves(&self) -> usize {
        self.cells.iter().filter(|c| **c == Cell::Shelf).count()
    }

    /// The shelf home cells `(x, y)`, in shelf-index order (row-major).
    pub fn shelf_homes(&self) -> Vec<(usize, usize)> {
        (0..self.cells.len()).filter(|&i| self.cells[i] == Cell::Shelf).map(|i| (i % self.width, i / self.width)).collect()
    }

    /// One string per row with `x` shelf, `.` corridor, `g` goal (the golden `layout` field).
    pub fn rows(&self) -> Vec<String> {
        self.cells.chunks(self.width).map(|row| row.iter().map(|c| c.as_char()).collect()).collect()
    }

    /// The layout as one newline-separated string that [`parse_layout`] reads back unchanged.
    pub fn to_text(&self) -> String {
        self.rows().join("\n")
    }
}

/// Parse a layout string ("RWARE layouts", reference `_make_layout_from_str`).
///
/// Leading and trailing blank lines are ignored and spaces/tabs are deleted (the reference strips
/// the string and deletes spaces; accepting tabs and `\r\n` line ends as well is harmless). Every
/// remaining row must have the same number of cells. Valid cells: `x`/`X` shelf location, `.`
/// corridor, `g`/`G` goal; at least one goal is required. Goals are ordered row-major.
///
/// Errors are [`EnvError::Layout`] whose 1-based line and column refer to the *original* text,
/// so they point at the character a user has to fix.
pub fn parse_layout(text: &str) -> Result<Layout> {
    let err = |line: usize, column: usize, message: String| EnvError::Layout { line, column, message };
    let ignorable = |c: char| c == ' ' || c == '\t';
    let raw: Vec<&str> = text.split('\n').map(|l| l.strip_suffix('\r').unwrap_or(l)).collect();
    let is_blank = |l: &str| l.chars().all(char::is_whitespace);
    let Some(first) = raw.iter().position(|l| !is_blank(l)) else {
        return Err(err(1, 1, "the layout is empty; write one line per row using 'x' (shelf), '.' (corridor) and 'g' (goal)".into()));
    };
    let last = raw.iter().rposition(|l| !is_blank(l)).unwrap_or(first);

    let mut width = 0usize;
    let mut cells = Vec::new();
    let mut goals = Vec::new();
    for (y, line) in raw[first..=last].iter().enumerate() {
        let line_no = first + y + 1;
        let mut x = 0usize;
        let mut last_col = 0usize;
        for (col0, ch) in line.chars().enumerate() {
            let column = col0 + 1;
            if ignorable(ch) {
                continue;
            }
            let cell = match ch {
                'x' | 'X' => Cell::Shelf,
                '.' => Cell::Corridor,
                'g' | 'G' => Cell::Goal,
                other => {
                    return Err(err(
                        line_no,
                        column,
                        format!("invalid character {other:?}; valid cells are 'x'/'X' (shelf location), '.' (corridor) and 'g'/'G' (goal)"),
                    ))
                }
            };
            if y > 0 && x >= width {
                return Err(err(
                    line_no,
                    column,
                    format!("row {} is longer than the first row ({width} cells); all rows must have the same number of cells", y + 1),
                ));
            }
            if cell == Cell::Goal {
                goals.push((x, y));
            }
            cells.push(cell);
            x += 1;
            last_col = column;
        }
        if x == 0 {
            return Err(err(line_no, 1, "empty row inside the layout; every row needs at least one cell".into()));
        }
        if y == 0 {
            width = x;
        } else if x < width {
            return Err(err(
                line_no,
                last_col + 1,
                format!("row {} has {x} cells but the first row has {width}; all rows must have the same number of cells", y + 1),
            ));
        }
    }
    let height = last - first + 1;
    if goals.is_empty() {
        return Err(err(first + 1, 1, "the layout has no goal; mark at least one delivery cell with 'g'".into()));
    }
    Ok(Layout { width, height, cells, goals })
}

/// Largest number of grid cells we accept (keeps indices comfortably inside `u32`).
pub(crate) const MAX_CELLS: usize = 1 << 20;

/// Generate the reference's parametric layout ("RWARE layouts", `_make_layout_from_params`):
/// H = (ch+1)·R + 2, W = 3·C + 1; highways on x mod 3 = 0, y mod (ch+1) = 0, the bottom row,
/// and the two-wide "queue" above the goals; goals (W/2−1, H−1) and (W/2, H−1).
pub fn generate_layout(shelf_rows: usize, shelf_columns: usize, column_height: usize) -> Result<Layout> {
    let cfg = |m: String| EnvError::config("rware", m);
    if shelf_rows == 0 {
        return Err(cfg("shelf_rows must be at least 1".into()));
    }
    if shelf_columns == 0 || shelf_columns.is_multiple_of(2) {
        return Err(cfg(format!("shelf_columns must be odd (1, 3, 5, ...), got {shelf_columns}")));
    }
    if column_height == 0 {
        return Err(cfg("column_height must be at least 1".into()));
    }
    let height = column_height
        .checked_add(1)
        .and_then(|v| v.checked_mul(shelf_rows))
        .and_then(|v| v.checked_add(2))
        .ok_or_else(|| cfg("layout is too large".into()))?;
    let width = shelf_columns.checked_mul(3).and_then(|v| v.checked_add(1)).ok_or_else(|| cfg("layout is too large".into()))?;
    if width.saturating_mul(height) > MAX_CELLS {
        return Err(cfg(format!("layout of {width}x{height} cells is too large (at most {MAX_CELLS} cells)")));
    }
    let mut cells = Vec::with_capacity(width * height);
    for y in 0..height {
        for x in 0..width {
            // `y + ch + 3 > height` is the reference's `y > H - (ch + 3)` without underflow.
            let queue = y + column_height + 3 > height && (x == width / 2 - 1 || x == width / 2);
            let highway = x % 3 == 0 || y % (column_height + 1) == 0 || y == height - 1 || queue;
            cells.push(if highway { Cell::Corridor } else { Cell::Shelf });
        }
    }
    let goals = vec![(width / 2 - 1, height - 1), (width / 2, height - 1)];
    for &(x, y) in &goals {
        cells[y * width + x] = Cell::Goal;
    }
    Ok(Layout { width, height, cells, goals })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pic(rows: &[&str]) -> String {
        rows.join("\n")
    }

    #[test]
    fn generated_tiny_ch3_matches_the_spec_picture() {
        let l = generate_layout(1, 3, 3).unwrap();
        let want = pic(&["..........", ".xx....xx.", ".xx....xx.", ".xx....xx.", "..........", "....gg...."]);
        assert_eq!(l.to_text(), want);
        assert_eq!((l.width, l.height), (10, 6));
        assert_eq!(l.goals, vec![(4, 5), (5, 5)]);
        assert_eq!(l.n_shelves(), 12);
    }

    #[test]
    fn generated_small_ch3_matches_the_spec_picture() {
        let l = generate_layout(2, 3, 3).unwrap();
        let want = pic(&[
            "..........",
            ".xx.xx.xx.",
            ".xx.xx.xx.",
            ".xx.xx.xx.",
            "..........",
            ".xx....xx.",
            ".xx....xx.",
            ".xx....xx.",
            "..........",
            "....gg....",
        ]);
        assert_eq!(l.to_text(), want);
        assert_eq!(l.n_shelves(), 30);
    }

    #[test]
    fn generated_shelf_counts_follow_the_spec_formulas() {
        for ch in 3..=10 {
            let tiny = generate_layout(1, 3, ch).unwrap();
            assert_eq!((tiny.height, tiny.n_shelves()), (ch + 3, 4 * ch));
            let small = generate_layout(2, 3, ch).unwrap();
            assert_eq!((small.height, small.n_shelves()), (2 * ch + 4, 10 * ch));
        }
        assert!(generate_layout(1, 4, 3).is_err());
        assert!(generate_layout(1, 3, 0).is_err());
        assert!(generate_layout(0, 3, 3).is_err());
    }

    #[test]
    fn parse_strips_spaces_and_round_trips() {
        let l = parse_layout("\n  . x . \n  x X x\n  g . G\n\n").unwrap();
        assert_eq!(l.to_text(), ".x.\nxxx\ng.g");
        assert_eq!(l.goals, vec![(0, 2), (2, 2)]);
        assert_eq!(parse_layout(&l.to_text()).unwrap(), l);
        assert_eq!(l.shelf_homes(), vec![(1, 0), (0, 1), (1, 1), (2, 1)]);
    }

    #[test]
    fn parse_errors_point_at_the_offending_character() {
        let e = parse_layout("\n...\n.a.\n.g.").unwrap_err();
        assert!(matches!(e, EnvError::Layout { line: 3, column: 2, .. }), "{e}");
        let e = parse_layout("...\n..\n.g.").unwrap_err();
        assert!(matches!(e, EnvError::Layout { line: 2, column: 3, .. }), "{e}");
        let e = parse_layout("...\n....\n.g.").unwrap_err();
        assert!(matches!(e, EnvError::Layout { line: 2, column: 4, .. }), "{e}");
        let e = parse_layout("...\n.x.").unwrap_err();
        assert!(matches!(e, EnvError::Layout { line: 1, column: 1, .. }), "{e}");
        let e = parse_layout("  \n \n").unwrap_err();
        assert!(matches!(e, EnvError::Layout { line: 1, column: 1, .. }), "{e}");
        let e = parse_layout("...\n\n.g.").unwrap_err();
        assert!(matches!(e, EnvError::Layout { line: 2, column: 1, .. }), "{e}");
    }
}
