//! Exact Euclidean distance transform of a grid (Felzenszwalb & Huttenlocher, "Distance
//! Transforms of Sampled Functions", 2012): the distance from every cell centre to the nearest
//! obstacle cell centre, in linear time.
//!
//! Two separable passes: along each column, the distance in cells to the nearest obstacle in
//! that column (two sweeps, done row by row so that memory is read in order); then along each
//! row, the lower envelope of the parabolas `(x - q)^2 + column_distance(q)^2`, which gives the
//! exact squared distance. Squared distances are integers (u32), so the result is exact for any
//! grid the map readers accept.
//!
//! Used for the particle filter's likelihood field and the planner's obstacle distance grid.

use crate::map::Grid;

/// Marks "no obstacle in reach" in the squared-distance passes.
const NONE: u32 = u32::MAX;
/// Marks a column with no obstacle in the row pass.
const NO_HEIGHT: u64 = u64::MAX;

/// Reusable buffers for [`DistanceTransform::compute`]: once grown to a grid's size, a
/// recompute allocates nothing.
#[derive(Clone, Debug, Default)]
pub struct DistanceTransform {
    /// Per cell: distance in cells to the nearest obstacle in its column, or `NONE`.
    column: Vec<u32>,
    /// One row of squared column distances (the parabolas' heights), or `NO_HEIGHT`.
    heights: Vec<u64>,
    /// The lower envelope of a row, left to right: each parabola's vertex position q and
    /// `F(q) = height(q) + q^2`, kept so that neither building nor reading the envelope looks
    /// a height up again (`envelope_f_wide` for rows or columns longer than 2^20 cells).
    envelope_q: Vec<i64>,
    envelope_f: Vec<i64>,
    envelope_f_wide: Vec<i128>,
    /// One row of exact squared distances, in cells^2, before the square root.
    squared: Vec<f64>,
}

impl DistanceTransform {
    /// An empty workspace; it grows on first use.
    pub fn new() -> Self {
        Self::default()
    }

    /// Writes into `out` (given `grid`'s geometry) the Euclidean distance, m, from each cell
    /// centre to the nearest cell centre where `is_obstacle` holds: 0 on obstacles,
    /// `f32::INFINITY` everywhere when there is none.
    pub fn compute<T>(
        &mut self,
        grid: &Grid<T>,
        is_obstacle: impl Fn(&T) -> bool,
        out: &mut Grid<f32>,
    ) {
        self.compute_clamped(grid, is_obstacle, f32::INFINITY, out);
    }

    /// [`DistanceTransform::compute`] with every distance capped at `max_distance_m` (a
    /// likelihood field needs no more; a NaN cap counts as no cap).
    pub fn compute_clamped<T>(
        &mut self,
        grid: &Grid<T>,
        is_obstacle: impl Fn(&T) -> bool,
        max_distance_m: f32,
        out: &mut Grid<f32>,
    ) {
        let geometry = *grid.geometry();
        let (width, height) = (geometry.width, geometry.height);
        let n = width * height;
        let cap = if max_distance_m.is_nan() {
            f32::INFINITY
        } else {
            max_distance_m
        };
        out.reshape(geometry, cap);
        if n == 0 {
            return;
        }
        self.column.clear();
        self.column.resize(n, NONE);
        // Column pass, upward: distance to the nearest obstacle at or below. A grid whose cells
        // vector is short reads missing cells as free. Row by row, branch-free, so that a whole
        // row is one vectorised loop.
        for y in 0..height {
            let row = y * width;
            let (done, rest) = self.column.split_at_mut(row);
            let out = &mut rest[..width];
            let below = if y == 0 {
                None
            } else {
                Some(&done[row - width..])
            };
            match (grid.cells.get(row..row + width), below) {
                (Some(cells), Some(below)) => {
                    for ((c, v), &b) in out.iter_mut().zip(cells).zip(below) {
                        *c = if is_obstacle(v) {
                            0
                        } else {
                            b.saturating_add(1)
                        };
                    }
                }
                (Some(cells), None) => {
                    for (c, v) in out.iter_mut().zip(cells) {
                        *c = if is_obstacle(v) { 0 } else { NONE };
                    }
                }
                (None, below) => {
                    for (x, c) in out.iter_mut().enumerate() {
                        let obstacle = grid.cells.get(row + x).is_some_and(&is_obstacle);
                        *c = if obstacle {
                            0
                        } else {
                            below.map_or(NONE, |b| b[x].saturating_add(1))
                        };
                    }
                }
            }
        }
        // Column pass, downward: or above.
        for y in (0..height.saturating_sub(1)).rev() {
            let (below, above) = self.column.split_at_mut((y + 1) * width);
            let row = &mut below[y * width..];
            for (c, &up) in row.iter_mut().zip(above[..width].iter()) {
                *c = (*c).min(up.saturating_add(1));
            }
        }
        // Row pass: lower envelope of parabolas per row.
        self.heights.resize(width, NO_HEIGHT);
        self.envelope_q.resize(width, 0);
        self.squared.resize(width, 0.0);
        let res = geometry.resolution_m;
        let small = width <= 1 << 20 && height <= 1 << 20;
        if small {
            self.envelope_f.resize(width, 0);
        } else {
            self.envelope_f_wide.resize(width, 0);
        }
        for y in 0..height {
            let row = y * width;
            for (h, &c) in self.heights.iter_mut().zip(&self.column[row..row + width]) {
                *h = if c == NONE {
                    NO_HEIGHT
                } else {
                    u64::from(c) * u64::from(c)
                };
            }
            let out_row = &mut out.cells[row..row + width];
            let (heights, qs) = (&self.heights, &mut self.envelope_q);
            let squared = &mut self.squared;
            let reached = if small {
                row_squared_distances(heights, qs, &mut self.envelope_f, squared)
            } else {
                row_squared_distances(heights, qs, &mut self.envelope_f_wide, squared)
            };
            if !reached {
                continue; // No obstacle reaches this row: it stays at the cap (infinity).
            }
            // Apart, so that the square roots run vectorised.
            let cap = f64::from(cap);
            for (d, &d2) in out_row.iter_mut().zip(&self.squared) {
                *d = (d2.sqrt() * res).min(cap) as f32;
            }
        }
    }
}

/// Exact integer arithmetic for the row pass: `i64` when rows and column heights are at most
/// 2^20 cells (then `F(a) = height + a^2 < 2^41` and every product below stays under 2^62), `i128`
/// beyond (exact, and much slower).
trait Exact:
    Copy
    + PartialOrd
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
{
    fn from_u64(v: u64) -> Self;
    fn from_i64(v: i64) -> Self;
    fn to_f64(self) -> f64;
}

impl Exact for i64 {
    fn from_u64(v: u64) -> Self {
        v as i64
    }
    fn from_i64(v: i64) -> Self {
        v
    }
    fn to_f64(self) -> f64 {
        self as f64
    }
}

impl Exact for i128 {
    fn from_u64(v: u64) -> Self {
        i128::from(v)
    }
    fn from_i64(v: i64) -> Self {
        i128::from(v)
    }
    fn to_f64(self) -> f64 {
        self as f64
    }
}

/// One row of the transform: the lower envelope of the parabolas `(x - q)^2 + heights[q]` over
/// the `q` with `heights[q] != NO_HEIGHT`, then each cell's exact squared distance (cells^2)
/// in `squared`. `qs` and `fs` are the envelope's buffers, at least a row long. Returns false
/// when no parabola exists (no obstacle reaches the row; `squared` is then untouched).
///
/// Parabola q (right of p, right of r) hides p when q takes over from p no later than p takes
/// over from r, `s(q, p) <= s(p, r)` with `s(a, b) = (F(a) - F(b)) / 2(a - b)`; cross-multiplied
/// this needs no division. Reading the envelope, parabola k+1 is at or below k at x when
/// `F(k+1) - F(k) <= 2x (q(k+1) - q(k))`: the x^2 terms cancel.
fn row_squared_distances<T: Exact>(
    heights: &[u64],
    qs: &mut [i64],
    fs: &mut [T],
    squared: &mut [f64],
) -> bool {
    let mut count = 0usize;
    for (q, &hq) in heights.iter().enumerate() {
        if hq == NO_HEIGHT {
            continue;
        }
        let q = q as i64;
        let fq = T::from_u64(hq) + T::from_i64(q) * T::from_i64(q);
        while count >= 2 {
            let (p, fp) = (qs[count - 1], fs[count - 1]);
            let (r, fr) = (qs[count - 2], fs[count - 2]);
            if (fq - fp) * T::from_i64(p - r) <= (fp - fr) * T::from_i64(q - p) {
                count -= 1;
            } else {
                break;
            }
        }
        qs[count] = q;
        fs[count] = fq;
        count += 1;
    }
    if count == 0 {
        return false;
    }
    let (qs, fs) = (&qs[..count], &fs[..count]);
    let (mut k, mut q0, mut f0) = (0, qs[0], fs[0]);
    for (x, d2) in squared.iter_mut().enumerate() {
        let x = x as i64;
        let two_x = T::from_i64(2 * x);
        // The envelope's parabolas take over from left to right.
        while let (Some(&q1), Some(&f1)) = (qs.get(k + 1), fs.get(k + 1)) {
            if f1 - f0 <= two_x * T::from_i64(q1 - q0) {
                (k, q0, f0) = (k + 1, q1, f1);
            } else {
                break;
            }
        }
        // (x - q0)^2 + height(q0) = x^2 - 2 x q0 + F(q0).
        *d2 = (T::from_i64(x * x) - two_x * T::from_i64(q0) + f0).to_f64();
    }
    true
}

/// The distance grid of `grid` (see [`DistanceTransform::compute`]), allocating a fresh
/// workspace and output; use a kept [`DistanceTransform`] to recompute without allocating.
pub fn distance_transform<T>(grid: &Grid<T>, is_obstacle: impl Fn(&T) -> bool) -> Grid<f32> {
    let mut out = Grid::filled(*grid.geometry(), 0.0);
    DistanceTransform::new().compute(grid, is_obstacle, &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{GridGeometry, OccupancyGrid};
    use proptest::prelude::*;

    fn brute_force(grid: &Grid<bool>) -> Vec<f32> {
        let obstacles: Vec<(usize, usize)> = grid
            .iter_cells()
            .filter(|(_, o)| **o)
            .map(|(xy, _)| xy)
            .collect();
        grid.iter_cells()
            .map(|((x, y), _)| {
                obstacles
                    .iter()
                    .map(|&(ox, oy)| {
                        let (dx, dy) = (x as f64 - ox as f64, y as f64 - oy as f64);
                        (dx * dx + dy * dy).sqrt() * grid.resolution_m
                    })
                    .fold(f64::INFINITY, f64::min) as f32
            })
            .collect()
    }

    #[test]
    fn distances_on_a_small_map() {
        let mut g = OccupancyGrid::new(0.0, 0.0, 5, 4, 0.5);
        g.set(1, 1, 100);
        g.set(4, 3, 5);
        g.set(2, 2, -100); // free: not an obstacle
        let d = distance_transform(&g, |&v| v > 0);
        assert_eq!(d.geometry, g.geometry);
        assert_eq!(d.get(1, 1), 0.0);
        assert_eq!(d.get(4, 3), 0.0);
        assert_eq!(d.get(1, 3), 1.0); // two cells up
        assert_eq!(d.get(3, 0), (5.0f32).sqrt() * 0.5); // (2, 1) away from (1, 1)
        assert_eq!(d.get(4, 1), 1.0); // two cells below (4, 3)
    }

    #[test]
    fn no_obstacle_is_infinite_and_clamping_caps() {
        let g: Grid<u8> = Grid::new(0.0, 0.0, 6, 3, 0.1);
        let d = distance_transform(&g, |&v| v != 0);
        assert!(d.iter().all(|v| v.is_infinite()));
        let mut with_one = g.clone();
        with_one.set(0, 0, 1);
        let mut ws = DistanceTransform::new();
        let mut out = Grid::filled(GridGeometry::new(0.0, 0.0, 1, 1, 1.0), 0.0);
        ws.compute_clamped(&with_one, |&v| v != 0, 0.25, &mut out);
        assert_eq!(out.geometry, g.geometry);
        assert!((out.get(2, 0) - 0.2).abs() < 1e-6);
        assert_eq!(out.get(5, 2), 0.25);
        assert_eq!(out.get(3, 0), 0.25);
        // Empty and short grids do not panic.
        let empty: Grid<u8> = Grid::new(0.0, 0.0, 0, 4, 0.1);
        ws.compute(&empty, |&v| v != 0, &mut out);
        assert!(out.cells.is_empty());
        let mut short = with_one.clone();
        short.cells.truncate(4);
        ws.compute(&short, |&v| v != 0, &mut out);
        assert_eq!(out.cells.len(), 18);
        assert_eq!(out.get(0, 0), 0.0);
    }

    /// The i128 row pass (rows or columns over 2^20 cells, too big for a test grid) computes
    /// what the i64 one does, on random rows.
    #[test]
    fn wide_row_pass_agrees_with_the_narrow_one() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200 {
            let width = rng.random_range(1..64usize);
            let heights: Vec<u64> = (0..width)
                .map(|_| match rng.random_range(0..4) {
                    0 => NO_HEIGHT,
                    1 => 0,
                    _ => rng.random_range(0..40u64).pow(2),
                })
                .collect();
            let mut qs = vec![0; width];
            let (mut narrow_f, mut wide_f) = (vec![0i64; width], vec![0i128; width]);
            let (mut narrow, mut wide) = (vec![-1.0; width], vec![-1.0; width]);
            let a = row_squared_distances(&heights, &mut qs, &mut narrow_f, &mut narrow);
            let b = row_squared_distances(&heights, &mut qs, &mut wide_f, &mut wide);
            assert_eq!(a, heights.iter().any(|&h| h != NO_HEIGHT));
            assert_eq!((a, &narrow), (b, &wide), "{heights:?}");
            if a {
                // And both against the definition.
                for (x, &d2) in narrow.iter().enumerate() {
                    let want = heights
                        .iter()
                        .enumerate()
                        .filter(|(_, h)| **h != NO_HEIGHT)
                        .map(|(q, &h)| (x.abs_diff(q) as u64).pow(2) + h)
                        .min();
                    assert_eq!(Some(d2 as u64), want);
                }
            }
        }
    }

    proptest! {
        /// Random grids of random density against brute force, recomputed in one workspace
        /// whose buffers carry the previous grid's values.
        #[test]
        fn matches_brute_force(
            grids in proptest::collection::vec(
                (1usize..24, 1usize..24, 0.0f64..0.5, any::<u64>()), 1..4),
        ) {
            let mut ws = DistanceTransform::new();
            let mut out = Grid::filled(GridGeometry::new(0.0, 0.0, 1, 1, 1.0), 0.0);
            for (w, h, density, seed) in grids {
                use rand::{RngExt, SeedableRng};
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
                let mut g: Grid<bool> = Grid::new(1.0, -2.0, w, h, 0.05);
                for c in g.cells.iter_mut() {
                    *c = rng.random_bool(density);
                }
                ws.compute(&g, |&o| o, &mut out);
                let want = brute_force(&g);
                prop_assert_eq!(out.cells.len(), want.len());
                for (i, (&got, &want)) in out.cells.iter().zip(&want).enumerate() {
                    prop_assert!(
                        got == want || (got - want).abs() <= 1e-6 * want,
                        "cell {} of {}x{}: {} vs {}", i, w, h, got, want
                    );
                }
            }
        }
    }
}
