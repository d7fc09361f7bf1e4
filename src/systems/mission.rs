//! Plan stage: the mission's state machine (`crate::missions`) gives the follower a `Path`, or
//! asks the planning system (`crate::systems::planning`) for a goal and takes its answer.

use super::planning::Planning;
use crate::components::*;
use crate::config::{ControlConfig, PlannerConfig};
use crate::geometry::Pose2;
use crate::missions::{
    Course, CourseMission, ExploreMission, GotoMission, MissionBehaviour, MissionInputs,
    MissionStep, PathMission, PatrolMission, PatrolParams, PlanReply, PlanRequest, RecoverMission,
    SquareMission, TeleopMission, WarehouseMission, WarehouseParams,
};
use crate::resources::Clock;
use bevy_ecs::prelude::*;

/// The missions. One list for every command (`sim`, `run`).
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum MissionKind {
    /// A 1 m square from the start pose (counter-clockwise), back to the start.
    Square,
    /// Follow the waypoints of `--waypoints` with pure pursuit.
    Path,
    /// Plan on the robot's map (`--map` with `mcl`, or the one `slam` builds) and drive to
    /// `--goal`, replanning as the map changes.
    Goto,
    /// Map the whole world (`--estimator slam`): drive to frontiers until none is left, then
    /// back to the start pose.
    Explore,
    /// Visit every tag of the world file (`--world FILE.ron`) in ascending id order: stop
    /// within 0.5 m facing it, turn a full circle, go on to the next.
    Patrol,
    /// Start at a pose the robot does not know (`--estimator mcl --init global --map`),
    /// localize, then drive to the world file's start pose (or `--goal`).
    Recover,
    /// Explore (`--estimator slam`) until every crate of the world file is found by its
    /// tag, then pick each with the forklift and stack them in the goal zone.
    Warehouse,
    /// The course's accuracy run over `--waypoints`: stop at each (its heading where it
    /// names one); report each waypoint's error and the total time.
    Accuracy,
    /// The course's speed run over `--waypoints`: pure pursuit through them; report the
    /// total time and each waypoint's error.
    Speed,
    /// Driven by hand from the keyboard (`botlab teleop`): never ends by itself.
    #[value(skip)]
    Teleop,
}

/// How the mission is doing.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum MissionStatus {
    /// Waiting for the start delay (the gyro bias is learned meanwhile).
    Waiting,
    /// Waiting for the estimator to converge (MCL with `--init global`), turning in place.
    Localizing,
    /// Driving.
    Running,
    /// Done.
    Succeeded,
    /// Could not be done.
    Failed(String),
}

impl MissionStatus {
    /// Succeeded or failed.
    pub fn is_finished(&self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed(_))
    }
}

/// The running mission: what every mission shares (status, start pose, the latest path's id)
/// around the mission's own state machine.
#[derive(Resource)]
pub struct Mission {
    /// Which mission.
    pub kind: MissionKind,
    /// Status.
    pub status: MissionStatus,
    /// The estimated pose when the mission started driving.
    pub start_pose: Option<Pose2>,
    /// The mission started only once the estimator had localized the robot (a global start):
    /// the robot may have driven off to localize, and its pose is new to the mission.
    pub started_after_localizing: bool,
    /// A forklift command the mission gave this tick, for the mission system to pass on.
    fork_request: Option<crate::algorithms::forklift::ForkliftCommand>,
    behaviour: Box<dyn MissionBehaviour>,
}

impl std::fmt::Debug for Mission {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mission")
            .field("kind", &self.kind)
            .field("status", &self.status)
            .field("start_pose", &self.start_pose)
            .finish_non_exhaustive()
    }
}

impl Mission {
    /// A mission that has not started. `waypoints` are the path's (`path`), or the goal
    /// (`goto`, one waypoint). The missions read `planner.ron` live from the `PlannerConfig`
    /// resource.
    pub fn new(kind: MissionKind, waypoints: Vec<Waypoint>) -> Self {
        let behaviour: Box<dyn MissionBehaviour> = match kind {
            MissionKind::Square => Box::new(SquareMission::default()),
            MissionKind::Path => Box::new(PathMission::new(waypoints)),
            MissionKind::Goto => match waypoints.first() {
                Some(&goal) => Box::new(GotoMission::new(goal)),
                None => Box::new(PathMission::new(Vec::new())),
            },
            MissionKind::Explore => Box::new(ExploreMission::new()),
            MissionKind::Patrol => Box::new(PatrolMission::new(PatrolParams::default())),
            MissionKind::Warehouse => Box::new(WarehouseMission::new(WarehouseParams::default())),
            MissionKind::Accuracy => Box::new(CourseMission::new(Course::Accuracy, waypoints)),
            MissionKind::Speed => Box::new(CourseMission::new(Course::Speed, waypoints)),
            MissionKind::Recover => match waypoints.first() {
                Some(&goal) => Box::new(RecoverMission::new(goal)),
                None => Box::new(PathMission::new(Vec::new())),
            },
            MissionKind::Teleop => Box::new(TeleopMission::default()),
        };
        Self::with_behaviour(kind, behaviour)
    }

    /// A mission of `kind` run by `behaviour`.
    pub fn with_behaviour(kind: MissionKind, behaviour: Box<dyn MissionBehaviour>) -> Self {
        Self {
            kind,
            status: MissionStatus::Waiting,
            start_pose: None,
            started_after_localizing: false,
            fork_request: None,
            behaviour,
        }
    }

    /// Drive to `goal` instead (a goal from the console): the mission becomes a `goto` that
    /// plans on its next update, replanning as `goto` does. A mission that has not started
    /// yet starts as that `goto`; a finished one stays finished.
    pub fn redirect_to(&mut self, goal: Waypoint) {
        if self.status.is_finished() {
            return;
        }
        self.kind = MissionKind::Goto;
        self.behaviour = Box::new(GotoMission::new(goal));
    }

    /// Where the mission should end, in the estimator's frame (e.g. the square's start pose,
    /// or the path's last waypoint). None until the mission starts driving.
    pub fn goal(&self) -> Option<Waypoint> {
        self.behaviour.goal()
    }

    /// Mission-specific results for the summary.
    pub fn report(&self) -> Option<serde_json::Value> {
        self.behaviour.report()
    }

    /// The ideal square from `start` (corners, ending at the start): what `square` drives.
    pub fn square_corners(start: &Pose2) -> Vec<Waypoint> {
        SquareMission::corners(start)
    }

    /// Apply a mission's answer: a new path for the follower, a request to the planner, or a
    /// new status (a finished mission withdraws its request).
    fn apply(&mut self, step: MissionStep, path: &mut Path, request: &mut PlanRequest, now_s: f64) {
        let give = |waypoints: Vec<Waypoint>, mode: FollowMode| Path {
            waypoints,
            mode,
            id: path.id + 1,
        };
        match step {
            MissionStep::Continue => {}
            MissionStep::Follow { waypoints, mode } => {
                // The mission's own path replaces whatever the planner was asked for.
                *path = give(waypoints, mode);
                request.goal = None;
            }
            MissionStep::Plan(goal) => {
                request.id += 1;
                request.goal = Some(goal);
            }
            MissionStep::Hold => *path = give(Vec::new(), FollowMode::PointToPoint),
            MissionStep::Fork(command) => self.fork_request = Some(command),
            MissionStep::Succeeded => self.status = MissionStatus::Succeeded,
            MissionStep::Failed(reason) => {
                tracing::warn!("mission {:?} failed at {now_s:.1} s: {reason}", self.kind);
                self.status = MissionStatus::Failed(reason);
            }
        }
        if self.status.is_finished() {
            request.goal = None;
        }
    }
}

impl Mission {
    /// The collision guard backed the robot off (what the mission says, by default replan
    /// from here: the planner's goal again, or the rest of the path), or gave up on a blocked
    /// robot (fail, saying where).
    fn answer_guard(
        &mut self,
        guard_request: Option<super::guard::GuardRequest>,
        estimate: &Pose2,
        path: &mut Path,
        progress: &PathProgress,
        request: &mut PlanRequest,
        now_s: f64,
    ) {
        use super::guard::GuardRequest;
        match guard_request {
            Some(GuardRequest::Replan) => match self.behaviour.backed_off(now_s) {
                Some(step) => self.apply(step, path, request, now_s),
                None => replan_from_here(path, progress, request),
            },
            Some(GuardRequest::GiveUp) => {
                let reason = format!("blocked at ({:.2}, {:.2})", estimate.x_m, estimate.y_m);
                tracing::warn!("mission {:?} failed: {reason}", self.kind);
                self.status = MissionStatus::Failed(reason);
                request.goal = None;
            }
            None => {}
        }
    }
}

/// Plan again from where the robot is: the planner's standing goal again, or (a mission that
/// gave its own path) the rest of that path, as a new path the follower starts over on.
pub fn replan_from_here(path: &mut Path, progress: &PathProgress, request: &mut PlanRequest) {
    if request.goal.is_some() {
        request.id += 1;
        return;
    }
    let from = if progress.path_id == path.id {
        progress.waypoint.min(path.waypoints.len())
    } else {
        0
    };
    *path = Path {
        waypoints: path.waypoints[from..].to_vec(),
        mode: path.mode,
        id: path.id + 1,
    };
}

/// Fail the running mission when a device link stopped for good, or has been lost for longer
/// than `link_loss_timeout_s` (`LinkHealth`): the robot can neither sense nor be commanded
/// through it, whatever the platform. Shorter losses are ridden out (the follower stands).
pub fn link_health_mission_system(
    clock: Res<Clock>,
    control: Res<ControlConfig>,
    mut mission: ResMut<Mission>,
    query: Query<&LinkHealth, With<Robot>>,
) {
    if mission.status.is_finished() {
        return;
    }
    let cannot_go_on = |health: &LinkHealth| {
        health
            .stopped()
            .or_else(|| health.lost_longer_than(clock.now_s, control.link_loss_timeout_s))
    };
    if let Some(reason) = query.iter().find_map(cannot_go_on) {
        tracing::error!("{reason}; failing the mission at {:.1} s", clock.now_s);
        mission.status = MissionStatus::Failed(reason);
    }
}

/// Start the mission after the start delay (and, where the estimator must converge first,
/// after it has), then step the mission's state machine each tick.
#[allow(clippy::too_many_arguments)]
pub fn mission_system(
    clock: Res<Clock>,
    control: Res<ControlConfig>,
    planner: Res<PlannerConfig>,
    robot: Res<crate::config::RobotConfig>,
    slam: Option<Res<crate::config::SlamConfig>>,
    planning: Res<Planning>,
    mut mission: ResMut<Mission>,
    mut request: ResMut<PlanRequest>,
    mut guard: Option<ResMut<super::guard::Guard>>,
    landmarks: Option<Res<TagLandmarks>>,
    warehouse: (Option<Res<WarehouseTask>>, Option<Res<CrateSightings>>),
    mut query: Query<
        (
            &EstimatedPose,
            &mut Path,
            &PathProgress,
            Option<&LocalizationStatus>,
            Option<&RobotMap>,
            Option<(&mut ForkliftRequest, &ForkliftControl, &ForkliftFeedback)>,
        ),
        With<Robot>,
    >,
) {
    let (task, sightings) = warehouse;
    let no_sightings = CrateSightings::default();
    for (estimate, mut path, progress, localization, map, mut forklift) in &mut query {
        if mission.status.is_finished() {
            // Finished here or failed by another system (a lost link): nothing to plan.
            request.goal = None;
            continue;
        }
        // A robot that must know where it is first waits for its estimator, never driving
        // on a guess.
        let must_localize = localization.is_some_and(|l| l.required && !l.converged);
        if must_localize
            && matches!(
                mission.status,
                MissionStatus::Waiting | MissionStatus::Localizing
            )
        {
            if clock.now_s >= control.mission_start_delay_s {
                mission.status = MissionStatus::Localizing;
            }
            let timeout = slam
                .as_ref()
                .map_or(60.0, |s| s.localization.convergence_timeout_s);
            if clock.now_s >= timeout {
                let l = localization.cloned().unwrap_or_default();
                // Several poses fit: say which, so that a user can see the symmetry.
                let reason = l.ambiguity_message().unwrap_or_else(|| {
                    format!(
                        "localization did not converge within {timeout:.0} s (best cluster: \
                         position std {:.3} m, heading std {:.3} rad, weight {:.2}; \
                         {} particles): not driving on a guess",
                        l.std_xy_m, l.std_theta_rad, l.cluster_weight, l.particles
                    )
                });
                mission.status = MissionStatus::Failed(reason);
            }
            continue;
        }
        match mission.status {
            MissionStatus::Waiting | MissionStatus::Localizing
                if clock.now_s >= control.mission_start_delay_s =>
            {
                let start = estimate.0;
                mission.start_pose = Some(start);
                mission.started_after_localizing = mission.status == MissionStatus::Localizing;
                mission.status = MissionStatus::Running;
                let step = mission.behaviour.start(start);
                mission.apply(step, &mut path, &mut request, clock.now_s);
            }
            MissionStatus::Running if guard.as_ref().is_some_and(|g| g.request.is_some()) => {
                let guard_request = guard.as_mut().and_then(|g| g.request.take());
                mission.answer_guard(
                    guard_request,
                    &estimate.0,
                    &mut path,
                    progress,
                    &mut request,
                    clock.now_s,
                );
            }
            MissionStatus::Running => {
                let current = progress.path_id == path.id && path.id > 0;
                let remaining_path_m = (current && !path.waypoints.is_empty()).then(|| {
                    let points: Vec<[f64; 2]> =
                        path.waypoints.iter().map(|w| [w.x_m, w.y_m]).collect();
                    crate::missions::remaining_path_length_m(
                        [estimate.0.x_m, estimate.0.y_m],
                        &points,
                        progress.waypoint,
                    )
                });
                let inputs = MissionInputs {
                    now_s: clock.now_s,
                    estimate: estimate.0,
                    path_status: current.then_some(progress.status),
                    path_waypoint: if current { progress.waypoint } else { 0 },
                    map: map.map(|m| &m.grid),
                    planner: &planner,
                    plan: planning.view(clock.now_s),
                    remaining_path_m,
                    path_id: path.id,
                    safe_radius_m: robot.robot_radius_m + planner.mission_safety_margin_m,
                    started_after_localizing: mission.started_after_localizing,
                    tags: landmarks.as_ref().map_or(&[], |l| &l.tags),
                    warehouse: match (&task, &forklift) {
                        (Some(task), Some((_, control, feedback))) => {
                            Some(crate::missions::WarehouseView {
                                task,
                                sightings: sightings.as_deref().unwrap_or(&no_sightings),
                                fork_state: control.state(),
                                fork_load_permille: feedback.latest.map(|f| f.load_permille),
                                fork_reading: feedback.sequence,
                                fork: robot.fork,
                            })
                        }
                        _ => None,
                    },
                };
                let step = mission.behaviour.update(&inputs);
                mission.apply(step, &mut path, &mut request, clock.now_s);
            }
            _ => {}
        }
        if let Some(command) = mission.fork_request.take() {
            match forklift.as_mut() {
                Some((fork_request, ..)) => fork_request.0 = command,
                None => {
                    mission.status = MissionStatus::Failed(
                        "the mission needs a forklift; this robot has none".into(),
                    );
                    request.goal = None;
                }
            }
        }
    }
}

/// Plan stage, after the planning system: hand the planner's answer to the mission in the
/// tick it was made (a goal that cannot be reached fails the mission at once).
pub fn mission_answer_system(
    clock: Res<Clock>,
    mut mission: ResMut<Mission>,
    mut reply: ResMut<PlanReply>,
    mut request: ResMut<PlanRequest>,
    mut query: Query<&mut Path, With<Robot>>,
) {
    let Some(answer) = reply.0.take() else {
        return;
    };
    if mission.status != MissionStatus::Running {
        return;
    }
    for mut path in &mut query {
        let step = mission.behaviour.answer(&answer, clock.now_s);
        mission.apply(step, &mut path, &mut request, clock.now_s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A world with a waiting square mission and the link health system.
    fn link_world() -> (World, Schedule, Entity) {
        let configs = crate::config::ConfigSet::load(None).expect("embedded defaults");
        let mut world = World::new();
        world.insert_resource(Clock::new(0.02));
        world.insert_resource(configs.control.clone());
        world.insert_resource(Mission::new(MissionKind::Square, Vec::new()));
        let robot = crate::systems::spawn_robot(&mut world, Pose2::default());
        let mut schedule = Schedule::default();
        schedule.add_systems(link_health_mission_system);
        (world, schedule, robot)
    }

    /// Report `mbot` and `lidar` at `now_s` and run the system.
    fn report(
        world: &mut World,
        schedule: &mut Schedule,
        robot: Entity,
        now_s: f64,
        mbot: LinkState,
        lidar: LinkState,
    ) {
        world.resource_mut::<Clock>().now_s = now_s;
        *world.get_mut::<LinkHealth>(robot).expect("health") = LinkHealth {
            mbot: Some(DeviceLink {
                state: mbot,
                generation: 3,
            }),
            lidar: Some(DeviceLink {
                state: lidar,
                generation: 0,
            }),
            forklift: None,
        };
        schedule.run(world);
    }

    #[test]
    fn a_stopped_link_fails_the_running_mission_with_its_reason() {
        let (mut world, mut schedule, robot) = link_world();
        // No links (the simulator), lost and reconnected links: the mission goes on.
        schedule.run(&mut world);
        let lost = LinkState::Lost { since_s: 1.0 };
        report(
            &mut world,
            &mut schedule,
            robot,
            1.0,
            lost,
            LinkState::Connected,
        );
        report(
            &mut world,
            &mut schedule,
            robot,
            2.0,
            LinkState::Connected,
            LinkState::Connected,
        );
        assert_eq!(world.resource::<Mission>().status, MissionStatus::Waiting);
        let stopped = LinkState::Stopped("its thread ended".into());
        report(
            &mut world,
            &mut schedule,
            robot,
            3.0,
            LinkState::Connected,
            stopped,
        );
        assert_eq!(
            world.resource::<Mission>().status,
            MissionStatus::Failed("the lidar link stopped: its thread ended".into())
        );
        // A finished mission keeps its outcome.
        world.resource_mut::<Mission>().status = MissionStatus::Succeeded;
        schedule.run(&mut world);
        assert_eq!(world.resource::<Mission>().status, MissionStatus::Succeeded);
    }

    #[test]
    fn a_link_lost_longer_than_the_timeout_fails_the_mission_and_a_shorter_loss_does_not() {
        let (mut world, mut schedule, robot) = link_world();
        let timeout_s = world.resource::<ControlConfig>().link_loss_timeout_s;
        let lost = || LinkState::Lost { since_s: 1.0 };
        // Lost for just under the timeout, then back: the mission goes on, also long after.
        report(
            &mut world,
            &mut schedule,
            robot,
            1.0 + timeout_s - 0.1,
            lost(),
            LinkState::Connected,
        );
        report(
            &mut world,
            &mut schedule,
            robot,
            1.0 + timeout_s + 5.0,
            LinkState::Connected,
            LinkState::Connected,
        );
        assert_eq!(world.resource::<Mission>().status, MissionStatus::Waiting);
        // Still lost past the timeout: failed, naming the link and the setting.
        report(
            &mut world,
            &mut schedule,
            robot,
            1.0 + timeout_s + 0.1,
            lost(),
            LinkState::Connected,
        );
        let MissionStatus::Failed(reason) = &world.resource::<Mission>().status else {
            panic!("{:?}", world.resource::<Mission>().status);
        };
        assert!(
            reason.starts_with("the MBot link was lost at 1.0 s"),
            "{reason}"
        );
        assert!(reason.contains("link_loss_timeout_s"), "{reason}");
    }

    #[test]
    fn the_goal_comes_from_the_mission() {
        let mut square = Mission::new(MissionKind::Square, Vec::new());
        assert_eq!(square.goal(), None, "no goal before the start");
        let mut path = Path::default();
        let start = Pose2::new(1.0, 2.0, 0.5);
        let mut request = PlanRequest::default();
        let step = square.behaviour.start(start);
        square.apply(step, &mut path, &mut request, 0.0);
        assert_eq!(path.id, 1);
        assert_eq!(path.waypoints.len(), 4);
        assert_eq!(square.goal().map(|g| (g.x_m, g.y_m)), Some((1.0, 2.0)));
        square.apply(MissionStep::Hold, &mut path, &mut request, 0.0);
        assert_eq!(
            (path.id, path.waypoints.len()),
            (2, 0),
            "hold: an empty new path"
        );
        square.apply(
            MissionStep::Failed("x".into()),
            &mut path,
            &mut request,
            0.0,
        );
        assert_eq!(square.status, MissionStatus::Failed("x".into()));
    }
}
