//! Estimate stage: the chosen estimator publishes `EstimatedPose`.
//!
//! Every estimator is a plugin ([`EstimatorPlugin`]): it owns its set-up (the components it
//! puts on the robot, its systems in [`EstimateSteps::Estimator`] and the Map stage), its
//! rules for the command line ([`EstimatorNeeds`]) and what it offers the rest of the stack
//! ([`EstimatorCapabilities`]). [`STANDARD_ESTIMATORS`] is the list `--estimator` chooses
//! from. Adding an estimator is a module with its plugin and one entry in that list; nothing
//! else changes (`tests::a_dummy_estimator_needs_only_its_plugin` shows it).
//!
//! * [`odometry`]: gyrodometry dead reckoning;
//! * [`particle_filter`]: the particle filter's systems (action, sensor, resample, publish);
//! * [`slam`] and [`mcl`]: the two particle-filter estimators (SLAM also maps, in
//!   [`slam::slam_mapping_system`]);
//! * [`graph_slam`]: `slam`'s front end with a pose-graph back end (loop closure);
//! * [`submap_slam`]: Cartographer's design (scan-to-submap matching, branch-and-bound loop
//!   closure), a map that grows.

pub mod graph_slam;
pub mod mcl;
pub mod odometry;
pub mod particle_filter;
pub mod slam;
pub mod submap_slam;
pub mod tag_update;

use crate::components::FilterInit;
use crate::map::{GridGeometry, OccupancyGrid};
use crate::resources::{EstimatorRng, stream_rng};
use crate::schedule::RobotSystems;
use bevy_ecs::prelude::*;
use bevy_ecs::schedule::SystemSet;

/// What an estimator asks of a run's command line, checked the same way by every command.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EstimatorNeeds {
    /// It localizes on a known map: `--map FILE` is required (and accepted only then).
    pub known_map: bool,
    /// It can start knowing nothing of the start pose (`--init global`).
    pub global_init: bool,
}

/// What an estimator offers the rest of the stack.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EstimatorCapabilities {
    /// It builds the robot's map as it goes (`explore`; `map.map` and the map agreement in
    /// the outputs).
    pub builds_map: bool,
    /// It keeps a map the planner can use (`goto`): a built or a known one.
    pub has_map: bool,
    /// It runs a particle filter (`/particles`, `/particle_stats`, the particles layer).
    pub particle_filter: bool,
}

/// What the builder hands an estimator's set-up.
pub struct EstimatorSetup<'a> {
    /// The robot entity.
    pub robot: Entity,
    /// The robot's known map (`--map`), never the simulator's world object.
    pub known_map: Option<&'a OccupancyGrid>,
    /// The geometry of a map built on this platform.
    pub map_geometry: GridGeometry,
    /// How a filter starts.
    pub init: FilterInit,
}

/// An estimator: its name, its rules, its set-up.
pub trait EstimatorPlugin: Sync {
    /// The name on the command line, in the outputs and in recordings.
    fn name(&self) -> &'static str;
    /// One line for `--help`.
    fn about(&self) -> &'static str;
    /// What it asks of the command line.
    fn needs(&self) -> EstimatorNeeds;
    /// What it offers the stack.
    fn capabilities(&self) -> EstimatorCapabilities;
    /// Put its components on `setup.robot` and its systems into the schedule (its pose
    /// publisher in [`EstimateSteps::Estimator`]). The config resources are in `world`.
    fn build(&self, world: &mut World, schedule: &mut Schedule, setup: &EstimatorSetup);
    /// At the end of a run, before its outputs are written (an offline back end's last
    /// optimisation, its final map and trajectory). Nothing by default.
    fn finish(&self, _world: &mut World) {}
}

/// A registered estimator: what `--estimator` chooses, and the resource that says which one
/// runs. Compared and printed by name.
#[derive(Resource, Clone, Copy)]
pub struct EstimatorKind(&'static dyn EstimatorPlugin);

/// The estimators `--estimator` chooses from, the first the default.
pub static STANDARD_ESTIMATORS: [EstimatorKind; 5] = [
    EstimatorKind::ODOMETRY,
    EstimatorKind::SLAM,
    EstimatorKind::MCL,
    EstimatorKind::GRAPH_SLAM,
    EstimatorKind::SUBMAP_SLAM,
];

impl EstimatorKind {
    /// Gyrodometry dead reckoning.
    pub const ODOMETRY: Self = Self(&odometry::Odometry);
    /// Particle-filter SLAM: localize against the map being built, then update it.
    pub const SLAM: Self = Self(&slam::Slam);
    /// Monte Carlo localization on a known map (`--map`).
    pub const MCL: Self = Self(&mcl::Mcl);
    /// SLAM's particle filter with a pose-graph back end (loop closure).
    pub const GRAPH_SLAM: Self = Self(&graph_slam::GraphSlam);
    /// Submap SLAM: scan-to-submap matching, loop closure, a map that grows.
    pub const SUBMAP_SLAM: Self = Self(&submap_slam::SubmapSlamEstimator);

    /// The estimator of `plugin` (one outside the standard list: a test's, a student's).
    pub const fn new(plugin: &'static dyn EstimatorPlugin) -> Self {
        Self(plugin)
    }

    /// The standard estimator called `name`.
    pub fn named(name: &str) -> Option<Self> {
        STANDARD_ESTIMATORS
            .iter()
            .copied()
            .find(|e| e.name() == name)
    }

    /// Its plugin.
    pub fn plugin(self) -> &'static dyn EstimatorPlugin {
        self.0
    }

    /// The name on the command line and in the outputs.
    pub fn name(self) -> &'static str {
        self.0.name()
    }

    /// What it asks of the command line.
    pub fn needs(self) -> EstimatorNeeds {
        self.0.needs()
    }

    /// What it offers the stack.
    pub fn capabilities(self) -> EstimatorCapabilities {
        self.0.capabilities()
    }

    /// Whether it runs a particle filter.
    pub fn has_particle_filter(self) -> bool {
        self.capabilities().particle_filter
    }

    /// Name of this estimator's random stream: each estimator draws from its own, derived
    /// from the run seed (see [`stream_rng`]).
    pub fn stream_name(self) -> String {
        format!("estimator/{}", self.name())
    }

    /// This estimator's random stream for a run seeded with `seed`.
    pub fn rng(self, seed: u64) -> EstimatorRng {
        EstimatorRng(stream_rng(seed, &self.stream_name()))
    }
}

impl PartialEq for EstimatorKind {
    fn eq(&self, other: &Self) -> bool {
        self.name() == other.name()
    }
}

impl Eq for EstimatorKind {}

impl std::fmt::Debug for EstimatorKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl clap::ValueEnum for EstimatorKind {
    fn value_variants<'a>() -> &'a [Self] {
        &STANDARD_ESTIMATORS
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.name()).help(self.0.about()))
    }
}

impl serde::Serialize for EstimatorKind {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for EstimatorKind {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let name = String::deserialize(deserializer)?;
        Self::named(&name).ok_or_else(|| {
            let known: Vec<&str> = STANDARD_ESTIMATORS.iter().map(|e| e.name()).collect();
            serde::de::Error::custom(format!(
                "unknown estimator `{name}` (known: {})",
                known.join(", ")
            ))
        })
    }
}

/// The steps of the Estimate stage, in order.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EstimateSteps {
    /// Odometry integrates the encoders and the gyro (and fills the pose history).
    Odometry,
    /// The selected estimator publishes `EstimatedPose`.
    Estimator,
}

/// Order the Estimate steps.
pub fn configure_estimate_steps(schedule: &mut Schedule) {
    schedule.configure_sets(
        (EstimateSteps::Odometry, EstimateSteps::Estimator)
            .chain()
            .in_set(RobotSystems::Estimate),
    );
}

/// End the run's estimator ([`EstimatorPlugin::finish`]): called once when a run stops,
/// before its outputs are written.
pub fn finish_estimator(world: &mut World) {
    if let Some(estimator) = world.get_resource::<EstimatorKind>().copied() {
        estimator.plugin().finish(world);
    }
}

/// Add `estimator` to a world and schedule: the resource naming it, its own random stream
/// (derived from `seed`), and its plugin's set-up.
pub fn add_estimator(
    estimator: EstimatorKind,
    seed: u64,
    world: &mut World,
    schedule: &mut Schedule,
    setup: &EstimatorSetup,
) {
    world.insert_resource(estimator);
    world.insert_resource(estimator.rng(seed));
    estimator.plugin().build(world, schedule, setup);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::*;
    use crate::geometry::Pose2;

    fn setup(robot: Entity) -> EstimatorSetup<'static> {
        EstimatorSetup {
            robot,
            known_map: None,
            map_geometry: GridGeometry::new(0.0, 0.0, 4, 4, 0.5),
            init: FilterInit::AtStart,
        }
    }

    #[test]
    fn the_selected_estimator_publishes() {
        let mut world = World::new();
        let robot = crate::systems::spawn_robot(&mut world, Pose2::default());
        world
            .entity_mut(robot)
            .insert(OdometryPose(Pose2::new(1.0, 2.0, 0.5)));
        let mut schedule = Schedule::default();
        configure_estimate_steps(&mut schedule);
        add_estimator(
            EstimatorKind::ODOMETRY,
            1,
            &mut world,
            &mut schedule,
            &setup(robot),
        );
        schedule.run(&mut world);
        assert_eq!(
            world.get::<EstimatedPose>(robot).map(|p| p.0),
            Some(Pose2::new(1.0, 2.0, 0.5))
        );
    }

    /// A student's estimator: it publishes the odometry pose shifted by 1 m. Its module is
    /// all it takes (here, this test); the list is the only other place it would go.
    struct Shifted;

    fn shifted_system(mut query: Query<(&OdometryPose, &mut EstimatedPose), With<Robot>>) {
        for (odometry, mut estimate) in &mut query {
            estimate.0 = Pose2::new(odometry.0.x_m + 1.0, odometry.0.y_m, odometry.0.theta_rad);
        }
    }

    impl EstimatorPlugin for Shifted {
        fn name(&self) -> &'static str {
            "shifted"
        }
        fn about(&self) -> &'static str {
            "odometry, one metre to the right"
        }
        fn needs(&self) -> EstimatorNeeds {
            EstimatorNeeds {
                known_map: false,
                global_init: false,
            }
        }
        fn capabilities(&self) -> EstimatorCapabilities {
            EstimatorCapabilities {
                builds_map: false,
                has_map: false,
                particle_filter: false,
            }
        }
        fn build(&self, _world: &mut World, schedule: &mut Schedule, _setup: &EstimatorSetup) {
            schedule.add_systems(shifted_system.in_set(EstimateSteps::Estimator));
        }
    }

    #[test]
    fn a_dummy_estimator_needs_only_its_plugin() {
        static SHIFTED: Shifted = Shifted;
        let shifted = EstimatorKind::new(&SHIFTED);
        // The whole core stack, unchanged, with the dummy estimator in it.
        let configs = crate::config::ConfigSet::load(None).expect("embedded config");
        let mut app = crate::app::AppBuilder::new(&configs, 1)
            .core(crate::app::CoreStack {
                estimator: shifted,
                mission: crate::systems::Mission::new(
                    crate::systems::MissionKind::Square,
                    Vec::new(),
                ),
                recorder: crate::systems::TrajectoryRecorder::new(Box::new(std::io::sink())),
                known_map: None,
                init: FilterInit::AtStart,
                guard_off: false,
            })
            .build(crate::app::Platform::Sim {
                world: OccupancyGrid::new(-2.0, -2.0, 80, 80, 0.05),
                objects: Default::default(),
            });
        for _ in 0..5 {
            app.step();
        }
        let mut query = app
            .world
            .query_filtered::<(&OdometryPose, &EstimatedPose), With<Robot>>();
        let (odometry, estimate) = query.single(&app.world).expect("one robot");
        assert_eq!(estimate.0.x_m, odometry.0.x_m + 1.0);
        assert_eq!(app.world.resource::<EstimatorKind>().name(), "shifted");
        // Its random stream is its own.
        assert_eq!(shifted.stream_name(), "estimator/shifted");
        // The standard list is what the command line offers, by name.
        let names: Vec<&str> = STANDARD_ESTIMATORS.iter().map(|e| e.name()).collect();
        assert_eq!(
            names,
            ["odometry", "slam", "mcl", "graph-slam", "submap-slam"]
        );
        assert_eq!(EstimatorKind::named("mcl"), Some(EstimatorKind::MCL));
        assert_eq!(EstimatorKind::named("shifted"), None);
    }

    #[test]
    fn estimator_streams_are_named_apart() {
        assert_eq!(EstimatorKind::ODOMETRY.stream_name(), "estimator/odometry");
        assert_ne!(
            EstimatorKind::ODOMETRY.stream_name(),
            crate::sim::SIM_STREAM
        );
    }

    #[test]
    fn estimators_read_back_by_name() {
        for e in STANDARD_ESTIMATORS {
            let json = serde_json::to_string(&e).expect("serialises");
            assert_eq!(json, format!("\"{}\"", e.name()));
            assert_eq!(serde_json::from_str::<EstimatorKind>(&json).ok(), Some(e));
        }
        let err = serde_json::from_str::<EstimatorKind>("\"kalman\"").unwrap_err();
        assert!(
            err.to_string().contains("unknown estimator `kalman`"),
            "{err}"
        );
    }
}
