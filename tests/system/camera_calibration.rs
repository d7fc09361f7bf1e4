//! `botlab calibrate camera --frames DIR`: simulated frames of a tag grid (camera.ron's true
//! camera, its sim's noise and blur) written as PNG and PGM files; the command gives back
//! camera.ron's intrinsics within issue 22's bounds, and refuses bad folders and boards
//! naming the file.

use super::common::temp_dir;
use botlab::algorithms::camera::render_board;
use botlab::algorithms::camera::test_scenes::calibration_board_poses;
use botlab::algorithms::camera_calibration::AprilGrid;
use botlab::config::{CameraConfig, ConfigFile};
use botlab::resources::stream_rng;
use std::path::Path;
use std::process::{Command, Output};

fn calibrate_camera(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args(["calibrate", "camera"])
        .args(args)
        .output()
        .expect("run botlab")
}

/// `count` rendered frames of the default board in `dir`, every third as PGM.
fn write_frames(dir: &Path, count: usize) {
    let config = CameraConfig::embedded().expect("embedded camera.ron");
    let camera = config.camera();
    for (k, pose) in calibration_board_poses(count).iter().enumerate() {
        let mut rng = stream_rng(k as u64, "test/calibrate-camera-cli");
        let frame = render_board(&camera, &AprilGrid::default(), pose, &config.sim, &mut rng);
        let extension = if k % 3 == 2 { "pgm" } else { "png" };
        frame
            .save(dir.join(format!("frame{k:02}.{extension}")))
            .expect("write a frame");
    }
}

/// The number after `key` in `text` ("fx: 500.123," or "RMS 0.084 px,").
fn value_after(text: &str, key: &str) -> f64 {
    let at = text.find(key).unwrap_or_else(|| panic!("{key} in {text}")) + key.len();
    let rest = &text[at..];
    let end = rest.find([',', ')']).expect("a number's end");
    let number = rest[..end].split_whitespace().next().expect("a number");
    number.parse().expect("a number")
}

#[test]
fn the_cli_recovers_simulated_intrinsics_within_1_percent_and_2_px() {
    let dir = temp_dir("calibrate-camera");
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).expect("frames dir");
    write_frames(&frames, 15);
    // A file that is not a frame is ignored.
    std::fs::write(frames.join("notes.txt"), "board at 0.3 to 0.45 m").expect("write");
    let out = dir.join("camera_fragment.ron");
    let output = calibrate_camera(&[
        "--frames",
        &frames.display().to_string(),
        "--k3",
        "--out",
        &out.display().to_string(),
    ]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(stdout.contains("frame02.pgm: 36 board tags"), "{stdout}");
    assert!(stdout.contains("15 frames: fx"), "{stdout}");
    let fragment = std::fs::read_to_string(&out).expect("the fragment");
    let truth = CameraConfig::embedded().expect("camera.ron").intrinsics;
    let (fx, fy) = (value_after(&fragment, "fx:"), value_after(&fragment, "fy:"));
    let (cx, cy) = (value_after(&fragment, "cx:"), value_after(&fragment, "cy:"));
    assert!((fx / truth.fx - 1.0).abs() <= 0.01, "fx {fx}: {fragment}");
    assert!((fy / truth.fy - 1.0).abs() <= 0.01, "fy {fy}: {fragment}");
    assert!(
        (cx - truth.cx).abs() <= 2.0 && (cy - truth.cy).abs() <= 2.0,
        "{fragment}"
    );
    let rms = value_after(&fragment, "reprojection RMS");
    assert!(rms < 0.25, "RMS {rms} px: {fragment}");
    // An existing --out is refused without --force.
    let again = calibrate_camera(&[
        "--frames",
        &frames.display().to_string(),
        "--out",
        &out.display().to_string(),
    ]);
    assert_eq!(again.status.code(), Some(2));
}

#[test]
fn bad_folders_frames_and_boards_are_refused_naming_the_file() {
    let dir = temp_dir("calibrate-camera-bad");
    let stderr = |o: &Output| String::from_utf8_lossy(&o.stderr).into_owned();
    // No frames.
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).expect("dir");
    let o = calibrate_camera(&["--frames", &empty.display().to_string()]);
    assert!(
        !o.status.success() && stderr(&o).contains("no .png or .pgm frames"),
        "{}",
        stderr(&o)
    );
    // A missing folder.
    let missing = dir.join("missing");
    let o = calibrate_camera(&["--frames", &missing.display().to_string()]);
    assert!(
        !o.status.success() && stderr(&o).contains("cannot read the folder"),
        "{}",
        stderr(&o)
    );
    // An unreadable frame is named.
    let broken = dir.join("broken");
    std::fs::create_dir_all(&broken).expect("dir");
    std::fs::write(broken.join("frame00.png"), b"not a png").expect("write");
    let o = calibrate_camera(&["--frames", &broken.display().to_string()]);
    assert!(
        stderr(&o).contains("frame00.png: cannot read the image"),
        "{}",
        stderr(&o)
    );
    // Too few views: two frames of the board.
    let two = dir.join("two");
    std::fs::create_dir_all(&two).expect("dir");
    write_frames(&two, 2);
    let o = calibrate_camera(&["--frames", &two.display().to_string()]);
    assert!(
        stderr(&o).contains("2 usable views of the board, at least 3"),
        "{}",
        stderr(&o)
    );
    // A board file with a field out of range names the file and line.
    let board = dir.join("board.ron");
    std::fs::write(
        &board,
        "(\n  rows: 6,\n  columns: 6,\n  tag_size_m: 0.024,\n  spacing_m: 0.001,\n  first_id: 0,\n)\n",
    )
    .expect("write");
    let o = calibrate_camera(&[
        "--frames",
        &two.display().to_string(),
        "--board",
        &board.display().to_string(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("board.ron:5: spacing_m"),
        "{}",
        stderr(&o)
    );
    // An unknown field too.
    std::fs::write(
        &board,
        "(rows: 6, columns: 6, tag_size_m: 0.024, spacing_m: 0.0072, first_id: 0, colour: 1)",
    )
    .expect("write");
    let o = calibrate_camera(&[
        "--frames",
        &two.display().to_string(),
        "--board",
        &board.display().to_string(),
    ]);
    assert!(
        stderr(&o).contains("board.ron:1") && stderr(&o).contains("colour"),
        "{}",
        stderr(&o)
    );
}
