//! A detected tag as the robot measures it: its pose from the corners and its printed size,
//! then its range, bearing and yaw in the robot frame through the camera's mount.

use super::detector::TagDetection;
use super::pose::{estimate_tag_pose, estimate_upright_tag, tag_in_map};
use crate::algorithms::camera::{CameraMount, PinholeCamera};
use crate::algorithms::particle_filter::TagMeasurement;
use glam::DAffine3;

/// A tag's pose relative to the robot, from one detection and the tag's size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TagRelativePose {
    /// Maps tag-frame points to camera-frame points.
    pub camera_from_tag: DAffine3,
    /// Range, bearing and yaw from the robot's origin (robot frame).
    pub measurement: TagMeasurement,
    /// Root mean square of the corners' reprojection errors, px.
    pub reprojection_rms_px: f64,
}

/// The pose of `detection`'s tag (black square `size_m`) relative to the robot, the camera
/// at `mount`: the upright fit (tags on walls and crate sides stand upright, and the robot
/// on the floor knows the vertical), the free 6-DoF pose when that fit fails. None when the
/// corners give no pose.
pub fn measure_tag(
    detection: &TagDetection,
    camera: &PinholeCamera,
    mount: &CameraMount,
    size_m: f64,
) -> Option<TagRelativePose> {
    let robot_from_camera = mount.robot_from_camera();
    let (in_robot, rms) = estimate_upright_tag(detection, camera, size_m, &robot_from_camera)
        .or_else(|| {
            let free = estimate_tag_pose(detection, camera, size_m)?;
            Some((
                tag_in_map(&free, &robot_from_camera),
                free.reprojection_rms_px,
            ))
        })?;
    let p = in_robot.position;
    let measurement = TagMeasurement {
        id: detection.id,
        range_m: p.x.hypot(p.y),
        bearing_rad: p.y.atan2(p.x),
        yaw_rad: in_robot.yaw_rad,
    };
    let finite = measurement.range_m.is_finite()
        && measurement.bearing_rad.is_finite()
        && measurement.yaw_rad.is_finite()
        && rms.is_finite();
    finite.then(|| TagRelativePose {
        camera_from_tag: robot_from_camera.inverse() * in_robot.map_from_tag,
        measurement,
        reprojection_rms_px: rms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::apriltag::TagDetector;
    use crate::algorithms::camera::test_scenes::{robot_viewing_tag, tag_room};
    use crate::algorithms::camera::{Renderer, SceneView, world_from_robot};
    use crate::algorithms::particle_filter::TagLandmark;
    use crate::config::{CameraConfig, ConfigFile};
    use crate::geometry::wrap_angle;
    use crate::resources::stream_rng;
    use glam::DVec3;

    fn config() -> CameraConfig {
        CameraConfig::embedded().expect("embedded camera.ron")
    }

    #[test]
    fn a_rendered_tag_is_measured_where_the_robot_would_predict_it() {
        let config = config();
        let (grid, tag) = tag_room(5, 0.08);
        let landmark = TagLandmark::from(&tag);
        let mut renderer = Renderer::new(config.camera());
        let mut detector =
            TagDetector::new(config.width, config.height, &config.detector).expect("detector");
        let mut rng = stream_rng(1, "observe-test");
        let tags = [tag];
        let scene = SceneView::new(&grid, &tags, &[], &config.sim);
        for (distance, angle, look) in [(0.8, 0.0, 0.0), (1.2, 0.4, 0.1), (1.8, -0.5, -0.15)] {
            let robot = robot_viewing_tag(&tag, &config.mount, distance, angle, look);
            let frame = renderer.render(
                &scene,
                &config.mount.world_from_camera(&robot),
                &config.sim,
                &mut rng,
            );
            let detections = detector.detect(&frame);
            assert_eq!(detections.len(), 1, "at {distance} m, {angle} rad");
            let pose =
                measure_tag(&detections[0], &config.camera(), &config.mount, 0.08).expect("a pose");
            let m = pose.measurement;
            let expected = TagMeasurement::predicted(&robot, &landmark);
            assert_eq!(m.id, 5);
            assert!(
                (m.range_m - expected.range_m).abs() < 0.02,
                "range {} against {}",
                m.range_m,
                expected.range_m
            );
            assert!(
                wrap_angle(m.bearing_rad - expected.bearing_rad).abs() < 0.01,
                "bearing {} against {}",
                m.bearing_rad,
                expected.bearing_rad
            );
            assert!(
                wrap_angle(m.yaw_rad - expected.yaw_rad).abs() < 0.2,
                "yaw {} against {}",
                m.yaw_rad,
                expected.yaw_rad
            );
            // The camera-frame pose is the same tag: its centre at the measured place.
            let centre = world_from_robot(&crate::geometry::Pose2::default())
                * config.mount.robot_from_camera()
                * pose.camera_from_tag;
            let c = centre.transform_point3(DVec3::ZERO);
            assert!((c.x.hypot(c.y) - m.range_m).abs() < 1e-9);
        }
    }
}

/// The measurement errors the filter's tag model is set for (slam.ron's `filter.tags`),
/// measured on rendered frames.
#[cfg(test)]
mod errors {
    use super::*;
    use crate::algorithms::apriltag::TagDetector;
    use crate::algorithms::camera::test_scenes::{robot_viewing_tag, tag_room};
    use crate::algorithms::camera::{Renderer, SceneView};
    use crate::algorithms::particle_filter::{TagLandmark, TagModelParams};
    use crate::config::{CameraConfig, ConfigFile, SlamConfig};
    use crate::geometry::wrap_angle;
    use crate::resources::stream_rng;
    use rand::RngExt;

    #[test]
    fn measured_errors_are_within_the_filters_sigmas() {
        let config = CameraConfig::embedded().expect("embedded camera.ron");
        let params: TagModelParams = SlamConfig::embedded().expect("slam.ron").filter.tags;
        let (grid, tag) = tag_room(9, 0.08);
        let landmark = TagLandmark::from(&tag);
        let mut renderer = Renderer::new(config.camera());
        let mut detector =
            TagDetector::new(config.width, config.height, &config.detector).expect("detector");
        let mut rng = stream_rng(2, "observe-errors");
        let tags = [tag];
        let scene = SceneView::new(&grid, &tags, &[], &config.sim);
        let (mut range2, mut bearing2, mut yaw2, mut n, mut views) = (0.0, 0.0, 0.0, 0, 0);
        let mut worst_range = 0.0f64;
        while views < 60 {
            let distance = rng.random_range(0.4..params.max_range_m.min(2.0));
            let angle = rng.random_range(-1.0..1.0);
            let look = rng.random_range(-0.3..0.3);
            let robot = robot_viewing_tag(&tag, &config.mount, distance, angle, look);
            views += 1;
            let frame = renderer.render(
                &scene,
                &config.mount.world_from_camera(&robot),
                &config.sim,
                &mut rng,
            );
            let Some(d) = detector.detect(&frame).into_iter().find(|d| d.id == 9) else {
                continue;
            };
            let Some(pose) = measure_tag(&d, &config.camera(), &config.mount, 0.08) else {
                continue;
            };
            let (m, e) = (
                pose.measurement,
                TagMeasurement::predicted(&robot, &landmark),
            );
            let sigma_range = params.sigma_range_m + params.sigma_range_per_m * m.range_m;
            range2 += ((m.range_m - e.range_m) / sigma_range).powi(2);
            worst_range = worst_range.max((m.range_m - e.range_m).abs());
            bearing2 += wrap_angle(m.bearing_rad - e.bearing_rad).powi(2);
            yaw2 += wrap_angle(m.yaw_rad - e.yaw_rad).powi(2);
            n += 1;
        }
        let n_f = f64::from(n);
        let (range_z, bearing, yaw) = (
            (range2 / n_f).sqrt(),
            (bearing2 / n_f).sqrt(),
            (yaw2 / n_f).sqrt(),
        );
        println!(
            "{n} of {views} views measured: range error {range_z:.2} sigmas RMS (worst {:.1} \
             mm), bearing {:.2} mrad RMS, yaw {:.2} deg RMS",
            worst_range * 1e3,
            bearing * 1e3,
            yaw.to_degrees()
        );
        assert!(n >= 40, "{n} of {views} views measured");
        assert!(range_z < 1.0, "range error {range_z} sigmas RMS");
        assert!(
            bearing < params.sigma_bearing_rad,
            "bearing {bearing} rad RMS"
        );
        assert!(yaw < params.sigma_yaw_rad, "yaw {yaw} rad RMS");
    }
}
