//! The camera in the schedule. Frames arrive in Sense: the simulator renders them (its own
//! plugin, `crate::sim::camera`), on the robot a [`FrameSource`] in the [`CameraFeed`]
//! resource gives them (the hardware plugin's to fill: a Video4Linux device, a folder of
//! images, a recording). In Estimate, before the estimator, [`tag_detection_system`] finds
//! the AprilTags of each new frame and measures the ones of known size (the landmarks').

use crate::algorithms::apriltag::{TagDetector, measure_tag, measure_tag_in_image};
use crate::components::*;
use crate::config::CameraConfig;
use crate::resources::Clock;
use crate::schedule::RobotSystems;
use crate::systems::EstimateSteps;
use bevy_ecs::prelude::*;
use image::GrayImage;

/// Where a real camera's frames come from.
pub trait FrameSource: Send + Sync {
    /// The newest frame since the last call, with its exposure time on the schedule clock
    /// (s; at most `now_s`), if there is one.
    fn poll(&mut self, now_s: f64) -> Option<(GrayImage, f64)>;
}

/// The robot's frame source, inserted by the platform plugin that has one.
#[derive(Resource)]
pub struct CameraFeed(pub Box<dyn FrameSource>);

/// Sense: the feed's newest frame into the robot's [`CameraFrame`].
pub fn camera_feed_system(
    clock: Res<Clock>,
    mut feed: ResMut<CameraFeed>,
    mut query: Query<&mut CameraFrame, With<Robot>>,
) {
    let Some((image, time_s)) = feed.0.poll(clock.now_s) else {
        return;
    };
    for mut frame in &mut query {
        frame.image = image.clone();
        frame.time_s = time_s.min(clock.now_s);
        frame.sequence += 1;
    }
}

/// The detector, made at the first frame (a run without frames never builds one).
#[derive(Resource, Default)]
pub struct TagDetectorState {
    detector: Option<TagDetector>,
    /// It could not be made (reported once).
    failed: bool,
}

/// Estimate: the tags of each new frame, measured through the camera's mount when their
/// size is known (the landmark map's tags): range and bearing from the corners, the yaw
/// refined on the frame's pixels (the corners alone tell a small tag's yaw to several
/// degrees; docs/camera.md) unless camera.ron's `detector.refine_pose_on_image` is false.
pub fn tag_detection_system(
    config: Res<CameraConfig>,
    landmarks: Option<Res<TagLandmarks>>,
    task: Option<Res<WarehouseTask>>,
    mut state: ResMut<TagDetectorState>,
    mut query: Query<(&Camera, &CameraFrame, &mut TagDetections), With<Robot>>,
) {
    for (camera, frame, mut detections) in &mut query {
        if frame.sequence == 0 || frame.sequence == detections.frame_sequence {
            continue;
        }
        let state = &mut *state;
        if state.detector.is_none() && !state.failed {
            match TagDetector::new(camera.model.width, camera.model.height, &config.detector) {
                Ok(d) => state.detector = Some(d),
                Err(e) => {
                    state.failed = true;
                    tracing::error!("camera: no tag detection: {e}");
                }
            }
        }
        let Some(detector) = &mut state.detector else {
            return;
        };
        let found = detector.detect(&frame.image);
        detections.tags.clear();
        detections.tags.extend(found.iter().map(|d| {
            let size = landmarks
                .as_ref()
                .and_then(|l| l.get(d.id))
                .map(|t| t.size_m)
                .or_else(|| {
                    task.as_ref()
                        .and_then(|t| t.by_tag(d.id))
                        .map(|c| c.tag_size_m)
                })
                // A tag of neither: one to learn, of the size the lab prints them.
                .or(config.learn_tags.map(|l| l.size_m));
            TagObservation {
                id: d.id,
                corners_px: d.corners_px,
                decision_margin: d.decision_margin,
                pose: size.and_then(|s| match config.detector.refine_pose_on_image {
                    true => measure_tag_in_image(
                        &frame.image,
                        d,
                        &camera.model,
                        &camera.mount,
                        s,
                        config.detector.pose_blur_sigma_px,
                    ),
                    false => measure_tag(d, &camera.model, &camera.mount, s),
                }),
            }
        }));
        detections.time_s = frame.time_s;
        detections.frame_sequence = frame.sequence;
    }
}

/// The estimate at the detections' frame: the latest estimate moved back along the
/// odometry to the exposure (None when the odometry history does not reach it).
fn robot_at_frame(
    detections: &TagDetections,
    estimate: &EstimatedPose,
    odometry: &OdometryPose,
    history: &OdometryHistory,
) -> Option<crate::geometry::Pose2> {
    let (odometry_then, _) = history.pose_at_clamped(detections.time_s)?;
    Some(estimate.0.compose(&odometry.0.between(&odometry_then)))
}

/// Estimate, after the estimator: each crate tag of the newest detections as a sighting of
/// its crate in the estimator's frame, through the estimate at the frame's time (the latest
/// estimate moved back along the odometry to the exposure).
pub fn crate_sighting_system(
    task: Option<Res<WarehouseTask>>,
    mut sightings: ResMut<CrateSightings>,
    mut last_frame: Local<u64>,
    query: Query<
        (
            &TagDetections,
            &EstimatedPose,
            &OdometryPose,
            &OdometryHistory,
        ),
        With<Robot>,
    >,
) {
    let Some(task) = task else {
        return;
    };
    for (detections, estimate, odometry, history) in &query {
        if detections.frame_sequence == *last_frame {
            continue;
        }
        *last_frame = detections.frame_sequence;
        let Some(robot_then) = robot_at_frame(detections, estimate, odometry, history) else {
            continue;
        };
        for tag in &detections.tags {
            let (Some(spec), Some(pose)) = (task.by_tag(tag.id), tag.pose) else {
                continue;
            };
            sightings.add(
                spec.id,
                CrateSighting {
                    time_s: detections.time_s,
                    pose: crate::algorithms::warehouse::crate_from_tag(
                        &robot_then,
                        &pose.measurement,
                        spec.side_m,
                    ),
                    range_m: pose.measurement.range_m,
                },
            );
        }
    }
}

/// Tags being learned: the sightings (map position and facing, through the estimate) of each
/// tag the landmark map lacks.
#[derive(Resource, Default, Debug)]
pub struct TagLearning {
    sightings: Vec<(u32, Vec<[f64; 3]>)>,
    /// The tags learned, in order.
    pub learned: Vec<u32>,
}

/// Estimate, after the estimator: learn the tags the landmark map lacks (camera.ron
/// `learn_tags`). Each sighting within `max_range_m` is the tag's pose through the estimate
/// at the frame's time; once `min_sightings` lie within `max_spread_m` RMS of their mean, the
/// mean is added to the landmark map, where the filter, the missions and the recording take it.
pub fn tag_learning_system(
    config: Res<CameraConfig>,
    task: Option<Res<WarehouseTask>>,
    mut landmarks: ResMut<TagLandmarks>,
    mut learning: ResMut<TagLearning>,
    mut last_frame: Local<u64>,
    query: Query<
        (
            &TagDetections,
            &EstimatedPose,
            &OdometryPose,
            &OdometryHistory,
        ),
        With<Robot>,
    >,
) {
    let Some(learn) = config.learn_tags else {
        return;
    };
    for (detections, estimate, odometry, history) in &query {
        if detections.frame_sequence == *last_frame {
            continue;
        }
        *last_frame = detections.frame_sequence;
        let Some(robot) = robot_at_frame(detections, estimate, odometry, history) else {
            continue;
        };
        for tag in &detections.tags {
            let known = landmarks.get(tag.id).is_some()
                || task.as_ref().is_some_and(|t| t.by_tag(tag.id).is_some());
            let Some(pose) = tag.pose.filter(|_| !known) else {
                continue;
            };
            let m = pose.measurement;
            if m.range_m > learn.max_range_m {
                continue;
            }
            let seen = crate::algorithms::warehouse::tag_in_map(&robot, &m);
            let (x, y, yaw) = (seen.x_m, seen.y_m, seen.theta_rad);
            let list = match learning.sightings.iter().position(|(id, _)| *id == tag.id) {
                Some(i) => &mut learning.sightings[i].1,
                None => {
                    learning.sightings.push((tag.id, Vec::new()));
                    let last = learning.sightings.len() - 1;
                    &mut learning.sightings[last].1
                }
            };
            list.push([x, y, yaw]);
            if list.len() > learn.min_sightings {
                list.remove(0);
            }
            if list.len() < learn.min_sightings {
                continue;
            }
            let n = list.len() as f64;
            let (mx, my) = (
                list.iter().map(|p| p[0]).sum::<f64>() / n,
                list.iter().map(|p| p[1]).sum::<f64>() / n,
            );
            let spread = (list
                .iter()
                .map(|p| (p[0] - mx).powi(2) + (p[1] - my).powi(2))
                .sum::<f64>()
                / n)
                .sqrt();
            if spread > learn.max_spread_m {
                continue;
            }
            let (s, c) = list
                .iter()
                .fold((0.0, 0.0), |(s, c), p| (s + p[2].sin(), c + p[2].cos()));
            let placement = crate::worlds::TagPlacement {
                id: tag.id,
                x: mx,
                y: my,
                yaw: s.atan2(c),
                size_m: learn.size_m,
            };
            tracing::info!(
                "camera: tag {} learned at ({mx:.3}, {my:.3}), facing {:.1} deg ({} sightings, \
                 {:.1} mm RMS)",
                tag.id,
                placement.yaw.to_degrees(),
                list.len(),
                spread * 1000.0
            );
            landmarks.tags.push(placement);
            learning.learned.push(tag.id);
        }
    }
}

/// The camera on `robot` (from the `CameraConfig` resource; none without it): its
/// components, the feed's system (run when a platform inserts a [`CameraFeed`]) and the
/// detection system.
pub fn add_camera(world: &mut World, schedule: &mut Schedule, robot: Entity) {
    let Some(config) = world.get_resource::<CameraConfig>() else {
        return;
    };
    let camera = Camera::from_config(config);
    world
        .entity_mut(robot)
        .insert((camera, CameraFrame::default(), TagDetections::default()));
    world.init_resource::<TagDetectorState>();
    world.init_resource::<CrateSightings>();
    world.init_resource::<TagLearning>();
    world.init_resource::<TagLandmarks>();
    schedule.add_systems((
        tag_learning_system
            .in_set(RobotSystems::Estimate)
            .after(EstimateSteps::Estimator),
        crate_sighting_system
            .in_set(RobotSystems::Estimate)
            .after(EstimateSteps::Estimator),
        camera_feed_system
            .run_if(resource_exists::<CameraFeed>)
            .in_set(RobotSystems::Sense),
        tag_detection_system
            .in_set(RobotSystems::Estimate)
            .after(EstimateSteps::Odometry)
            .before(EstimateSteps::Estimator),
    ));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ConfigFile;

    /// A feed of fixed frames, each at its time.
    struct Frames(Vec<(GrayImage, f64)>);

    impl FrameSource for Frames {
        fn poll(&mut self, now_s: f64) -> Option<(GrayImage, f64)> {
            let next = self.0.iter().position(|(_, t)| *t <= now_s)?;
            Some(self.0.remove(next))
        }
    }

    #[test]
    fn a_feed_fills_the_frame_and_a_blank_frame_has_no_tags() {
        let config = CameraConfig::embedded().expect("embedded camera.ron");
        let mut world = World::new();
        let mut schedule = Schedule::default();
        crate::systems::estimators::configure_estimate_steps(&mut schedule);
        schedule.configure_sets((RobotSystems::Sense, RobotSystems::Estimate).chain());
        world.insert_resource(Clock::new(0.1));
        world.insert_resource(config.clone());
        let robot = world.spawn(Robot).id();
        add_camera(&mut world, &mut schedule, robot);
        let blank = GrayImage::from_pixel(config.width, config.height, image::Luma([128]));
        world.insert_resource(CameraFeed(Box::new(Frames(vec![(blank, 0.0)]))));
        schedule.run(&mut world);
        let frame = world.get::<CameraFrame>(robot).expect("a frame component");
        assert_eq!(frame.sequence, 1);
        assert_eq!(frame.image.dimensions(), (config.width, config.height));
        let detections = world.get::<TagDetections>(robot).expect("detections");
        assert_eq!(detections.frame_sequence, 1);
        assert!(detections.tags.is_empty());
        // No new frame: nothing changes.
        schedule.run(&mut world);
        assert_eq!(world.get::<CameraFrame>(robot).expect("frame").sequence, 1);
    }
}
