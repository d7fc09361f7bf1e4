//! `botlab calibrate`: the motion calibration (wheel-speed lines of each motor, fitted on the
//! real board or the simulated motors), and `calibrate encoders`: counts per wheel turn and
//! each wheel's sign, measured by turning the wheels by hand; `calibrate camera` is
//! [`super::calibrate_camera`].

use crate::hardware::board::BoardChoice;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args, Clone, Debug)]
#[group(id = "target", required = true, multiple = false)]
pub struct CalibrateTarget {
    /// Serial port of the real control board.
    #[arg(long, group = "target")]
    pub port: Option<String>,
    /// Calibrate the simulated robot.
    #[arg(long, group = "target")]
    pub sim: bool,
}

#[derive(clap::Args, Clone, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct CalibrateArgs {
    #[command(subcommand)]
    pub what: Option<CalibrateWhat>,
    #[command(flatten)]
    pub target: CalibrateTarget,
    /// Control-board firmware generation for `--port`: w23, current, or auto (detect).
    #[arg(long, default_value = "auto")]
    pub board: BoardChoice,
    /// Write the calibration RON to FILE (default: only print the fit).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overwrite an existing `--out` file.
    #[arg(long)]
    pub force: bool,
    /// Config folder to start from (robot geometry, present calibration).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of the simulator's noise for `--sim`.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

#[derive(clap::Subcommand, Clone, Debug)]
pub enum CalibrateWhat {
    /// Measure encoder counts per wheel turn and each wheel's sign by turning the wheels by
    /// hand (lift the robot first).
    Encoders(EncoderCalibrateArgs),
    /// The camera's intrinsics and distortion from frames of a printed tag grid (AprilGrid),
    /// with the reprojection error.
    Camera(super::calibrate_camera::CameraCalibrateArgs),
}

#[derive(clap::Args, Clone, Debug)]
pub struct EncoderCalibrateArgs {
    /// Serial port of the control board.
    #[arg(long)]
    pub port: String,
    /// Control-board firmware generation: w23, current, or auto (detect).
    #[arg(long, default_value = "auto")]
    pub board: BoardChoice,
    /// Wheel turns asked for per wheel (more turns, finer result).
    #[arg(long, default_value_t = 3.0, allow_negative_numbers = true)]
    pub turns: f64,
    /// Write robot.ron with the measured section to FILE.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overwrite an existing `--out` file.
    #[arg(long)]
    pub force: bool,
    /// Config folder to start from.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

fn calibrate_encoders(args: &EncoderCalibrateArgs, stop: &dyn Fn() -> bool) -> ExitCode {
    use crate::calibration::measure_encoders;
    use crate::config::ConfigSet;
    use crate::hardware::board::robot_ron_with_encoders;
    if let Err(code) = super::refuse_existing_out(args.out.as_deref(), args.force) {
        return code;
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
    let mut rig = match crate::hardware::rig::LinkRig::connect(port, args.board, &configs, stop) {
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
    write_out(args.out.as_deref(), args.force, "robot.ron", || {
        robot_ron_with_encoders(&configs.robot, board, spec, &how)
    })
}

/// Write the text `make` gives to `--out` (saying so), or say that nothing was written and
/// how to write `what`.
pub(super) fn write_out(
    out: Option<&std::path::Path>,
    force: bool,
    what: &str,
    make: impl FnOnce() -> String,
) -> ExitCode {
    let Some(out) = out else {
        println!("not written (pass --out FILE to write {what})");
        return ExitCode::SUCCESS;
    };
    match crate::app::write_new_file("--out", out, &make(), force) {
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

/// `botlab calibrate`: fit the motion calibration (or, with `encoders`, measure the encoders).
pub fn main(args: &CalibrateArgs, stop: &dyn Fn() -> bool) -> ExitCode {
    use crate::app::motor_fit_vs_truth;
    use crate::calibration::{calibrate_board, calibrate_sim, calibration_ron};
    use crate::config::ConfigSet;
    match &args.what {
        Some(CalibrateWhat::Encoders(encoder_args)) => {
            return calibrate_encoders(encoder_args, stop);
        }
        Some(CalibrateWhat::Camera(camera_args)) => {
            return super::calibrate_camera::main(camera_args);
        }
        None => {}
    }
    // Refuse an existing file before driving anything.
    if let Err(code) = super::refuse_existing_out(args.out.as_deref(), args.force) {
        return code;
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
        let port = args.target.port.clone().unwrap_or_default();
        let board = args.board;
        let mut rig = match crate::hardware::rig::LinkRig::connect(&port, board, &configs, stop) {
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
    write_out(args.out.as_deref(), args.force, "the calibration", || {
        calibration_ron(&calibration, &how, &reports)
    })
}
