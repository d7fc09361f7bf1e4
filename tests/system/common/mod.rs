//! Small helpers shared by the system tests: fresh output folders, repository paths, reads
//! from `summary.json` and checks of the pictures a run draws; the generated maze in
//! `maze`. (The device emulators are in `support/`.)

// Each test binary uses a subset of these helpers.
#![allow(dead_code)]

use botlab::app::pictures::colours;
use botlab::map::{CellClass, GridGeometry, OccupancyGrid};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

pub mod camera;
pub mod maze;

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

/// `summary.json` of a run's output folder. Every run read through here is also checked for
/// a silent stall (`assert_no_silent_stall`) and, with the guard on, for collisions
/// (`assert_no_collision_under_the_guard`).
pub fn summary(dir: &Path) -> serde_json::Value {
    let path = dir.join("summary.json");
    let text =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    let summary =
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("parse {}: {e}", path.display()));
    assert_no_silent_stall(&summary, &path);
    assert_no_collision_under_the_guard(&summary, &path);
    summary
}

/// Issue 19: with the collision guard on, no simulated run touches a wall, whatever its
/// mission, estimator or world. Only a run with `--no-guard` (no `guard` section) may.
pub fn assert_no_collision_under_the_guard(summary: &serde_json::Value, from: &Path) {
    let Some(collisions) = summary["collisions"].as_u64() else {
        return;
    };
    if summary["guard"].is_null() {
        return;
    }
    assert_eq!(
        collisions,
        0,
        "{}: {collisions} collisions with the guard on",
        from.display()
    );
}

/// The same two checks for a run stepped in the test's own process (`run_until_done` or a
/// tick loop): the simulator's truth metrics and collision count in `app`'s world.
pub fn assert_sound_run(app: &botlab::schedule::RobotApp, what: &str) {
    let world = &app.world;
    if let Some(metrics) = world.get_resource::<botlab::sim::TruthMetrics>() {
        let timeout = botlab::config::WatchdogConfig::default().no_progress_timeout_s;
        let still = metrics.longest_still_running_s;
        assert!(
            still <= timeout + 1.0,
            "{what}: the robot stood still for {still:.1} s with its mission running (the \
             watchdog's timeout is {timeout} s)"
        );
    }
    let guard_on = !world.contains_resource::<botlab::systems::guard::GuardOff>()
        && world.contains_resource::<botlab::systems::guard::Guard>();
    if guard_on && let Some(stats) = world.get_resource::<botlab::sim::SimStats>() {
        assert_eq!(stats.collisions, 0, "{what}: collisions with the guard on");
    }
}

/// Issue 19: a true robot never stands still with its mission running for longer than the
/// progress watchdog's timeout (the shipped `control.ron`'s) plus 1 s. From the simulator's
/// truth (`truth_metrics.longest_still_running_s`), so runs on the robot are not checked.
pub fn assert_no_silent_stall(summary: &serde_json::Value, from: &Path) {
    let Some(still) = summary["truth_metrics"]["longest_still_running_s"].as_f64() else {
        return;
    };
    let timeout = botlab::config::WatchdogConfig::default().no_progress_timeout_s;
    assert!(
        still <= timeout + 1.0,
        "{}: the robot stood still for {still:.1} s with its mission running (the watchdog's \
         timeout is {timeout} s)",
        from.display()
    );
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

/// The pictures in `pictures` of an odometry run in the embedded world whose output folder is
/// `run`: `map.png` shows the world's walls and the true path of `run/trajectory.csv` where
/// the trajectory puts it, but no particle; `plots/` has the wheel speeds but no particle plot.
pub fn assert_odometry_pictures(pictures: &Path, run: &Path) {
    let map = image::open(pictures.join("map.png"))
        .expect("image")
        .to_rgb8();
    assert!(
        pixels_of(&map, colours::OCCUPIED) >= 200,
        "the world's walls"
    );
    assert!(pixels_of(&map, colours::TRUE_PATH) >= 50);
    assert_eq!(pixels_of(&map, colours::PARTICLES), 0, "no particles");
    let world =
        botlab::map::load_map_file(&repo_path("maps/rooms.map")).expect("the embedded world");
    assert_true_path_drawn_where_it_was(&map, &world, &run.join("trajectory.csv"));
    assert!(pictures.join("plots/wheel_speeds.png").is_file());
    assert!(!pictures.join("plots/particles.png").exists());
}

/// The true and estimated positions (x, y) of every row of a `trajectory.csv` (the true ones
/// of rows that have them).
pub fn trajectory_positions(csv: &Path) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let text = std::fs::read_to_string(csv).unwrap_or_else(|e| panic!("{}: {e}", csv.display()));
    let (mut truth, mut estimate) = (Vec::new(), Vec::new());
    for row in text.lines().skip(1) {
        let f: Vec<&str> = row.split(',').collect();
        let at = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok());
        if let (Some(x), Some(y)) = (at(1), at(2)) {
            truth.push([x, y]);
        }
        if let (Some(x), Some(y)) = (at(4), at(5)) {
            estimate.push([x, y]);
        }
    }
    (truth, estimate)
}

/// How `map.png` places the world: the drawn map cropped to its known cells and paths (0.5 m
/// margin, as the picture does), `scale` pixels a cell, y up; the legend is to the right of
/// `map_width_px`.
#[derive(Clone, Copy, Debug)]
pub struct PictureFrame {
    /// The cropped map's geometry.
    pub geometry: GridGeometry,
    /// Pixels per cell.
    pub scale: u32,
    /// Width of the map part of the picture, px.
    pub map_width_px: u32,
}

impl PictureFrame {
    /// The frame of `picture`, drawn from `map` with `paths` on it. The crop is worked out here
    /// from the map's known cells and the paths (the planned path and the particles lie in
    /// known cells, so they do not widen it); the scale is the picture's height over the
    /// crop's (an integer: each cell is `scale` x `scale` pixels). Panics, saying why, when the
    /// picture's size does not fit that crop.
    pub fn of(picture: &image::RgbImage, map: &OccupancyGrid, paths: &[&[[f64; 2]]]) -> Self {
        let g = *map.geometry();
        let (mut x0, mut y0, mut x1, mut y1) = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
        let mut include = |(x, y): (i64, i64)| {
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
        };
        for ((x, y), &v) in map.iter_cells() {
            if v != 0 {
                include((x as i64, y as i64));
            }
        }
        for p in paths.iter().flat_map(|p| p.iter()) {
            if let Some(cell) = g.cell_of(p[0], p[1]) {
                include(cell);
            }
        }
        assert!(x0 <= x1, "nothing to draw");
        let margin = (0.5 / g.resolution_m).ceil() as i64;
        let (x0, y0) = ((x0 - margin).max(0), (y0 - margin).max(0));
        let x1 = (x1 + margin).min(g.width as i64 - 1);
        let y1 = (y1 + margin).min(g.height as i64 - 1);
        let (width, height) = ((x1 - x0 + 1) as u32, (y1 - y0 + 1) as u32);
        let (ox, oy) = g.cell_lower_left(x0, y0);
        let scale = picture.height() / height;
        assert!(
            (1..=4).contains(&scale)
                && picture.height() == height * scale
                && picture.width() > width * scale,
            "a {}x{} picture does not draw a crop of {width}x{height} cells",
            picture.width(),
            picture.height()
        );
        Self {
            geometry: GridGeometry::new(ox, oy, width as usize, height as usize, g.resolution_m),
            scale,
            map_width_px: width * scale,
        }
    }

    /// The pixel (column, row) where the picture draws the point `p`, m.
    pub fn pixel(&self, p: [f64; 2]) -> (i64, i64) {
        let (fx, fy) = self.geometry.world_to_grid(p[0], p[1]);
        let scale = f64::from(self.scale);
        let height_px = (self.geometry.height as u32 * self.scale) as f64;
        (
            (fx * scale).round() as i64,
            (height_px - fy * scale).round() as i64,
        )
    }

    /// Whether `(x, y)` is a pixel of the map part of `picture` (not the legend).
    fn in_map(&self, x: i64, y: i64) -> bool {
        x >= 0
            && y >= 0
            && x < i64::from(self.map_width_px)
            && y < (self.geometry.height as u32 * self.scale) as i64
    }
}

/// Of the map's cells inside the picture's crop, at least 95 % show their class's colour at
/// their centre pixel (the rest are under a path, particles or frontiers): the frame places the
/// map where the picture does.
fn assert_cells_drawn_in_frame(
    picture: &image::RgbImage,
    map: &OccupancyGrid,
    frame: &PictureFrame,
) {
    let (mut cells, mut matching) = (0u64, 0u64);
    let g = frame.geometry;
    for y in 0..g.height as i64 {
        for x in 0..g.width as i64 {
            let (cx, cy) = g.cell_center(x, y);
            let Some((mx, my)) = map.cell_of(cx, cy) else {
                continue;
            };
            let colour = match CellClass::of(map.get(mx, my)) {
                CellClass::Free => colours::FREE,
                CellClass::Unknown => colours::UNKNOWN,
                CellClass::Occupied => colours::OCCUPIED,
            };
            let (px, py) = frame.pixel([cx, cy]);
            cells += 1;
            if frame.in_map(px, py) && picture.get_pixel(px as u32, py as u32).0 == colour {
                matching += 1;
            }
        }
    }
    println!("map cells: {matching} of {cells} drawn in their colour where the frame puts them");
    assert!(
        matching * 100 >= cells * 95,
        "only {matching} of {cells} map cells drawn in their colour where the frame puts them"
    );
}

/// How far (in pixels) a drawn path's pixel may lie from the polyline of the points it was
/// drawn from: its stroke is 2 px wide, and the picture rounds each point to a pixel.
const PATH_STROKE_REACH_PX: f64 = 2.0;

/// `map.png` (`picture`, drawn from `map`) draws the true path of `trajectory` (a
/// trajectory.csv) where its rows put it, at the picture's scale: at most 1 px from the pixel
/// of at least 60 % of the rows (measured: 72 % after a square; the estimated and planned
/// paths, drawn over it, hide the rest, and 98 % of the rows must be one or the other), and at
/// most 1 % of the true-path pixels more than [`PATH_STROKE_REACH_PX`] from the polyline
/// through the rows.
pub fn assert_true_path_drawn_where_it_was(
    picture: &image::RgbImage,
    map: &OccupancyGrid,
    trajectory: &Path,
) {
    let (truth, estimate) = trajectory_positions(trajectory);
    assert!(truth.len() >= 2, "no true path in {}", trajectory.display());
    let frame = PictureFrame::of(picture, map, &[&truth, &estimate]);
    assert_cells_drawn_in_frame(picture, map, &frame);
    let colour = colours::TRUE_PATH;
    let is_path =
        |x: i64, y: i64| frame.in_map(x, y) && picture.get_pixel(x as u32, y as u32).0 == colour;

    // Each row's pixel has the path's colour within 1 px, or else (where the true path is
    // drawn over) the colour of a layer drawn after it.
    let drawn_over = [
        colours::ESTIMATED_PATH,
        colours::PLANNED_PATH,
        colours::PARTICLES,
    ];
    let within_1_px = |p: &[f64; 2], of: &dyn Fn([u8; 3]) -> bool| {
        let (x, y) = frame.pixel(*p);
        (-1..=1).any(|dy| {
            (-1..=1).any(|dx| {
                frame.in_map(x + dx, y + dy)
                    && of(picture.get_pixel((x + dx) as u32, (y + dy) as u32).0)
            })
        })
    };
    let found = truth
        .iter()
        .filter(|p| within_1_px(p, &|c| c == colour))
        .count();
    let hidden = truth
        .iter()
        .filter(|p| {
            !within_1_px(p, &|c| c == colour) && within_1_px(p, &|c| drawn_over.contains(&c))
        })
        .count();

    // The pixels within reach of the polyline through the rows' pixels.
    let (w, h) = (frame.map_width_px as i64, picture.height() as i64);
    let mut near = vec![false; (w * h) as usize];
    let reach = PATH_STROKE_REACH_PX;
    let pixels: Vec<(f64, f64)> = truth
        .iter()
        .map(|p| {
            let (x, y) = frame.pixel(*p);
            (x as f64, y as f64)
        })
        .collect();
    for pair in pixels.windows(2) {
        let ((ax, ay), (bx, by)) = (pair[0], pair[1]);
        let lo_x = (ax.min(bx) - reach).floor().max(0.0) as i64;
        let hi_x = (ax.max(bx) + reach).ceil().min((w - 1) as f64) as i64;
        let lo_y = (ay.min(by) - reach).floor().max(0.0) as i64;
        let hi_y = (ay.max(by) + reach).ceil().min((h - 1) as f64) as i64;
        let (ex, ey) = (bx - ax, by - ay);
        let length2 = ex * ex + ey * ey;
        for y in lo_y..=hi_y {
            for x in lo_x..=hi_x {
                let (px, py) = (x as f64 - ax, y as f64 - ay);
                let f = if length2 > 0.0 {
                    ((px * ex + py * ey) / length2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                if (px - f * ex).hypot(py - f * ey) <= reach {
                    near[(y * w + x) as usize] = true;
                }
            }
        }
    }
    let (mut drawn, mut far) = (0usize, 0usize);
    for y in 0..h {
        for x in 0..w {
            if is_path(x, y) {
                drawn += 1;
                if !near[(y * w + x) as usize] {
                    far += 1;
                }
            }
        }
    }
    println!(
        "true path: {found} of {} rows drawn within 1 px, {hidden} more under a later layer; \
         {far} of {drawn} pixels more than {reach} px from the rows' polyline ({} px a cell)",
        truth.len(),
        frame.scale
    );
    assert!(
        found * 100 >= truth.len() * 60,
        "the true path is drawn within 1 px of only {found} of {} rows",
        truth.len()
    );
    assert!(
        (found + hidden) * 100 >= truth.len() * 98,
        "of {} rows, only {found} have the true path within 1 px and {hidden} a layer drawn \
         over it",
        truth.len()
    );
    assert!(drawn >= 50, "{drawn} true-path pixels");
    assert!(
        far * 100 <= drawn,
        "{far} of {drawn} true-path pixels lie more than {reach} px from the trajectory"
    );
}

/// The times (s) at which a run's log says the localization locked (first lock or again).
pub fn lock_times(stderr: &str) -> Vec<f64> {
    stderr
        .lines()
        .filter(|l| {
            l.contains("localization converged at t =") || l.contains("locked again at t =")
        })
        .filter_map(|l| {
            let rest = l.split("t = ").nth(1)?;
            rest.split(" s").next()?.trim().parse().ok()
        })
        .collect()
}

/// Position and heading error of the estimate against the truth in `trajectory.csv` at the
/// first row at or after `t` (m, rad): a lock is declared in the tick's Estimate stage, its
/// row written in the Record stage.
pub fn error_at(csv: &Path, t: f64) -> (f64, f64) {
    let text = std::fs::read_to_string(csv).unwrap_or_else(|e| panic!("{}: {e}", csv.display()));
    for row in text.lines().skip(1) {
        let f: Vec<f64> = row
            .split(',')
            .map(|v| v.parse().unwrap_or(f64::NAN))
            .collect();
        if f.len() >= 7 && f[0] >= t - 1e-9 {
            let d = (f[1] - f[4]).hypot(f[2] - f[5]);
            let h = (f[3] - f[6]).sin().atan2((f[3] - f[6]).cos()).abs();
            return (d, h);
        }
    }
    panic!("no trajectory row at t = {t}");
}

/// `botlab world ARGS --out OUT` (OUT must be empty or missing); panics, with the generator's
/// stderr, if it fails.
pub fn generate_world(args: &[&str], out: &Path) {
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_botlab"))
        .arg("world")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run botlab world");
    assert_eq!(
        output.status.code(),
        Some(0),
        "world {args:?}:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// `run(kind, seed)` for every pair at once, each on its own thread; a run's panic is the
/// test's, after every run has ended.
pub fn run_each_at_once<T: Send>(
    runs: &[(&'static str, u64)],
    run: impl Fn(&'static str, u64) -> T + Sync,
) -> Vec<T> {
    let run = &run;
    let results: Vec<std::thread::Result<T>> = std::thread::scope(|scope| {
        let handles: Vec<_> = runs
            .iter()
            .map(|&(kind, seed)| scope.spawn(move || run(kind, seed)))
            .collect();
        handles.into_iter().map(|h| h.join()).collect()
    });
    results
        .into_iter()
        .map(|r| r.unwrap_or_else(|panic| std::panic::resume_unwind(panic)))
        .collect()
}
