use super::*;
use crate::algorithms::camera::test_scenes::{robot_viewing_tag, tag_room};
use crate::algorithms::camera::{
    CameraMount, PinholeCamera, Renderer, SceneView, SimImageParams, TagQuad,
};
use crate::config::{CameraConfig, ConfigFile};
use crate::resources::stream_rng;
use glam::DVec2;

fn config() -> CameraConfig {
    CameraConfig::embedded().expect("embedded camera.ron")
}

/// One rendered frame of the tag room seen from `distance` m, `angle` rad off the tag's
/// normal, and the tag's true corners, px.
struct View {
    frame: GrayImage,
    truth: [DVec2; 4],
}

fn view_of_tag(
    renderer: &mut Renderer,
    params: &SimImageParams,
    mount: &CameraMount,
    distance: f64,
    angle: f64,
    look_offset: f64,
    seed: u64,
) -> View {
    let (grid, tag) = tag_room(17, 0.08);
    let tags = [tag];
    let scene = SceneView::new(&grid, &tags, &[], params);
    let robot = robot_viewing_tag(&tag, mount, distance, angle, look_offset);
    let pose = mount.world_from_camera(&robot);
    let mut rng = stream_rng(seed, "test/apriltag");
    let frame = renderer.render(&scene, &pose, params, &mut rng);
    let quad: TagQuad = scene.tag_quads()[0];
    let camera: PinholeCamera = *renderer.camera();
    let to_camera = pose.inverse();
    let truth = quad.black_corners().map(|c| {
        camera
            .project(to_camera.transform_point3(c))
            .unwrap_or(DVec2::NAN)
    });
    View { frame, truth }
}

fn corner_error(detection: &TagDetection, truth: &[DVec2; 4]) -> f64 {
    detection
        .corners_px
        .iter()
        .zip(truth)
        .map(|(c, t)| (DVec2::new(c[0], c[1]) - *t).length())
        .fold(0.0, f64::max)
}

#[test]
fn the_tag_at_one_metre_is_found_with_its_corners_in_our_order() {
    let config = config();
    let mut renderer = Renderer::new(config.camera());
    let mut detector = TagDetector::new(640, 480, &config.detector).expect("detector");
    for (angle, offset) in [(0.0, 0.0), (0.5, 0.1), (-0.7, -0.2)] {
        let view = view_of_tag(
            &mut renderer,
            &config.sim,
            &config.mount,
            1.0,
            angle,
            offset,
            1,
        );
        let found = detector.detect(&view.frame);
        assert_eq!(found.len(), 1, "{angle}: {found:?}");
        assert_eq!(found[0].id, 17);
        let error = corner_error(&found[0], &view.truth);
        assert!(
            error < 1.0,
            "{angle}: corners {:?} truth {:?}",
            found[0].corners_px,
            view.truth
        );
    }
}

#[test]
fn a_frame_of_another_size_or_bad_params_give_nothing_or_an_error() {
    let mut detector = TagDetector::new(640, 480, &DetectorParams::default()).expect("detector");
    assert!(detector.detect(&GrayImage::new(320, 240)).is_empty());
    let bad = DetectorParams {
        max_hamming: 3,
        ..DetectorParams::default()
    };
    let err = TagDetector::new(640, 480, &bad).err().expect("refused");
    assert!(err.to_string().contains("max_hamming"), "{err}");
}
