//! The progress watchdog (issue 19): a running mission that gets nowhere is recovered (the
//! guard backs it off, then it replans) and, still getting nowhere, fails saying what it was
//! trying to do, instead of standing still and silent until the time limit. Before the
//! watchdog both missions below ran to the 300 s limit (`TimedOut`), motionless.

use botlab::app::{Outcome, run_until_done};
use botlab::commands::sim::{SimOptions, SimSetup, build_sim_app};
use botlab::components::{FollowMode, Waypoint};
use botlab::config::WatchdogConfig;
use botlab::geometry::Pose2;
use botlab::missions::{MissionBehaviour, MissionInputs, MissionStep};
use botlab::schedule::RobotApp;
use botlab::sim::TruthMetrics;
use botlab::systems::{Mission, MissionKind, TrajectoryRecorder};

/// Holds the robot still forever: the silent stall.
struct HoldsForever;

impl MissionBehaviour for HoldsForever {
    fn start(&mut self, _start: Pose2) -> MissionStep {
        MissionStep::Hold
    }
    fn update(&mut self, _inputs: &MissionInputs) -> MissionStep {
        MissionStep::Continue
    }
    fn goal(&self) -> Option<Waypoint> {
        None
    }
}

/// Asks for a new path to a far point every tick: a replan loop that never lets the follower
/// get going (the maze exploration's 26,228 plans).
struct ReplansEveryTick;

impl MissionBehaviour for ReplansEveryTick {
    fn start(&mut self, start: Pose2) -> MissionStep {
        self.path(start)
    }
    fn update(&mut self, inputs: &MissionInputs) -> MissionStep {
        self.path(inputs.estimate)
    }
    fn goal(&self) -> Option<Waypoint> {
        None
    }
}

impl ReplansEveryTick {
    fn path(&self, at: Pose2) -> MissionStep {
        // Behind the robot, so that each fresh path starts with a turn the next one cancels.
        let (x_m, y_m) = at.transform_point(-1.0, 0.0);
        MissionStep::Follow {
            waypoints: vec![Waypoint {
                x_m,
                y_m,
                heading_rad: None,
            }],
            mode: FollowMode::PointToPoint,
        }
    }
}

fn app_with(behaviour: Box<dyn MissionBehaviour>) -> RobotApp {
    let options = SimOptions {
        max_sim_time_s: Some(300.0),
        ..SimOptions::default()
    };
    let setup = SimSetup::load(&options).expect("defaults");
    let mut app = build_sim_app(&setup, &options, TrajectoryRecorder::discard());
    app.world
        .insert_resource(Mission::with_behaviour(MissionKind::Path, behaviour));
    app
}

fn run(app: &mut RobotApp) -> (Outcome, f64) {
    let (outcome, _, _) = run_until_done(app, 300.0, false, None, &|| false, &mut |_| {});
    crate::common::assert_sound_run(app, "watchdog run");
    let now = app.world.resource::<botlab::resources::Clock>().now_s;
    (outcome, now)
}

#[test]
fn a_mission_that_holds_still_fails_saying_so_and_never_stands_longer_than_the_timeout() {
    let timeout = WatchdogConfig::default().no_progress_timeout_s;
    let recoveries = WatchdogConfig::default().max_recoveries;
    let mut app = app_with(Box::new(HoldsForever));
    let (outcome, end_s) = run(&mut app);
    let Outcome::Failed(reason) = &outcome else {
        panic!("the stalled mission must fail, not {outcome:?}");
    };
    assert!(
        reason.starts_with("no progress for 20 s while holding still"),
        "{reason}"
    );
    assert!(
        reason.contains(&format!("after {recoveries} replans")),
        "{reason}"
    );
    // Start delay, then (recoveries + 1) timeouts, each recovery a short back-off.
    let expected = f64::from(recoveries + 1) * timeout;
    assert!(
        end_s > expected && end_s < expected + 20.0,
        "failed at {end_s:.1} s, expected a little after {expected} s"
    );
    let metrics = app.world.resource::<TruthMetrics>();
    assert!(
        metrics.longest_still_running_s <= timeout + 1.0,
        "stood still {:.1} s with the mission running",
        metrics.longest_still_running_s
    );
    let report = app
        .world
        .resource::<botlab::systems::watchdog::Watchdog>()
        .watchdog
        .report;
    assert_eq!(report.recoveries, recoveries);
}

#[test]
fn a_mission_that_replans_every_tick_fails_instead_of_timing_out() {
    let mut app = app_with(Box::new(ReplansEveryTick));
    let (outcome, end_s) = run(&mut app);
    let Outcome::Failed(reason) = &outcome else {
        panic!("the replan loop must fail, not {outcome:?}");
    };
    assert!(reason.starts_with("no progress for "), "{reason}");
    assert!(reason.contains("driving to ("), "{reason}");
    assert!(end_s < 200.0, "failed at {end_s:.1} s");
}
