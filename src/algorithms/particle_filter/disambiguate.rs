//! Where to drive to tell ambiguous poses apart: a path in the robot frame, free for every
//! candidate on the map, to the point from which each candidate's predicted scan (ray casts
//! on the map from its corresponding pose) is least explained by the others, scored as the
//! evidence check scores keyframes (the graded inlier fraction on the distance grid). That
//! is what the check needs to see: a view where the candidates' scans merely differ by a few
//! centimetres a beam (a wall a little further away) tells them apart less than one where a
//! box or a door of one candidate falls on free space of the other.
//!
//! A path, not a straight move: in a maze every candidate stands in a corridor that looks
//! like the others' for a cell or two, and the view that differs is round a corner. The
//! search is a Dijkstra over a robot-frame grid whose cells are free for every candidate at
//! once (the robot knows only the candidates, so a path free for each of them is free where
//! it truly is, if it is at one); its end points are scored, and the path to the chosen one is
//! pulled straight between corners.

use super::global_match::{DistanceMap, GlobalMatchParams, inlier_fraction};
use crate::algorithms::raycast::cast_ray;
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Longest path searched, m (at the moves' 0.2 m/s, 15 s of driving).
pub const MAX_PATH_M: f64 = 3.0;
/// Cell of the robot-frame search grid, m.
const CELL_M: f64 = 0.05;
/// End points are scored nearest first, each at least this many cells from those scored
/// before (0.15 m; a lattice would miss a corridor one free cell wide between its nodes).
const END_SPACING_CELLS: i64 = 3;
/// Beams of each predicted scan (as many as a keyframe keeps of a 360-beam scan).
const PREDICTED_BEAMS: usize = 90;
/// The chosen end point is the nearest (by path) whose view tells at least this share of what
/// the best view tells apart: nearly as telling, and no longer drive than needed.
const NEAR_BEST_VIEW: f64 = 0.8;
/// Within this distance of the start the path may keep as little clearance as the robot has
/// where it stands (it may start closer to a wall than the moves keep), m.
const START_ESCAPE_M: f64 = 0.3;
/// A candidate pair counts as told apart at a view where one's predicted scan leaves this many
/// times the evidence check's margin (`1 - near_best_ratio`) unexplained at the other's pose:
/// the check pools the view with older keyframes, which may still look alike.
const SEPARATION_MARGINS: f64 = 3.0;

/// A path in the robot frame to a view that tells the candidates apart.
#[derive(Clone, Debug, PartialEq)]
pub struct DisambiguatingPath {
    /// Corners and end, robot frame (the start, the origin, excluded), m; empty when the
    /// robot already stands at the most telling view.
    pub waypoints: Vec<[f64; 2]>,
    /// Length along the waypoints, m.
    pub length_m: f64,
    /// Share of the ordered candidate pairs the view at the end tells apart (see
    /// [`told_apart_share`]), in [0, 1].
    pub told_apart_share: f64,
}

/// The robot-frame search grid: cells of [`CELL_M`] about the origin, out to
/// [`MAX_PATH_M`], each free or not for every candidate (worked out when first asked).
struct FrameGrid<'a> {
    map: &'a OccupancyGrid,
    distances: &'a DistanceMap<'a>,
    candidates: &'a [Pose2],
    clearance_m: f64,
    /// Clearance each candidate has at the origin, m.
    start_clearance_m: Vec<f64>,
    half: i64,
    /// 0 not yet known, 1 free, 2 blocked.
    state: Vec<u8>,
}

impl<'a> FrameGrid<'a> {
    fn new(
        map: &'a OccupancyGrid,
        distances: &'a DistanceMap<'a>,
        candidates: &'a [Pose2],
        clearance_m: f64,
    ) -> Self {
        let half = (MAX_PATH_M / CELL_M).ceil() as i64;
        let side = (2 * half + 1) as usize;
        let start_clearance_m = candidates
            .iter()
            .map(|p| f64::from(distances.distance_at(p.x_m as f32, p.y_m as f32)))
            .collect();
        Self {
            map,
            distances,
            candidates,
            clearance_m,
            start_clearance_m,
            half,
            state: vec![0; side * side],
        }
    }

    fn index(&self, ix: i64, iy: i64) -> Option<usize> {
        let side = 2 * self.half + 1;
        let (x, y) = (ix + self.half, iy + self.half);
        (x >= 0 && y >= 0 && x < side && y < side).then(|| (y * side + x) as usize)
    }

    /// Whether the robot-frame point is free, with the clearance, for every candidate.
    fn point_free(&self, x: f64, y: f64) -> bool {
        let near_start = x.hypot(y) <= START_ESCAPE_M;
        self.candidates
            .iter()
            .zip(&self.start_clearance_m)
            .all(|(p, &start)| {
                let (mx, my) = p.transform_point(x, y);
                let cell_free = self
                    .map
                    .geometry()
                    .cell_of(mx, my)
                    .is_some_and(|(ix, iy)| self.map.get(ix, iy) < 0);
                let needed = if near_start {
                    self.clearance_m.min(start - 0.01)
                } else {
                    self.clearance_m
                };
                cell_free && f64::from(self.distances.distance_at(mx as f32, my as f32)) >= needed
            })
    }

    fn free(&mut self, ix: i64, iy: i64) -> bool {
        let Some(i) = self.index(ix, iy) else {
            return false;
        };
        if self.state[i] == 0 {
            let free =
                (ix, iy) == (0, 0) || self.point_free(ix as f64 * CELL_M, iy as f64 * CELL_M);
            self.state[i] = if free { 1 } else { 2 };
        }
        self.state[i] == 1
    }

    /// Whether the straight segment between two cells stays on free cells (sampled at half
    /// a cell).
    fn segment_free(&mut self, a: (i64, i64), b: (i64, i64)) -> bool {
        let (dx, dy) = ((b.0 - a.0) as f64, (b.1 - a.1) as f64);
        let steps = (2.0 * dx.hypot(dy)).ceil().max(1.0) as i64;
        (0..=steps).all(|k| {
            let t = k as f64 / steps as f64;
            let (x, y) = (a.0 as f64 + t * dx, a.1 as f64 + t * dy);
            self.free(x.round() as i64, y.round() as i64)
        })
    }
}

/// How well the view at `ends` tells the candidates apart: over the ordered pairs (i, j), the
/// share `u` of candidate i's predicted scan from `ends[i]` that `ends[j]` leaves unexplained
/// (1 - graded inlier fraction), as a share of what tells them apart
/// ([`SEPARATION_MARGINS`] times the check's margin), at most 1 a pair, averaged. Saturated,
/// so that a few pairs very unlike each other cannot outweigh the twins that remain alike:
/// the check must rule out each twin of the true pose. `scans` is scratch.
fn told_apart_share(
    map: &OccupancyGrid,
    distances: &DistanceMap,
    ends: &[Pose2],
    params: &GlobalMatchParams,
    scans: &mut [Vec<[f32; 2]>],
) -> f64 {
    // Each candidate's predicted scan: its returns in the end pose's frame (no return within
    // the range is no point, as in a keyframe).
    for (end, scan) in ends.iter().zip(scans.iter_mut()) {
        scan.clear();
        for j in 0..PREDICTED_BEAMS {
            let a = j as f64 * std::f64::consts::TAU / PREDICTED_BEAMS as f64;
            if let Some(r) = cast_ray(
                map,
                end.x_m,
                end.y_m,
                end.theta_rad + a,
                params.max_point_range_m,
            ) {
                scan.push([(r * a.cos()) as f32, (r * a.sin()) as f32]);
            }
        }
    }
    let separated = SEPARATION_MARGINS * (1.0 - params.near_best_ratio).max(1e-3);
    let (mut sum, mut pairs) = (0.0, 0usize);
    for (i, scan) in scans.iter().enumerate() {
        for (j, other) in ends.iter().enumerate() {
            if i != j {
                let u = 1.0 - inlier_fraction(distances, scan, params, other);
                sum += (u / separated).min(1.0);
                pairs += 1;
            }
        }
    }
    sum / pairs.max(1) as f64
}

/// The path (see the module) to the end point, between `min_length_m` and [`MAX_PATH_M`] of
/// path, whose view tells most candidate pairs apart ([`told_apart_share`]), or the nearest
/// one nearly as telling ([`NEAR_BEST_VIEW`]). Its cells are free (map log-odds below 0) and
/// at least `clearance_m` from every obstacle (`distances`) for each of the first `tracked`
/// candidates (at least one; those the filter still tracks: in a maze a dozen poses fit, and
/// no path is free for all of them, so the others rely on the collision guard), near the
/// start as much as the robot has there, and its view must tell at least one pair apart.
/// `params` as the evidence check's: its inlier distance, margin and point range. `None` with
/// fewer than two candidates or no such view within reach (exact twins: nothing to drive to).
pub fn choose_disambiguating_path(
    map: &OccupancyGrid,
    distances: &DistanceMap,
    candidates: &[Pose2],
    tracked: usize,
    clearance_m: f64,
    min_length_m: f64,
    params: &GlobalMatchParams,
) -> Option<DisambiguatingPath> {
    if candidates.len() < 2 {
        return None;
    }
    let tracked = tracked.clamp(1, candidates.len());
    let mut grid = FrameGrid::new(map, distances, &candidates[..tracked], clearance_m);
    // Dijkstra from the origin in tenths of a cell (10 a side, 14 a diagonal).
    let max_cost = (MAX_PATH_M / CELL_M * 10.0) as u32;
    let side = (2 * grid.half + 1) as usize;
    let mut cost = vec![u32::MAX; side * side];
    let mut parent = vec![usize::MAX; side * side];
    let origin = grid.index(0, 0)?;
    cost[origin] = 0;
    let mut heap = BinaryHeap::new();
    heap.push(Reverse((0u32, 0i64, 0i64)));
    let mut settled: Vec<(u32, i64, i64)> = Vec::new();
    while let Some(Reverse((c, ix, iy))) = heap.pop() {
        let Some(i) = grid.index(ix, iy) else {
            continue;
        };
        if c > cost[i] {
            continue;
        }
        settled.push((c, ix, iy));
        for (dx, dy, step) in [
            (1, 0, 10),
            (-1, 0, 10),
            (0, 1, 10),
            (0, -1, 10),
            (1, 1, 14),
            (1, -1, 14),
            (-1, 1, 14),
            (-1, -1, 14),
        ] {
            let (nx, ny) = (ix + dx, iy + dy);
            let nc = c + step;
            if nc > max_cost || !grid.free(nx, ny) {
                continue;
            }
            let Some(n) = grid.index(nx, ny) else {
                continue;
            };
            if nc < cost[n] {
                cost[n] = nc;
                parent[n] = i;
                heap.push(Reverse((nc, nx, ny)));
            }
        }
    }
    // Score the end points nearest first (the settling order), spaced out.
    let mut scans: Vec<Vec<[f32; 2]>> = vec![Vec::with_capacity(PREDICTED_BEAMS); candidates.len()];
    let mut views: Vec<(u32, i64, i64, f64)> = Vec::new();
    let mut covered = vec![false; side * side];
    let min_cost = (min_length_m / CELL_M * 10.0).max(0.0) as u32;
    for &(c, ix, iy) in &settled {
        if c < min_cost || grid.index(ix, iy).is_none_or(|i| covered[i]) {
            continue;
        }
        let r = END_SPACING_CELLS - 1;
        for dy in -r..=r {
            for dx in -r..=r {
                if let Some(i) = grid.index(ix + dx, iy + dy) {
                    covered[i] = true;
                }
            }
        }
        let (x, y) = (ix as f64 * CELL_M, iy as f64 * CELL_M);
        let ends: Vec<Pose2> = candidates
            .iter()
            .map(|p| p.compose(&Pose2::new(x, y, 0.0)))
            .collect();
        views.push((
            c,
            ix,
            iy,
            told_apart_share(map, distances, &ends, params, &mut scans),
        ));
    }
    let best = views.iter().map(|v| v.3).fold(0.0, f64::max);
    // A view that tells no pair apart is not worth the drive.
    let pairs = (candidates.len() * (candidates.len() - 1)) as f64;
    let wanted = (NEAR_BEST_VIEW * best).max(1.0 / pairs - 1e-9);
    let &(_, ex, ey, share) = views.iter().find(|v| v.3 >= wanted)?;
    // The cells back to the origin, then pulled straight: from each corner, the farthest
    // later cell in a free straight line.
    let mut cells = vec![(ex, ey)];
    let mut i = grid.index(ex, ey)?;
    while parent[i] != usize::MAX {
        i = parent[i];
        let (x, y) = (i % side, i / side);
        cells.push((x as i64 - grid.half, y as i64 - grid.half));
    }
    cells.reverse();
    let mut waypoints = Vec::new();
    let mut length_m = 0.0;
    let mut at = 0usize;
    while at + 1 < cells.len() {
        let mut next = at + 1;
        for k in (at + 2..cells.len()).rev() {
            if grid.segment_free(cells[at], cells[k]) {
                next = k;
                break;
            }
        }
        let (a, b) = (cells[at], cells[next]);
        length_m += ((b.0 - a.0) as f64).hypot((b.1 - a.1) as f64) * CELL_M;
        waypoints.push([b.0 as f64 * CELL_M, b.1 as f64 * CELL_M]);
        at = next;
    }
    Some(DisambiguatingPath {
        waypoints,
        length_m,
        told_apart_share: share,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::test_worlds::identical_rooms;

    fn distances_of(map: &OccupancyGrid) -> Vec<f32> {
        let g = *map.geometry();
        let walls: Vec<(f64, f64)> = (0..g.height as i64)
            .flat_map(|y| (0..g.width as i64).map(move |x| (x, y)))
            .filter(|&(x, y)| map.get(x, y) > 0)
            .map(|(x, y)| g.cell_center(x, y))
            .collect();
        (0..g.height as i64)
            .flat_map(|y| (0..g.width as i64).map(move |x| (x, y)))
            .map(|(x, y)| {
                let (cx, cy) = g.cell_center(x, y);
                // From the wall cell's face, as the likelihood field measures: a ray's end on
                // a cell boundary scores alike on either side.
                let centres = walls
                    .iter()
                    .filter(|w| (w.0 - cx).abs() < 0.5 && (w.1 - cy).abs() < 0.5)
                    .map(|w| ((w.0 - cx).powi(2) + (w.1 - cy).powi(2)).sqrt() as f32)
                    .fold(0.5f32, f32::min);
                (centres - 0.5 * g.resolution_m as f32).max(0.0)
            })
            .collect()
    }

    /// Whether every point of the path (sampled every 2 cm from the origin) is on a free cell
    /// at least `clearance_m` from the walls, from each of `candidates`, beyond the start's
    /// escape radius.
    fn path_is_clear(
        path: &DisambiguatingPath,
        map: &OccupancyGrid,
        distances: &DistanceMap,
        candidates: &[Pose2],
        clearance_m: f64,
    ) -> bool {
        let mut from = [0.0, 0.0];
        path.waypoints.iter().all(|&to| {
            let n = ((to[0] - from[0]).hypot(to[1] - from[1]) / 0.02).ceil() as usize;
            let ok = (0..=n).all(|k| {
                let t = k as f64 / n.max(1) as f64;
                let (x, y) = (
                    from[0] + t * (to[0] - from[0]),
                    from[1] + t * (to[1] - from[1]),
                );
                x.hypot(y) <= START_ESCAPE_M
                    || candidates.iter().all(|p| {
                        let (mx, my) = p.transform_point(x, y);
                        let free = map
                            .geometry()
                            .cell_of(mx, my)
                            .is_some_and(|(ix, iy)| map.get(ix, iy) < 0);
                        free && f64::from(distances.distance_at(mx as f32, my as f32))
                            >= clearance_m - 0.03
                    })
            });
            from = to;
            ok
        })
    }

    /// Two L-shaped corridors 0.4 m wide (walls everywhere else), alike from their dead ends
    /// to well past the corner; only the first opens into a room at the top of its second
    /// leg, out of sight from the first leg.
    fn two_bent_corridors() -> OccupancyGrid {
        let g = crate::map::GridGeometry::new(-3.0, -2.0, 120, 80, 0.05);
        let mut map = OccupancyGrid::new(g.origin_x_m, g.origin_y_m, g.width, g.height, 0.05);
        let free_rects: [((f64, f64), (f64, f64)); 5] = [
            ((-2.2, -1.7), (-0.8, -1.3)),
            ((-1.2, -1.7), (-0.8, 0.7)),
            ((-0.8, 0.1), (0.1, 1.2)),
            ((0.8, -1.7), (2.2, -1.3)),
            ((1.8, -1.7), (2.2, 0.7)),
        ];
        for iy in 0..g.height as i64 {
            for ix in 0..g.width as i64 {
                let (x, y) = g.cell_center(ix, iy);
                let free = free_rects
                    .iter()
                    .any(|&((x0, y0), (x1, y1))| x > x0 && x < x1 && y > y0 && y < y1);
                map.set(ix, iy, if free { -127 } else { 127 });
            }
        }
        map
    }

    #[test]
    fn in_bent_corridors_the_path_turns_the_corner_to_the_view_that_differs() {
        let map = two_bent_corridors();
        let d = distances_of(&map);
        let distances = DistanceMap {
            distances_m: &d,
            geometry: map.geometry(),
        };
        let params = <crate::config::SlamConfig as crate::config::ConfigFile>::embedded()
            .expect("embedded slam.ron")
            .localization
            .global_match;
        // At each dead end, facing along the first leg (+x).
        let candidates = [Pose2::new(-2.0, -1.5, 0.0), Pose2::new(1.0, -1.5, 0.0)];
        let path = choose_disambiguating_path(&map, &distances, &candidates, 2, 0.15, 0.0, &params)
            .expect("a path");
        // At least one way round (a candidate's scan against the other's pose) in full.
        assert!(path.told_apart_share >= 0.5, "{path:?}");
        // Round the corner (1 m ahead) and up the second leg (+y in the robot frame).
        assert!(path.waypoints.len() >= 2, "{path:?}");
        let end = path.waypoints[path.waypoints.len() - 1];
        assert!(end[0] > 0.8 && end[1] > 0.5, "{path:?}");
        assert!(path.length_m <= MAX_PATH_M + 1e-9, "{path:?}");
        assert!(
            path_is_clear(&path, &map, &distances, &candidates, 0.15),
            "{path:?}"
        );
        // Nothing in reach tells them apart on the first leg alone: from its start (the
        // dead ends) every straight look is alike, and that is where a straight move ends.
        let first_leg_views = [0.0, 0.3, 0.6, 0.9].map(|x| {
            let ends = candidates.map(|p| p.compose(&Pose2::new(x, 0.0, 0.0)));
            let mut scans = vec![Vec::new(); 2];
            told_apart_share(&map, &distances, &ends, &params, &mut scans)
        });
        assert!(
            first_leg_views.iter().all(|&u| u < 0.5),
            "{first_leg_views:?}"
        );
    }

    #[test]
    fn the_path_is_free_for_both_candidates_and_tells_them_apart() {
        let map = identical_rooms();
        let d = distances_of(&map);
        let distances = DistanceMap {
            distances_m: &d,
            geometry: map.geometry(),
        };
        // The two box-less middle rooms, a half turn apart.
        let a = Pose2::new(0.3, -1.2, 0.0);
        let b = Pose2::new(-0.3, 1.2, std::f64::consts::PI);
        // The shipped check (slam.ron): a view must leave 7 % of a twin's scan unexplained.
        let params = <crate::config::SlamConfig as crate::config::ConfigFile>::embedded()
            .expect("embedded slam.ron")
            .localization
            .global_match;
        let path = choose_disambiguating_path(&map, &distances, &[a, b], 2, 0.2, 0.0, &params)
            .expect("a path");
        assert!(path.told_apart_share >= 0.5, "{path:?}");
        assert!(!path.waypoints.is_empty(), "{path:?}");
        assert!(
            path_is_clear(&path, &map, &distances, &[a, b], 0.2),
            "{path:?}"
        );
        // Exact twins (the mirror hall, a half turn about its centre): no view tells them
        // apart, so nothing is worth driving to.
        let hall = crate::map::test_worlds::mirror_hall();
        let d = distances_of(&hall);
        let hall_distances = DistanceMap {
            distances_m: &d,
            geometry: hall.geometry(),
        };
        let p = Pose2::new(-1.0, 0.8, 0.3);
        let twin = Pose2::new(1.0, -0.8, 0.3 + std::f64::consts::PI);
        assert_eq!(
            choose_disambiguating_path(&hall, &hall_distances, &[p, twin], 2, 0.2, 0.0, &params),
            None
        );
        // One candidate: nothing to tell apart.
        assert!(choose_disambiguating_path(&map, &distances, &[a], 1, 0.2, 0.0, &params).is_none());
    }
}
