//! The command line: one module per subcommand, each owning its arguments (clap derives
//! them directly into the options the command runs with) and its `main`. The flag groups that
//! several commands share are declared once in [`args`] and flattened into each.
//!
//! | command | module |
//! |---|---|
//! | `sim` | [`sim`] |
//! | `run` | [`run`] |
//! | `replay` | [`replay`] (a ROS 2 bag: [`replay::bag`]) |
//! | `render` | [`render`] |
//! | `bench` | [`bench`] |
//! | `plan` | [`plan`] |
//! | `astar-test` | [`astar_test`] |
//! | `calibrate`, `calibrate encoders` | [`calibrate`] |
//! | `calibrate camera` | [`calibrate_camera`] |
//! | `mbot monitor` | [`monitor`] |
//! | `config init` | [`config`] |
//! | `teleop sim`, `teleop run` | [`teleop`] |
//! | `forklift raise\|lower\|status` | [`forklift`] |
//! | `world maze\|rooms` | [`world`] |
//! | `eval` | [`eval`] |

pub mod args;
pub mod astar_test;
pub mod bench;
pub mod calibrate;
pub mod calibrate_camera;
pub mod config;
pub mod eval;
pub mod forklift;
pub mod monitor;
pub mod plan;
pub mod render;
pub mod replay;
pub mod run;
pub mod sim;
pub mod teleop;
pub mod world;

use crate::app::{Outcome, RunError, RunSummary};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// `botlab`'s command line.
#[derive(Parser, Debug)]
#[command(
    name = "botlab",
    version,
    about = "Autonomy stack for the MBot: simulated or real"
)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run a mission on the simulated MBot.
    Sim(sim::SimOptions),
    /// Run a mission on the real MBot, headless.
    Run(run::RobotOptions),
    /// Run the core again on a recording's sensor inputs (`run.mcap`), or SLAM on a ROS 2 bag.
    Replay(replay::ReplayOptions),
    /// Draw a recording's `map.png` and `plots/` afterwards.
    Render(render::RenderOptions),
    /// Talk to the MBot control board directly.
    #[command(subcommand)]
    Mbot(monitor::MbotCommand),
    /// Fit the motion calibration and write it as RON.
    Calibrate(calibrate::CalibrateArgs),
    /// Configuration files.
    #[command(subcommand)]
    Config(config::ConfigCommand),
    /// Time the filter stages and the mapper on this machine against the lidar rate.
    Bench(bench::BenchOptions),
    /// Plan a path with A* on a map file.
    Plan(plan::PlanOptions),
    /// Run the BotLab A* test suite: every case of a poses file on a map.
    AstarTest(astar_test::AstarTestOptions),
    /// Drive the simulated or the real MBot with the keyboard, mapping with SLAM as it goes.
    #[command(subcommand)]
    Teleop(teleop::TeleopCommand),
    /// Raise or lower the forklift, or read where it is (its XL-320 servo).
    Forklift(forklift::ForkliftOptions),
    /// Generate a world (map, start pose, tour) from a seed.
    #[command(subcommand)]
    World(world::WorldCommand),
    /// Run an evaluation campaign: world kinds x seeds x tasks, on every core.
    Eval(eval::EvalOptions),
}

impl Cli {
    /// Run the chosen command; `stop` says when Ctrl-C (or SIGTERM, SIGHUP) arrived.
    pub fn run(&self, stop: &dyn Fn() -> bool) -> ExitCode {
        match &self.command {
            Command::Sim(options) => sim::main(options, stop),
            Command::Run(options) => run::main(options, stop),
            Command::Replay(options) => replay::main(options, stop),
            Command::Render(options) => render::main(options),
            Command::Mbot(monitor::MbotCommand::Monitor(options)) => monitor::main(options, stop),
            Command::Calibrate(options) => calibrate::main(options, stop),
            Command::Config(command) => config::main(command),
            Command::Bench(options) => bench::main(options),
            Command::Plan(options) => plan::main(options),
            Command::AstarTest(options) => astar_test::main(options),
            Command::Teleop(command) => teleop::main(command, stop),
            Command::Forklift(options) => forklift::main(options, stop),
            Command::World(command) => world::main(command),
            Command::Eval(options) => eval::main(options, stop),
        }
    }
}

/// Writes `text` to stdout; a reader that stops early (`| head`) is not an error.
pub fn print_out(text: &str) -> ExitCode {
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

/// Refuse an existing `--out` file before any work (exit 2) unless `--force`; the
/// commands that write one file (`plan`, `calibrate`) check this before they drive or plan.
fn refuse_existing_out(out: Option<&Path>, force: bool) -> Result<(), ExitCode> {
    match out {
        Some(out) if out.exists() && !force => {
            eprintln!(
                "error: --out: {} exists; pass --force to overwrite it",
                out.display()
            );
            Err(ExitCode::from(2))
        }
        _ => Ok(()),
    }
}

/// A config folder that cannot be watched for edits.
fn watch_error(dir: &Path, e: impl std::fmt::Display) -> RunError {
    RunError::Output {
        what: format!("--config {}", dir.display()),
        message: format!("cannot watch for edits: {e}"),
    }
}

/// The summary of a `sim`, `run` or `replay` on stdout, and its exit status: 0 when the
/// mission succeeded (and, in simulation, the truth agrees), 3 when it did not, the error's
/// status when it could not run.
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
            if summary.outcome == Outcome::TimedOut {
                // Name the option that sets the limit, so a run cut short is easy to redo.
                let option = match summary.command {
                    "run" => "--max-time",
                    _ => "--max-sim-time",
                };
                println!(
                    "  stopped at the time limit ({:.1} s); {option} SECONDS sets another",
                    summary.sim_time_s
                );
            }
            if let (Some(e), Some(end)) = (
                &summary.final_errors,
                crate::app::outputs::truth_end_words(&summary),
            ) {
                println!(
                    "  driven {:.2} m, {} collisions; final estimate {:.3} m from truth, {end}",
                    summary.distance_driven_m,
                    summary.collisions.unwrap_or(0),
                    e.estimate_vs_truth_m,
                );
            }
            println!("  outputs: {}", crate::app::outputs::outputs_line(&out_dir));
            // The simulator's truth overrules a robot that believes it succeeded.
            let truth_failed = summary.truth_check.as_ref().filter(|t| !t.passed);
            if let Some(check) = truth_failed {
                tracing::error!(target: "botlab", "truth check failed: {}", check.reason);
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
