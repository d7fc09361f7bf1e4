//! Estimate stage: wheel odometry and gyrodometry from the encoder and gyro components.

use crate::algorithms::odometry::{gyrodometry_step, wheel_odometry_step};
use crate::components::*;
use crate::config::{ControlConfig, RobotConfig};
use bevy_ecs::prelude::*;

/// Odometry bookkeeping between readings.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct OdometryState {
    last: Option<(i64, i64, f64)>,
    last_sequence: u64,
    /// Gyro bias learned while standing still, rad/s.
    pub gyro_bias_rad_s: f64,
    /// Steps in which the gyro's heading was used.
    pub gyro_steps: u64,
    /// Readings rejected as impossible jumps (corrupt counts, a restarted board).
    pub encoder_jumps: u64,
    /// The MBot link generation the reference reading came from (`LinkHealth`).
    link_generation: u64,
    /// References dropped because the link reconnected.
    pub link_resets: u64,
}

impl OdometryState {
    /// Take the next encoder reading as a new reference (the counters may have restarted).
    pub fn forget_reference(&mut self) {
        self.last = None;
    }
}

/// Integrate every new encoder reading into `WheelOdometryPose` and `OdometryPose`, and
/// append the resulting pose at the reading's time to `OdometryHistory`. A robot with an
/// [`OdometryInput`] (a platform without encoders) takes its poses as they are instead. Runs
/// in `Estimate`, before any estimator. When the MBot link's generation changes
/// (`LinkHealth`: the port was lost), the next reading is a new reference: a reconnected board
/// may have restarted its counters.
pub fn odometry_system(
    robot: Res<RobotConfig>,
    control: Res<ControlConfig>,
    mut query: Query<
        (
            &WheelEncoders,
            &Imu,
            &VelocityCommand,
            &mut OdometryState,
            &mut WheelOdometryPose,
            &mut OdometryPose,
            &mut OdometryHistory,
            Option<&OdometryInput>,
            Option<&LinkHealth>,
        ),
        With<Robot>,
    >,
) {
    for (encoders, imu, command, mut state, mut wheel_pose, mut pose, mut history, input, link) in
        &mut query
    {
        let generation = link.map_or(0, LinkHealth::mbot_generation);
        if generation != state.link_generation {
            state.link_generation = generation;
            state.link_resets += 1;
            state.forget_reference();
        }
        if let Some(input) = input {
            take_odometry_input(input, &mut state, &mut wheel_pose, &mut pose, &mut history);
            continue;
        }
        if encoders.sequence == state.last_sequence {
            continue;
        }
        state.last_sequence = encoders.sequence;
        'reading: {
            // The plugin's counts: forward positive, at its resolution.
            let (left, right) = (encoders.left_counts, encoders.right_counts);
            let counts_per_revolution = encoders.counts_per_revolution;
            let Some((last_left, last_right, last_time)) =
                state.last.replace((left, right, encoders.time_s))
            else {
                break 'reading; // first reading: the reference point
            };
            let (dl_counts, dr_counts) =
                (left.wrapping_sub(last_left), right.wrapping_sub(last_right));
            let dt = (encoders.time_s - last_time).max(0.0);
            // Faster than 5 wheel turns per second (1.3 m/s on an MBot) is no real motion: a
            // corrupt reading or restarted counters. Take it as the new reference, move nothing.
            let limit = 5.0 * counts_per_revolution * dt.max(robot.control_period_s());
            if dl_counts.unsigned_abs() as f64 > limit || dr_counts.unsigned_abs() as f64 > limit {
                state.encoder_jumps += 1;
                tracing::warn!(
                    "odometry: encoder jump of ({dl_counts}, {dr_counts}) counts ignored"
                );
                break 'reading;
            }
            let gyro_ok = imu.sequence > 0 && imu.gyro_z_rad_s.is_finite();
            let standing_still = dl_counts == 0
                && dr_counts == 0
                && command.linear_m_s == 0.0
                && command.angular_rad_s == 0.0;
            if standing_still && gyro_ok {
                state.gyro_bias_rad_s +=
                    control.gyro_bias_learning_rate * (imu.gyro_z_rad_s - state.gyro_bias_rad_s);
            }
            let metres_per_count = robot.geometry().metres_per_count(counts_per_revolution);
            let dl = dl_counts as f64 * metres_per_count;
            let dr = dr_counts as f64 * metres_per_count;
            wheel_pose.0 = wheel_odometry_step(wheel_pose.0, dl, dr, robot.track_width_m);
            let gyro_dtheta = if gyro_ok {
                (imu.gyro_z_rad_s - state.gyro_bias_rad_s) * dt
            } else {
                f64::NAN
            };
            let (next, source) = gyrodometry_step(
                pose.0,
                dl,
                dr,
                robot.track_width_m,
                gyro_dtheta,
                control.gyrodometry_threshold_rad,
            );
            if source == crate::algorithms::odometry::HeadingSource::Gyro {
                state.gyro_steps += 1;
            }
            pose.0 = next;
        }
        // Also on the first reading and after a rejected jump: the pose at that time.
        history.push(encoders.time_s, pose.0);
    }
}

/// A new batch of [`OdometryInput`] poses: each goes into the history; the latest is the
/// odometry pose (and the "wheel" pose: there are no wheels to tell apart).
fn take_odometry_input(
    input: &OdometryInput,
    state: &mut OdometryState,
    wheel_pose: &mut WheelOdometryPose,
    pose: &mut OdometryPose,
    history: &mut OdometryHistory,
) {
    if input.sequence == state.last_sequence {
        return;
    }
    state.last_sequence = input.sequence;
    for &(time_s, p) in &input.poses {
        // The history refuses non-finite and out-of-order samples; so does the pose.
        if history.push(time_s, p) {
            pose.0 = p;
            wheel_pose.0 = p;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ConfigFile;
    use crate::geometry::Pose2;

    /// The encoders' resolution in these tests, counts per wheel turn.
    const COUNTS_PER_REVOLUTION: f64 = 1560.0;

    fn world() -> (World, Schedule, Entity) {
        let mut world = World::new();
        world.insert_resource(RobotConfig::embedded().expect("robot"));
        world.insert_resource(ControlConfig::embedded().expect("control"));
        let robot = crate::systems::spawn_robot(&mut world, Pose2::default());
        let mut schedule = Schedule::default();
        schedule.add_systems(odometry_system);
        (world, schedule, robot)
    }

    fn feed(world: &mut World, robot: Entity, ticks: (i64, i64), gyro: f64, k: u64) {
        let mut e = world.entity_mut(robot);
        *e.get_mut::<WheelEncoders>().expect("encoders") = WheelEncoders {
            left_counts: ticks.0,
            right_counts: ticks.1,
            counts_per_revolution: COUNTS_PER_REVOLUTION,
            time_s: k as f64 * 0.02,
            sequence: k,
        };
        *e.get_mut::<Imu>().expect("imu") = Imu {
            gyro_z_rad_s: gyro,
            time_s: k as f64 * 0.02,
            sequence: k,
        };
    }

    #[test]
    fn a_nan_gyro_reading_does_not_poison_the_bias() {
        let (mut world, mut schedule, robot) = world();
        for k in 1..=20 {
            let gyro = if k == 10 { f64::NAN } else { 0.01 };
            feed(&mut world, robot, (0, 0), gyro, k);
            schedule.run(&mut world);
        }
        let state = world.get::<OdometryState>(robot).expect("state");
        assert!(
            state.gyro_bias_rad_s.is_finite() && state.gyro_bias_rad_s > 0.0,
            "{state:?}"
        );
    }

    #[test]
    fn impossible_encoder_jumps_are_ignored_not_integrated() {
        let (mut world, mut schedule, robot) = world();
        feed(&mut world, robot, (0, 0), 0.0, 1);
        schedule.run(&mut world);
        feed(&mut world, robot, (i64::MAX, i64::MIN), 0.0, 2);
        schedule.run(&mut world);
        feed(&mut world, robot, (i64::MAX, i64::MIN), 0.0, 3);
        schedule.run(&mut world);
        let pose = world.get::<OdometryPose>(robot).expect("pose").0;
        assert_eq!(pose, Pose2::default());
        assert_eq!(
            world
                .get::<OdometryState>(robot)
                .expect("state")
                .encoder_jumps,
            1
        );
        // Normal motion from the new reference integrates again.
        feed(&mut world, robot, (i64::MAX, i64::MIN + 100), 0.0, 4);
        schedule.run(&mut world);
        feed(&mut world, robot, (i64::MAX, i64::MIN + 200), 0.0, 5);
        schedule.run(&mut world);
        let pose = world.get::<OdometryPose>(robot).expect("pose").0;
        // The gyro saw no turn, so gyrodometry keeps the heading and only translates.
        assert!(pose.x_m > 0.0 && pose.theta_rad == 0.0, "{pose:?}");
    }

    /// Drive 100 counts forward, then read counters restarted at 0 (and 100 more): with
    /// `lost_between` the link generation changes before the restarted reading.
    fn restarted_counters(lost_between: bool) -> (Pose2, u64) {
        let (mut world, mut schedule, robot) = world();
        feed(&mut world, robot, (0, 0), 0.0, 1);
        schedule.run(&mut world);
        feed(&mut world, robot, (100, 100), 0.0, 2);
        schedule.run(&mut world);
        if lost_between {
            *world.get_mut::<LinkHealth>(robot).expect("health") = LinkHealth {
                mbot: Some(DeviceLink {
                    state: LinkState::Connected,
                    generation: 1,
                }),
                ..LinkHealth::default()
            };
        }
        feed(&mut world, robot, (0, 0), 0.0, 3);
        schedule.run(&mut world);
        feed(&mut world, robot, (100, 100), 0.0, 4);
        schedule.run(&mut world);
        let pose = world.get::<OdometryPose>(robot).expect("pose").0;
        let resets = world
            .get::<OdometryState>(robot)
            .expect("state")
            .link_resets;
        (pose, resets)
    }

    #[test]
    fn a_new_link_generation_makes_the_next_reading_a_new_reference() {
        let metres = |counts: f64| {
            let robot = RobotConfig::embedded().expect("robot");
            counts * robot.geometry().metres_per_count(COUNTS_PER_REVOLUTION)
        };
        // Reconnected: the restart to 0 is a new reference, then 100 counts forward again.
        let (pose, resets) = restarted_counters(true);
        assert_eq!(resets, 1);
        assert!((pose.x_m - metres(200.0)).abs() < 1e-12, "{pose:?}");
        // The same counts without a reported reconnect integrate the restart as motion back.
        let (pose, resets) = restarted_counters(false);
        assert_eq!(resets, 0);
        assert!((pose.x_m - metres(100.0)).abs() < 1e-12, "{pose:?}");
    }

    #[test]
    fn every_reading_goes_into_the_history() {
        let (mut world, mut schedule, robot) = world();
        for k in 1..=20 {
            let ticks = (k as i64 * 60, k as i64 * 60);
            feed(&mut world, robot, ticks, 0.0, k);
            schedule.run(&mut world);
            schedule.run(&mut world); // no new reading: nothing added
        }
        let history = world.get::<OdometryHistory>(robot).expect("history");
        assert_eq!(history.len(), 20);
        assert_eq!(history.span_s(), Some((0.02, 0.4)));
        let latest = world.get::<OdometryPose>(robot).expect("pose").0;
        assert_eq!(history.latest(), Some((0.4, latest)));
        // Straight at constant speed: halfway in time is halfway in distance.
        let start = history.pose_at(0.02).expect("oldest");
        let half = history.pose_at(0.21).expect("inside");
        assert!(
            (half.x_m - 0.5 * (start.x_m + latest.x_m)).abs() < 1e-9,
            "{half:?}"
        );
        assert!(latest.x_m > 0.05 && history.pose_at(0.41).is_none());
    }
}
