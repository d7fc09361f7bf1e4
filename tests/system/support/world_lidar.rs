//! An emulated RPLidar that sees a world: each node's range is cast into a world map from the
//! emulated MBot's true pose at the instant the node is sent, so `botlab run` against the two
//! emulators gets scans of a real place (for mapping and localization tests on the "robot").
//!
//! ```ignore
//! let mbot = Arc::new(EmulatedMbot::spawn(MbotEmulatorConfig::default())?);
//! let world = WorldLidar::new(load_map_file(path)?, Pose2::default(), mount, A1_MAX_RANGE_M);
//! let lidar = EmulatedLidar::spawn(LidarEmulatorConfig {
//!     range: world.range_model_for(&mbot),
//!     ..LidarEmulatorConfig::default()
//! })?;
//! // ... run, then world.served() lists what was sent, with the true pose of each node,
//! // and world.map_agreement(&built) compares a map built on the robot with the world.
//! ```
//!
//! Frames: the emulated MBot's true pose starts at (0, 0, 0) in its own frame; `start` is where
//! that frame's origin lies in the world, so the robot starts at `start` in the world.
//! Angles: the emulator asks for the **clockwise** wire angle in degrees from the lidar's 0
//! mark; the beam's direction in the robot frame is `mount.yaw_rad - angle_cw` (CCW), the
//! convention of [`super::RangeModel::Function`] and the RPLidar driver.

use std::sync::{Arc, Mutex};

use botlab::algorithms::raycast::cast_ray;
use botlab::config::LidarMount;
use botlab::geometry::Pose2;
use botlab::map::OccupancyGrid;
use botlab::sim::{MapAgreement, SimLidarCoverage, map_agreement};

use super::{EmulatedMbot, RangeModel, lock};

/// The RPLidar A1's rated range, m.
pub const A1_MAX_RANGE_M: f64 = 12.0;
/// Served nodes kept by [`WorldLidar::served`] (about 50 s at 5.5 Hz x 360): later ones are
/// counted but not kept, so a long run cannot grow the log without bound.
pub const SERVED_LOG_CAPACITY: usize = 100_000;

/// One node the emulated lidar was given, with the truth it was cast from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ServedBeam {
    /// The robot's true pose in the world when the node was cast.
    pub robot_pose: Pose2,
    /// Clockwise wire angle, degrees (after the wire's q6 rounding).
    pub angle_cw_deg: f64,
    /// Range served, m; `None` for no return (nothing within range: a zero-distance node).
    pub range_m: Option<f64>,
}

/// A world for the emulated lidar to see, and a log of what it served.
pub struct WorldLidar {
    world: OccupancyGrid,
    start: Pose2,
    mount: LidarMount,
    max_range_m: f64,
    served: Mutex<(Vec<ServedBeam>, u64)>,
    coverage: Mutex<SimLidarCoverage>,
}

impl WorldLidar {
    /// A lidar on `mount` (the true mount on the emulated robot) seeing `world` up to
    /// `max_range_m`, with the emulated MBot's frame origin at `start` in the world.
    pub fn new(
        world: OccupancyGrid,
        start: Pose2,
        mount: LidarMount,
        max_range_m: f64,
    ) -> Arc<Self> {
        Arc::new(Self {
            start,
            mount,
            max_range_m,
            served: Mutex::new((Vec::new(), 0)),
            coverage: Mutex::new(SimLidarCoverage::for_world(&world)),
            world,
        })
    }

    /// The world seen.
    pub fn world(&self) -> &OccupancyGrid {
        &self.world
    }

    /// The lidar mount on the robot.
    pub fn mount(&self) -> LidarMount {
        self.mount
    }

    /// The world pose of an emulated-MBot true pose `(x, y, theta)` (its own frame).
    pub fn world_pose(&self, emulator_pose: (f64, f64, f64)) -> Pose2 {
        let (x, y, theta) = emulator_pose;
        self.start.compose(&Pose2::new(x, y, theta))
    }

    /// The lidar's origin in the world and the world direction (rad, CCW) of the beam at
    /// clockwise wire angle `angle_cw_deg`, for a robot at `robot_pose` in the world.
    pub fn beam(&self, robot_pose: &Pose2, angle_cw_deg: f64) -> ((f64, f64), f64) {
        let origin = robot_pose.transform_point(self.mount.x_m, self.mount.y_m);
        let heading = robot_pose.theta_rad + self.mount.yaw_rad - angle_cw_deg.to_radians();
        (origin, heading)
    }

    /// The range (m) of the beam at clockwise wire angle `angle_cw_deg` from a robot at
    /// `robot_pose` in the world: the ray cast to the first wall, `None` beyond the range.
    pub fn range_at(&self, robot_pose: &Pose2, angle_cw_deg: f64) -> Option<f64> {
        let ((x, y), heading) = self.beam(robot_pose, angle_cw_deg);
        cast_ray(&self.world, x, y, heading, self.max_range_m)
    }

    /// A range model casting into the world from the pose `true_pose()` returns (the
    /// emulated MBot's own-frame true pose) at the moment each node is sent, logging it.
    pub fn range_model(
        self: &Arc<Self>,
        true_pose: impl Fn() -> (f64, f64, f64) + Send + Sync + 'static,
    ) -> RangeModel {
        let me = Arc::clone(self);
        RangeModel::function(move |angle_cw_deg| {
            let robot_pose = me.world_pose(true_pose());
            let range_m = me.range_at(&robot_pose, angle_cw_deg);
            if let Some(r) = range_m {
                me.mark_endpoint(&robot_pose, angle_cw_deg, r);
            }
            me.log(ServedBeam {
                robot_pose,
                angle_cw_deg,
                range_m,
            });
            // No return: a non-positive value makes the emulator send a zero-distance node.
            range_m.unwrap_or(0.0)
        })
    }

    /// [`WorldLidar::range_model`] reading `mbot`'s true pose.
    pub fn range_model_for(self: &Arc<Self>, mbot: &Arc<EmulatedMbot>) -> RangeModel {
        let mbot = Arc::clone(mbot);
        self.range_model(move || mbot.true_pose())
    }

    /// Mark the wall cell a return ended on: the ray enters it at `range_m`, so a hair
    /// further is inside it (as the simulator's coverage does). A ray that clips a wall
    /// cell's corner leaves it again within that hair; then the point a hair before is tried
    /// (still the cell the ray entered when it grazed in), and a point in no wall is not marked.
    fn mark_endpoint(&self, robot_pose: &Pose2, angle_cw_deg: f64, range_m: f64) {
        let ((x, y), heading) = self.beam(robot_pose, angle_cw_deg);
        let (dy, dx) = heading.sin_cos();
        let hair = 1e-3 * self.world.resolution_m;
        for r in [range_m + hair, range_m + 1e-6, range_m - 1e-6] {
            let (px, py) = (x + r * dx, y + r * dy);
            if let Some((cx, cy)) = self.world.cell_of(px, py)
                && self.world.get(cx, cy) > 0
            {
                lock(&self.coverage).mark_point(&self.world, px, py);
                return;
            }
        }
    }

    /// The world's wall cells the served returns ended on (the walls a mapper could have seen).
    pub fn coverage(&self) -> SimLidarCoverage {
        lock(&self.coverage).clone()
    }

    /// How `built` (e.g. the run's `map.map`) agrees with the world, over the walls served so
    /// far (see [`botlab::sim::map_agreement`]).
    pub fn map_agreement(&self, built: &OccupancyGrid) -> MapAgreement {
        map_agreement(&self.world, &lock(&self.coverage), built)
    }

    fn log(&self, beam: ServedBeam) {
        let mut served = lock(&self.served);
        if served.0.len() < SERVED_LOG_CAPACITY {
            served.0.push(beam);
        }
        served.1 += 1;
    }

    /// The nodes served so far, oldest first (at most [`SERVED_LOG_CAPACITY`]).
    pub fn served(&self) -> Vec<ServedBeam> {
        lock(&self.served).0.clone()
    }

    /// Nodes served so far, including those past the log's capacity.
    pub fn served_count(&self) -> u64 {
        lock(&self.served).1
    }
}

/// The distance from `(x, y)` along `heading_rad` to the first wall cell of `world`, found by
/// marching in steps of `step_m` (an independent check of the ray caster, to within a step);
/// `None` within `max_range_m`.
pub fn march_to_wall(
    world: &OccupancyGrid,
    (x, y): (f64, f64),
    heading_rad: f64,
    max_range_m: f64,
    step_m: f64,
) -> Option<f64> {
    let (dy, dx) = heading_rad.sin_cos();
    let steps = (max_range_m / step_m).ceil() as u64;
    (0..=steps).map(|k| k as f64 * step_m).find(|&d| {
        world
            .cell_of(x + d * dx, y + d * dy)
            .is_some_and(|(cx, cy)| world.is_occupied(cx, cy))
    })
}
