//! Record stage: the core's channels of `run.mcap` and the live view (see
//! [`crate::recording`]). Runs only when a [`Recorder`] is in the world. The simulator's
//! truth channel is the simulator's own (`sim/recording.rs`).

use crate::algorithms::particle_filter::effective_sample_size;
use crate::components::*;
use crate::config::RobotConfig;
use crate::recording::messages::{
    GuardDrawing, MAP_FRAME, ODOM_FRAME, fill_laser_scan, grid_message, guard_scene, pose_in_frame,
    pose3, tf_chain, timestamp,
};
use crate::recording::raw::{EncoderReading, GyroReading, RawLink, RawScanMessage, RawTickMessage};
use crate::recording::telemetry::{self, ParticleStats, WheelSpeeds};
use crate::recording::{Recorder, Topics};
use crate::resources::Clock;
use crate::schedule::{RobotPlugin, RobotSystems};
use bevy_ecs::prelude::*;
use foxglove::messages::{FrameTransforms, LaserScan, PosesInFrame};

/// The map is written at most this often, s (and only when it changed).
pub const MAP_PERIOD_S: f64 = 1.0;
/// The particles are written at most this often, s (2 Hz: enough to watch a filter converge;
/// at 300 poses a message they were a quarter of the recording's cost at 5 Hz).
pub const PARTICLES_PERIOD_S: f64 = 0.5;
/// The particle count and effective sample size are written at most this often, s.
pub const PARTICLE_STATS_PERIOD_S: f64 = 0.2;
/// At most this many particles are written (evenly strided through the set).
pub const MAX_PARTICLES: usize = 300;
/// The path is written when it changes and again this often (for late live viewers), s.
pub const PATH_PERIOD_S: f64 = 5.0;
/// The guard's scene is written at most this often, s, and at once when the guard starts or
/// stops holding the command back.
pub const GUARD_PERIOD_S: f64 = 0.1;
/// The camera's frames and their tags are written at most this often, s (2 Hz: a raw
/// 640 x 480 frame is 300 kB).
pub const CAMERA_PERIOD_S: f64 = 0.5;

/// The crates' scenes (`/crates`, `/true_crates`) are written at most this often, s, and
/// only when they changed (or for late live viewers, every [`SCENE_REFRESH_PERIOD_S`]).
pub const CRATES_PERIOD_S: f64 = 0.5;
/// Scenes that rarely change (`/tag_poses`, the crates standing still) are written again
/// this often, s, for live viewers who joined after them (a file's reader has the first).
pub const SCENE_REFRESH_PERIOD_S: f64 = 5.0;

/// The core's recording systems; needs a [`Recorder`] resource (they skip without one).
pub struct RecordingPlugin;

impl RobotPlugin for RecordingPlugin {
    fn build(&self, world: &mut World, schedule: &mut Schedule) {
        world.init_resource::<ScanMessages>();
        schedule.add_systems(
            (
                record_sensors_system,
                record_estimate_system,
                record_plan_system,
                record_guard_system,
                record_camera_system,
                record_objects_system,
            )
                .chain()
                .run_if(resource_exists::<Recorder>)
                .in_set(RobotSystems::Record),
        );
    }
}

/// The `/scan` and `/raw/scan` messages, refilled in place every revolution.
#[derive(Resource, Default)]
pub struct ScanMessages {
    /// `/scan`.
    pub laser: LaserScan,
    /// `/raw/scan`.
    pub raw: RawScanMessage,
}

/// `/raw/*` (what Sense produced this tick: clock, readings, scan, link health) and `/scan`.
pub fn record_sensors_system(
    clock: Res<Clock>,
    robot: Res<RobotConfig>,
    mut recorder: ResMut<Recorder>,
    mut scan_messages: ResMut<ScanMessages>,
    query: Query<(&WheelEncoders, &Imu, &LidarScan, Option<&LinkHealth>), With<Robot>>,
) {
    let t = clock.now_s;
    let recorder = &mut *recorder;
    let scan_messages = &mut *scan_messages;
    let mut tick = RawTickMessage {
        tick: clock.tick,
        now_s: t,
        encoders: None,
        imu: None,
    };
    for (encoders, imu, scan, link) in &query {
        // The core reacts to the link health (odometry, follower, mission): replay needs it.
        if let Some(link) = link
            && *link != recorder.last_written.link
        {
            recorder.last_written.link = link.clone();
            recorder.log_json(
                Topics::raw_link,
                &RawLink {
                    tick: clock.tick,
                    health: link.clone(),
                },
                t,
            );
        }
        if encoders.sequence != recorder.last_written.encoders_sequence {
            recorder.last_written.encoders_sequence = encoders.sequence;
            tick.encoders = Some(EncoderReading {
                left_counts: encoders.left_counts,
                right_counts: encoders.right_counts,
                time_s: encoders.time_s,
                sequence: encoders.sequence,
                counts_per_revolution: encoders.counts_per_revolution,
            });
        }
        if imu.sequence != recorder.last_written.imu_sequence {
            recorder.last_written.imu_sequence = imu.sequence;
            tick.imu = Some(GyroReading {
                gyro_z_rad_s: imu.gyro_z_rad_s,
                time_s: imu.time_s,
                sequence: imu.sequence,
            });
        }
        if scan.sequence != recorder.last_written.scan_sequence {
            recorder.last_written.scan_sequence = scan.sequence;
            if recorder.wants(|t: &Topics| &t.raw_scan) {
                let raw = &mut scan_messages.raw;
                raw.tick = clock.tick;
                raw.sequence = scan.sequence;
                refill(&mut raw.ranges_m, &scan.ranges_m);
                refill(&mut raw.angles_rad, &scan.angles_rad);
                refill(&mut raw.quality, &scan.quality);
                refill(&mut raw.times_s, &scan.times_s);
                recorder.log_protobuf(|t: &Topics| &t.raw_scan, raw, t);
            }
            if recorder.wants(|t: &Topics| &t.scan) {
                let scan_time = scan.times_s.last().copied().unwrap_or(t);
                fill_laser_scan(
                    &mut scan_messages.laser,
                    scan_time,
                    &scan.ranges_m,
                    &scan.angles_rad,
                    &scan.quality,
                    robot.lidar_mount.yaw_rad,
                );
                recorder.log(|t: &Topics| &t.scan, &scan_messages.laser, t);
            }
        }
    }
    // One message a tick: the clock, with whatever readings arrived (replay needs every tick,
    // with or without readings).
    recorder.log_protobuf(|t: &Topics| &t.raw_tick, &tick, t);
}

/// `/guard`: the guard's last decision as a scene (absent with the guard off).
pub fn record_guard_system(
    clock: Res<Clock>,
    guard: Option<Res<crate::systems::guard::Guard>>,
    mut recorder: ResMut<Recorder>,
) {
    let Some(frame) = guard.as_ref().and_then(|g| g.last) else {
        return;
    };
    let t = clock.now_s;
    let acting = frame.fraction < 1.0;
    let due = recorder
        .last_written
        .guard
        .is_none_or(|(last, was_acting)| was_acting != acting || t - last >= GUARD_PERIOD_S);
    if !due || !recorder.wants(|t: &Topics| &t.guard) {
        return;
    }
    recorder.last_written.guard = Some((t, acting));
    let drawing = GuardDrawing {
        commanded: frame.commanded,
        guarded: frame.guarded,
        fraction: frame.fraction,
        guard_radius_m: frame.guard_radius_m,
        reach_m: frame.reach_m,
    };
    recorder.log(
        |t: &Topics| &t.guard,
        &guard_scene(frame.time_s, &drawing),
        t,
    );
}

/// Make `to` a copy of `from`, reusing its allocation.
fn refill<T: Copy>(to: &mut Vec<T>, from: &[T]) {
    to.clear();
    to.extend_from_slice(from);
}

/// `/pose`, `/odom`, `/tf`, `/particles` and `/map`.
pub fn record_estimate_system(
    clock: Res<Clock>,
    robot: Res<RobotConfig>,
    mut recorder: ResMut<Recorder>,
    query: Query<
        (
            &EstimatedPose,
            &OdometryPose,
            Option<&ParticleFilter>,
            Option<&RobotMap>,
        ),
        With<Robot>,
    >,
) {
    let t = clock.now_s;
    let recorder = &mut *recorder;
    for (estimate, odometry, filter, map) in &query {
        recorder.log(
            |t: &Topics| &t.pose,
            &pose_in_frame(t, MAP_FRAME, &estimate.0),
            t,
        );
        recorder.log(
            |t: &Topics| &t.odom,
            &pose_in_frame(t, ODOM_FRAME, &odometry.0),
            t,
        );
        if recorder.wants(|t: &Topics| &t.tf) {
            let transforms = FrameTransforms {
                transforms: tf_chain(t, &estimate.0, &odometry.0, &robot.lidar_mount).to_vec(),
            };
            recorder.log(|t: &Topics| &t.tf, &transforms, t);
        }
        if let Some(filter) = filter {
            let due = |last: Option<f64>, period: f64| last.is_none_or(|last| t - last >= period);
            if due(recorder.last_written.particles_s, PARTICLES_PERIOD_S) {
                log_particles(recorder, t, filter);
            }
            if due(
                recorder.last_written.particle_stats_s,
                PARTICLE_STATS_PERIOD_S,
            ) {
                log_particle_stats(recorder, t, filter);
            }
        }
        if let Some(map) = map {
            let due = recorder.last_written.map.is_none_or(|(last, revision)| {
                revision != map.revision && t - last >= MAP_PERIOD_S
            });
            if due {
                log_map(recorder, t, map);
            }
        }
    }
}

/// `/particles` now (at most [`MAX_PARTICLES`], evenly strided).
fn log_particles(recorder: &mut Recorder, t: f64, filter: &ParticleFilter) {
    let particles = &filter.particles;
    if particles.is_empty() {
        return;
    }
    recorder.last_written.particles_s = Some(t);
    if recorder.wants(|t: &Topics| &t.particles) {
        let stride = particles.len().div_ceil(MAX_PARTICLES);
        let poses = (0..particles.len())
            .step_by(stride)
            .map(|i| {
                pose3(&crate::geometry::Pose2::new(
                    f64::from(particles.xs()[i]),
                    f64::from(particles.ys()[i]),
                    f64::from(particles.thetas()[i]),
                ))
            })
            .collect();
        let message = PosesInFrame {
            timestamp: Some(timestamp(t)),
            frame_id: MAP_FRAME.to_string(),
            poses,
        };
        recorder.log(|t: &Topics| &t.particles, &message, t);
    }
}

/// `/particle_stats` now.
fn log_particle_stats(recorder: &mut Recorder, t: f64, filter: &ParticleFilter) {
    let particles = &filter.particles;
    if particles.is_empty() {
        return;
    }
    recorder.last_written.particle_stats_s = Some(t);
    if recorder.wants(|t: &Topics| &t.particle_stats) {
        let stats = ParticleStats {
            particles: particles.len() as u64,
            effective_sample_size: effective_sample_size(particles),
        };
        recorder.log_protobuf(|t: &Topics| &t.particle_stats, &stats, t);
    }
}

/// `/map` now.
fn log_map(recorder: &mut Recorder, t: f64, map: &RobotMap) {
    recorder.last_written.map = Some((t, map.revision));
    if recorder.wants(|t: &Topics| &t.map) {
        recorder.log(
            |t: &Topics| &t.map,
            &grid_message(t, MAP_FRAME, &map.grid),
            t,
        );
    }
}

/// `/path` now.
fn log_path(recorder: &mut Recorder, t: f64, path: &Path) {
    recorder.last_written.path = Some((t, path.id));
    if recorder.wants(|t: &Topics| &t.path) {
        let message = PosesInFrame {
            timestamp: Some(timestamp(t)),
            frame_id: MAP_FRAME.to_string(),
            poses: path
                .waypoints
                .iter()
                .map(|w| {
                    pose3(&crate::geometry::Pose2::new(
                        w.x_m,
                        w.y_m,
                        w.heading_rad.unwrap_or(0.0),
                    ))
                })
                .collect(),
        };
        recorder.log(|t: &Topics| &t.path, &message, t);
    }
}

/// At the end of a run: the final map, particles and path, whatever the rate limits held
/// back, so that the recording ends in the state the run's own pictures show.
pub fn record_final_state(world: &mut World) {
    if !world.contains_resource::<Recorder>() {
        return;
    }
    let t = world.resource::<Clock>().now_s;
    world.resource_scope(|world, mut recorder: Mut<Recorder>| {
        let recorder = &mut *recorder;
        let mut query = world
            .query_filtered::<(Option<&ParticleFilter>, Option<&RobotMap>, &Path), With<Robot>>();
        for (filter, map, path) in query.iter(world) {
            if let Some(filter) = filter {
                if recorder.last_written.particles_s != Some(t) {
                    log_particles(recorder, t, filter);
                }
                if recorder.last_written.particle_stats_s != Some(t) {
                    log_particle_stats(recorder, t, filter);
                }
            }
            if let Some(map) = map
                && recorder.last_written.map.map(|(_, revision)| revision) != Some(map.revision)
            {
                log_map(recorder, t, map);
            }
            if recorder.last_written.path.map(|(_, id)| id) != Some(path.id) {
                log_path(recorder, t, path);
            }
        }
    });
}

/// `/path`, `/cmd_vel` and `/wheel_speeds`.
pub fn record_plan_system(
    clock: Res<Clock>,
    mut recorder: ResMut<Recorder>,
    query: Query<
        (
            &Path,
            &VelocityCommand,
            &WheelSpeedCommand,
            &MeasuredWheelSpeeds,
        ),
        With<Robot>,
    >,
) {
    let t = clock.now_s;
    let recorder = &mut *recorder;
    for (path, command, wheels, measured) in &query {
        let due = recorder
            .last_written
            .path
            .is_none_or(|(last, id)| id != path.id || t - last >= PATH_PERIOD_S);
        if due {
            log_path(recorder, t, path);
        }
        recorder.log_protobuf(
            |t: &Topics| &t.cmd_vel,
            &telemetry::VelocityCommand {
                linear_m_s: command.linear_m_s,
                angular_rad_s: command.angular_rad_s,
            },
            t,
        );
        recorder.log_protobuf(
            |t: &Topics| &t.wheel_speeds,
            &WheelSpeeds {
                commanded_left_rad_s: wheels.left_rad_s,
                commanded_right_rad_s: wheels.right_rad_s,
                measured_left_rad_s: measured.left_rad_s,
                measured_right_rad_s: measured.right_rad_s,
            },
            t,
        );
    }
}

/// `/camera` and `/tags`: a frame detected this tick and its tags, at most every
/// [`CAMERA_PERIOD_S`].
pub fn record_camera_system(
    clock: Res<Clock>,
    mut recorder: ResMut<Recorder>,
    mut recorded_sequence: Local<u64>,
    query: Query<(&CameraFrame, &TagDetections), With<Robot>>,
) {
    let t = clock.now_s;
    for (frame, detections) in &query {
        // A frame once: when frames stop (a folder's last), the last is not written again.
        let detected_now =
            frame.sequence > *recorded_sequence && detections.frame_sequence == frame.sequence;
        let due = recorder
            .last_written
            .camera_s
            .is_none_or(|last| t - last >= CAMERA_PERIOD_S - 1e-9);
        if !detected_now || !due || frame.time_s != detections.time_s {
            continue;
        }
        recorder.last_written.camera_s = Some(t);
        *recorded_sequence = frame.sequence;
        if recorder.wants(Topics::camera) {
            recorder.log(
                Topics::camera,
                &crate::recording::camera::camera_image(frame),
                t,
            );
        }
        if recorder.wants(Topics::tags) {
            recorder.log(
                Topics::tags,
                &crate::recording::camera::tag_annotations(detections),
                t,
            );
        }
    }
}

/// `/tag_poses` (the landmark map: at the first tick, when it changes and every
/// [`SCENE_REFRESH_PERIOD_S`]) and `/crates` (where the robot believes the task's crates: at
/// most every [`CRATES_PERIOD_S`] when a sighting was added, and every
/// [`SCENE_REFRESH_PERIOD_S`]).
pub fn record_objects_system(
    clock: Res<Clock>,
    landmarks: Option<Res<TagLandmarks>>,
    camera: Option<Res<crate::config::CameraConfig>>,
    crates: (Option<Res<WarehouseTask>>, Option<Res<CrateSightings>>),
    mut recorder: ResMut<Recorder>,
) {
    use crate::recording::objects;
    let t = clock.now_s;
    let since = |last: f64| t - last >= SCENE_REFRESH_PERIOD_S - 1e-9;
    if let Some(landmarks) = landmarks.filter(|l| !l.tags.is_empty()) {
        let due = landmarks.is_changed() || recorder.last_written.tag_poses_s.is_none_or(since);
        if due && recorder.wants(Topics::tag_poses) {
            recorder.last_written.tag_poses_s = Some(t);
            // What the simulator renders is where the lab's tags are.
            let centre_z_m = camera.map_or(objects::DEFAULT_WALL_TAG_CENTRE_Z_M, |c| {
                c.sim.wall_tag_centre_z_m
            });
            recorder.log(
                Topics::tag_poses,
                &objects::tag_landmark_scene(t, MAP_FRAME, &landmarks.tags, centre_z_m),
                t,
            );
        }
    }
    let (Some(task), Some(sightings)) = crates else {
        return;
    };
    let signature = objects::sightings_signature(&sightings);
    if signature.0 == 0 {
        return;
    }
    let due = recorder.last_written.crates.is_none_or(|(last, written)| {
        (written != signature && t - last >= CRATES_PERIOD_S - 1e-9) || since(last)
    });
    if due && recorder.wants(Topics::crates) {
        recorder.last_written.crates = Some((t, signature));
        let believed = objects::believed_crates(&task, &sightings);
        recorder.log(
            Topics::crates,
            &objects::crate_scene(t, MAP_FRAME, &believed, objects::CrateSource::Believed),
            t,
        );
    }
}
