//! A detected tag as the robot measures it: its pose from the corners and its printed size,
//! then its range, bearing and yaw in the robot frame through the camera's mount.

use super::detector::TagDetection;
use super::pose::{
    TagInMap, estimate_tag_pose, estimate_upright_tag, estimate_upright_tag_in_image, tag_in_map,
    upright_rotation,
};
use crate::algorithms::camera::{CameraMount, PinholeCamera};
use crate::algorithms::particle_filter::TagMeasurement;
use glam::DAffine3;
use image::GrayImage;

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
/// at `mount`, from its corners alone: the upright fit (tags on walls and crate sides stand
/// upright, and the robot on the floor knows the vertical), the free 6-DoF pose when that
/// fit fails. None when the corners give no pose.
pub fn measure_tag(
    detection: &TagDetection,
    camera: &PinholeCamera,
    mount: &CameraMount,
    size_m: f64,
) -> Option<TagRelativePose> {
    let robot_from_camera = mount.robot_from_camera();
    let fit = estimate_upright_tag(detection, camera, size_m, &robot_from_camera)
        .or_else(|| free_pose(detection, camera, size_m, &robot_from_camera))?;
    relative_pose(detection.id, fit, &robot_from_camera)
}

/// [`measure_tag`] with the tag's yaw refined on the frame's pixels over the tag
/// ([`estimate_upright_tag_in_image`]): near face on the corners tell a small tag's yaw to
/// several degrees, the refinement to about one. Its range and bearing stay the corners':
/// the refinement does not improve them overall and worsens the range seen obliquely
/// (measured: docs/camera.md, "The tag's measurement"), and its positions cost the particle
/// filter accuracy. `blur_sigma_px` is the lens blur the refinement models (camera.ron's
/// `detector.pose_blur_sigma_px`).
pub fn measure_tag_in_image(
    image: &GrayImage,
    detection: &TagDetection,
    camera: &PinholeCamera,
    mount: &CameraMount,
    size_m: f64,
    blur_sigma_px: f64,
) -> Option<TagRelativePose> {
    let robot_from_camera = mount.robot_from_camera();
    let Some((corners, rms)) = estimate_upright_tag(detection, camera, size_m, &robot_from_camera)
    else {
        // No upright fit, so nothing to refine: the free pose's.
        return relative_pose(
            detection.id,
            free_pose(detection, camera, size_m, &robot_from_camera)?,
            &robot_from_camera,
        );
    };
    let refined = estimate_upright_tag_in_image(
        image,
        detection,
        camera,
        size_m,
        &robot_from_camera,
        blur_sigma_px,
    )
    .map_or(corners.yaw_rad, |(r, _)| r.yaw_rad);
    let map_from_tag = DAffine3::from_mat3_translation(
        upright_rotation(refined),
        corners.map_from_tag.translation,
    );
    let fit = TagInMap {
        yaw_rad: refined,
        map_from_tag,
        ..corners
    };
    relative_pose(detection.id, (fit, rms), &robot_from_camera)
}

/// The free 6-DoF pose from the corners, in the robot frame, and its corners' RMS.
fn free_pose(
    detection: &TagDetection,
    camera: &PinholeCamera,
    size_m: f64,
    robot_from_camera: &DAffine3,
) -> Option<(TagInMap, f64)> {
    let free = estimate_tag_pose(detection, camera, size_m)?;
    Some((
        tag_in_map(&free, robot_from_camera),
        free.reprojection_rms_px,
    ))
}

/// The tag `in_robot` (robot frame) as range, bearing and yaw; None if any is not finite.
fn relative_pose(
    id: u32,
    (in_robot, rms): (TagInMap, f64),
    robot_from_camera: &DAffine3,
) -> Option<TagRelativePose> {
    let p = in_robot.position;
    let measurement = TagMeasurement {
        id,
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

#[cfg(test)]
#[path = "observe_errors.rs"]
mod errors;
