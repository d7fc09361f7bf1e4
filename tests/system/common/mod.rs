//! Small helpers shared by the system tests: fresh output folders, repository paths, reads
//! from `summary.json` and checks of the pictures a run draws. (The device emulators are in
//! `support/`.)

// Each test binary uses a subset of these helpers.
#![allow(dead_code)]

use botlab::app::pictures::colours;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

/// The folder holding this test process's output folders, `botlab-tests-PID` in the system's
/// temp folder. Made once per process; the roots of earlier test processes that have ended are
/// removed then, so that repeated runs do not pile up outputs (a failed run's outputs stay
/// for inspection until the next run).
fn process_root() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let temp = std::env::temp_dir();
        if let Ok(entries) = std::fs::read_dir(&temp) {
            for entry in entries.flatten() {
                let name = entry.file_name();
                let pid = name.to_str().and_then(|n| n.strip_prefix("botlab-tests-"));
                let ended = pid.and_then(|p| p.parse::<u32>().ok()).is_some_and(|pid| {
                    pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists()
                });
                // Only where /proc tells which processes are alive (Linux).
                if ended && Path::new("/proc/self").exists() {
                    let _ = std::fs::remove_dir_all(entry.path());
                }
            }
        }
        temp.join(format!("botlab-tests-{}", std::process::id()))
    })
}

/// A fresh, empty folder for one test's outputs, unique to this process and `name` (a counter
/// keeps two calls with the same name apart), under [`process_root`].
pub fn temp_dir(name: &str) -> PathBuf {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let dir = process_root().join(format!(
        "{name}-{}",
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create the test's temp dir");
    dir
}

/// A path inside the repository, as a string for a command line.
pub fn repo(path: &str) -> String {
    repo_path(path).display().to_string()
}

/// A path inside the repository.
pub fn repo_path(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

/// The number at `path` in a JSON document (e.g. `summary.json`), or a panic naming the path.
pub fn number(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut v = v;
    for key in path {
        v = &v[*key];
    }
    v.as_f64()
        .unwrap_or_else(|| panic!("{path:?} is not a number: {v}"))
}

/// `summary.json` of a run's output folder.
pub fn summary(dir: &Path) -> serde_json::Value {
    let path = dir.join("summary.json");
    let text =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parse {}: {e}", path.display()))
}

/// (log time, message bytes) of every message on `topic`.
pub fn stream(file: &Path, topic: &str) -> Vec<(u64, Vec<u8>)> {
    let bytes = std::fs::read(file).expect("recording");
    mcap::MessageStream::new(&bytes)
        .expect("mcap")
        .map(|m| m.expect("message"))
        .filter(|m| m.channel.topic == topic)
        .map(|m| (m.log_time, m.data.into_owned()))
        .collect()
}

/// The estimate columns of trajectory.csv.
pub fn estimates(out: &Path) -> Vec<String> {
    std::fs::read_to_string(out.join("trajectory.csv"))
        .expect("trajectory")
        .lines()
        .skip(1)
        .map(|row| row.split(',').skip(4).take(3).collect::<Vec<_>>().join(","))
        .collect()
}

/// The plots every SLAM run draws in `plots/`.
pub const PLOTS: [&str; 4] = [
    "position_error.png",
    "heading_error.png",
    "wheel_speeds.png",
    "particles.png",
];

/// (layer, colour, fewest pixels) of every layer `map.png` shows after a SLAM square in the
/// embedded world.
pub const SLAM_SQUARE_LAYERS: [(&str, [u8; 3], usize); 8] = [
    ("free cells", colours::FREE, 1000),
    ("unknown cells", colours::UNKNOWN, 1000),
    ("occupied cells", colours::OCCUPIED, 200),
    ("true path", colours::TRUE_PATH, 50),
    ("estimated path", colours::ESTIMATED_PATH, 50),
    ("planned path", colours::PLANNED_PATH, 50),
    ("particles", colours::PARTICLES, 20),
    ("frontiers", colours::FRONTIERS, 20),
];

/// The number of pixels of exactly `colour` in `image`.
pub fn pixels_of(image: &image::RgbImage, colour: [u8; 3]) -> usize {
    image.pixels().filter(|p| p.0 == colour).count()
}

/// Each (layer, colour, fewest pixels) of `layers` has at least that many pixels in `map`, or
/// a panic naming the layer.
pub fn assert_layers(map: &image::RgbImage, layers: &[(&str, [u8; 3], usize)]) {
    for &(layer, colour, at_least) in layers {
        let n = pixels_of(map, colour);
        assert!(n >= at_least, "{layer}: {n} pixels of {colour:?}");
    }
}

/// Every one of [`PLOTS`] in `plots` is an image of at least 400 x 200 with something drawn on
/// it (not one colour).
pub fn assert_plots_drawn(plots: &Path) {
    for plot in PLOTS {
        let image = image::open(plots.join(plot))
            .unwrap_or_else(|e| panic!("{plot}: {e}"))
            .to_rgb8();
        assert!(image.width() >= 400 && image.height() >= 200, "{plot}");
        let first = image.get_pixel(0, 0).0;
        let drawn = image.pixels().filter(|p| p.0 != first).count();
        assert!(drawn > 1000, "{plot}: {drawn} pixels drawn");
    }
}

/// The pictures in `dir` of an odometry run (no particle filter): `map.png` shows the world's
/// walls and the true path but no particle, `plots/` has the wheel speeds but no particle
/// plot.
pub fn assert_odometry_pictures(dir: &Path) {
    let map = image::open(dir.join("map.png")).expect("image").to_rgb8();
    assert!(
        pixels_of(&map, colours::OCCUPIED) >= 200,
        "the world's walls"
    );
    assert!(pixels_of(&map, colours::TRUE_PATH) >= 50);
    assert_eq!(pixels_of(&map, colours::PARTICLES), 0, "no particles");
    assert!(dir.join("plots/wheel_speeds.png").is_file());
    assert!(!dir.join("plots/particles.png").exists());
}
