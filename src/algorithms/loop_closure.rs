//! Loop closure for graph SLAM (issue 21): which older keyframes a new one may close a loop
//! with, the match of its scan against a local submap of each, the verification, and the back
//! end's whole job (match, optimise, rebuild the map) on owned, plain data.
//!
//! After Karto / slam_toolbox (`Mapper.cpp`: candidates are older scans near the current pose
//! but off the recent chain; a coarse correlative match against their chain, accepted on its
//! response and on a small match covariance, i.e. a unique peak) and Cartographer
//! (`constraint_builder_2d.cc`: a windowed branch-and-bound correlative search against a
//! submap, accepted above `min_score`). The search is the whole-map matcher of the evidence
//! check (`particle_filter::global_match`, with its min-pooled grids), given only the
//! positions of the window as its "free cells".
//!
//! Rules, all in [`LoopClosureParams`]:
//! - **Candidates:** older nodes at least `min_travel_m` of path behind the new one, whose
//!   graph pose lies within the search window of the new node's: radius
//!   `window_xy_base_m + window_xy_per_m * d`, heading `window_theta_base_rad +
//!   window_theta_per_m * d` (each capped), `d` the path travelled between the two. The window
//!   grows with the odometry chain's uncertainty, which grows with the path.
//! - **Submap:** every old node (off the recent chain) within the window plus
//!   `submap_radius_m` of the new node's pose, in the frame of the nearest (the candidate),
//!   placed by the graph's poses, their scan endpoints marked on a fine grid; its distance
//!   transform is what the scan is scored on. It covers the whole window, so that an aliased
//!   place cannot win where the true one was seen but left out.
//! - **Verification:** the best pose in the window scores at least `min_score` (graded inlier
//!   fraction, beams through the submap's free space), no distinct pose in the window scores
//!   `ambiguity_ratio` of it (a unique peak), and it lies within the window around the chain's
//!   prediction (consistent with the odometry chain); and it must disagree with that prediction
//!   by `min_disagreement_sigmas` of its own noise (a closure that merely confirms the chain
//!   adds only the matcher's noise). After the optimisation, a closure that
//!   the robust loss turned down (weight under 0.5) is dropped and the graph optimised again.

use super::mapping::{BeamDirections, BeamPoses, MappingParams, integrate_scan};
use super::particle_filter::{
    DistanceMap, FreeSpace, GlobalMatchParams, GlobalMatcher, PoseMatch, refine, score_free,
};
use super::pose_graph::{Edge, EdgeKind, Mat3, OptimiseParams, PoseGraph, edge_residual, optimise};
use crate::algorithms::distance_transform::DistanceTransform;
use crate::config::LidarMount;
use crate::geometry::{Pose2, wrap_angle};
use crate::map::{Grid, GridGeometry, OccupancyGrid};
use std::sync::Arc;

/// Loop-closure search and verification settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoopClosureParams {
    /// Nodes less than this much path behind the new one are its recent chain, never a loop, m.
    pub min_travel_m: f64,
    /// Search radius at zero path, m ...
    pub window_xy_base_m: f64,
    /// ... plus this per metre of path between the two nodes ...
    pub window_xy_per_m: f64,
    /// ... at most this, m.
    pub window_xy_max_m: f64,
    /// Heading window at zero path, rad ...
    pub window_theta_base_rad: f64,
    /// ... plus this per metre of path ...
    pub window_theta_per_m: f64,
    /// ... at most this, rad.
    pub window_theta_max_rad: f64,
    /// Candidates matched per new node, nearest first.
    pub max_candidates: usize,
    /// Candidates picked for one node are at least this much path apart (one per stretch of
    /// the old chain), m.
    pub candidate_spacing_m: f64,
    /// A submap holds every old node within the search window plus this of the new node, m
    /// (about what the lidar sees around it).
    pub submap_radius_m: f64,
    /// ... the nearest this many.
    pub submap_max_nodes: usize,
    /// Cell size of the submap's distance grid, m.
    pub submap_resolution_m: f64,
    /// Least graded inlier fraction of an accepted match.
    pub min_score: f64,
    /// A match is ambiguous when another pose (by `matcher.distinct_*`) scores this share of
    /// the best.
    pub ambiguity_ratio: f64,
    /// The correlative search (its `near_best_ratio` is replaced by `ambiguity_ratio`).
    pub matcher: GlobalMatchParams,
    /// Standard deviation of a closure's position, m (a stated constant: the matcher's
    /// resolution after the polish, with margin).
    pub closure_std_xy_m: f64,
    /// Standard deviation of a closure's heading, rad.
    pub closure_std_theta_rad: f64,
    /// A verified closure enters the graph only if it disagrees with the chain's prediction
    /// by at least this many of its own standard deviations (Mahalanobis).
    pub min_disagreement_sigmas: f64,
}

impl Default for LoopClosureParams {
    fn default() -> Self {
        Self {
            min_travel_m: 8.0,
            window_xy_base_m: 0.3,
            window_xy_per_m: 0.05,
            window_xy_max_m: 4.0,
            window_theta_base_rad: 0.2,
            window_theta_per_m: 0.01,
            window_theta_max_rad: std::f64::consts::PI,
            // One submap covers the whole window: the nearest old node is its frame.
            max_candidates: 1,
            candidate_spacing_m: 3.0,
            submap_radius_m: 3.0,
            submap_max_nodes: 80,
            submap_resolution_m: 0.025,
            // Measured on generated mazes (tuning seeds 1-3): true closures scored 0.9 or more,
            // an aliased one 0.75; in rooms true ones 0.73-0.97.
            min_score: 0.8,
            ambiguity_ratio: 0.9,
            matcher: GlobalMatchParams {
                inlier_distance_m: 0.1,
                coarse_xy_step_m: 0.1,
                coarse_headings: 120,
                coarse_point_stride: 4,
                fine_steps: 4,
                max_refined: 2000,
                near_best_ratio: 0.9,
                distinct_xy_m: 0.3,
                distinct_theta_rad: 10f64.to_radians(),
                max_point_range_m: 8.0,
                free_space: true,
            },
            closure_std_xy_m: 0.03,
            // Closures' headings on maze tours disagreed with a front end good to 0.2 deg by
            // up to 3 deg (short walls): 1.7 deg.
            closure_std_theta_rad: 0.03,
            // A front end good to half a centimetre and 0.2 deg (the simulator's SLAM) gains
            // nothing from a closure measured to a few millimetres and half a degree, and each
            // one turns the map downstream by its heading error (maze seed 1: 0.55 -> 1.3 cm).
            min_disagreement_sigmas: 3.0,
        }
    }
}

impl LoopClosureParams {
    /// The search window (radius m, half-width rad) after `path_m` of path.
    pub fn window(&self, path_m: f64) -> (f64, f64) {
        let d = path_m.max(0.0);
        (
            (self.window_xy_base_m + self.window_xy_per_m * d).min(self.window_xy_max_m),
            (self.window_theta_base_rad + self.window_theta_per_m * d)
                .min(self.window_theta_max_rad),
        )
    }

    /// The information matrix of an accepted closure.
    pub fn closure_information(&self) -> Mat3 {
        diagonal_information(self.closure_std_xy_m, self.closure_std_theta_rad)
    }
}

/// The information matrix of independent errors with these standard deviations.
pub fn diagonal_information(std_xy_m: f64, std_theta_rad: f64) -> Mat3 {
    let ixy = 1.0 / (std_xy_m * std_xy_m).max(1e-12);
    let ith = 1.0 / (std_theta_rad * std_theta_rad).max(1e-12);
    [[ixy, 0.0, 0.0], [0.0, ixy, 0.0], [0.0, 0.0, ith]]
}

/// One scan kept by the graph: beams referred to the robot's pose at the scan (deskewed),
/// angles in the robot frame, ranges from the lidar's origin (0.0: no return).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct KeptScan {
    /// Range of each beam, m.
    pub ranges_m: Vec<f32>,
    /// Direction of each beam, robot frame, rad.
    pub angles_rad: Vec<f32>,
}

impl KeptScan {
    /// The returns' endpoints in the robot frame (finite, within `max_range_m`), every
    /// `stride`-th beam.
    pub fn endpoints(&self, mount: &LidarMount, max_range_m: f64, stride: usize) -> Vec<[f32; 2]> {
        let (mx, my) = (mount.x_m as f32, mount.y_m as f32);
        self.ranges_m
            .iter()
            .zip(&self.angles_rad)
            .step_by(stride.max(1))
            .filter(|(r, a)| {
                r.is_finite() && **r > 0.0 && f64::from(**r) <= max_range_m && a.is_finite()
            })
            .map(|(&r, &a)| {
                let (s, c) = a.sin_cos();
                [mx + r * c, my + r * s]
            })
            .collect()
    }
}

/// Beams of a scan referred to the robot's pose at `scan_pose` (the odometry at the scan's
/// reference beam), each endpoint seen from `beam_poses[i]` (the odometry at beam i's own
/// time): ranges and robot-frame angles from the lidar's origin. No-return and bad beams are
/// kept unchanged.
pub fn deskew_scan(
    ranges_m: &[f32],
    angles_rad: &[f32],
    beam_poses: &[Pose2],
    scan_pose: &Pose2,
    mount: &LidarMount,
) -> KeptScan {
    let mut out = KeptScan::default();
    super::deskew::deskew_beams_into(
        ranges_m,
        angles_rad,
        beam_poses,
        scan_pose,
        mount,
        &mut out.ranges_m,
        &mut out.angles_rad,
    );
    out
}

/// The older nodes a new node `new` may close a loop with, nearest first: at least
/// `min_travel_m` of path behind it (`travelled_m` is each node's path from the start), within
/// the window its path allows of `poses[new]`, at most `max_candidates`, each at least
/// `candidate_spacing_m` of path from those picked before it.
pub fn loop_candidates(
    poses: &[Pose2],
    travelled_m: &[f64],
    new: usize,
    params: &LoopClosureParams,
) -> Vec<usize> {
    let (Some(now), Some(&here)) = (poses.get(new), travelled_m.get(new)) else {
        return Vec::new();
    };
    let mut near: Vec<(f64, usize)> = (0..new.min(travelled_m.len()))
        .filter_map(|i| {
            let path = here - travelled_m[i];
            if path < params.min_travel_m {
                return None;
            }
            let (radius, _) = params.window(path);
            let d = poses[i].distance_to(now);
            (d <= radius).then_some((d, i))
        })
        .collect();
    near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut picked: Vec<usize> = Vec::new();
    for (_, i) in near {
        if picked.len() >= params.max_candidates {
            break;
        }
        let apart = picked
            .iter()
            .all(|&p| (travelled_m[p] - travelled_m[i]).abs() >= params.candidate_spacing_m);
        if apart {
            picked.push(i);
        }
    }
    picked
}

/// A submap: scan endpoints of a stretch of old keyframes in the frame of its centre node,
/// as an obstacle mask and its distance grid.
#[derive(Clone, Debug)]
pub struct Submap {
    /// The centre node (the frame).
    pub centre: usize,
    /// Metres to the nearest endpoint cell (capped).
    pub distances: Grid<f32>,
    /// Cells holding an endpoint.
    pub obstacles: Grid<bool>,
    /// Endpoints marked.
    pub points: usize,
}

impl Submap {
    /// The submap of node `centre`: the endpoints (`node_points`, robot frame) of `members`
    /// placed by `poses` relative to `poses[centre]`, on a grid of `resolution_m` covering them
    /// and `margin_m` around. None without any endpoint.
    pub fn build(
        centre: usize,
        members: &[usize],
        poses: &[Pose2],
        node_points: &[Arc<Vec<[f32; 2]>>],
        resolution_m: f64,
        margin_m: f64,
        cap_m: f32,
    ) -> Option<Self> {
        let origin = poses.get(centre)?;
        let mut placed: Vec<[f64; 2]> = Vec::new();
        for &m in members {
            let (Some(pose), Some(points)) = (poses.get(m), node_points.get(m)) else {
                continue;
            };
            let relative = origin.between(pose);
            placed.extend(points.iter().map(|p| {
                let (x, y) = relative.transform_point(f64::from(p[0]), f64::from(p[1]));
                [x, y]
            }));
        }
        placed.retain(|p| p[0].is_finite() && p[1].is_finite());
        if placed.is_empty() || resolution_m.is_nan() || resolution_m <= 0.0 {
            return None;
        }
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &placed {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let width = ((hi[0] - lo[0] + 2.0 * margin_m) / resolution_m).ceil() as usize + 1;
        let height = ((hi[1] - lo[1] + 2.0 * margin_m) / resolution_m).ceil() as usize + 1;
        let geometry = GridGeometry::new(
            lo[0] - margin_m,
            lo[1] - margin_m,
            width,
            height,
            resolution_m,
        );
        let mut obstacles = Grid::filled(geometry, false);
        for p in &placed {
            if let Some((x, y)) = geometry.cell_of(p[0], p[1]) {
                obstacles.set(x, y, true);
            }
        }
        let mut distances = Grid::filled(geometry, cap_m);
        DistanceTransform::new().compute_clamped(&obstacles, |&o| o, cap_m, &mut distances);
        Some(Self {
            centre,
            distances,
            obstacles,
            points: placed.len(),
        })
    }
}

/// Why a candidate was not accepted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Rejection {
    /// No scan points or no submap to match.
    Nothing,
    /// The best pose in the window scores below `min_score`.
    LowScore(f64),
    /// Another pose, this many metres from the best, scores nearly as well.
    Ambiguous(f64),
    /// The best pose lies outside the window around the chain's prediction.
    InconsistentWithChain,
    /// Verified, but it agrees with the chain within `min_disagreement_sigmas` of its own
    /// noise: it confirms the front end and would only add the matcher's noise.
    AgreesWithChain,
}

/// A verified match: the new node's pose in the submap's (centre node's) frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VerifiedMatch {
    /// Pose of the new node relative to the submap's centre node.
    pub relative: Pose2,
    /// Its graded inlier fraction.
    pub score: f64,
}

/// Match `points` (the new node's endpoints, robot frame; beams from `lidar_origin`) against
/// `submap` within the window (`window_xy_m`, `window_theta_rad`) around `predicted` (the
/// chain's pose of the new node in the submap's frame), then verify (see the module).
#[allow(clippy::too_many_arguments)]
pub fn match_and_verify(
    matcher: &mut GlobalMatcher,
    submap: &Submap,
    points: &[[f32; 2]],
    lidar_origin: [f32; 2],
    predicted: &Pose2,
    window_xy_m: f64,
    window_theta_rad: f64,
    params: &LoopClosureParams,
) -> Result<VerifiedMatch, Rejection> {
    if points.is_empty() {
        return Err(Rejection::Nothing);
    }
    let mut search = params.matcher;
    search.near_best_ratio = params.ambiguity_ratio;
    let step = search.coarse_xy_step_m.max(0.01);
    // The window's positions, one per coarse lattice cell (the matcher keys cells by floor).
    let cells = (window_xy_m / step).ceil() as i64;
    let (cx, cy) = (
        (predicted.x_m / step).floor() as i64,
        (predicted.y_m / step).floor() as i64,
    );
    let mut positions = Vec::new();
    for iy in cy - cells..=cy + cells {
        for ix in cx - cells..=cx + cells {
            let (x, y) = ((ix as f64 + 0.5) * step, (iy as f64 + 0.5) * step);
            if (x - predicted.x_m).hypot(y - predicted.y_m) <= window_xy_m + step {
                positions.push([x as f32, y as f32]);
            }
        }
    }
    let map = DistanceMap {
        distances_m: &submap.distances.cells,
        geometry: submap.distances.geometry(),
    };
    let origins = vec![lidar_origin; points.len()];
    let free = FreeSpace {
        origins: &origins,
        obstacles: &submap.obstacles.cells,
        view_sizes: &[],
        clear_ends: &[],
        clear_origins: &[],
        clear_sizes: &[],
    };
    let mut found: Vec<PoseMatch> = Vec::new();
    matcher.near_best_poses(
        &map,
        &positions,
        points,
        search.free_space.then_some(&free),
        &search,
        &mut found,
    );
    let Some(best) = found.first().copied() else {
        return Err(Rejection::Nothing);
    };
    // Polish below the lattice's resolution: halvings of the fine step by the hits, kept
    // only where the beams agree at least as well.
    let fine = search.fine_steps.max(1) as f64;
    let fine_xy = step / fine;
    let fine_theta = std::f64::consts::TAU / search.coarse_headings.max(4) as f64 / fine;
    let mut polished = best;
    let (mut xy, mut th) = (fine_xy, fine_theta);
    for _ in 0..3 {
        let p = refine(&map, points, &search, &polished.pose, xy, th, 4);
        let score = score_free(
            &map,
            points,
            &origins,
            &submap.obstacles.cells,
            search.inlier_distance_m as f32,
            &p.pose,
        );
        if score >= polished.inlier_fraction {
            polished = PoseMatch {
                pose: p.pose,
                inlier_fraction: score,
            };
        }
        xy *= 0.5;
        th *= 0.5;
    }
    // The graded score is flat within a cell of the grid: least squares on the interpolated
    // distances finds the pose to millimetres (Cartographer's Ceres refinement after its
    // correlative match). Kept only near the lattice's pose: a step further is not a polish.
    let refined = refine_least_squares(
        &submap.distances,
        points,
        &polished.pose,
        search.inlier_distance_m,
        45,
    );
    if refined.distance_to(&polished.pose) <= 4.0 * fine_xy
        && wrap_angle(refined.theta_rad - polished.pose.theta_rad).abs() <= 4.0 * fine_theta
    {
        polished.pose = refined;
    }
    if polished.inlier_fraction < params.min_score {
        return Err(Rejection::LowScore(polished.inlier_fraction));
    }
    if let Some(other) = found.get(1) {
        return Err(Rejection::Ambiguous(other.pose.distance_to(&best.pose)));
    }
    let off_xy = polished.pose.distance_to(predicted);
    let off_theta = wrap_angle(polished.pose.theta_rad - predicted.theta_rad).abs();
    if off_xy > window_xy_m || off_theta > window_theta_rad {
        return Err(Rejection::InconsistentWithChain);
    }
    Ok(VerifiedMatch {
        relative: polished.pose,
        score: polished.inlier_fraction,
    })
}

/// The distance of `distances` at (`x`, `y`), bilinear between cell centres, and its
/// gradient; None off the grid.
fn interpolated_distance(distances: &Grid<f32>, x: f64, y: f64) -> Option<(f64, f64, f64)> {
    let g = distances.geometry();
    let res = g.resolution_m;
    let fx = (x - g.origin_x_m) / res - 0.5;
    let fy = (y - g.origin_y_m) / res - 0.5;
    if !(fx >= 0.0 && fy >= 0.0) {
        return None;
    }
    let (ix, iy) = (fx.floor() as usize, fy.floor() as usize);
    if ix + 1 >= g.width || iy + 1 >= g.height {
        return None;
    }
    let (tx, ty) = (fx - ix as f64, fy - iy as f64);
    let at = |x: usize, y: usize| f64::from(distances.cells[y * g.width + x]);
    let (d00, d10, d01, d11) = (
        at(ix, iy),
        at(ix + 1, iy),
        at(ix, iy + 1),
        at(ix + 1, iy + 1),
    );
    let d = (d00 * (1.0 - tx) + d10 * tx) * (1.0 - ty) + (d01 * (1.0 - tx) + d11 * tx) * ty;
    let gx = ((d10 - d00) * (1.0 - ty) + (d11 - d01) * ty) / res;
    let gy = ((d01 - d00) * (1.0 - tx) + (d11 - d10) * tx) / res;
    Some((d, gx, gy))
}

/// Gauss-Newton from `start` on the summed squared distances of `points` (robot frame) to the
/// nearest obstacle, bilinear on `distances`, over the points nearer than `inlier_m` at each
/// iteration (the others are not this wall's).
pub fn refine_least_squares(
    distances: &Grid<f32>,
    points: &[[f32; 2]],
    start: &Pose2,
    inlier_m: f64,
    iterations: usize,
) -> Pose2 {
    let mut pose = *start;
    for iteration in 0..iterations {
        // The gate narrows as the pose settles (to two cells at least): points near another
        // wall than their own stop pulling.
        let stage = (3 * iteration / iterations.max(1)) as i32;
        let gate = (inlier_m * 0.5f64.powi(stage)).max(2.0 * distances.geometry().resolution_m);
        let (s, c) = pose.theta_rad.sin_cos();
        let mut h = [[0.0f64; 3]; 3];
        let mut b = [0.0f64; 3];
        let mut used = 0usize;
        for p in points {
            let (px, py) = (f64::from(p[0]), f64::from(p[1]));
            let (wx, wy) = (pose.x_m + c * px - s * py, pose.y_m + s * px + c * py);
            let Some((d, gx, gy)) = interpolated_distance(distances, wx, wy) else {
                continue;
            };
            if d.is_nan() || d >= gate {
                continue;
            }
            let j = [gx, gy, gx * (-s * px - c * py) + gy * (c * px - s * py)];
            for r in 0..3 {
                b[r] += j[r] * d;
                for k in 0..3 {
                    h[r][k] += j[r] * j[k];
                }
            }
            used += 1;
        }
        if used < 3 {
            return pose;
        }
        let damping = 1e-6 * (h[0][0] + h[1][1] + h[2][2]) + 1e-12;
        for (r, row) in h.iter_mut().enumerate() {
            row[r] += damping;
        }
        let Some(step) = solve3(&h, &b) else {
            return pose;
        };
        if !step.iter().all(|v| v.is_finite()) {
            return pose;
        }
        pose = Pose2::new(
            pose.x_m - step[0],
            pose.y_m - step[1],
            wrap_angle(pose.theta_rad - step[2]),
        );
        if step[0].hypot(step[1]) < 1e-5 && step[2].abs() < 1e-5 && stage == 2 {
            break;
        }
    }
    pose
}

/// `h x = b` for a symmetric positive definite 3 x 3 `h` (Cramer's rule); None if singular.
pub(crate) fn solve3(h: &Mat3, b: &[f64; 3]) -> Option<[f64; 3]> {
    let det = |m: &Mat3| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(h);
    if d.is_nan() || d.abs() <= 1e-18 {
        return None;
    }
    let mut x = [0.0; 3];
    for (k, xk) in x.iter_mut().enumerate() {
        let mut m = *h;
        for r in 0..3 {
            m[r][k] = b[r];
        }
        *xk = det(&m) / d;
    }
    Some(x)
}

/// One stored scan of the map, placed relative to a graph node.
#[derive(Clone, Debug)]
pub struct MapScan {
    /// The node it moves with.
    pub node: usize,
    /// Its pose relative to that node's front-end pose.
    pub relative: Pose2,
    /// The beams.
    pub scan: Arc<KeptScan>,
}

/// Settings of the back end's job.
#[derive(Clone, Debug)]
pub struct BackEndParams {
    /// Candidates and verification.
    pub loop_closure: LoopClosureParams,
    /// The optimiser.
    pub optimise: OptimiseParams,
    /// The map is rebuilt when the optimisation moved a node by more than this, m ...
    pub rebuild_xy_m: f64,
    /// ... or turned one by more than this, rad.
    pub rebuild_theta_rad: f64,
    /// The rebuilt map's mapping settings.
    pub mapping: MappingParams,
    /// The lidar's mount.
    pub mount: LidarMount,
    /// The rebuilt map's cells.
    pub map_geometry: GridGeometry,
}

/// Everything the back end needs for one new node, owned: it runs on a worker thread.
#[derive(Clone, Debug)]
pub struct BackEndJob {
    /// The graph as it stands (nodes: the graph's poses), the new node last.
    pub graph: PoseGraph,
    /// Each node's path from the start, m.
    pub travelled_m: Vec<f64>,
    /// Each node's scan endpoints, robot frame.
    pub node_points: Vec<Arc<Vec<[f32; 2]>>>,
    /// The scans of the map so far.
    pub map_scans: Vec<MapScan>,
    /// Settings.
    pub params: Arc<BackEndParams>,
    /// The matcher (its buffers and caches), moved in and back.
    pub matcher: GlobalMatcher,
}

/// What the back end did for one node.
#[derive(Clone, Debug, Default)]
pub struct BackEndOutcome {
    /// Loop closures kept (after the optimisation's robust check).
    pub closures: Vec<Edge>,
    /// Candidates tried and why each was not accepted (`None`: accepted), by node.
    pub verdicts: Vec<(usize, Option<Rejection>)>,
    /// Closures accepted by verification but turned down by the robust loss.
    pub dropped_by_optimiser: usize,
    /// The optimised poses of the job's nodes, when any closure was kept.
    pub optimised: Option<Vec<Pose2>>,
    /// The map rebuilt from the optimised poses, when they moved enough.
    pub map: Option<OccupancyGrid>,
    /// The optimiser's error, if it failed (the graph is then left as it was).
    pub error: Option<String>,
    /// The matcher, back.
    pub matcher: GlobalMatcher,
}

impl BackEndJob {
    /// Search, verify, optimise, rebuild.
    pub fn run(mut self) -> BackEndOutcome {
        let params = self.params.clone();
        let lc = &params.loop_closure;
        let mut outcome = BackEndOutcome::default();
        let Some(new) = self.graph.nodes.len().checked_sub(1) else {
            outcome.matcher = self.matcher;
            return outcome;
        };
        let poses = &self.graph.nodes;
        let candidates = loop_candidates(poses, &self.travelled_m, new, lc);
        let origin = [params.mount.x_m as f32, params.mount.y_m as f32];
        let cap = (2.0 * lc.matcher.inlier_distance_m) as f32;
        for &c in &candidates {
            let here = self.travelled_m[c];
            let path = self.travelled_m[new] - here;
            let (window_xy, _) = lc.window(path);
            // Every old node that may have seen where the new one can be: the whole window,
            // so that a true pose is in the submap whenever its place was seen before (a
            // submap of one stretch of chain lets an aliased place win, unopposed).
            let reach = window_xy + lc.submap_radius_m;
            let mut members: Vec<(f64, usize)> = (0..new)
                .filter(|&m| self.travelled_m[new] - self.travelled_m[m] >= lc.min_travel_m)
                .map(|m| (poses[m].distance_to(&poses[new]), m))
                .filter(|(d, _)| *d <= reach)
                .collect();
            members.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            members.truncate(lc.submap_max_nodes);
            let members: Vec<usize> = members.into_iter().map(|(_, m)| m).collect();
            let window_theta = lc.window(path).1;
            let margin = window_xy + 1.0;
            let verdict = Submap::build(
                c,
                &members,
                poses,
                &self.node_points,
                lc.submap_resolution_m,
                margin,
                cap,
            )
            .ok_or(Rejection::Nothing)
            .and_then(|submap| {
                let predicted = poses[c].between(&poses[new]);
                match_and_verify(
                    &mut self.matcher,
                    &submap,
                    &self.node_points[new],
                    origin,
                    &predicted,
                    window_xy,
                    window_theta,
                    lc,
                )
            });
            let verdict = verdict.and_then(|m| {
                let e = edge_residual(&poses[c], &poses[new], &m.relative);
                let info = lc.closure_information();
                let s: f64 = (0..3)
                    .map(|r| (0..3).map(|k| e[r] * info[r][k] * e[k]).sum::<f64>())
                    .sum();
                if s.sqrt() < lc.min_disagreement_sigmas {
                    Err(Rejection::AgreesWithChain)
                } else {
                    Ok(m)
                }
            });
            match verdict {
                Ok(m) => {
                    let chain = poses[c].between(&poses[new]);
                    tracing::debug!(
                        "loop closure {c} -> {new}: score {:.3}, against the chain ({:+.4}, \
                         {:+.4}) m, {:+.3} deg",
                        m.score,
                        m.relative.x_m - chain.x_m,
                        m.relative.y_m - chain.y_m,
                        wrap_angle(m.relative.theta_rad - chain.theta_rad).to_degrees()
                    );
                    outcome.verdicts.push((c, None));
                    outcome.closures.push(Edge {
                        from: c,
                        to: new,
                        measurement: m.relative,
                        information: lc.closure_information(),
                        kind: EdgeKind::LoopClosure,
                    });
                }
                Err(r) => outcome.verdicts.push((c, Some(r))),
            }
        }
        outcome.matcher = std::mem::take(&mut self.matcher);
        if outcome.closures.is_empty() {
            return outcome;
        }
        let before = self.graph.nodes.clone();
        let first_new_edge = self.graph.edges.len();
        self.graph.edges.extend(outcome.closures.iter().copied());
        // Optimise; drop the closures the robust loss turned down, and once more without them.
        for _ in 0..2 {
            match optimise(&mut self.graph, &params.optimise) {
                Ok(report) => {
                    let turned_down: Vec<usize> = report
                        .rejected_loop_closures
                        .iter()
                        .copied()
                        .filter(|&e| e >= first_new_edge)
                        .collect();
                    if turned_down.is_empty() {
                        break;
                    }
                    outcome.dropped_by_optimiser += turned_down.len();
                    for &e in turned_down.iter().rev() {
                        self.graph.edges.remove(e);
                    }
                    self.graph.nodes.clone_from(&before);
                }
                Err(e) => {
                    outcome.error = Some(e.to_string());
                    outcome.closures.clear();
                    return outcome;
                }
            }
        }
        outcome.closures = self.graph.edges[first_new_edge..].to_vec();
        if outcome.closures.is_empty() {
            return outcome;
        }
        let moved = before.iter().zip(&self.graph.nodes).any(|(a, b)| {
            a.distance_to(b) > params.rebuild_xy_m
                || wrap_angle(a.theta_rad - b.theta_rad).abs() > params.rebuild_theta_rad
        });
        if moved {
            outcome.map = Some(rebuild_map(
                &self.graph.nodes,
                &self.map_scans,
                &params.map_geometry,
                &params.mount,
                &params.mapping,
            ));
        }
        outcome.optimised = Some(std::mem::take(&mut self.graph.nodes));
        outcome
    }
}

/// The map of `scans`, each at its node's pose in `poses` composed with its relative pose
/// (scans of nodes beyond `poses` are left out).
pub fn rebuild_map(
    poses: &[Pose2],
    scans: &[MapScan],
    geometry: &GridGeometry,
    mount: &LidarMount,
    mapping: &MappingParams,
) -> OccupancyGrid {
    let mut grid = OccupancyGrid::filled(*geometry, 0);
    let mut directions = BeamDirections::default();
    for s in scans {
        let Some(node) = poses.get(s.node) else {
            continue;
        };
        integrate_kept_scan(
            &mut grid,
            &s.scan,
            &node.compose(&s.relative),
            mount,
            mapping,
            &mut directions,
        );
    }
    grid
}

/// Integrate one kept scan at `pose` (`directions`: a reused buffer).
pub fn integrate_kept_scan(
    grid: &mut OccupancyGrid,
    scan: &KeptScan,
    pose: &Pose2,
    mount: &LidarMount,
    mapping: &MappingParams,
    directions: &mut BeamDirections,
) {
    let n = scan.ranges_m.len().min(scan.angles_rad.len());
    directions.update(&scan.angles_rad[..n]);
    integrate_scan(
        grid,
        &scan.ranges_m[..n],
        directions,
        mount,
        BeamPoses::Fixed(*pose),
        mapping,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Endpoints of a robot at `pose` in a rectangular room `[0, w] x [0, h]` with a box
    /// `[bx0, bx1] x [by0, by1]` (cast exactly), one beam a degree.
    fn room_scan(pose: &Pose2, w: f64, h: f64, boxes: &[[f64; 4]]) -> Vec<[f32; 2]> {
        let mut segments: Vec<[f64; 4]> = vec![
            [0.0, 0.0, w, 0.0],
            [w, 0.0, w, h],
            [w, h, 0.0, h],
            [0.0, h, 0.0, 0.0],
        ];
        for b in boxes {
            segments.push([b[0], b[1], b[2], b[1]]);
            segments.push([b[2], b[1], b[2], b[3]]);
            segments.push([b[2], b[3], b[0], b[3]]);
            segments.push([b[0], b[3], b[0], b[1]]);
        }
        let mut out = Vec::new();
        for k in 0..360 {
            let a = (k as f64).to_radians();
            let dir = (pose.theta_rad + a).sin_cos();
            let (dx, dy) = (dir.1, dir.0);
            let mut best = f64::INFINITY;
            for s in &segments {
                let (ex, ey) = (s[2] - s[0], s[3] - s[1]);
                let den = dx * ey - dy * ex;
                if den.abs() < 1e-12 {
                    continue;
                }
                let (qx, qy) = (s[0] - pose.x_m, s[1] - pose.y_m);
                let t = (qx * ey - qy * ex) / den;
                let u = (qx * dy - qy * dx) / den;
                if t > 1e-9 && (-1e-9..=1.0 + 1e-9).contains(&u) {
                    best = best.min(t);
                }
            }
            if best.is_finite() && best < 8.0 {
                out.push([(best * a.cos()) as f32, (best * a.sin()) as f32]);
            }
        }
        out
    }

    fn params() -> LoopClosureParams {
        LoopClosureParams::default()
    }

    #[test]
    fn candidates_are_off_the_recent_chain_and_inside_the_growing_window() {
        let p = params();
        // A straight line of nodes 0.5 m apart, then the robot back near node 2.
        let mut poses: Vec<Pose2> = (0..30)
            .map(|i| Pose2::new(0.5 * i as f64, 0.0, 0.0))
            .collect();
        let mut travelled: Vec<f64> = (0..30).map(|i| 0.5 * i as f64).collect();
        poses.push(Pose2::new(1.1, 0.4, 3.0));
        travelled.push(40.0);
        let new = poses.len() - 1;
        let c = loop_candidates(&poses, &travelled, new, &p);
        // Window after ~39 m: 0.3 + 0.05 * 39 = 2.25 m; the nearest is node 2 (1.0, 0): 0.41 m.
        assert_eq!(c.first(), Some(&2), "{c:?}");
        assert!(c.len() <= p.max_candidates);
        for w in c.windows(2) {
            assert!((travelled[w[0]] - travelled[w[1]]).abs() >= p.candidate_spacing_m);
        }
        // The same place reached with little path since: the recent chain, no candidate.
        travelled[new] = travelled[new - 1] + 0.5;
        poses[new] = Pose2::new(14.6, 0.1, 0.0);
        let recent = loop_candidates(&poses, &travelled, new, &p);
        assert!(
            recent
                .iter()
                .all(|&i| travelled[new] - travelled[i] >= p.min_travel_m),
            "{recent:?}"
        );
        // A node 3 m away after 10 m of path is outside the window (0.8 m).
        let poses2 = vec![Pose2::new(0.0, 0.0, 0.0), Pose2::new(3.0, 0.0, 0.0)];
        assert!(loop_candidates(&poses2, &[0.0, 10.0], 1, &p).is_empty());
        let (r, _) = p.window(10.0);
        assert!((r - 0.8).abs() < 1e-12);
        assert_eq!(p.window(1e6).0, p.window_xy_max_m);
    }

    /// A submap of one room seen from two poses, and the scan of a third pose in it.
    fn room_case(truth: &Pose2, boxes: &[[f64; 4]], w: f64, h: f64) -> (Submap, Vec<[f32; 2]>) {
        let old = [Pose2::new(1.5, 1.5, 0.3), Pose2::new(2.2, 1.6, 0.8)];
        let points: Vec<Arc<Vec<[f32; 2]>>> = old
            .iter()
            .map(|p| Arc::new(room_scan(p, w, h, boxes)))
            .collect();
        let submap = Submap::build(0, &[0, 1], &old, &points, 0.025, 2.0, 0.2).expect("submap");
        let scan = room_scan(&old[0].compose(truth), w, h, boxes);
        (submap, scan)
    }

    #[test]
    fn a_true_closure_is_found_to_millimetres_inside_the_window() {
        let p = params();
        // The new node's true pose relative to the old node; the chain says 0.4 m and 0.15
        // rad off.
        let truth = Pose2::new(0.6, -0.3, 0.5);
        let predicted = truth.compose(&Pose2::new(0.3, -0.25, 0.15));
        let boxes = [[3.0, 0.5, 3.4, 1.0], [0.6, 2.5, 1.0, 2.8]];
        let (submap, scan) = room_case(&truth, &boxes, 4.0, 3.5);
        let mut matcher = GlobalMatcher::default();
        let m = match_and_verify(
            &mut matcher,
            &submap,
            &scan,
            [0.0, 0.0],
            &predicted,
            0.8,
            0.4,
            &p,
        )
        .expect("accepted");
        let err = m.relative.distance_to(&truth);
        let err_theta = wrap_angle(m.relative.theta_rad - truth.theta_rad).abs();
        println!("closure error {err:.5} m, {err_theta:.5} rad");
        assert!(err < 0.003, "position error {err} m");
        assert!(err_theta < 0.002, "heading error {err_theta} rad");
        assert!(m.score >= p.min_score);
    }

    #[test]
    fn a_false_candidate_is_rejected_by_verification() {
        let p = params();
        let mut matcher = GlobalMatcher::default();
        let boxes = [[3.0, 0.5, 3.4, 1.0], [0.6, 2.5, 1.0, 2.8]];
        let truth = Pose2::new(0.6, -0.3, 0.5);
        let (submap, _) = room_case(&truth, &boxes, 4.0, 3.5);
        // A scan of another place (a long 2 m wide corridor) offered as a closure: it fits
        // nowhere in the window.
        let elsewhere = room_scan(&Pose2::new(3.0, 1.0, 0.2), 12.0, 2.0, &[]);
        let r = match_and_verify(
            &mut matcher,
            &submap,
            &elsewhere,
            [0.0, 0.0],
            &truth,
            0.8,
            0.4,
            &p,
        );
        assert!(matches!(r, Err(Rejection::LowScore(_))), "{r:?}");
        // The right scan, but the chain predicts it 1.5 m away with a 0.3 m window: the match
        // (found at the window's edge at best) is not consistent with the chain.
        let (_, scan) = room_case(&truth, &boxes, 4.0, 3.5);
        let far = truth.compose(&Pose2::new(1.5, 0.0, 0.0));
        let r = match_and_verify(&mut matcher, &submap, &scan, [0.0, 0.0], &far, 0.3, 0.4, &p);
        assert!(r.is_err(), "{r:?}");
        // An empty room with a half-turn symmetric box layout: two poses explain the scan.
        let sym = [[1.0, 1.0, 1.4, 1.4], [2.6, 2.1, 3.0, 2.5]];
        let centre = Pose2::new(2.0, 1.75, 0.0);
        let old = [centre];
        let points = vec![Arc::new(room_scan(&centre, 4.0, 3.5, &sym))];
        let submap = Submap::build(0, &[0], &old, &points, 0.025, 2.0, 0.2).expect("submap");
        let scan = room_scan(&Pose2::new(2.0, 1.75, 0.1), 4.0, 3.5, &sym);
        let r = match_and_verify(
            &mut matcher,
            &submap,
            &scan,
            [0.0, 0.0],
            &Pose2::new(0.0, 0.0, 0.1),
            0.3,
            std::f64::consts::PI,
            &p,
        );
        assert!(matches!(r, Err(Rejection::Ambiguous(_))), "{r:?}");
    }

    #[test]
    fn the_back_end_closes_a_drifted_loop_and_rebuilds_the_map() {
        // A square loop in a room; the chain's odometry has a heading drift, so the last node
        // (back at the first node's place) is predicted 0.5 m off.
        let (w, h) = (6.0, 6.0);
        let boxes = [[2.5, 2.5, 3.5, 3.5], [0.5, 4.8, 1.0, 5.3]];
        let truth: Vec<Pose2> = (0..=40)
            .map(|i| {
                let s = i as f64 / 40.0 * 16.0;
                let (x, y, t) = if s < 4.0 {
                    (1.0 + s, 1.0, 0.0)
                } else if s < 8.0 {
                    (5.0, 1.0 + (s - 4.0), std::f64::consts::FRAC_PI_2)
                } else if s < 12.0 {
                    (5.0 - (s - 8.0), 5.0, std::f64::consts::PI)
                } else {
                    (1.0, 5.0 - (s - 12.0), -std::f64::consts::FRAC_PI_2)
                };
                Pose2::new(x, y, t)
            })
            .collect();
        let drift = Pose2::new(0.0, 0.0, 0.004);
        let mut chain = vec![truth[0]];
        let mut edges = Vec::new();
        for i in 1..truth.len() {
            let m = truth[i - 1].between(&truth[i]).compose(&drift);
            chain.push(chain[i - 1].compose(&m));
            edges.push(Edge {
                from: i - 1,
                to: i,
                measurement: m,
                information: diagonal_information(0.02, 0.01),
                kind: EdgeKind::Odometry,
            });
        }
        let points: Vec<Arc<Vec<[f32; 2]>>> = truth
            .iter()
            .map(|p| Arc::new(room_scan(p, w, h, &boxes)))
            .collect();
        let last = truth.len() - 1;
        let before = chain[last].distance_to(&truth[last]);
        assert!(before > 0.2, "the test's drift: {before}");
        let mount = LidarMount {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        let job = BackEndJob {
            graph: PoseGraph {
                nodes: chain.clone(),
                edges,
            },
            travelled_m: (0..truth.len()).map(|i| 0.4 * i as f64).collect(),
            node_points: points,
            map_scans: Vec::new(),
            params: Arc::new(BackEndParams {
                loop_closure: params(),
                optimise: OptimiseParams::default(),
                rebuild_xy_m: 0.02,
                rebuild_theta_rad: 0.01,
                mapping: MappingParams::default(),
                mount,
                map_geometry: GridGeometry::new(-1.0, -1.0, 160, 160, 0.05),
            }),
            matcher: GlobalMatcher::default(),
        };
        let job_without_drift = job.clone();
        let out = job.run();
        assert!(!out.closures.is_empty(), "{:?}", out.verdicts);
        let optimised = out.optimised.expect("optimised");
        let after = optimised[last].distance_to(&truth[last]);
        assert!(
            after < 0.05,
            "last node {after} m off after, {before} before"
        );
        assert!(out.map.is_some(), "the poses moved: the map is rebuilt");
        // Without the drift the chain is right: the closure is verified but not added.
        let mut exact = job_without_drift;
        exact.graph.nodes.clone_from(&truth);
        for (e, pair) in exact.graph.edges.iter_mut().zip(truth.windows(2)) {
            e.measurement = pair[0].between(&pair[1]);
        }
        let out = exact.run();
        assert!(out.closures.is_empty() && out.optimised.is_none());
        assert!(
            out.verdicts
                .iter()
                .any(|(_, v)| *v == Some(Rejection::AgreesWithChain)),
            "{:?}",
            out.verdicts
        );
    }

    #[test]
    fn deskewing_a_still_scan_changes_nothing() {
        let mount = LidarMount {
            x_m: 0.05,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        let pose = Pose2::new(1.0, 2.0, 0.3);
        let ranges = [1.0f32, 0.0, 2.5];
        let angles = [0.0f32, 1.0, -2.0];
        let s = deskew_scan(&ranges, &angles, &[pose; 3], &pose, &mount);
        for i in 0..3 {
            assert!((s.ranges_m[i] - ranges[i]).abs() < 1e-5);
            assert!((s.angles_rad[i] - angles[i]).abs() < 1e-5);
        }
        // A beam taken 0.1 m further back along the heading ends 0.1 m nearer in the frame
        // of the scan's pose.
        let back = pose.compose(&Pose2::new(-0.1, 0.0, 0.0));
        let s = deskew_scan(&[1.0], &[0.0], &[back], &pose, &mount);
        assert!((s.ranges_m[0] - 0.9).abs() < 1e-5, "{:?}", s.ranges_m);
    }
}
