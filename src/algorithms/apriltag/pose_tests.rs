use super::*;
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

/// The estimates compared, in [`Bench::errors`]' order.
const ESTIMATES: [&str; 4] = [
    "free 6-DoF pose (corners)",
    "upright fit (corners)",
    "free 6-DoF pose (image)",
    "upright fit (image)",
];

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

    /// Position error (m) and yaw error (rad) of each of [`ESTIMATES`].
    fn errors(
        &mut self,
        distance: f64,
        angle: f64,
        look_offset: f64,
        seed: u64,
    ) -> Option<[(f64, f64); 4]> {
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
        let blur = self.config.detector.pose_blur_sigma_px;
        let size = tag.size_m;
        let estimate = estimate_tag_pose(detection, &camera, size)?;
        let free = tag_in_map(&estimate, &map_from_camera);
        let (upright, _) = estimate_upright_tag(detection, &camera, size, &map_from_camera)?;
        let refined = estimate_tag_pose_in_image(&frame, detection, &camera, size, blur)?;
        let free_image = tag_in_map(&refined, &map_from_camera);
        let (upright_image, _) = estimate_upright_tag_in_image(
            &frame,
            detection,
            &camera,
            size,
            &map_from_camera,
            blur,
        )?;
        let truth = DVec3::new(tag.x - TAG_STANDOFF_M, tag.y, s.wall_tag_centre_z_m);
        let error = |t: &TagInMap| {
            (
                (t.position - truth).length(),
                wrap_angle(t.yaw_rad - tag.yaw).abs(),
            )
        };
        Some([
            error(&free),
            error(&upright),
            error(&free_image),
            error(&upright_image),
        ])
    }
}

/// Per estimate, the worst and the mean position error (m) and yaw error (rad) over views.
#[derive(Clone, Copy, Debug, Default)]
struct ErrorSummary {
    worst: (f64, f64),
    mean: (f64, f64),
    /// The view of the worst yaw error: distance, m, angle off the normal, deg, look
    /// offset, rad, seed.
    worst_yaw_view: (f64, f64, f64, u64),
}

/// Errors of each of [`ESTIMATES`] over views at `distances`, 0..45 degrees off the tag's
/// normal, three look offsets and three seeds, printed.
fn errors_over(distances: &[f64]) -> [ErrorSummary; 4] {
    let mut bench = Bench::new();
    let mut out = [ErrorSummary::default(); 4];
    let (mut n, mut missed) = (0, 0);
    for &distance in distances {
        for angle_deg in [-45.0, -30.0, -15.0, 0.0, 15.0, 30.0, 45.0] {
            for look_offset in [-0.15, 0.0, 0.15] {
                for seed in 0..3 {
                    let found =
                        bench.errors(distance, f64::to_radians(angle_deg), look_offset, seed);
                    // At 1 m every view must be detected; nearer, some fall out of the image.
                    let Some(errors) = found.or_else(|| {
                        assert!(
                            distance != 1.0,
                            "not detected at 1 m, {angle_deg} deg, offset {look_offset}, \
                             seed {seed}"
                        );
                        None
                    }) else {
                        missed += 1;
                        continue;
                    };
                    for (summary, (position, yaw)) in out.iter_mut().zip(errors) {
                        if yaw > summary.worst.1 {
                            summary.worst_yaw_view = (distance, angle_deg, look_offset, seed);
                        }
                        summary.worst = (summary.worst.0.max(position), summary.worst.1.max(yaw));
                        summary.mean = (summary.mean.0 + position, summary.mean.1 + yaw);
                    }
                    n += 1;
                }
            }
        }
    }
    for (summary, name) in out.iter_mut().zip(ESTIMATES) {
        summary.mean = (summary.mean.0 / f64::from(n), summary.mean.1 / f64::from(n));
        println!(
            "at {distances:?} m, {name}, {n} views ({missed} not detected): position error mean {:.1} mm, max {:.1} mm; \
             yaw error mean {:.2} deg, max {:.2} deg (at {:?})",
            summary.mean.0 * 1e3,
            summary.worst.0 * 1e3,
            summary.mean.1.to_degrees(),
            summary.worst.1.to_degrees(),
            summary.worst_yaw_view
        );
    }
    out
}

#[test]
fn at_one_metre_the_tag_is_placed_within_2_cm() {
    for (summary, name) in errors_over(&[1.0]).iter().zip(ESTIMATES) {
        let position = summary.worst.0;
        assert!(position <= 0.02, "{name}: position error {position} m");
    }
}

/// Issue 22's yaw bound, met by the pose refined on the image's pixels (both the free pose
/// and the upright fit); the corners alone do not meet it (about 8 degrees at worst, printed).
#[test]
fn at_one_metre_the_tags_yaw_is_within_3_degrees() {
    let summaries = errors_over(&[1.0]);
    for (summary, name) in summaries.iter().zip(ESTIMATES).skip(2) {
        let yaw = summary.worst.1;
        assert!(
            yaw <= 3f64.to_radians(),
            "{name}: yaw error {} deg",
            yaw.to_degrees()
        );
        assert!(
            summary.worst.0 <= 0.02,
            "{name}: position error {} m",
            summary.worst.0
        );
    }
}

/// From 0.3 to 2 m the refinement on the image halves the corners' mean yaw error at least,
/// without worsening the worst position error by more than 5 mm.
#[test]
fn from_0_3_to_2_metres_the_image_refinement_beats_the_corners() {
    for d in [0.3, 0.6, 1.5, 2.0] {
        errors_over(&[d]);
    }
    let summaries = errors_over(&[0.3, 0.6, 1.0, 1.5, 2.0]);
    for (corners, image) in [(0, 2), (1, 3)] {
        let (c, i) = (summaries[corners], summaries[image]);
        assert!(
            i.mean.1 <= 0.5 * c.mean.1,
            "{}: mean yaw {} against {} deg",
            ESTIMATES[image],
            i.mean.1.to_degrees(),
            c.mean.1.to_degrees()
        );
        assert!(
            i.worst.0 <= c.worst.0 + 0.005,
            "{}: worst position {} against {} m",
            ESTIMATES[image],
            i.worst.0,
            c.worst.0
        );
    }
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

/// Per view at 1 m: the corners' and the image's yaw errors and the photometric fit's
/// figures (a diagnostic).
#[test]
#[ignore = "a diagnostic"]
fn photometric_fit_per_view() {
    use crate::algorithms::apriltag::photometric::{TagInImage, refine_photometric};
    let config = config();
    let mut renderer = Renderer::new(config.camera());
    let mut detector = TagDetector::new(640, 480, &DetectorParams::default()).expect("detector");
    let camera = config.camera();
    let s = config.sim;
    let (grid, tag) = tag_room(29, 0.08);
    let tags = [tag];
    let scene = SceneView::new(&grid, &tags, &[], &s);
    let pattern = crate::algorithms::apriltag::tag36h11_pattern(29).expect("29");
    for angle_deg in [-45.0, -15.0, 0.0, 15.0, 45.0] {
        for look_offset in [-0.15, 0.0, 0.15] {
            for seed in 0..2 {
                let robot = robot_viewing_tag(
                    &tag,
                    &config.mount,
                    1.0,
                    f64::to_radians(angle_deg),
                    look_offset,
                );
                let map_from_camera = config.mount.world_from_camera(&robot);
                let mut rng = stream_rng(seed, "test/tag-pose");
                let frame = renderer.render(&scene, &map_from_camera, &s, &mut rng);
                let found = detector.detect(&frame);
                let Some(d) = found.first() else {
                    println!("{angle_deg} {look_offset} {seed}: not detected");
                    continue;
                };
                let corners = estimate_tag_pose(d, &camera, 0.08).expect("pose");
                let start = corners.camera_from_tag;
                let pose = |x: &[f64; 6]| {
                    let rotation =
                        DMat3::from_quat(DQuat::from_scaled_axis(DVec3::new(x[0], x[1], x[2])))
                            * start.matrix3;
                    DAffine3::from_mat3_translation(
                        rotation,
                        start.translation + DVec3::new(x[3], x[4], x[5]),
                    )
                };
                let fit = refine_photometric(
                    &TagInImage {
                        image: &frame,
                        camera: &camera,
                        pattern: &pattern,
                        size_m: 0.08,
                        blur_sigma_px: 0.6,
                    },
                    &[[0.0; 6]],
                    [1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6],
                    pose,
                );
                let truth_yaw = tag.yaw;
                let yaw_of = |p: &DAffine3| {
                    let n = (map_from_camera * *p).transform_vector3(DVec3::Z);
                    wrap_angle(n.y.atan2(n.x) - truth_yaw).to_degrees()
                };
                let truth_pose = map_from_camera.inverse()
                    * DAffine3::from_mat3_translation(
                        {
                            let (sn, c) = tag.yaw.sin_cos();
                            DMat3::from_cols(
                                DVec3::new(-sn, c, 0.0),
                                DVec3::Z,
                                DVec3::new(c, sn, 0.0),
                            )
                        },
                        DVec3::new(tag.x - TAG_STANDOFF_M, tag.y, s.wall_tag_centre_z_m),
                    );
                let truth_fit = refine_photometric(
                    &TagInImage {
                        image: &frame,
                        camera: &camera,
                        pattern: &pattern,
                        size_m: 0.08,
                        blur_sigma_px: 0.6,
                    },
                    &[[0.0; 6]],
                    [1e-6; 6],
                    |x: &[f64; 6]| {
                        DAffine3::from_mat3_translation(
                            DMat3::from_quat(DQuat::from_scaled_axis(DVec3::new(x[0], x[1], x[2])))
                                * truth_pose.matrix3,
                            truth_pose.translation + DVec3::new(x[3], x[4], x[5]),
                        )
                    },
                );
                match fit {
                    Some(f) => println!(
                        "{angle_deg:>5} {look_offset:>5} {seed}: corners yaw {:+.2}, image yaw {:+.2} (rms {:.2} grey, contrast {:.1}, {} px, moved {:.4} m); from truth: {:?}",
                        yaw_of(&start),
                        yaw_of(&pose(&f.params)),
                        f.rms_grey,
                        f.contrast_grey,
                        f.samples,
                        (pose(&f.params).translation - start.translation).length(),
                        truth_fit.map(|t| (t.rms_grey, t.params.map(|v| (v * 1e4).round() / 1e4)))
                    ),
                    None => println!("{angle_deg} {look_offset} {seed}: no fit"),
                }
            }
        }
    }
}
