//! Scan-to-submap matching of the front end (Cartographer's local SLAM): a small correlative
//! search around the odometry's prediction, then Gauss-Newton on the submap's bicubically
//! interpolated probabilities with the prediction as a prior (`CeresScanMatcher2D`'s three
//! costs: occupied space, translation, rotation).

use super::probability_grid::{ByteGrid, ProbabilityGrid, probability_of};
use crate::algorithms::loop_closure::solve3;
use crate::geometry::{Pose2, wrap_angle};

/// Anything the matcher can read probabilities from, by lattice cell.
pub trait ProbabilityLookup {
    /// Side of a cell, m.
    fn resolution_m(&self) -> f64;
    /// Probability of lattice cell `c` (unknown: the lowest).
    fn probability(&self, c: [i32; 2]) -> f32;
}

impl ProbabilityLookup for ProbabilityGrid {
    fn resolution_m(&self) -> f64 {
        self.resolution_m
    }
    #[inline]
    fn probability(&self, c: [i32; 2]) -> f32 {
        probability_of(self.value(c))
    }
}

impl ProbabilityLookup for ByteGrid {
    fn resolution_m(&self) -> f64 {
        self.resolution_m
    }
    #[inline]
    fn probability(&self, c: [i32; 2]) -> f32 {
        use super::probability_grid::{P_MAX, P_MIN};
        P_MIN + (P_MAX - P_MIN) * f32::from(self.value(c)) / 255.0
    }
}

/// Settings of the front end's matcher.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MatcherParams {
    /// Half-width of the correlative search in x and y, m (0: no correlative search).
    pub linear_window_m: f64,
    /// Half-width of its heading search, rad.
    pub angular_window_rad: f64,
    /// Its score is multiplied by exp(-(w · |Δt|² + w · Δθ²)) with this weight on the
    /// translation from the prediction (m²) ...
    pub translation_delta_weight: f64,
    /// ... and this on the rotation (rad²).
    pub rotation_delta_weight: f64,
    /// Weight of the occupied-space cost in the refinement.
    pub occupied_space_weight: f64,
    /// Weight of the prior on the predicted translation, per m.
    pub translation_weight: f64,
    /// Weight of the prior on the predicted heading, per rad.
    pub rotation_weight: f64,
    /// Gauss-Newton iterations at most.
    pub iterations: usize,
    /// The heading step moves a point this far away by one cell, m (see [`angular_step`]).
    pub step_reference_range_m: f64,
}

impl Default for MatcherParams {
    fn default() -> Self {
        // Cartographer's 2D defaults for the refinement's weights (occupied space 1, rotation
        // 40), but translation 2 rather than 10: tuned on Intel's first 400 s only (local
        // relations 0.058 m at 10, 0.024 m at 3), where odometry goes stale for a few scans;
        // fr079 and ACES were not looked at. The real-time matcher's window, with 20 degrees
        // (10 lost Intel's fast turns).
        Self {
            linear_window_m: 0.1,
            angular_window_rad: 20f64.to_radians(),
            translation_delta_weight: 0.1,
            rotation_delta_weight: 0.1,
            occupied_space_weight: 1.0,
            translation_weight: 2.0,
            rotation_weight: 40.0,
            iterations: 20,
            step_reference_range_m: 6.0,
        }
    }
}

/// The mean probability of `points` (robot frame, m) at `pose`, nearest cell.
pub fn score<G: ProbabilityLookup>(grid: &G, points: &[[f32; 2]], pose: &Pose2) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let inv = 1.0 / grid.resolution_m();
    let (s, c) = pose.theta_rad.sin_cos();
    let mut sum = 0.0f64;
    for p in points {
        let (px, py) = (f64::from(p[0]), f64::from(p[1]));
        let x = pose.x_m + c * px - s * py;
        let y = pose.y_m + s * px + c * py;
        sum += f64::from(grid.probability([floor_i32(x * inv), floor_i32(y * inv)]));
    }
    sum / points.len() as f64
}

/// The heading step of a correlative search: the angle that moves the farthest point, up to
/// `reference_range_m`, by one cell (Cartographer's `SearchParameters` uses the farthest;
/// capped, because the refinement after the search only needs a start within its basin).
pub fn angular_step(resolution_m: f64, points: &[[f32; 2]], reference_range_m: f64) -> f64 {
    let far = points
        .iter()
        .map(|p| f64::from(p[0]).hypot(f64::from(p[1])))
        .fold(0.0f64, f64::max)
        .min(reference_range_m)
        .max(resolution_m * 4.0);
    (1.0 - resolution_m * resolution_m / (2.0 * far * far))
        .clamp(-1.0, 1.0)
        .acos()
}

/// `x.floor()` as an integer, without the libm call `f64::floor` becomes on targets without
/// SSE4.1 (the scan matchers' hottest operation).
#[inline]
pub fn floor_i32(x: f64) -> i32 {
    let i = x as i32;
    if f64::from(i) > x { i - 1 } else { i }
}

/// Real-time correlative search in the window around `predicted`: the pose of the best
/// penalised score, and that score. Offsets are whole cells, so each heading's points are
/// put on the lattice once and every offset is an integer add (Cartographer's
/// `DiscreteScan2D`).
pub fn correlative_search(
    grid: &ProbabilityGrid,
    points: &[[f32; 2]],
    predicted: &Pose2,
    params: &MatcherParams,
    cells: &mut Vec<[i32; 2]>,
) -> (Pose2, f64) {
    use super::probability_grid::{P_MAX, P_MIN};
    let res = grid.resolution_m;
    let inv = 1.0 / res;
    let step = angular_step(res, points, params.step_reference_range_m);
    let angles = (params.angular_window_rad / step).ceil() as i32;
    let window = (params.linear_window_m / res).ceil() as i32;
    let (width, height) = (grid.width as i64, grid.height as i64);
    // Mean probability from the summed values: it is affine in the value (unknown reads as 1).
    let scale = f64::from(P_MAX - P_MIN) / (32766.0 * points.len().max(1) as f64);
    let mut best = (*predicted, f64::NEG_INFINITY);
    for a in -angles..=angles {
        let dtheta = f64::from(a) * step;
        let theta = predicted.theta_rad + dtheta;
        let (s, c) = theta.sin_cos();
        cells.clear();
        cells.extend(points.iter().map(|p| {
            let (px, py) = (f64::from(p[0]), f64::from(p[1]));
            [
                floor_i32((predicted.x_m + c * px - s * py) * inv) - grid.origin[0],
                floor_i32((predicted.y_m + s * px + c * py) * inv) - grid.origin[1],
            ]
        }));
        for dy in -window..=window {
            for dx in -window..=window {
                let mut sum = 0u64;
                for p in cells.iter() {
                    let (x, y) = (
                        i64::from(p[0]) + i64::from(dx),
                        i64::from(p[1]) + i64::from(dy),
                    );
                    if x >= 0 && y >= 0 && x < width && y < height {
                        let v = grid.cells[(y * width + x) as usize];
                        sum += u64::from(v.max(1) - 1);
                    }
                }
                let mean = f64::from(P_MIN) + scale * sum as f64;
                let (ox, oy) = (f64::from(dx) * res, f64::from(dy) * res);
                let penalised = mean
                    * (-(params.translation_delta_weight * (ox * ox + oy * oy)
                        + params.rotation_delta_weight * dtheta * dtheta))
                        .exp();
                if penalised > best.1 {
                    best = (
                        Pose2::new(predicted.x_m + ox, predicted.y_m + oy, theta),
                        penalised,
                    );
                }
            }
        }
    }
    best
}

/// Catmull-Rom cubic through p0..p3 at x in [0, 1] (between p1 and p2): value and slope
/// (Ceres' `CubicHermiteSpline`).
#[inline]
fn cubic(p: [f64; 4], x: f64) -> (f64, f64) {
    let a = 0.5 * (-p[0] + 3.0 * p[1] - 3.0 * p[2] + p[3]);
    let b = 0.5 * (2.0 * p[0] - 5.0 * p[1] + 4.0 * p[2] - p[3]);
    let c = 0.5 * (-p[0] + p[2]);
    let d = p[1];
    (
        d + x * (c + x * (b + x * a)),
        c + x * (2.0 * b + 3.0 * a * x),
    )
}

/// The probability at the local point (x, y), m, bicubic between cell centres, and its
/// gradient per m.
#[inline]
pub fn interpolate<G: ProbabilityLookup>(grid: &G, x_m: f64, y_m: f64) -> (f64, f64, f64) {
    let inv = 1.0 / grid.resolution_m();
    let (u, v) = (x_m * inv - 0.5, y_m * inv - 0.5);
    let (iu, iv) = (floor_i32(u), floor_i32(v));
    let (tu, tv) = (u - f64::from(iu), v - f64::from(iv));
    let mut rows = [0.0f64; 4];
    let mut row_slopes = [0.0f64; 4];
    for (r, (row, slope)) in rows.iter_mut().zip(row_slopes.iter_mut()).enumerate() {
        let y = iv - 1 + r as i32;
        let p = [
            f64::from(grid.probability([iu - 1, y])),
            f64::from(grid.probability([iu, y])),
            f64::from(grid.probability([iu + 1, y])),
            f64::from(grid.probability([iu + 2, y])),
        ];
        (*row, *slope) = cubic(p, tu);
    }
    let (value, dv) = cubic(rows, tv);
    let (du, _) = cubic(row_slopes, tv);
    (value, du * inv, dv * inv)
}

/// Gauss-Newton refinement of `start` (Cartographer's Ceres scan matcher): minimise
/// Σ (w_o/√N · (1 − p(T·pᵢ)))² + (w_t · (t − t_pred))² + (w_r · (θ − θ_pred))².
pub fn refine<G: ProbabilityLookup>(
    grid: &G,
    points: &[[f32; 2]],
    predicted: &Pose2,
    start: &Pose2,
    params: &MatcherParams,
) -> Pose2 {
    if points.is_empty() {
        return *start;
    }
    let scale = params.occupied_space_weight / (points.len() as f64).sqrt();
    let (wt, wr) = (params.translation_weight, params.rotation_weight);
    let mut pose = *start;
    let cost_at = |pose: &Pose2| {
        let (s, c) = pose.theta_rad.sin_cos();
        let mut cost = 0.0;
        for p in points {
            let (px, py) = (f64::from(p[0]), f64::from(p[1]));
            let (v, _, _) =
                interpolate(grid, pose.x_m + c * px - s * py, pose.y_m + s * px + c * py);
            cost += (scale * (1.0 - v)).powi(2);
        }
        cost + (wt * (pose.x_m - predicted.x_m)).powi(2)
            + (wt * (pose.y_m - predicted.y_m)).powi(2)
            + (wr * wrap_angle(pose.theta_rad - predicted.theta_rad)).powi(2)
    };
    let mut cost = cost_at(&pose);
    let mut lambda = 1e-3;
    for _ in 0..params.iterations {
        let (s, c) = pose.theta_rad.sin_cos();
        let mut h = [[0.0f64; 3]; 3];
        let mut g = [0.0f64; 3];
        for p in points {
            let (px, py) = (f64::from(p[0]), f64::from(p[1]));
            let (v, gx, gy) =
                interpolate(grid, pose.x_m + c * px - s * py, pose.y_m + s * px + c * py);
            let r = scale * (1.0 - v);
            // d r / d (x, y, θ) = -scale · ∇p · d(T·p)/d(x, y, θ).
            let j = [
                -scale * gx,
                -scale * gy,
                -scale * (gx * (-s * px - c * py) + gy * (c * px - s * py)),
            ];
            for a in 0..3 {
                g[a] += j[a] * r;
                for b in 0..3 {
                    h[a][b] += j[a] * j[b];
                }
            }
        }
        let prior = [
            (wt, pose.x_m - predicted.x_m),
            (wt, pose.y_m - predicted.y_m),
            (wr, wrap_angle(pose.theta_rad - predicted.theta_rad)),
        ];
        for (k, (w, e)) in prior.iter().enumerate() {
            h[k][k] += w * w;
            g[k] += w * w * e;
        }
        let mut improved = false;
        for _ in 0..6 {
            let mut damped = h;
            for (k, row) in damped.iter_mut().enumerate() {
                row[k] += lambda * h[k][k].max(1e-9);
            }
            let Some(step) = solve3(&damped, &g) else {
                break;
            };
            let candidate = Pose2::new(
                pose.x_m - step[0],
                pose.y_m - step[1],
                wrap_angle(pose.theta_rad - step[2]),
            );
            let candidate_cost = cost_at(&candidate);
            if candidate_cost < cost {
                let small = step[0].abs() < 1e-6 && step[1].abs() < 1e-6 && step[2].abs() < 1e-7;
                pose = candidate;
                cost = candidate_cost;
                lambda = (lambda * 0.3).max(1e-9);
                improved = !small;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    pose
}

#[cfg(test)]
mod tests {
    use super::super::probability_grid::InsertionTables;
    use super::*;

    /// A 4 × 3 m room seen from (1, 1) many times, and the room's wall points from there.
    fn room() -> (ProbabilityGrid, Vec<[f32; 2]>) {
        // Walls through cell centres (a wall on a cell boundary is matched half a cell off).
        let mut walls: Vec<[f64; 2]> = Vec::new();
        for k in 0..=80 {
            let t = k as f64 * 0.05;
            walls.push([t, 0.0]);
            walls.push([t, 3.0]);
        }
        for k in 0..=60 {
            let t = k as f64 * 0.05;
            walls.push([0.0, t]);
            walls.push([4.0, t]);
        }
        // A box in a corner so that the room is not symmetric.
        for k in 0..=10 {
            walls.push([3.0 + k as f64 * 0.05, 2.0]);
            walls.push([3.0, 2.0 + k as f64 * 0.05]);
        }
        let walls: Vec<[f64; 2]> = walls.iter().map(|w| [w[0] + 0.025, w[1] + 0.025]).collect();
        let tables = InsertionTables::new(0.55, 0.49);
        let mut grid = ProbabilityGrid::new(0.05);
        for _ in 0..10 {
            grid.insert(&tables, [1.0, 1.0], &walls, &[]);
        }
        let points = walls
            .iter()
            .map(|w| [(w[0] - 1.0) as f32, (w[1] - 1.0) as f32])
            .collect();
        (grid, points)
    }

    #[test]
    fn the_matcher_finds_the_pose_from_an_offset_prediction() {
        let (grid, points) = room();
        let truth = Pose2::new(1.0, 1.0, 0.0);
        let predicted = Pose2::new(1.06, 0.95, 0.05);
        let params = MatcherParams::default();
        let mut buffer = Vec::new();
        let (coarse, s) = correlative_search(&grid, &points, &predicted, &params, &mut buffer);
        assert!(s > 0.5);
        // Without the prior pulling back to the bad prediction.
        let free = MatcherParams {
            translation_weight: 0.0,
            rotation_weight: 0.0,
            ..params
        };
        let fine = refine(&grid, &points, &coarse, &coarse, &free);
        assert!(fine.distance_to(&truth) < 0.01, "{fine:?}");
        assert!(wrap_angle(fine.theta_rad).abs() < 0.005, "{fine:?}");
        assert!(score(&grid, &points, &fine) > score(&grid, &points, &predicted));
    }

    #[test]
    fn interpolation_matches_its_gradient() {
        let (grid, _) = room();
        for &(x, y) in &[(0.93, 0.41), (2.02, 2.97), (3.51, 1.49)] {
            let (v, gx, gy) = interpolate(&grid, x, y);
            let h = 1e-5;
            let (vx, _, _) = interpolate(&grid, x + h, y);
            let (vy, _, _) = interpolate(&grid, x, y + h);
            assert!(
                ((vx - v) / h - gx).abs() < 1e-2 * (1.0 + gx.abs()),
                "{x} {y}"
            );
            assert!(
                ((vy - v) / h - gy).abs() < 1e-2 * (1.0 + gy.abs()),
                "{x} {y}"
            );
        }
    }
}
