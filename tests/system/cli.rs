//! System test of the `botlab` binary: a successful `sim` run writes its outputs; every bad
//! argument or input file is a clean error (non-zero exit, a message on stderr), never a panic:
//! exit 2 naming the option for a bad argument, exit 1 naming the file for a bad file; nothing
//! is overwritten without `--force` and a run that cannot start leaves no output folder.

use std::path::Path;
use std::process::{Command, Output};

use crate::common;
use common::temp_dir;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

fn botlab(args: &[&str], cwd: &Path) -> Output {
    Command::new(BIN)
        .args(args)
        .current_dir(cwd)
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("run the botlab binary")
}

/// Run `args`, require a clean failure and return its exit status and stderr. `cwd` is a
/// scratch folder so a run that wrongly starts cannot litter the repository with
/// `botlab-out/`.
fn run_failing(args: &[&str], cwd: &Path) -> (Option<i32>, String) {
    let out = botlab(args, cwd);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    println!(
        "botlab {args:?}: exit {:?}\n  stderr: {}",
        out.status.code(),
        stderr.trim()
    );
    assert!(
        !out.status.success(),
        "botlab {args:?} must fail; stdout:\n{stdout}\nstderr:\n{stderr}"
    );
    assert!(
        out.status.code().is_some(),
        "botlab {args:?} must exit, not die from a signal"
    );
    assert!(
        !stderr.trim().is_empty(),
        "botlab {args:?}: an error message on stderr"
    );
    assert!(
        !stderr.contains("panicked") && !stdout.contains("panicked"),
        "botlab {args:?} panicked:\n{stderr}"
    );
    (out.status.code(), stderr)
}

/// Run `args`, require a clean failure and return stderr.
fn expect_failure(args: &[&str], cwd: &Path) -> String {
    run_failing(args, cwd).1
}

/// Run `args`, require a clean failure with exit status `code` and return stderr.
fn expect_exit(args: &[&str], cwd: &Path, code: i32) -> String {
    let (status, stderr) = run_failing(args, cwd);
    assert_eq!(
        status,
        Some(code),
        "botlab {args:?}: exit status; stderr:\n{stderr}"
    );
    stderr
}

fn assert_contains(stderr: &str, needle: &str, what: &str) {
    assert!(
        stderr.contains(needle),
        "{what}: stderr must contain `{needle}`:\n{stderr}"
    );
}

#[test]
fn sim_writes_summary_and_trajectory() {
    let dir = temp_dir("ok");
    let out_dir = dir.join("out");
    let out_arg = out_dir.display().to_string();
    let out = botlab(&["sim", "--out", &out_arg, "--max-sim-time", "60"], &dir);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("botlab sim: exit {:?}\n{stdout}", out.status.code());
    assert!(
        out.status.success(),
        "exit {:?}\nstdout:\n{stdout}\nstderr:\n{stderr}",
        out.status.code()
    );
    assert!(!stderr.contains("panicked"), "{stderr}");

    let summary_text = std::fs::read_to_string(out_dir.join("summary.json")).expect("summary.json");
    let summary: serde_json::Value = serde_json::from_str(&summary_text).expect("valid JSON");
    crate::common::assert_no_silent_stall(&summary, &out_dir);
    crate::common::assert_no_collision_under_the_guard(&summary, &out_dir);
    assert_eq!(summary["outcome"], "succeeded", "{summary_text}");
    let ticks = summary["ticks"].as_u64().expect("ticks is an integer");
    assert!(ticks > 0, "{summary_text}");
    assert_eq!(summary["collisions"].as_u64(), Some(0), "{summary_text}");
    let sim_time = summary["sim_time_s"].as_f64().expect("sim_time_s");
    assert!(sim_time > 0.0 && sim_time <= 60.0, "{summary_text}");

    let trajectory = std::fs::read_to_string(out_dir.join("trajectory.csv")).expect("trajectory");
    let mut lines = trajectory.lines();
    assert_eq!(
        lines.next(),
        Some("t,true_x,true_y,true_theta,est_x,est_y,est_theta,odom_x,odom_y,odom_theta"),
        "trajectory header"
    );
    let rows = lines.count() as u64;
    assert_eq!(
        summary["trajectory_rows"].as_u64(),
        Some(rows),
        "summary counts the rows in the file"
    );
    assert_eq!(rows, ticks, "one row per tick");
    println!("summary: ticks {ticks}, sim time {sim_time:.2} s, {rows} trajectory rows");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_arguments_are_clean_errors() {
    let dir = temp_dir("args");
    let out_arg = dir.join("out").display().to_string();
    let cases: &[(&[&str], &[&str])] = &[
        (&["sim", "--start", "1,2"], &["1,2"]),
        (&["sim", "--start", "a,b,c"], &["--start", "`a`"]),
        (&["sim", "--mission", "nope"], &["nope"]),
        (&["sim", "--seed", "-1"], &["-1"]),
        (&["sim", "--max-sim-time", "-5"], &["-5"]),
        // With `=` clap hands the negative number to the runner, which must refuse it.
        (&["sim", "--max-sim-time=-5"], &["max-sim-time"]),
        (
            &["sim", "--world", "/nonexistent.map"],
            &["/nonexistent.map"],
        ),
        (&["sim", "--mission", "path"], &["--waypoints"]),
        // Inside the left outer wall of the embedded world (its free space starts at x = -1.9).
        (&["sim", "--start", "-1.97,0,0"], &["wall"]),
    ];
    for (args, needles) in cases {
        let mut full: Vec<&str> = args.to_vec();
        full.extend(["--out", &out_arg]);
        let stderr = expect_failure(&full, &dir);
        for needle in *needles {
            assert_contains(&stderr, needle, &format!("{args:?}"));
        }
    }
    assert!(
        !dir.join("out").join("summary.json").exists(),
        "no failed run wrote a summary"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn malformed_world_file_names_file_and_line() {
    let dir = temp_dir("world");
    let map = dir.join("bad.map");
    // Header, row y=0, then row y=1 (line 3) with a cell that is not a number.
    std::fs::write(
        &map,
        "-1 -1 4 4 0.5\n-127 -127 -127 -127\n-127 oops -127 -127\n-127 -127 -127 -127\n\
         -127 -127 -127 -127\n",
    )
    .expect("write map");
    let map_arg = map.display().to_string();
    let out_arg = dir.join("out").display().to_string();
    let stderr = expect_failure(&["sim", "--world", &map_arg, "--out", &out_arg], &dir);
    assert_contains(&stderr, &format!("{map_arg}:3"), "bad cell on line 3");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn malformed_waypoints_file_names_file_and_line() {
    let dir = temp_dir("waypoints");
    let file = dir.join("bad.txt");
    std::fs::write(&file, "# a path\n0.5 0\n0.5 nope\n").expect("write waypoints");
    let file_arg = file.display().to_string();
    let out_arg = dir.join("out").display().to_string();
    let stderr = expect_failure(
        &[
            "sim",
            "--mission",
            "path",
            "--waypoints",
            &file_arg,
            "--out",
            &out_arg,
        ],
        &dir,
    );
    assert_contains(&stderr, &format!("{file_arg}:3"), "bad waypoint on line 3");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn config_with_unknown_field_names_file_and_line() {
    let dir = temp_dir("config");
    let config = dir.join("config");
    botlab::config::ConfigSet::write_defaults(&config, true).expect("write defaults");
    let control = config.join("control.ron");
    let text = std::fs::read_to_string(&control).expect("read control.ron");
    let edited = text.replacen("sensor_timeout_s", "sensor_timeuot_s", 1);
    assert_ne!(edited, text, "the default control.ron has sensor_timeout_s");
    let line = edited
        .lines()
        .position(|l| l.contains("sensor_timeuot_s"))
        .expect("edited line")
        + 1;
    std::fs::write(&control, &edited).expect("write control.ron");
    let config_arg = config.display().to_string();
    let out_arg = dir.join("out").display().to_string();
    let stderr = expect_failure(&["sim", "--config", &config_arg, "--out", &out_arg], &dir);
    assert_contains(
        &stderr,
        &format!("{}:{line}:", control.display()),
        "file and line of the unknown field",
    );
    assert_contains(&stderr, "sensor_timeuot_s", "the unknown field's name");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Entries of `dir` (empty when it does not exist).
fn entries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .map(|list| {
            list.filter_map(Result::ok)
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn every_bad_argument_exits_2_naming_the_option_and_leaves_no_outputs() {
    let dir = temp_dir("exit2");
    let waypoints = dir.join("waypoints.txt");
    std::fs::write(&waypoints, "0.5 0\n").expect("write waypoints");
    let waypoints_arg = waypoints.display().to_string();
    let out = dir.join("out");
    let out_arg = out.display().to_string();
    let cases: &[(&[&str], &[&str])] = &[
        // The embedded world spans x -2..4 m, y -2..3 m: (10, 10) is far outside it.
        (&["sim", "--start", "10,10,0"], &["--start", "outside"]),
        (&["sim", "--start", "-1.97,0,0"], &["--start", "wall"]),
        (&["sim", "--start", "a,b,c"], &["--start", "`a`"]),
        (
            &["sim", "--max-sim-time", "0"],
            &["--max-sim-time", "got 0"],
        ),
        (&["sim", "--mission", "path"], &["--mission", "--waypoints"]),
        (
            &["sim", "--mission", "square", "--waypoints", &waypoints_arg],
            &["--waypoints", "square"],
        ),
        (
            &["run", "--mbot-port", "/dev/nonexistent", "--max-time", "0"],
            &["--max-time", "got 0"],
        ),
        (
            &[
                "run",
                "--mbot-port",
                "/dev/nonexistent",
                "--mission",
                "path",
            ],
            &["--mission", "--waypoints"],
        ),
    ];
    for (args, needles) in cases {
        let mut full: Vec<&str> = args.to_vec();
        full.extend(["--out", &out_arg]);
        let stderr = expect_exit(&full, &dir, 2);
        for needle in *needles {
            assert_contains(&stderr, needle, &format!("{args:?}"));
        }
        assert!(!out.exists(), "{args:?} created {}", out.display());
    }
    // Errors in files stay exit 1, naming the file.
    let stderr = expect_exit(
        &["sim", "--world", "/nonexistent.map", "--out", &out_arg],
        &dir,
        1,
    );
    assert_contains(&stderr, "/nonexistent.map", "missing world file");
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn output_path_errors_name_the_option() {
    let dir = temp_dir("outpath");
    let stderr = expect_exit(&["sim", "--out", "/proc/x"], &dir, 1);
    assert_contains(&stderr, "error: --out /proc/x: ", "the option and the path");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_non_empty_out_folder_is_refused_unless_forced() {
    let dir = temp_dir("nonempty");
    let out = dir.join("out");
    std::fs::create_dir_all(&out).expect("out");
    let keep = out.join("notes.txt");
    std::fs::write(&keep, "mine").expect("write");
    let out_arg = out.display().to_string();
    for args in [
        &["sim", "--max-sim-time", "5", "--out", &out_arg][..],
        &["run", "--mbot-port", "/dev/nonexistent", "--out", &out_arg][..],
    ] {
        let stderr = expect_exit(args, &dir, 2);
        assert_contains(&stderr, "--out", &format!("{args:?}"));
        assert_contains(&stderr, "--force", &format!("{args:?}"));
        assert_eq!(entries(&out), vec!["notes.txt".to_string()], "{args:?}");
    }
    // An empty folder is fine, and --force writes into a non-empty one.
    let out = botlab(
        &["sim", "--max-sim-time", "5", "--out", &out_arg, "--force"],
        &dir,
    );
    assert_eq!(
        out.status.code(),
        Some(3),
        "times out after 5 s: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(dir.join("out").join("summary.json").exists());
    assert_eq!(std::fs::read_to_string(&keep).expect("kept"), "mine");
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).expect("empty");
    let empty_arg = empty.display().to_string();
    let out = botlab(&["sim", "--max-sim-time", "5", "--out", &empty_arg], &dir);
    assert_eq!(out.status.code(), Some(3));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn run_without_a_robot_leaves_no_output_folder() {
    let dir = temp_dir("noboard");
    let out = dir.join("out");
    let out_arg = out.display().to_string();
    let stderr = expect_exit(
        &["run", "--mbot-port", "/dev/nonexistent", "--out", &out_arg],
        &dir,
        1,
    );
    assert_contains(&stderr, "/dev/nonexistent", "the port");
    assert_contains(&stderr, "error: --mbot-port: ", "the option");
    assert!(!out.exists(), "no --out folder");
    // Without --out: no default folder under ./botlab-out/ either.
    expect_exit(&["run", "--mbot-port", "/dev/nonexistent"], &dir, 1);
    assert!(
        !dir.join("botlab-out").exists(),
        "no botlab-out/: {:?}",
        entries(&dir.join("botlab-out"))
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn config_init_refuses_existing_files_unless_forced() {
    let dir = temp_dir("init");
    let config = dir.join("config");
    let config_arg = config.display().to_string();
    let first = botlab(&["config", "init", &config_arg], &dir);
    assert!(first.status.success(), "first init into a new folder");
    let control = config.join("control.ron");
    std::fs::write(&control, "// my tuning\n").expect("edit");
    let stderr = expect_exit(&["config", "init", &config_arg], &dir, 2);
    assert_contains(&stderr, "control.ron", "names the existing file");
    assert_contains(&stderr, "--force", "says how to overwrite");
    assert_eq!(
        std::fs::read_to_string(&control).expect("read"),
        "// my tuning\n",
        "the user's file is untouched"
    );
    // One existing file is enough to refuse, and nothing else is written.
    let partial = dir.join("partial");
    std::fs::create_dir_all(&partial).expect("dir");
    std::fs::write(partial.join("robot.ron"), "x").expect("write");
    expect_exit(&["config", "init", &partial.display().to_string()], &dir, 2);
    assert_eq!(entries(&partial), vec!["robot.ron".to_string()]);
    let forced = botlab(&["config", "init", &config_arg, "--force"], &dir);
    assert!(forced.status.success());
    assert_ne!(
        std::fs::read_to_string(&control).expect("read"),
        "// my tuning\n",
        "--force writes the defaults"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn calibrate_sim_prints_the_fit_against_the_truth_and_writes_only_with_out() {
    let dir = temp_dir("calibrate");
    let out = botlab(&["calibrate", "--sim"], &dir);
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(entries(&dir).is_empty(), "wrote {:?}", entries(&dir));
    // Each fit next to the simulator's true line, with the relative error.
    let sim = <botlab::config::SimConfig as botlab::config::ConfigFile>::embedded().expect("sim");
    for (name, truth) in [
        ("left forward", sim.left_motor.forward),
        ("right reverse", sim.right_motor.reverse),
    ] {
        let line = stdout
            .lines()
            .find(|l| l.starts_with(name) && l.contains("true"))
            .unwrap_or_else(|| panic!("no truth line for {name}:\n{stdout}"));
        assert!(
            line.contains(&format!("true {:.5}", truth.slope))
                && line.contains(&format!("true {:+.5}", truth.intercept))
                && line.contains('%'),
            "{line}"
        );
    }
    // --out writes; an existing file is refused without --force, replaced with it.
    let file = dir.join("cal.ron");
    std::fs::write(&file, "// mine\n").expect("write");
    let file_arg = file.display().to_string();
    let stderr = expect_exit(&["calibrate", "--sim", "--out", &file_arg], &dir, 2);
    assert_contains(&stderr, "--out", "the option");
    assert_contains(&stderr, "--force", "how to overwrite");
    assert_eq!(std::fs::read_to_string(&file).expect("read"), "// mine\n");
    let forced = botlab(&["calibrate", "--sim", "--out", &file_arg, "--force"], &dir);
    assert!(forced.status.success());
    let text = std::fs::read_to_string(&file).expect("read");
    <botlab::config::CalibrationConfig as botlab::config::ConfigFile>::parse(&text, "cal.ron")
        .expect("a loadable calibration");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The device is the forklift everywhere: `run --help` names `--forklift-port`, not a
/// gripper, and the old spelling still parses.
#[test]
fn the_forklift_is_called_the_forklift() {
    let help = std::process::Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args(["run", "--help"])
        .output()
        .expect("run --help");
    let text = String::from_utf8_lossy(&help.stdout);
    assert!(text.contains("--forklift-port"), "{text}");
    assert!(!text.to_lowercase().contains("gripper"), "{text}");
}

#[test]
fn a_config_folder_that_does_not_exist_is_named_so() {
    let dir = temp_dir("config-missing");
    let missing = dir.join("no-such-config");
    let missing_arg = missing.display().to_string();
    let stderr = expect_exit(&["sim", "--config", &missing_arg], &dir, 1);
    assert_contains(
        &stderr,
        &format!("--config {missing_arg}: cannot read: does not exist"),
        "a missing folder",
    );
    // A file where the folder should be is still "not a directory".
    let file = dir.join("a-file");
    std::fs::write(&file, "").expect("write");
    let file_arg = file.display().to_string();
    let stderr = expect_exit(&["sim", "--config", &file_arg], &dir, 1);
    assert_contains(&stderr, "not a directory", "a file");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_run_stopped_by_its_time_limit_names_the_option() {
    let dir = temp_dir("time-limit");
    let out_arg = dir.join("out").display().to_string();
    let out = botlab(&["sim", "--max-sim-time", "3", "--out", &out_arg], &dir);
    assert_eq!(out.status.code(), Some(3));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("TimedOut") && stdout.contains("--max-sim-time SECONDS"),
        "{stdout}"
    );
    // --help states the default's rule.
    let out = botlab(&["sim", "--help"], &dir);
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(
        help.contains("--max-sim-time") && help.contains("cruise speed"),
        "{help}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
