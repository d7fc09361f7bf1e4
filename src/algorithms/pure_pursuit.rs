//! Pure-pursuit path following (Coulter, 1992): steer along the arc through a point one
//! lookahead distance ahead on the path.

use crate::geometry::{Pose2, point_segment_distance};
use serde::{Deserialize, Serialize};

/// Pure-pursuit tuning.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PurePursuitParams {
    /// Distance ahead on the path to the steering point, m.
    pub lookahead_m: f64,
    /// Cruise speed, m/s.
    pub cruise_speed_m_s: f64,
    /// The path is finished within this distance of its last point, m.
    pub goal_tolerance_m: f64,
    /// Speed ramps down linearly inside this distance of the last point, m.
    pub slow_down_radius_m: f64,
    /// Speed is divided by `1 + curvature_speed_gain * |curvature|` (m).
    pub curvature_speed_gain: f64,
    /// Steering points more than this off the nose are turned to in place first, rad.
    pub rotate_in_place_angle_rad: f64,
    /// Turn-rate gain while turning in place, (rad/s) per rad of heading error.
    pub rotate_gain: f64,
}

/// Progress along the path, kept between calls so the robot never steers back to a passed part.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PursuitProgress {
    /// Index of the segment the robot is on (segment i joins point i and i+1).
    pub segment: usize,
}

/// One pure-pursuit output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PursuitCommand {
    /// Desired forward speed, m/s.
    pub linear_m_s: f64,
    /// Desired turn rate, rad/s.
    pub angular_rad_s: f64,
    /// The steering point, world frame, m.
    pub target: (f64, f64),
    /// Within the goal tolerance of the last point.
    pub finished: bool,
}

/// One pure-pursuit step on `path` (world points, m) from `pose`.
pub fn pure_pursuit(
    pose: &Pose2,
    path: &[(f64, f64)],
    progress: &mut PursuitProgress,
    params: &PurePursuitParams,
) -> PursuitCommand {
    let robot = (pose.x_m, pose.y_m);
    let Some(&last) = path.last() else {
        return stop(robot, true);
    };
    let to_goal = (last.0 - robot.0).hypot(last.1 - robot.1);
    if to_goal <= params.goal_tolerance_m {
        return stop(last, true);
    }
    // Advance along the path to the closest segment from the current one on (no going back).
    let segments = path.len().saturating_sub(1);
    if segments > 0 {
        let mut best = progress.segment.min(segments - 1);
        let mut best_distance = point_segment_distance(robot, path[best], path[best + 1]);
        for i in best + 1..segments {
            let d = point_segment_distance(robot, path[i], path[i + 1]);
            if d < best_distance {
                best = i;
                best_distance = d;
            }
        }
        progress.segment = best;
    }
    let target = lookahead_point(robot, path, progress.segment, params.lookahead_m);
    let (lx, ly) = pose.to_local(target.0, target.1);
    let bearing = ly.atan2(lx);
    if bearing.abs() > params.rotate_in_place_angle_rad {
        return PursuitCommand {
            linear_m_s: 0.0,
            angular_rad_s: params.rotate_gain * bearing,
            target,
            finished: false,
        };
    }
    let chord2 = lx * lx + ly * ly;
    let curvature = if chord2 > 1e-12 {
        2.0 * ly / chord2
    } else {
        0.0
    };
    let ramp = if params.slow_down_radius_m > 0.0 {
        (to_goal / params.slow_down_radius_m).min(1.0)
    } else {
        1.0
    };
    let speed =
        params.cruise_speed_m_s * ramp / (1.0 + params.curvature_speed_gain * curvature.abs());
    PursuitCommand {
        linear_m_s: speed,
        angular_rad_s: speed * curvature,
        target,
        finished: false,
    }
}

fn stop(target: (f64, f64), finished: bool) -> PursuitCommand {
    PursuitCommand {
        linear_m_s: 0.0,
        angular_rad_s: 0.0,
        target,
        finished,
    }
}

/// The first point on the path, from segment `start` on, at `lookahead_m` from the robot;
/// the last point when the whole rest of the path is closer; and when the robot is off the
/// path by more than the lookahead, the end of its current segment (rejoin, never skip).
fn lookahead_point(
    robot: (f64, f64),
    path: &[(f64, f64)],
    start: usize,
    lookahead_m: f64,
) -> (f64, f64) {
    for i in start..path.len().saturating_sub(1) {
        let (a, b) = (path[i], path[i + 1]);
        // Solve |a + t (b - a) - robot| = L for the larger t in [0, 1].
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let (fx, fy) = (a.0 - robot.0, a.1 - robot.1);
        let qa = dx * dx + dy * dy;
        if qa <= 0.0 {
            continue;
        }
        let qb = 2.0 * (fx * dx + fy * dy);
        let qc = fx * fx + fy * fy - lookahead_m * lookahead_m;
        let discriminant = qb * qb - 4.0 * qa * qc;
        if discriminant < 0.0 {
            continue;
        }
        let t = (-qb + discriminant.sqrt()) / (2.0 * qa);
        if (0.0..=1.0).contains(&t) {
            return (a.0 + t * dx, a.1 + t * dy);
        }
    }
    let last = path.last().copied().unwrap_or(robot);
    if (last.0 - robot.0).hypot(last.1 - robot.1) <= lookahead_m {
        last
    } else {
        path.get(start + 1).copied().unwrap_or(last)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PARAMS: PurePursuitParams = PurePursuitParams {
        lookahead_m: 0.2,
        cruise_speed_m_s: 0.25,
        goal_tolerance_m: 0.02,
        slow_down_radius_m: 0.2,
        curvature_speed_gain: 0.2,
        rotate_in_place_angle_rad: 1.2,
        rotate_gain: 2.0,
    };

    #[test]
    fn on_a_straight_path_drives_straight() {
        let path = [(0.0, 0.0), (2.0, 0.0)];
        let cmd = pure_pursuit(
            &Pose2::default(),
            &path,
            &mut PursuitProgress::default(),
            &PARAMS,
        );
        assert!((cmd.linear_m_s - 0.25).abs() < 1e-12 && cmd.angular_rad_s.abs() < 1e-12);
        assert!((cmd.target.0 - 0.2).abs() < 1e-12);
    }

    #[test]
    fn steers_toward_a_path_to_the_left() {
        let path = [(0.0, 0.1), (2.0, 0.1)];
        let cmd = pure_pursuit(
            &Pose2::default(),
            &path,
            &mut PursuitProgress::default(),
            &PARAMS,
        );
        assert!(cmd.angular_rad_s > 0.0);
    }

    #[test]
    fn target_behind_turns_in_place_and_goal_finishes() {
        let path = [(0.0, 0.0), (-1.0, 0.0)];
        let cmd = pure_pursuit(
            &Pose2::default(),
            &path,
            &mut PursuitProgress::default(),
            &PARAMS,
        );
        assert_eq!(cmd.linear_m_s, 0.0);
        assert!(cmd.angular_rad_s.abs() > 1.0);
        let done = pure_pursuit(
            &Pose2::new(-0.99, 0.0, 0.0),
            &path,
            &mut PursuitProgress::default(),
            &PARAMS,
        );
        assert!(done.finished);
        let empty = pure_pursuit(
            &Pose2::default(),
            &[],
            &mut PursuitProgress::default(),
            &PARAMS,
        );
        assert!(empty.finished);
    }

    #[test]
    fn far_from_the_path_it_heads_for_the_current_segment_not_the_end() {
        let path = [(0.0, 1.0), (1.0, 1.0), (1.0, 2.0)];
        let cmd = pure_pursuit(
            &Pose2::default(),
            &path,
            &mut PursuitProgress::default(),
            &PARAMS,
        );
        assert_eq!(cmd.target, (1.0, 1.0), "rejoins at the end of segment 0");
    }

    #[test]
    fn simulated_unicycle_follows_an_l_path_closely() {
        let path = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)];
        let mut pose = Pose2::default();
        let mut progress = PursuitProgress::default();
        let dt = 0.02;
        let mut worst: f64 = 0.0;
        for _ in 0..2000 {
            let cmd = pure_pursuit(&pose, &path, &mut progress, &PARAMS);
            if cmd.finished {
                break;
            }
            let mid = pose.theta_rad + 0.5 * cmd.angular_rad_s * dt;
            pose = Pose2::new(
                pose.x_m + cmd.linear_m_s * dt * mid.cos(),
                pose.y_m + cmd.linear_m_s * dt * mid.sin(),
                pose.theta_rad + cmd.angular_rad_s * dt,
            );
            worst = worst.max(crate::geometry::point_polyline_distance(
                (pose.x_m, pose.y_m),
                &path,
            ));
        }
        assert!(
            pose.distance_to(&Pose2::new(1.0, 1.0, 0.0)) <= 0.02,
            "{pose:?}"
        );
        assert!(worst < 0.1, "max deviation {worst}");
    }
}
