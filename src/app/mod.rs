//! Assembling and running a whole robot. One [`AppBuilder`] puts the core stack and a
//! platform plugin (the simulator, the hardware or a recording's replay) into one
//! world, for every command (`crate::commands`), the tests and the benches.
//!
//! * [`run_loop`]: stepping until the mission ends ([`run_until_done`]).
//! * [`outputs`]: the output folder, `trajectory.csv`, `summary.json` and the config copy.
//! * [`run_recording`]: a run's `run.mcap` and live view, with its labels.
//! * [`pictures`]: `map.png` and `plots/`.
//! * [`progress`]: the progress bar of long runs (on a terminal only).

pub mod outputs;
pub mod pictures;
pub mod progress;
pub mod run_loop;
pub mod run_recording;
mod time_text;

pub use outputs::*;
pub use run_loop::run_until_done;
pub use time_text::{folder_time, utc_rfc3339};

use crate::components::FilterInit;
use crate::config::{ConfigError, ConfigSet};
use crate::geometry::Pose2;
use crate::hardware::{HardwareLinks, HardwarePlugin};
use crate::map::{GridGeometry, MapError, OccupancyGrid};
use crate::recording::Recorder;
use crate::replay::{ReplayFeed, ReplayPlugin};
use crate::resources::{Clock, RunSeed};
use crate::schedule::RobotApp;
use crate::sim::SimPlugin;
use crate::systems::estimators::slam::slam_map_geometry;
use crate::systems::recording::RecordingPlugin;
use crate::systems::{
    CorePlugin, EstimatorKind, EstimatorSetup, Mission, TrajectoryRecorder, spawn_robot,
};
use crate::waypoints::WaypointError;
use thiserror::Error;

/// Why a run could not start or finish.
#[derive(Debug, Error)]
pub enum RunError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Bad map.
    #[error(transparent)]
    Map(#[from] MapError),
    /// Bad waypoint file.
    #[error(transparent)]
    Waypoints(#[from] WaypointError),
    /// A command-line option has a value that cannot work (exit status 2).
    #[error("{option}: {message}")]
    Argument {
        /// The option, e.g. `--start`.
        option: &'static str,
        /// What is wrong with its value.
        message: String,
    },
    /// An output could not be written.
    #[error("{what}: {message}")]
    Output {
        /// The option and folder (`--out DIR`) or the file.
        what: String,
        /// What went wrong.
        message: String,
    },
    /// The robot did not answer or its link failed.
    #[error("{0}")]
    Device(String),
    /// A recording cannot be replayed.
    #[error(transparent)]
    Replay(#[from] crate::replay::ReplayError),
}

impl From<crate::worlds::WorldLoadError> for RunError {
    fn from(e: crate::worlds::WorldLoadError) -> Self {
        match e {
            crate::worlds::WorldLoadError::Map(e) => Self::Map(e),
            crate::worlds::WorldLoadError::File(e) => Self::Config(e),
        }
    }
}

impl RunError {
    /// A bad value of `option`.
    pub fn argument(option: &'static str, message: impl Into<String>) -> Self {
        Self::Argument {
            option,
            message: message.into(),
        }
    }

    /// The process exit status for this error: 2 when the command line must change, 1 for
    /// everything else (bad files, devices, outputs).
    pub fn exit_status(&self) -> u8 {
        match self {
            Self::Argument { .. } => 2,
            _ => 1,
        }
    }
}

/// What supplies Sense and Actuate.
pub enum Platform {
    /// The simulated MBot in `world`; it gets the simulator's model (`sim.ron`) from the
    /// builder's config set.
    Sim {
        /// The world grid.
        world: OccupancyGrid,
        /// The world's tags, crates and goal zone.
        objects: crate::worlds::WorldObjects,
    },
    /// The real MBot through its device links.
    Hardware(HardwareLinks),
    /// A recording's sensor inputs (`botlab replay`); SLAM's map takes `slam_geometry`, the
    /// geometry the recorded run's map had.
    Replay {
        /// The recorded ticks.
        feed: ReplayFeed,
        /// The recorded run's SLAM map geometry.
        slam_geometry: GridGeometry,
    },
}

/// The core stack's parts: estimator, mission and the trajectory output.
pub struct CoreStack {
    /// Estimator that publishes the pose.
    pub estimator: EstimatorKind,
    /// The mission to drive.
    pub mission: Mission,
    /// Where `trajectory.csv` goes.
    pub recorder: TrajectoryRecorder,
    /// The robot's known map (`mcl`), never the simulator's world object.
    pub known_map: Option<OccupancyGrid>,
    /// How a particle filter starts.
    pub init: FilterInit,
    /// The collision guard is switched off (`--no-guard`).
    pub guard_off: bool,
}

/// Assembles one robot app: configs, clock and RNG, the robot entity, optionally the core
/// stack, and one platform plugin.
pub struct AppBuilder<'a> {
    configs: &'a ConfigSet,
    seed: u64,
    start: Pose2,
    core: Option<CoreStack>,
}

impl<'a> AppBuilder<'a> {
    /// A robot configured by `configs`, randomness seeded by `seed`, starting at the origin
    /// with no core stack (only the platform: what calibration and board tests need).
    pub fn new(configs: &'a ConfigSet, seed: u64) -> Self {
        Self {
            configs,
            seed,
            start: Pose2::default(),
            core: None,
        }
    }

    /// The start pose: the true pose in simulation and the estimator's initial pose.
    pub fn start(mut self, start: Pose2) -> Self {
        self.start = start;
        self
    }

    /// Add the core stack (estimation, mission, control, recording).
    pub fn core(mut self, core: CoreStack) -> Self {
        self.core = Some(core);
        self
    }

    /// The assembled app on `platform`, ready to step.
    pub fn build(self, platform: Platform) -> RobotApp {
        let configs = self.configs;
        let mut app = RobotApp::new();
        app.world
            .insert_resource(Clock::new(configs.robot.control_period_s()));
        app.world.insert_resource(RunSeed(self.seed));
        app.world.insert_resource(configs.robot.clone());
        app.world.insert_resource(configs.control.clone());
        app.world.insert_resource(configs.calibration.clone());
        app.world.insert_resource(configs.slam.clone());
        app.world.insert_resource(configs.planner.clone());
        app.world.insert_resource(configs.camera.clone());
        // SLAM's map takes the world's geometry in simulation (so maps and the truth compare
        // cell for cell), `slam.ron`'s around the start on the robot.
        let slam_geometry = match &platform {
            Platform::Sim { world, .. } => *world.geometry(),
            Platform::Hardware(_) => slam_map_geometry(&configs.slam, &self.start),
            Platform::Replay { slam_geometry, .. } => *slam_geometry,
        };
        let robot = spawn_robot(&mut app.world, self.start);
        if let Some(core) = self.core {
            app.world.insert_resource(core.recorder);
            app.world.insert_resource(core.mission);
            // One place switches the guard off and says so, for sim, run and their replays.
            if core.guard_off {
                tracing::warn!(
                    "--no-guard: the collision guard is off; nothing stops the robot from \
                     driving into what its lidar sees"
                );
                app.world.insert_resource(crate::systems::guard::GuardOff);
            }
            app.add_plugin(&CorePlugin {
                estimator: core.estimator,
                setup: EstimatorSetup {
                    robot,
                    known_map: core.known_map.as_ref(),
                    map_geometry: slam_geometry,
                    init: core.init,
                },
            });
        }
        match platform {
            Platform::Sim { world, objects } => {
                // The simulator's model is truth about the simulated robot: only simulated
                // worlds get it.
                app.world.insert_resource(configs.sim.clone());
                app.add_plugin(&SimPlugin {
                    world,
                    objects,
                    start: self.start,
                });
            }
            Platform::Hardware(links) => {
                app.add_plugin(&HardwarePlugin { links });
            }
            Platform::Replay { feed, .. } => {
                app.world.insert_resource(feed);
                app.add_plugin(&ReplayPlugin);
            }
        }
        app
    }
}

/// Record `app`'s channels into `recorder` (its file and/or live view) from the next tick on.
pub fn attach_recorder(app: &mut RobotApp, recorder: Recorder) {
    app.world.insert_resource(recorder);
    app.add_plugin(&RecordingPlugin);
}

/// Close the app's recorder, if it has one: the final map, particles and path are written
/// (past the rate limits), then the MCAP file gets its summary and index.
pub fn close_recorder(app: &mut RobotApp) -> Result<(), RunError> {
    crate::systems::recording::record_final_state(&mut app.world);
    match app.world.remove_resource::<Recorder>() {
        Some(recorder) => recorder.close().map_err(|e| RunError::Output {
            what: "--out".into(),
            message: e.to_string(),
        }),
        None => Ok(()),
    }
}
