//! Plan stage, after the mission: the progress watchdog of every mission
//! (`crate::algorithms::progress_watchdog`). A running mission that gets nowhere for
//! `watchdog.no_progress_timeout_s` is replanned from where the robot is, saying why; after
//! `watchdog.max_recoveries` replans in a row it fails, saying what it was trying to do. A
//! robot never stands still and silent with its mission running until the time limit.

use crate::algorithms::progress_watchdog::{ProgressSample, ProgressWatchdog, WatchdogVerdict};
use crate::components::*;
use crate::config::ControlConfig;
use crate::missions::PlanRequest;
use crate::resources::Clock;
use crate::systems::mission::replan_from_here;
use crate::systems::{Mission, MissionKind, MissionStatus};
use bevy_ecs::prelude::*;

/// The watchdog's state, and the known-cell count of the robot's map it last took.
#[derive(Resource, Debug, Default)]
pub struct Watchdog {
    /// The pure watchdog (its `report` goes to `summary.json`).
    pub watchdog: ProgressWatchdog,
    /// `RobotMap` revision and known cells counted at it (counted again when it changes).
    known: Option<(u64, usize)>,
}

/// What the mission is trying to do, for the log and the failure reason.
fn activity(mission: &Mission, path: &Path, request: &PlanRequest) -> String {
    if mission.status == MissionStatus::Localizing {
        return "localizing".to_string();
    }
    match path.waypoints.last() {
        Some(w) if path.waypoints.len() > 1 => format!(
            "following a {}-waypoint path to ({:.2}, {:.2})",
            path.waypoints.len(),
            w.x_m,
            w.y_m
        ),
        Some(w) => format!("driving to ({:.2}, {:.2})", w.x_m, w.y_m),
        None if request.goal.is_some() => "waiting for a path from the planner".to_string(),
        None => "holding still".to_string(),
    }
}

/// Plan stage, after `mission_system`: watch the running mission's progress.
// A system's parameters are what it reads and writes; splitting them would hide that.
#[allow(clippy::type_complexity, clippy::too_many_arguments)]
pub fn watchdog_system(
    clock: Res<Clock>,
    control: Res<ControlConfig>,
    mut mission: ResMut<Mission>,
    mut request: ResMut<PlanRequest>,
    mut state: ResMut<Watchdog>,
    mut guard: Option<ResMut<crate::systems::guard::Guard>>,
    guard_off: Option<Res<crate::systems::guard::GuardOff>>,
    mut query: Query<
        (
            &EstimatedPose,
            &OdometryPose,
            &mut Path,
            &PathProgress,
            Option<&RobotMap>,
            Option<&LocalizationStatus>,
        ),
        With<Robot>,
    >,
) {
    // A drive by hand makes progress when its driver wants it to.
    if mission.kind == MissionKind::Teleop
        || !matches!(
            mission.status,
            MissionStatus::Running | MissionStatus::Localizing
        )
    {
        return;
    }
    let config = &control.watchdog;
    let limits = config.limits();
    for (estimate, odometry, mut path, progress, map, localization) in &mut query {
        let current = progress.path_id == path.id && path.id > 0 && !path.waypoints.is_empty();
        let target = current.then(|| (path.id, progress.waypoint));
        let distance_to_target_m = current
            .then(|| path.waypoints.get(progress.waypoint))
            .flatten()
            .map(|w| (w.x_m - estimate.0.x_m).hypot(w.y_m - estimate.0.y_m));
        // Counting the known cells is a pass over the grid: only when the map changed.
        let known_cells = map.map(|m| match state.known {
            Some((revision, cells)) if revision == m.revision => cells,
            _ => {
                let cells = m.grid.iter().filter(|&&c| c != 0).count();
                state.known = Some((m.revision, cells));
                cells
            }
        });
        let sample = ProgressSample {
            now_s: clock.now_s,
            target,
            path_finished: current && progress.status == PathStatus::Finished,
            distance_to_target_m,
            known_cells,
            // Waiting for the filter, or a lock lost mid-mission: the robot turns to relock.
            localizing: mission.status == MissionStatus::Localizing
                || localization.is_some_and(|l| l.required && !l.converged),
            heading_rad: odometry.0.theta_rad,
            position_m: [odometry.0.x_m, odometry.0.y_m],
        };
        let WatchdogVerdict::Stalled(for_s) = state.watchdog.observe(&sample, &limits) else {
            continue;
        };
        let doing = activity(&mission, &path, &request);
        let in_a_row = state.watchdog.recoveries_in_a_row();
        if in_a_row < config.max_recoveries {
            // Back off first when the guard can (the robot moves, and the replan starts
            // from elsewhere); it asks for the replan when done.
            let back_off = guard_off.is_none() && guard.is_some();
            tracing::warn!(
                "mission {:?}: no progress for {for_s:.1} s while {doing}: {} from \
                 ({:.2}, {:.2}) (recovery {} of {})",
                mission.kind,
                if back_off {
                    "backing off, then replanning"
                } else {
                    "replanning"
                },
                estimate.0.x_m,
                estimate.0.y_m,
                in_a_row + 1,
                config.max_recoveries
            );
            match guard.as_mut().filter(|_| back_off) {
                Some(g) => g.back_off_requested = true,
                None => replan_from_here(&mut path, progress, &mut request),
            }
            state.watchdog.recovering(clock.now_s);
        } else {
            let reason = format!(
                "no progress for {for_s:.0} s while {doing}, at ({:.2}, {:.2}), after {in_a_row} \
                 replans",
                estimate.0.x_m, estimate.0.y_m
            );
            tracing::warn!("mission {:?} failed: {reason}", mission.kind);
            mission.status = MissionStatus::Failed(reason);
            request.goal = None;
        }
    }
}
