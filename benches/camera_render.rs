//! The simulated camera's cost per 640 x 480 frame: the renderer (walls, floor, tags,
//! crates, then exposure, blur and noise) from the embedded camera.ron.

use botlab::algorithms::camera::test_scenes::{random_tag_free_view, robot_viewing_tag, tag_room};
use botlab::algorithms::camera::{Renderer, SceneView};
use botlab::config::{CameraConfig, ConfigFile};
use botlab::resources::stream_rng;
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

#[path = "common/cpu_time.rs"]
mod cpu_time;
use cpu_time::report_cpu_time;

fn render(c: &mut Criterion) {
    let config = CameraConfig::embedded().expect("embedded camera.ron");
    let mut renderer = Renderer::new(config.camera());
    let s = config.sim;
    let (grid, tag) = tag_room(5, 0.08);
    let tags = [tag];
    let scene = SceneView::new(&grid, &tags, &[], &s);
    let pose =
        config
            .mount
            .world_from_camera(&robot_viewing_tag(&tag, &config.mount, 0.5, 0.3, 0.0));
    let mut rng = stream_rng(1, "bench/render");
    c.bench_function("render_640x480_tag_at_0.5m", |b| {
        b.iter(|| black_box(renderer.render(&scene, &pose, &s, &mut rng)))
    });
    report_cpu_time("render_640x480_tag_at_0.5m", 3, || {
        black_box(renderer.render(&scene, &pose, &s, &mut rng));
    });
    let world = botlab::map::test_worlds::identical_rooms();
    let (robot, crates) = random_tag_free_view(&world, &mut rng);
    let rooms = SceneView {
        grid: &world,
        tags: &[],
        crates: &crates,
        ..scene
    };
    let pose = config.mount.world_from_camera(&robot);
    c.bench_function("render_640x480_identical_rooms", |b| {
        b.iter(|| black_box(renderer.render(&rooms, &pose, &s, &mut rng)))
    });
    report_cpu_time("render_640x480_identical_rooms", 3, || {
        black_box(renderer.render(&rooms, &pose, &s, &mut rng));
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = render
}
criterion_main!(benches);
