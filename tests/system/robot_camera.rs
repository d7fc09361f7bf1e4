//! Issue 22's robot path for the camera: `botlab run` against the emulated MBot and RPLidar
//! with the camera fed from a folder of frames (`--camera-frames DIR`), which the simulator's
//! renderer drew of a tag in view: the real-camera path (the frame source, the detector, the
//! recording) runs as on the robot, and a bad folder stops the run before any motion command.

use crate::common::camera::{camera_channels, tag_frames};
use crate::common::temp_dir;
use crate::support::{
    EmulatedLidar, EmulatedMbot, Firmware, LidarEmulatorConfig, MbotEmulatorConfig, out_dir,
    spawn_run, stderr_of, wait_exit,
};
use botlab::algorithms::apriltag::TagDetector;
use botlab::config::{CameraConfig, ConfigFile};
use std::process::Command;
use std::time::Duration;

#[test]
fn run_with_frames_from_a_folder_records_the_detections_of_the_tag_in_them() {
    let dir = temp_dir("camera-frames");
    let frames = tag_frames(5, 30);
    for (k, frame) in frames.iter().enumerate() {
        // PNG and PGM alike, in name order.
        let extension = if k % 2 == 0 { "png" } else { "pgm" };
        frame
            .save(dir.join(format!("frame-{k:03}.{extension}")))
            .expect("write a frame");
    }
    let mbot = EmulatedMbot::spawn(MbotEmulatorConfig::of(Firmware::Current)).expect("mbot");
    let lidar = EmulatedLidar::spawn(LidarEmulatorConfig::default()).expect("lidar emulator");
    let out = out_dir("camera-frames");
    let dir_arg = dir.display().to_string();
    let mut child = spawn_run(
        &mbot,
        Some(&lidar),
        &out,
        &["--max-time", "5", "--camera-frames", &dir_arg],
    );
    let status = wait_exit(&mut child, Duration::from_secs(40));
    let stderr = stderr_of(&mut child);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(status.code().is_some(), "{status}\n{stderr}");
    assert!(stderr.contains("camera: 30 frames from"), "{stderr}");

    let (images, tags) = camera_channels(&out.join("run.mcap"));
    println!(
        "{} frames and {} /tags messages recorded",
        images.len(),
        tags.len()
    );
    // 3 s of frames at 10 Hz, recorded at 2 Hz.
    assert!(images.len() >= 4, "{} frames recorded", images.len());
    assert_eq!(images.len(), tags.len(), "each recorded frame has its tags");
    let config = CameraConfig::embedded().expect("embedded camera.ron");
    let mut detector =
        TagDetector::new(config.width, config.height, &config.detector).expect("detector");
    let mut last_index = None;
    for ((stamp, image), recorded) in images.iter().zip(&tags) {
        assert_eq!(*stamp, recorded.stamp_ns, "/tags is stamped with its frame");
        // Each recorded frame is one of the folder's, in the folder's order.
        let index = frames
            .iter()
            .position(|f| f == image)
            .expect("a recorded frame is one of the folder's");
        assert!(
            last_index < Some(index),
            "frame {index} after {last_index:?}"
        );
        last_index = Some(index);
        // Its detections are the tag's, where the detector finds it in that frame.
        let found = detector.detect(image);
        assert_eq!(found.len(), 1, "frame {index}");
        assert_eq!(recorded.tags.len(), 1, "frame {index}: {recorded:?}");
        let (id, corners) = &recorded.tags[0];
        assert_eq!(*id, 5);
        for (c, d) in corners.iter().zip(&found[0].corners_px) {
            // Foxglove's pixel coordinates put the top-left pixel's corner at the origin.
            assert!(
                (c[0] - 0.5 - d[0]).abs() < 1e-9 && (c[1] - 0.5 - d[1]).abs() < 1e-9,
                "frame {index}: {corners:?} against {:?}",
                found[0].corners_px
            );
        }
    }
}

#[test]
fn a_bad_frame_folder_is_refused_before_any_motion_command() {
    let base = temp_dir("camera-frames-bad");
    let empty = base.join("empty");
    std::fs::create_dir_all(&empty).expect("mkdir");
    let small = base.join("small");
    std::fs::create_dir_all(&small).expect("mkdir");
    image::GrayImage::new(640, 480)
        .save(small.join("a.png"))
        .expect("write");
    image::GrayImage::new(320, 240)
        .save(small.join("b.png"))
        .expect("write");
    let mbot = EmulatedMbot::spawn(MbotEmulatorConfig::of(Firmware::Current)).expect("mbot");
    let cases = [
        (base.join("missing"), "missing: cannot read the folder"),
        (empty.clone(), "empty: no .png or .pgm frames"),
        (
            small.clone(),
            "b.png: 320 x 240 px, but camera.ron's camera is 640 x 480",
        ),
    ];
    for (dir, expected) in cases {
        let out = out_dir("camera-frames-bad");
        let output = Command::new(env!("CARGO_BIN_EXE_botlab"))
            .args(["run", "--mbot-port", &mbot.port_path(), "--camera-frames"])
            .arg(&dir)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("run");
        let stderr = String::from_utf8_lossy(&output.stderr);
        println!("{stderr}");
        assert_eq!(output.status.code(), Some(2), "{stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(
            stderr.contains("--camera-frames") && stderr.contains(expected),
            "names the option and {expected:?}: {stderr}"
        );
        assert!(!out.exists(), "no output folder for a refused run");
    }
    assert!(
        mbot.received_commands().is_empty(),
        "the board got commands: {:?}",
        mbot.received_commands()
    );
}

/// `--camera DEVICE` opens a Video4Linux camera in a build with `--features v4l`. The default
/// build (the one the tests run) refuses it before any port is opened, saying how to get it;
/// with the feature, a device that is not there is refused the same way, naming it.
#[test]
fn a_camera_device_that_cannot_give_frames_is_refused_before_any_motion_command() {
    let mbot = EmulatedMbot::spawn(MbotEmulatorConfig::of(Firmware::Current)).expect("mbot");
    let out = out_dir("camera-device");
    let output = Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args(["run", "--mbot-port", &mbot.port_path()])
        .args(["--camera", "/dev/no-such-video-device", "--out"])
        .arg(&out)
        .output()
        .expect("run");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let expected = if cfg!(feature = "v4l") {
        "/dev/no-such-video-device: cannot open"
    } else {
        "built without Video4Linux; build it with `cargo build --release --features v4l`"
    };
    assert!(
        stderr.contains("--camera") && stderr.contains(expected),
        "names the option and {expected:?}: {stderr}"
    );
    assert!(!out.exists(), "no output folder for a refused run");
    assert!(mbot.received_commands().is_empty());
}
