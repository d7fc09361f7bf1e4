//! The generated maze of issue 20's system tests (`botlab world maze` with the issue's
//! options) and the global MCL run on its tour that more than one test makes.

use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

/// The issue's maze: 0.5 m cells, walls of 2 cells (0.1 m), 3 loops, 6 m x 6 m. Spelled out
/// rather than left to the generator's defaults, so that a change of defaults does not change
/// the world these tests were measured on.
pub const ISSUE_MAZE_OPTIONS: [&str; 10] = [
    "--cell-size-m",
    "0.5",
    "--wall-cells",
    "2",
    "--loops",
    "3",
    "--width-m",
    "6",
    "--height-m",
    "6",
];

/// A maze written by `botlab world maze` into `dir`, with the start pose it wrote.
pub struct Maze {
    pub dir: PathBuf,
    /// The start pose from `start.txt`, `x,y,theta`, as `--start` takes it.
    pub start: String,
}

impl Maze {
    pub fn world(&self) -> PathBuf {
        self.dir.join("world.map")
    }

    pub fn tour(&self) -> PathBuf {
        self.dir.join("tour.txt")
    }
}

/// Generates the issue's maze of `seed` into `dir` (which `botlab world` refuses unless it is
/// empty) and returns it with its start pose; panics, with the generator's stderr, if it fails.
pub fn generate_maze(seed: u64, dir: &Path) -> Maze {
    let output = Command::new(BIN)
        .args(["world", "maze", "--seed", &seed.to_string()])
        .args(ISSUE_MAZE_OPTIONS)
        .arg("--out")
        .arg(dir)
        .output()
        .expect("run botlab world");
    assert_eq!(
        output.status.code(),
        Some(0),
        "world maze --seed {seed}:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    Maze {
        dir: dir.to_path_buf(),
        start: read_start(dir),
    }
}

/// The start pose of `dir`'s `start.txt`: its first line that is neither blank nor a comment.
pub fn read_start(dir: &Path) -> String {
    let text = std::fs::read_to_string(dir.join("start.txt")).expect("start.txt");
    text.lines()
        .find(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty())
        .expect("a start pose in start.txt")
        .trim()
        .to_string()
}

/// `botlab sim` with global MCL on `maze`'s own map, driving its tour from its start, with
/// `seed`, for at most `max_sim_time_s`, without a recording, into `out`. The caller adds
/// what its test needs (`--force`) and runs it.
pub fn global_mcl_tour(maze: &Maze, seed: u64, max_sim_time_s: f64, out: &Path) -> Command {
    let mut command = Command::new(BIN);
    command
        .args(["sim", "--estimator", "mcl", "--init", "global"])
        .args(["--mission", "path", "--start", &maze.start])
        .args(["--seed", &seed.to_string()])
        .arg("--world")
        .arg(maze.world())
        .arg("--map")
        .arg(maze.world())
        .arg("--waypoints")
        .arg(maze.tour())
        .args(["--max-sim-time", &max_sim_time_s.to_string(), "--no-record"])
        .arg("--out")
        .arg(out);
    command
}
