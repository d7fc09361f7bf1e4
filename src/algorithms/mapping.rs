//! Occupancy mapping: one lidar scan integrated into a log-odds [`OccupancyGrid`].
//!
//! Each beam is traced from the lidar's origin at the robot pose of the beam's own time (so a
//! scan taken while moving is not smeared) to its endpoint with the ray walker (its mapper
//! form, `SegmentMarker`, same clipping and stepping rule in integer arithmetic): the cells
//! it crosses get the miss increment (free), the endpoint's cell the hit increment (occupied).
//! The beams of a scan are set up a batch at a time and then walked in order, which gives the
//! same grid as marking each beam in turn (tested).
//! As in the BotLab report and its reference code, every beam updates its cells on its own: a
//! cell crossed by several beams of one scan gets several misses (near the robot, where beams
//! crowd, free space firms up faster; a cell is never both hit and missed by one beam).

use crate::algorithms::ray_walk::{SegmentMarker, SegmentPlan};
use crate::config::{Checker, LidarMount};
use crate::geometry::{Pose2, wrap_angle};
use crate::map::OccupancyGrid;
use serde::{Deserialize, Serialize};

/// A return's endpoint is taken this far beyond the measured range, m, so that a range that
/// ends exactly on a wall's face (as a ray cast gives) marks the wall, not the free cell in
/// front of it, whatever the rounding of the endpoint. Far below any lidar's resolution.
const ENDPOINT_NUDGE_M: f64 = 1e-6;

/// Mapper parameters (the Map stage's part of `slam.ron`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MappingParams {
    /// Log-odds added to a beam's endpoint cell, >= 0.
    pub hit_log_odds: i8,
    /// Log-odds subtracted from each cell a beam crosses before its endpoint, >= 0.
    pub miss_log_odds: i8,
    /// Ranges at or below this (but above 0) are ignored: too close to trust, m.
    pub min_range_m: f64,
    /// Ranges beyond this are treated as no return, m.
    pub max_range_m: f64,
    /// A no-return beam marks free the cells up to this distance; 0 disables, m.
    pub no_return_free_range_m: f64,
    /// The hit is marked this far beyond the measured range (the cells before it are free), m.
    /// With zero-mean range noise half the returns from a surface end short of it: where the
    /// surface lies near a cell boundary, the cell in front of it collects as many hits as
    /// misses, turns occupied, and the wall grows a cell towards the robot. The likelihood field
    /// is flat inside that thickened wall (5 cm of free play per wall), so SLAM localizes against
    /// it loosely and builds the next walls from the drifted pose. About twice the range noise
    /// puts nearly every return from a surface into the cell behind it.
    #[serde(default)]
    pub hit_depth_m: f64,
}

impl Default for MappingParams {
    /// BotLab's hit and miss odds (3 and 1), the simulated RPLidar's range limits, and no
    /// free marking from no-return beams.
    fn default() -> Self {
        MappingParams {
            hit_log_odds: 3,
            miss_log_odds: 1,
            min_range_m: 0.15,
            max_range_m: 8.0,
            no_return_free_range_m: 0.0,
            hit_depth_m: 0.0,
        }
    }
}

impl MappingParams {
    /// Range checks, with fields named `{prefix}.field` (the particle filter's style).
    pub fn check(&self, checker: &mut Checker, prefix: &str) {
        let field = |name: &str| format!("{prefix}.{name}");
        for (name, value) in [
            ("hit_log_odds", self.hit_log_odds),
            ("miss_log_odds", self.miss_log_odds),
        ] {
            checker.range(&field(name), f64::from(value), 0.0, f64::from(i8::MAX));
        }
        for (name, value) in [
            ("min_range_m", self.min_range_m),
            ("max_range_m", self.max_range_m),
            ("no_return_free_range_m", self.no_return_free_range_m),
            ("hit_depth_m", self.hit_depth_m),
        ] {
            checker.range(&field(name), value, 0.0, f64::MAX);
        }
        checker.require(
            &field("max_range_m"),
            self.max_range_m > self.min_range_m,
            &format!(
                "{} must be greater than min_range_m ({})",
                self.max_range_m, self.min_range_m
            ),
        );
    }
}

/// The robot pose (odometry or estimate, in the map's frame) at each beam of a scan.
#[derive(Clone, Copy, Debug)]
pub enum BeamPoses<'a> {
    /// Every beam from one pose (a robot at rest, or no correction wanted).
    Fixed(Pose2),
    /// One pose per beam.
    PerBeam(&'a [Pose2]),
    /// The poses at two instants, interpolated at each beam's time (clamped to the interval):
    /// the usual moving-scan correction, from the pose history at the first and last beam.
    Interpolated {
        /// Time of `start`, s (the scan's schedule clock).
        start_s: f64,
        /// Pose at `start_s`.
        start: Pose2,
        /// Time of `end`, s.
        end_s: f64,
        /// Pose at `end_s`.
        end: Pose2,
        /// Each beam's time, s.
        times_s: &'a [f64],
    },
}

impl BeamPoses<'_> {
    /// How many beams these poses cover.
    fn len(&self) -> usize {
        match self {
            BeamPoses::Fixed(_) => usize::MAX,
            BeamPoses::PerBeam(poses) => poses.len(),
            BeamPoses::Interpolated { times_s, .. } => times_s.len(),
        }
    }

    /// The pose of beam `i` (`i < self.len()`).
    fn pose(&self, i: usize) -> Pose2 {
        match *self {
            BeamPoses::Fixed(pose) => pose,
            BeamPoses::PerBeam(poses) => poses[i],
            BeamPoses::Interpolated {
                start_s,
                start,
                end_s,
                end,
                times_s,
            } => {
                let span = end_s - start_s;
                let fraction = (times_s[i] - start_s) / span;
                // NaN (a zero span or bad times) falls back to the start pose.
                let fraction = if fraction.is_finite() {
                    fraction.clamp(0.0, 1.0)
                } else {
                    0.0
                };
                start.interpolate(&end, fraction)
            }
        }
    }
}

impl BeamPoses<'_> {
    /// The pose of beam `i` as [`BeamPoses::pose`] gives it, but with the heading unwrapped
    /// (for sines and cosines only), the heading change `turn_rad` (the wrapped difference of
    /// `end` and `start`) and `inverse_span` (1 / (end_s - start_s)) computed once per scan: no
    /// `rem_euclid` or division per beam.
    fn unwrapped_pose(&self, i: usize, turn_rad: f64, inverse_span: f64) -> Pose2 {
        match *self {
            BeamPoses::Interpolated {
                start_s,
                start,
                end,
                times_s,
                ..
            } => {
                let fraction = (times_s[i] - start_s) * inverse_span;
                let u = if fraction.is_finite() {
                    fraction.clamp(0.0, 1.0)
                } else {
                    0.0
                };
                Pose2 {
                    x_m: start.x_m + u * (end.x_m - start.x_m),
                    y_m: start.y_m + u * (end.y_m - start.y_m),
                    theta_rad: start.theta_rad + u * turn_rad,
                }
            }
            _ => self.pose(i),
        }
    }
}

/// `(sin, cos)` of an angle, computed in f32.
fn unit(angle_rad: f64) -> (f64, f64) {
    let (sin, cos) = (angle_rad as f32).sin_cos();
    (f64::from(sin), f64::from(cos))
}

/// `(sin, cos)` of a small angle by the first `TERMS` (at most 5) terms of its Taylor series,
/// in nested (Horner) form, with no call. With 5 terms (to the 11th and 10th power) within
/// 3e-8 at 1 rad ([`SMALL_TURN_RAD`]) and 1e-11 at 0.5; with 3 (to the 7th and 6th power)
/// within 4e-10 at [`SHORT_SERIES_TURN_RAD`] (3 nm at 8 m). f32 sines: 6e-8.
fn small_unit<const TERMS: usize>(angle_rad: f64) -> (f64, f64) {
    // Reciprocals as constants: a division per term would cost more than the sine.
    const S: [f64; 5] = [1.0 / 6.0, 1.0 / 20.0, 1.0 / 42.0, 1.0 / 72.0, 1.0 / 110.0];
    const C: [f64; 5] = [1.0 / 2.0, 1.0 / 12.0, 1.0 / 30.0, 1.0 / 56.0, 1.0 / 90.0];
    let a2 = angle_rad * angle_rad;
    let series = |k: &[f64; 5]| {
        let mut term = 1.0;
        for &k in k[..TERMS].iter().rev() {
            term = 1.0 - a2 * k * term;
        }
        term
    };
    (angle_rad * series(&S), series(&C))
}

/// Largest heading change over one scan for which [`small_unit`] with 3 terms turns the beams
/// (a usual scan: 0.25 rad in a tenth of a second is 2.5 rad/s).
const SHORT_SERIES_TURN_RAD: f64 = 0.25;

/// Largest heading change over one scan for which [`small_unit`] rotates the beams (a robot
/// turning faster takes a sine per beam).
const SMALL_TURN_RAD: f64 = 1.0;

/// `a` rotated by `b`, both `(sin, cos)`: the `(sin, cos)` of the sum of their angles.
fn rotate((sin_a, cos_a): (f64, f64), (sin_b, cos_b): (f64, f64)) -> (f64, f64) {
    (sin_a * cos_b + cos_a * sin_b, cos_a * cos_b - sin_a * sin_b)
}

/// A scan's beam angles in the robot frame with each one's `(sin, cos)`, so that the mapper
/// turns each beam by its pose's heading with four multiplications instead of a sine. A
/// lidar's angles repeat from one revolution to the next (the simulated lidar's exactly), so
/// [`BeamDirections::update`] recomputes only what changed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BeamDirections {
    angles_rad: Vec<f32>,
    units: Vec<(f64, f64)>,
}

impl BeamDirections {
    /// The directions of `angles_rad`.
    pub fn new(angles_rad: &[f32]) -> Self {
        let mut directions = Self::default();
        directions.update(angles_rad);
        directions
    }

    /// Take the angles `angles_rad`, computing the sines of those that changed (bit for bit);
    /// once grown to a scan's length, allocates nothing.
    pub fn update(&mut self, angles_rad: &[f32]) {
        self.angles_rad.truncate(angles_rad.len());
        self.units.truncate(angles_rad.len());
        for (i, &angle) in angles_rad.iter().enumerate() {
            match self.angles_rad.get(i) {
                Some(old) if old.to_bits() == angle.to_bits() => {}
                Some(_) => {
                    self.angles_rad[i] = angle;
                    self.units[i] = unit(f64::from(angle));
                }
                None => {
                    self.angles_rad.push(angle);
                    self.units.push(unit(f64::from(angle)));
                }
            }
        }
    }

    /// The number of beams.
    pub fn len(&self) -> usize {
        self.angles_rad.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.angles_rad.is_empty()
    }
}

/// The robot's position and heading `(sin, cos)` at beams `first..` of moving poses (one
/// entry of `position` and `heading` each), the start heading turned by a `TERMS`-term series;
/// the tuple holds the scan's heading change, `1 / (end_s - start_s)`, and the start heading
/// as an angle and as `(sin, cos)`.
#[inline(always)]
fn moving_beams<const TERMS: usize>(
    poses: &BeamPoses<'_>,
    first: usize,
    (turn_rad, inverse_span, start_rad, start_heading): (f64, f64, f64, (f64, f64)),
    position: &mut [(f64, f64)],
    heading: &mut [(f64, f64)],
) {
    for (k, (position, heading)) in position.iter_mut().zip(heading).enumerate() {
        let pose = poses.unwrapped_pose(first + k, turn_rad, inverse_span);
        *position = (pose.x_m, pose.y_m);
        *heading = rotate(
            start_heading,
            small_unit::<TERMS>(pose.theta_rad - start_rad),
        );
    }
}

/// What [`integrate_scan`] did with the beams.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ScanIntegration {
    /// Beams with a return: free along the ray, occupied at the end.
    pub returns: usize,
    /// No-return beams (0.0 or beyond max range), free up to `no_return_free_range_m`.
    pub no_returns: usize,
    /// Beams ignored: NaN, infinite, negative, at or below min range, or a non-finite pose.
    pub ignored: usize,
}

/// Integrates one scan into `grid`. `ranges_m[i]` and `directions`' angle i are beam i's
/// range and direction in the robot frame (the scan contract of `LidarScan`); the beam starts at
/// the lidar's origin (`mount`) seen from `poses`' pose of beam i. Mismatched lengths use the
/// shortest. Bad beams and poses are skipped, never a panic; only cells inside the grid change,
/// by saturating additions. Allocates nothing.
pub fn integrate_scan(
    grid: &mut OccupancyGrid,
    ranges_m: &[f32],
    directions: &BeamDirections,
    mount: &LidarMount,
    poses: BeamPoses<'_>,
    params: &MappingParams,
) -> ScanIntegration {
    let beams = ranges_m.len().min(directions.len()).min(poses.len());
    let hit = params.hit_log_odds.max(0);
    let miss = params.miss_log_odds.max(0);
    let hit_depth = if params.hit_depth_m.is_finite() {
        params.hit_depth_m.max(0.0)
    } else {
        0.0
    };
    let geometry = *grid.geometry();
    let cells = grid.cells.as_mut_slice();
    let mut outcome = ScanIntegration::default();
    let (turn_rad, inverse_span) = match poses {
        BeamPoses::Interpolated {
            start,
            end,
            start_s,
            end_s,
            ..
        } => (
            wrap_angle(end.theta_rad - start.theta_rad),
            1.0 / (end_s - start_s),
        ),
        _ => (0.0, 0.0),
    };
    // Each beam's heading as (sin, cos): one sine per scan for a fixed pose, the start heading
    // turned by a series for a moving one, a sine per beam for arbitrary poses. f32 sines are
    // plenty here (under a micrometre at 8 m) and cost half of f64 ones.
    let start_heading = match poses {
        BeamPoses::Fixed(pose) => unit(pose.theta_rad),
        BeamPoses::Interpolated { start, .. } => unit(start.theta_rad),
        BeamPoses::PerBeam(_) => (0.0, 1.0),
    };
    let series = turn_rad.abs() <= SMALL_TURN_RAD;
    let short_series = turn_rad.abs() <= SHORT_SERIES_TURN_RAD;
    let free = params.no_return_free_range_m;
    let marker = SegmentMarker::new(&geometry, miss);
    let planned_walk = marker.plans(cells.len());
    // A batch of beams at a time, in short passes: each pass's beams are independent of each
    // other, so the processor overlaps many of them instead of waiting out one beam's long chain
    // of arithmetic (pose, heading, end points, plan) between two walks. The walks then run in
    // beam order, so the result is that of marking each beam in turn.
    const BATCH: usize = 32;
    let mut reach = [0.0f64; BATCH];
    let mut hits = [None; BATCH];
    let mut position = [(0.0f64, 0.0f64); BATCH];
    let mut heading = [(0.0f64, 1.0f64); BATCH];
    let mut segments = [((0.0f64, 0.0f64), (0.0f64, 0.0f64)); BATCH];
    let mut plans = [(SegmentPlan::EMPTY, None); BATCH];
    for first in (0..beams).step_by(BATCH) {
        let n = (beams - first).min(BATCH);
        // Where the robot was at each beam, and its heading as (sin, cos).
        match poses {
            BeamPoses::Fixed(pose) => {
                position[..n].fill((pose.x_m, pose.y_m));
                heading[..n].fill(start_heading);
            }
            BeamPoses::Interpolated { start, .. } if short_series => moving_beams::<3>(
                &poses,
                first,
                (turn_rad, inverse_span, start.theta_rad, start_heading),
                &mut position[..n],
                &mut heading[..n],
            ),
            BeamPoses::Interpolated { start, .. } if series => moving_beams::<5>(
                &poses,
                first,
                (turn_rad, inverse_span, start.theta_rad, start_heading),
                &mut position[..n],
                &mut heading[..n],
            ),
            _ => {
                for k in 0..n {
                    let pose = poses.unwrapped_pose(first + k, turn_rad, inverse_span);
                    position[k] = (pose.x_m, pose.y_m);
                    heading[k] = unit(pose.theta_rad);
                }
            }
        }
        // What each beam marks: free up to `reach` (0: nothing), and a hit at its end or not.
        for k in 0..n {
            let i = first + k;
            let range = f64::from(ranges_m[i]);
            let usable = range.is_finite()
                && range >= 0.0
                && directions.angles_rad[i].is_finite()
                && position[k].0.is_finite()
                && position[k].1.is_finite()
                && heading[k].0.is_finite()
                && heading[k].1.is_finite();
            let is_return = range > params.min_range_m && range <= params.max_range_m;
            let is_no_return = range == 0.0 || range > params.max_range_m;
            (reach[k], hits[k]) = if !usable || !(is_return || is_no_return) {
                outcome.ignored += 1;
                (0.0, None)
            } else if is_return {
                outcome.returns += 1;
                (range + hit_depth + ENDPOINT_NUDGE_M, Some(hit))
            } else {
                outcome.no_returns += 1;
                (free.max(0.0), None)
            };
        }
        // Each beam from the lidar's origin to its end point.
        for k in 0..n {
            let (heading_sin, heading_cos) = heading[k];
            let origin = (
                position[k].0 + heading_cos * mount.x_m - heading_sin * mount.y_m,
                position[k].1 + heading_sin * mount.x_m + heading_cos * mount.y_m,
            );
            let (sin, cos) = rotate(heading[k], directions.units[first + k]);
            segments[k] = (
                origin,
                (origin.0 + reach[k] * cos, origin.1 + reach[k] * sin),
            );
        }
        let mut planned = 0;
        for k in 0..n {
            // Never NaN: the range and depth are finite, `free.max(0.0)` is a number.
            if reach[k] <= 0.0 {
                continue;
            }
            let (origin, end) = segments[k];
            if !planned_walk {
                marker.mark(cells, origin, end, hits[k]);
            } else if marker.plan(origin, end, &mut plans[planned].0) {
                plans[planned].1 = hits[k];
                planned += 1;
            }
        }
        for (plan, hit) in &plans[..planned] {
            marker.apply(cells, plan, *hit);
        }
    }
    outcome
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::raycast::{cast_ray, tests::room};
    use crate::map::CellClass;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    const NO_MOUNT: LidarMount = LidarMount {
        x_m: 0.0,
        y_m: 0.0,
        yaw_rad: 0.0,
    };

    fn params() -> MappingParams {
        MappingParams {
            hit_log_odds: 5,
            miss_log_odds: 2,
            min_range_m: 0.1,
            max_range_m: 3.0,
            no_return_free_range_m: 0.0,
            hit_depth_m: 0.0,
        }
    }

    /// 4 m x 4 m of 0.1 m cells centred on the origin, all unknown.
    fn empty() -> OccupancyGrid {
        OccupancyGrid::new(-2.0, -2.0, 40, 40, 0.1)
    }

    fn changed(g: &OccupancyGrid) -> Vec<((usize, usize), i8)> {
        g.iter_cells()
            .filter(|(_, v)| **v != 0)
            .map(|(xy, v)| (xy, *v))
            .collect()
    }

    #[test]
    fn one_beam_frees_the_ray_and_marks_the_end() {
        let mut g = empty();
        // From (0.05, 0.05) (cell (20, 20)) along +x for 1.0 m: ends in cell (30, 20).
        let out = integrate_scan(
            &mut g,
            &[1.0],
            &BeamDirections::new(&[0.0]),
            &NO_MOUNT,
            BeamPoses::Fixed(Pose2::new(0.05, 0.05, 0.0)),
            &params(),
        );
        assert_eq!(
            out,
            ScanIntegration {
                returns: 1,
                no_returns: 0,
                ignored: 0
            }
        );
        let want: Vec<_> = (20..30)
            .map(|x| ((x, 20), -2))
            .chain([((30, 20), 5)])
            .collect();
        assert_eq!(changed(&g), want);
    }

    #[test]
    fn a_hit_depth_keeps_short_returns_out_of_the_cell_before_the_wall() {
        // A wall face at x = 1.0 m (the boundary of cells 29 and 30), seen from (0.05, 0.05)
        // along +x: true range 0.95 m. Range noise makes returns 1 cm short and 1 cm long.
        let ranges = [0.94f32, 0.96];
        let angles = [0.0f32, 0.0];
        let pose = BeamPoses::Fixed(Pose2::new(0.05, 0.05, 0.0));
        // At the endpoint: the short return hits cell 29, which then holds as many hits as
        // misses and turns occupied: the wall grows a cell towards the robot.
        let mut at_endpoint = empty();
        integrate_scan(
            &mut at_endpoint,
            &ranges,
            &BeamDirections::new(&angles),
            &NO_MOUNT,
            pose,
            &params(),
        );
        assert!(at_endpoint.get(29, 20) > 0, "{}", at_endpoint.get(29, 20));
        // 2 cm deeper: both hits in cell 30, cell 29 free.
        let deep = MappingParams {
            hit_depth_m: 0.02,
            ..params()
        };
        let mut g = empty();
        integrate_scan(
            &mut g,
            &ranges,
            &BeamDirections::new(&angles),
            &NO_MOUNT,
            pose,
            &deep,
        );
        assert_eq!(g.get(30, 20), 10);
        assert_eq!(g.get(29, 20), -4);
        assert_eq!(g.get(31, 20), 0);
    }

    #[test]
    fn beam_starts_at_the_mount_and_turns_with_the_pose() {
        let mut g = empty();
        let mount = LidarMount {
            x_m: 0.5,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        // Robot at (0.05, 0.05) facing +y: the lidar is at (0.05, 0.55); a beam to the robot's
        // left (+pi/2 in the robot frame) points to -x.
        integrate_scan(
            &mut g,
            &[0.5],
            &BeamDirections::new(&[(PI / 2.0) as f32]),
            &mount,
            BeamPoses::Fixed(Pose2::new(0.05, 0.05, PI / 2.0)),
            &params(),
        );
        let want: Vec<_> = [((15, 25), 5)]
            .into_iter()
            .chain((16..21).map(|x| ((x, 25), -2)))
            .collect();
        assert_eq!(changed(&g), want);
    }

    #[test]
    fn no_returns_and_bad_beams() {
        let mut g = empty();
        let pose = BeamPoses::Fixed(Pose2::new(0.05, 0.05, 0.0));
        // No return and beyond max range, free marking disabled: nothing changes.
        let out = integrate_scan(
            &mut g,
            &[0.0, 3.5],
            &BeamDirections::new(&[0.0, 1.0]),
            &NO_MOUNT,
            pose,
            &params(),
        );
        assert_eq!((out.no_returns, out.ignored), (2, 0));
        assert!(changed(&g).is_empty());
        // Enabled: free up to 0.5 m, nothing occupied.
        let free = MappingParams {
            no_return_free_range_m: 0.5,
            ..params()
        };
        integrate_scan(
            &mut g,
            &[0.0],
            &BeamDirections::new(&[0.0]),
            &NO_MOUNT,
            pose,
            &free,
        );
        let want: Vec<_> = (20..26).map(|x| ((x, 20), -2)).collect();
        assert_eq!(changed(&g), want);
        let before = g.clone();
        integrate_scan(
            &mut g,
            &[5.0],
            &BeamDirections::new(&[(PI / 2.0) as f32]),
            &NO_MOUNT,
            pose,
            &free,
        );
        assert_eq!(
            changed(&g).len(),
            before.iter().filter(|v| **v != 0).count() + 5
        );
        // NaN, infinities, negative, too close, NaN angle, NaN pose: ignored.
        let before = g.clone();
        let out = integrate_scan(
            &mut g,
            &[f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -1.0, 0.05, 1.0],
            &BeamDirections::new(&[0.0, 0.0, 0.0, 0.0, 0.0, f32::NAN]),
            &NO_MOUNT,
            pose,
            &params(),
        );
        assert_eq!(out.ignored, 6);
        let nan_pose = BeamPoses::Fixed(Pose2 {
            x_m: f64::NAN,
            y_m: 0.0,
            theta_rad: 0.0,
        });
        assert_eq!(
            integrate_scan(
                &mut g,
                &[1.0],
                &BeamDirections::new(&[0.0]),
                &NO_MOUNT,
                nan_pose,
                &params()
            )
            .ignored,
            1
        );
        assert_eq!(g, before);
        // Mismatched lengths: the shortest wins; empty scans do nothing.
        let out = integrate_scan(
            &mut g,
            &[1.0, 1.0, 1.0],
            &BeamDirections::new(&[0.0]),
            &NO_MOUNT,
            pose,
            &params(),
        );
        assert_eq!(out.returns, 1);
        let out = integrate_scan(
            &mut g,
            &[],
            &BeamDirections::new(&[]),
            &NO_MOUNT,
            pose,
            &params(),
        );
        assert_eq!(out, ScanIntegration::default());
    }

    #[test]
    fn each_beam_uses_its_own_pose() {
        let p = params();
        // Two beams straight up (robot facing +x, beam at +pi/2), 0.5 m, taken while the robot
        // moved 1 m along x: their endpoints are 1 m apart.
        let up = (PI / 2.0) as f32;
        let start = Pose2::new(-0.45, 0.05, 0.0);
        let end = Pose2::new(0.55, 0.05, 0.0);
        let mut interpolated = empty();
        integrate_scan(
            &mut interpolated,
            &[0.5, 0.5, 0.5],
            &BeamDirections::new(&[up, up, up]),
            &NO_MOUNT,
            BeamPoses::Interpolated {
                start_s: 10.0,
                start,
                end_s: 10.2,
                end,
                times_s: &[10.0, 10.1, 10.2],
            },
            &p,
        );
        let hits: Vec<_> = interpolated
            .iter_cells()
            .filter(|(_, v)| **v > 0)
            .map(|(xy, _)| xy)
            .collect();
        assert_eq!(hits, vec![(15, 25), (20, 25), (25, 25)]);
        let mut per_beam = empty();
        let mid = Pose2::new(0.05, 0.05, 0.0);
        integrate_scan(
            &mut per_beam,
            &[0.5, 0.5, 0.5],
            &BeamDirections::new(&[up, up, up]),
            &NO_MOUNT,
            BeamPoses::PerBeam(&[start, mid, end]),
            &p,
        );
        assert_eq!(per_beam, interpolated);
        // Heading interpolates along the shorter arc across +-pi.
        let q = BeamPoses::Interpolated {
            start_s: 0.0,
            start: Pose2::new(0.0, 0.0, PI - 0.1),
            end_s: 1.0,
            end: Pose2::new(2.0, 0.0, -PI + 0.1),
            times_s: &[0.5],
        }
        .pose(0);
        assert!((q.x_m - 1.0).abs() < 1e-12);
        assert!((q.theta_rad.abs() - PI).abs() < 1e-9, "{}", q.theta_rad);
    }

    #[test]
    fn small_turns_rotate_as_sines_do() {
        for i in -100..=100 {
            let a = f64::from(i) / 100.0 * SMALL_TURN_RAD;
            let (sin, cos) = small_unit::<5>(a);
            assert!(
                (sin - a.sin()).abs() < 3e-8 && (cos - a.cos()).abs() < 3e-8,
                "{a}"
            );
            if a.abs() <= 0.5 {
                assert!(
                    (sin - a.sin()).abs() < 1e-11 && (cos - a.cos()).abs() < 1e-11,
                    "{a}"
                );
            }
            let a = a * SHORT_SERIES_TURN_RAD / SMALL_TURN_RAD;
            let (sin, cos) = small_unit::<3>(a);
            assert!(
                (sin - a.sin()).abs() < 4e-10 && (cos - a.cos()).abs() < 4e-10,
                "{a}"
            );
        }
        let r = rotate(small_unit::<5>(0.3), small_unit::<5>(-0.2));
        assert!((r.0 - 0.1f64.sin()).abs() < 1e-12 && (r.1 - 0.1f64.cos()).abs() < 1e-12);
    }

    #[test]
    fn log_odds_saturate() {
        let mut g = empty();
        let pose = BeamPoses::Fixed(Pose2::new(0.05, 0.05, 0.0));
        let strong = MappingParams {
            hit_log_odds: 100,
            miss_log_odds: 100,
            ..params()
        };
        for _ in 0..3 {
            integrate_scan(
                &mut g,
                &[1.0],
                &BeamDirections::new(&[0.0]),
                &NO_MOUNT,
                pose,
                &strong,
            );
        }
        assert_eq!(g.get(30, 20), 127);
        assert_eq!(g.get(25, 20), -128);
    }

    #[test]
    fn a_scan_of_the_room_maps_its_walls() {
        let world = room();
        let pose = Pose2::new(0.13, -0.21, 0.4);
        let beams = 360;
        let angles: Vec<f32> = (0..beams)
            .map(|i| wrap_angle(-(i as f64) * 2.0 * PI / beams as f64) as f32)
            .collect();
        let ranges: Vec<f32> = angles
            .iter()
            .map(|&a| {
                cast_ray(
                    &world,
                    pose.x_m,
                    pose.y_m,
                    pose.theta_rad + f64::from(a),
                    5.0,
                )
                .map_or(0.0, |r| r as f32)
            })
            .collect();
        let mut map = OccupancyGrid::new(-1.0, -1.0, 40, 40, 0.05);
        let p = MappingParams {
            max_range_m: 5.0,
            ..params()
        };
        let out = integrate_scan(
            &mut map,
            &ranges,
            &BeamDirections::new(&angles),
            &NO_MOUNT,
            BeamPoses::Fixed(pose),
            &p,
        );
        assert_eq!(out.returns, beams);
        for ((x, y), &v) in map.iter_cells() {
            let (x, y) = (x as i64, y as i64);
            match CellClass::of(v) {
                CellClass::Occupied => assert!(world.is_occupied(x, y), "({x}, {y})"),
                CellClass::Free => assert!(!world.is_occupied(x, y), "({x}, {y})"),
                CellClass::Unknown => {}
            }
        }
        // Every interior cell next to the robot is free; most wall cells are seen.
        assert!(map.get(22, 15) < 0);
        let walls_seen = map.iter().filter(|&&v| v > 0).count();
        assert!(walls_seen > 100, "{walls_seen}");
    }

    proptest! {
        /// Arbitrary scans and poses never panic, keep the grid's shape, and change only cells
        /// within reach of some beam origin.
        #[test]
        fn arbitrary_scans_are_safe(
            ranges in proptest::collection::vec(
                prop_oneof![any::<f32>(), -1.0f32..5.0, Just(0.0f32), Just(f32::NAN), Just(f32::INFINITY)],
                0..40),
            angles in proptest::collection::vec(any::<f32>(), 0..40),
            poses in proptest::collection::vec(
                (prop_oneof![-3.0f64..3.0, any::<f64>()], -3.0f64..3.0, any::<f64>()), 0..40),
            interpolate_poses in any::<bool>(),
            times in proptest::collection::vec(prop_oneof![0.0f64..1.0, any::<f64>()], 0..40),
            hit in any::<i8>(), miss in any::<i8>(), free in prop_oneof![Just(0.0f64), 0.0f64..2.0, any::<f64>()],
            depth in prop_oneof![Just(0.0f64), 0.0f64..0.1, any::<f64>()],
        ) {
            let mut g = OccupancyGrid::new(-1.0, -1.0, 20, 20, 0.1);
            let before = g.clone();
            let poses: Vec<Pose2> = poses.iter().map(|&(x, y, t)| Pose2 { x_m: x, y_m: y, theta_rad: t }).collect();
            let beam_poses = if interpolate_poses && poses.len() >= 2 {
                BeamPoses::Interpolated { start_s: 0.0, start: poses[0], end_s: 1.0, end: poses[1], times_s: &times }
            } else {
                BeamPoses::PerBeam(&poses)
            };
            let p = MappingParams { hit_log_odds: hit, miss_log_odds: miss, min_range_m: 0.1, max_range_m: 3.0, no_return_free_range_m: free, hit_depth_m: depth };
            let mount = LidarMount { x_m: 0.1, y_m: -0.05, yaw_rad: 0.0 };
            let out = integrate_scan(&mut g, &ranges, &BeamDirections::new(&angles), &mount, beam_poses, &p);
            let beams = ranges.len().min(angles.len()).min(match beam_poses {
                BeamPoses::Interpolated { .. } => times.len(),
                _ => poses.len(),
            });
            prop_assert_eq!(out.returns + out.no_returns + out.ignored, beams);
            prop_assert_eq!(g.geometry, before.geometry);
            prop_assert_eq!(g.cells.len(), 400);
            // A return marks up to its range plus the hit depth (max range 3 m), a no-return beam
            // up to the free range.
            let depth_reach = if depth.is_finite() { depth.max(0.0) } else { 0.0 };
            let reach = (3.0 + depth_reach).max(if free.is_finite() { free } else { 0.0 }) + 0.2;
            let origins: Vec<(f64, f64)> = (0..beams)
                .map(|i| beam_poses.pose(i).transform_point(0.1, -0.05))
                .collect();
            for ((x, y), &v) in g.iter_cells() {
                if v != 0 {
                    let (cx, cy) = g.cell_center(x as i64, y as i64);
                    prop_assert!(
                        origins.iter().any(|o| (o.0 - cx).hypot(o.1 - cy) <= reach),
                        "cell ({}, {}) changed out of reach", x, y
                    );
                    // Negative increments are clamped to 0: a cell only moves the expected way.
                    if hit <= 0 { prop_assert!(v <= 0); }
                    if miss <= 0 { prop_assert!(v >= 0); }
                }
            }
        }

        /// A scan marks the grid exactly as its beams do one at a time, in order: planning the
        /// beams in batches changes nothing, across batch boundaries, where beams cross the same
        /// cells, where hits and misses saturate one cell, and where beams leave the grid.
        #[test]
        fn a_scan_marks_as_its_beams_one_by_one(
            ranges in proptest::collection::vec(
                prop_oneof![0.0f32..4.0, Just(0.0f32), Just(f32::NAN)], 33..100),
            first_angle in -3.2f32..3.2,
            x in -2.5f64..2.5, y in -2.5f64..2.5, theta in -3.2f64..3.2,
            hit in 0i8..=127, miss in 0i8..=127, free in prop_oneof![Just(0.0f64), 0.0f64..3.0],
        ) {
            let angles: Vec<f32> = (0..ranges.len())
                .map(|i| first_angle - i as f32 * 0.07)
                .collect();
            let p = MappingParams { hit_log_odds: hit, miss_log_odds: miss, min_range_m: 0.1, max_range_m: 3.0, no_return_free_range_m: free, hit_depth_m: 0.0 };
            let mount = LidarMount { x_m: 0.1, y_m: -0.05, yaw_rad: 0.0 };
            let pose = BeamPoses::Fixed(Pose2::new(x, y, theta));
            let mut whole = empty();
            integrate_scan(&mut whole, &ranges, &BeamDirections::new(&angles), &mount, pose, &p);
            let mut one_by_one = empty();
            for i in 0..ranges.len() {
                let beam = BeamDirections::new(&angles[i..=i]);
                integrate_scan(&mut one_by_one, &ranges[i..=i], &beam, &mount, pose, &p);
            }
            prop_assert_eq!(whole.cells, one_by_one.cells);
        }
    }
}
