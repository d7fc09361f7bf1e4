//! Source guard: ground truth stays inside the simulator and the outputs.
//!
//! `TruePose`, `SimWorld` and `SimState` are what the simulator knows and the robot does not:
//! the true pose, the true map and the true wheel speeds. An estimator, planner or controller
//! that read them would look perfect in simulation and fail on the real MBot, where they do not
//! exist, and nothing else would catch it: the sim tests would only get better. So these names
//! may appear only in the simulator itself (`src/sim/`, which also hands the truth columns of
//! `trajectory.csv` to the trajectory recorder), in the app builder that gives the simulator
//! its model (`src/app/mod.rs`) and the outputs that write `summary.json`
//! (`src/app/outputs.rs`).
//!
//! Those file exemptions are wide, so a second test checks what actually runs: it builds the
//! simulated app with every estimator and asks bevy_ecs for each scheduled system's data
//! access. Only the simulator's own systems may read or write a truth component or resource.

use bevy_ecs::component::ComponentId;
use bevy_ecs::system::SystemAccess;
use botlab::commands::args::EstimatorArgs;
use botlab::commands::sim::{SimOptions, SimSetup, build_sim_app};
use botlab::components::FilterInit;
use botlab::config::SimConfig;
use botlab::sim::control_board::SimControlBoard;
use botlab::sim::crates::SimCrates;
use botlab::sim::{
    SimForklift, SimLidarCoverage, SimObjects, SimRng, SimState, SimWorld, TruePose, TruthMetrics,
};
use botlab::systems::{EstimatorKind, TrajectoryRecorder};
use std::path::{Path, PathBuf};

const TRUTH_NAMES: [&str; 12] = [
    "TruePose",
    "SimWorld",
    // Where the world's crates truly are, and the world file's objects as placed.
    "SimCrates",
    "SimObjects",
    "SimState",
    "SimForklift",
    "SimControlBoard",
    // The simulator's model: true motor lines, gyro bias, noise. Its file type lives with the
    // other config files, so `src/config/` may name it too.
    "SimConfig",
    // The simulated robot's true wheels, track and lidar mount (part of `SimConfig`).
    "TrueGeometry",
    // The simulator's random stream: an estimator drawing from it would change the world.
    "SimRng",
    // Errors against the truth, and which wall cells the true beams hit.
    "TruthMetrics",
    "SimLidarCoverage",
];

/// Allowed, relative to the crate root with `/` separators.
fn allowed(relative: &str, name: &str) -> bool {
    relative.starts_with("src/sim/")
        || relative == "src/app/mod.rs"
        || relative == "src/app/outputs.rs"
        || (matches!(name, "SimConfig" | "TrueGeometry") && relative.starts_with("src/config/"))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let entries = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    for entry in entries {
        let path = entry.expect("directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

fn is_ident_char(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// Whether `name` occurs in `line` as a whole identifier (not as part of `SimStateExt`).
fn mentions(line: &str, name: &str) -> bool {
    line.match_indices(name).any(|(at, _)| {
        let before = line[..at].chars().next_back();
        let after = line[at + name.len()..].chars().next();
        !before.is_some_and(is_ident_char) && !after.is_some_and(is_ident_char)
    })
}

/// A glob import of the simulator module would bring the names in without spelling them.
fn glob_imports_sim(line: &str) -> bool {
    let compact: String = line.chars().filter(|c| !c.is_whitespace()).collect();
    compact.contains("sim::*") || compact.contains("sim::{*")
}

#[test]
fn ground_truth_is_read_only_by_the_simulator_and_the_outputs() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    rust_files(&root.join("src"), &mut files);
    files.sort();
    assert!(
        files.len() >= 10,
        "found only {} .rs files under {}/src",
        files.len(),
        root.display()
    );

    let mut offences = Vec::new();
    let mut allowed_uses = 0;
    for path in &files {
        let relative = path
            .strip_prefix(root)
            .expect("under the crate root")
            .components()
            .map(|c| c.as_os_str().to_string_lossy().into_owned())
            .collect::<Vec<_>>()
            .join("/");
        let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{relative}: {e}"));
        for (index, line) in text.lines().enumerate() {
            let mut found: Vec<&str> = TRUTH_NAMES
                .iter()
                .copied()
                .filter(|name| mentions(line, name))
                .collect();
            if glob_imports_sim(line) {
                found.push("sim::*");
            }
            if found.is_empty() {
                continue;
            }
            found.retain(|name| !allowed(&relative, name));
            if found.is_empty() {
                allowed_uses += 1;
                continue;
            }
            offences.push(format!(
                "{relative}:{}: {} in `{}`",
                index + 1,
                found.join(", "),
                line.trim()
            ));
        }
    }
    println!(
        "{} files scanned, {allowed_uses} allowed lines name the ground truth",
        files.len()
    );
    // The scan must see the names where they are defined, or it would pass vacuously.
    assert!(
        allowed_uses >= TRUTH_NAMES.len(),
        "the scan found the definitions"
    );
    assert!(
        offences.is_empty(),
        "ground truth (TruePose, SimWorld, SimState) is named outside src/sim/, \
         src/app/mod.rs and src/app/outputs.rs; estimators, planners and controllers must \
         never read it:\n{}",
        offences.join("\n")
    );
}

/// The crate denies unsafe code; the one place allowed to opt out is the sensor model's
/// hot loop (`LikelihoodField::score`, whose bounds it proves). A second opt-out fails here.
#[test]
fn unsafe_code_is_allowed_in_one_function_only() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut allows = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap_or_else(|e| panic!("{e}"));
        for (number, line) in text.lines().enumerate() {
            if line.contains("allow(unsafe_code)") {
                allows.push(format!("{}:{}", file.display(), number + 1));
            }
        }
    }
    assert_eq!(allows.len(), 1, "{allows:?}");
    assert!(
        allows[0].contains("particle_filter/sensor.rs"),
        "{allows:?}"
    );
    let lib = std::fs::read_to_string(src.join("lib.rs")).expect("lib.rs");
    assert!(lib.contains("#![deny(unsafe_code)]"));
}

#[test]
fn the_identifier_match_is_whole_words() {
    assert!(mentions("use crate::sim::TruePose;", "TruePose"));
    assert!(mentions("Option<&TruePose>", "TruePose"));
    assert!(!mentions("struct TruePoseLike;", "TruePose"));
    assert!(!mentions("let my_SimState = 1;", "SimState"));
    assert!(glob_imports_sim("use crate::sim :: *;"));
    assert!(!glob_imports_sim("use crate::sim::SimPlugin;"));
}

/// The truth types' ids in `world` (those the app registered).
fn truth_ids(world: &bevy_ecs::world::World) -> Vec<(&'static str, ComponentId)> {
    let ids = [
        ("TruePose", world.component_id::<TruePose>()),
        ("SimWorld", world.component_id::<SimWorld>()),
        ("SimState", world.component_id::<SimState>()),
        ("SimForklift", world.component_id::<SimForklift>()),
        ("SimControlBoard", world.component_id::<SimControlBoard>()),
        ("SimConfig", world.component_id::<SimConfig>()),
        ("SimRng", world.component_id::<SimRng>()),
        ("TruthMetrics", world.component_id::<TruthMetrics>()),
        ("SimLidarCoverage", world.component_id::<SimLidarCoverage>()),
        ("SimCrates", world.component_id::<SimCrates>()),
        ("SimObjects", world.component_id::<SimObjects>()),
    ];
    ids.into_iter()
        .filter_map(|(name, id)| id.map(|id| (name, id)))
        .collect()
}

/// Systems that may touch the truth: the simulator's (its recorders too).
fn may_touch_truth(system: &str) -> bool {
    system.starts_with("botlab::sim::")
}

/// Systems of `app`'s schedule that access the truth: (allowed ones, offences).
fn truth_access(app: &botlab::schedule::RobotApp) -> (Vec<String>, Vec<String>) {
    let truth = truth_ids(&app.world);
    assert!(
        truth.len() >= 5,
        "the simulated app registers the truth types ({} found)",
        truth.len()
    );
    let mut checked = 0;
    let mut touching = Vec::new();
    let mut offences = Vec::new();
    for (_, system) in app
        .schedule
        .systems_with_access()
        .expect("the schedule ran once")
    {
        let name = system.system().name().to_string();
        assert!(
            name.contains("::"),
            "system names need bevy_ecs's `debug` feature (a dev-dependency): {name}"
        );
        checked += 1;
        let names: Vec<&str> = match system.access() {
            SystemAccess::None => Vec::new(),
            SystemAccess::Exclusive => vec!["the whole World (exclusive)"],
            SystemAccess::Shared(set) => {
                let access = set.combined_access();
                if access.has_read_all() || access.has_write_all() {
                    vec!["every component (a read-all query)"]
                } else {
                    truth
                        .iter()
                        .filter(|(_, id)| access.has_read(*id) || access.has_write(*id))
                        .map(|(n, _)| *n)
                        .collect()
                }
            }
        };
        if names.is_empty() {
            continue;
        }
        if may_touch_truth(&name) {
            touching.push(name);
        } else {
            offences.push(format!("{name}: {}", names.join(", ")));
        }
    }
    assert!(checked >= 15, "only {checked} systems");
    (touching, offences)
}

fn sim_app(estimator: EstimatorKind) -> botlab::schedule::RobotApp {
    let map = Path::new(env!("CARGO_MANIFEST_DIR")).join("maps/obstacle_slam_10mx10m_5cm.map");
    let (known_map, init) = if estimator.needs().known_map {
        (Some(map.clone()), FilterInit::Global)
    } else {
        (None, FilterInit::AtStart)
    };
    let options = SimOptions {
        world: Some(map),
        estimator: EstimatorArgs {
            estimator,
            map: known_map,
            init,
        },
        ..SimOptions::default()
    };
    let setup = SimSetup::load(&options).expect("shared world and embedded config");
    build_sim_app(&setup, &options, TrajectoryRecorder::discard())
}

#[test]
fn no_scheduled_system_outside_the_simulator_reads_the_truth() {
    for estimator in [
        EstimatorKind::ODOMETRY,
        EstimatorKind::SLAM,
        EstimatorKind::MCL,
    ] {
        let mut app = sim_app(estimator);
        // The schedule knows each system's access once it has been initialised.
        app.step();
        let (touching, offences) = truth_access(&app);
        // The check must see the simulator's systems touch the truth, or it proves nothing.
        assert!(
            touching.iter().any(|n| n.starts_with("botlab::sim::")),
            "{estimator:?}: no simulator system found touching the truth: {touching:?}"
        );
        assert!(
            offences.is_empty(),
            "{estimator:?}: systems outside the simulator access the ground truth:\n{}",
            offences.join("\n")
        );
    }
}

#[test]
fn the_access_check_catches_a_system_that_reads_the_true_pose() {
    use bevy_ecs::prelude::*;
    fn peeking_controller(poses: Query<&TruePose>) {
        let _ = poses.iter().count();
    }
    fn peeking_planner(world: Option<Res<SimWorld>>) {
        let _ = world.is_some();
    }
    let mut app = sim_app(EstimatorKind::ODOMETRY);
    app.schedule
        .add_systems((peeking_controller, peeking_planner));
    app.step();
    let (_, offences) = truth_access(&app);
    assert_eq!(offences.len(), 2, "{offences:?}");
    for (system, truth) in [
        ("peeking_controller", "TruePose"),
        ("peeking_planner", "SimWorld"),
    ] {
        assert!(
            offences
                .iter()
                .any(|o| o.contains(system) && o.contains(truth)),
            "{system} reading {truth} not caught: {offences:?}"
        );
    }
}
