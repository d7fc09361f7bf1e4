//! End to end: `botlab run` (the real binary) against an emulated MBot control board and an
//! emulated RPLidar on pseudo-terminals.

use crate::support;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use support::{
    EmulatedLidar, EmulatedMbot, Firmware, LidarEmulatorConfig, MbotEmulatorConfig, WheelGains,
    out_dir, spawn_run, stderr_of, wait_exit, wait_until,
};

/// Each end-to-end test runs against both board generations, with botlab's default config
/// and `--board auto`.
macro_rules! on_each_board {
    ($($name:ident => $body:ident),+ $(,)?) => {
        mod w23 {
            $( #[test] fn $name() { super::$body(super::Firmware::W23) } )+
        }
        mod current {
            $( #[test] fn $name() { super::$body(super::Firmware::Current) } )+
        }
    };
}

on_each_board! {
    square_mission_completes_with_lidar => square_with_lidar,
    watchdog_zeroes_the_motors_within_200_ms_when_sensor_data_stops => watchdog,
    ctrl_c_leaves_a_zero_motor_command_as_the_last_frame => ctrl_c,
    sigterm_and_sighup_leave_a_zero_motor_command_as_the_last_frame => sigterm_and_sighup,
    wrong_board_is_refused_before_any_motion_command => wrong_board_refused,
    port_calibration_recovers_a_5_percent_wheel_mismatch_and_improves_the_square => port_calibration,
    mbot_monitor_prints_the_generation_live_data_and_error_counts => monitor,
    calibrate_encoders_measures_counts_per_turn_within_1_percent => calibrate_encoders,
    port_calibration_refuses_counts_10_percent_off_the_board => wrong_counts_refused,
    wheel_speeds_carry_the_commanded_and_measured_speeds_while_driving => wheel_speeds_recorded,
}

/// `/wheel_speeds` and `/cmd_vel` of `run.mcap`, by log time: (commanded, measured) of each
/// tick, and the body command of the same tick.
fn recorded_wheel_speeds(
    file: &Path,
) -> Vec<(
    botlab::recording::telemetry::WheelSpeeds,
    botlab::recording::telemetry::VelocityCommand,
)> {
    use botlab::recording::telemetry::{VelocityCommand, WheelSpeeds, decode};
    use std::collections::BTreeMap;
    let bytes = std::fs::read(file).expect("run.mcap written");
    let mut wheels: BTreeMap<u64, WheelSpeeds> = BTreeMap::new();
    let mut commands: BTreeMap<u64, VelocityCommand> = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).expect("readable MCAP") {
        let message = message.expect("message");
        let encoding = message.channel.message_encoding.as_str();
        match message.channel.topic.as_str() {
            "/wheel_speeds" => {
                let speeds = decode(encoding, &message.data).expect("WheelSpeeds");
                wheels.insert(message.log_time, speeds);
            }
            "/cmd_vel" => {
                let command = decode(encoding, &message.data).expect("VelocityCommand");
                commands.insert(message.log_time, command);
            }
            _ => {}
        }
    }
    wheels
        .into_iter()
        .filter_map(|(t, w)| commands.get(&t).map(|c| (w, *c)))
        .collect()
}

/// On the robot the hardware plugin writes the wheel speeds it asks the board for (the body
/// command's wheel targets after the calibration's correction) and those the encoders
/// measure: `/wheel_speeds` shows them while the robot drives, not zeros.
fn wheel_speeds_recorded(firmware: Firmware) {
    let mbot = EmulatedMbot::spawn(MbotEmulatorConfig::of(firmware)).expect("mbot emulator");
    let out = out_dir(&format!("wheel-speeds-{}", other(firmware).0));
    // Long enough to drive the square's first side; cut short by the time limit.
    let mut child = spawn_run(
        &mbot,
        None,
        &out,
        &["--mission", "square", "--max-time", "8"],
    );
    let status = wait_exit(&mut child, Duration::from_secs(30));
    let stderr = stderr_of(&mut child);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(status.code().is_some(), "{status}\n{stderr}");
    let configs = botlab::config::ConfigSet::load(None).expect("embedded config");
    let geometry = configs.robot.geometry();
    let ticks = recorded_wheel_speeds(&out.join("run.mcap"));
    assert!(
        ticks.len() > 200,
        "{} ticks with /wheel_speeds",
        ticks.len()
    );
    // Ticks driving forward at more than 0.1 m/s (the square's sides).
    let driving: Vec<_> = ticks.iter().filter(|(_, c)| c.linear_m_s > 0.1).collect();
    assert!(
        driving.len() > 50,
        "{} of {} ticks drive forward",
        driving.len(),
        ticks.len()
    );
    let (mut commanded_sum, mut measured_sum) = (0.0, 0.0);
    for (wheels, command) in &driving {
        let targets = geometry.body_to_wheels(command.linear_m_s, command.angular_rad_s);
        let expected = [
            configs.calibration.left_command.apply(targets.left_rad_s),
            configs.calibration.right_command.apply(targets.right_rad_s),
        ];
        let commanded = [wheels.commanded_left_rad_s, wheels.commanded_right_rad_s];
        for (c, e) in commanded.iter().zip(expected) {
            assert!(
                e > 2.0 && (c - e).abs() < 1e-9,
                "commanded {commanded:?}, the command's wheel targets {expected:?}"
            );
        }
        commanded_sum += commanded[0] + commanded[1];
        measured_sum += wheels.measured_left_rad_s + wheels.measured_right_rad_s;
    }
    // The board's wheel loop follows its targets: what the encoders measured over the
    // driving ticks is near what was commanded (both wheels forward, as the counts say
    // after the board's polarity is undone).
    let ratio = measured_sum / commanded_sum;
    println!(
        "{firmware:?}: {} driving ticks of {}, measured / commanded wheel speed {ratio:.3}",
        driving.len(),
        ticks.len()
    );
    assert!((0.8..1.2).contains(&ratio), "measured / commanded {ratio}");
}

/// `botlab calibrate encoders`: the emulated person turns each wheel when asked.
fn calibrate_encoders(firmware: Firmware) {
    use std::io::{BufRead, Write};
    let config = MbotEmulatorConfig::of(firmware);
    let mbot = EmulatedMbot::spawn(config.clone()).expect("mbot emulator");
    let dir = out_dir(&format!("encoders-{}", other(firmware).0));
    std::fs::create_dir_all(&dir).expect("dir");
    let out = dir.join("robot.ron");
    let mut child = Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args([
            "calibrate",
            "encoders",
            "--port",
            &mbot.port_path(),
            "--turns",
            "3",
            "--out",
        ])
        .arg(&out)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("calibrate encoders");
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let stdout = child.stdout.take().expect("stdout");
    let reader = std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
        {
            println!("> {line}");
            let _ = tx.send(line);
        }
    });
    let mut stdin = child.stdin.take().expect("stdin");
    for (wheel, turns) in [("left", [3.0, 0.0]), ("right", [0.0, 3.0])] {
        let asked = rx
            .iter()
            .find(|l| l.contains(&format!("turn the {wheel} wheel")))
            .is_some();
        assert!(asked, "asked to turn the {wheel} wheel");
        mbot.turn_wheels_by_hand(turns, 2.0);
        assert!(wait_until(Duration::from_secs(5), || !mbot.hand_turns_pending()));
        std::thread::sleep(Duration::from_millis(150));
        stdin.write_all(b"\n").expect("Enter");
        stdin.flush().expect("flush");
    }
    let status = wait_exit(&mut child, Duration::from_secs(20));
    let stderr = stderr_of(&mut child);
    let _ = reader.join();
    assert!(status.success(), "{stderr}");
    let robot = <botlab::config::RobotConfig as botlab::config::ConfigFile>::parse(
        &std::fs::read_to_string(&out).expect("robot.ron written"),
        "robot.ron",
    )
    .expect("valid robot.ron");
    let board = match firmware {
        Firmware::W23 => botlab::hardware::board::BoardGeneration::W23,
        Firmware::Current => botlab::hardware::board::BoardGeneration::Current,
    };
    let spec = board.encoder(&robot.encoders);
    let error = (spec.counts_per_revolution - config.counts_per_revolution).abs()
        / config.counts_per_revolution;
    println!(
        "{firmware:?}: measured {:.1} counts per turn (true {}), error {:.3} %, polarity ({}, {})",
        spec.counts_per_revolution,
        config.counts_per_revolution,
        100.0 * error,
        spec.left_polarity,
        spec.right_polarity
    );
    assert!(error < 0.01, "{spec:?}");
    assert_eq!(
        [
            i64::from(spec.left_polarity),
            i64::from(spec.right_polarity)
        ],
        config.encoder_polarity
    );
    assert!(mbot.received_commands().iter().all(|(_, c)| c.is_zero()));
}

/// A board with the other generation's resolution than robot.ron says: `calibrate --port`
/// refuses after the first stretch, before fitting anything.
fn wrong_counts_refused(firmware: Firmware) {
    let other_counts = match firmware {
        Firmware::W23 => 3744.0,
        Firmware::Current => 1560.0,
    };
    let mbot = EmulatedMbot::spawn(MbotEmulatorConfig {
        counts_per_revolution: other_counts,
        ..MbotEmulatorConfig::of(firmware)
    })
    .expect("mbot emulator");
    let output = Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args(["calibrate", "--port", &mbot.port_path()])
        .output()
        .expect("calibrate");
    let stderr = String::from_utf8_lossy(&output.stderr);
    println!("{stderr}");
    assert!(!output.status.success());
    assert!(stderr.contains("calibration refused"), "{stderr}");
    assert!(
        stderr.contains(&format!("{other_counts:.0} per turn")),
        "{stderr}"
    );
    // The final zero may still be in the pty when the process has exited.
    let stopped = wait_until(Duration::from_millis(500), || {
        mbot.last_command().is_some_and(|c| c.is_zero())
    });
    assert!(stopped, "ends stopped: {:?}", mbot.last_command());
}

/// (this board's `--board` name, the other one's).
fn other(firmware: Firmware) -> (&'static str, &'static str) {
    match firmware {
        Firmware::W23 => ("w23", "current"),
        Firmware::Current => ("current", "w23"),
    }
}

/// `botlab run --mission square --max-time MAX_TIME_S` on `mbot`, returned once the robot is
/// driving.
fn start_square_and_wait_for_motion(mbot: &EmulatedMbot, out: &Path, max_time_s: &str) -> Child {
    let mut child = spawn_run(
        mbot,
        None,
        out,
        &["--mission", "square", "--max-time", max_time_s],
    );
    if !wait_until(Duration::from_secs(10), || moving(mbot)) {
        let _ = child.kill();
        panic!("robot never moved: {}", stderr_of(&mut child));
    }
    child
}

fn moving(mbot: &EmulatedMbot) -> bool {
    mbot.last_command()
        .and_then(|c| c.velocity())
        .is_some_and(|(v, w)| v.abs() > 0.01 || w.abs() > 0.01)
}

/// Run the square on an emulated board; returns (true distance from start at the end, max
/// deviation from the ideal square).
fn square_on(
    mbot: &EmulatedMbot,
    lidar: Option<&EmulatedLidar>,
    name: &str,
    extra: &[&str],
) -> SquareRun {
    let out = out_dir(name);
    let mut args = vec!["--mission", "square", "--max-time", "90"];
    args.extend_from_slice(extra);
    let mut child = spawn_run(mbot, lidar, &out, &args);
    let ideal = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 0.0)];
    let start = mbot.true_pose();
    let (mut worst, mut sum, mut samples): (f64, f64, usize) = (0.0, 0.0, 0);
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait") {
            break status;
        }
        let (x, y, _) = mbot.true_pose();
        let deviation =
            botlab::geometry::point_polyline_distance((x - start.0, y - start.1), &ideal);
        worst = worst.max(deviation);
        sum += deviation;
        samples += 1;
        std::thread::sleep(Duration::from_millis(20));
    };
    let stderr = stderr_of(&mut child);
    assert!(status.success(), "botlab run failed: {status}\n{stderr}");
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).expect("summary.json"),
    )
    .expect("summary is JSON");
    assert_eq!(summary["outcome"], "succeeded", "{summary}");
    assert_eq!(summary["command"], "run");
    if lidar.is_some() {
        // 5.5 revolutions per second over a run of about 30 s.
        let scans = summary["lidar_scans"].as_u64().unwrap_or(0);
        let seconds = summary["sim_time_s"].as_f64().unwrap_or(0.0);
        println!("lidar: {scans} revolutions in {seconds:.1} s");
        assert!(
            scans as f64 > 4.5 * (seconds - 2.0),
            "{scans} scans in {seconds} s"
        );
    }
    let trajectory = std::fs::read_to_string(out.join("trajectory.csv")).expect("trajectory");
    let mut lines = trajectory.lines();
    assert_eq!(
        lines.next(),
        Some("t,true_x,true_y,true_theta,est_x,est_y,est_theta,odom_x,odom_y,odom_theta")
    );
    let rows: Vec<&str> = lines.collect();
    assert!(rows.len() > 500, "{} rows", rows.len());
    assert!(
        rows.iter().all(|r| r.split(',').nth(1) == Some("")),
        "true_* columns stay empty"
    );
    let last = mbot.last_command().expect("commands were received");
    assert!(last.is_zero(), "last command {last:?}");
    let stats = mbot.stats();
    assert_eq!(
        stats.sync_timeouts, 0,
        "the board's timesync watchdog never fired"
    );
    assert_eq!(stats.wrong_length_commands, 0);
    let gap = mbot.max_timesync_gap().expect("timesyncs");
    println!(
        "longest gap between timesyncs: {:.0} ms",
        gap.as_secs_f64() * 1e3
    );
    if mbot.firmware() == Firmware::Current {
        // The current board stops after 1 s without one (W23 uses only the first).
        assert!(gap < Duration::from_millis(1000), "timesync gap {gap:?}");
    }
    let (x, y, _) = mbot.true_pose();
    SquareRun {
        end_error: (x - start.0).hypot(y - start.1),
        max_deviation: worst,
        mean_deviation: sum / samples.max(1) as f64,
    }
}

/// The true pose's errors over one square, polled every 20 ms from the emulator, m.
#[derive(Clone, Copy, Debug)]
struct SquareRun {
    /// From the start, where the square ends.
    end_error: f64,
    /// The largest distance from the ideal square.
    max_deviation: f64,
    /// The mean of that distance over the run's samples.
    mean_deviation: f64,
}

fn square_with_lidar(firmware: Firmware) {
    let mbot = EmulatedMbot::spawn(MbotEmulatorConfig::of(firmware)).expect("mbot emulator");
    let lidar = EmulatedLidar::spawn(LidarEmulatorConfig::default()).expect("lidar emulator");
    let name = format!("square-{}", other(firmware).0);
    let SquareRun {
        end_error,
        max_deviation: worst,
        ..
    } = square_on(&mbot, Some(&lidar), &name, &[]);
    println!(
        "emulated {firmware:?} square: true end {end_error:.4} m from start, max deviation {worst:.4} m"
    );
    assert!(end_error < 0.10, "end error {end_error}");
    assert!(worst < 0.15, "max deviation {worst}");
    let requests = lidar.requests_received();
    assert!(
        requests.contains(&botlab::hardware::rplidar::SCAN),
        "lidar scan started: {requests:?}"
    );
    assert_eq!(
        requests.last(),
        Some(&botlab::hardware::rplidar::STOP),
        "lidar stopped at the end"
    );
}

fn watchdog(firmware: Firmware) {
    let mbot = EmulatedMbot::spawn(MbotEmulatorConfig::of(firmware)).expect("mbot emulator");
    let out = out_dir(&format!("watchdog-{}", other(firmware).0));
    let start = mbot.true_pose();
    // Time for the whole square after the pause (about 30 s of driving).
    let mut child = start_square_and_wait_for_motion(&mbot, &out, "90");
    std::thread::sleep(Duration::from_millis(300));
    mbot.set_sensor_output(false);
    let killed_at = Instant::now();
    std::thread::sleep(Duration::from_millis(600));
    let after: Vec<_> = mbot
        .received_commands()
        .into_iter()
        .filter(|(t, _)| *t >= killed_at)
        .collect();
    let first_zero = after
        .iter()
        .position(|(_, c)| c.is_zero())
        .expect("a zero command after the data stopped");
    let delay = after[first_zero].0 - killed_at;
    println!(
        "watchdog: first zero command {:.0} ms after the data stopped",
        delay.as_secs_f64() * 1e3
    );
    assert!(delay <= Duration::from_millis(200), "zero after {delay:?}");
    assert!(
        after[first_zero..].iter().all(|(_, c)| c.is_zero()),
        "motors stay at zero while the data is missing"
    );

    // Data back: the run resumes (nonzero commands reach the board again and the wheels turn)
    // and still finishes cleanly (the whole square, exit 0, ending on a zero command).
    let counts_at_pause = mbot.last_encoders().expect("encoder frames").ticks;
    mbot.set_sensor_output(true);
    let resumed_at = Instant::now();
    let resumed = wait_until(Duration::from_secs(5), || {
        mbot.received_commands()
            .iter()
            .any(|(t, c)| *t >= resumed_at && !c.is_zero())
    });
    if !resumed {
        let _ = child.kill();
        panic!("no motion command after the data came back");
    }
    let turned = wait_until(Duration::from_secs(5), || {
        mbot.last_encoders()
            .is_some_and(|e| e.ticks != counts_at_pause)
    });
    assert!(
        turned,
        "the encoder counts advance again: {counts_at_pause:?}"
    );
    let status = wait_exit(&mut child, Duration::from_secs(120));
    let stderr = stderr_of(&mut child);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        status.success(),
        "botlab run after the pause: {status}\n{stderr}"
    );
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).expect("summary.json"),
    )
    .expect("summary is JSON");
    assert_eq!(summary["outcome"], "succeeded", "{summary}");
    // The core's own safe stop saw the stale data too (the link's watchdog is not alone).
    let stale = summary["stale_sensor_stops"].as_u64().unwrap_or(0);
    assert!(stale > 0, "stale_sensor_stops {stale}");
    // Back at the start: the square was driven to its end, not abandoned at the pause.
    let (x, y, _) = mbot.true_pose();
    let end_error = (x - start.0).hypot(y - start.1);
    assert!(end_error < 0.10, "true end {end_error:.3} m from the start");
    let last = mbot.last_command().expect("commands");
    assert!(last.is_zero(), "last command {last:?}");
}

fn ctrl_c(firmware: Firmware) {
    stop_by_signal(firmware, "INT");
}

/// `systemctl stop` and a dropped ssh session send SIGTERM and SIGHUP: the same clean stop.
fn sigterm_and_sighup(firmware: Firmware) {
    stop_by_signal(firmware, "TERM");
    stop_by_signal(firmware, "HUP");
}

fn stop_by_signal(firmware: Firmware, signal: &str) {
    let mbot = EmulatedMbot::spawn(MbotEmulatorConfig::of(firmware)).expect("mbot emulator");
    let out = out_dir(&format!("signal-{signal}-{}", other(firmware).0));
    let mut child = start_square_and_wait_for_motion(&mbot, &out, "30");
    std::thread::sleep(Duration::from_millis(500));
    assert!(moving(&mbot), "still driving before Ctrl-C");
    let status = Command::new("kill")
        .args([&format!("-{signal}"), &child.id().to_string()])
        .status()
        .expect("send SIGINT");
    assert!(status.success());
    let exit = wait_exit(&mut child, Duration::from_secs(5));
    let stderr = stderr_of(&mut child);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!exit.success(), "an interrupted mission is not a success");
    std::thread::sleep(Duration::from_millis(100));
    let last = mbot.last_command().expect("commands");
    assert!(last.is_zero(), "last frame {last:?}");
    let summary = std::fs::read_to_string(out.join("summary.json")).expect("summary written");
    assert!(summary.contains("\"interrupted\""), "{summary}");
    let trajectory = std::fs::read_to_string(out.join("trajectory.csv")).expect("trajectory");
    assert!(trajectory.ends_with('\n'), "no row cut in half");
    let rows = trajectory.lines().count() - 1;
    assert!(
        rows as u64 == summary_rows(&summary),
        "every row is in the file"
    );
}

fn summary_rows(summary: &str) -> u64 {
    let value: serde_json::Value = serde_json::from_str(summary).expect("JSON");
    value["trajectory_rows"].as_u64().expect("trajectory_rows")
}

#[test]
fn no_board_on_the_port_is_a_clear_error() {
    let out = out_dir("noboard");
    let output = Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args(["run", "--mbot-port", "/dev/does-not-exist", "--out"])
        .arg(&out)
        .output()
        .expect("run");
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("/dev/does-not-exist"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// `--board` naming the other generation: refused, and nothing but zeros (here: nothing at
/// all) ever reached the board.
fn wrong_board_refused(firmware: Firmware) {
    let mbot = EmulatedMbot::spawn(MbotEmulatorConfig::of(firmware)).expect("mbot emulator");
    let (actual, wrong) = other(firmware);
    let out = out_dir(&format!("wrong-board-{actual}"));
    let output = Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args([
            "run",
            "--mbot-port",
            &mbot.port_path(),
            "--board",
            wrong,
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("run");
    let stderr = String::from_utf8_lossy(&output.stderr);
    println!("{stderr}");
    assert!(!output.status.success(), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        stderr.contains(&format!("--board {wrong}")) && stderr.contains(actual),
        "names the choice and the board found: {stderr}"
    );
    assert!(mbot.stats().timesyncs_received >= 1, "the board was probed");
    let commands = mbot.received_commands();
    println!(
        "{} command frames reached the {actual} board",
        commands.len()
    );
    assert!(
        commands.iter().all(|(_, c)| c.is_zero()),
        "a non-zero command reached the wrong board: {commands:?}"
    );
    assert_eq!(mbot.stats().wrong_length_commands, 0);
    assert_eq!(mbot.true_state().wheel_speed_m_s, [0.0, 0.0]);
    // The right choice for this board is accepted (`--board` is honoured, not ignored).
    let right = Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args([
            "mbot",
            "monitor",
            "--port",
            &mbot.port_path(),
            "--board",
            actual,
            "--max-time",
            "1",
        ])
        .output()
        .expect("monitor");
    assert!(
        right.status.success(),
        "{}",
        String::from_utf8_lossy(&right.stderr)
    );
}

fn port_calibration(firmware: Firmware) {
    let gains = WheelGains {
        left_forward: 1.05,
        left_reverse: 1.05,
        right_forward: 1.0,
        right_reverse: 1.0,
    };
    let config = MbotEmulatorConfig {
        wheel_gains: gains,
        ..MbotEmulatorConfig::of(firmware)
    };
    let dir = out_dir(&format!("calibration-{}", other(firmware).0));
    std::fs::create_dir_all(&dir).expect("dir");
    let mbot = EmulatedMbot::spawn(config.clone()).expect("mbot emulator");
    let cal_file = dir.join("calibration.ron");
    let output = Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args(["calibrate", "--port", &mbot.port_path(), "--out"])
        .arg(&cal_file)
        .output()
        .expect("calibrate");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    println!("{}", String::from_utf8_lossy(&output.stdout));
    let text = std::fs::read_to_string(&cal_file).expect("calibration written");
    let cal = <botlab::config::CalibrationConfig as botlab::config::ConfigFile>::parse(
        &text,
        "calibration.ron",
    )
    .expect("valid calibration");
    let recovered = [
        1.0 / cal.left_command.forward.slope,
        1.0 / cal.left_command.reverse.slope,
        1.0 / cal.right_command.forward.slope,
        1.0 / cal.right_command.reverse.slope,
    ];
    let truth = [1.05, 1.05, 1.0, 1.0];
    for (r, t) in recovered.iter().zip(truth) {
        assert!((r - t).abs() / t < 0.01, "recovered gain {r:.4}, true {t}");
    }
    let last = mbot.last_command().expect("commands");
    assert!(last.is_zero(), "calibration ends stopped: {last:?}");
    drop(mbot);

    // The square before and after, each on a fresh board with the same mismatch, a pair at a
    // time: run k before and run k after at once, so that each pair shares the machine's
    // load, and two real-time runs compete for the cores rather than six.
    //
    // Both drive on the feed-forward alone (control.ron's wheel PID at zero), which is what
    // the calibration sets. With the wheel PID on, the closed loop on the encoders hides most
    // of a 5 % mismatch, and what is left was too close to the real-time runs' jitter: one
    // CI run measured a max deviation of 13.3 mm before against 10.4 mm after. Measured here
    // (mean of 3, before -> after), the mean deviation from the ideal square: wheel PID on,
    // 6.6 -> 2.6 mm (current board) and 5.9 -> 3.7 mm (W23); feed-forward alone, 6.6 -> 2.3
    // and 5.9 -> 2.3 mm, the max deviation 13.2 -> 5.2 and 12.5 -> 8.8 mm. The max is set by
    // a single moment (on the W23 after calibration often the stop's overshoot), the mean by
    // the whole run, so the mean is asserted.
    let before_dir = dir.join("config-before");
    let after_dir = dir.join("config-after");
    for config_dir in [&before_dir, &after_dir] {
        botlab::config::ConfigSet::write_defaults(config_dir, true).expect("defaults");
        let control = config_dir.join("control.ron");
        let text = std::fs::read_to_string(&control).expect("control.ron");
        let feed_forward_only =
            text.replacen("pid: (kp: 0.02, ki: 0.5,", "pid: (kp: 0.0, ki: 0.0,", 1);
        assert_ne!(
            text, feed_forward_only,
            "control.ron's wheel PID line changed"
        );
        std::fs::write(&control, feed_forward_only).expect("write control.ron");
    }
    std::fs::copy(&cal_file, after_dir.join("calibration.ron")).expect("install calibration");
    let (before_arg, after_arg) = (
        before_dir.display().to_string(),
        after_dir.display().to_string(),
    );
    const RUNS: usize = 3;
    // (true end error, max deviation) per run.
    let (mut before, mut after): (Vec<SquareRun>, Vec<SquareRun>) = (Vec::new(), Vec::new());
    for k in 0..RUNS {
        let (b, a) = std::thread::scope(|scope| {
            let spawn = |name: String, extra: Vec<String>| {
                let config = config.clone();
                scope.spawn(move || {
                    let board = EmulatedMbot::spawn(config).expect("mbot emulator");
                    let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
                    square_on(&board, None, &name, &extra)
                })
            };
            let b = spawn(
                format!("before-{k}-{}", other(firmware).0),
                vec!["--config".into(), before_arg.clone()],
            );
            let a = spawn(
                format!("after-{k}-{}", other(firmware).0),
                vec!["--config".into(), after_arg.clone()],
            );
            (
                b.join().expect("square run before"),
                a.join().expect("square run after"),
            )
        });
        before.push(b);
        after.push(a);
    }
    let mean = |runs: &[SquareRun], pick: fn(&SquareRun) -> f64| {
        runs.iter().map(pick).sum::<f64>() / runs.len() as f64
    };
    let end = |r: &SquareRun| r.end_error;
    let max = |r: &SquareRun| r.max_deviation;
    let mean_dev = |r: &SquareRun| r.mean_deviation;
    println!(
        "square with a 5 % mismatch, mean of {RUNS}, before -> after calibration: end error {:.4} -> {:.4} m, max deviation {:.4} -> {:.4} m, mean deviation {:.4} -> {:.4} m (runs before {before:.4?}, after {after:.4?})",
        mean(&before, end),
        mean(&after, end),
        mean(&before, max),
        mean(&after, max),
        mean(&before, mean_dev),
        mean(&after, mean_dev),
    );
    // The end error is the encoder odometry's, which the motor calibration does not change
    // (the encoders count the wheels' true turns); only the stop's dynamics differ (W23: 7.2
    // mm before and 11.8 mm after, the current board 7.4 and 4.9). So only the square's own
    // bound is asserted for the end; the calibration's effect is the deviation.
    let after_end = mean(&after, end);
    assert!(after_end < 0.10, "end error after {after_end:.4}");
    // Every run after beats its partner before (run k against run k), not only the means.
    for (k, (b, a)) in before.iter().zip(&after).enumerate() {
        assert!(
            a.mean_deviation < b.mean_deviation,
            "pair {k}: mean deviation before {:.4}, after {:.4}",
            b.mean_deviation,
            a.mean_deviation
        );
    }
    // And by far more than the runs' jitter: at most 70 % of what it was (measured 33-35 %
    // idle, single pairs up to 45 %; 35-52 % with two to three busy processes on the two
    // cores), at least 2 mm less (measured 3.1-4.3 mm).
    let (before_dev, after_dev) = (mean(&before, mean_dev), mean(&after, mean_dev));
    assert!(
        after_dev < 0.7 * before_dev && before_dev - after_dev > 0.002,
        "mean deviation before {before_dev:.4}, after {after_dev:.4}"
    );
}

fn monitor(firmware: Firmware) {
    let mbot = EmulatedMbot::spawn(MbotEmulatorConfig::of(firmware)).expect("mbot emulator");
    let output = Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args([
            "mbot",
            "monitor",
            "--port",
            &mbot.port_path(),
            "--max-time",
            "1",
        ])
        .output()
        .expect("monitor");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(
        stdout.contains(&format!("board firmware: {}", other(firmware).0)),
        "{stdout}"
    );
    let lines: Vec<&str> = stdout.lines().filter(|l| l.starts_with("up")).collect();
    assert!(lines.len() >= 3, "{stdout}");
    assert!(
        lines
            .iter()
            .all(|l| l.contains("enc L") && l.contains("gyro z") && l.contains("errors:"))
    );
    let last = mbot.last_command().expect("commands");
    assert!(last.is_zero(), "monitor holds the motors at zero: {last:?}");
}
