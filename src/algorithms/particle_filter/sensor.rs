//! The likelihood-field sensor model (Probabilistic Robotics 6.4): each beam endpoint scores
//! `log(z_hit * N(d; 0, sigma_hit) + z_rand / max_range)`, with `d` the distance from the
//! endpoint to the nearest obstacle, read from a table precomputed per cell.

use super::{MIN_LOG_WEIGHT, ParticleSet};
use crate::config::{Checker, LidarMount};
use crate::map::GridGeometry;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Sensor-model settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorModelParams {
    /// Weight of the Gaussian hit term (beams that end near an obstacle).
    pub z_hit: f64,
    /// Weight of the uniform random term (density `z_rand / max_range_m`).
    pub z_rand: f64,
    /// Standard deviation of the hit term, m.
    pub sigma_hit_m: f64,
    /// Returns are ranges in `(min_range_m, max_range_m]`, m.
    pub min_range_m: f64,
    /// Longest valid return, m; also the support of the random term.
    pub max_range_m: f64,
    /// Use every `beam_stride`-th beam (1: all); neighbouring beams are far from independent.
    pub beam_stride: usize,
    /// Log-likelihood of an endpoint outside the map; `None`: the random term alone,
    /// `log(z_rand / max_range_m)`, as for a point far from every obstacle.
    pub outside_log_likelihood: Option<f64>,
    /// Each scan's log-likelihood is multiplied by this (a "temperature" of `1/scale`).
    /// The model treats beams as independent, which they are not (one map error spoils
    /// many beams): at 1 a single scan can collapse the weights onto one particle; values
    /// below 1 temper that overconfidence.
    pub likelihood_scale: f64,
    /// An endpoint inside an obstacle scores by its depth from the obstacle's free side
    /// (see [`use_depth_inside_obstacles`]); false: every obstacle cell scores as a hit.
    pub score_depth_in_obstacles: bool,
}

impl Default for SensorModelParams {
    fn default() -> Self {
        Self {
            z_hit: 0.9,
            z_rand: 0.1,
            sigma_hit_m: 0.05,
            min_range_m: 0.05,
            max_range_m: 12.0,
            beam_stride: 4,
            outside_log_likelihood: None,
            likelihood_scale: 0.5,
            score_depth_in_obstacles: true,
        }
    }
}

/// Makes a distance field two-sided: each obstacle cell (distance 0 in `distances_m`) takes
/// its depth, the distance from it to the nearest known-free cell (`depths_m`, same cells).
///
/// A one-sided field scores every endpoint inside a wall as a perfect hit, so a pose that
/// pushes endpoints into walls loses nothing, while one that leaves them short of a wall
/// does: against 0.1 m walls (or walls a SLAM map has doubled) the best fit leans into the
/// walls. In generated 0.5 m mazes that pulled the heading 0.3 degrees an update against the
/// true map at the true pose, and SLAM ran away (3.8 cm RMS, 72 % of the walls occupied, on
/// maze seed 2's tour, where odometry alone had 1.6 cm). Scored by depth, an endpoint's fit
/// is symmetric about the wall's face. Mismatched lengths change the common cells only.
pub fn use_depth_inside_obstacles(distances_m: &mut [f32], depths_m: &[f32]) {
    for (d, &depth) in distances_m.iter_mut().zip(depths_m) {
        if *d == 0.0 {
            *d = depth;
        }
    }
}

impl SensorModelParams {
    /// Range checks, reported as `prefix.field`.
    pub fn check(&self, checker: &mut Checker, prefix: &str) {
        let field = |name: &str| format!("{prefix}.{name}");
        checker.range(&field("z_hit"), self.z_hit, 0.0, 1.0);
        checker.range(&field("z_rand"), self.z_rand, 1e-9, 1.0);
        checker.range(&field("sigma_hit_m"), self.sigma_hit_m, 1e-4, 10.0);
        checker.range(&field("min_range_m"), self.min_range_m, 0.0, 100.0);
        checker.range(&field("max_range_m"), self.max_range_m, 0.01, 1000.0);
        checker.require(
            &field("max_range_m"),
            self.max_range_m > self.min_range_m,
            "must exceed min_range_m",
        );
        checker.require(&field("beam_stride"), self.beam_stride >= 1, "must be >= 1");
        if let Some(v) = self.outside_log_likelihood {
            checker.range(&field("outside_log_likelihood"), v, -1e3, 1e3);
        }
        checker.range(&field("likelihood_scale"), self.likelihood_scale, 0.0, 10.0);
    }

    /// Per-beam log-likelihood at distance `d_m` from the nearest obstacle.
    fn log_likelihood_at(&self, d_m: f64) -> f64 {
        let sigma = self.sigma_hit_m;
        let gauss =
            (-0.5 * (d_m / sigma).powi(2)).exp() / (sigma * (2.0 * std::f64::consts::PI).sqrt());
        (self.z_hit * gauss + self.z_rand / self.max_range_m).ln()
    }
}

/// Why a likelihood field could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LikelihoodFieldError {
    /// The distance array does not hold `width * height` cells.
    #[error("distance field has {actual} cells, but {width} x {height} needs {expected}")]
    SizeMismatch {
        /// Grid width, cells.
        width: usize,
        /// Grid height, cells.
        height: usize,
        /// `width * height`.
        expected: usize,
        /// Length of the array given.
        actual: usize,
    },
    /// Origin or resolution not finite, or resolution not positive.
    #[error(
        "grid geometry is not usable: origin ({origin_x_m}, {origin_y_m}), resolution {resolution_m}"
    )]
    BadGeometry {
        /// Origin x, m.
        origin_x_m: f64,
        /// Origin y, m.
        origin_y_m: f64,
        /// Cell size, m.
        resolution_m: f64,
    },
}

/// Widest border of [`LikelihoodField`]'s table, cells.
const MAX_PAD_CELLS: usize = 256;

/// Per-cell beam log-likelihoods, row-major (x fastest, row 0 at the bottom) with a border
/// of `pad` cells on every side that holds the outside-the-map value, so a lookup is a clamp
/// and a load, with no branch. The border is as wide as the longest beam (up to 256 cells):
/// then no endpoint of a particle inside the map falls off the table, and `score` checks that
/// once per particle instead of clamping every beam.
#[derive(Clone, Debug)]
pub struct LikelihoodField {
    table: Vec<f32>,
    /// Border width, cells (>= 1).
    pad: usize,
    /// Row length of `table`: width + 2 pad.
    stride: usize,
    /// Rows of `table`: height + 2 pad.
    rows: usize,
    origin_x_m: f64,
    origin_y_m: f64,
    resolution_m: f64,
    params: SensorModelParams,
}

/// Slots of [`LikelihoodField::rebuild`]'s memo of log-likelihoods by distance (2^10: a few
/// hundred distinct distances rarely share one).
const MEMO_BITS: u32 = 10;
const MEMO_SLOTS: usize = 1 << MEMO_BITS;

impl LikelihoodField {
    /// Builds the table from the distance (m) of each cell centre to the nearest obstacle,
    /// row-major over the cells of `geometry` (its origin is the lower-left corner of cell
    /// (0, 0)). Non-finite or negative distances count as far from everything.
    pub fn new(
        distances_m: &[f32],
        geometry: &GridGeometry,
        params: &SensorModelParams,
    ) -> Result<Self, LikelihoodFieldError> {
        let mut field = Self {
            table: Vec::new(),
            pad: 1,
            stride: 0,
            rows: 0,
            origin_x_m: geometry.origin_x_m,
            origin_y_m: geometry.origin_y_m,
            resolution_m: geometry.resolution_m,
            params: *params,
        };
        field.rebuild(distances_m, geometry, params)?;
        Ok(field)
    }

    /// Rebuilds the table in place from new distances (as [`LikelihoodField::new`] builds
    /// it), reusing its buffer: once grown to a map's size, a rebuild allocates nothing
    /// (SLAM rebuilds the field after every scan it maps). On error the field is unchanged.
    pub fn rebuild(
        &mut self,
        distances_m: &[f32],
        geometry: &GridGeometry,
        params: &SensorModelParams,
    ) -> Result<(), LikelihoodFieldError> {
        let &GridGeometry {
            origin_x_m,
            origin_y_m,
            width,
            height,
            resolution_m,
        } = geometry;
        let expected = width.checked_mul(height);
        if expected != Some(distances_m.len()) {
            return Err(LikelihoodFieldError::SizeMismatch {
                width,
                height,
                expected: expected.unwrap_or(usize::MAX),
                actual: distances_m.len(),
            });
        }
        if !(origin_x_m.is_finite()
            && origin_y_m.is_finite()
            && resolution_m.is_finite()
            && resolution_m > 0.0)
            || width >= i32::MAX as usize - 2 * MAX_PAD_CELLS - 2
            || height >= i32::MAX as usize - 2 * MAX_PAD_CELLS - 2
        {
            return Err(LikelihoodFieldError::BadGeometry {
                origin_x_m,
                origin_y_m,
                resolution_m,
            });
        }
        // Values beyond this floor only come from broken parameters; keep sums finite.
        let floor = -100.0;
        let sanitise = |v: f64| {
            if v.is_finite() {
                v.clamp(floor, 100.0)
            } else {
                floor
            }
        };
        let far = sanitise(params.log_likelihood_at(f64::INFINITY));
        let outside = sanitise(params.outside_log_likelihood.unwrap_or(far)) as f32;
        // The longest beam (plus a lidar mount offset) in cells, and a cell of margin.
        let reach = (params.max_range_m + 0.5) / resolution_m + 2.0;
        let pad = if reach.is_finite() && reach > 1.0 {
            (reach.ceil() as usize).min(MAX_PAD_CELLS)
        } else {
            1
        };
        let (stride, rows) = (width + 2 * pad, height + 2 * pad);
        self.table.clear();
        self.table.resize(stride * rows, outside);
        // A distance transform's distances take few values (square roots of integers, capped):
        // remember each one's log-likelihood by its bits, so that a rebuild takes an exp and a
        // ln per distinct distance, not per cell (they were a third of a SLAM run). The same
        // values, bit for bit; a slot another distance took is computed again.
        let mut memo = [(u32::MAX, 0.0f32); MEMO_SLOTS];
        let mut log_likelihood = |d: f32| {
            let bits = d.to_bits();
            // Fibonacci hashing: the top bits of the product spread nearby floats apart.
            let slot = (bits.wrapping_mul(0x9E37_79B9) >> (32 - MEMO_BITS)) as usize;
            let entry = &mut memo[slot];
            if entry.0 != bits {
                *entry = (
                    bits,
                    sanitise(params.log_likelihood_at(f64::from(d))) as f32,
                );
            }
            entry.1
        };
        for (row, distances) in distances_m.chunks_exact(width.max(1)).enumerate() {
            let out = &mut self.table[(row + pad) * stride + pad..][..width];
            for (cell, &d) in out.iter_mut().zip(distances) {
                // Finite and >= 0 (the bits of NaN, u32::MAX, mark an empty slot).
                *cell = if d.is_finite() && d >= 0.0 {
                    log_likelihood(d)
                } else {
                    far as f32
                };
            }
        }
        self.pad = pad;
        self.stride = stride;
        self.rows = rows;
        self.origin_x_m = origin_x_m;
        self.origin_y_m = origin_y_m;
        self.resolution_m = resolution_m;
        self.params = *params;
        Ok(())
    }

    /// The settings the field was built with.
    pub fn params(&self) -> &SensorModelParams {
        &self.params
    }

    /// Per-beam log-likelihood of a world point (m).
    pub fn log_likelihood_at(&self, x_m: f64, y_m: f64) -> f32 {
        let fx = ((x_m - self.origin_x_m) / self.resolution_m) as f32 + self.pad as f32;
        let fy = ((y_m - self.origin_y_m) / self.resolution_m) as f32 + self.pad as f32;
        self.lookup(fx, fy)
    }

    /// Table value at padded cell coordinates. `as i32` truncates towards zero and saturates
    /// (NaN gives 0): with the offset of `pad` >= 1 cells every point left of or below the
    /// map lands in the border, which holds the outside value.
    #[inline(always)]
    fn lookup(&self, fx: f32, fy: f32) -> f32 {
        let ix = (fx as i32).clamp(0, self.stride as i32 - 1) as usize;
        let iy = (fy as i32).clamp(0, self.rows as i32 - 1) as usize;
        self.table[iy * self.stride + ix]
    }

    /// Fills `out` with the robot-frame endpoints of the valid, subsampled beams of a scan,
    /// in cells. Beams are taken at indices 0, stride, 2 stride, ... of the shortest common
    /// length of `ranges_m` and `angles_rad` (robot-frame directions, mount yaw applied);
    /// a beam is used iff its range is finite and in `(min_range_m, max_range_m]` and its
    /// angle is finite. The mount offset is added here, once per scan.
    pub fn prepare_scan(
        &self,
        out: &mut ScanEndpoints,
        ranges_m: &[f32],
        angles_rad: &[f32],
        mount: &LidarMount,
    ) {
        out.xs_cells.clear();
        out.ys_cells.clear();
        out.reach_cells = 0.0;
        let inv_res = 1.0 / self.resolution_m;
        let (min_r, max_r) = (self.params.min_range_m, self.params.max_range_m);
        let (mx, my) = (mount.x_m, mount.y_m);
        if !(mx.is_finite() && my.is_finite()) {
            return;
        }
        let stride = self.params.beam_stride.max(1);
        for (&range, &angle) in ranges_m.iter().zip(angles_rad).step_by(stride) {
            let r = f64::from(range);
            let a = f64::from(angle);
            if !(r.is_finite() && a.is_finite() && r > min_r && r <= max_r) {
                continue;
            }
            let (s, c) = a.sin_cos();
            let (ex, ey) = (
                ((mx + r * c) * inv_res) as f32,
                ((my + r * s) * inv_res) as f32,
            );
            out.xs_cells.push(ex);
            out.ys_cells.push(ey);
            out.reach_cells = out.reach_cells.max(ex.abs() + ey.abs());
        }
    }

    /// Summed per-beam log-likelihood of the scan seen from pose (x, y, theta) (m, m, rad).
    /// One sin/cos per pose; per beam one rotation, translation and load (and a clamp only
    /// for a particle whose scan may leave the table). Four
    /// accumulators in a fixed order: the result depends on the pose and scan only.
    #[inline]
    // The crate's one `unsafe` block (see the SAFETY note in the loop).
    #[allow(unsafe_code)]
    pub fn score(&self, beams: &ScanEndpoints, x_m: f32, y_m: f32, theta_rad: f32) -> f32 {
        let (s, c) = theta_rad.sin_cos();
        let pad = self.pad as f32;
        let px = ((f64::from(x_m) - self.origin_x_m) / self.resolution_m) as f32 + pad;
        let py = ((f64::from(y_m) - self.origin_y_m) / self.resolution_m) as f32 + pad;
        let n = beams.xs_cells.len().min(beams.ys_cells.len());
        let (bx, by) = (&beams.xs_cells[..n], &beams.ys_cells[..n]);
        let mut acc = [0.0f32; 4];
        let mut bx4 = bx.chunks_exact(4);
        let mut by4 = by.chunks_exact(4);
        // Every endpoint lies within `reach_cells` (L1, so whatever the heading; the margin of
        // 2 covers f32 rounding) of (px, py). When that whole square is on the table, which
        // the wide border makes the rule for particles inside the map, no beam needs a clamp.
        // NaN positions or headings fail the test.
        let reach = beams.reach_cells + 2.0;
        let on_table = s.is_finite()
            && c.is_finite()
            && px - reach >= 0.0
            && py - reach >= 0.0
            && px + reach < self.stride as f32
            && py + reach < self.rows as f32;
        if on_table {
            for (qx, qy) in (&mut bx4).zip(&mut by4) {
                for lane in 0..4 {
                    let fx = px + c * qx[lane] - s * qy[lane];
                    let fy = py + s * qx[lane] + c * qy[lane];
                    // SAFETY: `on_table` holds, so fx and fy are finite and in
                    // [0, stride) x [0, rows), well inside i32: the conversion is exact
                    // truncation, the same cell as `lookup` gives. The saturating `as`
                    // cast gives the same cells but costs 35-55 % of the whole sensor model
                    // (its checks keep the four lanes from vectorising; measured with
                    // `botlab bench`: 326-338 us against 502-571 us for 1,000 particles).
                    let (ix, iy): (i32, i32) =
                        unsafe { (fx.to_int_unchecked(), fy.to_int_unchecked()) };
                    acc[lane] += self.table[iy as usize * self.stride + ix as usize];
                }
            }
        } else {
            for (qx, qy) in (&mut bx4).zip(&mut by4) {
                for lane in 0..4 {
                    let fx = px + c * qx[lane] - s * qy[lane];
                    let fy = py + s * qx[lane] + c * qy[lane];
                    acc[lane] += self.lookup(fx, fy);
                }
            }
        }
        for (&ex, &ey) in bx4.remainder().iter().zip(by4.remainder()) {
            acc[0] += self.lookup(px + c * ex - s * ey, py + s * ex + c * ey);
        }
        (acc[0] + acc[1]) + (acc[2] + acc[3])
    }
}

/// One scan's beam endpoints in the robot frame, in cells, reused between scans.
#[derive(Clone, Debug, Default)]
pub struct ScanEndpoints {
    xs_cells: Vec<f32>,
    ys_cells: Vec<f32>,
    /// The largest `|x| + |y|` of the endpoints, cells: no rotation moves one farther.
    reach_cells: f32,
}

impl ScanEndpoints {
    /// Number of beams used.
    pub fn len(&self) -> usize {
        self.xs_cells.len()
    }

    /// No usable beam.
    pub fn is_empty(&self) -> bool {
        self.xs_cells.is_empty()
    }
}

/// What one sensor update did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorUpdate {
    /// Beams scored per particle.
    pub beams_used: usize,
    /// The prior-weighted mean over particles of the per-beam geometric-mean likelihood
    /// `exp(log_likelihood / beams_used)`: the scan's fit, independent of the beam count,
    /// for augmented MCL's averages. `None` when no beam (or no particle) was used.
    pub mean_beam_likelihood: Option<f64>,
}

/// Scores every particle against the scan and updates the log-weights (one thread).
pub fn sensor_update(
    set: &mut ParticleSet,
    field: &LikelihoodField,
    beams: &ScanEndpoints,
) -> SensorUpdate {
    set.log_likelihoods.resize(set.len(), 0.0);
    for (((out, &x), &y), &theta) in set
        .log_likelihoods
        .iter_mut()
        .zip(&set.xs)
        .zip(&set.ys)
        .zip(&set.thetas)
    {
        *out = field.score(beams, x, y, theta);
    }
    apply_log_likelihoods(set, field, beams.len())
}

/// Particles per rayon task: large enough to amortise the task, small enough to balance.
const PARALLEL_CHUNK: usize = 256;

/// As [`sensor_update`], with the particles scored in chunks on the current rayon pool
/// (run it inside `ThreadPool::install` to choose the threads). Each particle's score is
/// computed exactly as in the sequential version, and the weight update is sequential, so
/// the result is identical for any number of threads.
pub fn sensor_update_parallel(
    set: &mut ParticleSet,
    field: &LikelihoodField,
    beams: &ScanEndpoints,
) -> SensorUpdate {
    set.log_likelihoods.resize(set.len(), 0.0);
    let ParticleSet {
        xs,
        ys,
        thetas,
        log_likelihoods,
        ..
    } = set;
    log_likelihoods
        .par_chunks_mut(PARALLEL_CHUNK)
        .zip(xs.par_chunks(PARALLEL_CHUNK))
        .zip(ys.par_chunks(PARALLEL_CHUNK))
        .zip(thetas.par_chunks(PARALLEL_CHUNK))
        .for_each(|(((out, xs), ys), thetas)| {
            for (((o, &x), &y), &theta) in out.iter_mut().zip(xs).zip(ys).zip(thetas) {
                *o = field.score(beams, x, y, theta);
            }
        });
    apply_log_likelihoods(set, field, beams.len())
}

/// Adds the scaled log-likelihoods to the log-weights and renormalises.
fn apply_log_likelihoods(
    set: &mut ParticleSet,
    field: &LikelihoodField,
    beams_used: usize,
) -> SensorUpdate {
    if beams_used == 0 || set.is_empty() {
        return SensorUpdate {
            beams_used,
            mean_beam_likelihood: None,
        };
    }
    let scale = field.params.likelihood_scale;
    let scale = if scale.is_finite() && scale >= 0.0 {
        scale
    } else {
        1.0
    };
    let per_beam = 1.0 / beams_used as f64;
    let mut mean = 0.0;
    for (lw, &ll) in set.log_weights.iter_mut().zip(&set.log_likelihoods) {
        let ll = f64::from(ll);
        mean += lw.exp() * (ll * per_beam).exp();
        *lw = (*lw + scale * ll).max(MIN_LOG_WEIGHT);
    }
    set.normalise_log_weights();
    SensorUpdate {
        beams_used,
        mean_beam_likelihood: mean.is_finite().then_some(mean),
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::algorithms::raycast::{cast_ray, tests::room};
    use crate::map::OccupancyGrid;

    /// Brute-force distance (m) from each cell centre to the nearest occupied cell centre.
    pub(crate) fn brute_force_distances(grid: &OccupancyGrid) -> Vec<f32> {
        let occupied: Vec<(i64, i64)> = (0..grid.height as i64)
            .flat_map(|y| (0..grid.width as i64).map(move |x| (x, y)))
            .filter(|&(x, y)| grid.is_occupied(x, y))
            .collect();
        let mut out = Vec::with_capacity(grid.width * grid.height);
        for y in 0..grid.height as i64 {
            for x in 0..grid.width as i64 {
                let d2 = occupied
                    .iter()
                    .map(|&(ox, oy)| ((ox - x).pow(2) + (oy - y).pow(2)) as f64)
                    .fold(f64::INFINITY, f64::min);
                out.push((d2.sqrt() * grid.resolution_m) as f32);
            }
        }
        out
    }

    pub(crate) fn field_of(grid: &OccupancyGrid, params: &SensorModelParams) -> LikelihoodField {
        let d = brute_force_distances(grid);
        LikelihoodField::new(&d, grid.geometry(), params).expect("sizes match")
    }

    /// A 2 m room with a box inside so that no pose is symmetric to another.
    pub(crate) fn asymmetric_room() -> OccupancyGrid {
        let mut grid = room();
        for x in 8..14 {
            for y in 25..29 {
                grid.set(x, y, 127);
            }
        }
        grid
    }

    pub(crate) fn cast_scan(
        grid: &OccupancyGrid,
        pose: (f64, f64, f64),
        beams: usize,
    ) -> (Vec<f32>, Vec<f32>) {
        let angles: Vec<f32> = (0..beams)
            .map(|i| {
                crate::geometry::wrap_angle(-(i as f64) * std::f64::consts::TAU / beams as f64)
                    as f32
            })
            .collect();
        let ranges = angles
            .iter()
            .map(|&a| {
                cast_ray(grid, pose.0, pose.1, pose.2 + f64::from(a), 12.0).unwrap_or(0.0) as f32
            })
            .collect();
        (ranges, angles)
    }

    const NO_MOUNT: LidarMount = LidarMount {
        x_m: 0.0,
        y_m: 0.0,
        yaw_rad: 0.0,
    };

    #[test]
    fn obstacle_cells_take_their_depth_and_free_cells_keep_their_distance() {
        // A 3-cell wall (cells 0-2, free side at cell 3) and a free cell 2 cells out.
        let mut distances = [0.0, 0.0, 0.0, 0.05, 0.1];
        let depths = [0.15, 0.1, 0.05, 0.0, 0.0];
        use_depth_inside_obstacles(&mut distances, &depths);
        assert_eq!(distances, [0.15, 0.1, 0.05, 0.05, 0.1]);
        // The face's cells score alike from both sides; deeper in scores worse.
        let p = SensorModelParams::default();
        assert_eq!(
            p.log_likelihood_at(f64::from(distances[2])),
            p.log_likelihood_at(f64::from(distances[3]))
        );
        assert!(p.log_likelihood_at(f64::from(distances[0])) < p.log_likelihood_at(0.05));
        // Shorter depth lists change only the cells they cover.
        let mut short = [0.0, 0.0];
        use_depth_inside_obstacles(&mut short, &[0.2]);
        assert_eq!(short, [0.2, 0.0]);
    }

    #[test]
    fn true_pose_scores_higher_than_offset_poses() {
        let grid = asymmetric_room();
        let params = SensorModelParams {
            beam_stride: 1,
            ..Default::default()
        };
        let field = field_of(&grid, &params);
        let truth = (0.1, -0.2, 0.3);
        let (ranges, angles) = cast_scan(&grid, truth, 360);
        let mut beams = ScanEndpoints::default();
        field.prepare_scan(&mut beams, &ranges, &angles, &NO_MOUNT);
        assert!(beams.len() > 300, "{}", beams.len());
        let score = |x: f64, y: f64, t: f64| field.score(&beams, x as f32, y as f32, t as f32);
        let best = score(truth.0, truth.1, truth.2);
        let five_deg = 5f64.to_radians();
        for (dx, dy, dt) in [
            (0.1, 0.0, 0.0),
            (-0.1, 0.0, 0.0),
            (0.0, 0.1, 0.0),
            (0.0, -0.1, 0.0),
            (0.07, 0.07, 0.0),
            (0.0, 0.0, five_deg),
            (0.0, 0.0, -five_deg),
        ] {
            let other = score(truth.0 + dx, truth.1 + dy, truth.2 + dt);
            assert!(
                best > other + 10.0,
                "offset ({dx}, {dy}, {dt}): {best} vs {other}"
            );
        }
    }

    /// `score` as the clamped per-beam lookup everywhere, in the same summation order.
    fn clamped_score(field: &LikelihoodField, beams: &ScanEndpoints, pose: (f32, f32, f32)) -> f32 {
        let (s, c) = pose.2.sin_cos();
        let pad = field.pad as f32;
        let px = ((f64::from(pose.0) - field.origin_x_m) / field.resolution_m) as f32 + pad;
        let py = ((f64::from(pose.1) - field.origin_y_m) / field.resolution_m) as f32 + pad;
        let mut acc = [0.0f32; 4];
        let four = beams.len() / 4 * 4;
        for i in 0..beams.len() {
            let (ex, ey) = (beams.xs_cells[i], beams.ys_cells[i]);
            acc[if i < four { i % 4 } else { 0 }] +=
                field.lookup(px + c * ex - s * ey, py + s * ex + c * ey);
        }
        (acc[0] + acc[1]) + (acc[2] + acc[3])
    }

    #[test]
    fn unclamped_scores_equal_clamped_ones_everywhere() {
        use rand::{RngExt, SeedableRng};
        let grid = asymmetric_room();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        // A long range (beams off the map from everywhere) and a short one (a narrow border).
        for max_range_m in [12.0, 1.5] {
            let params = SensorModelParams {
                beam_stride: 1,
                max_range_m,
                ..Default::default()
            };
            let field = field_of(&grid, &params);
            let (ranges, angles) = cast_scan(&grid, (0.1, -0.2, 0.3), 358);
            let mut beams = ScanEndpoints::default();
            field.prepare_scan(&mut beams, &ranges, &angles, &NO_MOUNT);
            assert!(beams.len() > 300 && beams.len() % 4 != 0, "{}", beams.len());
            let mut poses: Vec<(f32, f32, f32)> = (0..2000)
                .map(|_| {
                    (
                        rng.random_range(-30.0..30.0),
                        rng.random_range(-30.0..30.0),
                        rng.random_range(-7.0..7.0),
                    )
                })
                .collect();
            poses.extend([
                (f32::NAN, 0.0, 0.0),
                (0.0, f32::INFINITY, 0.0),
                (0.0, 0.0, f32::NAN),
                (0.0, 0.0, f32::INFINITY),
                (1e30, -1e30, 0.0),
            ]);
            for pose in poses {
                let (fast, clamped) = (
                    field.score(&beams, pose.0, pose.1, pose.2),
                    clamped_score(&field, &beams, pose),
                );
                assert_eq!(
                    fast.to_bits(),
                    clamped.to_bits(),
                    "{pose:?}: {fast} vs {clamped}"
                );
            }
        }
    }

    #[test]
    fn lidar_mount_offset_is_applied() {
        let grid = asymmetric_room();
        let params = SensorModelParams {
            beam_stride: 1,
            ..Default::default()
        };
        let field = field_of(&grid, &params);
        // The lidar sits 0.1 m ahead of the robot centre; the robot faces +y.
        let robot = (0.0, -0.3, std::f64::consts::FRAC_PI_2);
        let (ranges, angles) = cast_scan(&grid, (0.0, -0.2, robot.2), 360);
        let mount = LidarMount {
            x_m: 0.1,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        let mut beams = ScanEndpoints::default();
        field.prepare_scan(&mut beams, &ranges, &angles, &mount);
        let at_robot = field.score(&beams, robot.0 as f32, robot.1 as f32, robot.2 as f32);
        let at_lidar = field.score(&beams, 0.0, -0.2, robot.2 as f32);
        assert!(at_robot > at_lidar + 10.0, "{at_robot} vs {at_lidar}");
    }

    #[test]
    fn invalid_beams_are_skipped_and_lengths_may_differ() {
        let grid = room();
        let field = field_of(
            &grid,
            &SensorModelParams {
                beam_stride: 1,
                ..Default::default()
            },
        );
        let ranges = [0.0, f32::NAN, f32::INFINITY, -1.0, 0.5, 20.0, 0.9, 0.01];
        let angles = [0.0, 0.1, 0.2, 0.3, f32::NAN, 0.5, 0.6];
        let mut beams = ScanEndpoints::default();
        field.prepare_scan(&mut beams, &ranges, &angles, &NO_MOUNT);
        // Only 0.9 at angle 0.6: 0.5 has a NaN angle, 0.01 is below min range and has no angle.
        assert_eq!(beams.len(), 1);
        let stride2 = LikelihoodField {
            params: SensorModelParams {
                beam_stride: 2,
                ..Default::default()
            },
            ..field.clone()
        };
        stride2.prepare_scan(&mut beams, &[0.5; 10], &[0.0; 9], &NO_MOUNT);
        assert_eq!(beams.len(), 5);
    }

    #[test]
    fn outside_the_map_reads_the_configured_value() {
        let grid = room();
        let params = SensorModelParams {
            outside_log_likelihood: Some(-7.5),
            ..Default::default()
        };
        let field = field_of(&grid, &params);
        for (x, y) in [
            (-1.01, 0.0),
            (0.0, -1.01),
            (1.01, 0.0),
            (0.0, 1.2),
            (f64::NAN, 0.0),
            (-1e30, 1e30),
        ] {
            assert_eq!(field.log_likelihood_at(x, y), -7.5, "({x}, {y})");
        }
        // Just inside: a wall cell, the best value.
        let wall = field.log_likelihood_at(-0.99, 0.0);
        let expected = params.log_likelihood_at(0.0) as f32;
        assert!((wall - expected).abs() < 1e-5, "{wall} vs {expected}");
        assert!(field.log_likelihood_at(0.0, 0.0) < wall);
    }

    #[test]
    fn field_rejects_wrong_sizes_and_geometry() {
        let p = SensorModelParams::default();
        assert!(matches!(
            LikelihoodField::new(&[0.0; 5], &GridGeometry::new(0.0, 0.0, 2, 3, 0.05), &p),
            Err(LikelihoodFieldError::SizeMismatch { .. })
        ));
        assert!(
            LikelihoodField::new(&[0.0; 6], &GridGeometry::new(f64::NAN, 0.0, 2, 3, 0.05), &p)
                .is_err()
        );
        assert!(
            LikelihoodField::new(&[0.0; 6], &GridGeometry::new(0.0, 0.0, 2, 3, 0.0), &p).is_err()
        );
        assert!(LikelihoodField::new(&[], &GridGeometry::new(0.0, 0.0, 0, 0, 0.05), &p).is_ok());
    }

    #[test]
    fn every_cell_holds_its_distances_log_likelihood() {
        // Thousands of distinct distances (more than the memo's slots, so that some share a
        // slot), repeated ones, zero, and bad ones: each cell as the formula gives it.
        let p = SensorModelParams::default();
        let (w, h) = (97, 61);
        let distances: Vec<f32> = (0..w * h)
            .map(|i| match i % 7 {
                0 => (i as f32 * 0.37).sqrt() * 0.025,
                1 => 0.0,
                2 => (i % 13) as f32 * 0.05,
                3 if i % 5 == 0 => f32::NAN,
                3 => -1.0,
                _ => i as f32 * 1e-4,
            })
            .collect();
        let field = LikelihoodField::new(&distances, &GridGeometry::new(0.0, 0.0, w, h, 0.05), &p)
            .expect("sizes");
        let sanitise = |v: f64| {
            if v.is_finite() {
                v.clamp(-100.0, 100.0)
            } else {
                -100.0
            }
        };
        let far = sanitise(p.log_likelihood_at(f64::INFINITY)) as f32;
        for (i, &d) in distances.iter().enumerate() {
            let want = if d.is_finite() && d >= 0.0 {
                sanitise(p.log_likelihood_at(f64::from(d))) as f32
            } else {
                far
            };
            let (x, y) = (i % w, i / w);
            let got = field.table[(y + field.pad) * field.stride + field.pad + x];
            assert_eq!(
                got.to_bits(),
                want.to_bits(),
                "cell ({x}, {y}), distance {d}"
            );
        }
    }

    #[test]
    fn rebuild_in_place_equals_a_new_field() {
        let p = SensorModelParams::default();
        let grid = asymmetric_room();
        let d = brute_force_distances(&grid);
        let (w, h) = (grid.width, grid.height);
        let geometry = GridGeometry::new(0.3, -0.2, w, h, 0.05);
        let fresh = LikelihoodField::new(&d, &geometry, &p).expect("sizes match");
        // A field of another size, origin and parameters, rebuilt: the same table as new.
        let other = SensorModelParams {
            max_range_m: 2.0,
            ..p
        };
        let mut field =
            LikelihoodField::new(&[0.5; 12], &GridGeometry::new(1.0, 1.0, 4, 3, 0.1), &other)
                .expect("sizes match");
        field.rebuild(&d, &geometry, &p).expect("sizes match");
        assert_eq!(field.table, fresh.table);
        assert_eq!(
            (field.pad, field.stride, field.rows),
            (fresh.pad, fresh.stride, fresh.rows)
        );
        assert_eq!(
            field.log_likelihood_at(0.4, 0.1),
            fresh.log_likelihood_at(0.4, 0.1)
        );
        // A bad rebuild is refused and leaves the field as it was.
        assert!(field.rebuild(&d[1..], &geometry, &p).is_err());
        assert!(
            field
                .rebuild(&d, &GridGeometry::new(f64::NAN, -0.2, w, h, 0.05), &p)
                .is_err()
        );
        assert_eq!(field.table, fresh.table);
        assert_eq!(field.origin_x_m, 0.3);
    }

    #[test]
    fn parallel_update_is_identical_for_any_thread_count() {
        use rand::{RngExt, SeedableRng};
        let grid = asymmetric_room();
        let field = field_of(&grid, &SensorModelParams::default());
        let (ranges, angles) = cast_scan(&grid, (0.1, -0.2, 0.3), 360);
        let mut beams = ScanEndpoints::default();
        field.prepare_scan(&mut beams, &ranges, &angles, &NO_MOUNT);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let poses: Vec<(f32, f32, f32)> = (0..3000)
            .map(|_| {
                (
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-3.0..3.0),
                )
            })
            .collect();
        let mut reference = ParticleSet::from_poses(poses.iter().copied());
        let expected = sensor_update(&mut reference, &field, &beams);
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("thread pool");
            let mut set = ParticleSet::from_poses(poses.iter().copied());
            let update = pool.install(|| sensor_update_parallel(&mut set, &field, &beams));
            assert_eq!(update, expected, "{threads} threads");
            assert_eq!(
                set.log_weights(),
                reference.log_weights(),
                "{threads} threads"
            );
        }
    }
}
