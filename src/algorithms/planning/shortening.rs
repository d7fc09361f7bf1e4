//! Straight segments that stay in safe cells, and the shortening of a grid path into few such
//! segments.

use super::planning_grid::{BLOCKED, PlanningGrid};
use crate::algorithms::ray_walk::walk_segment;
use std::ops::ControlFlow;

/// A segment's run through a cell shorter than this, m, passes through a cell corner.
const CORNER_M: f64 = 1e-9;

/// Whether the straight segment from `a` to `b` (m) stays in safe cells of `grid`: both ends
/// in the map and every cell the segment passes through safe (the ray walker's cells, and at
/// a pass through a cell corner both cells beside it). A cell the segment only touches at its
/// end point (an end on a cell side, reached from across it) does not count.
pub fn segment_is_safe(grid: &PlanningGrid, a: [f64; 2], b: [f64; 2]) -> bool {
    segment_cost_m(grid, a, b).is_some()
}

/// The cost of driving the straight segment from `a` to `b` (m): its length in each cell times
/// that cell's step cost, m; `None` unless the segment is safe ([`segment_is_safe`]).
pub fn segment_cost_m(grid: &PlanningGrid, a: [f64; 2], b: [f64; 2]) -> Option<f64> {
    let geometry = grid.geometry();
    geometry.cell_of(a[0], a[1])?;
    let end_cell = geometry.cell_of(b[0], b[1])?;
    let costs = grid.step_costs();
    let stride = grid.stride();
    let open = |x: usize, y: usize| {
        costs
            .get((y + 1) * stride + x + 1)
            .is_some_and(|&c| c != BLOCKED)
    };
    // Cost so far, and where the current cell was entered with its step cost.
    let (mut cost, mut entered_m, mut step) = (0.0, 0.0, 0.0);
    // The two cells before, to catch a pass through a cell corner.
    let (mut before, mut last): (Option<(usize, usize)>, Option<(usize, usize)>) = (None, None);
    let walk = walk_segment(geometry, (a[0], a[1]), (b[0], b[1]), |visit| {
        if visit.is_end && (visit.x as i64, visit.y as i64) != end_cell {
            return ControlFlow::Continue(());
        }
        if !open(visit.x, visit.y) {
            return ControlFlow::Break(());
        }
        // Through a corner (or within rounding of one) the walker visits one of the two cells
        // beside it for no length; the segment touches both, so both must be safe, as for a
        // diagonal step.
        if let (Some(two_back), Some(one_back)) = (before, last)
            && visit.x.abs_diff(two_back.0) == 1
            && visit.y.abs_diff(two_back.1) == 1
            && visit.entry_m - entered_m <= CORNER_M
        {
            let other = (
                two_back.0 + visit.x - one_back.0,
                two_back.1 + visit.y - one_back.1,
            );
            if !open(other.0, other.1) {
                return ControlFlow::Break(());
            }
        }
        cost += (visit.entry_m - entered_m) * step;
        let c = costs[(visit.y + 1) * stride + visit.x + 1];
        (entered_m, step) = (visit.entry_m, f64::from(c));
        (before, last) = (last, Some((visit.x, visit.y)));
        ControlFlow::Continue(())
    });
    let length_m = (b[0] - a[0]).hypot(b[1] - a[1]);
    walk.is_continue()
        .then(|| cost + (length_m - entered_m).max(0.0) * step)
}

/// Whether every segment of the polyline `points` stays in safe cells (a single point: whether
/// its cell is safe).
pub fn path_is_safe(grid: &PlanningGrid, points: &[[f64; 2]]) -> bool {
    match points {
        [] => false,
        [p] => segment_is_safe(grid, *p, *p),
        _ => points.windows(2).all(|s| segment_is_safe(grid, s[0], s[1])),
    }
}

/// Shortens the grid path `cells` (padded indices, start cell to goal cell, consecutive cells
/// 8-neighbours; `costs_m` the search's cost from the start to each) from the point `start` to
/// the point `goal` into waypoints written to `out`: `start`, the corners kept, `goal`.
///
/// Candidates are the cell centres where the path turns (between turns it runs straight, so a
/// corner is where a shortcut can end), framed by the start and goal cell centres; from each
/// waypoint the path goes on to the next candidate and then to later ones as long as the
/// straight segment there is safe and costs no more than the grid path it replaces. Without
/// that cost test a shortcut would undo the clearance the search kept, hugging walls again.
/// The start point is in its cell, and each candidate reaches the next along the straight
/// run of safe cells between them, so every segment stays in safe cells. `candidates` is a
/// reused buffer.
pub(crate) fn shorten(
    grid: &PlanningGrid,
    cells: &[u32],
    costs_m: &[f64],
    start: [f64; 2],
    goal: [f64; 2],
    candidates: &mut Vec<([f64; 2], f64)>,
    out: &mut Vec<[f64; 2]>,
) {
    let stride = grid.stride();
    let geometry = *grid.geometry();
    let centre = |padded: u32| {
        let padded = padded as usize;
        let (x, y) = (padded % stride - 1, padded / stride - 1);
        let (cx, cy) = geometry.cell_center(x as i64, y as i64);
        [cx, cy]
    };
    // Costs along the path from the start point: to the start cell's centre, along the
    // search's costs, and from the goal cell's centre to the goal point.
    let leg = |a: [f64; 2], b: [f64; 2]| {
        segment_cost_m(grid, a, b).unwrap_or_else(|| (b[0] - a[0]).hypot(b[1] - a[1]))
    };
    let (Some(&first), Some(&last)) = (cells.first(), cells.last()) else {
        out.clear();
        out.extend([start, goal]);
        return;
    };
    let to_first = leg(start, centre(first));
    let cost_at = |i: usize| to_first + costs_m.get(i).copied().unwrap_or(0.0);
    candidates.clear();
    candidates.push((centre(first), to_first));
    for (i, turn) in cells.windows(3).enumerate() {
        let (a, b, c) = (turn[0] as i64, turn[1] as i64, turn[2] as i64);
        if b - a != c - b {
            candidates.push((centre(turn[1]), cost_at(i + 1)));
        }
    }
    let last_cost = cost_at(cells.len() - 1);
    if cells.len() > 1 {
        candidates.push((centre(last), last_cost));
    }
    candidates.push((goal, last_cost + leg(centre(last), goal)));

    // Room for the rounding of two ways of summing the same costs.
    let slack = |cost: f64| cost.abs() * 1e-6 + 1e-9;
    out.clear();
    out.push(start);
    let (mut anchor, mut anchor_cost) = (start, 0.0);
    let mut next = 0;
    while next < candidates.len() {
        let mut reach = next;
        while let Some(&(point, cost)) = candidates.get(reach) {
            let replaced = cost - anchor_cost;
            match segment_cost_m(grid, anchor, point) {
                Some(shortcut) if shortcut <= replaced + slack(replaced) => reach += 1,
                _ => break,
            }
        }
        // The next candidate is kept even if it failed the test (see above: it is safe).
        let kept = reach.max(next + 1) - 1;
        (anchor, anchor_cost) = candidates[kept];
        out.push(anchor);
        next = kept + 1;
    }
}

#[cfg(test)]
mod tests {
    use super::super::PlannerParams;
    use super::*;
    use crate::map::OccupancyGrid;

    fn room() -> PlanningGrid {
        let mut map = OccupancyGrid::new(0.0, 0.0, 20, 20, 0.05);
        map.fill(-100);
        for y in 0..12 {
            map.set(10, y, 100);
        }
        PlanningGrid::new(
            &map,
            &PlannerParams {
                unknown_is_obstacle: false,
                ..PlannerParams::default()
            },
        )
    }

    #[test]
    fn segments_through_obstacles_or_outside_are_unsafe() {
        let grid = room();
        assert!(segment_is_safe(&grid, [0.1, 0.8], [0.9, 0.8]));
        assert!(!segment_is_safe(&grid, [0.1, 0.3], [0.9, 0.3])); // through the wall
        assert!(!segment_is_safe(&grid, [0.1, 0.8], [1.1, 0.8])); // end outside
        assert!(!segment_is_safe(&grid, [-0.1, 0.8], [0.5, 0.8])); // start outside
        assert!(!segment_is_safe(&grid, [f64::NAN, 0.8], [0.5, 0.8]));
        assert!(segment_is_safe(&grid, [0.3, 0.3], [0.3, 0.3]));
        assert!(!segment_is_safe(&grid, [0.5, 0.3], [0.5, 0.3])); // in the wall's margin
        assert!(path_is_safe(&grid, &[[0.1, 0.8], [0.9, 0.8], [0.9, 0.9]]));
        let around = [[0.1, 0.8], [0.9, 0.8], [0.9, 0.3]];
        assert!(path_is_safe(&grid, &around));
        assert!(!path_is_safe(
            &grid,
            &[around[0], around[1], around[2], [0.1, 0.3]]
        ));
        assert!(!path_is_safe(&grid, &[]));
        assert!(path_is_safe(&grid, &[[0.2, 0.2]]));
    }

    #[test]
    fn an_end_on_a_cell_side_counts_in_its_own_cell() {
        // The end x = 1.75 m is the side between cells 6 and 7; cell 7 is safe, cell 6 is
        // not. Reached from the right the walker ends "in" cell 6, touched only at the point.
        let mut map = OccupancyGrid::new(0.0, 0.0, 20, 5, 0.25);
        map.fill(-100);
        map.set(4, 2, 100);
        let grid = PlanningGrid::new(
            &map,
            &PlannerParams {
                robot_radius_m: 0.5,
                unknown_is_obstacle: false,
                ..PlannerParams::default()
            },
        );
        assert!(!grid.is_safe(6, 2) && grid.is_safe(7, 2));
        assert!(segment_is_safe(&grid, [3.0, 0.625], [1.75, 0.625]));
        assert!(!segment_is_safe(&grid, [3.0, 0.625], [1.7, 0.625]));
    }
}
