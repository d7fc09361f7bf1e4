//! `botlab render FILE.mcap --out DIR` draws a run's `map.png` and `plots/` from its
//! recording: after a SLAM square, the rendered map shows every layer in its colour and
//! matches the run's own picture; a recording without some channels still renders, saying
//! what it left out; a file that is not an MCAP, or a truncated one, is a clear error.

use crate::common;
use botlab::app::pictures::colours;
use common::temp_dir;
use std::path::Path;
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

const PLOTS: [&str; 4] = [
    "position_error.png",
    "heading_error.png",
    "wheel_speeds.png",
    "particles.png",
];

fn pixels_of(image: &image::RgbImage, colour: [u8; 3]) -> usize {
    image.pixels().filter(|p| p.0 == colour).count()
}

fn botlab(args: &[&str], paths: &[&Path]) -> Output {
    let mut command = Command::new(BIN);
    command.args(args);
    for path in paths {
        command.arg(path);
    }
    command.output().expect("run botlab")
}

/// A run whose stderr is not a terminal (captured here) draws no progress bar: no bar
/// characters, carriage returns or terminal escapes among its log lines.
fn assert_no_progress_bar(stderr: &[u8]) {
    let stderr = String::from_utf8_lossy(stderr);
    for mark in ["\u{2588}", "\u{2591}", "\r", "\u{1b}["] {
        assert!(!stderr.contains(mark), "{mark:?} in stderr: {stderr}");
    }
    // The 10 s progress lines are still there.
    assert!(stderr.contains("t =   10.0 s"), "{stderr}");
}

fn slam_run(name: &str) -> std::path::PathBuf {
    let dir = temp_dir(name);
    let output = botlab(&["sim", "--estimator", "slam", "--force", "--out"], &[&dir]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_no_progress_bar(&output.stderr);
    dir
}

#[test]
fn a_rendered_slam_recording_matches_the_runs_own_pictures() {
    let run = slam_run("slam");
    let other = run.join("other");
    let output = Command::new(BIN)
        .arg("render")
        .arg(run.join("run.mcap"))
        .arg("--out")
        .arg(&other)
        .output()
        .expect("run botlab render");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    // A complete recording leaves nothing out.
    assert!(!stderr.contains("left out"), "{stderr}");
    let rendered = image::open(other.join("map.png"))
        .expect("the rendered map.png is an image")
        .to_rgb8();
    let own = image::open(run.join("map.png"))
        .expect("the run's map.png is an image")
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
        let n = pixels_of(&rendered, colour);
        assert!(n >= at_least, "{layer}: {n} pixels of {colour:?}");
    }
    // The same map (the recording ends with the final one), so the same crop and size; the
    // map cells, paths and frontiers agree pixel for pixel except where the recording's
    // particles (at most 300 of the set, the run draws up to 3,000) lie differently.
    assert_eq!(rendered.dimensions(), own.dimensions());
    for (layer, colour) in [
        ("occupied cells", colours::OCCUPIED),
        ("true path", colours::TRUE_PATH),
        ("estimated path", colours::ESTIMATED_PATH),
        ("planned path", colours::PLANNED_PATH),
        ("frontiers", colours::FRONTIERS),
    ] {
        let (a, b) = (pixels_of(&rendered, colour), pixels_of(&own, colour));
        let differ = a.abs_diff(b);
        assert!(
            differ * 50 <= b.max(50),
            "{layer}: {a} pixels rendered, {b} in the run's own picture"
        );
    }
    let differing = rendered
        .pixels()
        .zip(own.pixels())
        .filter(|(a, b)| a != b)
        .count();
    let total = (own.width() * own.height()) as usize;
    assert!(
        differing * 50 <= total,
        "{differing} of {total} pixels differ from the run's own map.png"
    );
    for plot in PLOTS {
        let image = image::open(other.join("plots").join(plot))
            .unwrap_or_else(|e| panic!("{plot}: {e}"))
            .to_rgb8();
        assert!(image.width() >= 400 && image.height() >= 200, "{plot}");
        let first = image.get_pixel(0, 0).0;
        let drawn = image.pixels().filter(|p| p.0 != first).count();
        assert!(drawn > 1000, "{plot}: {drawn} pixels drawn");
    }
    let _ = std::fs::remove_dir_all(&run);
}

fn odometry_run(name: &str) -> std::path::PathBuf {
    let dir = temp_dir(name);
    let output = botlab(&["sim", "--force", "--out"], &[&dir]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_no_progress_bar(&output.stderr);
    dir
}

#[test]
fn a_recording_without_a_map_renders_on_the_world_and_says_so() {
    let run = odometry_run("odometry");
    let other = run.join("other");
    let output = Command::new(BIN)
        .arg("render")
        .arg(run.join("run.mcap"))
        .arg("--out")
        .arg(&other)
        .output()
        .expect("run botlab render");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(
        stderr.contains("no /map") && stderr.contains("recorded world"),
        "{stderr}"
    );
    let map = image::open(other.join("map.png")).expect("image").to_rgb8();
    assert!(
        pixels_of(&map, colours::OCCUPIED) >= 200,
        "the world's walls"
    );
    assert!(pixels_of(&map, colours::TRUE_PATH) >= 50);
    assert_eq!(pixels_of(&map, colours::PARTICLES), 0, "no particles");
    assert!(other.join("plots/wheel_speeds.png").is_file());
    assert!(other.join("plots/position_error.png").is_file());
    assert!(!other.join("plots/particles.png").exists());
    // By default the pictures go next to the recording, where the run's own already are:
    // replaced only with --force.
    let before = std::fs::read(run.join("map.png")).expect("the run's map.png");
    let refused = Command::new(BIN)
        .arg("render")
        .arg(run.join("run.mcap"))
        .output()
        .expect("run botlab render");
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "{stderr}");
    assert!(
        stderr.contains("map.png") && stderr.contains("--force"),
        "{stderr}"
    );
    assert_eq!(std::fs::read(run.join("map.png")).expect("map.png"), before);
    let forced = Command::new(BIN)
        .arg("render")
        .arg(run.join("run.mcap"))
        .arg("--force")
        .output()
        .expect("run botlab render");
    assert!(
        forced.status.success(),
        "{}",
        String::from_utf8_lossy(&forced.stderr)
    );
    assert!(run.join("plots/wheel_speeds.png").is_file());
    let _ = std::fs::remove_dir_all(&run);
}

#[test]
fn garbage_and_truncated_recordings_are_clear_errors() {
    let dir = temp_dir("bad");
    let garbage = dir.join("garbage.mcap");
    std::fs::write(&garbage, b"this is not an MCAP file at all").expect("write");
    let output = botlab(&["render"], &[&garbage]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(stderr.contains("garbage.mcap"), "{stderr}");
    assert!(stderr.contains("MCAP"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!dir.join("map.png").exists());

    let run = odometry_run("truncated");
    let bytes = std::fs::read(run.join("run.mcap")).expect("the run's recording");
    let truncated = dir.join("truncated.mcap");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).expect("write");
    let output = botlab(&["render"], &[&truncated]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains("truncated.mcap") && stderr.contains("truncated (no footer"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");

    let missing = dir.join("no-such.mcap");
    let output = botlab(&["render"], &[&missing]);
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("no-such.mcap"));
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&run);
}
