//! `botlab`: the MBot autonomy stack's command line.

use botlab::app::{
    Outcome, ReplayOptions, RobotOptions, RunError, RunSummary, SimOptions, run_replay, run_robot,
    run_sim,
};
use botlab::hardware::board::BoardChoice;
use clap::Parser;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

mod cli;

use cli::*;

/// How long `run` and `mbot monitor` wait for a port that does not open or a board that
/// does not answer.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(3);

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let cli = Cli::parse();
    let interrupted = Arc::new(AtomicBool::new(false));
    let flag = interrupted.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)) {
        tracing::warn!("cannot install the Ctrl-C handler: {e}");
    }
    let stop = move || interrupted.load(Ordering::SeqCst);
    match cli.command {
        Command::Sim(args) => sim(args, &stop),
        Command::Run(args) => run(args, &stop),
        Command::Replay(args) => replay(args, &stop),
        Command::Render(args) => render(args),
        Command::Mbot(MbotCommand::Monitor {
            port,
            max_time,
            board,
            console,
        }) => monitor(&port, max_time, board, console.as_deref(), &stop),
        Command::Calibrate(args) => calibrate(args, &stop),
        Command::Config(ConfigCommand::Init { dir, force }) => config_init(&dir, force),
        Command::Bench(args) => bench(args),
        Command::Plan(args) => plan(args),
        Command::AstarTest(args) => astar_test(args),
    }
}

/// Writes `text` to stdout; a reader that stops early (`| head`) is not an error.
fn print_out(text: &str) -> ExitCode {
    use std::io::Write as _;
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: cannot write to stdout: {e}");
            ExitCode::FAILURE
        }
    }
}

fn plan(args: PlanArgs) -> ExitCode {
    use botlab::app::plan_cmd::{PlanOptions, run_plan};
    // Refuse an existing file before any work.
    if let Some(out) = &args.out
        && out.exists()
        && !args.force
    {
        eprintln!(
            "error: --out: {} exists; pass --force to overwrite it",
            out.display()
        );
        return ExitCode::from(2);
    }
    let options = PlanOptions {
        map: args.map.clone(),
        start: args.start,
        goal: args.goal,
        robot_radius_m: args.robot_radius,
        config_dir: args.config,
    };
    let report = match run_plan(&options) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(e.exit_status());
        }
    };
    let (start, goal) = (args.start, args.goal);
    let path = match &report.outcome {
        Ok(path) => path,
        Err(reason) => {
            print_out(&format!(
                "no path from ({}, {}) to ({}, {}): {reason} (planned in {:.1} us)\n",
                start[0], start[1], goal[0], goal[1], report.plan_micros
            ));
            return ExitCode::from(3);
        }
    };
    let header = format!(
        "botlab plan --map {} --start {},{} --goal {},{} --robot-radius {}: {} waypoints, {:.3} m",
        args.map.display(),
        start[0],
        start[1],
        goal[0],
        goal[1],
        args.robot_radius,
        path.waypoints.len(),
        path.length_m()
    );
    let mut text = format!(
        "path of {} waypoints, {:.3} m (grid path {} cells, {} expanded); planned in {:.1} us, map prepared in {:.1} us\n",
        path.waypoints.len(),
        path.length_m(),
        path.grid_cells,
        path.expanded,
        report.plan_micros,
        report.prepare_micros
    );
    for [x, y, theta] in path.poses() {
        text.push_str(&format!("{x:.4} {y:.4} {theta:.4}\n"));
    }
    if let (Some(out), Some(file)) = (&args.out, report.waypoint_file(&header)) {
        if let Err(e) = botlab::app::write_new_file("--out", out, &file, args.force) {
            eprintln!("error: {e}");
            return ExitCode::from(e.exit_status());
        }
        text.push_str(&format!("wrote {}\n", out.display()));
    }
    print_out(&text)
}

fn astar_test(args: AstarTestArgs) -> ExitCode {
    use botlab::app::plan_cmd::{AstarTestOptions, astar_json, astar_table, run_astar_test};
    let options = AstarTestOptions {
        map: args.map.clone(),
        poses: args.poses,
        robot_radius_m: args.robot_radius,
        repeats: args.repeats,
        config_dir: args.config,
    };
    let results = match run_astar_test(&options) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(e.exit_status());
        }
    };
    let text = if args.json {
        astar_json(&results)
    } else {
        astar_table(&args.map.display().to_string(), &results)
    };
    match print_out(&text) {
        code if code != ExitCode::SUCCESS => code,
        _ if results.iter().all(|r| r.correct()) => ExitCode::SUCCESS,
        _ => ExitCode::from(3),
    }
}

fn bench(args: BenchArgs) -> ExitCode {
    // The embedded slam.ron: the settings a run without --config uses.
    let slam = match botlab::config::ConfigSet::load(None) {
        Ok(configs) => configs.slam,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(1);
        }
    };
    let options = botlab::app::bench::BenchOptions {
        map: args.map,
        particles: args.particles,
        threads: args.threads,
        slam,
    };
    let report = match botlab::app::bench::run_bench(&options) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(e.exit_status());
        }
    };
    let text = if args.json {
        match serde_json::to_string_pretty(&report) {
            Ok(json) => json + "\n",
            Err(e) => {
                eprintln!("error: bench report: {e}");
                return ExitCode::FAILURE;
            }
        }
    } else {
        report.table()
    };
    // A reader that stops early (`| head`) is not an error worth a panic.
    use std::io::Write as _;
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: bench: cannot write the report: {e}");
            ExitCode::FAILURE
        }
    }
}

fn sim(args: SimArgs, stop: &dyn Fn() -> bool) -> ExitCode {
    let options = SimOptions {
        world: args.world,
        start: args.start,
        mission: args.plan.mission,
        waypoints: args.plan.waypoints,
        goal: args.plan.goal,
        estimator: args.plan.estimator,
        seed: args.seed,
        max_sim_time_s: args.max_sim_time,
        realtime: args.realtime,
        config_dir: args.config,
        out_dir: args.out,
        force: args.force,
        map: args.map,
        init: args.plan.init.into(),
        kidnap: args.kidnap,
        recording: args.record.flags(),
    };
    let mut progress = |line: &str| tracing::info!("{line}");
    report(run_sim(&options, stop, &mut progress))
}

fn run(args: RunArgs, stop: &dyn Fn() -> bool) -> ExitCode {
    let options = RobotOptions {
        mbot_port: args.mbot_port,
        board: args.board,
        lidar_port: args.lidar_port,
        forklift_port: args.forklift_port,
        mission: args.plan.mission,
        waypoints: args.plan.waypoints,
        goal: args.plan.goal,
        estimator: args.plan.estimator,
        map: args.map,
        max_time_s: args.max_time,
        config_dir: args.config,
        out_dir: args.out,
        force: args.force,
        init: args.plan.init.into(),
        connect_timeout: CONNECT_TIMEOUT,
        lidar_spin_up: Duration::from_secs(1),
        recording: args.record.flags(),
    };
    let mut progress = |line: &str| tracing::info!("{line}");
    report(run_robot(&options, stop, &mut progress))
}

fn replay(args: ReplayArgs, stop: &dyn Fn() -> bool) -> ExitCode {
    let options = ReplayOptions {
        file: args.file,
        estimator: args.estimator,
        map: args.map,
        config_dir: args.config,
        out_dir: args.out,
        force: args.force,
        recording: args.record.flags(),
        topics: botlab::replay::bag::BagTopics {
            scan: args.scan_topic,
            odom: args.odom_topic,
        },
    };
    let mut progress = |line: &str| tracing::info!("{line}");
    report(run_replay(&options, stop, &mut progress))
}

fn render(args: RenderArgs) -> ExitCode {
    use botlab::app::render::{RenderOptions, run_render};
    let options = RenderOptions {
        file: args.file,
        out_dir: args.out,
        force: args.force,
    };
    match run_render(&options) {
        Ok(report) => {
            for line in &report.left_out {
                eprintln!("render: {line}");
            }
            print_out(&format!(
                "render: {} files in {}\n",
                report.written.len(),
                report.out_dir.display()
            ))
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn report(result: Result<(RunSummary, PathBuf), RunError>) -> ExitCode {
    match result {
        Ok((summary, out_dir)) => {
            println!(
                "mission {:?}: {:?} after {:.1} s simulated ({:.2} s wall, {:.0}x real time, {} ticks)",
                summary.mission,
                summary.outcome,
                summary.sim_time_s,
                summary.wall_time_s,
                summary.realtime_factor,
                summary.ticks
            );
            if let Some(e) = &summary.final_errors {
                println!(
                    "  driven {:.2} m, {} collisions; final estimate {:.3} m from truth, truth {:.3} m from start",
                    summary.distance_driven_m,
                    summary.collisions.unwrap_or(0),
                    e.estimate_vs_truth_m,
                    e.truth_vs_start_m
                );
            }
            println!(
                "  outputs: {}/summary.json, {}/trajectory.csv",
                out_dir.display(),
                out_dir.display()
            );
            // The simulator's truth overrules a robot that believes it succeeded.
            let truth_failed = summary.truth_check.as_ref().filter(|t| !t.passed);
            if let Some(check) = truth_failed {
                tracing::error!("truth check failed: {}", check.reason);
            }
            match (&summary.outcome, truth_failed) {
                (Outcome::Succeeded, None) => ExitCode::SUCCESS,
                _ => ExitCode::from(3),
            }
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_status())
        }
    }
}

fn config_init(dir: &Path, force: bool) -> ExitCode {
    match botlab::config::ConfigSet::write_defaults(dir, force) {
        Ok(()) => {
            println!("wrote the default config files into {}", dir.display());
            ExitCode::SUCCESS
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            eprintln!("error: config init: {e}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("error: config init {}: {e}", dir.display());
            ExitCode::FAILURE
        }
    }
}

fn monitor(
    port: &str,
    max_time: Option<f64>,
    board: BoardChoice,
    console: Option<&str>,
    stop: &dyn Fn() -> bool,
) -> ExitCode {
    use botlab::hardware::mbot_link::{MbotLink, MbotLinkConfig};
    use botlab::hardware::port::serial_opener;
    let banner = match console.map(botlab::hardware::console::BannerReader::open) {
        Some(Ok(reader)) => Some(reader),
        Some(Err(e)) => {
            eprintln!("error: --console: {e}");
            return ExitCode::FAILURE;
        }
        None => None,
    };
    let link = MbotLink::spawn(
        serial_opener(port.to_string(), 115_200),
        MbotLinkConfig {
            board,
            ..MbotLinkConfig::default()
        },
    );
    let handle = link.handle();
    let started = Instant::now();
    let mut ever_open = false;
    let mut printed_generation = None;
    let mut printed_banner = false;
    println!("monitoring {port} (Ctrl-C to stop); the motors are held at zero");
    while !stop() && max_time.is_none_or(|t| started.elapsed().as_secs_f64() < t) {
        std::thread::sleep(Duration::from_millis(200));
        let s = handle.status();
        if let Some(b) = banner.as_ref().and_then(|b| b.banner())
            && !printed_banner
        {
            println!("console banner: {b}");
            printed_banner = true;
        }
        if let Some(why) = &s.board_error {
            link.shutdown();
            eprintln!("error: --port {port}: {why}");
            return ExitCode::FAILURE;
        }
        if s.generation != printed_generation {
            if let Some(g) = s.generation {
                println!("board firmware: {g}");
            }
            printed_generation = s.generation;
        }
        ever_open |= s.connected || s.frames_seen();
        let cause = s.last_error.as_deref().unwrap_or("no frames yet");
        // A port that never opens will not start to: give up as `run` does.
        if !ever_open && started.elapsed() >= CONNECT_TIMEOUT {
            link.shutdown();
            eprintln!(
                "error: --port {port}: cannot open the port within {:.0} s: {cause}",
                CONNECT_TIMEOUT.as_secs_f64()
            );
            return ExitCode::FAILURE;
        }
        let enc = s
            .encoders
            .map(|(e, _)| {
                format!(
                    "enc L {:>8} R {:>8} (d {:>4} {:>4})",
                    e.left_ticks, e.right_ticks, e.left_delta, e.right_delta
                )
            })
            .unwrap_or_else(|| "enc -".into());
        let imu = s
            .imu
            .map(|(i, _)| format!("gyro z {:+8.2} deg/s", i.gyro_z_rad_s.to_degrees()))
            .unwrap_or_else(|| "gyro -".into());
        let odo = s
            .odometry
            .map(|o| format!("odo ({:+.3}, {:+.3}, {:+.3})", o.x_m, o.y_m, o.theta_rad))
            .unwrap_or_else(|| "odo -".into());
        let d = s.decoder;
        // While the link is down, the line says why, so the cause does not scroll away.
        let down_cause = if s.connected {
            String::new()
        } else {
            format!(" | {cause}")
        };
        println!(
            "{} | {enc} | {imu} | {odo} | frames {} errors: len {} chk {} size {} topic {} timeout {}{down_cause}",
            if s.connected { "up  " } else { "DOWN" },
            d.frames_ok,
            d.length_checksum_errors,
            d.message_checksum_errors,
            d.wrong_length,
            d.unknown_topic,
            d.partial_timeouts
        );
    }
    let status = handle.status();
    link.shutdown();
    if status.frames_seen() {
        ExitCode::SUCCESS
    } else {
        let cause = status.last_error.as_deref().unwrap_or("no frames");
        eprintln!("error: --port {port}: no frames from the MBot ({cause})");
        ExitCode::FAILURE
    }
}

fn calibrate_encoders(args: EncoderCalibrateArgs, stop: &dyn Fn() -> bool) -> ExitCode {
    use botlab::app::write_new_file;
    use botlab::calibration::measure_encoders;
    use botlab::config::ConfigSet;
    use botlab::hardware::board::robot_ron_with_encoders;
    if let Some(out) = &args.out
        && out.exists()
        && !args.force
    {
        eprintln!(
            "error: --out: {} exists; pass --force to overwrite it",
            out.display()
        );
        return ExitCode::from(2);
    }
    if !(args.turns.is_finite() && args.turns > 0.0) {
        eprintln!(
            "error: --turns must be a positive number, got {}",
            args.turns
        );
        return ExitCode::from(2);
    }
    let configs = match ConfigSet::load(args.config.as_deref()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let port = &args.port;
    let mut rig = match botlab::hardware::rig::LinkRig::connect(port, args.board, &configs, stop) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: --port {port}: {e}");
            return ExitCode::FAILURE;
        }
    };
    let board = rig.board();
    println!("{board} board on {port}; the motors are held at zero: lift the robot");
    let stdin = std::io::stdin();
    let result = measure_encoders(
        &mut rig,
        args.turns,
        &mut stdin.lock(),
        &mut std::io::stdout(),
    );
    rig.shutdown();
    let spec = match result {
        Ok((spec, _)) => spec,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let configured = board.encoder(&configs.robot.encoders);
    println!(
        "measured: {:.1} counts per wheel turn, left polarity {:+}, right polarity {:+} (robot.ron {board}: {:.1}, {:+}, {:+})",
        spec.counts_per_revolution,
        spec.left_polarity,
        spec.right_polarity,
        configured.counts_per_revolution,
        configured.left_polarity,
        configured.right_polarity
    );
    let how = format!("botlab calibrate encoders --port {port}");
    match &args.out {
        Some(out) => {
            let text = robot_ron_with_encoders(&configs.robot, board, spec, &how);
            match write_new_file("--out", out, &text, args.force) {
                Ok(()) => {
                    println!("wrote {}", out.display());
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::from(e.exit_status())
                }
            }
        }
        None => {
            println!("not written (pass --out FILE to write robot.ron)");
            ExitCode::SUCCESS
        }
    }
}

fn calibrate(args: CalibrateArgs, stop: &dyn Fn() -> bool) -> ExitCode {
    use botlab::app::{motor_fit_vs_truth, write_new_file};
    use botlab::calibration::{calibrate_board, calibrate_sim, calibration_ron};
    use botlab::config::ConfigSet;
    if let Some(CalibrateWhat::Encoders(encoder_args)) = args.what {
        return calibrate_encoders(encoder_args, stop);
    }
    // Refuse an existing file before driving anything.
    if let Some(out) = &args.out
        && out.exists()
        && !args.force
    {
        eprintln!(
            "error: --out: {} exists; pass --force to overwrite it",
            out.display()
        );
        return ExitCode::from(2);
    }
    let configs = match ConfigSet::load(args.config.as_deref()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let (result, how) = if args.target.sim {
        (
            calibrate_sim(&configs, args.seed),
            format!("botlab calibrate --sim --seed {}", args.seed),
        )
    } else {
        let port = args.target.port.unwrap_or_default();
        let board = args.board;
        let mut rig = match botlab::hardware::rig::LinkRig::connect(&port, board, &configs, stop) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("error: --port {port}: {e}");
                return ExitCode::FAILURE;
            }
        };
        println!(
            "calibrating on {port}: the robot drives straight forward and back, up to 0.65 m from where it stands; keep 1 m clear ahead and behind"
        );
        let result = calibrate_board(&mut rig, &configs.robot, &configs.calibration, 1.0, 1.5);
        rig.shutdown();
        (result, format!("botlab calibrate --port {port}"))
    };
    let (calibration, reports) = match result {
        Ok(fit) => fit,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    for r in &reports {
        println!(
            "{:<13} slope {:.5} intercept {:+.5}  rms residual {:.5} ({} points)",
            r.name, r.fit.slope, r.fit.intercept, r.rms_residual, r.points
        );
    }
    if args.target.sim {
        println!("against the simulator's motor model (sim.ron):");
        for c in motor_fit_vs_truth(&calibration, &configs.sim) {
            println!(
                "{:<13} slope {:.5} (true {:.5}, error {:.2} %)  intercept {:+.5} (true {:+.5}, error {:.2} %)",
                c.name,
                c.fitted.slope,
                c.truth.slope,
                100.0 * c.slope_relative_error(),
                c.fitted.intercept,
                c.truth.intercept,
                100.0 * c.intercept_relative_error()
            );
        }
    }
    let text = calibration_ron(&calibration, &how, &reports);
    match &args.out {
        Some(out) => match write_new_file("--out", out, &text, args.force) {
            Ok(()) => {
                println!("wrote {}", out.display());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(e.exit_status())
            }
        },
        None => {
            println!("not written (pass --out FILE to write the calibration)");
            ExitCode::SUCCESS
        }
    }
}
