//! Record stage: time series kept for the run's plots (`plots/`): wheel speeds commanded and
//! measured, and the particle filter's size and effective sample size. Decimated to 10 Hz
//! and bounded, so a long run costs little memory.

use crate::algorithms::particle_filter::effective_sample_size;
use crate::components::{ParticleFilter, Path, Robot, WheelOdometryPose, WheelSpeedCommand};
use crate::config::RobotConfig;
use crate::resources::Clock;
use bevy_ecs::prelude::*;

/// One sample of [`RunSeries`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SeriesSample {
    /// Run time, s.
    pub t_s: f64,
    /// Commanded wheel speeds (left, right), rad/s.
    pub commanded_rad_s: [f64; 2],
    /// Wheel speeds measured by the encoders over the last sample interval, rad/s.
    pub measured_rad_s: [f64; 2],
    /// Particles (0 without a particle filter).
    pub particles: usize,
    /// Effective sample size of the particle weights.
    pub effective_sample_size: f64,
}

/// The run's plot data, and the path the mission gave last (for the map picture).
#[derive(Resource, Clone, Debug, Default)]
pub struct RunSeries {
    /// Samples, oldest first.
    pub samples: Vec<SeriesSample>,
    /// The latest non-empty planned path, m.
    pub planned_path: Vec<[f64; 2]>,
    last: Option<(f64, crate::geometry::Pose2)>,
}

impl RunSeries {
    /// Sample period, s.
    pub const PERIOD_S: f64 = 0.1;
    /// At most this many samples (an hour at 10 Hz); later ones are dropped.
    pub const MAX_SAMPLES: usize = 36_000;
}

/// Record: sample the series every [`RunSeries::PERIOD_S`].
pub fn run_series_system(
    clock: Res<Clock>,
    robot: Res<RobotConfig>,
    mut series: ResMut<RunSeries>,
    query: Query<
        (
            &WheelSpeedCommand,
            &WheelOdometryPose,
            &Path,
            Option<&ParticleFilter>,
        ),
        With<Robot>,
    >,
) {
    for (command, wheel_pose, path, filter) in &query {
        if !path.waypoints.is_empty() {
            let planned = &mut series.planned_path;
            let same = planned.len() == path.waypoints.len()
                && planned
                    .iter()
                    .zip(&path.waypoints)
                    .all(|(p, w)| p[0] == w.x_m && p[1] == w.y_m);
            if !same {
                planned.clear();
                planned.extend(path.waypoints.iter().map(|w| [w.x_m, w.y_m]));
            }
        }
        let now = clock.now_s;
        let Some((t0, pose0)) = series.last else {
            series.last = Some((now, wheel_pose.0));
            continue;
        };
        let dt = now - t0;
        if dt + 1e-9 < RunSeries::PERIOD_S || series.samples.len() >= RunSeries::MAX_SAMPLES {
            continue;
        }
        // The body twist over the interval from wheel odometry, split into the wheels.
        let pose = wheel_pose.0;
        let delta = pose0.between(&pose);
        let linear = delta.x_m / dt;
        let angular = crate::geometry::wrap_angle(delta.theta_rad) / dt;
        let half_track = 0.5 * robot.track_width_m;
        let r = robot.wheel_radius_m;
        let measured = [
            (linear - angular * half_track) / r,
            (linear + angular * half_track) / r,
        ];
        let (particles, ess) = filter.map_or((0, 0.0), |f| {
            (f.particles.len(), effective_sample_size(&f.particles))
        });
        series.samples.push(SeriesSample {
            t_s: now,
            commanded_rad_s: [command.left_rad_s, command.right_rad_s],
            measured_rad_s: measured,
            particles,
            effective_sample_size: ess,
        });
        series.last = Some((now, pose));
    }
}
