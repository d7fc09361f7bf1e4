//! `botlab`: the MBot autonomy stack's command line.

use botlab::geometry::Pose2;
use botlab::runner::{Outcome, SimOptions, run_sim};
use botlab::systems::{EstimatorKind, MissionKind};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

#[derive(Parser)]
#[command(
    name = "botlab",
    version,
    about = "Autonomy stack for the MBot: simulated or real"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a mission on the simulated MBot.
    Sim(SimArgs),
    /// Configuration files.
    #[command(subcommand)]
    Config(ConfigCommand),
}

#[derive(Subcommand)]
enum ConfigCommand {
    /// Write the embedded default config files into DIR (to edit and pass as --config DIR).
    Init {
        /// Target folder.
        dir: PathBuf,
    },
}

#[derive(clap::Args)]
struct SimArgs {
    /// World map (.map or ROS .yaml); default: the embedded rooms world.
    #[arg(long)]
    world: Option<PathBuf>,
    /// Start pose X,Y,THETA in metres and radians.
    #[arg(long, value_parser = parse_pose, default_value = "0,0,0", allow_hyphen_values = true)]
    start: Pose2,
    /// Mission to run.
    #[arg(long, value_enum, default_value = "square")]
    mission: MissionKind,
    /// Waypoint file for `--mission path`.
    #[arg(long)]
    waypoints: Option<PathBuf>,
    /// Estimator that publishes the pose.
    #[arg(long, value_enum, default_value = "odometry")]
    estimator: EstimatorKind,
    /// Seed of the random number generator.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Stop after this much simulated time, seconds.
    #[arg(long, default_value_t = 120.0)]
    max_sim_time: f64,
    /// Pace the simulation to the wall clock (config edits are hot-reloaded).
    #[arg(long)]
    realtime: bool,
    /// Config folder; files missing there use the embedded defaults.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output folder; default: a new folder under ./botlab-out/.
    #[arg(long)]
    out: Option<PathBuf>,
}

fn parse_pose(text: &str) -> Result<Pose2, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [x, y, theta] = parts.as_slice() else {
        return Err(format!("expected X,Y,THETA (three numbers), got `{text}`"));
    };
    let number = |s: &str, name: &str| {
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{name} `{s}` is not a finite number"))
    };
    Ok(Pose2::new(
        number(x, "X")?,
        number(y, "Y")?,
        number(theta, "THETA")?,
    ))
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Sim(args) => sim(args),
        Command::Config(ConfigCommand::Init { dir }) => {
            match botlab::config::ConfigSet::write_defaults(&dir) {
                Ok(()) => {
                    println!("wrote the default config files into {}", dir.display());
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {}: {e}", dir.display());
                    ExitCode::FAILURE
                }
            }
        }
    }
}

fn sim(args: SimArgs) -> ExitCode {
    let options = SimOptions {
        world: args.world,
        start: args.start,
        mission: args.mission,
        waypoints: args.waypoints,
        estimator: args.estimator,
        seed: args.seed,
        max_sim_time_s: args.max_sim_time,
        realtime: args.realtime,
        config_dir: args.config,
        out_dir: args.out,
    };
    let interrupted = Arc::new(AtomicBool::new(false));
    let flag = interrupted.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)) {
        tracing::warn!("cannot install the Ctrl-C handler: {e}");
    }
    let stop = move || interrupted.load(Ordering::SeqCst);
    let mut progress = |line: &str| eprintln!("{line}");
    match run_sim(&options, &stop, &mut progress) {
        Ok((summary, out_dir)) => {
            let e = &summary.final_errors;
            println!(
                "mission {:?}: {:?} after {:.1} s simulated ({:.2} s wall, {:.0}x real time, {} ticks)",
                summary.mission,
                summary.outcome,
                summary.sim_time_s,
                summary.wall_time_s,
                summary.realtime_factor,
                summary.ticks
            );
            println!(
                "  driven {:.2} m, {} collisions; final estimate {:.3} m from truth, truth {:.3} m from start",
                summary.distance_driven_m,
                summary.collisions,
                e.estimate_vs_truth_m,
                e.truth_vs_start_m
            );
            println!(
                "  outputs: {}/summary.json, {}/trajectory.csv",
                out_dir.display(),
                out_dir.display()
            );
            match summary.outcome {
                Outcome::Succeeded => ExitCode::SUCCESS,
                _ => ExitCode::from(3),
            }
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
