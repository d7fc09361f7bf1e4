//! Every run writes `map.png` and `plots/`: a SLAM square in the embedded world shows each
//! layer in its colour (map cells, true, estimated and planned paths, particles, frontiers),
//! with the true path where `trajectory.csv` puts it, and the plots of errors, wheel speeds and
//! the particle filter exist as PNG images.

use crate::common;
use common::{
    SLAM_SQUARE_LAYERS, assert_layers, assert_odometry_pictures, assert_plots_drawn,
    assert_true_path_drawn_where_it_was, temp_dir,
};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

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
    assert_layers(&map, &SLAM_SQUARE_LAYERS);
    // Drawn on the built map, which the run also wrote as map.map.
    let built = botlab::map::load_map_file(&dir.join("map.map")).expect("map.map loads");
    assert_true_path_drawn_where_it_was(&map, &built, &dir.join("trajectory.csv"));
    assert_plots_drawn(&dir.join("plots"));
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
    assert_odometry_pictures(&dir, &dir);
    let _ = std::fs::remove_dir_all(&dir);
}
