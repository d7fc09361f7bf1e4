//! The one ray walker: every grid cell a segment passes through, in order (Amanatides & Woo
//! voxel traversal from a real-valued start to a real-valued end).
//!
//! Shared by the simulated lidar's ray cast ([`crate::algorithms::raycast`]) and the occupancy
//! mapper ([`crate::algorithms::mapping`]).

use crate::map::GridGeometry;
use std::ops::ControlFlow;

/// One cell visited by [`walk_segment`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellVisit {
    /// Cell column, inside the grid.
    pub x: usize,
    /// Cell row, inside the grid.
    pub y: usize,
    /// Row-major index of the cell, `y * width + x`.
    pub index: usize,
    /// Distance along the segment from its start at which the segment enters this cell, m
    /// (0 for the start cell; where the segment enters the grid if it starts outside).
    pub entry_m: f64,
    /// Whether this is the cell of the segment's end point (never when the end is outside the
    /// grid).
    pub is_end: bool,
}

/// A segment in cell units (cell (x, y) is [x, x + 1) x [y, y + 1)) with the parameter range
/// `[t0, t1]` of its part inside the grid.
struct Clipped {
    x0: f64,
    y0: f64,
    dx: f64,
    dy: f64,
    t0: f64,
    t1: f64,
}

/// The parameter range `[t0, t1]` of the part of the segment `start + t * d` (cell units,
/// `t` in [0, 1]) inside the box [0, width] x [0, height] (Liang & Barsky), or `None` if it
/// misses. Divisions, not reciprocals: an end on the box's edge clips to t = 1 exactly.
#[inline]
fn clip_parameters(
    (x0, y0): (f64, f64),
    (dx, dy): (f64, f64),
    width: usize,
    height: usize,
) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q_low, q_high) in [(dx, x0, width as f64 - x0), (dy, y0, height as f64 - y0)] {
        if p == 0.0 {
            if q_low < 0.0 || q_high < 0.0 {
                return None;
            }
        } else {
            let (a, b) = (-q_low / p, q_high / p);
            let (enter, exit) = if p > 0.0 { (a, b) } else { (b, a) };
            t0 = t0.max(enter);
            t1 = t1.min(exit);
        }
    }
    (t0 <= t1).then_some((t0, t1))
}

/// The segment from `start` to `end` (world, m) in cell units, clipped to the grid's box
/// (Liang & Barsky); `None` for an empty grid, non-finite coordinates or a segment that misses.
#[inline]
fn clip(geometry: &GridGeometry, start: (f64, f64), end: (f64, f64)) -> Option<Clipped> {
    let (width, height) = (geometry.width, geometry.height);
    if width == 0 || height == 0 {
        return None;
    }
    let (x0, y0) = geometry.world_to_grid(start.0, start.1);
    let (x1, y1) = geometry.world_to_grid(end.0, end.1);
    let (dx, dy) = (x1 - x0, y1 - y0);
    if !(x0.is_finite() && y0.is_finite() && dx.is_finite() && dy.is_finite()) {
        return None;
    }
    let (t0, t1) = clip_parameters((x0, y0), (dx, dy), width, height)?;
    Some(Clipped {
        x0,
        y0,
        dx,
        dy,
        t0,
        t1,
    })
}

/// Calls `visit` for every cell of `geometry` that the segment from `start` to `end` (world
/// coordinates, m) passes through, from the start cell to the end cell, each cell once (an
/// end point on a cell side counts in the cell the segment is heading into);
/// consecutive cells share a side (4-connected: a segment through a cell corner visits one of
/// the two side cells). Cells outside the grid are skipped: the segment is clipped to the grid
/// first, so a segment from far away costs no more than its part inside. `visit` stops the
/// walk early by returning [`ControlFlow::Break`], which is returned.
///
/// Non-finite coordinates or an empty grid visit nothing. Allocates nothing.
pub fn walk_segment(
    geometry: &GridGeometry,
    start: (f64, f64),
    end: (f64, f64),
    mut visit: impl FnMut(CellVisit) -> ControlFlow<()>,
) -> ControlFlow<()> {
    let (width, height) = (geometry.width, geometry.height);
    let Some(Clipped {
        x0,
        y0,
        dx,
        dy,
        t0,
        t1,
    }) = clip(geometry, start, end)
    else {
        return ControlFlow::Continue(());
    };
    // A point on a cell side belongs to the cell the segment goes on into, so that the start
    // and end cells do not depend on the direction: a beam ending exactly on a wall's face ends
    // in the wall, whichever side it comes from. Clamping keeps a point clipped onto the far
    // edge (x = width) in the last cell.
    let cell = |t: f64, origin: f64, d: f64, n: usize| {
        let p = origin + t * d;
        let c = if d < 0.0 { p.ceil() - 1.0 } else { p.floor() };
        (c.max(0.0) as usize).min(n - 1)
    };
    let (mut cx, mut cy) = (cell(t0, x0, dx, width), cell(t0, y0, dy, height));
    let (end_x, end_y) = (cell(t1, x0, dx, width), cell(t1, y0, dy, height));
    // The end point is inside the grid unless it was clipped away.
    let end_inside = t1 >= 1.0;
    // Counting the steps left on each axis makes the walk end exactly at the end cell, whatever
    // the rounding of the crossing parameters.
    let mut steps_x = cx.abs_diff(end_x);
    let mut steps_y = cy.abs_diff(end_y);
    let step_right = dx > 0.0;
    let step_up = dy > 0.0;
    // Parameter t (0 at start, 1 at end) of the next vertical / horizontal cell side.
    let side = |c: usize, up: bool| c as f64 + if up { 1.0 } else { 0.0 };
    let t_delta_x = (1.0 / dx).abs();
    let t_delta_y = (1.0 / dy).abs();
    let mut t_max_x = if dx != 0.0 {
        (side(cx, step_right) - x0) / dx
    } else {
        f64::INFINITY
    };
    let mut t_max_y = if dy != 0.0 {
        (side(cy, step_up) - y0) / dy
    } else {
        f64::INFINITY
    };
    let length_m = (dx * dx + dy * dy).sqrt() * geometry.resolution_m;
    let mut index = cy * width + cx;
    let mut t = t0;
    // An axis with no steps left never steps again.
    if steps_x == 0 {
        t_max_x = f64::INFINITY;
    }
    if steps_y == 0 {
        t_max_y = f64::INFINITY;
    }
    let (dir_x, dir_index_x) = if step_right { (1, 1) } else { (-1, -1) };
    let (dir_y, dir_index_y) = if step_up {
        (1, width as isize)
    } else {
        (-1, -(width as isize))
    };
    let total = steps_x + steps_y;
    for step in 0..=total {
        visit(CellVisit {
            x: cx,
            y: cy,
            index,
            entry_m: t * length_m,
            is_end: step == total && end_inside,
        })?;
        if step == total {
            break;
        }
        // Next cell: across the nearer cell side (a tie, a corner, goes along y first).
        // Written as selects, not branches: which side comes next is unpredictable.
        let go_x = t_max_x < t_max_y;
        t = if go_x { t_max_x } else { t_max_y };
        steps_x -= usize::from(go_x);
        steps_y -= usize::from(!go_x);
        cx = cx.wrapping_add_signed(if go_x { dir_x } else { 0 });
        cy = cy.wrapping_add_signed(if go_x { 0 } else { dir_y });
        index = index.wrapping_add_signed(if go_x { dir_index_x } else { dir_index_y });
        t_max_x = if !go_x {
            t_max_x
        } else if steps_x == 0 {
            f64::INFINITY
        } else {
            t_max_x + t_delta_x
        };
        t_max_y = if go_x {
            t_max_y
        } else if steps_y == 0 {
            f64::INFINITY
        } else {
            t_max_y + t_delta_y
        };
    }
    ControlFlow::Continue(())
}

/// Fraction bits of the fixed-point cell coordinates of [`mark_segment`]: 2^-16 of a cell
/// (under a micrometre at 5 cm cells).
const FIXED_BITS: u32 = 16;
/// Largest grid side [`mark_segment`] walks in fixed point: coordinates and their products
/// then fit an i64 exactly. Larger grids use [`walk_segment`].
const FIXED_MAX_CELLS: usize = 1 << 15;

/// The occupancy mapper's walk, specialised: the cells [`walk_segment`] visits from `start` to
/// `end` get `saturating_sub(miss)`, except the end cell (when the segment ends inside the
/// grid), which gets `saturating_add(hit)` if `hit` is given (else the miss). `cells` is the
/// row-major grid of `geometry`; cells beyond its length are skipped. Negative `miss` or
/// `hit` count as 0. One segment's worth of [`SegmentMarker`], which keeps the per-scan
/// constants for many.
///
/// The same clipping and stepping rule as [`walk_segment`], but in integer arithmetic on the
/// end points rounded to 2^-16 of a cell: the visited cells are exactly those of the rounded
/// segment (they can differ from [`walk_segment`]'s only where the segment passes within 2^-16
/// of a cell corner, or, with a resolution that is not a power of two, for an end point exactly
/// on the grid's edge, where the two conversions to cells may round apart). Non-finite
/// coordinates or an empty grid change nothing. Allocates nothing.
pub fn mark_segment(
    geometry: &GridGeometry,
    cells: &mut [i8],
    start: (f64, f64),
    end: (f64, f64),
    miss: i8,
    hit: Option<i8>,
) {
    SegmentMarker::new(geometry, miss).mark(cells, start, end, hit);
}

/// Whether [`SegmentPlan`] can walk `geometry` (in fixed point, exactly).
fn fits_fixed_point(geometry: &GridGeometry) -> bool {
    geometry.width < FIXED_MAX_CELLS && geometry.height < FIXED_MAX_CELLS
}

/// [`mark_segment`] for the many segments of one scan: the grid's constants and the miss, as a
/// table of every cell value's result, are set up once. A scan's segments can be planned
/// first ([`SegmentMarker::plan`], independent of each other and of the cells, so that the
/// processor overlaps them) and then applied in order ([`SegmentMarker::apply`]), with the
/// same result as marking each in turn.
pub struct SegmentMarker {
    geometry: GridGeometry,
    inv_res: f64,
    /// `v.saturating_sub(miss)` for every cell value `v`, indexed by its bits: one load per
    /// cell instead of a compare, a select and a subtraction.
    miss_table: [i8; 256],
}

impl SegmentMarker {
    /// The marker of `geometry`'s grid with the miss `miss` (negative counts as 0).
    pub fn new(geometry: &GridGeometry, miss: i8) -> Self {
        let miss = miss.max(0);
        let mut miss_table = [0i8; 256];
        for (bits, out) in (0u8..=255).zip(miss_table.iter_mut()) {
            *out = (bits as i8).saturating_sub(miss);
        }
        SegmentMarker {
            geometry: *geometry,
            inv_res: 1.0 / geometry.resolution_m,
            miss_table,
        }
    }

    /// Whether [`SegmentMarker::plan`] serves a grid of `cells_len` cells: the fixed-point
    /// walk fits the geometry and the cells cover it (else [`SegmentMarker::mark`] walks in
    /// floating point, cell by cell).
    pub fn plans(&self, cells_len: usize) -> bool {
        fits_fixed_point(&self.geometry) && cells_len >= self.geometry.width * self.geometry.height
    }

    /// Plans the segment from `start` to `end` (world, m) into `plan`; false (and `plan`
    /// unspecified) when nothing of it is in the grid (or coordinates are not finite). Only for
    /// [`SegmentMarker::plans`]. Written in place: a plan returned by value would be built in a
    /// temporary and copied, and the copy's wide loads of the narrow stores stall.
    #[inline]
    pub fn plan(&self, start: (f64, f64), end: (f64, f64), plan: &mut SegmentPlan) -> bool {
        SegmentPlan::fill(&self.geometry, self.inv_res, start, end, plan)
    }

    /// Applies `plan`: the miss along the walk, and at the end cell the hit `hit` (negative
    /// counts as 0) if given and the segment ends inside the grid.
    #[inline]
    pub fn apply(&self, cells: &mut [i8], plan: &SegmentPlan, hit: Option<i8>) {
        let index = miss_along(cells, &self.miss_table, plan.start_index, &plan.walk);
        if let Some(c) = cells.get_mut(index as usize) {
            *c = match hit {
                Some(hit) if plan.end_inside => c.saturating_add(hit.max(0)),
                _ => self.miss_table[usize::from(*c as u8)],
            };
        }
    }

    /// Marks the segment from `start` to `end` as [`mark_segment`] does.
    pub fn mark(&self, cells: &mut [i8], start: (f64, f64), end: (f64, f64), hit: Option<i8>) {
        if self.plans(cells.len()) {
            let mut plan = SegmentPlan::EMPTY;
            if self.plan(start, end, &mut plan) {
                self.apply(cells, &plan, hit);
            }
            return;
        }
        let hit = hit.map(|h| h.max(0));
        let _ = walk_segment(&self.geometry, start, end, |cell| {
            if let Some(c) = cells.get_mut(cell.index) {
                *c = match hit {
                    Some(hit) if cell.is_end => c.saturating_add(hit),
                    _ => self.miss_table[usize::from(*c as u8)],
                };
            }
            ControlFlow::Continue(())
        });
    }
}

/// One segment of [`SegmentMarker`], clipped and set up for the walk.
#[derive(Clone, Copy, Debug)]
pub struct SegmentPlan {
    start_index: isize,
    walk: ColumnWalk,
    end_inside: bool,
}

impl SegmentPlan {
    /// A plan that marks nothing but the start cell 0 (a placeholder for arrays of plans).
    pub const EMPTY: SegmentPlan = SegmentPlan {
        start_index: 0,
        walk: ColumnWalk {
            major_steps: 0,
            minor_first_by: 0,
            major_inc: 0,
            minor_dec: 0,
            step_major: 0,
            step_minor: 0,
            end_index: 0,
        },
        end_inside: false,
    };

    /// Plans the segment from `start` to `end` (world, m) on `geometry`, which must pass
    /// [`fits_fixed_point`], into `plan`; `inv_res` is `1 / geometry.resolution_m`. False when
    /// nothing of it is in the grid (or coordinates are not finite).
    #[inline]
    fn fill(
        geometry: &GridGeometry,
        inv_res: f64,
        start: (f64, f64),
        end: (f64, f64),
        plan: &mut SegmentPlan,
    ) -> bool {
        let (width, height) = (geometry.width, geometry.height);
        // `clip` with one reciprocal of the resolution instead of four divisions; the rounding to
        // 2^-16 of a cell below absorbs the last-bit differences.
        let (x0, y0) = (
            (start.0 - geometry.origin_x_m) * inv_res,
            (start.1 - geometry.origin_y_m) * inv_res,
        );
        let (dx, dy) = (
            (end.0 - geometry.origin_x_m) * inv_res - x0,
            (end.1 - geometry.origin_y_m) * inv_res - y0,
        );
        // Both ends inside the grid by a margin of two fixed-point units (the usual beam): clipping
        // would give exactly t0 = 0 and t1 = 1, and no end needs clamping to the grid.
        const MARGIN: f64 = 2.0 / (1u64 << FIXED_BITS) as f64;
        let inside = |p: f64, n: usize| (MARGIN..=n as f64 - MARGIN).contains(&p);
        if inside(x0, width)
            && inside(x0 + dx, width)
            && inside(y0, height)
            && inside(y0 + dy, height)
        {
            *plan = Self::inside(geometry, (x0, y0), (dx, dy));
            true
        } else {
            Self::clipped(geometry, (x0, y0), (dx, dy), plan)
        }
    }

    /// [`SegmentPlan::fill`] for a segment from `(x0, y0)` by `(dx, dy)` (cell units) with both
    /// ends inside the grid by the margin.
    #[inline]
    fn inside(geometry: &GridGeometry, (x0, y0): (f64, f64), (dx, dy): (f64, f64)) -> Self {
        let one = (1i64 << FIXED_BITS) as f64;
        // As in `clipped`'s axis, without the clamps (the ends are inside) or the clipping.
        let axis = |origin: f64, d: f64, n: usize| {
            let limit = (n as i64) << FIXED_BITS;
            let (a, b) = (
                (origin * one + 0.5) as i64,
                ((origin + d) * one + 0.5) as i64,
            );
            let (a, b) = if d < 0.0 {
                (limit - a, limit - b)
            } else {
                (a, b)
            };
            let (ca, cb) = (a >> FIXED_BITS, b >> FIXED_BITS);
            (a, b - a, ca, cb - ca)
        };
        Self::from_fixed(
            geometry,
            axis(x0, dx, geometry.width),
            axis(y0, dy, geometry.height),
            (dx, dy),
            true,
        )
    }

    /// [`SegmentPlan::fill`] for a segment from `(x0, y0)` by `(dx, dy)` (cell units) that
    /// may cross the grid's edges: clipped to it first. Out of line: few beams take it.
    #[inline(never)]
    fn clipped(
        geometry: &GridGeometry,
        (x0, y0): (f64, f64),
        (dx, dy): (f64, f64),
        plan: &mut SegmentPlan,
    ) -> bool {
        let (width, height) = (geometry.width, geometry.height);
        if width == 0
            || height == 0
            || !(x0.is_finite() && y0.is_finite() && dx.is_finite() && dy.is_finite())
        {
            return false;
        }
        let Some((t0, t1)) = clip_parameters((x0, y0), (dx, dy), width, height) else {
            return false;
        };
        let one = 1i64 << FIXED_BITS;
        // One axis in fixed point, mirrored so that the walk goes towards +: a point on a cell side
        // then belongs to the cell above it (`>>`, a floor), which is the cell the segment heads
        // into, as in `walk_segment`. Returns the fixed-point start and end, the start cell and the
        // cell count, all in the mirrored frame.
        let axis = |origin: f64, d: f64, n: usize| {
            let limit = n as i64 * one;
            let fixed = |t: f64| {
                // Rounds half up for p >= -0.5; anything lower is clamped to 0 anyway.
                let p = ((origin + t * d) * one as f64 + 0.5) as i64;
                let p = p.clamp(0, limit);
                if d < 0.0 { limit - p } else { p }
            };
            let (a, b) = (fixed(t0), fixed(t1));
            let last = n as i64 - 1;
            let (ca, cb) = ((a >> FIXED_BITS).min(last), (b >> FIXED_BITS).min(last));
            (a, b - a, ca, cb - ca)
        };
        *plan = Self::from_fixed(
            geometry,
            axis(x0, dx, width),
            axis(y0, dy, height),
            (dx, dy),
            // The end point is inside the grid unless it was clipped away.
            t1 >= 1.0,
        );
        true
    }

    /// The plan from each axis' fixed-point start, extent, start cell and cell steps, in the
    /// frame mirrored to go towards + (see `clipped`), and the segment's direction `(dx, dy)`.
    #[inline]
    fn from_fixed(
        geometry: &GridGeometry,
        (ax, dxf, cx, steps_x): (i64, i64, i64, i64),
        (ay, dyf, cy, steps_y): (i64, i64, i64, i64),
        (dx, dy): (f64, f64),
        end_inside: bool,
    ) -> Self {
        let (width, height) = (geometry.width, geometry.height);
        let one = 1i64 << FIXED_BITS;
        // Back to grid cells and index steps.
        let start_x = if dx < 0.0 { width as i64 - 1 - cx } else { cx };
        let start_y = if dy < 0.0 { height as i64 - 1 - cy } else { cy };
        let step_x: isize = if dx < 0.0 { -1 } else { 1 };
        let step_y: isize = if dy < 0.0 {
            -(width as isize)
        } else {
            width as isize
        };
        // The next vertical side is crossed at t = (side_x - ax) / dxf, the next horizontal one at
        // (side_y - ay) / dyf; cross-multiplied by dxf * dyf they compare exactly as integers:
        // x goes first iff `err_x < err_y`, kept as one difference `err_y - err_x`, which an x
        // step lowers by `inc_x` and a y step raises by `inc_y`. A zero-length axis never goes
        // (its error stays at 0 against a positive other, or both are 0 and no step is left).
        // In exact arithmetic the first `steps_x + steps_y` crossings are exactly the sides
        // between the start and end cells; a tie (a corner) goes along y first, as in
        // `walk_segment`.
        let err_x = (((cx + 1) << FIXED_BITS) - ax) * dyf;
        let err_y = (((cy + 1) << FIXED_BITS) - ay) * dxf;
        let x_first_by = err_y - err_x;
        let (inc_x, inc_y) = (one * dyf, one * dxf);
        let start_index = (start_y as usize * width + start_x as usize) as isize;
        let end_index = start_index + steps_x as isize * step_x + steps_y as isize * step_y;
        // The axis with the longer extent is the major one: the minor axis then never steps twice
        // in a row (its sides are at least as far apart along the segment), so the walk is a
        // sequence of major steps, each with at most one minor step before it, and perhaps a
        // minor step at the end.
        let walk = if dxf >= dyf {
            // y first iff x_first_by <= 0, i.e. 1 - x_first_by > 0.
            ColumnWalk {
                major_steps: steps_x as usize,
                minor_first_by: 1 - x_first_by,
                major_inc: inc_x,
                minor_dec: inc_y,
                step_major: step_x,
                step_minor: step_y,
                end_index,
            }
        } else {
            ColumnWalk {
                major_steps: steps_y as usize,
                minor_first_by: x_first_by,
                major_inc: inc_y,
                minor_dec: inc_x,
                step_major: step_y,
                step_minor: step_x,
                end_index,
            }
        };
        SegmentPlan {
            start_index,
            walk,
            end_inside,
        }
    }
}

/// The stepping state of [`SegmentMarker`]'s walk, by major-axis steps.
#[derive(Clone, Copy, Debug)]
struct ColumnWalk {
    /// Steps along the major axis.
    major_steps: usize,
    /// The minor axis steps next iff this is positive.
    minor_first_by: i64,
    /// What a major step adds to `minor_first_by`.
    major_inc: i64,
    /// What a minor step takes from it.
    minor_dec: i64,
    step_major: isize,
    step_minor: isize,
    /// Index of the cell after the walk (the end cell).
    end_index: isize,
}

/// The walk of [`SegmentMarker`]: misses the start cell and every cell after it up to the end
/// cell, whose index it returns.
#[inline]
fn miss_along(cells: &mut [i8], table: &[i8; 256], index: isize, walk: &ColumnWalk) -> isize {
    let index = miss_columns(cells, table, index, walk);
    // In exact arithmetic the minor axis may have one step left after the last major one.
    if index != walk.end_index
        && let Some(c) = cells.get_mut(index as usize)
    {
        *c = table[usize::from(*c as u8)];
    }
    walk.end_index
}

/// The hot loop of [`SegmentMarker`]: one iteration per major step, which misses one cell, or
/// two when the minor axis steps first, and returns the index reached. The loop-carried work
/// is a compare and a select per major step rather than per cell, and the two cells' updates
/// hang off it without feeding back. Kept apart so that its few values stay in registers.
#[inline(never)]
fn miss_columns(cells: &mut [i8], table: &[i8; 256], mut index: isize, walk: &ColumnWalk) -> isize {
    let ColumnWalk {
        major_steps,
        mut minor_first_by,
        major_inc,
        minor_dec,
        step_major,
        step_minor,
        ..
    } = *walk;
    let both = major_inc - minor_dec;
    let len = cells.len();
    let mut column = |index: isize| {
        let minor_first = minor_first_by > 0;
        let second = if minor_first {
            index + step_minor
        } else {
            index
        };
        minor_first_by = if minor_first {
            minor_first_by + both
        } else {
            minor_first_by + major_inc
        };
        let (a, b) = (index as usize, second as usize);
        // Both loads before both stores: without a minor step `b == a`, and the cell gets its
        // one miss twice over from the same old value.
        if a.max(b) < len {
            let (old_a, old_b) = (cells[a], cells[b]);
            cells[a] = table[usize::from(old_a as u8)];
            cells[b] = table[usize::from(old_b as u8)];
        }
        second + step_major
    };
    // Two columns an iteration: half the loop's own instructions.
    for _ in 0..major_steps / 2 {
        index = column(index);
        index = column(index);
    }
    if major_steps % 2 == 1 {
        index = column(index);
    }
    index
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::collections::HashSet;

    fn visits(g: &GridGeometry, a: (f64, f64), b: (f64, f64)) -> Vec<CellVisit> {
        let mut out = Vec::new();
        let _ = walk_segment(g, a, b, |v| {
            out.push(v);
            ControlFlow::Continue(())
        });
        out
    }

    /// Distance from point p to the square of cell (x, y) in cell units.
    fn cell_distance(p: (f64, f64), x: usize, y: usize) -> f64 {
        let nx = p.0.clamp(x as f64, x as f64 + 1.0);
        let ny = p.1.clamp(y as f64, y as f64 + 1.0);
        ((nx - p.0).powi(2) + (ny - p.1).powi(2)).sqrt()
    }

    /// The cell a segment in direction `d` is in just after passing `p` (on one axis).
    fn heading_cell(p: f64, d: f64, n: usize) -> usize {
        let c = if d < 0.0 { p.ceil() - 1.0 } else { p.floor() };
        (c.max(0.0) as usize).min(n - 1)
    }

    /// Every point of a dense sampling of the open segment lies in a visited cell (on a side or
    /// corner: in one of the cells it touches), and strictly inside points in their own cell.
    fn check_sampled(
        a: (f64, f64),
        b: (f64, f64),
        v: &[CellVisit],
        inside: impl Fn((f64, f64)) -> bool,
    ) -> Result<(), TestCaseError> {
        let seen: HashSet<_> = v.iter().map(|c| (c.x, c.y)).collect();
        for i in 0..4000 {
            let t = (i as f64 + 0.5) / 4000.0;
            let p = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
            if !inside(p) {
                continue;
            }
            prop_assert!(
                v.iter().any(|c| cell_distance(p, c.x, c.y) <= 1e-9),
                "sampled point {:?} in no visited cell",
                p
            );
            let off_sides = |x: f64| (x - x.round()).abs() > 1e-9;
            if off_sides(p.0) && off_sides(p.1) {
                let cell = (p.0.floor() as usize, p.1.floor() as usize);
                prop_assert!(seen.contains(&cell), "sampled cell {:?} missed", cell);
            }
        }
        Ok(())
    }

    /// Distance from segment a-b to the square of cell (x, y): 0 if the segment meets the
    /// square, else the least distance between an end and the square or a corner and the
    /// segment.
    fn segment_cell_distance(a: (f64, f64), b: (f64, f64), x: usize, y: usize) -> f64 {
        let (lo, hi) = ((x as f64, y as f64), (x as f64 + 1.0, y as f64 + 1.0));
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        let mut meets = true;
        for (p, o, l, h) in [(b.0 - a.0, a.0, lo.0, hi.0), (b.1 - a.1, a.1, lo.1, hi.1)] {
            if p == 0.0 {
                meets &= o >= l && o <= h;
            } else {
                let (e, x) = ((l - o) / p, (h - o) / p);
                t0 = t0.max(e.min(x));
                t1 = t1.min(e.max(x));
            }
        }
        if meets && t0 <= t1 {
            return 0.0;
        }
        let corners = [lo, (hi.0, lo.1), hi, (lo.0, hi.1)];
        corners
            .iter()
            .map(|&c| crate::geometry::point_segment_distance(c, a, b))
            .chain([cell_distance(a, x, y), cell_distance(b, x, y)])
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn axis_aligned_diagonal_and_reverse() {
        let g = GridGeometry::new(0.0, 0.0, 10, 10, 1.0);
        let xs: Vec<_> = visits(&g, (0.5, 2.5), (4.5, 2.5))
            .iter()
            .map(|v| (v.x, v.y, v.entry_m))
            .collect();
        assert_eq!(
            xs,
            vec![
                (0, 2, 0.0),
                (1, 2, 0.5),
                (2, 2, 1.5),
                (3, 2, 2.5),
                (4, 2, 3.5)
            ]
        );
        let down: Vec<_> = visits(&g, (3.5, 7.5), (3.5, 5.5))
            .iter()
            .map(|v| (v.x, v.y, v.index))
            .collect();
        assert_eq!(down, vec![(3, 7, 73), (3, 6, 63), (3, 5, 53)]);
        // A diagonal through cell corners is still 4-connected.
        let diag = visits(&g, (0.5, 0.5), (2.5, 2.5));
        assert_eq!(diag.len(), 5);
        assert_eq!((diag[0].x, diag[0].y), (0, 0));
        assert_eq!((diag[4].x, diag[4].y), (2, 2));
        // Zero length: the start cell only.
        assert_eq!(visits(&g, (1.2, 1.7), (1.2, 1.7)).len(), 1);
    }

    #[test]
    fn clips_to_the_grid_and_stops_early() {
        let g = GridGeometry::new(-1.0, -1.0, 4, 4, 0.5);
        // From outside, through, and out again: only the four inside cells of row 1.
        let v = visits(&g, (-3.0, -0.25), (3.0, -0.25));
        let cells: Vec<_> = v.iter().map(|v| (v.x, v.y)).collect();
        assert_eq!(cells, vec![(0, 1), (1, 1), (2, 1), (3, 1)]);
        assert!((v[0].entry_m - 2.0).abs() < 1e-12);
        assert!((v[3].entry_m - 3.5).abs() < 1e-12);
        // Reverse direction, entering on the far edge.
        let v = visits(&g, (3.0, -0.25), (-3.0, -0.25));
        let cells: Vec<_> = v.iter().map(|v| (v.x, v.y)).collect();
        assert_eq!(cells, vec![(3, 1), (2, 1), (1, 1), (0, 1)]);
        // Missing the grid, NaN, infinities and huge values visit nothing.
        assert!(visits(&g, (-3.0, 5.0), (3.0, 5.0)).is_empty());
        assert!(visits(&g, (f64::NAN, 0.0), (0.0, 0.0)).is_empty());
        assert!(visits(&g, (0.0, 0.0), (f64::INFINITY, 0.0)).is_empty());
        assert!(visits(&g, (-1e308, 0.0), (1e308, 0.0)).is_empty());
        assert_eq!(visits(&g, (-1e12, -0.25), (1e12, -0.25)).len(), 4);
        assert!(
            visits(
                &GridGeometry::new(0.0, 0.0, 0, 3, 1.0),
                (0.1, 0.1),
                (2.0, 2.0)
            )
            .is_empty()
        );
        // Stop early.
        let mut n = 0;
        let r = walk_segment(&g, (-0.9, -0.9), (0.9, 0.9), |_| {
            n += 1;
            if n == 2 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        });
        assert_eq!((r, n), (ControlFlow::Break(()), 2));
    }

    /// What [`mark_segment`] should do, by [`walk_segment`].
    fn mark_by_walk(
        g: &GridGeometry,
        cells: &mut [i8],
        a: (f64, f64),
        b: (f64, f64),
        miss: i8,
        hit: Option<i8>,
    ) {
        let _ = walk_segment(g, a, b, |v| {
            let c = &mut cells[v.index];
            *c = match hit {
                Some(hit) if v.is_end => c.saturating_add(hit),
                _ => c.saturating_sub(miss),
            };
            ControlFlow::Continue(())
        });
    }

    /// Whether the segment (cell units) passes within `tolerance` of a cell corner, where the
    /// rounding of either walk may pick the other side cell.
    fn passes_near_a_corner(a: (f64, f64), b: (f64, f64), w: usize, h: usize) -> bool {
        (0..=w).any(|x| {
            (0..=h)
                .any(|y| crate::geometry::point_segment_distance((x as f64, y as f64), a, b) < 1e-4)
        })
    }

    #[test]
    fn mark_segment_on_known_cells() {
        let g = GridGeometry::new(0.0, 0.0, 10, 10, 1.0);
        let mut cells = vec![0i8; 100];
        mark_segment(&g, &mut cells, (0.5, 2.5), (4.5, 2.5), 1, Some(3));
        assert_eq!(&cells[20..26], &[-1, -1, -1, -1, 3, 0]);
        // Reverse, ending on a cell side: the end is the cell the segment heads into.
        let mut cells = vec![0i8; 100];
        mark_segment(&g, &mut cells, (4.5, 2.5), (2.0, 2.5), 1, Some(3));
        assert_eq!(&cells[20..26], &[0, 3, -1, -1, -1, 0]);
        // No hit: the end cell gets the miss too; clipped away: no hit either.
        let mut cells = vec![0i8; 100];
        mark_segment(&g, &mut cells, (3.5, 7.5), (3.5, 5.5), 2, None);
        assert_eq!(
            (cells[73], cells[63], cells[53], cells[43]),
            (-2, -2, -2, 0)
        );
        let mut cells = vec![0i8; 100];
        mark_segment(&g, &mut cells, (7.5, 0.5), (12.0, 0.5), 1, Some(3));
        assert_eq!(&cells[7..10], &[-1, -1, -1]);
        // Nothing for bad or missing segments, an empty grid or a short cell slice.
        let before = cells.clone();
        mark_segment(&g, &mut cells, (f64::NAN, 0.0), (1.0, 1.0), 1, Some(3));
        mark_segment(&g, &mut cells, (-1e308, 0.5), (1e308, 0.5), 1, Some(3));
        mark_segment(&g, &mut cells, (-3.0, 11.0), (13.0, 11.0), 1, Some(3));
        let empty = GridGeometry::new(0.0, 0.0, 0, 3, 1.0);
        mark_segment(&empty, &mut cells, (0.1, 0.1), (2.0, 2.0), 1, Some(3));
        assert_eq!(cells, before);
        let mut short = vec![0i8; 5];
        mark_segment(&g, &mut short, (0.5, 0.5), (9.5, 0.5), 1, Some(3));
        assert_eq!(short, vec![-1; 5]);
    }

    proptest! {
        /// Inside the grid: 4-connected, from the start cell to the end cell, no cell twice,
        /// every cell near the segment, and every cell of a dense sampling visited; entry
        /// distances non-decreasing and within the segment.
        #[test]
        fn visits_exactly_the_cells_of_the_segment(
            ax in 0.0f64..12.0, ay in 0.0f64..9.0, bx in 0.0f64..12.0, by in 0.0f64..9.0,
            snap in 0u8..4,
        ) {
            // Sometimes put the ends on cell sides or corners, the hard cases.
            let (ax, ay, bx, by) = match snap {
                0 => (ax.round(), ay, bx, by.round()),
                1 => (ax.round(), ay.round(), bx.round(), by.round()),
                _ => (ax, ay, bx, by),
            };
            let g = GridGeometry::new(-2.0, 3.0, 12, 9, 0.25);
            let world = |x: f64, y: f64| (-2.0 + x * 0.25, 3.0 + y * 0.25);
            let (a, b) = ((ax.min(11.999), ay.min(8.999)), (bx.min(11.999), by.min(8.999)));
            let v = visits(&g, world(a.0, a.1), world(b.0, b.1));
            prop_assert!(!v.is_empty());
            let d = (b.0 - a.0, b.1 - a.1);
            prop_assert_eq!((v[0].x, v[0].y), (heading_cell(a.0, d.0, 12), heading_cell(a.1, d.1, 9)));
            let last = v[v.len() - 1];
            prop_assert_eq!((last.x, last.y), (heading_cell(b.0, d.0, 12), heading_cell(b.1, d.1, 9)));
            prop_assert!(last.is_end);
            prop_assert!(v[..v.len() - 1].iter().all(|c| !c.is_end));
            let length_m = ((b.0 - a.0).hypot(b.1 - a.1)) * 0.25;
            let mut seen = HashSet::new();
            for (i, c) in v.iter().enumerate() {
                prop_assert_eq!(c.index, c.y * 12 + c.x);
                prop_assert!(seen.insert((c.x, c.y)), "cell {:?} twice", (c.x, c.y));
                prop_assert!(segment_cell_distance(a, b, c.x, c.y) < 1e-6, "cell {:?} off the segment", (c.x, c.y));
                prop_assert!(c.entry_m >= -1e-9 && c.entry_m <= length_m + 1e-9);
                if i > 0 {
                    let p = v[i - 1];
                    prop_assert_eq!(p.x.abs_diff(c.x) + p.y.abs_diff(c.y), 1);
                    prop_assert!(c.entry_m >= p.entry_m - 1e-9);
                    // The entry point lies on the side shared with the previous cell.
                    let t = if length_m > 0.0 { c.entry_m / length_m } else { 0.0 };
                    let e = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
                    prop_assert!(cell_distance(e, c.x, c.y) < 1e-6 && cell_distance(e, p.x, p.y) < 1e-6);
                }
            }
            check_sampled(a, b, &v, |_| true)?;
        }

        /// Anywhere (ends far outside too): the visited cells are the inside cells of a dense
        /// sampling of the segment, never outside the grid, in order along the segment.
        #[test]
        fn clipped_segments_visit_the_inside_cells(
            ax in -20.0f64..20.0, ay in -20.0f64..20.0, bx in -20.0f64..20.0, by in -20.0f64..20.0,
        ) {
            let g = GridGeometry::new(0.0, 0.0, 8, 6, 1.0);
            let v = visits(&g, (ax, ay), (bx, by));
            let seen: HashSet<_> = v.iter().map(|c| (c.x, c.y)).collect();
            prop_assert_eq!(seen.len(), v.len());
            for c in &v {
                prop_assert!(c.x < 8 && c.y < 6);
                prop_assert!(segment_cell_distance((ax, ay), (bx, by), c.x, c.y) < 1e-6);
            }
            for w in v.windows(2) {
                prop_assert_eq!(w[0].x.abs_diff(w[1].x) + w[0].y.abs_diff(w[1].y), 1);
            }
            let end_inside = bx >= 0.0 && by >= 0.0 && bx < 8.0 && by < 6.0;
            prop_assert!(v.iter().all(|c| !c.is_end) || end_inside);
            check_sampled((ax, ay), (bx, by), &v, |p| p.0 >= 0.0 && p.1 >= 0.0 && p.0 < 8.0 && p.1 < 6.0)?;
        }

        /// The specialised mapper walk changes exactly the cells [`walk_segment`] visits, by
        /// the same saturating updates, inside and across the grid's edges, wherever the
        /// segment does not pass so close to a cell corner that rounding decides the side.
        #[test]
        fn mark_segment_matches_walk_segment(
            ax in -4.0f64..16.0, ay in -4.0f64..13.0, bx in -4.0f64..16.0, by in -4.0f64..13.0,
            snap in 0u8..4,
            initial in proptest::collection::vec(any::<i8>(), 108),
            miss in 0i8..=127, hit in proptest::option::of(0i8..=127),
        ) {
            // Sometimes put the ends on cell sides (corners are excluded below).
            let (ax, ay, bx, by) = match snap {
                0 => (ax.round(), ay, bx, by.round()),
                1 => (ax, ay.round(), bx.round(), by),
                _ => (ax, ay, bx, by),
            };
            prop_assume!(!passes_near_a_corner((ax, ay), (bx, by), 12, 9));
            let g = GridGeometry::new(-2.0, 3.0, 12, 9, 0.25);
            let world = |x: f64, y: f64| (-2.0 + x * 0.25, 3.0 + y * 0.25);
            let (a, b) = (world(ax, ay), world(bx, by));
            let mut want = initial.clone();
            mark_by_walk(&g, &mut want, a, b, miss, hit);
            let mut got = initial;
            mark_segment(&g, &mut got, a, b, miss, hit);
            prop_assert_eq!(got, want);
        }
    }
}
