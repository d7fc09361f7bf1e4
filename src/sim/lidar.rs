//! Simulated RPLidar: beams spread in time over each revolution, cast from the true pose at
//! their own instant, so a moving robot's scan is skewed as on the real sensor. The scans obey
//! the contract of [`LidarScan`]: clockwise acquisition order, every beam kept (0.0 and
//! quality 0 for no return), robot-frame angles, each beam's own time.

use crate::algorithms::ray_walk::walk_segment;
use crate::components::LidarScan;
use crate::config::{LidarModel, LidarMount};
use crate::geometry::{Pose2, wrap_angle};
use crate::map::OccupancyGrid;
use crate::sim::crates::cast_to_crates;
use crate::sim::metrics::SimLidarCoverage;
use crate::worlds::footprint::Footprint;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::f64::consts::TAU;
use std::ops::ControlFlow;

/// Quality the simulated lidar reports for a return (the RPLidar's scale is 0..63; 47 is the
/// protocol spec's worked example of a clean return).
pub const RETURN_QUALITY: u8 = 47;

/// How far past the entry point a hit is looked up, in cells: the ray enters the wall cell
/// exactly on its boundary, where rounding could pick the free cell before it.
const ENDPOINT_NUDGE_CELLS: f64 = 1e-3;

/// Distance (m) from `(x_m, y_m)` along `angle_rad` to the first solid world cell
/// ([`crate::sim::collision::is_solid`]: a wall or an unknown cell) within `max_range_m`,
/// where the ray enters it (0 when it starts in one); a ray that leaves the grid ends where it
/// leaves, the outside being solid too. None when the range ends in free cells.
pub fn cast_to_solid(
    world: &OccupancyGrid,
    x_m: f64,
    y_m: f64,
    angle_rad: f64,
    max_range_m: f64,
) -> Option<f64> {
    if world.cell_of(x_m, y_m).is_none() {
        return Some(0.0);
    }
    let (dy, dx) = angle_rad.sin_cos();
    let end = (x_m + max_range_m * dx, y_m + max_range_m * dy);
    let mut hit = None;
    let _ = walk_segment(world.geometry(), (x_m, y_m), end, |cell| {
        if world
            .cells
            .get(cell.index)
            .is_some_and(|&v| crate::sim::collision::is_solid(v))
        {
            hit = Some(cell.entry_m);
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    });
    if hit.is_none() && world.cell_of(end.0, end.1).is_none() {
        // Where the ray leaves the grid's box: the nearest of the two sides it heads for.
        let (x0, y0) = (world.origin_x_m, world.origin_y_m);
        let (x1, y1) = (x0 + world.width_m(), y0 + world.height_m());
        let to_side = |p: f64, d: f64, low: f64, high: f64| {
            if d > 0.0 {
                (high - p) / d
            } else if d < 0.0 {
                (low - p) / d
            } else {
                f64::INFINITY
            }
        };
        let exit = to_side(x_m, dx, x0, x1).min(to_side(y_m, dy, y0, y1));
        hit = Some(exit.clamp(0.0, max_range_m));
    }
    hit
}

/// Revolution in progress.
#[derive(Clone, Debug, Default)]
pub struct SimLidar {
    revolution_start_s: f64,
    next_beam: u32,
    building: LidarScan,
    sequence: u64,
}

impl SimLidar {
    /// Cast every beam whose time falls in `(.., until_s]` from `pose`; returns a finished
    /// revolution when one completes.
    pub fn advance(
        &mut self,
        until_s: f64,
        pose: &Pose2,
        world: &OccupancyGrid,
        model: &LidarModel,
        mount: &LidarMount,
        rng: &mut ChaCha8Rng,
    ) -> Option<LidarScan> {
        self.advance_recording(until_s, pose, world, &[], model, mount, rng, None)
    }

    /// [`SimLidar::advance`] in a world with `crates` standing in it (they block the beams as
    /// walls do), also marking in `coverage` (over `world`'s cells) the wall cell each
    /// reported return truly ended on (the cell hit, not the noisy endpoint; dropped and
    /// out-of-range beams, and returns from a crate, mark nothing).
    #[allow(clippy::too_many_arguments)]
    pub fn advance_recording(
        &mut self,
        until_s: f64,
        pose: &Pose2,
        world: &OccupancyGrid,
        crates: &[Footprint],
        model: &LidarModel,
        mount: &LidarMount,
        rng: &mut ChaCha8Rng,
        mut coverage: Option<&mut SimLidarCoverage>,
    ) -> Option<LidarScan> {
        let beams = model.beams_per_revolution.max(1);
        let beam_period = 1.0 / (model.rotation_rate_hz * f64::from(beams));
        let mut finished = None;
        loop {
            let t = self.revolution_start_s + f64::from(self.next_beam) * beam_period;
            if t > until_s {
                break;
            }
            // The lidar turns clockwise seen from above: beam k is k steps clockwise of the mark.
            let cw = f64::from(self.next_beam) * TAU / f64::from(beams);
            let angle_robot = wrap_angle(mount.yaw_rad - cw);
            let (sx, sy) = pose.transform_point(mount.x_m, mount.y_m);
            let heading = pose.theta_rad + angle_robot;
            let wall = cast_to_solid(world, sx, sy, heading, model.max_range_m);
            let on_crate = cast_to_crates(crates, sx, sy, heading, model.max_range_m)
                .filter(|&c| wall.is_none_or(|w| c < w));
            let hit = on_crate.or(wall);
            let dropped =
                model.dropout_probability > 0.0 && rng.random_bool(model.dropout_probability);
            let range = match hit {
                Some(r) if !dropped => {
                    let noisy = r + model.range_noise_std_m * rng.sample::<f64, _>(StandardNormal);
                    if noisy >= model.min_range_m && noisy <= model.max_range_m {
                        noisy
                    } else {
                        0.0
                    }
                }
                _ => 0.0,
            };
            if range > 0.0
                && on_crate.is_none()
                && let (Some(coverage), Some(true_range)) = (coverage.as_deref_mut(), hit)
            {
                // The ray enters the wall cell at `true_range`: a hair further is inside it.
                let inside = true_range + ENDPOINT_NUDGE_CELLS * world.resolution_m;
                let (dy, dx) = heading.sin_cos();
                coverage.mark_point(world, sx + inside * dx, sy + inside * dy);
            }
            let range = range as f32;
            self.building.ranges_m.push(range);
            self.building
                .quality
                .push(if range > 0.0 { RETURN_QUALITY } else { 0 });
            self.building.angles_rad.push(wrap_angle_f32(angle_robot));
            self.building.times_s.push(t);
            self.next_beam += 1;
            if self.next_beam >= beams {
                self.sequence += 1;
                let mut scan = std::mem::take(&mut self.building);
                scan.sequence = self.sequence;
                finished = Some(scan);
                self.revolution_start_s += f64::from(beams) * beam_period;
                self.next_beam = 0;
            }
        }
        finished
    }
}

/// An angle wrapped to [-pi, pi) in f64, then as f32 still in [-pi, pi): rounding to f32 can
/// land exactly on +pi (f32 pi > f64 pi), which is folded onto -pi.
fn wrap_angle_f32(angle_rad: f64) -> f32 {
    let a = wrap_angle(angle_rad) as f32;
    if a >= std::f32::consts::PI {
        a - std::f32::consts::TAU
    } else {
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ray caster's 2 m x 2 m walled room, its inside known free.
    fn room() -> OccupancyGrid {
        let mut grid = crate::algorithms::raycast::tests::room();
        for v in grid.cells.iter_mut().filter(|v| **v == 0) {
            *v = -127;
        }
        grid
    }

    #[test]
    fn unknown_cells_and_the_outside_return_as_walls() {
        let mut grid = room();
        // An unknown cell at x 0.50..0.55 in the row of y = 0; the east wall is at 0.95.
        grid.set(30, 20, 0);
        let r = cast_to_solid(&grid, 0.0, 0.01, 0.0, 5.0).expect("hit");
        assert!((r - 0.5).abs() < 1e-9, "{r}");
        // Open the west wall's row: the ray leaves the grid at x = -1.
        grid.set(0, 20, -127);
        let r = cast_to_solid(&grid, 0.0, 0.01, std::f64::consts::PI, 5.0).expect("hit");
        assert!((r - 1.0).abs() < 1e-9, "{r}");
        assert_eq!(cast_to_solid(&grid, 0.0, 0.01, 0.0, 0.4), None, "in range");
        assert_eq!(cast_to_solid(&grid, 3.0, 0.0, 0.0, 5.0), Some(0.0));
        // The ray caster of the maps (mapping, filters) still passes unknown cells.
        let through = crate::algorithms::raycast::cast_ray(&grid, 0.0, 0.01, 0.0, 5.0);
        assert!((through.expect("hit") - 0.95).abs() < 1e-9);
    }
    use rand::SeedableRng;

    fn model() -> LidarModel {
        LidarModel {
            rotation_rate_hz: 5.0,
            beams_per_revolution: 100,
            range_noise_std_m: 0.0,
            dropout_probability: 0.0,
            max_range_m: 8.0,
            min_range_m: 0.1,
        }
    }

    #[test]
    fn one_revolution_per_period_with_clockwise_beams_in_robot_frame() {
        let mut lidar = SimLidar::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mount = LidarMount {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        let (world, model) = (room(), model());
        let mut scans = Vec::new();
        for k in 1..=50 {
            let t = k as f64 * 0.02;
            if let Some(s) = lidar.advance(t, &Pose2::default(), &world, &model, &mount, &mut rng) {
                scans.push(s);
            }
        }
        assert_eq!(scans.len(), 5, "5 Hz for 1 s");
        let scan = &scans[0];
        assert_eq!(scan.len(), 100);
        // Beam 25 is a quarter turn clockwise: the robot's right, -pi/2.
        assert!((f64::from(scan.angles_rad[25]) + std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        assert!((f64::from(scan.ranges_m[0]) - 0.95).abs() < 1e-6);
        assert!(
            scan.times_s.windows(2).all(|w| w[1] > w[0]),
            "beams spread in time"
        );
        assert!((scan.times_s[99] - scan.times_s[0] - 0.198).abs() < 1e-9);
        assert_eq!(scan.check_contract(), Ok(()));
        assert!(scan.quality.iter().all(|&q| q == RETURN_QUALITY));
    }

    #[test]
    fn dropouts_and_max_range_give_zero() {
        let mut lidar = SimLidar::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mount = LidarMount {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        let m = LidarModel {
            dropout_probability: 1.0,
            ..model()
        };
        let scan = lidar
            .advance(0.2, &Pose2::default(), &room(), &m, &mount, &mut rng)
            .expect("one revolution");
        assert!(scan.ranges_m.iter().all(|&r| r == 0.0));
        assert!(scan.quality.iter().all(|&q| q == 0));
        assert_eq!(scan.check_contract(), Ok(()));
        let m = LidarModel {
            max_range_m: 0.5,
            ..model()
        };
        let scan = SimLidar::default()
            .advance(0.2, &Pose2::default(), &room(), &m, &mount, &mut rng)
            .expect("one revolution");
        assert!(scan.ranges_m.iter().all(|&r| r == 0.0));
    }

    #[test]
    fn coverage_marks_the_wall_cells_the_returns_ended_on() {
        let mount = LidarMount {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        let world = room();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut coverage = SimLidarCoverage::for_world(&world);
        let scan = SimLidar::default()
            .advance_recording(
                0.2,
                &Pose2::default(),
                &world,
                &[],
                &model(),
                &mount,
                &mut rng,
                Some(&mut coverage),
            )
            .expect("one revolution");
        assert!(scan.ranges_m.iter().all(|&r| r > 0.0));
        // Straight ahead the beam enters the east wall (column 39) in row 20.
        assert!(coverage.is_seen(39, 20));
        assert!(!coverage.is_seen(38, 20), "the free cell before the wall");
        let marked: Vec<(i64, i64)> = (0..40)
            .flat_map(|y| (0..40).map(move |x| (x, y)))
            .filter(|&(x, y)| coverage.is_seen(x, y))
            .collect();
        assert!(marked.iter().all(|&(x, y)| world.is_occupied(x, y)));
        // 100 beams over the four walls: few share a cell (only near the corners).
        assert!(marked.len() > 80, "{} cells", marked.len());

        let dropped = LidarModel {
            dropout_probability: 1.0,
            ..model()
        };
        let mut none = SimLidarCoverage::for_world(&world);
        SimLidar::default().advance_recording(
            0.2,
            &Pose2::default(),
            &world,
            &[],
            &dropped,
            &mount,
            &mut rng,
            Some(&mut none),
        );
        assert_eq!(none.count(), 0, "dropped beams saw nothing");
    }

    #[test]
    fn a_crate_blocks_the_beams_and_is_not_counted_as_wall_coverage() {
        let mount = LidarMount {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        let world = room();
        let crates = [Footprint::new(Pose2::new(0.5, 0.0, 0.0), 0.12)];
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut coverage = SimLidarCoverage::for_world(&world);
        let scan = SimLidar::default()
            .advance_recording(
                0.2,
                &Pose2::default(),
                &world,
                &crates,
                &model(),
                &mount,
                &mut rng,
                Some(&mut coverage),
            )
            .expect("one revolution");
        // Straight ahead the crate's face at 0.44 m, not the east wall at 0.95 m.
        assert!(
            (f64::from(scan.ranges_m[0]) - 0.44).abs() < 1e-6,
            "{}",
            scan.ranges_m[0]
        );
        assert!(
            !coverage.is_seen(39, 20),
            "the wall behind the crate is not seen"
        );
        // Away from the crate the beams are those of the empty room.
        let empty = SimLidar::default()
            .advance(0.2, &Pose2::default(), &world, &model(), &mount, &mut rng)
            .expect("one revolution");
        assert_eq!(scan.ranges_m[25..75], empty.ranges_m[25..75]);
        assert_ne!(scan.ranges_m[0], empty.ranges_m[0]);
    }
}
