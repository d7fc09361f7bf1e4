//! `botlab eval` (issue 20): a small campaign over generated worlds, run as CI's regression
//! gate. It checks that the campaign runs every kind x seed x task as its own `sim`, keeps
//! each run's folder, and writes eval.csv, eval.json and eval.md that agree with the runs'
//! own summaries; and it gates what every run must meet today: it ends by itself, succeeded
//! or failed with a reason, with no collision and no lock on a wrong pose. (Issue 20's
//! figures, SLAM no worse than odometry among them, do not hold on mazes yet: they are the
//! campaign's report, not this gate.)

use crate::common;
use std::path::Path;
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

fn eval(dir: &Path, args: &[&str]) -> Output {
    let output = Command::new(BIN)
        .arg("eval")
        .args(args)
        .arg("--out")
        .arg(dir)
        .env_remove("RUST_LOG")
        .output()
        .expect("run botlab eval");
    println!(
        "botlab eval {args:?}: exit {:?}\nstdout:\n{}\nstderr:\n{}",
        output.status.code(),
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

#[test]
fn a_small_campaign_runs_every_cell_of_the_matrix_and_gates_the_figures() {
    let dir = common::temp_dir("eval-small");
    // A config folder of the user's (here: the defaults, marked), taken by every run.
    let config = common::temp_dir("eval-small-config");
    std::fs::create_dir_all(&config).expect("config dir");
    let marked = format!(
        "{}\n// eval --config marker\n",
        botlab::config::CONFIG_FILES
            .iter()
            .find(|e| e.file_name == "control.ron")
            .expect("control.ron")
            .default_text
    );
    std::fs::write(config.join("control.ron"), &marked).expect("control.ron");
    let config_arg = config.display().to_string();
    let output = eval(
        &dir,
        &[
            "--config",
            &config_arg,
            "--kinds",
            "maze",
            "--seeds",
            "1-2",
            "--tasks",
            "slam-tour,goto",
            "--jobs",
            "2",
        ],
    );
    assert_eq!(output.status.code(), Some(0), "no run errored");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("eval.json")).expect("json"))
            .expect("eval.json parses");
    let runs = json["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 4, "2 seeds x 2 tasks");
    assert_eq!(json["groups"].as_array().map(Vec::len), Some(2));
    // eval.csv: the header and a row a run, each naming its folder.
    let csv = std::fs::read_to_string(dir.join("eval.csv")).expect("eval.csv");
    assert_eq!(csv.lines().count(), 1 + runs.len(), "{csv}");
    assert_eq!(
        csv.lines().next().map(|h| h.split(',').count()),
        Some(botlab::eval::CSV_COLUMNS.len())
    );
    for row in runs {
        let name = row["folder"].as_str().expect("folder");
        assert!(csv.contains(name), "{name} in eval.csv");
        let folder = dir.join(name);
        // The row is the run's own summary.
        let summary = common::summary(&folder);
        assert_eq!(row["sim_time_s"], summary["sim_time_s"], "{row}");
        assert_eq!(
            row["position_rms_m"],
            summary["truth_metrics"]["estimate"]["position_rms_m"]
        );
        for file in ["summary.json", "map.png", "run.mcap", "trajectory.csv"] {
            assert!(folder.join(file).is_file(), "{}: {file}", folder.display());
        }
        let used = std::fs::read_to_string(folder.join("config/control.ron")).expect("config");
        assert_eq!(used, marked, "{}: the run took --config", folder.display());
        // The gate: every run ends by itself, succeeded or failed saying why, with no
        // collision and no lock on a wrong pose.
        let outcome = row["outcome"].as_str().unwrap_or_default();
        assert!(matches!(outcome, "succeeded" | "failed"), "{row}");
        if outcome == "failed" {
            assert!(
                !row["reason"].as_str().unwrap_or_default().is_empty(),
                "{row}"
            );
        }
        assert_eq!(row["collisions"].as_f64(), Some(0.0), "{row}");
        assert_eq!(row["wrong_locks"].as_f64(), Some(0.0), "{row}");
    }
    let md = std::fs::read_to_string(dir.join("eval.md")).expect("eval.md");
    for part in [
        "## slam-tour",
        "## goto",
        "| maze | 2 |",
        "Worst runs:",
        "runs/maze-",
    ] {
        assert!(md.contains(part), "{part}:\n{md}");
    }
    // The worlds were made once per kind and seed, shared by the tasks.
    for seed in [1, 2] {
        let world = dir.join(format!("worlds/maze-{seed}"));
        for file in ["world.map", "start.txt", "tour.txt"] {
            assert!(world.join(file).is_file(), "{}", world.display());
        }
    }
}

#[test]
fn bad_campaign_arguments_exit_2_naming_the_option() {
    let dir = common::temp_dir("eval-bad");
    for (args, names) in [
        (vec!["--kinds", "castle"], "--kinds castle"),
        (vec!["--seeds", "3-1"], "--seeds"),
        (vec!["--tasks", "fly"], "--tasks"),
        (vec!["--run-timeout", "0"], "--run-timeout"),
    ] {
        let output = eval(&dir.join(names.replace([' ', '-'], "")), &args);
        assert_eq!(output.status.code(), Some(2), "{args:?}");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains(names), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    // A malformed config file stops the campaign before any run, naming the file.
    let config = dir.join("bad-config");
    std::fs::create_dir_all(&config).expect("config dir");
    std::fs::write(config.join("slam.ron"), "(").expect("slam.ron");
    let out = dir.join("with-bad-config");
    let output = eval(&out, &["--config", &config.display().to_string()]);
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("--config") && stderr.contains("slam.ron"),
        "{stderr}"
    );
    assert!(!out.join("runs").exists(), "no run started");
}
