//! A dense grid of any cell type: a [`GridGeometry`] and one flat row-major `Vec`.
//!
//! The log-odds map, the distance field, the likelihood field and the planner's cost grid are
//! all `Grid`s of different cell types.

use super::geometry::GridGeometry;
use std::ops::Deref;

/// Dense grid of `T`, row-major, x fastest, row 0 = bottom (smallest y), cell (x, y) at
/// `cells[y * width + x]`.
///
/// The grid dereferences to its [`GridGeometry`], so `grid.width`, `grid.resolution_m` or
/// `grid.cell_of(x, y)` read the geometry directly (the geometry is changed through the public
/// `geometry` field). The accessors never panic, even if `cells.len() != width * height`
/// (missing cells read as absent).
#[derive(Clone, Debug, PartialEq)]
pub struct Grid<T> {
    /// Where the grid lies and how many cells it has.
    pub geometry: GridGeometry,
    /// The cells, `width * height` of them, row-major from the bottom row.
    pub cells: Vec<T>,
}

impl<T> Deref for Grid<T> {
    type Target = GridGeometry;

    fn deref(&self) -> &GridGeometry {
        &self.geometry
    }
}

impl<T: Clone + Default> Grid<T> {
    /// A grid with every cell `T::default()` (for log-odds: 0, unknown).
    ///
    /// Panics only if `width * height` overflows `usize` or cannot be allocated (this constructor is
    /// for code, not for file data; the readers check sizes first).
    pub fn new(
        origin_x_m: f64,
        origin_y_m: f64,
        width: usize,
        height: usize,
        resolution_m: f64,
    ) -> Self {
        Grid::filled(
            GridGeometry::new(origin_x_m, origin_y_m, width, height, resolution_m),
            T::default(),
        )
    }
}

impl<T: Clone> Grid<T> {
    /// A grid of `geometry` with every cell `value`.
    pub fn filled(geometry: GridGeometry, value: T) -> Self {
        Grid {
            geometry,
            cells: vec![value; geometry.width * geometry.height],
        }
    }

    /// Gives this grid `geometry` and sets every cell to `value`, reusing the allocation when it
    /// is large enough (for outputs recomputed again and again).
    pub fn reshape(&mut self, geometry: GridGeometry, value: T) {
        self.geometry = geometry;
        self.cells.clear();
        self.cells.resize(geometry.width * geometry.height, value);
    }

    /// Sets every cell to `value`.
    pub fn fill(&mut self, value: T) {
        self.cells.fill(value);
    }
}

impl<T> Grid<T> {
    /// A grid of `geometry` from its cells, or `None` if `cells.len() != width * height`.
    pub fn from_cells(geometry: GridGeometry, cells: Vec<T>) -> Option<Self> {
        (Some(cells.len()) == geometry.width.checked_mul(geometry.height))
            .then_some(Grid { geometry, cells })
    }

    /// The grid's geometry.
    pub fn geometry(&self) -> &GridGeometry {
        &self.geometry
    }

    /// Cell (x, y), or `None` outside the grid.
    pub fn cell(&self, x: i64, y: i64) -> Option<&T> {
        self.geometry
            .checked_index(x, y)
            .and_then(|i| self.cells.get(i))
    }

    /// Cell (x, y) for writing, or `None` outside the grid.
    pub fn cell_mut(&mut self, x: i64, y: i64) -> Option<&mut T> {
        self.geometry
            .checked_index(x, y)
            .and_then(|i| self.cells.get_mut(i))
    }

    /// Cell at row-major index `index`, or `None` past the end.
    pub fn at(&self, index: usize) -> Option<&T> {
        self.cells.get(index)
    }

    /// Cell at row-major index `index` for writing, or `None` past the end.
    pub fn at_mut(&mut self, index: usize) -> Option<&mut T> {
        self.cells.get_mut(index)
    }

    /// Set cell (x, y) to `value`; ignored outside the grid.
    pub fn set(&mut self, x: i64, y: i64, value: T) {
        if let Some(c) = self.cell_mut(x, y) {
            *c = value;
        }
    }

    /// The cells in row-major order, bottom row first.
    pub fn iter(&self) -> std::slice::Iter<'_, T> {
        self.cells.iter()
    }

    /// The cells with their coordinates `(x, y)`, in row-major order.
    pub fn iter_cells(&self) -> impl Iterator<Item = ((usize, usize), &T)> {
        let width = self.geometry.width.max(1);
        self.cells
            .iter()
            .enumerate()
            .map(move |(i, c)| ((i % width, i / width), c))
    }

    /// A grid of the same geometry with `f` applied to every cell.
    pub fn map<U>(&self, f: impl FnMut(&T) -> U) -> Grid<U> {
        Grid {
            geometry: self.geometry,
            cells: self.cells.iter().map(f).collect(),
        }
    }
}

impl<T: Copy + Default> Grid<T> {
    /// Value of cell (x, y); `T::default()` outside the grid (for log-odds: 0, unknown).
    pub fn get(&self, x: i64, y: i64) -> T {
        self.cell(x, y).copied().unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accessors_by_cell_and_index() {
        let mut g: Grid<f32> = Grid::new(1.0, 2.0, 4, 3, 0.5);
        assert_eq!(g.cells.len(), 12);
        assert_eq!((g.width, g.height, g.resolution_m), (4, 3, 0.5));
        g.set(3, 2, 7.5);
        assert_eq!(g.get(3, 2), 7.5);
        assert_eq!(g.at(11), Some(&7.5));
        assert_eq!(g.cell(3, 2), Some(&7.5));
        *g.at_mut(0).unwrap() = 1.0;
        assert_eq!(g.get(0, 0), 1.0);
        *g.cell_mut(1, 1).unwrap() = 2.0;
        assert_eq!(g.cells[5], 2.0);
        for (x, y) in [(-1, 0), (0, -1), (4, 0), (0, 3), (i64::MIN, i64::MAX)] {
            assert_eq!(g.cell(x, y), None);
            assert!(g.cell_mut(x, y).is_none());
            g.set(x, y, 9.0);
            assert_eq!(g.get(x, y), 0.0);
        }
        assert_eq!(g.at(12), None);
        assert_eq!(g.iter().filter(|&&c| c != 0.0).count(), 3);
        let coords: Vec<_> = g
            .iter_cells()
            .filter(|(_, c)| **c != 0.0)
            .map(|(xy, _)| xy)
            .collect();
        assert_eq!(coords, vec![(0, 0), (1, 1), (3, 2)]);
        g.fill(4.0);
        assert!(g.iter().all(|&c| c == 4.0));
        let doubled = g.map(|&c| (c * 2.0) as i32);
        assert_eq!(doubled.geometry, g.geometry);
        assert!(doubled.iter().all(|&c| c == 8));
    }

    #[test]
    fn from_cells_reshape_and_short_cells() {
        let geom = GridGeometry::new(0.0, 0.0, 2, 2, 1.0);
        assert!(Grid::from_cells(geom, vec![1u8; 3]).is_none());
        let mut g = Grid::from_cells(geom, vec![1u8, 2, 3, 4]).unwrap();
        assert_eq!(g.get(1, 1), 4);
        g.reshape(GridGeometry::new(0.0, 0.0, 3, 1, 1.0), 9);
        assert_eq!((g.width, g.height, g.cells.clone()), (3, 1, vec![9, 9, 9]));
        // An inconsistent cells vector never panics: missing cells read as absent.
        g.cells.truncate(1);
        assert_eq!(g.cell(2, 0), None);
        assert_eq!(g.get(2, 0), 0);
        g.set(2, 0, 5);
        assert_eq!(g.cells, vec![9]);
    }
}
