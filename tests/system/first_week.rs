//! Issue 18's first-week findings: a place given on the command line (`--start`, `--goal`,
//! `--kidnap`) in unknown world space, in a wall, outside the world or out of the robot's reach
//! is refused up front (exit 2, the option named, nothing written); unknown world cells are
//! walls for the simulator. The default time limit fits the mission (explore on the embedded
//! world succeeds without `--max-sim-time`); `run` names a `--lidar-port` that is not there;
//! planned paths pass the middle of doors and corridors.

use crate::common;
use common::{repo, temp_dir};
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");
const OBSTACLE_SLAM: &str = "maps/obstacle_slam_10mx10m_5cm.map";

/// `botlab sim` with `args` into `out` (not created beforehand): exit code and stderr.
fn sim(out: &Path, args: &[&str]) -> (Option<i32>, String) {
    let output = Command::new(BIN)
        .arg("sim")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run botlab");
    (
        output.status.code(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

/// The run is refused with exit 2, naming `option` and saying `why`; nothing is written.
fn assert_refused(name: &str, args: &[&str], option: &str, why: &str) {
    let dir = temp_dir(name);
    let out = dir.join("out");
    let (code, stderr) = sim(&out, args);
    assert_eq!(code, Some(2), "{name}: {stderr}");
    let line = stderr
        .lines()
        .find(|l| l.starts_with("error:"))
        .unwrap_or_else(|| panic!("{name}: no error line in {stderr}"));
    assert!(
        line.starts_with(&format!("error: {option}: ")) && line.contains(why),
        "{name}: {line}"
    );
    assert!(!out.exists(), "{name}: {} was written", out.display());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Two walled 1 m rooms side by side with no door between them (0.05 m cells, origin 0,0).
fn sealed_rooms(dir: &Path) -> String {
    let (w, h) = (42, 22);
    let mut text = format!("0 0 {w} {h} 0.05\n");
    for y in 0..h {
        let row: Vec<&str> = (0..w)
            .map(|x| {
                let wall = x == 0 || x == w - 1 || x == 20 || y == 0 || y == h - 1;
                if wall { "127" } else { "-127" }
            })
            .collect();
        text.push_str(&row.join(" "));
        text.push('\n');
    }
    let path = dir.join("sealed.map");
    std::fs::write(&path, text).expect("write the world");
    path.display().to_string()
}

#[test]
fn a_start_in_unknown_world_space_is_refused() {
    // (0.5, -0.5) lies south of the obstacle_slam arena, in cells no lidar ever saw.
    let world = repo(OBSTACLE_SLAM);
    assert_refused(
        "start-unknown",
        &["--world", &world, "--start", "0.5,-0.5,1.0"],
        "--start",
        &format!("(0.500, -0.500) is in unknown space of {world}"),
    );
}

#[test]
fn a_kidnap_into_unknown_world_space_is_refused() {
    let world = repo(OBSTACLE_SLAM);
    assert_refused(
        "kidnap-unknown",
        &["--world", &world, "--kidnap", "20,0.5,-0.5,1.0"],
        "--kidnap",
        "unknown space",
    );
}

#[test]
fn a_goal_outside_the_world_or_in_a_wall_is_refused_before_the_run() {
    for (name, goal, why) in [
        ("goal-outside", "30,30", "outside the world"),
        ("goal-wall", "2.52,-1", "inside a wall"),
    ] {
        let args = ["--mission", "goto", "--estimator", "slam", "--goal", goal];
        assert_refused(name, &args, "--goal", why);
    }
    // On the known map of mcl as well as in the world.
    let map = repo("maps/rooms.map");
    let args = [
        "--mission",
        "goto",
        "--estimator",
        "mcl",
        "--map",
        &map,
        "--goal",
        "30,30",
    ];
    assert_refused("goal-mcl-outside", &args, "--goal", "outside the world");
}

#[test]
fn a_goal_or_kidnap_out_of_the_robots_reach_is_refused() {
    let dir = temp_dir("sealed-world");
    let world = sealed_rooms(&dir);
    let base = ["--world", world.as_str(), "--start", "0.5,0.5,0"];
    let goal = [
        &base[..],
        &[
            "--mission",
            "goto",
            "--estimator",
            "slam",
            "--goal",
            "1.5,0.5",
        ],
    ]
    .concat();
    assert_refused(
        "goal-sealed",
        &goal,
        "--goal",
        "cannot be reached from the start",
    );
    let kidnap = [&base[..], &["--kidnap", "5,1.5,0.5,0"]].concat();
    assert_refused(
        "kidnap-sealed",
        &kidnap,
        "--kidnap",
        "cannot be reached from the start",
    );
    // The same room is fine.
    let out = dir.join("same-room");
    let (code, stderr) = sim(
        &out,
        &[
            &base[..],
            &["--kidnap", "5,0.6,0.6,0", "--max-sim-time", "6"],
        ]
        .concat(),
    );
    assert_ne!(code, Some(2), "{stderr}");
    assert!(out.join("summary.json").is_file(), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn explore_with_the_default_time_limit_succeeds_on_the_embedded_world() {
    // No --max-sim-time: the default fits the mission (it took 142 s against a fixed 120 s
    // then; since issue 20's braking curves it takes about 105 s, but a default sized to the
    // world must still let it finish).
    let dir = temp_dir("explore-default-limit");
    let out = dir.join("out");
    let output = Command::new(BIN)
        .args([
            "sim",
            "--mission",
            "explore",
            "--estimator",
            "slam",
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("run botlab");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    let s = common::summary(&out);
    assert_eq!(s["outcome"], "succeeded", "{stdout}\n{stderr}");
    assert_eq!(output.status.code(), Some(0), "{stdout}\n{stderr}");
    assert!(
        common::number(&s, &["sim_time_s"]) > 60.0,
        "an exploration of the whole world, not a few metres"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `botlab plan` on `map` from `start` to `goal` (robot radius 0.1 m): the waypoints.
fn plan(map: &str, start: &str, goal: &str) -> Vec<[f64; 2]> {
    let output = Command::new(BIN)
        .args(["plan", "--map", map, "--start", start, "--goal", goal])
        .output()
        .expect("run botlab plan");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert_eq!(output.status.code(), Some(0), "{stdout}");
    stdout
        .lines()
        .skip(1)
        .map(|line| {
            let v: Vec<f64> = line
                .split_whitespace()
                .map(|w| w.parse().expect("a number"))
                .collect();
            [v[0], v[1]]
        })
        .collect()
}

/// Where the polyline `path` passes the narrowest free cross-section of `map`: (its width,
/// how far the path is from its centre there), both m. The cross-section through a point of
/// the path runs across the path's heading (along y where the path heads mostly in x, else
/// along x) over the free cells between two occupied ones; the narrowest along the path is the
/// door or corridor it passes, and of the points where it is that narrow (a wall's thickness,
/// a corridor's length) the middle one counts.
fn narrowest_passage(map: &botlab::map::OccupancyGrid, path: &[[f64; 2]]) -> (f64, f64) {
    let res = map.resolution_m;
    // The ends of the free run through cell (x, y) along (dx, dy), if occupied cells bound it.
    let run = |x: i64, y: i64, (dx, dy): (i64, i64)| -> Option<[(i64, i64); 2]> {
        let mut ends = [(x, y); 2];
        for (end, sign) in ends.iter_mut().zip([-1, 1]) {
            let (mut cx, mut cy) = (x, y);
            loop {
                let (nx, ny) = (cx + sign * dx, cy + sign * dy);
                if !map.in_bounds(nx, ny) {
                    return None;
                }
                if map.is_occupied(nx, ny) {
                    break;
                }
                (cx, cy) = (nx, ny);
            }
            *end = (cx, cy);
        }
        Some(ends)
    };
    // (width in cells, offset from the centre) at points 1/5 cell apart along the path.
    let mut samples: Vec<(i64, f64)> = Vec::new();
    for segment in path.windows(2) {
        let (a, b) = (segment[0], segment[1]);
        let across_y = (b[0] - a[0]).abs() >= (b[1] - a[1]).abs();
        let across = if across_y { (0, 1) } else { (1, 0) };
        let steps = ((b[0] - a[0]).hypot(b[1] - a[1]) / (0.2 * res))
            .ceil()
            .max(1.0) as usize;
        for i in 0..=steps {
            let t = i as f64 / steps as f64;
            let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
            let Some((x, y)) = map.cell_of(p[0], p[1]) else {
                continue;
            };
            let Some([lo, hi]) = run(x, y, across) else {
                continue;
            };
            let cells = (hi.0 - lo.0) + (hi.1 - lo.1) + 1;
            let (lx, ly) = map.cell_center(lo.0, lo.1);
            let (hx, hy) = map.cell_center(hi.0, hi.1);
            let off = if across_y {
                (p[1] - 0.5 * (ly + hy)).abs()
            } else {
                (p[0] - 0.5 * (lx + hx)).abs()
            };
            samples.push((cells, off));
        }
    }
    let narrowest = samples
        .iter()
        .map(|s| s.0)
        .min()
        .expect("the path passes walls");
    let there: Vec<f64> = samples
        .iter()
        .filter(|s| s.0 == narrowest)
        .map(|s| s.1)
        .collect();
    (narrowest as f64 * res, there[there.len() / 2])
}

/// The narrowest passage `plan` finds on `map` from `start` to `goal`: its width and the
/// path's offset from its middle, m.
fn passage_of_plan(map: &str, start: &str, goal: &str) -> (f64, f64) {
    let grid = botlab::map::load_map_file(Path::new(map)).expect("the map");
    let path = plan(map, start, goal);
    let (width, off) = narrowest_passage(&grid, &path);
    println!("{map}: a {width:.2} m passage, passed {off:.3} m from its middle: {path:?}");
    (width, off)
}

#[test]
fn a_path_through_a_door_passes_near_its_middle() {
    // The embedded world's 0.7 m doorway into the east room: the path went 0.125 m from its
    // lower jamb (0.228 m off the middle).
    let (width, off) = passage_of_plan(&repo("maps/rooms.map"), "0,0", "3.3,-1.2");
    assert!((0.65..0.75).contains(&width), "the doorway: {width} m");
    assert!(off <= 0.05, "{off:.3} m from the door's middle");
}

#[test]
fn a_path_through_a_corridor_passes_near_its_middle() {
    // On the obstacle_slam world, the way into the east corridor passes under the box, a 0.6 m
    // passage between it and the arena's slanted wall: the path went 0.102 m off its middle.
    let (width, off) = passage_of_plan(&repo(OBSTACLE_SLAM), "0.3,0.3", "1.3,2.15");
    assert!((0.55..0.65).contains(&width), "the passage: {width} m");
    assert!(off <= 0.05, "{off:.3} m from the passage's middle");
}

#[test]
fn run_names_the_lidar_port_that_is_not_there() {
    use crate::support::{EmulatedMbot, Firmware, MbotEmulatorConfig, out_dir, wait_exit};
    let mbot = EmulatedMbot::spawn(MbotEmulatorConfig::of(Firmware::W23)).expect("mbot emulator");
    let out = out_dir("no-lidar");
    let output = Command::new(BIN)
        .args(["run", "--mbot-port", &mbot.port_path()])
        .args(["--lidar-port", "/dev/nonexistent-lidar", "--out"])
        .arg(&out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start botlab run");
    let mut child = output;
    let status = wait_exit(&mut child, std::time::Duration::from_secs(20));
    let stderr = crate::support::stderr_of(&mut child);
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("error: --lidar-port: /dev/nonexistent-lidar"),
        "{stderr}"
    );
    assert!(!out.exists(), "no output folder");
    mbot.stop();
}
