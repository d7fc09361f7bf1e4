//! System test of config hot reload: a saved valid edit of `control.ron` replaces the
//! `ControlConfig` resource within a second; an invalid edit is rejected with the file, the
//! line and the field, and the previous values stay in force. An applied edit names the
//! fields it changed, from what to what. `planner.ron` is live too (the next plan of a running
//! exploration uses it); `slam.ron`'s start-up fields ask for a restart.

use crate::common;
use bevy_ecs::world::World;
use botlab::config::{
    ConfigError, ConfigSet, ConfigWatcher, ControlConfig, FieldChange, ReloadOutcome,
};
use common::temp_dir;
use std::io::BufRead;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

const DEADLINE: Duration = Duration::from_secs(1);
const POLL_EVERY: Duration = Duration::from_millis(20);

/// Poll until `done` holds for the outcomes so far (or the deadline passes); returns them
/// and the time it took.
fn poll_until(
    watcher: &mut ConfigWatcher,
    world: &mut World,
    done: impl Fn(&World, &[ReloadOutcome]) -> bool,
) -> (Vec<ReloadOutcome>, Option<Duration>) {
    let started = Instant::now();
    let mut outcomes = Vec::new();
    loop {
        outcomes.extend(watcher.poll(world));
        if done(world, &outcomes) {
            return (outcomes, Some(started.elapsed()));
        }
        if started.elapsed() > DEADLINE {
            return (outcomes, None);
        }
        std::thread::sleep(POLL_EVERY);
    }
}

/// Starts `botlab sim --realtime --max-sim-time SECONDS --config CONFIG --out OUT`; returns the
/// child and its stderr lines, each with the time it was read (a thread forwards them, so the
/// channel ends when the pipe closes).
fn spawn_realtime_sim(
    config: &Path,
    out: &Path,
    max_sim_time_s: &str,
) -> (Child, mpsc::Receiver<(Instant, String)>) {
    spawn_realtime_sim_with(config, out, max_sim_time_s, &[])
}

/// [`spawn_realtime_sim`] with more arguments (a mission, an estimator).
fn spawn_realtime_sim_with(
    config: &Path,
    out: &Path,
    max_sim_time_s: &str,
    args: &[&str],
) -> (Child, mpsc::Receiver<(Instant, String)>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args([
            "sim",
            "--realtime",
            "--max-sim-time",
            max_sim_time_s,
            "--config",
        ])
        .arg(config)
        .args(args)
        .arg("--out")
        .arg(out)
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .expect("start sim");
    let (tx, rx) = mpsc::channel::<(Instant, String)>();
    let stderr = child.stderr.take().expect("stderr");
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            let _ = tx.send((Instant::now(), line));
        }
    });
    (child, rx)
}

/// 1-based line of the first line containing `needle`.
fn line_of(text: &str, needle: &str) -> usize {
    text.lines()
        .position(|l| l.contains(needle))
        .unwrap_or_else(|| panic!("`{needle}` in the edited text"))
        + 1
}

/// Save an invalid edit and return the one rejection it causes.
fn reject(
    watcher: &mut ConfigWatcher,
    world: &mut World,
    path: &Path,
    text: &str,
    what: &str,
) -> ConfigError {
    std::fs::write(path, text).expect("write control.ron");
    let (outcomes, took) = poll_until(watcher, world, |_, o| !o.is_empty());
    let took = took.unwrap_or_else(|| panic!("{what}: no reload outcome within {DEADLINE:?}"));
    println!("{what}: {outcomes:?} after {} ms", took.as_millis());
    // The rest of this save's events must not report it again.
    std::thread::sleep(Duration::from_millis(100));
    let mut later = watcher.poll(world);
    let mut outcomes = outcomes;
    outcomes.append(&mut later);
    assert_eq!(outcomes.len(), 1, "{what}: reported once: {outcomes:?}");
    match outcomes.remove(0) {
        ReloadOutcome::Rejected(e) => e,
        other => panic!("{what}: expected a rejection, got {other:?}"),
    }
}

#[test]
fn valid_edit_applies_and_invalid_edits_are_rejected() {
    let dir = temp_dir("control");
    ConfigSet::write_defaults(&dir, true).expect("write defaults");
    let path = dir.join("control.ron");
    let file = path.display().to_string();
    let defaults = std::fs::read_to_string(&path).expect("read control.ron");
    let mut watcher = ConfigWatcher::new(&dir).expect("watch the config dir");
    let mut world = World::new();
    let initial = ConfigSet::load(Some(&dir)).expect("defaults load").control;
    assert_eq!(initial.rotation_pid.kp, 3.0, "default rotation kp");
    world.insert_resource(initial.clone());

    // Nothing changed yet: nothing to report.
    assert!(watcher.poll(&mut world).is_empty());

    // 1. A valid gain change.
    let old = "rotation_pid: (kp: 3.0,";
    assert!(defaults.contains(old), "default control.ron layout");
    let edited = defaults.replacen(old, "rotation_pid: (kp: 2.5,", 1);
    std::fs::write(&path, &edited).expect("write control.ron");
    let (outcomes, took) = poll_until(&mut watcher, &mut world, |w, _| {
        w.resource::<ControlConfig>().rotation_pid.kp != 3.0
    });
    let took = took.expect("the edit applied within 1 s");
    println!(
        "valid edit applied after {} ms: {outcomes:?}",
        took.as_millis()
    );
    assert!(
        outcomes.contains(&ReloadOutcome::Applied {
            file: "control.ron",
            changes: vec![FieldChange {
                field: "rotation_pid.kp".into(),
                from: "3.0".into(),
                to: "2.5".into(),
            }],
        }),
        "{outcomes:?}"
    );
    assert!(
        !outcomes
            .iter()
            .any(|o| matches!(o, ReloadOutcome::Rejected(_))),
        "{outcomes:?}"
    );
    let applied = world.resource::<ControlConfig>().clone();
    assert_eq!(applied.rotation_pid.kp, 2.5);
    assert_eq!(
        applied,
        ControlConfig {
            rotation_pid: botlab::algorithms::pid::PidGains {
                kp: 2.5,
                ..initial.rotation_pid
            },
            ..initial.clone()
        },
        "only the edited gain changed"
    );

    // 2. An unknown field (a typo of a key): a parse error at its line, naming it.
    let typo = edited.replacen("mission_start_delay_s", "mission_start_dealy_s", 1);
    let err = reject(&mut watcher, &mut world, &path, &typo, "unknown field");
    println!("unknown field: {err}");
    match &err {
        ConfigError::Parse {
            file: f,
            line,
            message,
            ..
        } => {
            assert_eq!(f, &file, "{err}");
            assert_eq!(*line, line_of(&typo, "mission_start_dealy_s"), "{err}");
            assert!(message.contains("mission_start_dealy_s"), "{err}");
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
    assert!(err.to_string().starts_with(&file), "{err}");
    assert_eq!(
        world.resource::<ControlConfig>(),
        &applied,
        "the previous values stay after an unknown field"
    );

    // 3. An out-of-range gain: a range error at the gain's line, naming the field.
    let negative = edited.replacen("rotation_pid: (kp: 2.5,", "rotation_pid: (kp: -1.0,", 1);
    let err = reject(&mut watcher, &mut world, &path, &negative, "out of range");
    println!("out of range: {err}");
    let expected_line = line_of(&negative, "kp: -1.0");
    let range_line = match &err {
        ConfigError::Range {
            file: f,
            line,
            field,
            ..
        } => {
            assert_eq!(f, &file, "{err}");
            assert_eq!(field, "rotation_pid.kp", "{err}");
            *line
        }
        other => panic!("expected a range error, got {other:?}"),
    };
    assert!(err.to_string().contains("rotation_pid.kp"), "{err}");
    assert_eq!(
        world.resource::<ControlConfig>(),
        &applied,
        "the previous values stay after an out-of-range value"
    );

    // 4. Fixing the file applies again.
    std::fs::write(&path, &defaults).expect("write control.ron");
    let (_, took) = poll_until(&mut watcher, &mut world, |w, _| {
        w.resource::<ControlConfig>().rotation_pid.kp == 3.0
    });
    assert!(took.is_some(), "the restored defaults applied within 1 s");
    assert_eq!(world.resource::<ControlConfig>(), &initial);
    let _ = std::fs::remove_dir_all(&dir);

    // Checked last so that a wrong line does not hide the checks above. The default layout
    // writes each PID's gains inline, so `kp` is on the `rotation_pid: (...)` line.
    assert_eq!(
        range_line, expected_line,
        "the out-of-range `rotation_pid.kp` must be reported at line {expected_line} of {file} \
         (the `rotation_pid: (kp: -1.0, ...` line), not {range_line}"
    );
}

/// The whole program: `botlab sim --realtime --config DIR` applies a saved gain within a
/// second and reports a bad edit with file, line and field, keeping the old values.
#[test]
fn running_sim_applies_edits_and_rejects_bad_ones() {
    let dir = crate::common::temp_dir("live-reload");
    let _ = std::fs::remove_dir_all(&dir);
    let config = dir.join("config");
    botlab::config::ConfigSet::write_defaults(&config, true).expect("defaults");
    let (mut child, rx) = spawn_realtime_sim(&config, &dir.join("out"), "4");
    let wait_for =
        |needle: &dyn Fn(&str) -> bool, timeout: Duration| -> Option<(Instant, String)> {
            let deadline = Instant::now() + timeout;
            while let Ok((t, line)) =
                rx.recv_timeout(deadline.saturating_duration_since(Instant::now()))
            {
                if needle(&line) {
                    return Some((t, line));
                }
            }
            None
        };
    wait_for(&|l| l.contains("botlab sim:"), Duration::from_secs(10)).expect("sim started");
    std::thread::sleep(Duration::from_millis(300));
    let control = config.join("control.ron");
    let text = std::fs::read_to_string(&control).expect("control.ron");
    let edited = text.replacen("rotation_pid: (kp: 3.0", "rotation_pid: (kp: 2.5", 1);
    assert_ne!(edited, text);
    let saved = Instant::now();
    std::fs::write(&control, &edited).expect("save");
    let (t, line) = wait_for(
        &|l| l.contains("applied control.ron"),
        Duration::from_secs(2),
    )
    .expect("the edit was applied");
    assert!(
        line.contains("applied control.ron: rotation_pid.kp 3.0 -> 2.5"),
        "the change is named: {line}"
    );
    println!(
        "applied {:.0} ms after the save: {line}",
        (t - saved).as_secs_f64() * 1e3
    );
    assert!(t - saved < Duration::from_secs(1));

    let bad = edited.replacen("rotation_pid: (kp: 2.5", "rotation_pid: (kp: -1.0", 1);
    let bad_line = bad
        .lines()
        .position(|l| l.contains("kp: -1.0"))
        .expect("line")
        + 1;
    let saved = Instant::now();
    std::fs::write(&control, &bad).expect("save");
    let (t, line) = wait_for(
        &|l| l.contains("keeping the previous values"),
        Duration::from_secs(2),
    )
    .expect("the bad edit was reported");
    println!(
        "rejected {:.0} ms after the save: {line}",
        (t - saved).as_secs_f64() * 1e3
    );
    assert!(t - saved < Duration::from_secs(1));
    assert!(line.contains(&format!("control.ron:{bad_line}")), "{line}");
    assert!(line.contains("rotation_pid.kp"), "{line}");

    let status = child.wait().expect("exit");
    // 4 s is less than the square takes: the run ends on its time limit, cleanly.
    assert_eq!(status.code(), Some(3), "timed out: {status}");
    crate::common::summary(&dir.join("out"));
    let summary = std::fs::read_to_string(dir.join("out/summary.json")).expect("summary");
    assert!(
        summary.contains("\"config_reloads_applied\": 1"),
        "{summary}"
    );
    assert!(
        summary.contains("\"config_reloads_rejected\": 1"),
        "{summary}"
    );
    assert!(summary.contains("\"outcome\": \"timed-out\""), "{summary}");
}

/// Fields the running robot is built from (encoder polarity, rates, lidar mount) are not
/// changed under it: the reload is refused, naming the field, and asks for a restart.
#[test]
fn restart_only_robot_fields_are_refused_while_running() {
    use botlab::config::{ConfigFile, RobotConfig};
    let dir = temp_dir("robot");
    ConfigSet::write_defaults(&dir, true).expect("defaults");
    let mut world = World::new();
    world.insert_resource(RobotConfig::embedded().expect("robot"));
    let mut watcher = ConfigWatcher::new(&dir).expect("watch");
    let path = dir.join("robot.ron");
    let text = std::fs::read_to_string(&path).expect("robot.ron");
    // The first `left_polarity` is the W23 board's.
    let flipped = text.replacen("left_polarity: 1", "left_polarity: -1", 1);
    std::fs::write(&path, &flipped).expect("save");
    let (outcomes, took) = poll_until(&mut watcher, &mut world, |_, o| !o.is_empty());
    assert!(took.is_some(), "no reaction to the edit");
    let [
        ReloadOutcome::Rejected(ConfigError::Range {
            field,
            line,
            message,
            ..
        }),
    ] = outcomes.as_slice()
    else {
        panic!("expected one refusal, got {outcomes:?}");
    };
    assert_eq!(field, "encoders.w23.left_polarity");
    assert_eq!(*line, line_of(&flipped, "left_polarity"));
    assert!(message.contains("restart"), "{message}");
    assert_eq!(
        world.resource::<RobotConfig>().encoders.w23.left_polarity,
        1
    );
    // A live-safe field of the same file applies.
    let radius = text.replacen("wheel_radius_m: 0.04185", "wheel_radius_m: 0.042", 1);
    std::fs::write(&path, &radius).expect("save");
    let (outcomes, _) = poll_until(&mut watcher, &mut world, |_, o| !o.is_empty());
    assert!(
        matches!(
            outcomes.as_slice(),
            [ReloadOutcome::Applied { file: "robot.ron", changes }]
                if changes.len() == 1 && changes[0].to_string() == "wheel_radius_m 0.04185 -> 0.042"
        ),
        "{outcomes:?}"
    );
    assert_eq!(world.resource::<RobotConfig>().wheel_radius_m, 0.042);
}

/// An applied reload lists every changed field in the file's order, from what to what; a save
/// that changes no value (a comment) says so and replaces nothing.
#[test]
fn applied_reload_lists_the_changed_fields_and_a_comment_edit_changes_nothing() {
    let dir = temp_dir("diff");
    ConfigSet::write_defaults(&dir, false).expect("defaults");
    let path = dir.join("control.ron");
    let defaults = std::fs::read_to_string(&path).expect("control.ron");
    let mut world = World::new();
    world.insert_resource(ConfigSet::load(Some(&dir)).expect("load").control);
    let mut watcher = ConfigWatcher::new(&dir).expect("watch");

    // Two fields in two structs, written in the file in this order.
    let edited = defaults
        .replacen("max_linear_m_s: 0.3", "max_linear_m_s: 0.25", 1)
        .replacen(
            "translation_pid: (kp: 1.5,",
            "translation_pid: (kp: 2.0,",
            1,
        );
    assert_ne!(edited, defaults);
    std::fs::write(&path, &edited).expect("save");
    let (outcomes, took) = poll_until(&mut watcher, &mut world, |_, o| !o.is_empty());
    assert!(took.is_some(), "no reaction to the edit");
    let [ReloadOutcome::Applied { file, changes }] = outcomes.as_slice() else {
        panic!("expected one applied reload, got {outcomes:?}");
    };
    assert_eq!(*file, "control.ron");
    let listed: Vec<String> = changes.iter().map(ToString::to_string).collect();
    assert_eq!(
        listed.join(", "),
        "translation_pid.kp 1.5 -> 2.0, limits.max_linear_m_s 0.3 -> 0.25"
    );
    let applied = world.resource::<ControlConfig>().clone();
    assert_eq!(applied.translation_pid.kp, 2.0);
    assert_eq!(applied.limits.max_linear_m_s, 0.25);

    // A comment and a blank line: the text differs, the values do not.
    let commented = format!("// tuned on the lab floor\n\n{edited}");
    std::fs::write(&path, &commented).expect("save");
    let (outcomes, took) = poll_until(&mut watcher, &mut world, |_, o| !o.is_empty());
    assert!(took.is_some(), "no reaction to the comment");
    assert_eq!(outcomes, [ReloadOutcome::Unchanged("control.ron")]);
    assert_eq!(world.resource::<ControlConfig>(), &applied);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `botlab sim` logs a save that changed no value as such, not as an applied reload.
#[test]
fn running_sim_says_when_a_save_changed_nothing() {
    let dir = temp_dir("sim-nothing");
    let config = dir.join("config");
    ConfigSet::write_defaults(&config, false).expect("defaults");
    let (mut child, rx) = spawn_realtime_sim(&config, &dir.join("out"), "2");
    let started = Instant::now();
    let mut lines = Vec::new();
    while !lines.iter().any(|l: &String| l.contains("botlab sim:")) {
        let (_, line) = rx
            .recv_timeout(Duration::from_secs(10))
            .expect("sim started");
        lines.push(line);
    }
    std::thread::sleep(Duration::from_millis(300));
    let control = config.join("control.ron");
    let text = std::fs::read_to_string(&control).expect("control.ron");
    std::fs::write(&control, format!("// only a comment\n{text}")).expect("save");
    let status = child.wait().expect("exit");
    lines.extend(rx.iter().map(|(_, line)| line)); // ends when the pipe closes
    let all = lines.join("\n");
    assert!(
        all.contains("config: control.ron saved, nothing changed"),
        "after {:?}: {all}",
        started.elapsed()
    );
    assert!(!all.contains("applied control.ron"), "{all}");
    assert_eq!(status.code(), Some(3), "timed out: {status}");
    crate::common::summary(&dir.join("out"));
    let summary = std::fs::read_to_string(dir.join("out/summary.json")).expect("summary");
    assert!(
        summary.contains("\"config_reloads_applied\": 0"),
        "{summary}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `planner.ron` is live in a running `botlab sim --realtime --mission explore --estimator
/// slam`: raising `mission_safety_margin_m` to 1 m is applied, and the next plan is made for
/// a 1.1 m radius (the planner logs the radius of each plan), where the first was made for
/// robot.ron's 0.1 m plus the default 0.08 m. An edit of a `slam.ron` field read only at
/// start-up is refused, asking for a restart.
#[test]
fn running_explore_plans_with_an_edited_planner_ron_and_slam_ron_asks_for_a_restart() {
    let dir = temp_dir("live-planner");
    let _ = std::fs::remove_dir_all(&dir);
    let config = dir.join("config");
    ConfigSet::write_defaults(&config, true).expect("defaults");
    let (mut child, rx) = spawn_realtime_sim_with(
        &config,
        &dir.join("out"),
        "30",
        &["--mission", "explore", "--estimator", "slam"],
    );
    let mut seen = Vec::new();
    let mut wait_for = |what: &str, needle: &dyn Fn(&str) -> bool| -> String {
        let deadline = Instant::now() + Duration::from_secs(15);
        while let Ok((_, line)) =
            rx.recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            seen.push(line.clone());
            if needle(&line) {
                return line;
            }
        }
        panic!(
            "{what}: not logged within 15 s; the log:\n{}",
            seen.join("\n")
        );
    };
    let first = wait_for("the first plan", &|l| l.contains("planning at"));
    assert!(
        first.contains("for a robot radius of 0.180 m"),
        "robot.ron's 0.1 m plus planner.ron's 0.08 m: {first}"
    );

    // A restart-only slam.ron field: refused, naming the field and asking for a restart.
    let slam = config.join("slam.ron");
    let text = std::fs::read_to_string(&slam).expect("slam.ron");
    let edited = text.replacen(
        "known_map_sigma_hit_m: 0.05",
        "known_map_sigma_hit_m: 0.1",
        1,
    );
    assert_ne!(edited, text, "default slam.ron layout");
    std::fs::write(&slam, &edited).expect("save slam.ron");
    let line = wait_for("the slam.ron refusal", &|l| l.contains("slam.ron"));
    assert!(
        line.contains(&format!(
            "slam.ron:{}: field `localization.known_map_sigma_hit_m`",
            line_of(&edited, "known_map_sigma_hit_m: 0.1")
        )) && line.contains("only when botlab is restarted")
            && line.contains("keeping the previous values"),
        "{line}"
    );

    let planner = config.join("planner.ron");
    let text = std::fs::read_to_string(&planner).expect("planner.ron");
    let edited = text.replacen(
        "mission_safety_margin_m: 0.08",
        "mission_safety_margin_m: 1.0",
        1,
    );
    assert_ne!(edited, text, "default planner.ron layout");
    std::fs::write(&planner, &edited).expect("save planner.ron");
    let line = wait_for("the planner.ron reload", &|l| l.contains("planner.ron"));
    assert!(
        line.contains("applied planner.ron: mission_safety_margin_m 0.08 -> 1.0"),
        "{line}"
    );
    // The next plan (a path, or none: no cell near the robot may be safe for 1.1 m) is made
    // for the new radius.
    let next = wait_for("the next plan", &|l| l.contains("planning at"));
    assert!(next.contains("for a robot radius of 1.100 m"), "{next}");
    // What the mission makes of it depends on where the robot is (no safe cell near it:
    // failed; no frontier reachable: home): the run ends cleanly either way.
    let status = child.wait().expect("exit");
    assert!(matches!(status.code(), Some(0 | 3)), "{status}");
    crate::common::summary(&dir.join("out"));
    let summary = std::fs::read_to_string(dir.join("out/summary.json")).expect("summary");
    assert!(
        summary.contains("\"config_reloads_applied\": 1"),
        "{summary}"
    );
    assert!(
        summary.contains("\"config_reloads_rejected\": 1"),
        "{summary}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `slam.ron`'s fields read only at start-up (the map SLAM builds on the robot, a known map's
/// likelihood field, the filter's start) are refused during a run, naming the field and asking
/// for a restart; a live field of the same file applies.
#[test]
fn restart_only_slam_fields_are_refused_while_running() {
    use botlab::config::{ConfigFile, SlamConfig};
    let dir = temp_dir("slam-restart");
    ConfigSet::write_defaults(&dir, true).expect("defaults");
    let mut world = World::new();
    let initial = SlamConfig::embedded().expect("slam");
    world.insert_resource(initial.clone());
    let mut watcher = ConfigWatcher::new(&dir).expect("watch");
    let path = dir.join("slam.ron");
    let text = std::fs::read_to_string(&path).expect("slam.ron");
    for (from, to, field) in [
        ("width_m: 10.0", "width_m: 12.0", "map.width_m"),
        (
            "resolution_m: 0.05",
            "resolution_m: 0.025",
            "map.resolution_m",
        ),
        (
            "known_map_sigma_hit_m: 0.05",
            "known_map_sigma_hit_m: 0.1",
            "localization.known_map_sigma_hit_m",
        ),
        (
            "tracking_particles: 1000",
            "tracking_particles: 500",
            "localization.tracking_particles",
        ),
    ] {
        let edited = text.replacen(from, to, 1);
        assert_ne!(edited, text, "default slam.ron layout: {from}");
        std::fs::write(&path, &edited).expect("save");
        let (outcomes, took) = poll_until(&mut watcher, &mut world, |_, o| !o.is_empty());
        assert!(took.is_some(), "{field}: no reaction to the edit");
        let [
            ReloadOutcome::Rejected(ConfigError::Range {
                field: named,
                line,
                message,
                ..
            }),
        ] = outcomes.as_slice()
        else {
            panic!("{field}: expected one refusal, got {outcomes:?}");
        };
        assert_eq!(named, field);
        assert_eq!(*line, line_of(&edited, to), "{field}");
        assert!(message.contains("restarted"), "{field}: {message}");
        assert_eq!(world.resource::<SlamConfig>(), &initial, "{field}");
    }
    // A live field (the mapper's, read at every scan) applies.
    let edited = text.replacen("hit_depth_m: 0.02", "hit_depth_m: 0.03", 1);
    std::fs::write(&path, &edited).expect("save");
    let (outcomes, _) = poll_until(&mut watcher, &mut world, |_, o| !o.is_empty());
    assert!(
        matches!(
            outcomes.as_slice(),
            [ReloadOutcome::Applied { file: "slam.ron", changes }]
                if changes.len() == 1 && changes[0].to_string() == "mapping.hit_depth_m 0.02 -> 0.03"
        ),
        "{outcomes:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
