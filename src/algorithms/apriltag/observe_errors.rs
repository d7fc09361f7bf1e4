//! The measurement errors of a tag's range, bearing and yaw on rendered frames, from the
//! corners alone and refined on the image (what `tag_detection_system` uses), and the filter's
//! tag model (slam.ron's `filter.tags`) against them.

use super::*;
use crate::algorithms::apriltag::TagDetector;
use crate::algorithms::camera::test_scenes::{robot_viewing_tag, tag_room};
use crate::algorithms::camera::{Renderer, SceneView};
use crate::algorithms::particle_filter::{TagLandmark, TagModelParams};
use crate::config::{CameraConfig, ConfigFile, SlamConfig};
use crate::geometry::wrap_angle;
use crate::resources::stream_rng;
use rand::RngExt;

/// One view's errors (measured minus true): range m, bearing rad, yaw rad.
type Errors = [f64; 3];

/// One view of the tag: its distance and angle off the tag's normal, and the errors of the
/// corners' measurement, of the pose refined on the image and of the system's measurement
/// (the corners' range and bearing, the refined yaw; None: not detected or no pose).
struct View {
    distance_m: f64,
    angle_rad: f64,
    /// The true range from the robot, m.
    range_m: f64,
    corners: Option<Errors>,
    refined: Option<Errors>,
    system: Option<Errors>,
}

/// The views (distance m, angle off the tag's normal rad, look offset rad) of a 0.08 m tag,
/// rendered with camera.ron's camera and noise on `seed`'s stream, measured both ways.
fn measure_views(views: &[(f64, f64, f64)], seed: u64) -> Vec<View> {
    let config = CameraConfig::embedded().expect("embedded camera.ron");
    let (grid, tag) = tag_room(9, 0.08);
    let landmark = TagLandmark::from(&tag);
    let mut renderer = Renderer::new(config.camera());
    let mut detector =
        TagDetector::new(config.width, config.height, &config.detector).expect("detector");
    let mut rng = stream_rng(seed, "observe-errors");
    let tags = [tag];
    let scene = SceneView::new(&grid, &tags, &[], &config.sim);
    let camera = config.camera();
    let blur = config.detector.pose_blur_sigma_px;
    views
        .iter()
        .map(|&(distance_m, angle_rad, look)| {
            let robot = robot_viewing_tag(&tag, &config.mount, distance_m, angle_rad, look);
            let frame = renderer.render(
                &scene,
                &config.mount.world_from_camera(&robot),
                &config.sim,
                &mut rng,
            );
            let truth = TagMeasurement::predicted(&robot, &landmark);
            let errors = |pose: Option<TagRelativePose>| {
                pose.map(|p| {
                    let m = p.measurement;
                    [
                        m.range_m - truth.range_m,
                        wrap_angle(m.bearing_rad - truth.bearing_rad),
                        wrap_angle(m.yaw_rad - truth.yaw_rad),
                    ]
                })
            };
            let detection = detector.detect(&frame).into_iter().find(|d| d.id == 9);
            View {
                distance_m,
                angle_rad,
                range_m: truth.range_m,
                corners: errors(
                    detection.and_then(|d| measure_tag(&d, &camera, &config.mount, 0.08)),
                ),
                refined: errors(detection.and_then(|d| {
                    let robot_from_camera = config.mount.robot_from_camera();
                    let fit = estimate_upright_tag_in_image(
                        &frame,
                        &d,
                        &camera,
                        0.08,
                        &robot_from_camera,
                        blur,
                    )?;
                    relative_pose(d.id, fit, &robot_from_camera)
                })),
                system: errors(detection.and_then(|d| {
                    measure_tag_in_image(&frame, &d, &camera, &config.mount, 0.08, blur)
                })),
            }
        })
        .collect()
}

/// Root mean square and worst absolute value of each error over `errors`.
fn rms_and_worst<'a>(errors: impl Iterator<Item = &'a Errors>) -> ([f64; 3], [f64; 3], usize) {
    let (mut sum, mut worst, mut n) = ([0.0; 3], [0.0f64; 3], 0);
    for e in errors {
        for k in 0..3 {
            sum[k] += e[k] * e[k];
            worst[k] = worst[k].max(e[k].abs());
        }
        n += 1;
    }
    let rms = sum.map(|s| (s / n.max(1) as f64).sqrt());
    (rms, worst, n)
}

/// "range RMS / worst mm, bearing RMS / worst mrad, yaw RMS / worst deg" of `errors`.
fn describe<'a>(errors: impl Iterator<Item = &'a Errors>) -> String {
    let (rms, worst, n) = rms_and_worst(errors);
    format!(
        "{n:3} | {:5.1} / {:5.1} | {:4.2} / {:4.2} | {:5.2} / {:5.2}",
        rms[0] * 1e3,
        worst[0] * 1e3,
        rms[1] * 1e3,
        worst[1] * 1e3,
        rms[2].to_degrees(),
        worst[2].to_degrees()
    )
}

/// Issue 22's sweep: 0.3 to 2 m, 0 to 60 degrees off the tag's normal either side, the
/// camera's axis -0.15, 0, 0.15 rad off the tag. Prints the table of docs/camera.md ("The
/// tag's measurement: corners against refined"): run with `--nocapture`.
#[test]
fn refining_on_the_image_measures_the_tags_yaw_better_than_its_corners() {
    let distances = [0.3, 0.5, 0.75, 1.0, 1.5, 2.0];
    let angles_deg = [-60.0, -40.0, -20.0, 0.0, 20.0, 40.0, 60.0];
    let looks = [-0.15, 0.0, 0.15];
    let mut views = Vec::new();
    for d in distances {
        for a in angles_deg {
            for l in looks {
                views.push((d, f64::to_radians(a), l));
            }
        }
    }
    let measured = measure_views(&views, 3);
    println!("| | n | range RMS / worst, mm | bearing RMS / worst, mrad | yaw RMS / worst, deg |");
    let row = |label: String, pick: &dyn Fn(&View) -> bool| {
        let corners = measured
            .iter()
            .filter(|v| pick(v))
            .filter_map(|v| v.corners.as_ref());
        let refined = measured
            .iter()
            .filter(|v| pick(v))
            .filter_map(|v| v.refined.as_ref());
        let system = measured
            .iter()
            .filter(|v| pick(v))
            .filter_map(|v| v.system.as_ref());
        println!("| {label}, corners | {} |", describe(corners));
        println!("| {label}, refined | {} |", describe(refined));
        println!("| {label}, system | {} |", describe(system));
    };
    for d in distances {
        row(format!("{d} m"), &|v| v.distance_m == d);
    }
    for a in [0.0, 20.0, 40.0, 60.0] {
        row(format!("{a} deg off"), &|v: &View| {
            (v.angle_rad.abs().to_degrees() - a).abs() < 0.5
        });
    }
    row("all".into(), &|_| true);
    let all: Vec<&View> = measured
        .iter()
        .filter(|v| v.corners.is_some() && v.refined.is_some() && v.system.is_some())
        .collect();
    assert!(
        all.len() * 10 >= views.len() * 9,
        "{} of {}",
        all.len(),
        views.len()
    );
    let rms = |pick: fn(&View) -> Option<Errors>| {
        rms_and_worst(
            all.iter()
                .filter_map(|v| pick(v))
                .collect::<Vec<_>>()
                .iter(),
        )
        .0
    };
    let (corners, refined, system) = (rms(|v| v.corners), rms(|v| v.refined), rms(|v| v.system));
    // The yaw is what the corners tell poorly; the system's is the refinement's.
    assert!(
        refined[2] < 0.5 * corners[2],
        "yaw RMS {refined:?} against {corners:?}"
    );
    assert!(
        system[2] <= 1.01 * refined[2],
        "yaw RMS {system:?} against {refined:?}"
    );
    // Its range and bearing are the corners'.
    assert!(
        system[0] <= 1.01 * corners[0],
        "range RMS {system:?} against {corners:?}"
    );
    assert!(
        system[1] <= 1.01 * corners[1],
        "bearing RMS {system:?} against {corners:?}"
    );
}

/// The filter's sigmas (slam.ron's `filter.tags`) cover the errors of the measurement the
/// system makes (the corners' range and bearing, the yaw refined on the image) over random views within the filter's range: the
/// normalised errors' RMS is at most 1 for each of range, bearing and yaw.
#[test]
fn measured_errors_are_within_the_filters_sigmas() {
    let params: TagModelParams = SlamConfig::embedded().expect("slam.ron").filter.tags;
    let mut rng = stream_rng(2, "observe-errors/views");
    let views: Vec<(f64, f64, f64)> = (0..60)
        .map(|_| {
            (
                rng.random_range(0.4..params.max_range_m.min(2.0)),
                rng.random_range(-1.0..1.0),
                rng.random_range(-0.3..0.3),
            )
        })
        .collect();
    let measured = measure_views(&views, 2);
    let (mut z2, mut n) = ([0.0; 3], 0);
    let mut raw = Vec::new();
    for v in &measured {
        let Some(e) = v.system else { continue };
        let range = v.range_m;
        let sigmas = [
            params.sigma_range_m + params.sigma_range_per_m * range,
            params.sigma_bearing_rad,
            params.sigma_yaw_rad,
        ];
        for k in 0..3 {
            z2[k] += (e[k] / sigmas[k]).powi(2);
        }
        raw.push(e);
        n += 1;
    }
    let z = z2.map(|s| (s / f64::from(n)).sqrt());
    println!(
        "{n} of {} views measured: {}; normalised RMS range {:.2}, bearing {:.2}, yaw {:.2}",
        views.len(),
        describe(raw.iter()),
        z[0],
        z[1],
        z[2]
    );
    assert!(n >= 40, "{n} of {} views measured", views.len());
    assert!(z[0] <= 1.0, "range error {} sigmas RMS", z[0]);
    assert!(z[1] <= 1.0, "bearing error {} sigmas RMS", z[1]);
    assert!(z[2] <= 1.0, "yaw error {} sigmas RMS", z[2]);
}
