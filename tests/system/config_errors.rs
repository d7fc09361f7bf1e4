//! System tests of configuration errors: one registry of config files, wrong-typed values
//! named by their dotted field, limits that make every mission impossible refused on load and
//! on hot reload, and unknown files in the config folder reported (never parsed).

use crate::common;
use bevy_ecs::world::World;
use botlab::config::{
    CONFIG_FILES, CalibrationConfig, ConfigEntry, ConfigError, ConfigFile, ConfigSet,
    ConfigWatcher, ControlConfig, ReloadOutcome,
};
use common::temp_dir;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// 1-based line and character column of the first `needle` in `text`.
fn position_of(text: &str, needle: &str) -> (usize, usize) {
    for (i, line) in text.lines().enumerate() {
        if let Some(byte) = line.find(needle) {
            return (i + 1, line[..byte].chars().count() + 1);
        }
    }
    panic!("`{needle}` not in the text");
}

fn default_text(file: &str) -> &'static str {
    ConfigEntry::named(file)
        .unwrap_or_else(|| panic!("{file} is registered"))
        .default_text
}

/// `text` with `from` replaced once (which must be there).
fn edit(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "`{from}` in the default text");
    text.replacen(from, to, 1)
}

/// Run `botlab sim` briefly with config folder `config`; returns (exit code, stderr).
fn run_sim(config: &Path, out: &Path) -> (Option<i32>, String) {
    let output = Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args(["sim", "--max-sim-time", "0.5", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run botlab sim");
    (
        output.status.code(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

/// Poll `watcher` for up to a second until it reports something; then a little longer, so
/// that repeated reports of one save would show.
fn poll_outcomes(watcher: &mut ConfigWatcher, world: &mut World) -> Vec<ReloadOutcome> {
    let started = Instant::now();
    let mut outcomes = Vec::new();
    while outcomes.is_empty() && started.elapsed() < Duration::from_secs(1) {
        outcomes.extend(watcher.poll(world));
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(150));
    outcomes.extend(watcher.poll(world));
    outcomes
}

// ---- One registry ------------------------------------------------------------------------

#[test]
fn the_registry_lists_every_file_once_and_init_writes_each_one() {
    let names: Vec<&str> = CONFIG_FILES.iter().map(|e| e.file_name).collect();
    assert_eq!(
        names,
        [
            "robot.ron",
            "control.ron",
            "sim.ron",
            "calibration.ron",
            "slam.ron",
            "planner.ron",
            "camera.ron"
        ]
    );
    let dir = temp_dir("init");
    ConfigSet::write_defaults(&dir, false).expect("config init");
    for entry in CONFIG_FILES {
        let written = std::fs::read_to_string(dir.join(entry.file_name)).expect("written");
        assert_eq!(written, entry.default_text, "{}", entry.file_name);
        (entry.validate)(&written, entry.file_name)
            .unwrap_or_else(|e| panic!("the default {} is valid: {e}", entry.file_name));
    }
    // The registry's entry is the type's own.
    let control = ConfigEntry::named("control.ron").expect("control.ron");
    assert_eq!(control.default_text, ControlConfig::DEFAULT_TEXT);
    assert!((control.type_name)().ends_with("ControlConfig"));
    assert!(control.restart_only.is_empty(), "control.ron is all live");
    let robot = ConfigEntry::named("robot.ron").expect("robot.ron");
    assert!(robot.restart_only.contains(&"encoders"));
    assert!(ConfigEntry::named("controls.ron").is_none());
    assert!(
        ConfigSet::unknown_files(&dir).is_empty(),
        "init writes only known files"
    );
    ConfigSet::load(Some(&dir)).expect("the written folder loads");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_unknown_file_is_reported_once_by_the_watcher_and_never_parsed() {
    let dir = temp_dir("unknown");
    ConfigSet::write_defaults(&dir, false).expect("defaults");
    let mut world = World::new();
    let calibration = CalibrationConfig::embedded().expect("calibration");
    world.insert_resource(calibration.clone());
    world.insert_resource(ControlConfig::embedded().expect("control"));
    let mut watcher = ConfigWatcher::new(&dir).expect("watch");

    // Editor temp and backup files are ignored silently.
    for name in [".control.ron.swp", "control.ron~", ".#control.ron", "4913"] {
        std::fs::write(dir.join(name), "junk").expect("write temp file");
    }
    let outcomes = poll_outcomes(&mut watcher, &mut world);
    assert!(outcomes.is_empty(), "editor files: {outcomes:?}");

    // A misspelt file holding a valid calibration with other numbers: reported, not applied.
    let other = edit(
        CalibrationConfig::DEFAULT_TEXT,
        "forward: (slope: 0.06, intercept: 0.05)",
        "forward: (slope: 0.07, intercept: 0.04)",
    );
    let unknown = dir.join("calibraton.ron");
    std::fs::write(&unknown, &other).expect("write unknown file");
    let outcomes = poll_outcomes(&mut watcher, &mut world);
    assert_eq!(
        outcomes,
        [ReloadOutcome::UnknownFile(unknown.clone())],
        "one report naming the file"
    );
    assert_eq!(world.resource::<CalibrationConfig>(), &calibration);
    // Saving it again does not repeat the report.
    std::fs::write(&unknown, format!("{other}\n")).expect("save again");
    let outcomes = poll_outcomes(&mut watcher, &mut world);
    assert!(outcomes.is_empty(), "reported once: {outcomes:?}");
    assert_eq!(world.resource::<CalibrationConfig>(), &calibration);

    // Loading the folder lists the unknown file (and not the editor files).
    assert_eq!(ConfigSet::unknown_files(&dir), [unknown]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sim_warns_about_an_unknown_file_naming_it_and_the_known_names() {
    let dir = temp_dir("unknown-cli");
    let config = dir.join("config");
    ConfigSet::write_defaults(&config, false).expect("defaults");
    std::fs::write(config.join("contrl.ron"), ControlConfig::DEFAULT_TEXT).expect("write");
    std::fs::write(config.join("robot.ron~"), "backup").expect("write");
    let (_, stderr) = run_sim(&config, &dir.join("out"));
    let warnings: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("not a config file"))
        .collect();
    assert_eq!(warnings.len(), 1, "one warning: {stderr}");
    assert!(warnings[0].contains("contrl.ron"), "{stderr}");
    assert!(
        warnings[0]
            .contains("robot.ron, control.ron, sim.ron, calibration.ron, slam.ron, planner.ron"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

// ---- Wrong-typed values -------------------------------------------------------------------

#[test]
fn a_wrong_typed_value_names_its_dotted_field_in_every_file_and_depth() {
    // (file, text to replace, replacement, the value as written, field, expected, found)
    let cases = [
        (
            "control.ron",
            "translation_pid: (kp: 1.5,",
            "translation_pid: (kp: \"fast\",",
            "\"fast\"",
            "translation_pid.kp",
            "a float",
            "a string \"fast\"",
        ),
        (
            "control.ron",
            "gyro_bias_learning_rate: 0.05",
            "gyro_bias_learning_rate: true",
            "true",
            "gyro_bias_learning_rate",
            "a float",
            "the boolean true",
        ),
        (
            "control.ron",
            "feed_forward: true",
            "feed_forward: 1",
            "1",
            "wheel.feed_forward",
            "a boolean",
            "the integer 1",
        ),
        (
            "robot.ron",
            "left_polarity: 1",
            "left_polarity: \"one\"",
            "\"one\"",
            "encoders.w23.left_polarity",
            "an integer",
            "a string \"one\"",
        ),
        (
            "robot.ron",
            "yaw_rad: 0.0",
            "yaw_rad: \"ahead\"",
            "\"ahead\"",
            "lidar_mount.yaw_rad",
            "a float",
            "a string \"ahead\"",
        ),
        (
            "sim.ron",
            "forward: (slope: 0.06460,",
            "forward: (slope: [0.06],",
            "[0.06]",
            "left_motor.forward.slope",
            "a float",
            "a list",
        ),
        (
            "calibration.ron",
            "forward: (slope: 0.06, intercept: 0.05)",
            "forward: (slope: 0.06, intercept: \"x\")",
            "\"x\"",
            "motors.left.forward.intercept",
            "a float",
            "a string \"x\"",
        ),
    ];
    for (file, from, to, written, field, expected, found) in cases {
        let text = edit(default_text(file), from, to);
        let (line, column) = {
            let (line, at) = position_of(&text, to);
            let value_in_to = to.find(written).expect("value in the replacement");
            (line, at + to[..value_in_to].chars().count())
        };
        let entry = ConfigEntry::named(file).expect("registered");
        let err = (entry.validate)(&text, file).expect_err("a wrong type");
        assert!(matches!(err, ConfigError::Parse { .. }), "{err:?}");
        assert_eq!(
            err.to_string(),
            format!("{file}:{line}:{column}: field `{field}`: expected {expected}, got {found}"),
        );
    }
}

#[test]
fn sim_reports_a_wrong_typed_gain_with_file_line_column_and_field() {
    let dir = temp_dir("type-cli");
    let config = dir.join("config");
    ConfigSet::write_defaults(&config, false).expect("defaults");
    let path = config.join("control.ron");
    let text = edit(
        ControlConfig::DEFAULT_TEXT,
        "translation_pid: (kp: 1.5,",
        "translation_pid: (kp: \"fast\",",
    );
    std::fs::write(&path, &text).expect("write");
    let (line, column) = position_of(&text, "\"fast\"");
    let (code, stderr) = run_sim(&config, &dir.join("out"));
    assert_ne!(code, Some(0), "{stderr}");
    let expected = format!(
        "{}:{line}:{column}: field `translation_pid.kp`: expected a float, got a string \"fast\"",
        path.display()
    );
    assert!(stderr.contains(&expected), "want `{expected}` in: {stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

// ---- Impossible limits -------------------------------------------------------------------

/// Edits of `control.ron` that leave the robot unable to complete any mission, and the field
/// each must be refused by.
const IMPOSSIBLE: [(&str, &str, &str); 9] = [
    (
        "max_linear_m_s: 0.3",
        "max_linear_m_s: 0.0",
        "limits.max_linear_m_s",
    ),
    (
        "max_angular_rad_s: 2.0",
        "max_angular_rad_s: 0",
        "limits.max_angular_rad_s",
    ),
    (
        "max_linear_accel_m_s2: 0.6",
        "max_linear_accel_m_s2: 0.0",
        "limits.max_linear_accel_m_s2",
    ),
    (
        "max_angular_accel_rad_s2: 4.0",
        "max_angular_accel_rad_s2: 0.0",
        "limits.max_angular_accel_rad_s2",
    ),
    (
        "cruise_speed_m_s: 0.25",
        "cruise_speed_m_s: 0.0",
        "pursuit.cruise_speed_m_s",
    ),
    (
        "rotate_gain: 2.0",
        "rotate_gain: 0.0",
        "pursuit.rotate_gain",
    ),
    (
        "translation_pid: (kp: 1.5,",
        "translation_pid: (kp: 0.0,",
        "translation_pid.kp",
    ),
    (
        "rotation_pid: (kp: 3.0,",
        "rotation_pid: (kp: 0.0,",
        "rotation_pid.kp",
    ),
    (
        "pid: (kp: 0.02, ki: 0.5, kd: 0.0, integral_limit: 0.3, output_limit: 1.0),\n        speed_filter_time_constant_s: 0.02,\n        feed_forward: true,",
        "pid: (kp: 0.0, ki: 0.0, kd: 0.0, integral_limit: 0.3, output_limit: 1.0),\n        speed_filter_time_constant_s: 0.02,\n        feed_forward: false,",
        "wheel.pid.kp",
    ),
];

#[test]
fn limits_that_make_every_mission_impossible_are_refused_on_load() {
    let dir = temp_dir("limits");
    ConfigSet::write_defaults(&dir, false).expect("defaults");
    let path = dir.join("control.ron");
    for (from, to, field) in IMPOSSIBLE {
        let text = edit(ControlConfig::DEFAULT_TEXT, from, to);
        std::fs::write(&path, &text).expect("write");
        let err = ConfigSet::load(Some(&dir)).expect_err(to);
        let ConfigError::Range {
            file,
            line,
            field: named,
            ..
        } = &err
        else {
            panic!("{to}: expected a range error, got {err}");
        };
        assert_eq!(named, field, "{err}");
        assert_eq!(file, &path.display().to_string());
        let last_line_of_edit = position_of(&text, to.lines().last().unwrap_or(to)).0;
        let first_line_of_edit = position_of(&text, to.lines().next().unwrap_or(to)).0;
        assert!(
            (first_line_of_edit..=last_line_of_edit).contains(line),
            "{err}: line {line} is not the edit's"
        );
    }
    // Small but positive limits are allowed: the robot is slow, not stuck.
    let slow = edit(
        ControlConfig::DEFAULT_TEXT,
        "max_linear_m_s: 0.3",
        "max_linear_m_s: 0.05",
    );
    std::fs::write(&path, slow).expect("write");
    ConfigSet::load(Some(&dir)).expect("a slow robot is fine");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn limits_that_make_every_mission_impossible_are_refused_on_hot_reload() {
    let dir = temp_dir("limits-reload");
    ConfigSet::write_defaults(&dir, false).expect("defaults");
    let path = dir.join("control.ron");
    let initial = ControlConfig::embedded().expect("control");
    let mut world = World::new();
    world.insert_resource(initial.clone());
    let mut watcher = ConfigWatcher::new(&dir).expect("watch");
    for (from, to, field) in IMPOSSIBLE {
        std::fs::write(&path, edit(ControlConfig::DEFAULT_TEXT, from, to)).expect("save");
        let outcomes = poll_outcomes(&mut watcher, &mut world);
        let [ReloadOutcome::Rejected(ConfigError::Range { field: named, .. })] =
            outcomes.as_slice()
        else {
            panic!("{to}: expected one range refusal, got {outcomes:?}");
        };
        assert_eq!(named, field);
        assert_eq!(world.resource::<ControlConfig>(), &initial, "{to}: kept");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sim_refuses_a_zero_speed_limit_before_driving() {
    let dir = temp_dir("limits-cli");
    let config = dir.join("config");
    ConfigSet::write_defaults(&config, false).expect("defaults");
    let path = config.join("control.ron");
    let text = edit(
        ControlConfig::DEFAULT_TEXT,
        "max_linear_m_s: 0.3",
        "max_linear_m_s: 0.0",
    );
    std::fs::write(&path, &text).expect("write");
    let (code, stderr) = run_sim(&config, &dir.join("out"));
    assert_ne!(code, Some(0), "{stderr}");
    assert_ne!(code, Some(3), "not a time-out: {stderr}");
    let (line, _) = position_of(&text, "max_linear_m_s: 0.0");
    let expected = format!("{}:{line}: field `limits.max_linear_m_s`", path.display());
    assert!(stderr.contains(&expected), "want `{expected}` in: {stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}
