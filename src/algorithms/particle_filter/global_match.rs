//! The evidence check before a global lock: does any other pose on the whole map explain the
//! recent scans nearly as well as the filter's? A correlative search over the map's free
//! space and every heading, coarse to fine (after Cartographer's fast correlative scan
//! matcher: an optimistic score on a coarse lattice bounds the fine score of every pose it
//! covers, and only the lattice nodes whose bound can still come near the best are refined).
//!
//! The score is a graded inlier fraction: each scan point scores `1 - (d / d_in)^2` at
//! distance `d` from the nearest obstacle, 0 beyond `d_in = inlier_distance_m` (about
//! 2 sigma_hit), and the score is the mean over the points. Unlike the filter's tempered
//! likelihood it does not depend on the sensor model's scaling and it saturates (a point is
//! explained or not): identical rooms score alike. Graded rather than 0/1, so that the
//! poses a few degrees off the true one, which explain nearly every point of a small room
//! within `d_in`, still score below it and do not pass for other hypotheses.
//!
//! A particle filter in a self-similar map keeps its hypotheses only by luck: every scan's
//! likelihood ratio moves the clusters' weights at random and resampling kills the lighter
//! one, so a tight, heavy, lonely cluster is no evidence. This check is.

use super::ParticleSet;
use super::init::init_around;
use crate::geometry::{Pose2, wrap_angle};
use crate::map::GridGeometry;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Metres from each cell to the nearest obstacle (row-major over `geometry`, capped or not):
/// the likelihood field's distance grid.
#[derive(Clone, Copy, Debug)]
pub struct DistanceMap<'a> {
    /// One distance per cell, m.
    pub distances_m: &'a [f32],
    /// The cells.
    pub geometry: &'a GridGeometry,
}

impl DistanceMap<'_> {
    /// Distance at a world point, m; infinity outside the grid or for a short slice.
    #[inline(always)]
    pub fn distance_at(&self, x_m: f32, y_m: f32) -> f32 {
        let g = self.geometry;
        let fx = (x_m - g.origin_x_m as f32) / g.resolution_m as f32;
        let fy = (y_m - g.origin_y_m as f32) / g.resolution_m as f32;
        if !(fx >= 0.0 && fy >= 0.0) {
            return f32::INFINITY;
        }
        let (ix, iy) = (fx as usize, fy as usize);
        if ix >= g.width || iy >= g.height {
            return f32::INFINITY;
        }
        self.distances_m
            .get(iy * g.width + ix)
            .copied()
            .unwrap_or(f32::INFINITY)
    }
}

/// What the beams passed through, for the free-space half of the score: a scan point is
/// explained only if its beam reached it through free space. Hits alone cannot tell a maze's
/// twin poses apart: with walls every half metre, a point put anywhere is likely to lie near
/// some wall, but a beam put at a wrong pose crosses the walls on its way.
#[derive(Clone, Copy, Debug)]
pub struct FreeSpace<'a> {
    /// Where each point's beam started (robot frame, m), one per scan point, in their order.
    pub origins: &'a [[f32; 2]],
    /// The obstacle cells, row-major over the distance map's geometry.
    pub obstacles: &'a [bool],
    /// Points per keyframe (view) in the points and `origins`, in their order; empty: one
    /// view. The newest views are also judged on their own ([`rule_out_by_recent_views`]).
    pub view_sizes: &'a [usize],
    /// The beams of the views that returned nothing within the check's range (no return, or
    /// one further): where each would end at that range (robot frame, m). The lidar saw free
    /// space along them, which tells poses apart where the walls one pose expects within
    /// range are beyond it (an open hall) and no point lands anywhere to be scored.
    pub clear_ends: &'a [[f32; 2]],
    /// Where each of `clear_ends`' beams started (robot frame, m).
    pub clear_origins: &'a [[f32; 2]],
    /// Beams per view in `clear_ends`, parallel to `view_sizes`.
    pub clear_sizes: &'a [usize],
}

/// Whether the beam from world point `o` reaches `e` through free space up to `margin_m`
/// short of it (the endpoint's own error is the hit term's business). Steps over the grid by
/// the free cells' distances to the nearest obstacle (sphere tracing), at most half a cell
/// at a time near obstacles, so that no obstacle cell on the way is stepped over. Off the
/// grid there is nothing to contradict the beam.
#[inline]
fn beam_clear(
    map: &DistanceMap,
    obstacles: &[bool],
    o: [f32; 2],
    e: [f32; 2],
    margin_m: f32,
) -> bool {
    let (dx, dy) = (e[0] - o[0], e[1] - o[1]);
    let length = dx.hypot(dy);
    let reach = length - margin_m;
    // Also NaN: nothing to trace.
    if reach.is_nan() || reach <= 0.0 {
        return true;
    }
    let (ux, uy) = (dx / length, dy / length);
    let g = map.geometry;
    let res = g.resolution_m as f32;
    let (ox, oy) = (g.origin_x_m as f32, g.origin_y_m as f32);
    // A cell's distance is between cell centres: the obstacle may be up to a cell's
    // diagonal nearer to a point inside the cell.
    let slack = res * std::f32::consts::SQRT_2;
    let mut t = 0.0f32;
    while t <= reach {
        let fx = (o[0] + ux * t - ox) / res;
        let fy = (o[1] + uy * t - oy) / res;
        if !(fx >= 0.0 && fy >= 0.0) {
            return true;
        }
        let (ix, iy) = (fx as usize, fy as usize);
        if ix >= g.width || iy >= g.height {
            return true;
        }
        let i = iy * g.width + ix;
        if obstacles.get(i).copied().unwrap_or(false) {
            return false;
        }
        let d = map.distances_m.get(i).copied().unwrap_or(0.0);
        t += (d - slack).max(0.5 * res);
    }
    true
}

/// The evidence check's settings (`slam.ron` `localization.global_match`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GlobalMatchParams {
    /// A scan point within this distance of an obstacle is explained (about 2 sigma_hit), m;
    /// it scores `1 - (d / inlier_distance_m)^2`.
    pub inlier_distance_m: f64,
    /// Lattice step of the coarse search, m.
    pub coarse_xy_step_m: f64,
    /// Headings of the coarse search (over a full turn).
    pub coarse_headings: usize,
    /// The coarse search scores every this-many-th scan point.
    pub coarse_point_stride: usize,
    /// Fine steps per coarse step (position and heading) when a node is refined.
    pub fine_steps: usize,
    /// At most this many coarse nodes are refined (the cost bound).
    pub max_refined: usize,
    /// Another pose is as good as the best when its score is at least this share of the
    /// best's (0.97: a box that explains 4 % of the points tells two identical rooms apart).
    pub near_best_ratio: f64,
    /// Poses further apart than this are distinct hypotheses, m ...
    pub distinct_xy_m: f64,
    /// ... or this, rad.
    pub distinct_theta_rad: f64,
    /// Scan points beyond this range are left out (their heading error grows with range), m.
    pub max_point_range_m: f64,
    /// A point is explained only if its beam reached it through free space (see
    /// [`FreeSpace`]); false scores the hits alone.
    pub free_space: bool,
}

impl Default for GlobalMatchParams {
    fn default() -> Self {
        Self {
            inlier_distance_m: 0.1,
            coarse_xy_step_m: 0.15,
            coarse_headings: 72,
            coarse_point_stride: 8,
            fine_steps: 4,
            max_refined: 400,
            near_best_ratio: 0.97,
            distinct_xy_m: 0.3,
            distinct_theta_rad: 10f64.to_radians(),
            max_point_range_m: 5.0,
            free_space: true,
        }
    }
}

impl GlobalMatchParams {
    /// Range checks, reported as `prefix.field`.
    pub fn check(&self, checker: &mut crate::config::Checker, prefix: &str) {
        let f = |n: &str| format!("{prefix}.{n}");
        checker.range(&f("inlier_distance_m"), self.inlier_distance_m, 1e-3, 1.0);
        checker.range(&f("coarse_xy_step_m"), self.coarse_xy_step_m, 0.01, 2.0);
        checker.range(
            &f("coarse_headings"),
            self.coarse_headings as f64,
            4.0,
            3600.0,
        );
        checker.range(
            &f("coarse_point_stride"),
            self.coarse_point_stride as f64,
            1.0,
            100.0,
        );
        checker.range(&f("fine_steps"), self.fine_steps as f64, 1.0, 20.0);
        checker.range(&f("max_refined"), self.max_refined as f64, 1.0, 100_000.0);
        checker.range(&f("near_best_ratio"), self.near_best_ratio, 0.0, 1.0);
        checker.range(&f("distinct_xy_m"), self.distinct_xy_m, 0.0, 100.0);
        checker.range(
            &f("distinct_theta_rad"),
            self.distinct_theta_rad,
            0.0,
            std::f64::consts::PI,
        );
        checker.range(&f("max_point_range_m"), self.max_point_range_m, 0.2, 100.0);
    }
}

/// A pose and how many of the scan points it explains.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseMatch {
    /// Robot pose, map frame.
    pub pose: Pose2,
    /// Graded share of the scan points explained (see the module), in [0, 1].
    pub inlier_fraction: f64,
}

/// The refined poses polished with every point: a few per twin for a handful of twins.
const POLISHED: usize = 32;

/// Levels of the search tree above the lattice nodes: a level-`L` block holds `2^L` x `2^L`
/// coarse cells at one heading (3: blocks of 1.2 m at the 0.15 m lattice step).
const BLOCK_LEVELS: usize = 3;

/// Slack, in fine cells, of a block's pooling window over the span of its nodes' look-ups (a
/// look-up's cell is the floor of a rounded quotient; the window must hold every one).
const WINDOW_SLACK_CELLS: usize = 3;

/// One entry of the best-first search: a block of lattice nodes (`level` >= 1) or a single
/// node (`level` 0), at one heading, with the sum of its points' optimistic scores. A block's
/// bound is at least each of its nodes' bounds, so nodes come out in the order of their own
/// bounds.
#[derive(Clone, Copy, Debug)]
struct Entry {
    bound: f32,
    level: u8,
    heading: u16,
    /// Block (or, at level 0, lattice cell) index from the lattice's lowest cell.
    bx: u32,
    by: u32,
}

impl Entry {
    /// Heap order: the higher bound first; at equal bounds a block before a node (its nodes
    /// may tie), and nodes by heading, then x, then y (the order the full sort gives).
    fn key_cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.bound
            .total_cmp(&other.bound)
            .then((self.level > 0).cmp(&(other.level > 0)))
            .then(other.heading.cmp(&self.heading))
            .then(other.bx.cmp(&self.bx))
            .then(other.by.cmp(&self.by))
    }
}

impl PartialEq for Entry {
    fn eq(&self, other: &Self) -> bool {
        self.key_cmp(other).is_eq()
    }
}
impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Entry {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.key_cmp(other)
    }
}

/// The coarse lattice of one set of free cells: a dense bitmap of the coarse cells holding a
/// free cell, and per block level how many of them each block holds.
#[derive(Clone, Debug, Default)]
struct Lattice {
    /// What it was built from: free cells' count and content hash, the step's bits.
    source: Option<(usize, u64, u32)>,
    /// Lowest coarse cell index (x, y).
    origin: [i32; 2],
    /// Coarse cells per side of the bounding box.
    size: [usize; 2],
    /// Per level (0: the cells themselves), row-major over that level's blocks: nodes held.
    counts: Vec<Vec<u32>>,
}

impl Lattice {
    fn rebuild(&mut self, free_cells: &[[f32; 2]], step: f32, source: (usize, u64, u32)) {
        self.source = Some(source);
        let key = |c: &[f32; 2]| ((c[0] / step).floor() as i32, (c[1] / step).floor() as i32);
        let finite = || {
            free_cells
                .iter()
                .filter(|c| c[0].is_finite() && c[1].is_finite())
        };
        let (mut lo, mut hi) = ([i32::MAX; 2], [i32::MIN; 2]);
        for c in finite() {
            let k = key(c);
            lo = [lo[0].min(k.0), lo[1].min(k.1)];
            hi = [hi[0].max(k.0), hi[1].max(k.1)];
        }
        self.counts.clear();
        if lo[0] > hi[0] {
            self.size = [0, 0];
            return;
        }
        self.origin = lo;
        self.size = [
            (i64::from(hi[0]) - i64::from(lo[0]) + 1) as usize,
            (i64::from(hi[1]) - i64::from(lo[1]) + 1) as usize,
        ];
        let mut cells = vec![0u32; self.size[0] * self.size[1]];
        for c in finite() {
            let k = key(c);
            let (ix, iy) = ((k.0 - lo[0]) as usize, (k.1 - lo[1]) as usize);
            cells[iy * self.size[0] + ix] = 1;
        }
        self.counts.push(cells);
        for level in 1..=BLOCK_LEVELS {
            let [w, h] = self.level_size(level);
            let [cw, _] = self.level_size(level - 1);
            let below = &self.counts[level - 1];
            let mut blocks = vec![0u32; w * h];
            for (i, &n) in below.iter().enumerate() {
                let (x, y) = (i % cw, i / cw);
                blocks[(y / 2) * w + x / 2] += n;
            }
            self.counts.push(blocks);
        }
    }

    /// Blocks per side at `level`.
    fn level_size(&self, level: usize) -> [usize; 2] {
        let b = 1usize << level;
        [self.size[0].div_ceil(b), self.size[1].div_ceil(b)]
    }

    /// Nodes in block (`bx`, `by`) of `level`.
    fn count(&self, level: usize, bx: u32, by: u32) -> u32 {
        let [w, h] = self.level_size(level);
        let (bx, by) = (bx as usize, by as usize);
        if bx >= w || by >= h {
            return 0;
        }
        self.counts[level][by * w + bx]
    }

    /// Centre of coarse cell `i` (from `origin`) along `axis`, exactly as a node's centre.
    #[inline(always)]
    fn centre(&self, axis: usize, i: u32, step: f32) -> f32 {
        ((self.origin[axis] + i as i32) as f32 + 0.5) * step
    }
}

/// The distance grid min-pooled per block level: cell `i` holds the least distance over the
/// `window` x `window` cells from `i` up (clipped at the grid's edge; NaN counted as 0), the
/// Cartographer precomputation turned to distances.
#[derive(Clone, Debug, Default)]
struct Pooled {
    /// What it was built from: the geometry's bits, the cell count and content hash, the step.
    source: Option<([u64; 3], [usize; 2], usize, u64, u32)>,
    /// Per level 1..=BLOCK_LEVELS: the window (cells) and the pooled grid.
    levels: Vec<(usize, Vec<f32>)>,
}

impl Pooled {
    fn rebuild(
        &mut self,
        map: &DistanceMap,
        step: f32,
        source: ([u64; 3], [usize; 2], usize, u64, u32),
    ) {
        self.source = Some(source);
        self.levels.clear();
        let g = map.geometry;
        let (w, h) = (g.width, g.height);
        let cell_steps = step / g.resolution_m as f32;
        let base: Vec<f32> = (0..w * h)
            .map(|i| {
                let d = map.distances_m.get(i).copied().unwrap_or(f32::INFINITY);
                if d.is_nan() { 0.0 } else { d }
            })
            .collect();
        let mut scratch = Vec::new();
        for level in 1..=BLOCK_LEVELS {
            let span = ((1usize << level) - 1) as f32 * cell_steps;
            let window = span.ceil() as usize + WINDOW_SLACK_CELLS;
            let mut grid = base.clone();
            pool_min(&mut grid, &mut scratch, w, h, window);
            self.levels.push((window, grid));
        }
    }
}

/// `grid` (`w` x `h`, row-major) becomes its running minimum over `window` cells from each
/// cell up, first along x, then along y (separable), by doubling windows: O(cells x log).
fn pool_min(grid: &mut [f32], scratch: &mut Vec<f32>, w: usize, h: usize, window: usize) {
    for (stride, len, lines, line_step) in [(1, w, h, w), (w, h, w, 1)] {
        let mut covered = 1usize;
        while covered < window {
            let shift = covered.min(window - covered);
            scratch.clear();
            scratch.extend_from_slice(grid);
            for line in 0..lines {
                let start = line * line_step;
                for i in 0..len.saturating_sub(shift) {
                    let a = start + i * stride;
                    grid[a] = scratch[a].min(scratch[a + shift * stride]);
                }
            }
            covered += shift;
        }
    }
}

/// FNV-1a over 32-bit words: the caches' fingerprint of their input.
fn fingerprint(words: impl Iterator<Item = u32>) -> u64 {
    words.fold(0xcbf2_9ce4_8422_2325, |h, w| {
        (h ^ u64::from(w)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The search's caches (lattice and pooled grids, rebuilt only when their input changes) and
/// buffers, reused between checks.
#[derive(Clone, Debug, Default)]
pub struct GlobalMatcher {
    lattice: Lattice,
    pooled: Pooled,
    in_range: Vec<[f32; 2]>,
    /// The beams' origins of `in_range` (with a free-space check), in their order.
    in_range_origins: Vec<[f32; 2]>,
    /// Where each keyframe's points end in `in_range` (one view when no sizes were given).
    in_range_ends: Vec<usize>,
    coarse_points: Vec<[f32; 2]>,
    coarse_slack: Vec<f32>,
    /// Per heading, the coarse points rotated (heading-major).
    rotated: Vec<[f32; 2]>,
    heap: std::collections::BinaryHeap<Entry>,
    refined: Vec<PoseMatch>,
}

impl GlobalMatcher {
    /// Every distinct pose (by `distinct_xy_m` / `distinct_theta_rad`) that explains at least
    /// `near_best_ratio` of what the best pose explains of `points` (robot frame, m), best
    /// first, into `out`. The robot may be on any of `free_cells` (centres, m) with any
    /// heading. Empty when there are no points or no free cells. Returns whether the search
    /// was exhaustive: false when `max_refined` nodes were refined while others could still
    /// come near the best (then a pose not in `out` may be as good).
    ///
    /// The lattice is one node per coarse cell holding a free cell, at the cell's centre, per
    /// coarse heading. A node's bound: a pose anywhere in its cell and heading sector moves
    /// each point by at most half the cell's diagonal plus range x half the sector (the
    /// distance is 1-Lipschitz), so the bound of its points' lowered distances bounds every
    /// covered pose's score. Nodes are refined in order of bound until none left can reach
    /// `near_best_ratio` of the best (or `max_refined` is hit). That order comes from a
    /// best-first branch and bound over blocks of nodes, whose bound takes each point's
    /// distance from the min-pooled grid (cached per map): a block is opened only when its
    /// bound can still reach the best, and the result is that of bounding and sorting every
    /// node (`tests::the_branch_and_bound_refines_what_the_full_sort_refines`).
    ///
    /// With `free_space`, a point counts only if its beam is clear (see [`FreeSpace`]); the
    /// bounds stay those of the hits alone, which are at least the combined score, so the
    /// search still misses no pose near the best.
    pub fn near_best_poses(
        &mut self,
        map: &DistanceMap,
        free_cells: &[[f32; 2]],
        points: &[[f32; 2]],
        free_space: Option<&FreeSpace>,
        params: &GlobalMatchParams,
        out: &mut Vec<PoseMatch>,
    ) -> bool {
        out.clear();
        self.keep_in_range(points, free_space, params);
        let obstacles = free_space.map(|f| f.obstacles);
        if self.in_range.is_empty() || free_cells.is_empty() {
            return true;
        }
        let step = params.coarse_xy_step_m.max(0.01) as f32;
        let headings = params.coarse_headings.max(4);
        let dtheta = std::f32::consts::TAU / headings as f32;
        let tol = params.inlier_distance_m as f32;
        self.refresh_caches(map, free_cells, step);
        if self.lattice.size[0] == 0 {
            return true;
        }
        self.coarse_points.clear();
        self.coarse_slack.clear();
        let half_diag = step * std::f32::consts::FRAC_1_SQRT_2;
        for &p in self
            .in_range
            .iter()
            .step_by(params.coarse_point_stride.max(1))
        {
            self.coarse_points.push(p);
            self.coarse_slack
                .push(half_diag + p[0].hypot(p[1]) * 0.5 * dtheta);
        }
        let coarse_total = self.coarse_points.len().max(1) as f32;
        let n = self.coarse_points.len();
        self.rotated.clear();
        for h in 0..headings {
            let (s, c) = (h as f32 * dtheta).sin_cos();
            self.rotated.extend(
                self.coarse_points
                    .iter()
                    .map(|p| [c * p[0] - s * p[1], s * p[0] + c * p[1]]),
            );
        }
        // The roots: every top-level block holding a node, at every heading.
        self.heap.clear();
        let top = BLOCK_LEVELS;
        let [tw, th] = self.lattice.level_size(top);
        for h in 0..headings {
            for by in 0..th as u32 {
                for bx in 0..tw as u32 {
                    if self.lattice.count(top, bx, by) > 0 {
                        let bound = self.bound(map, top, h, bx, by, n, step, tol);
                        self.heap.push(Entry {
                            bound,
                            level: top as u8,
                            heading: h as u16,
                            bx,
                            by,
                        });
                    }
                }
            }
        }
        // Branch and bound: open blocks and refine nodes in order of their bound until none
        // left can reach `near_best_ratio` of the best refined score (or the cost bound is hit).
        self.refined.clear();
        let mut best = 0.0f64;
        let fine = params.fine_steps.max(1);
        let mut exhaustive = true;
        while let Some(entry) = self.heap.pop() {
            let bound = f64::from(entry.bound / coarse_total);
            if bound < params.near_best_ratio * best {
                break;
            }
            let h = usize::from(entry.heading);
            if entry.level > 0 {
                let level = usize::from(entry.level) - 1;
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let (bx, by) = (entry.bx * 2 + dx, entry.by * 2 + dy);
                    if self.lattice.count(level, bx, by) > 0 {
                        let bound = self.bound(map, level, h, bx, by, n, step, tol);
                        self.heap.push(Entry {
                            bound,
                            level: level as u8,
                            heading: entry.heading,
                            bx,
                            by,
                        });
                    }
                }
                continue;
            }
            if self.refined.len() >= params.max_refined.max(1) {
                exhaustive = false;
                break;
            }
            let centre = Pose2::new(
                f64::from(self.lattice.centre(0, entry.bx, step)),
                f64::from(self.lattice.centre(1, entry.by, step)),
                f64::from(h as f32 * dtheta),
            );
            // The node's best sub-pose by the coarse points, then its score by all points:
            // the full set costs eight times more, once per node instead of 125 times.
            let sub = refine_in_range(
                map,
                &self.coarse_points,
                tol,
                &centre,
                f64::from(step),
                f64::from(dtheta),
                fine,
            );
            let m = PoseMatch {
                pose: sub.pose,
                inlier_fraction: full_score(
                    map,
                    &self.in_range,
                    &self.in_range_origins,
                    obstacles,
                    tol,
                    &sub.pose,
                ),
            };
            best = best.max(m.inlier_fraction);
            self.refined.push(m);
        }
        self.refined
            .sort_unstable_by(|a, b| b.inlier_fraction.total_cmp(&a.inlier_fraction));
        // Polish the leaders with every point (a sub-pose chosen on a subset may be a step
        // off the best), then keep the distinct ones near the best.
        let polish = self.refined.len().min(POLISHED);
        for m in &mut self.refined[..polish] {
            let polished = refine_in_range(
                map,
                &self.in_range,
                tol,
                &m.pose,
                f64::from(step) / fine as f64,
                f64::from(dtheta) / fine as f64,
                2,
            );
            *m = match obstacles {
                // Polished by the hits, kept if the beams agree at least as well.
                Some(_) => {
                    let f = full_score(
                        map,
                        &self.in_range,
                        &self.in_range_origins,
                        obstacles,
                        tol,
                        &polished.pose,
                    );
                    if f >= m.inlier_fraction {
                        PoseMatch {
                            pose: polished.pose,
                            inlier_fraction: f,
                        }
                    } else {
                        *m
                    }
                }
                None => polished,
            };
        }
        best = self.refined[..polish]
            .iter()
            .map(|m| m.inlier_fraction)
            .fold(best, f64::max);
        self.refined
            .sort_unstable_by(|a, b| b.inlier_fraction.total_cmp(&a.inlier_fraction));
        for m in &self.refined {
            if m.inlier_fraction < params.near_best_ratio * best || best <= 0.0 {
                break;
            }
            if out.iter().all(|o| distinct_poses(&o.pose, &m.pose, params)) {
                out.push(*m);
            }
        }
        exhaustive
    }

    /// Keeps the finite `points` within `max_point_range_m` (and their origins).
    fn keep_in_range(
        &mut self,
        points: &[[f32; 2]],
        free_space: Option<&FreeSpace>,
        params: &GlobalMatchParams,
    ) {
        let max_r = params.max_point_range_m as f32;
        self.in_range.clear();
        self.in_range_origins.clear();
        self.in_range_ends.clear();
        let in_range =
            |p: &[f32; 2]| p[0].is_finite() && p[1].is_finite() && p[0].hypot(p[1]) <= max_r;
        let whole = [points.len()];
        let sizes = match free_space {
            Some(f) if f.view_sizes.iter().sum::<usize>() == points.len() => f.view_sizes,
            _ => &whole,
        };
        let mut start = 0;
        for &size in sizes {
            let view = start..start + size;
            start += size;
            match free_space {
                Some(f) => {
                    for (p, o) in points[view.clone()]
                        .iter()
                        .zip(f.origins.get(view).unwrap_or(&[]))
                    {
                        if in_range(p) && o[0].is_finite() && o[1].is_finite() {
                            self.in_range.push(*p);
                            self.in_range_origins.push(*o);
                        }
                    }
                }
                None => self
                    .in_range
                    .extend(points[view].iter().copied().filter(|p| in_range(p))),
            }
            self.in_range_ends.push(self.in_range.len());
        }
    }

    /// The points of the last search that were in range (robot frame), in their order.
    pub fn points_in_range(&self) -> &[[f32; 2]] {
        &self.in_range
    }

    /// The beams' origins of [`Self::points_in_range`] (empty without a free-space check).
    pub fn origins_in_range(&self) -> &[[f32; 2]] {
        &self.in_range_origins
    }

    /// Rebuilds the lattice and the pooled grids if their input changed.
    fn refresh_caches(&mut self, map: &DistanceMap, free_cells: &[[f32; 2]], step: f32) {
        let cells = (
            free_cells.len(),
            fingerprint(
                free_cells
                    .iter()
                    .flat_map(|c| [c[0].to_bits(), c[1].to_bits()]),
            ),
            step.to_bits(),
        );
        if self.lattice.source != Some(cells) {
            self.lattice.rebuild(free_cells, step, cells);
        }
        let g = map.geometry;
        let grid = (
            [
                g.origin_x_m.to_bits(),
                g.origin_y_m.to_bits(),
                g.resolution_m.to_bits(),
            ],
            [g.width, g.height],
            map.distances_m.len(),
            fingerprint(map.distances_m.iter().map(|d| d.to_bits())),
            step.to_bits(),
        );
        if self.pooled.source != Some(grid) {
            self.pooled.rebuild(map, step, grid);
        }
    }

    /// Sum of the coarse points' optimistic scores (of `n`) over block (`bx`, `by`) of
    /// `level` at heading `h`. At level 0 it is the node's own bound, each point's distance
    /// looked up where the node's centre puts it; above, the least distance over the cells
    /// where any of the block's nodes would look it up (the pooled grid), so that it is at
    /// least each node's bound, term by term and so in the rounded sum too.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn bound(
        &self,
        map: &DistanceMap,
        level: usize,
        h: usize,
        bx: u32,
        by: u32,
        n: usize,
        step: f32,
        tol: f32,
    ) -> f32 {
        let rotated = &self.rotated[h * n..(h + 1) * n];
        let mut bound = 0.0f32;
        if level == 0 {
            let pos = [
                self.lattice.centre(0, bx, step),
                self.lattice.centre(1, by, step),
            ];
            for (q, &slack) in rotated.iter().zip(&self.coarse_slack) {
                let d = map.distance_at(pos[0] + q[0], pos[1] + q[1]);
                bound += point_score((d - slack).max(0.0), tol);
            }
            return bound;
        }
        let g = map.geometry;
        let (ox, oy, res) = (
            g.origin_x_m as f32,
            g.origin_y_m as f32,
            g.resolution_m as f32,
        );
        let b = 1u32 << level;
        let last = |axis: usize, first: u32| {
            (first + b - 1).min(self.lattice.size[axis].saturating_sub(1) as u32)
        };
        let (kx0, ky0) = (bx * b, by * b);
        let (kx1, ky1) = (last(0, kx0), last(1, ky0));
        let (x0, x1) = (
            self.lattice.centre(0, kx0, step),
            self.lattice.centre(0, kx1, step),
        );
        let (y0, y1) = (
            self.lattice.centre(1, ky0, step),
            self.lattice.centre(1, ky1, step),
        );
        let (window, pooled) = &self.pooled.levels[level - 1];
        let window = *window;
        for (q, &slack) in rotated.iter().zip(&self.coarse_slack) {
            // The cells the block's nodes look this point up in span [lo, hi] per axis (the
            // node's own arithmetic, monotone in the node's centre).
            let span = |a: f32, b: f32, q: f32, o: f32, len: usize| -> Option<(usize, usize)> {
                let (lo, hi) = ((a + q - o) / res, (b + q - o) / res);
                if hi.is_nan() || hi < 0.0 || lo >= len as f32 {
                    return None;
                }
                let lo = if lo >= 0.0 { lo as usize } else { 0 };
                Some((lo, (hi as usize).min(len - 1)))
            };
            let d = match (
                span(x0, x1, q[0], ox, g.width),
                span(y0, y1, q[1], oy, g.height),
            ) {
                (Some((xl, xh)), Some((yl, yh))) => {
                    if xh - xl < window && yh - yl < window {
                        pooled[yl * g.width + xl]
                    } else {
                        // Wider than the window (cannot happen at a sane step): no lower
                        // bound but zero is safe.
                        0.0
                    }
                }
                // Off the grid for every node: each of them looks up infinity.
                _ => f32::INFINITY,
            };
            bound += point_score((d - slack).max(0.0), tol);
        }
        bound
    }
}

/// What the evidence check found.
#[derive(Clone, Debug, PartialEq)]
pub enum Evidence {
    /// The filter's pose, and no other, explains the recent scans.
    Unique,
    /// One other pose explains them better than the filter's.
    Elsewhere(Vec<Pose2>),
    /// Several poses explain them alike (the filter's among them if it is one).
    Several(Vec<Pose2>),
    /// The search hit its cost bound before it could rule the other poses out: no lock yet.
    Inconclusive,
}

/// The evidence check: search the whole map (`free_cells`) for poses that explain `points`
/// (robot frame) nearly as well as the best, and compare with the filter's `best` pose. At
/// most `max_candidates` poses are returned; `matches` receives the search's near-best poses.
/// With `free_space` the score counts a point only if its beam is clear.
#[allow(clippy::too_many_arguments)]
pub fn evidence_check(
    matcher: &mut GlobalMatcher,
    map: &DistanceMap,
    free_cells: &[[f32; 2]],
    points: &[[f32; 2]],
    free_space: Option<&FreeSpace>,
    best: &Pose2,
    params: &GlobalMatchParams,
    max_candidates: usize,
    matches: &mut Vec<PoseMatch>,
) -> Evidence {
    let exhaustive = matcher.near_best_poses(map, free_cells, points, free_space, params, matches);
    // The filter's own pose, polished on the fine lattice (by the hits), then scored.
    let tol = params.inlier_distance_m as f32;
    let mut own = refine_in_range(
        map,
        matcher.points_in_range(),
        tol,
        best,
        params.coarse_xy_step_m,
        std::f64::consts::TAU / params.coarse_headings.max(4) as f64,
        params.fine_steps,
    );
    if let Some(f) = free_space {
        own.inlier_fraction = score_free(
            map,
            matcher.points_in_range(),
            matcher.origins_in_range(),
            f.obstacles,
            tol,
            &own.pose,
        );
    }
    let (mut poses, mut own_good) = near_best(&own, matches, params, max_candidates);
    // A list cut at `max_candidates` stays as it is: fewer than that poses tells the caller
    // the set is complete, which ruling some out must not fake.
    if poses.len() < max_candidates {
        let ruled_out = rule_out_by_recent_views(matcher, map, free_space, tol, params, &mut poses);
        if own_good && ruled_out.first() == Some(&true) {
            own_good = false;
        }
    }
    match poses.len() {
        0 | 1 if !exhaustive => Evidence::Inconclusive,
        0 => Evidence::Unique,
        1 if own_good => Evidence::Unique,
        1 => Evidence::Elsewhere(poses),
        _ => Evidence::Several(poses),
    }
}

/// The check's rule, shared by the whole-map and the tracked check: the distinct poses that
/// explain at least `near_best_ratio` of what the best explains, the filter's `own` first if
/// it does, then `others` (best first), at most `max_candidates`; and whether `own` does.
fn near_best(
    own: &PoseMatch,
    others: &[PoseMatch],
    params: &GlobalMatchParams,
    max_candidates: usize,
) -> (Vec<Pose2>, bool) {
    let top = others
        .first()
        .map_or(0.0, |m| m.inlier_fraction)
        .max(own.inlier_fraction);
    let good = |f: f64| f >= params.near_best_ratio * top;
    let mut poses = Vec::new();
    let own_good = good(own.inlier_fraction);
    if own_good {
        poses.push(own.pose);
    }
    for m in others {
        if poses.len() >= max_candidates {
            break;
        }
        if good(m.inlier_fraction) && poses.iter().all(|p| distinct_poses(p, &m.pose, params)) {
            poses.push(m.pose);
        }
    }
    (poses, own_good)
}

/// The evidence check over a complete set of candidates: the poses that an exhaustive check
/// left (every pose on the map that explained the scans then), carried to now by odometry.
/// The robot is at one of them, so the poses elsewhere need no search again: each candidate
/// is polished within half a coarse step (the odometry's drift since is far less) and scored
/// on the recent scans, and the verdict is the exhaustive check's rule over them. When the
/// map's search is too costly to finish (a maze, where nearly every pose explains the hits
/// alike until the beams' free space is looked at), this is what still tells the candidates
/// apart. The filter's `best` counts only near one of them: a pose the exhaustive check ruled
/// out cannot be the robot's (then: `Inconclusive`). It is scored from the candidate it is
/// near, not from itself: polished from a particle mean, it starts off the lattice its exact
/// twins are polished on, and in a symmetric world it outscored them by that alone (four_rooms
/// seed 101 locked on a twin so, its mean centimetres off its candidate).
#[allow(clippy::too_many_arguments)]
pub fn tracked_evidence_check(
    matcher: &mut GlobalMatcher,
    map: &DistanceMap,
    points: &[[f32; 2]],
    free_space: Option<&FreeSpace>,
    best: &Pose2,
    candidates: &[Pose2],
    params: &GlobalMatchParams,
    scored: &mut Vec<PoseMatch>,
) -> Evidence {
    scored.clear();
    if candidates.is_empty() || candidates.iter().all(|c| distinct_poses(c, best, params)) {
        return Evidence::Inconclusive;
    }
    matcher.keep_in_range(points, free_space, params);
    let tol = params.inlier_distance_m as f32;
    let step = params.coarse_xy_step_m;
    let dtheta = std::f64::consts::TAU / params.coarse_headings.max(4) as f64;
    let obstacles = free_space.map(|f| f.obstacles);
    let polish = |centre: &Pose2| {
        let m = refine_in_range(
            map,
            &matcher.in_range,
            tol,
            centre,
            step,
            dtheta,
            params.fine_steps,
        );
        PoseMatch {
            pose: m.pose,
            inlier_fraction: full_score(
                map,
                &matcher.in_range,
                &matcher.in_range_origins,
                obstacles,
                tol,
                &m.pose,
            ),
        }
    };
    let own_candidate = candidates
        .iter()
        .filter(|c| !distinct_poses(c, best, params))
        .min_by(|a, b| a.distance_to(best).total_cmp(&b.distance_to(best)))
        .unwrap_or(best);
    let own = polish(own_candidate);
    scored.extend(
        candidates
            .iter()
            .filter(|c| distinct_poses(c, best, params))
            .map(polish),
    );
    scored.sort_unstable_by(|a, b| b.inlier_fraction.total_cmp(&a.inlier_fraction));
    // Every candidate is kept that is still near the best: the set only shrinks.
    let (mut poses, mut own_good) = near_best(&own, scored, params, usize::MAX);
    let ruled_out = rule_out_by_recent_views(matcher, map, free_space, tol, params, &mut poses);
    if own_good && ruled_out.first() == Some(&true) {
        own_good = false;
    }
    match poses.len() {
        0 => Evidence::Inconclusive,
        1 if own_good => Evidence::Unique,
        1 => Evidence::Elsewhere(poses),
        _ => Evidence::Several(poses),
    }
}

/// Windows of fewer beams than this are not judged: a few beams are too few to rule a pose
/// out by.
const MIN_VIEW_POINTS: usize = 20;

/// Drops from `poses` every pose that the newest views rule out. For each window of the `k`
/// newest of the `n` views (keyframes), the pose's score over the window (its points: hit and
/// beam clear; its clear beams: free to the check's range) must reach `1 - margin *
/// sqrt(n / k)` of the best of `poses` over the window, where `margin` is the pooled check's
/// (`1 - near_best_ratio`, which is the whole window's rule). The margin widens as the window
/// shrinks, as a mean's noise does over fewer samples: one view must tell a pose apart by
/// `sqrt(n)` margins, three by `sqrt(n / 3)`. Pooled over all keyframes, what the robot sees
/// after it drove away from a symmetric spot is diluted by the views from there, which look
/// alike; the robot's own pose explains every view. Windows of fewer than
/// [`MIN_VIEW_POINTS`] beams are skipped. Returns per pose in its input order whether it was
/// dropped. Needs the views of `free_space`; uses the points in range of the matcher's last
/// [`GlobalMatcher::keep_in_range`].
fn rule_out_by_recent_views(
    matcher: &GlobalMatcher,
    map: &DistanceMap,
    free_space: Option<&FreeSpace>,
    tol_m: f32,
    params: &GlobalMatchParams,
    poses: &mut Vec<Pose2>,
) -> Vec<bool> {
    let mut dropped = vec![false; poses.len()];
    let Some(f) = free_space else {
        return dropped;
    };
    let views = matcher.in_range_ends.len();
    if poses.len() < 2 || views != f.clear_sizes.len() {
        return dropped;
    }
    let margin = (1.0 - params.near_best_ratio).max(0.0);
    let (mut start, mut clear_start, mut beams) = (0, 0, 0usize);
    // Per pose, what it explains of the window so far (newest views first).
    let mut explained = vec![0.0; poses.len()];
    for (k, (&end, &clear)) in matcher.in_range_ends.iter().zip(f.clear_sizes).enumerate() {
        let view = start..end;
        let clear_view = clear_start..clear_start + clear;
        start = end;
        clear_start += clear;
        beams += view.len() + clear;
        let points = &matcher.in_range[view.clone()];
        let origins = matcher.in_range_origins.get(view).unwrap_or(&[]);
        let clear_ends = f.clear_ends.get(clear_view.clone()).unwrap_or(&[]);
        let clear_origins = f.clear_origins.get(clear_view).unwrap_or(&[]);
        for (e, pose) in explained.iter_mut().zip(poses.iter()) {
            *e += score_free(map, points, origins, f.obstacles, tol_m, pose) * points.len() as f64
                + clear_beams(map, clear_ends, clear_origins, f.obstacles, tol_m, pose) as f64;
        }
        if beams < MIN_VIEW_POINTS {
            continue;
        }
        let ratio = 1.0 - margin * (views as f64 / (k + 1) as f64).sqrt();
        let top = explained.iter().copied().fold(0.0, f64::max);
        tracing::trace!(
            "newest {} views ({beams} beams): {:.3?}, ratio {ratio:.3}",
            k + 1,
            explained
                .iter()
                .map(|e| e / beams as f64)
                .collect::<Vec<_>>()
        );
        for (d, &e) in dropped.iter_mut().zip(&explained) {
            *d |= e < ratio * top;
        }
    }
    let mut i = 0;
    poses.retain(|_| {
        i += 1;
        !dropped[i - 1]
    });
    dropped
}

/// How many of the beams from `origins` to `ends` (robot frame, placed at `pose`) are clear
/// of `obstacles` to `margin_m` short of their end.
fn clear_beams(
    map: &DistanceMap,
    ends: &[[f32; 2]],
    origins: &[[f32; 2]],
    obstacles: &[bool],
    margin_m: f32,
    pose: &Pose2,
) -> usize {
    let (s, c) = (pose.theta_rad as f32).sin_cos();
    let (px, py) = (pose.x_m as f32, pose.y_m as f32);
    let world = |p: &[f32; 2]| [px + c * p[0] - s * p[1], py + s * p[0] + c * p[1]];
    ends.iter()
        .zip(origins)
        .filter(|(e, o)| beam_clear(map, obstacles, world(o), world(e), margin_m))
        .count()
}

/// Whether two poses are different hypotheses (further apart than `distinct_xy_m`, or
/// headings further apart than `distinct_theta_rad`).
pub fn distinct_poses(a: &Pose2, b: &Pose2, params: &GlobalMatchParams) -> bool {
    a.distance_to(b) > params.distinct_xy_m
        || wrap_angle(a.theta_rad - b.theta_rad).abs() > params.distinct_theta_rad
}

/// Score of `points` (robot frame) at `pose` (graded inlier fraction, see the module).
pub fn inlier_fraction(
    map: &DistanceMap,
    points: &[[f32; 2]],
    params: &GlobalMatchParams,
    pose: &Pose2,
) -> f64 {
    score::<true>(map, points, params, pose)
}

/// [`inlier_fraction`] of points already known to be finite and within
/// `max_point_range_m` (no range check per point): the same sum in the same order.
fn score_in_range(map: &DistanceMap, points: &[[f32; 2]], tol_m: f32, pose: &Pose2) -> f64 {
    let params = GlobalMatchParams {
        inlier_distance_m: f64::from(tol_m),
        ..GlobalMatchParams::default()
    };
    score::<false>(map, points, &params, pose)
}

/// [`score_in_range`], or with `obstacles` [`score_free`].
fn full_score(
    map: &DistanceMap,
    points: &[[f32; 2]],
    origins: &[[f32; 2]],
    obstacles: Option<&[bool]>,
    tol_m: f32,
    pose: &Pose2,
) -> f64 {
    match obstacles {
        Some(obstacles) => score_free(map, points, origins, obstacles, tol_m, pose),
        None => score_in_range(map, points, tol_m, pose),
    }
}

/// [`score_in_range`] with each point counted only if its beam from its origin (robot frame,
/// parallel to `points`) is clear of `obstacles` (see [`FreeSpace`]).
pub fn score_free(
    map: &DistanceMap,
    points: &[[f32; 2]],
    origins: &[[f32; 2]],
    obstacles: &[bool],
    tol_m: f32,
    pose: &Pose2,
) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let (s, c) = (pose.theta_rad as f32).sin_cos();
    let (px, py) = (pose.x_m as f32, pose.y_m as f32);
    let world = |p: &[f32; 2]| [px + c * p[0] - s * p[1], py + s * p[0] + c * p[1]];
    let mut score = 0.0f32;
    for (p, o) in points.iter().zip(origins) {
        let e = world(p);
        let hit = point_score(map.distance_at(e[0], e[1]), tol_m);
        if hit > 0.0 && beam_clear(map, obstacles, world(o), e, tol_m) {
            score += hit;
        }
    }
    f64::from(score) / points.len() as f64
}

/// The graded inlier fraction, with (`CHECK_RANGE`) or without the per-point range check.
#[inline(always)]
fn score<const CHECK_RANGE: bool>(
    map: &DistanceMap,
    points: &[[f32; 2]],
    params: &GlobalMatchParams,
    pose: &Pose2,
) -> f64 {
    let max_r = params.max_point_range_m as f32;
    let tol = params.inlier_distance_m as f32;
    let (s, c) = (pose.theta_rad as f32).sin_cos();
    let (px, py) = (pose.x_m as f32, pose.y_m as f32);
    let (mut used, mut score) = (0u32, 0.0f32);
    for p in points {
        if CHECK_RANGE && !(p[0].is_finite() && p[1].is_finite() && p[0].hypot(p[1]) <= max_r) {
            continue;
        }
        used += 1;
        score += point_score(
            map.distance_at(px + c * p[0] - s * p[1], py + s * p[0] + c * p[1]),
            tol,
        );
    }
    if used == 0 {
        0.0
    } else {
        f64::from(score) / f64::from(used)
    }
}

/// One point's score at distance `d_m` from the nearest obstacle: `1 - (d / tol)^2`, 0 beyond
/// `tol` (and for NaN or infinite distances).
#[inline(always)]
fn point_score(d_m: f32, tol_m: f32) -> f32 {
    let u = d_m / tol_m;
    if u < 1.0 { 1.0 - u * u } else { 0.0 }
}

/// The best pose on a fine lattice (`fine` steps per `xy_step_m` and per `theta_step_rad`)
/// within half a step of `centre`.
pub fn refine(
    map: &DistanceMap,
    points: &[[f32; 2]],
    params: &GlobalMatchParams,
    centre: &Pose2,
    xy_step_m: f64,
    theta_step_rad: f64,
    fine: usize,
) -> PoseMatch {
    refine_with(centre, xy_step_m, theta_step_rad, fine, |pose| {
        inlier_fraction(map, points, params, pose)
    })
}

/// [`refine`] of points already in range (see [`score_in_range`]), the same poses in the
/// same order with the same result; a pose is dropped as soon as its partial sum cannot
/// reach the best's: the rest of its points score at most 1 each, and the factor covers the
/// f32 rounding of adding them (each addition rounds up by at most 2^-24 relative).
fn refine_in_range(
    map: &DistanceMap,
    points: &[[f32; 2]],
    tol_m: f32,
    centre: &Pose2,
    xy_step_m: f64,
    theta_step_rad: f64,
    fine: usize,
) -> PoseMatch {
    let n = points.len();
    if n == 0 {
        return refine_with(centre, xy_step_m, theta_step_rad, fine, |_| 0.0);
    }
    let mut best_sum = f64::NEG_INFINITY;
    refine_with(centre, xy_step_m, theta_step_rad, fine, |pose| {
        let (s, c) = (pose.theta_rad as f32).sin_cos();
        let (px, py) = (pose.x_m as f32, pose.y_m as f32);
        let mut score = 0.0f32;
        for (k, p) in points.iter().enumerate() {
            if k % 16 == 0 && k > 0 {
                let left = (n - k) as f64;
                let reach = (f64::from(score) + left) * (1.0 + left * 1.2e-7);
                if reach < best_sum {
                    // Below the best: `refine_with` keeps only a better pose.
                    return -1.0;
                }
            }
            score += point_score(
                map.distance_at(px + c * p[0] - s * p[1], py + s * p[0] + c * p[1]),
                tol_m,
            );
        }
        best_sum = best_sum.max(f64::from(score));
        f64::from(score) / n as f64
    })
}

/// The fine lattice around `centre`, each pose scored by `score`; the first best wins.
#[inline(always)]
fn refine_with(
    centre: &Pose2,
    xy_step_m: f64,
    theta_step_rad: f64,
    fine: usize,
    mut score: impl FnMut(&Pose2) -> f64,
) -> PoseMatch {
    let fine = fine.max(1) as i64;
    let (dxy, dth) = (xy_step_m / fine as f64, theta_step_rad / fine as f64);
    let half = fine / 2;
    let mut best = PoseMatch {
        pose: *centre,
        inlier_fraction: -1.0,
    };
    for it in -half..=half {
        for ix in -half..=half {
            for iy in -half..=half {
                let pose = Pose2::new(
                    centre.x_m + ix as f64 * dxy,
                    centre.y_m + iy as f64 * dxy,
                    wrap_angle(centre.theta_rad + it as f64 * dth),
                );
                let f = score(&pose);
                if f > best.inlier_fraction {
                    best = PoseMatch {
                        pose,
                        inlier_fraction: f,
                    };
                }
            }
        }
    }
    best.inlier_fraction = best.inlier_fraction.max(0.0);
    best
}

/// Keeps only the particles near `pose` (not distinct from it by `params`): each of the
/// others becomes a copy of a near one, in turn, and every particle gets the same weight. For
/// a lock that the evidence gave while the filter still tracked other places, which the
/// evidence has ruled out; copies keep the near cluster's own spread. Returns how many were
/// replaced (none when no particle is near).
pub fn keep_only_near(set: &mut ParticleSet, pose: &Pose2, params: &GlobalMatchParams) -> usize {
    let n = set.len();
    let near = |i: usize| {
        let p = Pose2::new(
            f64::from(set.xs[i]),
            f64::from(set.ys[i]),
            f64::from(set.thetas[i]),
        );
        !distinct_poses(&p, pose, params)
    };
    let is_near: Vec<bool> = (0..n).map(near).collect();
    let kept: Vec<usize> = (0..n).filter(|&i| is_near[i]).collect();
    if kept.is_empty() || kept.len() == n {
        return 0;
    }
    let mut replaced = 0;
    let mut source = kept.iter().cycle();
    for (i, _) in is_near.iter().enumerate().filter(|(_, near)| !**near) {
        if let Some(&k) = source.next() {
            set.xs[i] = set.xs[k];
            set.ys[i] = set.ys[k];
            set.thetas[i] = set.thetas[k];
            replaced += 1;
        }
    }
    set.set_uniform_weights();
    replaced
}

/// Replaces `share` of the particles (evenly strided through the set) by particles drawn
/// around the `poses`, in equal parts, and gives every particle the same weight: the filter
/// then tracks every hypothesis and the scans to come, not the past drift, decide.
pub fn reseed_around(
    set: &mut ParticleSet,
    poses: &[Pose2],
    share: f64,
    std_xy_m: f64,
    std_theta_rad: f64,
    rng: &mut impl Rng,
) {
    let n = set.len();
    if n == 0 || poses.is_empty() || share.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return;
    }
    let per_pose = ((n as f64 * share.min(1.0)) / poses.len() as f64).floor() as usize;
    if per_pose == 0 {
        return;
    }
    let replaced = per_pose * poses.len();
    let stride = (n / replaced).max(1);
    let mut scratch = ParticleSet::new();
    let mut slot = 0usize;
    for pose in poses {
        init_around(&mut scratch, pose, std_xy_m, std_theta_rad, per_pose, rng);
        for i in 0..scratch.len() {
            if slot >= n {
                break;
            }
            set.xs[slot] = scratch.xs[i];
            set.ys[slot] = scratch.ys[i];
            set.thetas[slot] = scratch.thetas[i];
            slot += stride;
        }
    }
    set.set_uniform_weights();
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// Distances to the walls of two identical 2 m x 2 m rooms side by side (x in [0, 2] and
    /// [3, 5], y in [0, 2]), a box in the second room when `boxed`; 0.05 m cells.
    fn two_rooms(boxed: bool) -> (Vec<f32>, GridGeometry, Vec<[f32; 2]>) {
        let g = GridGeometry::new(-0.5, -0.5, 120, 60, 0.05);
        let wall = |x: f64, y: f64| {
            let in_room = |x0: f64| x > x0 && x < x0 + 2.0 && y > 0.0 && y < 2.0;
            let in_box = boxed && (4.0..4.4).contains(&x) && (1.4..1.8).contains(&y);
            !(in_room(0.0) || in_room(3.0)) || in_box
        };
        let mut walls = Vec::new();
        let mut free = Vec::new();
        for iy in 0..g.height {
            for ix in 0..g.width {
                let (x, y) = g.cell_center(ix as i64, iy as i64);
                if wall(x, y) {
                    walls.push((x, y));
                } else {
                    free.push([x as f32, y as f32]);
                }
            }
        }
        let mut d = vec![f32::INFINITY; g.cell_count()];
        for iy in 0..g.height {
            for ix in 0..g.width {
                let (x, y) = g.cell_center(ix as i64, iy as i64);
                let m = walls
                    .iter()
                    .map(|&(wx, wy)| ((wx - x).powi(2) + (wy - y).powi(2)).sqrt())
                    .fold(f64::INFINITY, f64::min);
                d[g.index(ix, iy)] = (m as f32 - 0.025).clamp(0.0, 0.4);
            }
        }
        (d, g, free)
    }

    /// Points of a scan of the room walls from `pose` (36 beams, by marching the field).
    fn scan_from(d: &DistanceMap, pose: &Pose2) -> Vec<[f32; 2]> {
        let mut out = Vec::new();
        for i in 0..72 {
            let a = i as f64 * std::f64::consts::TAU / 72.0;
            let mut r = 0.05;
            while r < 4.0 {
                let (wx, wy) = (
                    pose.x_m + r * (pose.theta_rad + a).cos(),
                    pose.y_m + r * (pose.theta_rad + a).sin(),
                );
                if d.distance_at(wx as f32, wy as f32) <= 0.0 {
                    out.push([(r * a.cos()) as f32, (r * a.sin()) as f32]);
                    break;
                }
                r += 0.01;
            }
        }
        out
    }

    #[test]
    fn identical_rooms_give_every_room_and_symmetry_as_a_candidate() {
        let (d, g, free) = two_rooms(false);
        let map = DistanceMap {
            distances_m: &d,
            geometry: &g,
        };
        let truth = Pose2::new(0.6, 0.8, 0.3);
        let points = scan_from(&map, &truth);
        let params = GlobalMatchParams::default();
        let mut matcher = GlobalMatcher::default();
        let mut out = Vec::new();
        let exhaustive = matcher.near_best_poses(&map, &free, &points, None, &params, &mut out);
        assert!(exhaustive);
        // Each room is square: 4 headings x 2 rooms, all alike.
        assert!(out.len() >= 2, "{out:?}");
        let near = |p: &Pose2| out.iter().any(|m| !distinct_poses(&m.pose, p, &params));
        assert!(near(&truth), "{out:?}");
        assert!(near(&Pose2::new(3.6, 0.8, 0.3)), "the other room: {out:?}");
    }

    #[test]
    fn a_box_in_view_leaves_one_pose() {
        let (d, g, free) = two_rooms(true);
        let map = DistanceMap {
            distances_m: &d,
            geometry: &g,
        };
        let truth = Pose2::new(3.5, 0.6, 0.2);
        let points = scan_from(&map, &truth);
        let params = GlobalMatchParams::default();
        let mut out = Vec::new();
        GlobalMatcher::default().near_best_poses(&map, &free, &points, None, &params, &mut out);
        assert_eq!(out.len(), 1, "{out:?}");
        assert!(!distinct_poses(&out[0].pose, &truth, &params), "{out:?}");
        assert!(out[0].inlier_fraction > 0.8, "{out:?}");
    }

    // The search as it was before the branch and bound over pooled blocks, kept to show that
    // the new one gives the same answers.
    /// A coarse lattice node: centre, heading index and its optimistic score.
    #[derive(Clone, Copy, Debug)]
    struct Node {
        x: f32,
        y: f32,
        heading: usize,
        /// Sum of the points' optimistic scores.
        bound: f32,
    }

    /// The search before its branch and bound: every node bounded, all sorted (verbatim).
    #[derive(Clone, Debug, Default)]
    struct ReferenceMatcher {
        positions: Vec<[f32; 2]>,
        coarse_points: Vec<[f32; 2]>,
        coarse_slack: Vec<f32>,
        rotated: Vec<[f32; 2]>,
        nodes: Vec<Node>,
        refined: Vec<PoseMatch>,
        cells: std::collections::HashSet<(i32, i32)>,
    }

    impl ReferenceMatcher {
        /// Every distinct pose (by `distinct_xy_m` / `distinct_theta_rad`) that explains at least
        /// `near_best_ratio` of what the best pose explains of `points` (robot frame, m), best
        /// first, into `out`. The robot may be on any of `free_cells` (centres, m) with any
        /// heading. Empty when there are no points or no free cells. Returns whether the search
        /// was exhaustive: false when `max_refined` nodes were refined while others could still
        /// come near the best (then a pose not in `out` may be as good).
        fn near_best_poses(
            &mut self,
            map: &DistanceMap,
            free_cells: &[[f32; 2]],
            points: &[[f32; 2]],
            params: &GlobalMatchParams,
            out: &mut Vec<PoseMatch>,
        ) -> bool {
            out.clear();
            let max_r = params.max_point_range_m as f32;
            let points_in_range = || {
                points.iter().copied().filter(move |p| {
                    p[0].is_finite() && p[1].is_finite() && p[0].hypot(p[1]) <= max_r
                })
            };
            let total = points_in_range().count();
            if total == 0 || free_cells.is_empty() {
                return true;
            }
            let step = params.coarse_xy_step_m.max(0.01) as f32;
            let headings = params.coarse_headings.max(4);
            let dtheta = std::f32::consts::TAU / headings as f32;
            let tol = params.inlier_distance_m as f32;
            // The lattice: one node per coarse cell holding a free cell, at the cell's centre.
            self.cells.clear();
            self.positions.clear();
            for c in free_cells {
                if !(c[0].is_finite() && c[1].is_finite()) {
                    continue;
                }
                let key = ((c[0] / step).floor() as i32, (c[1] / step).floor() as i32);
                if self.cells.insert(key) {
                    self.positions
                        .push([(key.0 as f32 + 0.5) * step, (key.1 as f32 + 0.5) * step]);
                }
            }
            // Optimistic per point: a pose anywhere in the node's cell and heading sector moves
            // the point by at most half the cell's diagonal plus range x half the sector (the
            // distance is 1-Lipschitz), so the node's count bounds every covered pose's count.
            self.coarse_points.clear();
            self.coarse_slack.clear();
            let half_diag = step * std::f32::consts::FRAC_1_SQRT_2;
            for p in points_in_range().step_by(params.coarse_point_stride.max(1)) {
                self.coarse_points.push(p);
                self.coarse_slack
                    .push(half_diag + p[0].hypot(p[1]) * 0.5 * dtheta);
            }
            let coarse_total = self.coarse_points.len().max(1) as f32;
            self.nodes.clear();
            for h in 0..headings {
                let (s, c) = (h as f32 * dtheta).sin_cos();
                self.rotated.clear();
                self.rotated.extend(
                    self.coarse_points
                        .iter()
                        .map(|p| [c * p[0] - s * p[1], s * p[0] + c * p[1]]),
                );
                for pos in &self.positions {
                    let mut bound = 0.0f32;
                    for (q, &slack) in self.rotated.iter().zip(&self.coarse_slack) {
                        let d = map.distance_at(pos[0] + q[0], pos[1] + q[1]);
                        bound += point_score((d - slack).max(0.0), tol);
                    }
                    self.nodes.push(Node {
                        x: pos[0],
                        y: pos[1],
                        heading: h,
                        bound,
                    });
                }
            }
            self.nodes.sort_unstable_by(|a, b| {
                b.bound
                    .total_cmp(&a.bound)
                    .then(a.heading.cmp(&b.heading))
                    .then(a.x.total_cmp(&b.x))
                    .then(a.y.total_cmp(&b.y))
            });
            // Branch and bound, one level: refine nodes in order of their bound until none left
            // can reach `near_best_ratio` of the best refined score (or the cost bound is hit).
            self.refined.clear();
            let mut best = 0.0f64;
            let fine = params.fine_steps.max(1);
            let mut exhaustive = true;
            for (i, node) in self.nodes.iter().enumerate() {
                let bound = f64::from(node.bound / coarse_total);
                if bound < params.near_best_ratio * best {
                    break;
                }
                if i >= params.max_refined.max(1) {
                    exhaustive = false;
                    break;
                }
                let centre = Pose2::new(
                    f64::from(node.x),
                    f64::from(node.y),
                    f64::from(node.heading as f32 * dtheta),
                );
                // The node's best sub-pose by the coarse points, then its score by all points:
                // the full set costs eight times more, once per node instead of 125 times.
                let sub = refine(
                    map,
                    &self.coarse_points,
                    params,
                    &centre,
                    f64::from(step),
                    f64::from(dtheta),
                    fine,
                );
                let m = PoseMatch {
                    pose: sub.pose,
                    inlier_fraction: inlier_fraction(map, points, params, &sub.pose),
                };
                best = best.max(m.inlier_fraction);
                self.refined.push(m);
            }
            self.refined
                .sort_unstable_by(|a, b| b.inlier_fraction.total_cmp(&a.inlier_fraction));
            // Polish the leaders with every point (a sub-pose chosen on a subset may be a step
            // off the best), then keep the distinct ones near the best.
            let polish = self.refined.len().min(POLISHED);
            for m in &mut self.refined[..polish] {
                *m = refine(
                    map,
                    points,
                    params,
                    &m.pose,
                    f64::from(step) / fine as f64,
                    f64::from(dtheta) / fine as f64,
                    2,
                );
            }
            best = self.refined[..polish]
                .iter()
                .map(|m| m.inlier_fraction)
                .fold(best, f64::max);
            self.refined
                .sort_unstable_by(|a, b| b.inlier_fraction.total_cmp(&a.inlier_fraction));
            for m in &self.refined {
                if m.inlier_fraction < params.near_best_ratio * best || best <= 0.0 {
                    break;
                }
                if out.iter().all(|o| distinct_poses(&o.pose, &m.pose, params)) {
                    out.push(*m);
                }
            }
            exhaustive
        }
    }

    /// Scenes for comparing searches: both room worlds, poses in either room, points from one
    /// scan or (shifted) two.
    fn scenes() -> Vec<(Vec<f32>, GridGeometry, Vec<[f32; 2]>, Vec<[f32; 2]>)> {
        let mut out = Vec::new();
        for boxed in [false, true] {
            let (d, g, free) = two_rooms(boxed);
            let map = DistanceMap {
                distances_m: &d,
                geometry: &g,
            };
            for truth in [
                Pose2::new(0.6, 0.8, 0.3),
                Pose2::new(3.5, 0.6, 0.2),
                Pose2::new(4.3, 1.1, -2.0),
                Pose2::new(1.0, 1.0, 1.0),
            ] {
                let mut points = scan_from(&map, &truth);
                // A second keyframe 0.3 m on, in the first one's frame.
                let on = truth.compose(&Pose2::new(0.3, 0.0, 0.5));
                let rel = truth.between(&on);
                for p in scan_from(&map, &on) {
                    let (x, y) = rel.transform_point(f64::from(p[0]), f64::from(p[1]));
                    points.push([x as f32, y as f32]);
                }
                out.push((d.clone(), g, free.clone(), points));
            }
        }
        out
    }

    /// Distances between cell centres to the nearest obstacle cell (brute force).
    fn centre_distances(g: &GridGeometry, obstacles: &[bool]) -> Vec<f32> {
        let walls: Vec<(f64, f64)> = (0..g.cell_count())
            .filter(|&i| obstacles[i])
            .map(|i| g.cell_center((i % g.width) as i64, (i / g.width) as i64))
            .collect();
        (0..g.cell_count())
            .map(|i| {
                let (x, y) = g.cell_center((i % g.width) as i64, (i / g.width) as i64);
                walls
                    .iter()
                    .map(|&(wx, wy)| ((wx - x).powi(2) + (wy - y).powi(2)).sqrt())
                    .fold(f64::INFINITY, f64::min) as f32
            })
            .collect()
    }

    #[test]
    fn a_tracked_check_decides_between_its_candidates_only() {
        let params = GlobalMatchParams::default();
        let mut matcher = GlobalMatcher::default();
        let mut scored = Vec::new();
        // Identical rooms: the twin in the other room explains the scan alike.
        let (d, g, _) = two_rooms(false);
        let map = DistanceMap {
            distances_m: &d,
            geometry: &g,
        };
        let truth = Pose2::new(3.5, 0.6, 0.2);
        let twin = Pose2::new(0.5, 0.6, 0.2);
        let points = scan_from(&map, &truth);
        // The candidates as odometry carried them: a few centimetres off.
        let carried = [Pose2::new(3.53, 0.58, 0.21), Pose2::new(0.48, 0.62, 0.19)];
        let verdict = tracked_evidence_check(
            &mut matcher,
            &map,
            &points,
            None,
            &truth,
            &carried,
            &params,
            &mut scored,
        );
        match verdict {
            Evidence::Several(poses) => {
                assert_eq!(poses.len(), 2, "{poses:?}");
                assert!(poses.iter().any(|p| !distinct_poses(p, &twin, &params)));
            }
            other => panic!("{other:?}"),
        }
        // A box in the truth's room: only the truth is left.
        let (d, g, _) = two_rooms(true);
        let map = DistanceMap {
            distances_m: &d,
            geometry: &g,
        };
        let points = scan_from(&map, &truth);
        let verdict = tracked_evidence_check(
            &mut matcher,
            &map,
            &points,
            None,
            &truth,
            &carried,
            &params,
            &mut scored,
        );
        assert_eq!(verdict, Evidence::Unique);
        // The filter believes the twin: the truth, a candidate, explains more.
        let verdict = tracked_evidence_check(
            &mut matcher,
            &map,
            &points,
            None,
            &twin,
            &carried,
            &params,
            &mut scored,
        );
        match verdict {
            Evidence::Elsewhere(poses) => {
                assert!(!distinct_poses(&poses[0], &truth, &params), "{poses:?}")
            }
            other => panic!("{other:?}"),
        }
        // A filter pose the earlier check ruled out cannot be the robot's.
        let ruled_out = Pose2::new(1.5, 1.5, -2.0);
        let verdict = tracked_evidence_check(
            &mut matcher,
            &map,
            &points,
            None,
            &ruled_out,
            &carried,
            &params,
            &mut scored,
        );
        assert_eq!(verdict, Evidence::Inconclusive);
    }

    #[test]
    fn a_tracked_check_scores_the_filter_from_its_candidate_not_its_mean() {
        // Identical rooms, both candidates carried alike: wherever the filter's mean sits
        // near its candidate, the twin is as good as it and the check stays undecided.
        let params = GlobalMatchParams {
            near_best_ratio: 0.93,
            ..GlobalMatchParams::default()
        };
        let mut matcher = GlobalMatcher::default();
        let mut scored = Vec::new();
        let (d, g, _) = two_rooms(false);
        let map = DistanceMap {
            distances_m: &d,
            geometry: &g,
        };
        let truth = Pose2::new(3.5, 0.6, 0.2);
        let points = scan_from(&map, &truth);
        let carried = [Pose2::new(3.52, 0.61, 0.2), Pose2::new(0.52, 0.61, 0.2)];
        for (dx, dy, dtheta) in [
            (0.0, 0.0, 0.0),
            (0.026, 0.0, 0.0),
            (-0.02, 0.02, 0.0),
            (0.0, -0.03, 0.03),
            (0.03, 0.03, -0.04),
        ] {
            let mean = Pose2::new(3.52 + dx, 0.61 + dy, 0.2 + dtheta);
            let verdict = tracked_evidence_check(
                &mut matcher,
                &map,
                &points,
                None,
                &mean,
                &carried,
                &params,
                &mut scored,
            );
            match &verdict {
                Evidence::Several(poses) => assert_eq!(poses.len(), 2, "{mean:?}: {poses:?}"),
                other => panic!("{mean:?}: {other:?}"),
            }
        }
    }

    #[test]
    fn the_newest_view_rules_a_twin_out_though_the_pooled_views_look_alike() {
        // slam.ron's margin.
        let params = GlobalMatchParams {
            near_best_ratio: 0.93,
            ..GlobalMatchParams::default()
        };
        let mut matcher = GlobalMatcher::default();
        let mut scored = Vec::new();
        // The true room holds a box; seven keyframes look away from it, the newest looks at
        // it from close by.
        let (d, g, _) = two_rooms(true);
        let map = DistanceMap {
            distances_m: &d,
            geometry: &g,
        };
        let truth = Pose2::new(3.5, 0.6, 0.2);
        let twin = Pose2::new(0.5, 0.6, 0.2);
        let near_box = Pose2::new(4.2, 1.2, 0.0);
        let rel = truth.between(&near_box);
        let mut points: Vec<[f32; 2]> = scan_from(&map, &near_box)
            .iter()
            .map(|p| {
                let (x, y) = rel.transform_point(f64::from(p[0]), f64::from(p[1]));
                [x as f32, y as f32]
            })
            .collect();
        let mut origins = vec![[rel.x_m as f32, rel.y_m as f32]; points.len()];
        let mut sizes = vec![points.len()];
        let away: Vec<[f32; 2]> = scan_from(&map, &truth)
            .into_iter()
            .filter(|p| {
                let (x, y) = truth.transform_point(f64::from(p[0]), f64::from(p[1]));
                !((3.9..4.5).contains(&x) && (1.3..1.9).contains(&y))
            })
            .collect();
        for _ in 0..7 {
            points.extend(&away);
            origins.extend(std::iter::repeat_n([0.0f32; 2], away.len()));
            sizes.push(away.len());
        }
        let obstacles: Vec<bool> = d.iter().map(|&m| m <= 0.0).collect();
        let no_clear = vec![0; sizes.len()];
        let pooled_space = FreeSpace {
            origins: &origins,
            obstacles: &obstacles,
            view_sizes: &[],
            clear_ends: &[],
            clear_origins: &[],
            clear_sizes: &[0],
        };
        let views = FreeSpace {
            view_sizes: &sizes,
            clear_sizes: &no_clear,
            ..pooled_space
        };
        let carried = [Pose2::new(3.52, 0.59, 0.21), Pose2::new(0.49, 0.61, 0.19)];
        let pooled = tracked_evidence_check(
            &mut matcher,
            &map,
            &points,
            None,
            &truth,
            &carried,
            &params,
            &mut scored,
        );
        match pooled {
            Evidence::Several(poses) => {
                assert!(poses.iter().any(|p| !distinct_poses(p, &twin, &params)))
            }
            other => panic!("pooled, the twin should still fit: {other:?}"),
        }
        let by_view = tracked_evidence_check(
            &mut matcher,
            &map,
            &points,
            Some(&views),
            &truth,
            &carried,
            &params,
            &mut scored,
        );
        assert_eq!(by_view, Evidence::Unique);
        // Believing the twin, the filter is told the truth is the one left.
        let from_twin = tracked_evidence_check(
            &mut matcher,
            &map,
            &points,
            Some(&views),
            &twin,
            &carried,
            &params,
            &mut scored,
        );
        match from_twin {
            Evidence::Elsewhere(poses) => {
                assert!(!distinct_poses(&poses[0], &truth, &params), "{poses:?}")
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn keeping_only_the_particles_near_a_pose_copies_them_over_the_rest() {
        let params = GlobalMatchParams::default();
        let near = [(1.0, 1.0, 0.1), (1.02, 0.99, 0.12)];
        let far = [(4.0, 1.0, 0.1), (1.0, 1.0, 2.0), (-3.0, 2.0, -1.0)];
        let poses: Vec<(f32, f32, f32)> = near.iter().chain(&far).copied().collect();
        let mut set = ParticleSet::from_poses(poses.iter().copied());
        let at = Pose2::new(1.01, 1.0, 0.1);
        assert_eq!(keep_only_near(&mut set, &at, &params), far.len());
        for i in 0..set.len() {
            let p = Pose2::new(
                f64::from(set.xs[i]),
                f64::from(set.ys[i]),
                f64::from(set.thetas[i]),
            );
            assert!(!distinct_poses(&p, &at, &params), "{p:?}");
        }
        // Nothing near: the set is left as it is.
        let nowhere = Pose2::new(-8.0, -8.0, 0.0);
        let mut set = ParticleSet::from_poses(poses.iter().copied());
        assert_eq!(keep_only_near(&mut set, &nowhere, &params), 0);
        assert_eq!(set.xs[2], 4.0);
    }

    #[test]
    fn a_beam_through_a_wall_explains_nothing() {
        // Two one-cell walls across a corridor, at x = 1 and x = 2.
        let g = GridGeometry::new(-0.5, -0.5, 60, 20, 0.05);
        let mut obstacles = vec![false; g.cell_count()];
        for iy in 0..g.height {
            for x in [1.0, 2.0] {
                let ix = ((x + 0.5) / 0.05) as usize;
                obstacles[g.index(ix, iy)] = true;
            }
        }
        let d = centre_distances(&g, &obstacles);
        let map = DistanceMap {
            distances_m: &d,
            geometry: &g,
        };
        let origins = [[0.0f32, 0.0]];
        let pose = Pose2::new(0.0, 0.1, 0.0);
        // A point on the far wall: a hit, but its beam crosses the near wall.
        let far = [[2.0f32, 0.0]];
        assert!(score_in_range(&map, &far, 0.1, &pose) > 0.9);
        assert_eq!(
            score_free(&map, &far, &origins, &obstacles, 0.1, &pose),
            0.0
        );
        // On the near wall: explained either way.
        let near = [[1.0f32, 0.0]];
        let hits = score_in_range(&map, &near, 0.1, &pose);
        assert!(hits > 0.9);
        assert_eq!(
            score_free(&map, &near, &origins, &obstacles, 0.1, &pose),
            hits
        );
    }

    #[test]
    fn the_beam_trace_steps_over_no_obstacle_cell() {
        // Random one-cell obstacles. A beam that passes within a quarter cell of an obstacle
        // cell's centre crosses that cell along at least 0.87 of a cell (the inscribed
        // circle's chord), more than the trace's shortest step: it must be found blocked
        // (when that stretch lies between the origin and the margin before the end).
        let res = 0.05f32;
        let g = GridGeometry::new(0.0, 0.0, 60, 60, f64::from(res));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut obstacles = vec![false; g.cell_count()];
        for _ in 0..40 {
            let i = rng.random_range(0..g.cell_count());
            obstacles[i] = true;
        }
        let d = centre_distances(&g, &obstacles);
        let map = DistanceMap {
            distances_m: &d,
            geometry: &g,
        };
        let centres: Vec<[f32; 2]> = (0..g.cell_count())
            .filter(|&i| obstacles[i])
            .map(|i| {
                let (x, y) = g.cell_center((i % g.width) as i64, (i / g.width) as i64);
                [x as f32, y as f32]
            })
            .collect();
        let margin = 0.1f32;
        let crosses = |o: [f32; 2], e: [f32; 2]| {
            let (dx, dy) = (e[0] - o[0], e[1] - o[1]);
            let length = dx.hypot(dy);
            let (ux, uy) = (dx / length, dy / length);
            centres.iter().any(|c| {
                let (cx, cy) = (c[0] - o[0], c[1] - o[1]);
                let along = cx * ux + cy * uy;
                let across = (cx * uy - cy * ux).abs();
                across <= res / 4.0 && along >= res / 2.0 && along <= length - margin - res / 2.0
            })
        };
        let (mut crossing, mut beams) = (0, 0);
        for _ in 0..3000 {
            let o = [rng.random_range(0.0..3.0f32), rng.random_range(0.0..3.0f32)];
            let e = [rng.random_range(0.0..3.0f32), rng.random_range(0.0..3.0f32)];
            if crosses(o, e) {
                crossing += 1;
                assert!(
                    !beam_clear(&map, &obstacles, o, e, margin),
                    "{o:?} -> {e:?}"
                );
            }
            beams += 1;
        }
        // The test means something: many beams cross an obstacle.
        assert!(crossing > beams / 20, "{crossing} of {beams}");
    }

    #[test]
    fn the_branch_and_bound_refines_what_the_full_sort_refines() {
        // The same poses, scores and verdict, bit for bit, as bounding every node and sorting
        // them: with the shipped ratio and others, and with a cost bound that is hit.
        let mut matcher = GlobalMatcher::default();
        let mut compared = 0;
        for (d, g, free, points) in scenes() {
            let map = DistanceMap {
                distances_m: &d,
                geometry: &g,
            };
            for (ratio, max_refined, stride) in
                [(0.97, 400, 8), (0.93, 400, 8), (0.8, 30, 3), (0.5, 2000, 1)]
            {
                let params = GlobalMatchParams {
                    near_best_ratio: ratio,
                    max_refined,
                    coarse_point_stride: stride,
                    ..GlobalMatchParams::default()
                };
                let (mut fast, mut slow) = (Vec::new(), Vec::new());
                let fast_exhaustive =
                    matcher.near_best_poses(&map, &free, &points, None, &params, &mut fast);
                let slow_exhaustive = ReferenceMatcher::default()
                    .near_best_poses(&map, &free, &points, &params, &mut slow);
                assert_eq!(fast, slow, "ratio {ratio}, max {max_refined}");
                assert_eq!(fast_exhaustive, slow_exhaustive);
                assert!(!fast.is_empty());
                compared += 1;
            }
        }
        assert_eq!(compared, 32);
    }

    #[test]
    fn pruning_finds_the_best_score_of_the_exhaustive_search_on_the_same_lattice() {
        // Exhaustive: every node of the lattice refined (no bound can stop it at ratio 0).
        for (d, g, free, points) in scenes() {
            let map = DistanceMap {
                distances_m: &d,
                geometry: &g,
            };
            let params = GlobalMatchParams::default();
            let all = GlobalMatchParams {
                near_best_ratio: 0.0,
                max_refined: usize::MAX,
                ..params
            };
            let (mut pruned, mut exhaustive) = (Vec::new(), Vec::new());
            assert!(GlobalMatcher::default().near_best_poses(
                &map,
                &free,
                &points,
                None,
                &params,
                &mut pruned
            ));
            assert!(GlobalMatcher::default().near_best_poses(
                &map,
                &free,
                &points,
                None,
                &all,
                &mut exhaustive
            ));
            assert_eq!(
                pruned[0].inlier_fraction, exhaustive[0].inlier_fraction,
                "{pruned:?}\n{exhaustive:?}"
            );
        }
    }

    #[test]
    fn pooling_takes_the_least_distance_over_the_window() {
        let (w, h) = (13, 7);
        let grid: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 101) as f32).collect();
        for window in [1, 2, 3, 5, 9, 21] {
            let mut pooled = grid.clone();
            pool_min(&mut pooled, &mut Vec::new(), w, h, window);
            for y in 0..h {
                for x in 0..w {
                    let naive = (y..(y + window).min(h))
                        .flat_map(|yy| (x..(x + window).min(w)).map(move |xx| (xx, yy)))
                        .map(|(xx, yy)| grid[yy * w + xx])
                        .fold(f32::INFINITY, f32::min);
                    assert_eq!(pooled[y * w + x], naive, "window {window} at ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn the_caches_follow_a_changed_map() {
        // A search on the box-less world, then on the boxed one with the same matcher: the
        // same answer as a fresh matcher's (the pooled grid was rebuilt).
        let (d0, g0, free0) = two_rooms(false);
        let (d1, g1, free1) = two_rooms(true);
        let truth = Pose2::new(3.5, 0.6, 0.2);
        let params = GlobalMatchParams::default();
        let mut matcher = GlobalMatcher::default();
        let mut out = Vec::new();
        let m0 = DistanceMap {
            distances_m: &d0,
            geometry: &g0,
        };
        matcher.near_best_poses(
            &m0,
            &free0,
            &scan_from(&m0, &truth),
            None,
            &params,
            &mut out,
        );
        assert!(out.len() >= 2);
        let m1 = DistanceMap {
            distances_m: &d1,
            geometry: &g1,
        };
        let points = scan_from(&m1, &truth);
        matcher.near_best_poses(&m1, &free1, &points, None, &params, &mut out);
        let mut fresh = Vec::new();
        GlobalMatcher::default().near_best_poses(&m1, &free1, &points, None, &params, &mut fresh);
        assert_eq!(out, fresh);
        assert_eq!(out.len(), 1);
    }

    #[test]
    fn reseeding_puts_a_share_of_the_particles_around_each_pose() {
        let mut set = ParticleSet::from_poses(vec![(0.0, 0.0, 0.0); 1000]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let poses = [Pose2::new(5.0, 5.0, 1.0), Pose2::new(-5.0, 5.0, -1.0)];
        reseed_around(&mut set, &poses, 0.4, 0.05, 0.05, &mut rng);
        let near = |p: &Pose2| {
            set.xs()
                .iter()
                .zip(set.ys())
                .filter(|(x, y)| (f64::from(**x) - p.x_m).hypot(f64::from(**y) - p.y_m) < 0.5)
                .count()
        };
        assert_eq!(near(&poses[0]), 200);
        assert_eq!(near(&poses[1]), 200);
        assert_eq!(near(&Pose2::new(0.0, 0.0, 0.0)), 600);
        let total: f64 = set.log_weights().iter().map(|w| w.exp()).sum();
        assert!((total - 1.0).abs() < 1e-9);
    }
}
