//! `accuracy` and `speed`: the BotLab course's timed waypoint runs over `--waypoints`.
//!
//! * `accuracy` stops at every waypoint (turn, drive straight, stop; the waypoint's heading
//!   where it names one): the pose error at each is what counts.
//! * `speed` drives them point to point too, at the limits' full speed with braking curves,
//!   but turns to a heading only at the last one: the total time is what counts. Pure
//!   pursuit was slower: on maps/tour_drive_square.txt (SLAM, seed 1) it took 61.5 s against
//!   47.3 s, its cruise speed (0.25 m/s) below the limits' 0.3 m/s and every 90 degree
//!   corner a turn in place anyway.
//!
//! Each reports every waypoint's arrival time and the estimate's distance from it then, and
//! the total time; in the simulator `summary.json` `waypoint_arrivals` adds the truth.

use super::{MissionBehaviour, MissionInputs, MissionStep};
use crate::components::{FollowMode, Waypoint};
use crate::geometry::{Pose2, wrap_angle};

/// Which run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Course {
    /// Stop at each waypoint.
    Accuracy,
    /// Drive to them as fast as the limits allow, turning to a heading only at the last.
    Speed,
}

/// One waypoint reached, as the estimate saw it.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct CourseWaypoint {
    /// Its index in the waypoint file.
    pub index: usize,
    /// The waypoint, m.
    pub target_m: [f64; 2],
    /// When the follower moved past it, s.
    pub arrived_s: f64,
    /// From the start of the run to then, s.
    pub elapsed_s: f64,
    /// The estimate's distance from it then, m.
    pub estimate_error_m: f64,
    /// The estimated heading's error then, where the waypoint names a heading, deg.
    pub estimate_heading_error_deg: Option<f64>,
}

/// What `summary.json` says of a course run.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct CourseReport {
    /// Which run.
    pub course: Course,
    /// Each waypoint reached, in order.
    pub waypoints: Vec<CourseWaypoint>,
    /// When the robot set off, s.
    pub started_s: Option<f64>,
    /// From setting off to the last waypoint, s.
    pub total_time_s: Option<f64>,
    /// Driven (the estimate's path), m.
    pub distance_m: f64,
}

/// A timed run over the waypoints.
#[derive(Clone, Debug)]
pub struct CourseMission {
    waypoints: Vec<Waypoint>,
    last_position: Option<[f64; 2]>,
    report: CourseReport,
}

impl CourseMission {
    /// A run of `course` over `waypoints` (estimator frame).
    pub fn new(course: Course, waypoints: Vec<Waypoint>) -> Self {
        Self {
            waypoints,
            last_position: None,
            report: CourseReport {
                course,
                waypoints: Vec::new(),
                started_s: None,
                total_time_s: None,
                distance_m: 0.0,
            },
        }
    }

    fn record(&mut self, index: usize, inputs: &MissionInputs) {
        let Some(w) = self.waypoints.get(index) else {
            return;
        };
        let e = &inputs.estimate;
        self.report.waypoints.push(CourseWaypoint {
            index,
            target_m: [w.x_m, w.y_m],
            arrived_s: inputs.now_s,
            elapsed_s: inputs.now_s - self.report.started_s.unwrap_or(inputs.now_s),
            estimate_error_m: (w.x_m - e.x_m).hypot(w.y_m - e.y_m),
            estimate_heading_error_deg: w
                .heading_rad
                .map(|h| wrap_angle(e.theta_rad - h).to_degrees()),
        });
    }
}

impl MissionBehaviour for CourseMission {
    fn start(&mut self, start: Pose2) -> MissionStep {
        if self.waypoints.is_empty() {
            return MissionStep::Failed("no waypoints to run: --waypoints FILE".into());
        }
        self.last_position = Some([start.x_m, start.y_m]);
        let mut waypoints = self.waypoints.clone();
        if self.report.course == Course::Speed {
            let last = waypoints.len() - 1;
            for w in &mut waypoints[..last] {
                w.heading_rad = None;
            }
        }
        MissionStep::Follow {
            waypoints,
            mode: FollowMode::PointToPoint,
        }
    }

    fn update(&mut self, inputs: &MissionInputs) -> MissionStep {
        self.report.started_s.get_or_insert(inputs.now_s);
        let at = [inputs.estimate.x_m, inputs.estimate.y_m];
        if let Some(last) = self.last_position.replace(at) {
            self.report.distance_m += (at[0] - last[0]).hypot(at[1] - last[1]);
        }
        if inputs.path_status.is_none() {
            return MissionStep::Continue;
        }
        // Waypoints the follower has moved past (all of them once it has finished).
        let reached = if inputs.path_finished() {
            self.waypoints.len()
        } else {
            inputs.path_waypoint.min(self.waypoints.len())
        };
        while self.report.waypoints.len() < reached {
            let index = self.report.waypoints.len();
            self.record(index, inputs);
        }
        if inputs.path_finished() {
            let started = self.report.started_s.unwrap_or(inputs.now_s);
            self.report.total_time_s = Some(inputs.now_s - started);
            tracing::info!(
                "{:?} run: {} waypoints in {:.1} s, worst estimate error at one {:.3} m",
                self.report.course,
                self.waypoints.len(),
                inputs.now_s - started,
                self.report
                    .waypoints
                    .iter()
                    .map(|w| w.estimate_error_m)
                    .fold(0.0, f64::max)
            );
            return MissionStep::Succeeded;
        }
        MissionStep::Continue
    }

    fn goal(&self) -> Option<Waypoint> {
        self.waypoints.last().copied()
    }

    fn report(&self) -> Option<serde_json::Value> {
        serde_json::to_value(&self.report).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::PathStatus;
    use crate::config::{ConfigFile, PlannerConfig};

    fn inputs<'a>(
        planner: &'a PlannerConfig,
        now_s: f64,
        at: Pose2,
        waypoint: usize,
        status: PathStatus,
    ) -> MissionInputs<'a> {
        MissionInputs {
            now_s,
            estimate: at,
            path_status: Some(status),
            path_waypoint: waypoint,
            map: None,
            planner,
            plan: Default::default(),
            remaining_path_m: None,
            path_id: 1,
            safe_radius_m: 0.18,
            started_after_localizing: false,
            tags: &[],
            warehouse: None,
        }
    }

    fn course() -> Vec<Waypoint> {
        vec![
            Waypoint {
                x_m: 1.0,
                y_m: 0.0,
                heading_rad: None,
            },
            Waypoint {
                x_m: 1.0,
                y_m: 1.0,
                heading_rad: Some(1.5),
            },
        ]
    }

    #[test]
    fn accuracy_stops_at_each_and_reports_each_error_and_the_total_time() {
        let planner = PlannerConfig::embedded().expect("embedded planner.ron");
        let mut m = CourseMission::new(Course::Accuracy, course());
        let MissionStep::Follow { waypoints, mode } = m.start(Pose2::default()) else {
            panic!("a path");
        };
        assert_eq!((waypoints.len(), mode), (2, FollowMode::PointToPoint));
        let step = |m: &mut CourseMission, t, at, i, s| m.update(&inputs(&planner, t, at, i, s));
        use PathStatus::{Finished, Following};
        assert_eq!(
            step(&mut m, 1.0, Pose2::default(), 0, Following),
            MissionStep::Continue
        );
        assert_eq!(
            step(&mut m, 5.0, Pose2::new(0.99, 0.0, 0.0), 1, Following),
            MissionStep::Continue
        );
        assert_eq!(m.report.waypoints.len(), 1);
        assert!((m.report.waypoints[0].estimate_error_m - 0.01).abs() < 1e-9);
        assert_eq!(
            step(&mut m, 9.0, Pose2::new(1.0, 1.0, 1.4), 1, Finished),
            MissionStep::Succeeded
        );
        assert_eq!(m.report.total_time_s, Some(8.0));
        let last = m.report.waypoints[1];
        assert!(
            (last.estimate_heading_error_deg.expect("a heading") + 0.1f64.to_degrees()).abs()
                < 1e-9
        );
    }

    #[test]
    fn speed_turns_to_a_heading_only_at_the_last_waypoint() {
        let mut m = CourseMission::new(Course::Speed, {
            let mut c = course();
            c[0].heading_rad = Some(0.7);
            c
        });
        let MissionStep::Follow { waypoints, mode } = m.start(Pose2::default()) else {
            panic!("a path");
        };
        assert_eq!(mode, FollowMode::PointToPoint);
        let headings: Vec<Option<f64>> = waypoints.iter().map(|w| w.heading_rad).collect();
        assert_eq!(headings, vec![None, Some(1.5)]);
    }

    #[test]
    fn no_waypoints_fail_at_the_start() {
        let mut m = CourseMission::new(Course::Accuracy, Vec::new());
        assert!(matches!(m.start(Pose2::default()), MissionStep::Failed(_)));
    }
}
