//! Every run writes `map.png` and `plots/`: a SLAM square in the embedded world shows each
//! layer in its colour (map cells, true, estimated and planned paths, particles, frontiers),
//! and the plots of errors, wheel speeds and the particle filter exist as PNG images.

use crate::common;
use botlab::app::pictures::colours;
use common::temp_dir;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

fn pixels_of(image: &image::RgbImage, colour: [u8; 3]) -> usize {
    image.pixels().filter(|p| p.0 == colour).count()
}

#[test]
fn a_slam_run_draws_every_layer_and_the_plots() {
    let dir = temp_dir("slam");
    let output = Command::new(BIN)
        .args(["sim", "--estimator", "slam", "--out"])
        .arg(&dir)
        .arg("--force")
        .output()
        .expect("run botlab");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let map = image::open(dir.join("map.png"))
        .expect("map.png is an image")
        .to_rgb8();
    for (layer, colour, at_least) in [
        ("free cells", colours::FREE, 1000),
        ("unknown cells", colours::UNKNOWN, 1000),
        ("occupied cells", colours::OCCUPIED, 200),
        ("true path", colours::TRUE_PATH, 50),
        ("estimated path", colours::ESTIMATED_PATH, 50),
        ("planned path", colours::PLANNED_PATH, 50),
        ("particles", colours::PARTICLES, 20),
        ("frontiers", colours::FRONTIERS, 20),
    ] {
        let n = pixels_of(&map, colour);
        assert!(n >= at_least, "{layer}: {n} pixels of {colour:?}");
    }
    for plot in [
        "position_error.png",
        "heading_error.png",
        "wheel_speeds.png",
        "particles.png",
    ] {
        let image = image::open(dir.join("plots").join(plot))
            .unwrap_or_else(|e| panic!("{plot}: {e}"))
            .to_rgb8();
        assert!(image.width() >= 400 && image.height() >= 200, "{plot}");
        // Something was drawn: the plot is not one colour.
        let first = image.get_pixel(0, 0).0;
        let other = image.pixels().filter(|p| p.0 != first).count();
        assert!(other > 1000, "{plot}: {other} pixels drawn");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_odometry_run_draws_the_world_and_no_filter_plot() {
    let dir = temp_dir("odometry");
    let output = Command::new(BIN)
        .args(["sim", "--out"])
        .arg(&dir)
        .arg("--force")
        .output()
        .expect("run botlab");
    assert!(output.status.success());
    let map = image::open(dir.join("map.png")).expect("image").to_rgb8();
    assert!(
        pixels_of(&map, colours::OCCUPIED) >= 200,
        "the world's walls"
    );
    assert!(pixels_of(&map, colours::TRUE_PATH) >= 50);
    assert_eq!(pixels_of(&map, colours::PARTICLES), 0, "no particles");
    assert!(dir.join("plots/wheel_speeds.png").is_file());
    assert!(!dir.join("plots/particles.png").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
