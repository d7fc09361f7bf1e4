use bevy_ecs::prelude::Component;

/// A point to reach, m, with an optional heading to turn to there, rad.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Waypoint {
    /// x, m.
    pub x_m: f64,
    /// y, m.
    pub y_m: f64,
    /// Heading to hold on arrival, rad.
    pub heading_rad: Option<f64>,
}

/// How the path follower drives a path.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FollowMode {
    /// Stop, turn and drive straight to each waypoint in turn (rotate-translate-rotate).
    PointToPoint,
    /// Pure pursuit through the waypoints in order, stopping only at corners sharper than
    /// the pursuit's turn-in-place angle; heading only at the last one.
    PurePursuit,
    /// The fork's moves: straight ahead or back (whichever way the waypoint lies along the
    /// robot's heading at the start) to each waypoint, slowly, never turning in place
    /// (control.ron `fork_move`). The collision guard lets returns in the fork's box ahead
    /// (robot.ron `fork`) come as close as they are: the crate the fork is meant to meet.
    ForkMove,
}

/// The path the follower drives. A new `id` restarts the follower.
#[derive(Component, Clone, Debug, PartialEq)]
pub struct Path {
    /// Waypoints in the estimator's frame.
    pub waypoints: Vec<Waypoint>,
    /// How to drive them.
    pub mode: FollowMode,
    /// Identifies this path; the follower starts over when it changes.
    pub id: u64,
}

impl Default for Path {
    fn default() -> Self {
        Self {
            waypoints: Vec::new(),
            mode: FollowMode::PointToPoint,
            id: 0,
        }
    }
}

/// Where the follower is on the current path.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PathStatus {
    /// No path given.
    #[default]
    Idle,
    /// Driving.
    Following,
    /// The last waypoint (and its heading) was reached.
    Finished,
}

/// Progress of the path follower, readable by the mission.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct PathProgress {
    /// The path id this progress is about.
    pub path_id: u64,
    /// Index of the waypoint being driven to.
    pub waypoint: usize,
    /// Status.
    pub status: PathStatus,
}
