//! The true error at each waypoint the follower reaches (sim only: it reads the truth). For
//! every path the mission gives (`square`, `path`, `accuracy`, `speed`, planned legs), each
//! waypoint gets a record when the follower moves past it: the time, the true distance to it
//! then, the closest the true robot came to it while driving to it or on from it, and the
//! true heading's error where the waypoint names a heading. `summary.json`
//! `waypoint_arrivals` lists them.

use super::TruePose;
use crate::components::{Path, PathProgress, PathStatus, Robot};
use crate::geometry::wrap_angle;
use crate::resources::Clock;
use bevy_ecs::prelude::*;
use serde::Serialize;

/// At most this many arrivals are kept (a long exploration's legs); later ones are counted.
pub const MAX_ARRIVALS: usize = 2000;

/// One waypoint reached, against the truth.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct WaypointArrival {
    /// When the follower moved past it, s.
    pub time_s: f64,
    /// The path's id (a new path, a new id).
    pub path_id: u64,
    /// Its index on the path.
    pub index: usize,
    /// The waypoint, m (estimator frame, which is the world frame when the estimate is right).
    pub target_m: [f64; 2],
    /// The true distance to it then, m.
    pub true_error_m: f64,
    /// The least true distance to it while it or the next waypoint was driven to, m (pure
    /// pursuit moves past a waypoint before it comes closest).
    pub true_closest_m: f64,
    /// The true heading's error then, where the waypoint names a heading, rad.
    pub true_heading_error_rad: Option<f64>,
}

/// The arrivals so far, and the follower's place on the current path.
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct WaypointTruth {
    /// The records, in order.
    pub arrivals: Vec<WaypointArrival>,
    /// Arrivals past [`MAX_ARRIVALS`], not kept.
    pub dropped: u64,
    /// (path id, the first index not yet recorded, the least true distance to each
    /// waypoint of that path so far).
    cursor: Option<(u64, usize, Vec<f64>)>,
}

impl WaypointTruth {
    /// Take this tick: the truth, the follower's path and progress on it.
    pub fn update(
        &mut self,
        time_s: f64,
        truth: &crate::geometry::Pose2,
        path: &Path,
        progress: &PathProgress,
    ) {
        if progress.path_id != path.id || path.waypoints.is_empty() {
            return;
        }
        let n = path.waypoints.len();
        let new_path = self.cursor.as_ref().is_none_or(|(id, ..)| *id != path.id);
        if new_path {
            self.cursor = Some((path.id, 0, vec![f64::INFINITY; n]));
        }
        let Some((_, next, closest)) = self.cursor.as_mut() else {
            return;
        };
        let distance = |i: usize| {
            let w = &path.waypoints[i];
            (w.x_m - truth.x_m).hypot(w.y_m - truth.y_m)
        };
        let reached = if progress.status == PathStatus::Finished {
            n
        } else {
            progress.waypoint.min(n)
        };
        // The waypoint driven to and the one just passed.
        let (from, to) = (
            progress.waypoint.saturating_sub(1),
            progress.waypoint.min(n - 1),
        );
        for (i, c) in closest.iter_mut().enumerate().take(to + 1).skip(from) {
            *c = c.min(distance(i));
        }
        // A record's closest approach keeps improving while the next waypoint is driven to.
        for a in self.arrivals.iter_mut().rev().take(2) {
            if a.path_id == path.id && a.index < n {
                a.true_closest_m = a.true_closest_m.min(closest[a.index]);
            }
        }
        while *next < reached {
            let i = *next;
            let w = &path.waypoints[i];
            let record = WaypointArrival {
                time_s,
                path_id: path.id,
                index: i,
                target_m: [w.x_m, w.y_m],
                true_error_m: distance(i),
                true_closest_m: closest[i].min(distance(i)),
                true_heading_error_rad: w
                    .heading_rad
                    .map(|h| wrap_angle(truth.theta_rad - h).abs()),
            };
            if self.arrivals.len() < MAX_ARRIVALS {
                self.arrivals.push(record);
            } else {
                self.dropped += 1;
            }
            *next += 1;
        }
    }
}

/// Record: the truth at the waypoints reached this tick.
pub fn waypoint_truth_system(
    clock: Res<Clock>,
    mut truth: ResMut<WaypointTruth>,
    query: Query<(&TruePose, &Path, &PathProgress), With<Robot>>,
) {
    for (pose, path, progress) in &query {
        truth.update(clock.now_s, &pose.0, path, progress);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::{FollowMode, Waypoint};
    use crate::geometry::Pose2;

    fn path(id: u64) -> Path {
        Path {
            waypoints: vec![
                Waypoint {
                    x_m: 1.0,
                    y_m: 0.0,
                    heading_rad: None,
                },
                Waypoint {
                    x_m: 1.0,
                    y_m: 1.0,
                    heading_rad: Some(1.0),
                },
            ],
            mode: FollowMode::PointToPoint,
            id,
        }
    }

    fn progress(path_id: u64, waypoint: usize, status: PathStatus) -> PathProgress {
        PathProgress {
            path_id,
            waypoint,
            status,
        }
    }

    #[test]
    fn each_waypoint_gets_one_record_with_the_true_error_then_and_the_closest_approach() {
        let mut truth = WaypointTruth::default();
        let p = path(3);
        truth.update(
            0.0,
            &Pose2::new(0.0, 0.0, 0.0),
            &p,
            &progress(3, 0, PathStatus::Following),
        );
        truth.update(
            1.0,
            &Pose2::new(0.98, 0.0, 0.0),
            &p,
            &progress(3, 0, PathStatus::Following),
        );
        // Moved past waypoint 0 a little beyond it.
        truth.update(
            1.1,
            &Pose2::new(1.0, 0.05, 1.5),
            &p,
            &progress(3, 1, PathStatus::Following),
        );
        assert_eq!(truth.arrivals.len(), 1);
        let a = truth.arrivals[0];
        assert_eq!((a.index, a.path_id), (0, 3));
        assert!((a.true_error_m - 0.05).abs() < 1e-12);
        assert!((a.true_closest_m - 0.02).abs() < 1e-12);
        assert_eq!(a.true_heading_error_rad, None);
        // Finished at the last one, 0.1 rad off its heading; nothing recorded twice.
        for t in [5.0, 5.1] {
            truth.update(
                t,
                &Pose2::new(1.0, 1.0, 1.1),
                &p,
                &progress(3, 1, PathStatus::Finished),
            );
        }
        assert_eq!(truth.arrivals.len(), 2);
        let b = truth.arrivals[1];
        assert_eq!(b.index, 1);
        assert!(b.true_error_m < 1e-12);
        assert!((b.true_heading_error_rad.expect("a heading") - 0.1).abs() < 1e-9);
        // A new path starts over; progress on an old path id is ignored.
        truth.update(
            6.0,
            &Pose2::new(1.0, 1.0, 1.1),
            &path(4),
            &progress(3, 1, PathStatus::Finished),
        );
        assert_eq!(truth.arrivals.len(), 2);
    }
}
