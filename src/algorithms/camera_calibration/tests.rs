use super::*;
use crate::algorithms::apriltag::TagDetector;
use crate::algorithms::camera::render_board;
use crate::algorithms::camera::test_scenes::calibration_board_poses;
use crate::config::{CameraConfig, ConfigFile};
use crate::resources::stream_rng;

fn config() -> CameraConfig {
    CameraConfig::embedded().expect("embedded camera.ron")
}

/// The board's views in `count` rendered frames of camera.ron's camera (its sim's noise and
/// blur), detected by camera.ron's detector.
fn rendered_views(count: usize) -> Vec<BoardView> {
    let config = config();
    let camera = config.camera();
    let grid = AprilGrid::default();
    let mut detector =
        TagDetector::new(config.width, config.height, &config.detector).expect("detector");
    calibration_board_poses(count)
        .iter()
        .enumerate()
        .map(|(k, pose)| {
            let mut rng = stream_rng(k as u64, "test/calibration-board");
            let frame = render_board(&camera, &grid, pose, &config.sim, &mut rng);
            board_view(&grid, &detector.detect(&frame))
        })
        .collect()
}

/// Issue 22: the simulated intrinsics within 1 % (focal lengths) and 2 px (principal point);
/// the reprojection error below 0.25 px RMS (the detector's corner noise on these frames).
#[test]
fn rendered_board_views_give_back_camera_ron_intrinsics() {
    let views = rendered_views(15);
    let tags: Vec<usize> = views.iter().map(|v| v.tags).collect();
    assert!(
        tags.iter().all(|&t| t >= 20),
        "board tags per view: {tags:?}"
    );
    let truth = config().camera();
    let options = CalibrationOptions { fit_k3: true };
    let calibration = calibrate(&views, truth.width, truth.height, &options).expect("calibrated");
    let (k, t) = (calibration.camera.intrinsics, truth.intrinsics);
    println!(
        "fitted {k:?} (truth {t:?}); distortion {:?}; RMS {:.3} px, worst {:.3} px, {} iterations",
        calibration.camera.distortion,
        calibration.rms_px,
        calibration.worst_px,
        calibration.iterations
    );
    assert!(
        (k.fx / t.fx - 1.0).abs() <= 0.01,
        "fx {} against {}",
        k.fx,
        t.fx
    );
    assert!(
        (k.fy / t.fy - 1.0).abs() <= 0.01,
        "fy {} against {}",
        k.fy,
        t.fy
    );
    assert!((k.cx - t.cx).abs() <= 2.0, "cx {} against {}", k.cx, t.cx);
    assert!((k.cy - t.cy).abs() <= 2.0, "cy {} against {}", k.cy, t.cy);
    assert!(calibration.rms_px < 0.25, "RMS {} px", calibration.rms_px);
    assert_eq!(calibration.views.len(), 15);
    // Each view's figures agree with the whole.
    let worst = calibration
        .views
        .iter()
        .map(|v| v.worst_px)
        .fold(0.0, f64::max);
    assert!((worst - calibration.worst_px).abs() < 1e-12);
}

#[test]
fn exact_corners_give_back_the_lens_exactly() {
    let truth = config().camera();
    let grid = AprilGrid::default();
    let views: Vec<BoardView> = calibration_board_poses(8)
        .iter()
        .map(|pose| {
            let mut view = BoardView::default();
            for id in grid.first_id..grid.first_id + grid.tag_count() {
                for c in grid.tag_corners(id).expect("on the board") {
                    let p = truth.project(pose.transform_point3(c)).expect("in front");
                    view.board.push(c.truncate());
                    view.pixels.push(p);
                }
                view.tags += 1;
            }
            view
        })
        .collect();
    let options = CalibrationOptions { fit_k3: true };
    let fit = calibrate(&views, truth.width, truth.height, &options).expect("calibrated");
    let (k, t) = (fit.camera.intrinsics, truth.intrinsics);
    assert!(fit.rms_px < 1e-6, "RMS {}", fit.rms_px);
    assert!(
        (k.fx - t.fx).abs() < 1e-4 && (k.cy - t.cy).abs() < 1e-4,
        "{k:?}"
    );
    let (d, e) = (fit.camera.distortion, truth.distortion);
    assert!(
        (d.k1 - e.k1).abs() < 1e-5 && (d.p2 - e.p2).abs() < 1e-6,
        "{d:?}"
    );
    // Two views are too few; a view of one tag does not count; a view whose corners are all
    // on one line is degenerate.
    let two = calibrate(&views[..2], 640, 480, &options);
    assert_eq!(two, Err(CalibrationError::TooFewViews { found: 2 }));
    let mut flat = views.clone();
    flat[1].board = flat[1].board.iter().map(|b| DVec2::new(b.x, 0.0)).collect();
    assert_eq!(
        calibrate(&flat, 640, 480, &options),
        Err(CalibrationError::DegenerateView { index: 1 })
    );
    // The same view three times: parallel views do not constrain the intrinsics.
    let same = vec![views[0].clone(), views[0].clone(), views[0].clone()];
    assert!(calibrate(&same, 640, 480, &options).is_err());
}

#[test]
fn the_fragment_is_camera_ron_syntax() {
    let calibration = CameraCalibration {
        camera: config().camera(),
        views: vec![],
        rms_px: 0.1,
        worst_px: 0.3,
        iterations: 3,
    };
    let text = camera_ron_fragment(&calibration, "test");
    assert!(
        text.contains("intrinsics: (fx: 500.000, fy: 500.000, cx: 319.500, cy: 239.500)"),
        "{text}"
    );
    let line = text
        .lines()
        .find(|l| l.contains("distortion"))
        .expect("distortion");
    let value = line
        .trim()
        .trim_start_matches("distortion:")
        .trim()
        .trim_end_matches(',');
    let parsed: crate::algorithms::camera::Distortion = ron::from_str(value).expect("RON");
    assert_eq!(parsed, config().camera().distortion);
}
