//! AprilTag detection per 640 x 480 frame, one thread (issue 22's goal: at most 15 ms median):
//! a rendered frame with one 0.08 m tag at 1 m, and a tag-free frame of a test world; and the
//! tag's pose from that detection, from its corners and refined on the frame.

use botlab::algorithms::apriltag::{
    TagDetector, estimate_tag_pose, estimate_tag_pose_in_image, measure_tag, measure_tag_in_image,
};
use botlab::algorithms::camera::test_scenes::{random_tag_free_view, robot_viewing_tag, tag_room};
use botlab::algorithms::camera::{Renderer, SceneView};
use botlab::config::{CameraConfig, ConfigFile};
use botlab::resources::stream_rng;
use criterion::{Criterion, criterion_group, criterion_main};
use image::GrayImage;
use std::hint::black_box;

// Only `thread_cpu_ns` of the shared helper is used here (the detector runs on its worker).
#[allow(dead_code)]
#[path = "common/cpu_time.rs"]
mod cpu_time;
use cpu_time::thread_cpu_ns;

/// A frame of the tag room with the tag at 1 m, 20 degrees off its normal, and a tag-free
/// frame of the identical-rooms world.
fn frames() -> (GrayImage, GrayImage) {
    let config = CameraConfig::embedded().expect("embedded camera.ron");
    let mut renderer = Renderer::new(config.camera());
    let s = &config.sim;
    let (grid, tag) = tag_room(5, 0.08);
    let tags = [tag];
    let scene = SceneView::new(&grid, &tags, &[], s);
    let robot = robot_viewing_tag(&tag, &config.mount, 1.0, 0.35, 0.1);
    let mut rng = stream_rng(1, "bench/apriltag");
    let with_tag = renderer.render(&scene, &config.mount.world_from_camera(&robot), s, &mut rng);
    let world = botlab::map::test_worlds::identical_rooms();
    let (robot, crates) = random_tag_free_view(&world, &mut rng);
    let scene = SceneView {
        grid: &world,
        tags: &[],
        crates: &crates,
        ..scene
    };
    let tag_free = renderer.render(&scene, &config.mount.world_from_camera(&robot), s, &mut rng);
    (with_tag, tag_free)
}

/// Median on-CPU time per detection over 21 batches of 100 ms, on the detector's worker
/// (kornia's stages run there) plus the calling thread.
fn report_cpu_time(name: &str, detector: &mut TagDetector, frame: &GrayImage) {
    let mut per_call_ms = Vec::new();
    for _ in 0..21 {
        let (Some(own), Some(worker)) = (thread_cpu_ns(), detector.on_worker(thread_cpu_ns)) else {
            return;
        };
        let mut calls = 0u32;
        let spent = loop {
            black_box(detector.detect(frame));
            calls += 1;
            let (Some(a), Some(b)) = (thread_cpu_ns(), detector.on_worker(thread_cpu_ns)) else {
                return;
            };
            let spent = (a - own) + (b - worker);
            if spent > 100_000_000 {
                break spent;
            }
        };
        per_call_ms.push(spent as f64 / 1e6 / f64::from(calls));
    }
    per_call_ms.sort_by(f64::total_cmp);
    println!(
        "{name}: median on-CPU time {:.2} ms per frame",
        per_call_ms[10]
    );
}

/// A frame with `n` (1 to 3) 0.08 m tags side by side 0.25 m apart on the tag room's wall,
/// the camera 1 m away, 20 degrees off their normal.
fn frame_with_tags(n: usize) -> GrayImage {
    let config = CameraConfig::embedded().expect("embedded camera.ron");
    let mut renderer = Renderer::new(config.camera());
    let (grid, tag) = tag_room(5, 0.08);
    let tags: Vec<_> = [0.0, 0.25, -0.25][..n]
        .iter()
        .zip(5..)
        .map(|(&dy, id)| botlab::worlds::TagPlacement {
            id,
            y: tag.y + dy,
            ..tag
        })
        .collect();
    let scene = SceneView::new(&grid, &tags, &[], &config.sim);
    let robot = robot_viewing_tag(&tag, &config.mount, 1.0, 0.35, 0.0);
    let mut rng = stream_rng(2, "bench/apriltag-tags");
    renderer.render(
        &scene,
        &config.mount.world_from_camera(&robot),
        &config.sim,
        &mut rng,
    )
}

/// The camera's step per frame as `tag_detection_system` runs it: detection, then each tag's
/// measurement from its corners or refined on the frame, with 1 and 3 tags in view.
fn tag_step_per_frame(c: &mut Criterion) {
    let config = CameraConfig::embedded().expect("embedded camera.ron");
    let mut detector =
        TagDetector::new(config.width, config.height, &config.detector).expect("detector");
    let camera = config.camera();
    let blur = config.detector.pose_blur_sigma_px;
    for n in [1, 3] {
        let frame = frame_with_tags(n);
        assert_eq!(detector.detect(&frame).len(), n, "{n} tags found");
        c.bench_function(&format!("tag_step_{n}_tags_corners"), |b| {
            b.iter(|| {
                let found = detector.detect(black_box(&frame));
                black_box(
                    found
                        .iter()
                        .map(|d| measure_tag(d, &camera, &config.mount, 0.08))
                        .collect::<Vec<_>>(),
                )
            })
        });
        c.bench_function(&format!("tag_step_{n}_tags_refined"), |b| {
            b.iter(|| {
                let found = detector.detect(black_box(&frame));
                black_box(
                    found
                        .iter()
                        .map(|d| {
                            measure_tag_in_image(&frame, d, &camera, &config.mount, 0.08, blur)
                        })
                        .collect::<Vec<_>>(),
                )
            })
        });
    }
}

fn apriltag(c: &mut Criterion) {
    let (with_tag, tag_free) = frames();
    let config = CameraConfig::embedded().expect("embedded camera.ron");
    let mut detector =
        TagDetector::new(config.width, config.height, &config.detector).expect("detector");
    assert_eq!(detector.detect(&with_tag).len(), 1, "the tag is found");
    c.bench_function("apriltag_640x480_tag_at_1m", |b| {
        b.iter(|| black_box(detector.detect(black_box(&with_tag))))
    });
    c.bench_function("apriltag_640x480_tag_free", |b| {
        b.iter(|| black_box(detector.detect(black_box(&tag_free))))
    });
    // The tag's pose from the detection: from its corners, and refined on the frame's pixels
    // (the photometric refinement's added cost per detection is the difference).
    let detection = detector.detect(&with_tag)[0];
    let camera = config.camera();
    let blur = config.detector.pose_blur_sigma_px;
    c.bench_function("tag_pose_from_corners", |b| {
        b.iter(|| black_box(estimate_tag_pose(black_box(&detection), &camera, 0.08)))
    });
    c.bench_function("tag_pose_refined_on_image", |b| {
        b.iter(|| {
            black_box(estimate_tag_pose_in_image(
                black_box(&with_tag),
                &detection,
                &camera,
                0.08,
                blur,
            ))
        })
    });
    report_cpu_time("apriltag_640x480_tag_at_1m", &mut detector, &with_tag);
    report_cpu_time("apriltag_640x480_tag_free", &mut detector, &tag_free);
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = apriltag, tag_step_per_frame
}
criterion_main!(benches);
