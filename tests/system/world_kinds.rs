//! `botlab world office|cluttered|corridor|open|symmetric` (issue 20): each kind writes a
//! map, a start and a tour that the simulator takes (a path mission along the tour's first
//! points, by odometry, succeeds without a collision), the same seed writes the same files,
//! and a bad option exits 2 naming it, writing nothing.

use crate::common::{summary, temp_dir};
use std::path::Path;
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_botlab");
const KINDS: [&str; 5] = ["office", "cluttered", "corridor", "open", "symmetric"];

fn world(args: &[&str], out: &Path) -> Output {
    Command::new(BIN)
        .arg("world")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run botlab world")
}

#[test]
fn every_kind_writes_a_world_the_simulator_drives_and_one_seed_one_world() {
    for kind in KINDS {
        let dir = temp_dir(&format!("world-{kind}"));
        let output = world(&[kind, "--seed", "2"], &dir);
        let stdout = String::from_utf8_lossy(&output.stdout);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(0), "{kind}:\n{stderr}");
        assert!(stdout.starts_with(kind), "{kind}: {stdout}");
        let map = std::fs::read_to_string(dir.join("world.map")).expect("world.map");
        let grid = botlab::map::parse_map(&map, "world.map").expect("a .map file");
        assert!(grid.width > 100 && grid.height > 100, "{kind}");
        let tour = botlab::waypoints::load_waypoints(&dir.join("tour.txt")).expect("waypoints");
        assert!(tour.len() >= 4, "{kind}: {} tour points", tour.len());
        let again = temp_dir(&format!("world-{kind}-again"));
        assert_eq!(world(&[kind, "--seed", "2"], &again).status.code(), Some(0));
        for file in ["world.map", "start.txt", "tour.txt"] {
            let a = std::fs::read(dir.join(file)).expect("first");
            let b = std::fs::read(again.join(file)).expect("second");
            assert!(
                a == b,
                "{kind}: {file} differs between two runs of one seed"
            );
        }
        let other = temp_dir(&format!("world-{kind}-other"));
        assert_eq!(world(&[kind, "--seed", "3"], &other).status.code(), Some(0));
        assert!(
            std::fs::read(other.join("world.map")).expect("map") != map.as_bytes(),
            "{kind}: seeds 2 and 3 give the same map"
        );
        // The first 4 points of the tour, driven by odometry.
        let first: String = std::fs::read_to_string(dir.join("tour.txt"))
            .expect("tour")
            .lines()
            .filter(|l| !l.starts_with('#'))
            .take(4)
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(dir.join("short.txt"), first).expect("write");
        let start = std::fs::read_to_string(dir.join("start.txt")).expect("start.txt");
        let run = dir.join("run");
        let output = Command::new(BIN)
            .args(["sim", "--mission", "path", "--estimator", "odometry"])
            .arg("--world")
            .arg(dir.join("world.map"))
            .args(["--start", start.trim(), "--waypoints"])
            .arg(dir.join("short.txt"))
            .arg("--out")
            .arg(&run)
            .output()
            .expect("run botlab sim");
        let s = summary(&run);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(s["outcome"], "succeeded", "{kind}: {stderr}");
        assert_eq!(s["collisions"], 0, "{kind}: {stderr}");
        for d in [&dir, &again, &other] {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

#[test]
fn a_bad_option_of_every_kind_is_named_and_nothing_is_written() {
    let cases: [(&str, &str, &str); 22] = [
        ("office", "--length-m", "2"),
        ("office", "--corridor-m", "0.5"),
        ("office", "--room-width-m", "1.5"),
        ("office", "--room-depth-m", "nan"),
        ("office", "--door-m", "0.3"),
        ("office", "--boxes", "5"),
        ("cluttered", "--width-m", "0.5"),
        ("cluttered", "--height-m", "1e9"),
        ("cluttered", "--boxes", "201"),
        ("cluttered", "--lane-m", "0.5"),
        ("corridor", "--legs", "0"),
        ("corridor", "--length-m", "8.01"),
        ("corridor", "--corridor-m", "0.5"),
        ("corridor", "--wall-cells", "-1"),
        ("open", "--width-m", "8"),
        ("open", "--pillars", "51"),
        ("open", "--lane-m", "9"),
        ("symmetric", "--symmetry", "sideways"),
        ("symmetric", "--walls", "51"),
        ("symmetric", "--width-m", "2"),
        ("symmetric", "--wall-cells", "5"),
        ("symmetric", "--seed", "x"),
    ];
    let dir = temp_dir("world-kinds-errors");
    for (kind, option, value) in cases {
        let mut args = vec![kind, option, value];
        if kind == "open" && option == "--width-m" {
            // Both sides within the 8 m lidar range: the longer one is named.
            args.extend(["--height-m", "8"]);
        }
        let output = world(&args, &dir);
        let stderr = String::from_utf8_lossy(&output.stderr);
        let what = format!("{kind} {option} {value}");
        assert_eq!(output.status.code(), Some(2), "{what}:\n{stderr}");
        assert!(stderr.contains(option), "{what}:\n{stderr}");
        assert!(!stderr.contains("panicked"), "{what}:\n{stderr}");
    }
    assert!(!dir.join("world.map").exists(), "nothing written");
    let _ = std::fs::remove_dir_all(&dir);
}
