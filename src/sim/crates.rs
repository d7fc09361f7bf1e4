//! The world's crates as the simulator knows them: where each stands (or that the fork
//! carries it), and what they block.
//!
//! * Every crate not on the fork blocks the lidar and the robot's disc, exactly (an oriented
//!   square, [`Footprint`]), a stacked one too: the lidar's plane is low enough to see a
//!   crate on the floor, and a stack is at least that.
//! * A crate on the fork is carried in front of the robot, its pose locked to the robot's. It
//!   blocks neither the lidar (mounted above the fork) nor the robot, and is not checked
//!   against the walls: the simulator lets a carried crate pass through walls and crates.
//! * The fork (`sim.ron`'s [`ForkModel`]): when the tines rise off the floor with a floor
//!   crate's near face in the pickup box, the crate (and whatever is stacked on it) is
//!   lifted; the servo's load rises by `crate_load_permille` per crate carried. When the
//!   tines come down to what is under the lifted crate's centre (the floor, or the top of a
//!   crate there), it is put down there: stacked on that crate, or on the floor. The tines
//!   may then pass through the crate below (not modelled).

use crate::config::ForkModel;
use crate::geometry::{Pose2, wrap_angle};
use crate::worlds::CratePlacement;
use crate::worlds::footprint::Footprint;
use bevy_ecs::prelude::Resource;
use std::f64::consts::FRAC_PI_2;

/// Tines this close to the floor, or to what a crate is put down on, are down, m.
pub const FORK_DOWN_M: f64 = 0.005;
/// Largest angle between a crate's near face and the fork for it to be lifted, rad.
pub const MAX_PICKUP_SKEW_RAD: f64 = 0.35;

/// One crate: its placement in the world file (id, side, tag) and where it is now.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimCrate {
    /// As the world file placed it.
    pub placement: CratePlacement,
    /// Its centre and heading now.
    pub pose: Pose2,
    /// Height of its bottom above the floor, m (0 on the floor, a crate's side on a crate).
    pub z_m: f64,
    /// The crate it stands on, by id; None on the floor or on the fork.
    pub on: Option<u32>,
    /// On the fork.
    pub carried: bool,
}

impl SimCrate {
    /// Its footprint now.
    pub fn footprint(&self) -> Footprint {
        Footprint::new(self.pose, self.placement.size_m)
    }

    fn top_m(&self) -> f64 {
        self.z_m + self.placement.size_m
    }
}

/// What the fork carries: crate indices, each one's pose in the robot's frame and height
/// above the tines.
#[derive(Clone, Debug, PartialEq)]
struct Load {
    crates: Vec<(usize, Pose2, f64)>,
}

/// The crates of the simulated world (truth: the simulator, outputs and tests only).
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct SimCrates {
    /// Every crate, in the world file's order.
    pub crates: Vec<SimCrate>,
    /// The footprints of the crates not on the fork: what blocks the lidar and the robot.
    obstacles: Vec<Footprint>,
    load: Option<Load>,
    /// The tines' height at the last update, m.
    fork_height_m: f64,
}

impl SimCrates {
    /// The crates of a world, on the floor where placed.
    pub fn new(placements: &[CratePlacement]) -> Self {
        let crates = placements
            .iter()
            .map(|&placement| SimCrate {
                placement,
                pose: Pose2::new(placement.x, placement.y, placement.yaw),
                z_m: 0.0,
                on: None,
                carried: false,
            })
            .collect();
        let mut all = Self {
            crates,
            ..Self::default()
        };
        all.update_obstacles();
        all
    }

    /// What blocks the lidar and the robot's disc.
    pub fn obstacles(&self) -> &[Footprint] {
        &self.obstacles
    }

    /// Whether a disc at the point overlaps a crate not on the fork.
    pub fn blocks_disc(&self, x_m: f64, y_m: f64, radius_m: f64) -> bool {
        self.obstacles
            .iter()
            .any(|f| f.overlaps_disc(x_m, y_m, radius_m))
    }

    /// How many crates the fork carries.
    pub fn carried_count(&self) -> usize {
        self.load.as_ref().map_or(0, |l| l.crates.len())
    }

    fn update_obstacles(&mut self) {
        self.obstacles = self
            .crates
            .iter()
            .filter(|c| !c.carried)
            .map(SimCrate::footprint)
            .collect();
    }

    /// One step of the fork with the robot at `robot` and the tines `fork_height_m` up:
    /// lift, carry or put down crates. Returns the load the crates put on the servo,
    /// per-mille.
    pub fn step_fork(&mut self, robot: &Pose2, fork_height_m: f64, fork: &ForkModel) -> u16 {
        let was = self.fork_height_m;
        self.fork_height_m = fork_height_m;
        match self.load.take() {
            None => {
                if was <= FORK_DOWN_M
                    && fork_height_m > FORK_DOWN_M
                    && let Some(base) = self.crate_on_tines(robot, fork)
                {
                    self.lift(base, robot, fork_height_m);
                }
            }
            Some(load) => {
                let Some(&(base, ..)) = load.crates.first() else {
                    return 0;
                };
                for &(i, local, dz) in &load.crates {
                    self.crates[i].pose = robot.compose(&local);
                    self.crates[i].z_m = fork_height_m + dz;
                }
                let (support, under) = self.support_under(base);
                // Put down only coming down onto what is under it: a load carried in beside
                // a taller stack is not lifted onto it.
                let lowering = fork_height_m < was;
                if lowering && was > support && fork_height_m <= support + FORK_DOWN_M {
                    for &(i, _, dz) in &load.crates {
                        self.crates[i].carried = false;
                        self.crates[i].z_m = support + dz;
                    }
                    self.crates[base].on = under;
                    self.update_obstacles();
                } else {
                    self.load = Some(load);
                }
            }
        }
        let carried = u16::try_from(self.carried_count()).unwrap_or(u16::MAX);
        carried.saturating_mul(fork.crate_load_permille)
    }

    /// The floor crate whose near face is in the pickup box of a robot at `robot`, the
    /// nearest if several.
    pub fn crate_on_tines(&self, robot: &Pose2, fork: &ForkModel) -> Option<usize> {
        self.crates
            .iter()
            .enumerate()
            .filter(|(_, c)| !c.carried && c.z_m == 0.0)
            .filter_map(|(i, c)| {
                near_face_in_box(robot, &c.footprint(), fork).map(|depth| (i, depth))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i)
    }

    /// Lifts crate `base` and everything stacked on it.
    fn lift(&mut self, base: usize, robot: &Pose2, fork_height_m: f64) {
        let mut stack = vec![base];
        let mut k = 0;
        while let Some(&i) = stack.get(k) {
            let id = self.crates[i].placement.id;
            stack.extend(
                self.crates
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| c.on == Some(id))
                    .map(|(j, _)| j),
            );
            k += 1;
        }
        let base_z = self.crates[base].z_m;
        let crates = stack
            .into_iter()
            .map(|i| {
                let c = &mut self.crates[i];
                c.carried = true;
                (i, robot.between(&c.pose), c.z_m - base_z)
            })
            .collect();
        self.crates[base].on = None;
        self.crates[base].z_m = fork_height_m;
        self.load = Some(Load { crates });
        self.update_obstacles();
    }

    /// The height of what is under crate `i`'s centre among the crates not carried (their
    /// top), and which crate that is; the floor (0, None) when none.
    fn support_under(&self, i: usize) -> (f64, Option<u32>) {
        let (x, y) = (self.crates[i].pose.x_m, self.crates[i].pose.y_m);
        self.crates
            .iter()
            .filter(|c| !c.carried && c.footprint().contains(x, y))
            .map(|c| (c.top_m(), Some(c.placement.id)))
            .fold((0.0, None), |best, s| if s.0 > best.0 { s } else { best })
    }
}

/// How deep past the tines' start the near face of `crate_square` lies for a robot at
/// `robot`, when its middle is in the pickup box and the crate is square to the fork
/// (within [`MAX_PICKUP_SKEW_RAD`]); None otherwise.
pub fn near_face_in_box(robot: &Pose2, crate_square: &Footprint, fork: &ForkModel) -> Option<f64> {
    let local = robot.between(&crate_square.pose);
    // The face turned most towards the robot: its normal within 45 degrees of -x.
    let skew =
        wrap_angle(local.theta_rad + FRAC_PI_2 * 0.5).rem_euclid(FRAC_PI_2) - FRAC_PI_2 * 0.5;
    if skew.abs() > MAX_PICKUP_SKEW_RAD {
        return None;
    }
    // Its outward normal points back at the robot, turned by the skew: the face's middle is
    // half a side from the centre that way.
    let (s, c) = skew.sin_cos();
    let face_x = local.x_m - crate_square.half_m * c;
    let face_y = local.y_m - crate_square.half_m * s;
    let depth = face_x - fork.tines_start_m;
    let in_box = (0.0..=fork.pickup_depth_m).contains(&depth) && face_y.abs() <= 0.5 * fork.width_m;
    in_box.then_some(depth)
}

/// The fork's tines' height for a servo at `position` (units), linear from 0 at
/// `lowered_position` to `lift_height_m` at `raised_position`, clamped to that range.
pub fn fork_height_m(position: f64, lowered: u16, raised: u16, lift_height_m: f64) -> f64 {
    let span = f64::from(raised) - f64::from(lowered);
    if span == 0.0 || !position.is_finite() {
        return 0.0;
    }
    ((position - f64::from(lowered)) / span).clamp(0.0, 1.0) * lift_height_m
}

/// Nearest distance along a ray from `(x_m, y_m)` heading `angle_rad` to a crate of
/// `obstacles`, within `max_m`.
pub fn cast_to_crates(
    obstacles: &[Footprint],
    x_m: f64,
    y_m: f64,
    angle_rad: f64,
    max_m: f64,
) -> Option<f64> {
    if obstacles.is_empty() {
        return None;
    }
    let (s, c) = angle_rad.sin_cos();
    let mut best: Option<f64> = None;
    for f in obstacles {
        // Bounding circle first: most crates are off the ray or beyond the nearest hit.
        let (dx, dy) = (f.pose.x_m - x_m, f.pose.y_m - y_m);
        let along = dx * c + dy * s;
        let radius = f.half_m * std::f64::consts::SQRT_2;
        let limit = best.unwrap_or(max_m);
        if (dx * s - dy * c).abs() > radius || along + radius < 0.0 || along - radius > limit {
            continue;
        }
        if let Some(d) = f.ray_entry(x_m, y_m, angle_rad, limit) {
            best = Some(best.map_or(d, |b| b.min(d)));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn placement(id: u32, x: f64, y: f64, yaw: f64) -> CratePlacement {
        CratePlacement {
            id,
            x,
            y,
            yaw,
            size_m: 0.12,
            tag: 10 + id,
        }
    }

    fn fork() -> ForkModel {
        ForkModel::default()
    }

    #[test]
    fn the_pickup_box_takes_a_square_crate_just_ahead_of_the_tines() {
        let f = fork();
        let robot = Pose2::new(1.0, 1.0, FRAC_PI_2);
        // Ahead of a robot facing +y: the near face 0.01 m past the tines' start.
        // `yaw` relative to the robot's heading.
        let at = |ahead: f64, side: f64, yaw: f64| {
            let (x, y) = robot.transform_point(ahead, side);
            Footprint::new(Pose2::new(x, y, robot.theta_rad + yaw), 0.12)
        };
        let depth = near_face_in_box(&robot, &at(0.16, 0.0, 0.0), &f).expect("on the tines");
        assert!((depth - 0.01).abs() < 1e-9, "{depth}");
        // Any face will do: turned by a quarter turn, or a little skewed.
        assert!(near_face_in_box(&robot, &at(0.16, 0.0, FRAC_PI_2), &f).is_some());
        assert!(near_face_in_box(&robot, &at(0.16, 0.0, -FRAC_PI_2 - 0.3), &f).is_some());
        // Skewed by 0.3 rad its nearest corner is closer, but the face's middle is what
        // counts: 0.06 m * cos(0.3) short of the centre.
        let skewed = near_face_in_box(&robot, &at(0.16, 0.0, 0.3), &f).expect("on the tines");
        assert!(
            (skewed - (0.07 - 0.06 * 0.3f64.cos())).abs() < 1e-9,
            "{skewed}"
        );
        // Too skewed, too far, too close, or off to the side.
        assert!(near_face_in_box(&robot, &at(0.16, 0.0, 0.5), &f).is_none());
        assert!(near_face_in_box(&robot, &at(0.22, 0.0, 0.0), &f).is_none());
        assert!(near_face_in_box(&robot, &at(0.14, 0.0, 0.0), &f).is_none());
        assert!(near_face_in_box(&robot, &at(0.16, 0.06, 0.0), &f).is_none());
        assert!(
            near_face_in_box(&robot, &at(-0.16, 0.0, 0.0), &f).is_none(),
            "behind"
        );
    }

    #[test]
    fn the_fork_height_follows_the_servo_between_its_end_positions() {
        assert_eq!(fork_height_m(200.0, 200, 800, 0.15), 0.0);
        assert!((fork_height_m(500.0, 200, 800, 0.15) - 0.075).abs() < 1e-12);
        assert_eq!(fork_height_m(900.0, 200, 800, 0.15), 0.15);
        assert_eq!(fork_height_m(100.0, 200, 800, 0.15), 0.0);
        // A fork mounted the other way round.
        assert!((fork_height_m(500.0, 800, 200, 0.15) - 0.075).abs() < 1e-12);
        assert_eq!(fork_height_m(f64::NAN, 200, 800, 0.15), 0.0);
    }

    /// The fork down, then up to `height`, with the robot at `robot`: the load.
    fn raise(crates: &mut SimCrates, robot: &Pose2, height: f64) -> u16 {
        crates.step_fork(robot, 0.0, &fork());
        let mut load = 0;
        for k in 1..=30 {
            load = crates.step_fork(robot, height * f64::from(k) / 30.0, &fork());
        }
        load
    }

    fn lower(crates: &mut SimCrates, robot: &Pose2, from: f64) -> u16 {
        let mut load = 0;
        for k in (0..30).rev() {
            load = crates.step_fork(robot, from * f64::from(k) / 30.0, &fork());
        }
        load
    }

    #[test]
    fn a_crate_is_lifted_carried_and_put_down_and_stacked() {
        let mut crates =
            SimCrates::new(&[placement(1, 0.16, 0.0, 0.0), placement(2, 1.0, 0.0, 0.0)]);
        let robot = Pose2::new(0.0, 0.0, 0.0);
        assert!(crates.blocks_disc(0.16, 0.1, 0.05));
        assert_eq!(raise(&mut crates, &robot, 0.15), 150, "one crate's load");
        assert!(crates.crates[0].carried && crates.crates[0].z_m == 0.15);
        assert_eq!(
            crates.obstacles().len(),
            1,
            "the carried crate blocks nothing"
        );
        assert!(!crates.blocks_disc(0.16, 0.1, 0.05));
        // Carried along: 0.5 m on and a quarter turn left, the crate keeps its place.
        let moved = Pose2::new(0.5, 0.0, FRAC_PI_2);
        crates.step_fork(&moved, 0.15, &fork());
        let c = crates.crates[0].pose;
        assert!(
            (c.x_m - 0.5).abs() < 1e-9 && (c.y_m - 0.16).abs() < 1e-9,
            "{c:?}"
        );
        // Put down on the floor there.
        assert_eq!(lower(&mut crates, &moved, 0.15), 0);
        assert!(!crates.crates[0].carried && crates.crates[0].z_m == 0.0);
        assert_eq!(crates.crates[0].on, None);
        assert!(crates.blocks_disc(0.5, 0.16, 0.05));
        // A raise with nothing on the tines lifts nothing.
        let nowhere = Pose2::new(0.0, -1.0, 0.0);
        assert_eq!(raise(&mut crates, &nowhere, 0.15), 0);
        lower(&mut crates, &nowhere, 0.15);
        // Crate 1 onto crate 2: lifted from the new place, put down over crate 2.
        let behind_1 = Pose2::new(0.5, 0.0, FRAC_PI_2);
        assert_eq!(raise(&mut crates, &behind_1, 0.15), 150);
        let over_2 = Pose2::new(1.0 - 0.16, 0.0, 0.0);
        crates.step_fork(&over_2, 0.15, &fork());
        lower(&mut crates, &over_2, 0.15);
        let top = crates.crates[0];
        assert!(!top.carried && top.on == Some(2), "{top:?}");
        assert!((top.z_m - 0.12).abs() < 1e-12, "on crate 2's top");
        assert_eq!(crates.obstacles().len(), 2, "a stacked crate still blocks");
        // Lifting the bottom crate takes the stack: twice the load.
        assert_eq!(raise(&mut crates, &over_2, 0.15), 300);
        assert!(crates.crates.iter().all(|c| c.carried));
        assert!((crates.crates[0].z_m - 0.27).abs() < 1e-12);
    }

    #[test]
    fn a_load_is_put_down_only_coming_down_onto_what_is_under_it() {
        // Crate 1 on the floor ahead; a two-high stack (2 on 3) at x = 1.
        let mut crates = SimCrates::new(&[
            placement(1, 0.16, 0.0, 0.0),
            placement(2, 1.0, 0.0, 0.0),
            placement(3, 1.0, 0.0, 0.0),
        ]);
        crates.crates[1].z_m = 0.12;
        crates.crates[1].on = Some(3);
        crates.update_obstacles();
        let robot = Pose2::new(0.0, 0.0, 0.0);
        assert_eq!(raise(&mut crates, &robot, 0.15), 150);
        // Carried in over the stack (top 0.24, above the load's bottom at 0.15): still on the
        // fork, at the fork's height.
        let over = Pose2::new(1.0 - 0.16, 0.0, 0.0);
        crates.step_fork(&over, 0.15, &fork());
        assert!(crates.crates[0].carried && crates.crates[0].z_m == 0.15);
        // Held there, nothing changes either.
        crates.step_fork(&over, 0.15, &fork());
        assert!(crates.crates[0].carried);
        // Away from the stack and lowered: on the floor.
        let clear = Pose2::new(0.0, 1.0, 0.0);
        crates.step_fork(&clear, 0.15, &fork());
        lower(&mut crates, &clear, 0.15);
        assert!(!crates.crates[0].carried && crates.crates[0].z_m == 0.0);
    }

    #[test]
    fn rays_stop_at_the_nearest_crate() {
        let obstacles = [
            Footprint::new(Pose2::new(2.0, 0.0, 0.0), 0.2),
            Footprint::new(Pose2::new(1.0, 0.0, 0.3), 0.2),
            Footprint::new(Pose2::new(1.0, 1.0, 0.0), 0.2),
        ];
        let d = cast_to_crates(&obstacles, 0.0, 0.0, 0.0, 8.0).expect("hits");
        let expected = obstacles[1].ray_entry(0.0, 0.0, 0.0, 8.0).expect("hits");
        assert!((d - expected).abs() < 1e-12 && d < 0.9, "{d}");
        assert_eq!(cast_to_crates(&obstacles, 0.0, 0.0, 0.0, 0.5), None);
        assert_eq!(cast_to_crates(&obstacles, 0.0, 0.0, -1.0, 8.0), None);
        assert_eq!(cast_to_crates(&[], 0.0, 0.0, 0.0, 8.0), None);
    }
}
