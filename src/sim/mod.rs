//! The simulation plugin: a simulated MBot (motors, control board, encoders, gyro, lidar) in a
//! grid world. It writes the same sensor components the hardware plugin writes and reads the
//! same `VelocityCommand`; nothing above Sense and below Actuate knows which one is in.
//!
//! Ground truth (`TruePose`, `SimWorld`, `SimState`, `SimConfig`, `SimRng`) is for the
//! simulator, the outputs and the tests only: no estimator, planner or controller may read it.
//!
//! The simulated robot's wheels, track and lidar mount are `SimConfig::true_geometry`, not
//! `robot.ron`: the estimators' nominal geometry is a little wrong, as on a real robot.

pub mod camera;
pub mod collision;
pub mod control_board;
pub mod crates;
pub mod forklift;
pub mod kidnap;
pub mod lidar;
pub mod metrics;
pub mod motor;
pub mod reach;
pub mod recording;
pub mod truth_check;
pub mod waypoint_truth;

pub use kidnap::Kidnap;
pub use metrics::{
    ExplorationCoverage, MapAgreement, SimLidarCoverage, TruthMetrics, TruthMetricsReport,
    WallClearance, WallClearanceReport, exploration_coverage, map_agreement,
};

use crate::components::*;
use crate::config::{RobotConfig, SimConfig};
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;
use crate::resources::{Clock, RunSeed, stream_rng};
use crate::schedule::{RobotPlugin, RobotSystems};
use crate::worlds::WorldObjects;
use bevy_ecs::prelude::*;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::f64::consts::TAU;

/// The encoders the simulator models: a current-firmware board's section of `robot.ron`. Only
/// its resolution matters: the simulated board hands the core forward-positive counts, as
/// every plugin does, so it has no wiring sign to undo.
pub fn simulated_encoder(robot: &RobotConfig) -> &crate::config::EncoderSpec {
    &robot.encoders.current
}

/// The simulator's true pose of the robot. Outputs and tests only.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct TruePose(pub Pose2);

/// Name of the simulator's random stream (see [`stream_rng`]).
pub const SIM_STREAM: &str = "sim";

/// The simulator's own random stream (slip, gyro noise, lidar noise and dropouts), derived
/// from the run's seed. No estimator draws from it, so what estimators do never changes the
/// simulated world.
#[derive(Resource, Debug)]
pub struct SimRng(pub ChaCha8Rng);

impl SimRng {
    /// The simulator's stream of the run seeded with `seed`.
    pub fn for_seed(seed: u64) -> Self {
        Self(stream_rng(seed, SIM_STREAM))
    }
}

/// The world the simulator ray-casts and collides against: cells with log-odds > 0 are walls.
#[derive(Resource, Clone, Debug)]
pub struct SimWorld(pub OccupancyGrid);

/// The world file's tags, crates (as placed) and goal zone: the simulator's, and the
/// outputs' (`map.png`); the crates as they move are [`crates::SimCrates`].
#[derive(Resource, Clone, Debug, Default)]
pub struct SimObjects(pub WorldObjects);

/// Simulator state not visible to the robot.
#[derive(Resource, Clone, Debug, Default)]
pub struct SimState {
    /// True left wheel speed, rad/s.
    pub left_speed_rad_s: f64,
    /// True right wheel speed, rad/s.
    pub right_speed_rad_s: f64,
    left_angle_rad: f64,
    right_angle_rad: f64,
    in_contact: bool,
    collision_log: collision::CollisionLog,
    lidar: lidar::SimLidar,
}

/// The simulated forklift servo (truth: its exact position and any obstruction).
#[derive(Resource, Clone, Debug)]
pub struct SimForklift(pub forklift::SimForkliftServo);

/// Sense, after the fork has moved: the crates the fork lifts, carries or puts down, and the
/// load they put on the servo (felt from the next step on).
pub fn sim_crates_system(
    robot_config: Res<RobotConfig>,
    sim: Res<SimConfig>,
    mut crates: ResMut<crates::SimCrates>,
    mut servo: ResMut<SimForklift>,
    query: Query<&TruePose, With<Robot>>,
) {
    if crates.crates.is_empty() {
        return;
    }
    let forklift = &robot_config.forklift;
    let height = crates::fork_height_m(
        servo.0.position,
        forklift.lowered_position,
        forklift.raised_position,
        sim.fork.lift_height_m,
    );
    for truth in &query {
        servo.0.payload_permille = crates.step_fork(&truth.0, height, &sim.fork);
    }
}

/// Sense: move the simulated fork over the last period and report it like the servo would.
pub fn sim_forklift_sense_system(
    clock: Res<Clock>,
    mut servo: ResMut<SimForklift>,
    mut query: Query<&mut ForkliftFeedback, With<Robot>>,
) {
    servo.0.step(clock.period_s);
    for mut feedback in &mut query {
        feedback.latest = Some(servo.0.feedback());
        feedback.sequence += 1;
    }
}

/// Actuate: hand the goal and torque to the simulated servo.
pub fn sim_forklift_actuate_system(
    mut servo: ResMut<SimForklift>,
    query: Query<&ForkliftServoCommand, With<Robot>>,
) {
    for command in &query {
        servo.0.apply(&command.0);
    }
}

/// Simulator totals for the summary.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq)]
pub struct SimStats {
    /// Times the robot ran into a wall (entries into contact).
    pub collisions: u64,
    /// Physics steps spent against a wall.
    pub contact_steps: u64,
    /// True distance driven, m.
    pub true_distance_m: f64,
}

/// The simulated robot in `world`, starting at `start`. Needs `SimConfig`, `RobotConfig`,
/// `Clock` and `RunSeed` (seed 0 when absent) in the world and the robot entity spawned.
///
/// Also measures the run against the truth: [`TruthMetrics`] (updated in Record) and the
/// lidar's [`SimLidarCoverage`] (for [`map_agreement`]). A [`Kidnap`] resource in the world
/// is carried out at its time (check it first with [`Kidnap::check`]).
pub struct SimPlugin {
    /// The world grid.
    pub world: OccupancyGrid,
    /// True start pose.
    pub start: Pose2,
    /// The world's tags, crates and goal zone.
    pub objects: WorldObjects,
}

impl RobotPlugin for SimPlugin {
    fn build(&self, world: &mut World, schedule: &mut Schedule) {
        world.insert_resource(SimWorld(self.world.clone()));
        world.insert_resource(crates::SimCrates::new(&self.objects.crates));
        world.insert_resource(SimObjects(self.objects.clone()));
        let seed = world.get_resource::<RunSeed>().map_or(0, |s| s.0);
        world.insert_resource(SimRng::for_seed(seed));
        world.init_resource::<SimState>();
        world.init_resource::<SimStats>();
        world.init_resource::<TruthMetrics>();
        world.init_resource::<waypoint_truth::WaypointTruth>();
        world.init_resource::<kidnap::KidnapDone>();
        world.insert_resource(SimLidarCoverage::for_world(&self.world));
        world.insert_resource(WallClearance::for_world(&self.world));
        world.init_resource::<control_board::SimControlBoard>();
        let robots: Vec<Entity> = world
            .query_filtered::<Entity, With<Robot>>()
            .iter(world)
            .collect();
        let forklift = world.resource::<RobotConfig>().forklift;
        for robot in robots {
            world
                .entity_mut(robot)
                .insert((TruePose(self.start), ForkliftBundle::new(&forklift)));
        }
        world.insert_resource(SimForklift(forklift::SimForkliftServo::new(
            forklift.lowered_position,
        )));
        // A camera only where there is something for it to see beside walls: plain worlds
        // render no frames (as fast and as deterministic as before there was a camera).
        let has_objects = !self.objects.tags.is_empty() || !self.objects.crates.is_empty();
        let robot_camera = world
            .query_filtered::<&Camera, With<Robot>>()
            .iter(world)
            .next()
            .copied();
        let image = world
            .get_resource::<crate::config::CameraConfig>()
            .map(|c| c.sim);
        if let (true, Some(robot_camera), Some(image)) = (has_objects, robot_camera, image) {
            world.insert_resource(camera::SimCamera::new(&robot_camera, image, seed));
            schedule.add_systems(
                camera::sim_camera_system
                    .in_set(RobotSystems::Sense)
                    .after(sim_crates_system),
            );
        }
        schedule.add_systems((
            (
                sim_sense_system,
                kidnap::sim_kidnap_system,
                sim_forklift_sense_system,
                sim_crates_system,
            )
                .chain()
                .in_set(RobotSystems::Sense),
            (
                metrics::truth_metrics_system,
                metrics::wall_clearance_system,
                waypoint_truth::waypoint_truth_system,
            )
                .in_set(RobotSystems::Record),
            (
                recording::record_true_pose_system,
                recording::record_true_crates_system,
            )
                .run_if(resource_exists::<crate::recording::Recorder>)
                .in_set(RobotSystems::Record),
            recording::trajectory_truth_system
                .run_if(resource_exists::<crate::systems::TrajectoryRecorder>)
                .in_set(RobotSystems::Record)
                .before(crate::systems::record::record_system),
            (
                control_board::sim_control_board_system,
                sim_forklift_actuate_system,
            )
                .chain()
                .in_set(RobotSystems::Actuate),
        ));
    }
}

/// Sense: advance the clock and the physics by one control period under the last motor
/// duties, then publish encoders, gyro and (when a revolution completes) the lidar scan.
#[allow(clippy::too_many_arguments)]
pub fn sim_sense_system(
    mut clock: ResMut<Clock>,
    robot_config: Res<RobotConfig>,
    sim: Res<SimConfig>,
    world: Res<SimWorld>,
    crates: Res<crates::SimCrates>,
    mut state: ResMut<SimState>,
    mut stats: ResMut<SimStats>,
    mut rng: ResMut<SimRng>,
    mut coverage: ResMut<SimLidarCoverage>,
    mut query: Query<
        (
            &MotorDuty,
            &mut TruePose,
            &mut WheelEncoders,
            &mut MeasuredWheelSpeeds,
            &mut Imu,
            &mut LidarScan,
        ),
        With<Robot>,
    >,
) {
    let t0 = clock.now_s;
    let period = clock.period_s;
    clock.tick += 1;
    clock.now_s = clock.tick as f64 * period;
    let substeps = (sim.physics_rate_hz * period).round().max(1.0) as u32;
    let h = period / f64::from(substeps);
    let rng = &mut rng.0;
    let state = &mut *state;
    let geometry = &sim.true_geometry;
    for (duty, mut truth, mut encoders, mut measured, mut imu, mut scan) in &mut query {
        // Slip: this period's ground speed differs from the wheel's by a random fraction.
        let slip_left = 1.0 + sim.slip_noise_std * rng.sample::<f64, _>(StandardNormal);
        let slip_right = 1.0 + sim.slip_noise_std * rng.sample::<f64, _>(StandardNormal);
        let mut heading_change = 0.0;
        for k in 1..=substeps {
            state.left_speed_rad_s =
                motor::step_speed(&sim.left_motor, state.left_speed_rad_s, duty.left, h);
            state.right_speed_rad_s =
                motor::step_speed(&sim.right_motor, state.right_speed_rad_s, duty.right, h);
            state.left_angle_rad += state.left_speed_rad_s * h;
            state.right_angle_rad += state.right_speed_rad_s * h;
            let v_left = state.left_speed_rad_s * geometry.left_wheel_radius_m * slip_left;
            let v_right = state.right_speed_rad_s * geometry.right_wheel_radius_m * slip_right;
            let v = 0.5 * (v_left + v_right);
            let w = (v_right - v_left) / geometry.track_width_m;
            let pose = truth.0;
            let mid = pose.theta_rad + 0.5 * w * h;
            let moved = Pose2::new(
                pose.x_m + v * h * mid.cos(),
                pose.y_m + v * h * mid.sin(),
                pose.theta_rad + w * h,
            );
            heading_change += w * h;
            let radius = robot_config.robot_radius_m;
            let blocked = collision::disc_collides(&world.0, moved.x_m, moved.y_m, radius)
                || crates.blocks_disc(moved.x_m, moved.y_m, radius);
            if blocked {
                // The disc may still turn in place; the wheels spin against the wall.
                truth.0 = Pose2::new(pose.x_m, pose.y_m, moved.theta_rad);
                stats.contact_steps += 1;
                if !state.in_contact {
                    stats.collisions += 1;
                    state.in_contact = true;
                    let time_s = t0 + f64::from(k) * h;
                    state.collision_log.record(time_s, pose.x_m, pose.y_m);
                }
            } else {
                stats.true_distance_m += pose.distance_to(&moved);
                truth.0 = moved;
                state.in_contact = false;
            }
            if let Some(done) = state.lidar.advance_recording(
                t0 + f64::from(k) * h,
                &truth.0,
                &world.0,
                crates.obstacles(),
                &sim.lidar,
                &geometry.lidar_mount,
                rng,
                Some(&mut coverage),
            ) {
                *scan = done;
            }
        }
        let counts = simulated_encoder(&robot_config).counts_per_revolution;
        let reading = WheelEncoders {
            left_counts: (state.left_angle_rad / TAU * counts).floor() as i64,
            right_counts: (state.right_angle_rad / TAU * counts).floor() as i64,
            counts_per_revolution: counts,
            time_s: clock.now_s,
            sequence: encoders.sequence + 1,
        };
        measured.update(&encoders, &reading);
        *encoders = reading;
        *imu = Imu {
            gyro_z_rad_s: heading_change / period
                + sim.gyro.bias_rad_s
                + sim.gyro.noise_std_rad_s * rng.sample::<f64, _>(StandardNormal),
            time_s: clock.now_s,
            sequence: imu.sequence + 1,
        };
    }
}
