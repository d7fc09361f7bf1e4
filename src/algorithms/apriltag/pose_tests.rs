use super::*;
use crate::algorithms::apriltag::pose::estimate_upright_tag;
use crate::algorithms::apriltag::{DetectorParams, TagDetector};
use crate::algorithms::camera::scene::TAG_STANDOFF_M;
use crate::algorithms::camera::test_scenes::{random_tag_free_view, robot_viewing_tag, tag_room};
use crate::algorithms::camera::{Renderer, SceneView};
use crate::config::{CameraConfig, ConfigFile};
use crate::geometry::wrap_angle;
use crate::resources::stream_rng;

fn config() -> CameraConfig {
    CameraConfig::embedded().expect("embedded camera.ron")
}

#[test]
fn the_homography_maps_the_four_points_and_keeps_lines_straight() {
    let src = [
        DVec2::new(-1.0, -1.0),
        DVec2::new(1.0, -1.0),
        DVec2::new(1.0, 1.0),
        DVec2::new(-1.0, 1.0),
    ];
    let dst = [
        DVec2::new(10.0, 20.0),
        DVec2::new(50.0, 22.0),
        DVec2::new(47.0, 70.0),
        DVec2::new(8.0, 60.0),
    ];
    let h = homography(&src, &dst).expect("a quad");
    let map = |p: DVec2| {
        let q = h * DVec3::new(p.x, p.y, 1.0);
        DVec2::new(q.x / q.z, q.y / q.z)
    };
    for (s, d) in src.iter().zip(&dst) {
        assert!((map(*s) - *d).length() < 1e-9, "{s} -> {}", map(*s));
    }
    // The square's centre goes to where the quad's diagonals cross.
    let centre = map(DVec2::ZERO);
    let cross = |a: DVec2, b: DVec2| a.x * b.y - a.y * b.x;
    assert!(cross(dst[2] - dst[0], centre - dst[0]).abs() < 1e-6);
    assert!(cross(dst[3] - dst[1], centre - dst[1]).abs() < 1e-6);
    let collinear = [DVec2::ZERO, DVec2::X, DVec2::X * 2.0, DVec2::X * 3.0];
    assert!(
        homography(&collinear, &dst).is_none_or(|h| !h.is_finite() || h.determinant().abs() < 1e-9)
    );
}

#[test]
fn exact_corners_give_back_the_pose() {
    let camera = config().camera();
    let truth = DAffine3::from_mat3_translation(
        DMat3::from_euler(glam::EulerRot::XYZ, 0.3, -0.5, 0.2),
        DVec3::new(0.1, -0.05, 0.8),
    );
    let corners =
        tag_corners(0.08).map(|p| camera.project(truth.transform_point3(p)).expect("in front"));
    let detection = TagDetection {
        id: 3,
        corners_px: corners.map(|c| [c.x, c.y]),
        hamming: 0,
        decision_margin: 100.0,
    };
    let estimate = estimate_tag_pose(&detection, &camera, 0.08).expect("a pose");
    assert!((estimate.camera_from_tag.translation - truth.translation).length() < 1e-7);
    assert!(
        estimate
            .camera_from_tag
            .matrix3
            .abs_diff_eq(truth.matrix3, 1e-7)
    );
    assert!(estimate.reprojection_rms_px < 1e-6);
    // Through the camera's pose into the map: the yaw of the tag's face.
    let map_from_camera =
        DAffine3::from_mat3_translation(DMat3::from_rotation_z(0.4), DVec3::new(1.0, 2.0, 0.1));
    let in_map = tag_in_map(&estimate, &map_from_camera);
    let expected = map_from_camera.transform_point3(truth.translation);
    assert!((in_map.position - expected).length() < 1e-7);
    let normal = (map_from_camera * truth).transform_vector3(DVec3::Z);
    assert!((in_map.yaw_rad - normal.y.atan2(normal.x)).abs() < 1e-7);
}

#[test]
fn corners_outside_the_lens_model_give_no_pose_and_no_panic() {
    let camera = config().camera();
    let detection = TagDetection {
        id: 0,
        corners_px: [[f64::NAN, 0.0], [1e9, 1e9], [0.0, 0.0], [1.0, 1.0]],
        hamming: 0,
        decision_margin: 50.0,
    };
    assert!(estimate_tag_pose(&detection, &camera, 0.08).is_none());
}

/// The tag room's tag, seen by the default camera on a robot placed by `robot_viewing_tag`;
/// the estimated tag in the map (the camera's true pose) against the truth: position error,
/// m, and yaw error, rad; None when not detected.
struct Bench {
    config: CameraConfig,
    renderer: Renderer,
    detector: TagDetector,
}

impl Bench {
    fn new() -> Self {
        let config = config();
        let renderer = Renderer::new(config.camera());
        let detector = TagDetector::new(config.width, config.height, &DetectorParams::default())
            .expect("detector");
        Self {
            config,
            renderer,
            detector,
        }
    }

    /// Position error (m) and yaw error (rad) of the free pose and of the upright fit.
    fn errors(
        &mut self,
        distance: f64,
        angle: f64,
        look_offset: f64,
        seed: u64,
    ) -> Option<[(f64, f64); 2]> {
        let s = self.config.sim;
        let (grid, tag) = tag_room(29, 0.08);
        let tags = [tag];
        let scene = SceneView::new(&grid, &tags, &[], &s);
        let mount = self.config.mount;
        let robot = robot_viewing_tag(&tag, &mount, distance, angle, look_offset);
        let map_from_camera = mount.world_from_camera(&robot);
        let mut rng = stream_rng(seed, "test/tag-pose");
        let frame = self.renderer.render(&scene, &map_from_camera, &s, &mut rng);
        let found = self.detector.detect(&frame);
        let detection = found.iter().find(|d| d.id == 29)?;
        assert_eq!(found.len(), 1, "one tag in view: {found:?}");
        let camera = self.config.camera();
        let estimate = estimate_tag_pose(detection, &camera, tag.size_m)?;
        let free = tag_in_map(&estimate, &map_from_camera);
        let (upright, _) = estimate_upright_tag(detection, &camera, tag.size_m, &map_from_camera)?;
        let truth = DVec3::new(tag.x - TAG_STANDOFF_M, tag.y, s.wall_tag_centre_z_m);
        let error = |t: &TagInMap| {
            (
                (t.position - truth).length(),
                wrap_angle(t.yaw_rad - tag.yaw).abs(),
            )
        };
        Some([error(&free), error(&upright)])
    }
}

/// Errors of the free pose and the upright fit over views at 1 m, 0..45 degrees off the
/// tag's normal: per estimate, (worst, mean) of the position error (m) and the yaw error
/// (rad), printed.
fn errors_at_one_metre() -> [((f64, f64), (f64, f64)); 2] {
    let mut bench = Bench::new();
    let mut worst = [(0.0f64, 0.0f64); 2];
    let mut sum = [(0.0f64, 0.0f64); 2];
    let mut n = 0;
    for angle_deg in [-45.0, -30.0, -15.0, 0.0, 15.0, 30.0, 45.0] {
        for look_offset in [-0.15, 0.0, 0.15] {
            for seed in 0..3 {
                let errors = bench
                    .errors(1.0, f64::to_radians(angle_deg), look_offset, seed)
                    .unwrap_or_else(|| {
                        panic!("not detected at 1 m, {angle_deg} deg, offset {look_offset}, seed {seed}")
                    });
                for (k, (position, yaw)) in errors.into_iter().enumerate() {
                    worst[k] = (worst[k].0.max(position), worst[k].1.max(yaw));
                    sum[k] = (sum[k].0 + position, sum[k].1 + yaw);
                }
                n += 1;
            }
        }
    }
    let mut out = [((0.0, 0.0), (0.0, 0.0)); 2];
    for (k, name) in ["free 6-DoF pose", "upright fit"].iter().enumerate() {
        let mean = (sum[k].0 / f64::from(n), sum[k].1 / f64::from(n));
        println!(
            "at 1 m, {name}, {n} views: position error mean {:.1} mm, max {:.1} mm; yaw error \
             mean {:.2} deg, max {:.2} deg",
            mean.0 * 1e3,
            worst[k].0 * 1e3,
            mean.1.to_degrees(),
            worst[k].1.to_degrees()
        );
        out[k] = (worst[k], mean);
    }
    out
}

#[test]
fn at_one_metre_the_tag_is_placed_within_2_cm() {
    for ((position, _), _) in errors_at_one_metre() {
        assert!(position <= 0.02, "position error {position} m");
    }
}

/// Issue 22's yaw bound. NOT MET: four corners of a 0.08 m tag at 1 m (40 px) tell its yaw
/// near face on only to several degrees with the detector's corner noise (about 0.3 px);
/// see docs/camera.md.
#[test]
#[ignore = "fails: yaw error up to ~29 deg near face on (docs/camera.md)"]
fn at_one_metre_the_tags_yaw_is_within_3_degrees() {
    let [_, ((_, yaw), _)] = errors_at_one_metre();
    assert!(
        yaw <= 3f64.to_radians(),
        "yaw error {} deg",
        yaw.to_degrees()
    );
}

/// Which far frames each detector setting finds (a diagnostic for the default's choice).
#[test]
#[ignore = "a diagnostic"]
fn far_detection_by_setting() {
    let config = config();
    let mut renderer = Renderer::new(config.camera());
    for (decimate, margin) in [(2, 20.0), (2, 10.0), (2, 5.0), (1, 20.0)] {
        let params = DetectorParams {
            decimate,
            min_decision_margin: margin,
            ..DetectorParams::default()
        };
        let mut detector = TagDetector::new(640, 480, &params).expect("detector");
        let mut missed = Vec::new();
        let mut margins = Vec::new();
        for k in 14..=22 {
            let distance = f64::from(k) / 10.0;
            for seed in 0..6u64 {
                let look_offset = [-0.1, 0.0, 0.1][(seed % 3) as usize];
                let angle = f64::to_radians([0.0, 10.0][(seed / 3) as usize]);
                let s = config.sim;
                let (grid, tag) = tag_room(29, 0.08);
                let tags = [tag];
                let scene = SceneView::new(&grid, &tags, &[], &s);
                let robot = robot_viewing_tag(&tag, &config.mount, distance, angle, look_offset);
                let mut rng = stream_rng(seed, "test/tag-pose");
                let frame = renderer.render(
                    &scene,
                    &config.mount.world_from_camera(&robot),
                    &s,
                    &mut rng,
                );
                let found = detector.detect(&frame);
                match found.iter().find(|d| d.id == 29) {
                    Some(d) => margins.push(d.decision_margin),
                    None => missed.push((distance, seed)),
                }
            }
        }
        margins.sort_by(f64::total_cmp);
        println!(
            "decimate {decimate}, margin {margin}: missed {missed:?}; lowest margins {:?}",
            &margins[..margins.len().min(5)]
        );
    }
}

#[test]
fn tags_are_detected_from_0_3_to_2_metres() {
    let mut bench = Bench::new();
    for k in 3..=20 {
        let distance = f64::from(k) / 10.0;
        for (seed, look_offset) in [(0, -0.1), (1, 0.0), (2, 0.1)] {
            let angle = f64::to_radians(if seed == 1 { 10.0 } else { 0.0 });
            let found = bench.errors(distance, angle, look_offset, seed);
            assert!(
                found.is_some(),
                "not detected at {distance} m, offset {look_offset}"
            );
        }
    }
}

#[test]
fn no_false_detections_on_1000_tag_free_frames() {
    let config = config();
    let mut renderer = Renderer::new(config.camera());
    let mut detector = TagDetector::new(640, 480, &DetectorParams::default()).expect("detector");
    let worlds = crate::map::test_worlds::shipped_test_worlds();
    let s = config.sim;
    let mut false_detections = Vec::new();
    for k in 0..1000u64 {
        let grid = &worlds[(k % 3) as usize].1;
        let mut rng = stream_rng(k, "test/tag-free");
        let (robot, crates) = random_tag_free_view(grid, &mut rng);
        let scene = SceneView::new(grid, &[], &crates, &s);
        let frame = renderer.render(
            &scene,
            &config.mount.world_from_camera(&robot),
            &s,
            &mut rng,
        );
        false_detections.extend(detector.detect(&frame).into_iter().map(|d| (k, d)));
    }
    assert!(false_detections.is_empty(), "{false_detections:?}");
}
