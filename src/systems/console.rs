//! Sense stage: what a Foxglove client sent to the live server ([`crate::recording::console`]),
//! taken in arrival order at the start of a tick, so that the schedule alone decides when it
//! applies (a run without a client is unchanged: the system is there only with `--live`).
//!
//! * A goal: with a map (slam or mcl), checked as the planner will plan it (inside the robot's
//!   map, a path from the estimate on the known map, or through unknown cells of a map being
//!   built); then the mission becomes a `goto` to it. Anything else is refused with a log line.
//! * An initial pose: MCL on a known map starts its particles again around it (as `--init
//!   pose` does) and the mission holds, turning in place, until the filter has locked again.
//!   Odometry and SLAM have no filter on a known map to restart: the pose is ignored, and said so.
//! * Services: raise, lower and report the forklift (through its state machine, in Control),
//!   and save the map now ([`crate::systems::map_save`]).

use super::estimators::particle_filter::{ParticleFilterRole, restart_filter_around};
use super::map_save::MapSaver;
use super::{EstimatorKind, Mission};
use crate::algorithms::forklift::{ForkliftCommand, ForkliftState};
use crate::algorithms::planning::PlannerParams;
use crate::components::*;
use crate::config::{PlannerConfig, RobotConfig, SlamConfig};
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;
use crate::missions::Navigator;
use crate::recording::console::{ConsoleEvent, ConsoleInbox, ConsolePose, ConsoleService};
use crate::resources::{Clock, EstimatorRng};
use crate::schedule::{RobotApp, RobotSystems};
use bevy_ecs::prelude::*;

/// Take the client messages of `inbox` into `app` from the next tick on.
pub fn add_console(app: &mut RobotApp, inbox: ConsoleInbox) {
    app.world.insert_resource(inbox);
    app.schedule
        .add_systems(console_system.in_set(RobotSystems::Sense));
}

/// Whether the robot can drive to `goal` from `robot` on its own `map`, judged as the planner
/// will plan it: a path on the known map for `params`, or (a map being built, `through_unknown`)
/// one through its unknown cells. The error says why not.
pub fn check_console_goal(
    map: &OccupancyGrid,
    robot: [f64; 2],
    goal: [f64; 2],
    params: &PlannerParams,
    start_reach_m: f64,
    through_unknown: bool,
) -> Result<(), String> {
    if map.cell_of(goal[0], goal[1]).is_none() {
        return Err(format!(
            "({:.3}, {:.3}) is outside the robot's map (x {:.2}..{:.2} m, y {:.2}..{:.2} m)",
            goal[0],
            goal[1],
            map.origin_x_m,
            map.origin_x_m + map.width_m(),
            map.origin_y_m,
            map.origin_y_m + map.height_m()
        ));
    }
    let mut known = Navigator::default();
    known.update_map(map, params);
    let error = match known.plan(robot, goal, start_reach_m) {
        Ok(_) => return Ok(()),
        Err(error) => error,
    };
    if through_unknown {
        let mut optimistic = Navigator::default();
        let params = PlannerParams {
            unknown_is_obstacle: false,
            ..*params
        };
        optimistic.update_map(map, &params);
        if optimistic.plan(robot, goal, start_reach_m).is_ok() {
            return Ok(());
        }
    }
    Err(format!(
        "({:.3}, {:.3}): no path for a robot radius of {:.3} m: {error}",
        goal[0], goal[1], params.robot_radius_m
    ))
}

fn describe(pose: &ConsolePose) -> String {
    match pose.heading_rad {
        Some(h) => format!("({:.3}, {:.3}, {:.3})", pose.x_m, pose.y_m, h),
        None => format!("({:.3}, {:.3})", pose.x_m, pose.y_m),
    }
}

/// The robot's parts the console acts on.
type ConsoleRobot<'a> = (
    &'a EstimatedPose,
    &'a OdometryPose,
    Option<&'a RobotMap>,
    Option<&'a mut ParticleFilter>,
    Option<&'a mut LocalizationStatus>,
    Option<&'a mut ForkliftRequest>,
    Option<&'a ForkliftControl>,
);

/// Sense stage: apply what the live server's clients sent since the last tick, in order.
#[allow(clippy::too_many_arguments)]
pub fn console_system(
    inbox: Res<ConsoleInbox>,
    clock: Res<Clock>,
    estimator: Option<Res<EstimatorKind>>,
    planner: Res<PlannerConfig>,
    robot_config: Res<RobotConfig>,
    slam: Option<Res<SlamConfig>>,
    role: Option<Res<ParticleFilterRole>>,
    mut mission: Option<ResMut<Mission>>,
    mut saver: Option<ResMut<MapSaver>>,
    mut rng: Option<ResMut<EstimatorRng>>,
    mut robots: Query<ConsoleRobot, With<Robot>>,
) {
    let events = inbox.drain();
    if events.is_empty() {
        return;
    }
    let now_s = clock.now_s;
    let offers = estimator.as_deref().map(|e| (e.name(), e.capabilities()));
    for event in events {
        let Some((estimate, odometry, map, filter, status, forklift, fork_state)) =
            robots.iter_mut().next()
        else {
            return;
        };
        match event {
            ConsoleEvent::Goal(Err(why)) | ConsoleEvent::InitialPose(Err(why)) => {
                tracing::warn!("console: refused a message at {now_s:.1} s: {why}");
            }
            ConsoleEvent::Goal(Ok(goal)) => {
                let refusal = (|| {
                    let Some((_, offers)) = offers.filter(|(_, o)| o.has_map) else {
                        return Err(
                            "a goal needs a map: --estimator slam, or mcl with --map".into()
                        );
                    };
                    let Some(map) = map else {
                        return Err("the robot has no map yet".to_string());
                    };
                    let Some(mission) = mission.as_deref_mut() else {
                        return Err("this run has no mission".into());
                    };
                    if mission.status.is_finished() {
                        return Err("the mission has ended".into());
                    }
                    let params = planner.mission_params(robot_config.robot_radius_m);
                    let robot = [estimate.0.x_m, estimate.0.y_m];
                    check_console_goal(
                        &map.grid,
                        robot,
                        [goal.x_m, goal.y_m],
                        &params,
                        planner.replan.start_reach_m,
                        offers.builds_map,
                    )?;
                    mission.redirect_to(Waypoint {
                        x_m: goal.x_m,
                        y_m: goal.y_m,
                        heading_rad: goal.heading_rad,
                    });
                    Ok(())
                })();
                match refusal {
                    Ok(()) => tracing::info!(
                        "console: goal {} at {now_s:.1} s: planning to it (mission goto)",
                        describe(&goal)
                    ),
                    Err(why) => tracing::warn!(
                        "console: goal {} refused at {now_s:.1} s: {why}",
                        describe(&goal)
                    ),
                }
            }
            ConsoleEvent::InitialPose(Ok(pose)) => {
                let known_map = role.as_deref() == Some(&ParticleFilterRole::KnownMap);
                let (Some(filter), Some(status), Some(slam), Some(rng), true) = (
                    filter,
                    status,
                    slam.as_deref(),
                    rng.as_deref_mut(),
                    known_map,
                ) else {
                    let name = offers.map_or("this", |(name, _)| name);
                    tracing::info!(
                        "console: initial pose {} ignored: the {name} estimator has no filter on \
                         a known map to start again (odometry keeps its start; slam's map is \
                         built in its own frame); use --estimator mcl --map FILE",
                        describe(&pose)
                    );
                    continue;
                };
                if let Some(map) = map
                    && map.grid.cell_of(pose.x_m, pose.y_m).is_none()
                {
                    tracing::warn!(
                        "console: initial pose {} refused at {now_s:.1} s: outside the known map",
                        describe(&pose)
                    );
                    continue;
                }
                let heading = pose.heading_rad.unwrap_or(estimate.0.theta_rad);
                let at = Pose2::new(pose.x_m, pose.y_m, heading);
                restart_filter_around(
                    filter.into_inner(),
                    status.into_inner(),
                    &at,
                    &odometry.0,
                    now_s,
                    slam,
                    &mut rng.0,
                );
                tracing::info!(
                    "console: initial pose ({:.3}, {:.3}, {heading:.3}) at {now_s:.1} s: the \
                     filter starts again around it; the robot holds, turning in place, until \
                     it has locked",
                    pose.x_m,
                    pose.y_m
                );
            }
            ConsoleEvent::Service(service, responder) => {
                let reply = match service {
                    ConsoleService::ForkliftRaise | ConsoleService::ForkliftLower => {
                        forklift_request(service, forklift, fork_state, now_s)
                    }
                    ConsoleService::ForkliftStatus => match fork_state {
                        Some(control) => reply(true, "forklift state", control.state()),
                        None => no_forklift(),
                    },
                    ConsoleService::SaveMap => save_map(
                        saver.as_deref_mut(),
                        map,
                        offers.is_some_and(|(_, o)| o.builds_map),
                        offers.map_or("this", |(name, _)| name),
                        now_s,
                    ),
                };
                responder.respond_ok(reply);
            }
        }
    }
}

fn reply(success: bool, message: &str, state: &ForkliftState) -> Vec<u8> {
    let state = serde_json::to_value(state).unwrap_or_default();
    crate::recording::console::service_reply(
        success,
        message,
        serde_json::json!({ "state": state }),
    )
}

fn no_forklift() -> Vec<u8> {
    crate::recording::console::service_reply(
        false,
        "this robot has no forklift (botlab run --forklift-port PORT)",
        serde_json::Value::Null,
    )
}

/// Ask the forklift's state machine to raise or lower (it applies in this tick's Control).
fn forklift_request(
    service: ConsoleService,
    request: Option<Mut<ForkliftRequest>>,
    control: Option<&ForkliftControl>,
    now_s: f64,
) -> Vec<u8> {
    let (Some(mut request), Some(control)) = (request, control) else {
        return no_forklift();
    };
    let state = control.state();
    if state.is_fault() {
        return reply(
            false,
            "the forklift is in a latched fault (torque off); clear it first",
            state,
        );
    }
    let (command, verb) = match service {
        ConsoleService::ForkliftRaise => (ForkliftCommand::Raise, "raise"),
        _ => (ForkliftCommand::Lower, "lower"),
    };
    request.0 = command;
    tracing::info!("console: forklift {verb} requested at {now_s:.1} s (was {state:?})");
    reply(true, &format!("{verb} requested"), state)
}

/// Write the map files now, through the run's saver.
fn save_map(
    saver: Option<&mut MapSaver>,
    map: Option<&RobotMap>,
    builds_map: bool,
    estimator: &str,
    now_s: f64,
) -> Vec<u8> {
    use crate::recording::console::service_reply;
    let (Some(saver), Some(map), true) = (saver, map, builds_map) else {
        let why = format!("the {estimator} estimator builds no map (--estimator slam does)");
        return service_reply(false, &why, serde_json::Value::Null);
    };
    match saver.save(&map.grid) {
        Ok(files) => {
            let files: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
            tracing::info!("console: map saved at {now_s:.1} s: {}", files.join(", "));
            service_reply(true, "map saved", serde_json::json!({ "files": files }))
        }
        Err(why) => {
            tracing::warn!("console: map save at {now_s:.1} s failed: {why}");
            service_reply(false, &why, serde_json::Value::Null)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 4 m x 2 m, a wall across x = 2 m with no gap, unknown beyond x = 3 m.
    fn walled_map() -> OccupancyGrid {
        let mut map = OccupancyGrid::new(0.0, 0.0, 80, 40, 0.05);
        for y in 0..40 {
            for x in 0..80 {
                let value = match x {
                    40 | 41 => 100,
                    60.. => 0,
                    _ => -100,
                };
                map.cells[y * 80 + x] = value;
            }
        }
        map
    }

    fn params() -> PlannerParams {
        PlannerParams {
            robot_radius_m: 0.1,
            clearance_m: 0.0,
            clearance_cost: 0.0,
            clearance_decay_per_m: 0.0,
            unknown_is_obstacle: true,
            unknown_radius_m: None,
        }
    }

    #[test]
    fn a_goal_is_checked_as_the_planner_plans() {
        let map = walled_map();
        let robot = [0.5, 1.0];
        assert_eq!(
            check_console_goal(&map, robot, [1.5, 1.0], &params(), 0.3, false),
            Ok(())
        );
        let outside = check_console_goal(&map, robot, [5.0, 1.0], &params(), 0.3, true);
        assert!(outside.unwrap_err().contains("outside the robot's map"));
        let wall = check_console_goal(&map, robot, [2.03, 1.0], &params(), 0.3, true);
        assert!(wall.unwrap_err().contains("not safe"), "in the wall");
        let behind = check_console_goal(&map, robot, [2.5, 1.0], &params(), 0.3, true);
        assert!(
            behind.unwrap_err().contains("another region"),
            "behind the wall"
        );
        // In unknown space: refused on a known map, planned through it on a map being built
        // (only where the unknown does not lie behind the wall: here it does, so a second
        // map without the wall).
        let mut open = map.clone();
        for y in 0..40 {
            open.cells[y * 80 + 40] = -100;
            open.cells[y * 80 + 41] = -100;
        }
        assert!(check_console_goal(&open, robot, [3.5, 1.0], &params(), 0.3, false).is_err());
        assert_eq!(
            check_console_goal(&open, robot, [3.5, 1.0], &params(), 0.3, true),
            Ok(())
        );
    }
}
