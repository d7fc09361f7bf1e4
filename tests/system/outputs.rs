//! System test of a run's output folder and terminal output: `summary.json` says which build
//! ran, how it was called and when; `config/` holds the configuration the run used, so a rerun
//! from it reproduces the run byte for byte; progress and log lines share one style.

use crate::common;
use common::temp_dir;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

fn botlab(args: &[&str], cwd: &Path) -> Output {
    let out = Command::new(BIN)
        .args(args)
        .current_dir(cwd)
        .env("RUST_BACKTRACE", "0")
        .env_remove("RUST_LOG")
        .output()
        .expect("run the botlab binary");
    println!(
        "botlab {args:?}: exit {:?}\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A default config file of the repository.
fn assets(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("assets/config")
        .join(name)
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn summary_names_version_commit_command_line_and_start_time() {
    let dir = temp_dir("provenance");
    let out_dir = dir.join("out");
    let out_arg = out_dir.display().to_string();
    let before = botlab::app::utc_rfc3339(std::time::SystemTime::now());
    let args = [
        "sim",
        "--max-sim-time",
        "3",
        "--seed",
        "4",
        "--out",
        &out_arg,
    ];
    let out = botlab(&args, &dir);
    let after = botlab::app::utc_rfc3339(std::time::SystemTime::now());
    assert_eq!(out.status.code(), Some(3), "a 3 s square times out");
    let text = read(&out_dir.join("summary.json"));
    let summary: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    assert_eq!(summary["version"], env!("CARGO_PKG_VERSION"), "{text}");

    let git = Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    let expected_commit = git.unwrap_or_else(|| "unknown".into());
    assert_eq!(summary["git_commit"], expected_commit.as_str(), "{text}");

    let argv: Vec<String> = summary["command_line"]
        .as_array()
        .expect("command_line is a list")
        .iter()
        .map(|v| v.as_str().expect("strings").to_string())
        .collect();
    assert_eq!(argv.len(), args.len() + 1, "{argv:?}");
    assert!(argv[0].ends_with("botlab"), "{argv:?}");
    assert_eq!(&argv[1..], &args[..], "the full command line");

    let started = summary["started_at"].as_str().expect("started_at");
    // RFC 3339 UTC: 2026-03-01T09:05:07.250Z; the same layout sorts by time as text.
    assert_eq!(started.len(), before.len(), "{started}");
    assert!(
        started.ends_with('Z') && started.as_bytes()[10] == b'T',
        "{started}"
    );
    assert!(
        before.as_str() <= started && started <= after.as_str(),
        "{before} <= {started} <= {after}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_rerun_from_the_copied_config_folder_reproduces_the_trajectory() {
    let dir = temp_dir("reproduce");
    // The user's folder has one edited file (a slower robot) and lacks another.
    let user = dir.join("myconfig");
    std::fs::create_dir_all(&user).expect("dir");
    let control = read(&assets("control.ron"));
    let edited = control.replacen("max_linear_m_s: 0.3", "max_linear_m_s: 0.2", 1);
    assert_ne!(
        edited, control,
        "the default control.ron sets max_linear_m_s: 0.3"
    );
    std::fs::write(user.join("control.ron"), &edited).expect("write control.ron");
    let robot_text = read(&assets("robot.ron"));
    std::fs::write(user.join("robot.ron"), &robot_text).expect("write robot.ron");

    let first = dir.join("first");
    let second = dir.join("second");
    let default = dir.join("default");
    let run = |config: Option<&Path>, out: &Path| {
        let out_arg = out.display().to_string();
        let mut args = vec![
            "sim",
            "--seed",
            "9",
            "--max-sim-time",
            "40",
            "--out",
            &out_arg,
        ];
        let config_arg = config.map(|c| c.display().to_string());
        if let Some(c) = &config_arg {
            args.extend(["--config", c]);
        }
        let output = botlab(&args, &dir);
        assert!(output.status.code() == Some(0), "{args:?}");
        read(&out.join("trajectory.csv"))
    };
    let from_user = run(Some(&user), &first);
    let copied = first.join("config");
    let mut names: Vec<String> = std::fs::read_dir(&copied)
        .expect("config/ in the output folder")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "calibration.ron",
            "camera.ron",
            "control.ron",
            "planner.ron",
            "robot.ron",
            "sim.ron",
            "slam.ron"
        ],
        "every config file the run used"
    );
    assert_eq!(read(&copied.join("control.ron")), edited, "the user's file");
    assert_eq!(
        read(&copied.join("sim.ron")),
        read(&assets("sim.ron")),
        "the embedded default for a file the user did not have"
    );
    let from_copy = run(Some(&copied), &second);
    assert!(
        from_user == from_copy,
        "trajectory.csv of the rerun from {} differs",
        copied.display()
    );
    // The edit mattered: without it the run is a different one.
    let from_defaults = run(None, &default);
    assert!(
        from_defaults != from_user,
        "the slower robot drives differently"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Whether `line` is in tracing's format: `2026-03-01T09:05:07.250123Z  INFO target: text`.
fn is_log_line(line: &str) -> bool {
    let mut parts = line.split_whitespace();
    let (Some(time), Some(level)) = (parts.next(), parts.next()) else {
        return false;
    };
    let date_ok = time.len() >= 20
        && time.ends_with('Z')
        && time.as_bytes()[4] == b'-'
        && time.as_bytes()[10] == b'T';
    date_ok && ["TRACE", "DEBUG", "INFO", "WARN", "ERROR"].contains(&level)
}

#[test]
fn progress_and_log_lines_share_one_style() {
    let dir = temp_dir("style");
    let out_arg = dir.join("out").display().to_string();
    // 21 s of simulated time: the start line and two progress lines, then a time-out.
    let out = botlab(&["sim", "--max-sim-time", "21", "--out", &out_arg], &dir);
    assert_eq!(
        out.status.code(),
        Some(3),
        "the square takes longer than 21 s"
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert!(
        lines.iter().filter(|l| l.contains("t =")).count() >= 2,
        "two progress lines:\n{stderr}"
    );
    assert!(
        lines.iter().any(|l| l.contains("botlab sim: mission")),
        "the start line:\n{stderr}"
    );
    for line in &lines {
        assert!(is_log_line(line), "not in the log style: `{line}`");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn rerunning_into_the_same_folder_from_its_config_keeps_the_config() {
    let dir = temp_dir("same");
    let out = dir.join("out");
    let out_arg = out.display().to_string();
    let first = botlab(&["sim", "--max-sim-time", "2", "--out", &out_arg], &dir);
    assert_eq!(first.status.code(), Some(3));
    let config = out.join("config");
    let before = read(&config.join("control.ron"));
    let config_arg = config.display().to_string();
    let again = botlab(
        &[
            "sim",
            "--max-sim-time",
            "2",
            "--config",
            &config_arg,
            "--out",
            &out_arg,
            "--force",
        ],
        &dir,
    );
    assert_eq!(again.status.code(), Some(3));
    assert_eq!(read(&config.join("control.ron")), before, "not truncated");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The `outputs:` line of a run's stdout, as the folder and the file names it lists
/// (`plots/{a, b}` expanded to `plots/a`, `plots/b`).
fn listed_outputs(stdout: &str) -> (String, Vec<String>) {
    let line = stdout
        .lines()
        .find_map(|l| l.trim().strip_prefix("outputs: "))
        .unwrap_or_else(|| panic!("no outputs line:\n{stdout}"));
    let (folder, list) = line.split_once(": ").expect("FOLDER: files");
    let mut files = Vec::new();
    let mut rest = list;
    while !rest.is_empty() {
        let (item, tail) = match (rest.find('{'), rest.find(", ")) {
            (Some(brace), comma) if comma.is_none_or(|c| brace < c) => {
                let close = rest.find('}').expect("closing brace");
                let (dir, inner) = (&rest[..brace], &rest[brace + 1..close]);
                files.extend(inner.split(", ").map(|f| format!("{dir}{f}")));
                let tail = rest[close + 1..].trim_start_matches(", ");
                (None, tail)
            }
            (_, Some(comma)) => (Some(&rest[..comma]), &rest[comma + 2..]),
            (_, None) => (Some(rest), ""),
        };
        files.extend(item.map(str::to_string));
        rest = tail;
    }
    files.sort();
    (folder.to_string(), files)
}

/// Every file under `dir`, relative, sorted.
fn files_under(dir: &Path) -> Vec<String> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).expect("read dir").flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let relative = path.strip_prefix(dir).expect("under dir");
                files.push(relative.display().to_string());
            }
        }
    }
    files.sort();
    files
}

#[test]
fn the_outputs_line_lists_every_file_written() {
    let dir = temp_dir("outputs-line");
    let out_dir = dir.join("out");
    let out_arg = out_dir.display().to_string();
    let out = botlab(&["sim", "--max-sim-time", "3", "--out", &out_arg], &dir);
    assert_eq!(out.status.code(), Some(3));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let (folder, listed) = listed_outputs(&stdout);
    assert_eq!(folder, out_arg, "{stdout}");
    let written = files_under(&out_dir);
    assert!(written.len() >= 7, "{written:?}");
    assert_eq!(listed, written, "{stdout}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_goto_summary_gives_the_true_distance_to_the_goal() {
    let dir = temp_dir("goto-line");
    let out_dir = dir.join("out");
    let out_arg = out_dir.display().to_string();
    let map = Path::new(env!("CARGO_MANIFEST_DIR")).join("maps/rooms.map");
    let map_arg = map.display().to_string();
    let args = [
        "sim",
        "--mission",
        "goto",
        "--estimator",
        "mcl",
        "--map",
        &map_arg,
        "--goal",
        "1,1",
        "--out",
        &out_arg,
    ];
    let out = botlab(&args, &dir);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}");
    let summary = common::summary(&out_dir);
    let to_goal = common::number(&summary, &["truth_check", "true_end_error_m"]);
    let from_start = common::number(&summary, &["final_errors", "truth_vs_start_m"]);
    assert!(from_start > 1.0, "the goal is 1.4 m from the start");
    assert!(
        stdout.contains(&format!("truth {to_goal:.3} m from the goal")),
        "{stdout}"
    );
    assert!(!stdout.contains("from start"), "{stdout}");
    // A square comes back: its line keeps the distance from the start.
    let square_out = dir.join("square");
    let square_arg = square_out.display().to_string();
    let out = botlab(&["sim", "--max-sim-time", "3", "--out", &square_arg], &dir);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let square = common::summary(&square_out);
    let from_start = common::number(&square, &["final_errors", "truth_vs_start_m"]);
    assert!(
        stdout.contains(&format!("truth {from_start:.3} m from start")),
        "{stdout}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn default_output_folders_are_named_by_a_readable_utc_time() {
    let dir = temp_dir("folder-name");
    let before = std::time::SystemTime::now();
    let out = botlab(&["sim", "--max-sim-time", "1", "--seed", "7"], &dir);
    let after = std::time::SystemTime::now();
    assert_eq!(out.status.code(), Some(3));
    let names: Vec<String> = std::fs::read_dir(dir.join("botlab-out"))
        .expect("botlab-out/ made")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");
    let name = &names[0];
    // sim-2026-12-23T20-15-03Z-seed7: no colons, so every file system takes it.
    let time = name
        .strip_prefix("sim-")
        .and_then(|n| n.strip_suffix("-seed7"))
        .unwrap_or_else(|| panic!("{name}"));
    assert!(!name.contains(':'), "{name}");
    // The folder's time is the run's start, to the second, in UTC.
    let at = |t: std::time::SystemTime| botlab::app::utc_rfc3339(t)[..19].replace(':', "-") + "Z";
    let (earliest, latest) = (at(before), at(after));
    assert_eq!(time.len(), earliest.len(), "{name}");
    assert!(
        earliest.as_str() <= time && time <= latest.as_str(),
        "{name}: not between {earliest} and {latest}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
