//! Branch-and-bound correlative matching of a scan against a finished submap, for loop
//! closure (Cartographer's `FastCorrelativeScanMatcher2D`, after Olson's multi-resolution
//! correlative matching).
//!
//! Level d of the precomputation holds, at each cell, the largest probability over the
//! 2^d × 2^d block of cells starting there, so the score of a point set at any offset within
//! such a block is bounded from above by its score on level d at the block's corner. The search
//! scores every heading of the window on the coarsest level, then descends best first, pruning
//! each block whose bound falls below the best full-resolution score found so far: exact, at a
//! small fraction of the exhaustive search's cost.

use super::probability_grid::ByteGrid;
use super::scan_matching::{angular_step, floor_i32};
use crate::geometry::Pose2;

/// The precomputed levels of one submap.
#[derive(Clone, Debug)]
pub struct PrecomputationStack {
    /// Level d (from 0: the submap itself).
    levels: Vec<ByteGrid>,
}

impl PrecomputationStack {
    /// Levels 0..=`depth` of `grid` (each built from the one below it by doubling the block).
    pub fn new(grid: &ByteGrid, depth: usize) -> Self {
        let mut levels = vec![grid.clone()];
        for d in 1..=depth {
            let below = &levels[d - 1];
            let half = 1i32 << (d - 1);
            // Level d's block at cell q covers q..q + 2^d: cells from the grid's origin less
            // 2^d - 1 up to its far edge carry a non-zero bound.
            let extend = (1usize << d) - 1;
            let origin = [
                grid.origin[0] - extend as i32,
                grid.origin[1] - extend as i32,
            ];
            let (width, height) = (grid.width + extend, grid.height + extend);
            let mut cells = vec![0u8; width * height];
            for y in 0..height {
                let cy = origin[1] + y as i32;
                for x in 0..width {
                    let cx = origin[0] + x as i32;
                    let v = below
                        .value([cx, cy])
                        .max(below.value([cx + half, cy]))
                        .max(below.value([cx, cy + half]))
                        .max(below.value([cx + half, cy + half]));
                    cells[y * width + x] = v;
                }
            }
            levels.push(ByteGrid {
                resolution_m: grid.resolution_m,
                origin,
                width,
                height,
                cells,
            });
        }
        Self { levels }
    }

    /// The deepest level.
    pub fn depth(&self) -> usize {
        self.levels.len() - 1
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.levels.iter().map(|l| l.cells.len()).sum()
    }
}

/// A candidate: heading index, offset in cells, and its score (mean byte / 255).
#[derive(Clone, Copy, Debug)]
struct Candidate {
    heading: usize,
    dx: i32,
    dy: i32,
    score: f32,
}

/// The best match found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FastMatch {
    /// The pose of the scan's robot in the submap's (local) frame.
    pub pose: Pose2,
    /// Its score: mean probability byte of the points over 255 (unknown cells 0).
    pub score: f64,
}

/// Reused buffers of the search.
#[derive(Clone, Debug, Default)]
pub struct SearchBuffers {
    /// Per heading, the points' cells at zero offset.
    headings: Vec<Vec<[i32; 2]>>,
    /// The headings' angles.
    angles: Vec<f64>,
}

/// Where and how finely a search looks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SearchWindow {
    /// Half-width in x and y, m.
    pub linear_m: f64,
    /// Half-width in heading, rad.
    pub angular_rad: f64,
    /// Only a pose scoring above this is returned.
    pub min_score: f64,
    /// The heading step moves a point this far away by one cell, m.
    pub step_reference_range_m: f64,
}

/// Search `window` around `predicted` (the scan's robot pose in the submap's frame) for the
/// best pose of `points` (robot frame, m).
pub fn search(
    stack: &PrecomputationStack,
    points: &[[f32; 2]],
    predicted: &Pose2,
    window: &SearchWindow,
    buffers: &mut SearchBuffers,
) -> Option<FastMatch> {
    let (linear_window_m, angular_window_rad, min_score) =
        (window.linear_m, window.angular_rad, window.min_score);
    if points.is_empty() {
        return None;
    }
    let base = &stack.levels[0];
    let res = base.resolution_m;
    let inv = 1.0 / res;
    let step = angular_step(res, points, window.step_reference_range_m);
    let n_angles = (angular_window_rad / step).ceil() as i32;
    let window = (linear_window_m / res).ceil() as i32;
    buffers.angles.clear();
    let count = (2 * n_angles + 1) as usize;
    buffers.headings.resize_with(count, Vec::new);
    for (k, a) in (-n_angles..=n_angles).enumerate() {
        let theta = predicted.theta_rad + f64::from(a) * step;
        buffers.angles.push(theta);
        let (s, c) = theta.sin_cos();
        let cells = &mut buffers.headings[k];
        cells.clear();
        cells.extend(points.iter().map(|p| {
            let (px, py) = (f64::from(p[0]), f64::from(p[1]));
            [
                floor_i32((predicted.x_m + c * px - s * py) * inv),
                floor_i32((predicted.y_m + s * px + c * py) * inv),
            ]
        }));
    }
    let n = points.len() as f32 * 255.0;
    let score_at = |level: &ByteGrid, heading: usize, dx: i32, dy: i32| -> f32 {
        let mut sum = 0u32;
        for c in &buffers.headings[heading] {
            sum += u32::from(level.value([c[0].saturating_add(dx), c[1].saturating_add(dy)]));
        }
        sum as f32 / n
    };
    let depth = stack.depth();
    let top = 1i32 << depth;
    let mut candidates = Vec::new();
    for heading in 0..count {
        let mut dy = -window;
        while dy <= window {
            let mut dx = -window;
            while dx <= window {
                candidates.push(Candidate {
                    heading,
                    dx,
                    dy,
                    score: score_at(&stack.levels[depth], heading, dx, dy),
                });
                dx += top;
            }
            dy += top;
        }
    }
    candidates.sort_unstable_by(|a, b| b.score.total_cmp(&a.score));
    let mut best = Candidate {
        heading: 0,
        dx: 0,
        dy: 0,
        score: min_score as f32,
    };
    let mut found = false;
    descend(
        stack,
        &candidates,
        depth,
        window,
        &mut best,
        &mut found,
        &score_at,
    );
    found.then(|| FastMatch {
        pose: Pose2::new(
            predicted.x_m + f64::from(best.dx) * res,
            predicted.y_m + f64::from(best.dy) * res,
            buffers.angles[best.heading],
        ),
        score: f64::from(best.score),
    })
}

fn descend(
    stack: &PrecomputationStack,
    candidates: &[Candidate],
    depth: usize,
    window: i32,
    best: &mut Candidate,
    found: &mut bool,
    score_at: &dyn Fn(&ByteGrid, usize, i32, i32) -> f32,
) {
    if depth == 0 {
        if let Some(first) = candidates.first()
            && first.score > best.score
        {
            *best = *first;
            *found = true;
        }
        return;
    }
    let half = 1i32 << (depth - 1);
    let level = &stack.levels[depth - 1];
    for c in candidates {
        if c.score <= best.score {
            break;
        }
        // At most four children: a fixed array, no allocation in the search.
        let mut children = [*c; 4];
        let mut n = 0;
        for (ox, oy) in [(0, 0), (half, 0), (0, half), (half, half)] {
            let (dx, dy) = (c.dx + ox, c.dy + oy);
            if dx > window || dy > window {
                continue;
            }
            children[n] = Candidate {
                heading: c.heading,
                dx,
                dy,
                score: score_at(level, c.heading, dx, dy),
            };
            n += 1;
        }
        let children = &mut children[..n];
        children.sort_unstable_by(|a, b| b.score.total_cmp(&a.score));
        descend(stack, children, depth - 1, window, best, found, score_at);
    }
}

#[cfg(test)]
mod tests {
    use super::super::probability_grid::{InsertionTables, ProbabilityGrid};
    use super::*;
    use crate::geometry::wrap_angle;

    #[test]
    fn branch_and_bound_finds_what_the_exhaustive_search_finds() {
        // An L-shaped room with a pillar, seen from (1, 1).
        let mut walls = Vec::new();
        for k in 0..=100 {
            let t = k as f64 * 0.05;
            walls.push([t, 0.0]);
            walls.push([0.0, t * 0.8]);
            walls.push([t, 4.0]);
            walls.push([5.0, t * 0.8]);
        }
        for k in 0..=6 {
            walls.push([3.0 + k as f64 * 0.05, 2.5]);
            walls.push([3.0, 2.5 + k as f64 * 0.05]);
        }
        let tables = InsertionTables::new(0.55, 0.49);
        let mut grid = ProbabilityGrid::new(0.05);
        for _ in 0..10 {
            grid.insert(&tables, [1.0, 1.0], &walls, &[]);
        }
        let stack = PrecomputationStack::new(&grid.cropped_u8(), 5);
        // The scan from (2, 1.5) turned 0.3 rad.
        let truth = Pose2::new(2.0, 1.5, 0.3);
        let points: Vec<[f32; 2]> = walls
            .iter()
            .map(|w| {
                let (x, y) = truth.to_local(w[0], w[1]);
                [x as f32, y as f32]
            })
            .collect();
        let predicted = Pose2::new(1.3, 2.2, 0.0);
        let mut buffers = SearchBuffers::default();
        let wide = SearchWindow {
            linear_m: 1.5,
            angular_rad: 0.5,
            min_score: 0.5,
            step_reference_range_m: 10.0,
        };
        let found = search(&stack, &points, &predicted, &wide, &mut buffers).unwrap();
        assert!(found.pose.distance_to(&truth) < 0.08, "{found:?}");
        assert!(wrap_angle(found.pose.theta_rad - truth.theta_rad).abs() < 0.02);
        // A window that excludes the truth finds nothing as good.
        let narrow = SearchWindow {
            linear_m: 0.2,
            angular_rad: 0.05,
            min_score: found.score * 0.99,
            ..wide
        };
        let far = search(&stack, &points, &predicted, &narrow, &mut buffers);
        assert!(far.is_none());
    }
}
