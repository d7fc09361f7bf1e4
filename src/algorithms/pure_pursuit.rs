//! Pure-pursuit path following (Coulter, 1992): steer along the arc through a point one
//! lookahead distance ahead on the path.

use crate::geometry::{Pose2, point_segment_distance, wrap_angle};
use serde::{Deserialize, Serialize};

/// Pure-pursuit tuning.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PurePursuitParams {
    /// Distance ahead on the path to the steering point, m.
    pub lookahead_m: f64,
    /// Cruise speed, m/s.
    pub cruise_speed_m_s: f64,
    /// The path is finished within this distance of its last point (on its last segment),
    /// and a sharp corner is reached within this distance of it, m.
    pub goal_tolerance_m: f64,
    /// Speed ramps down linearly inside this path length before the last point or a sharp
    /// corner, m.
    pub slow_down_radius_m: f64,
    /// Speed is divided by `1 + curvature_speed_gain * |curvature|` (m).
    pub curvature_speed_gain: f64,
    /// Steering points more than this off the nose are turned to in place first; corners
    /// turning by more than this are stop points (driven onto, then turned in place), rad.
    pub rotate_in_place_angle_rad: f64,
    /// Turn-rate gain while turning in place, (rad/s) per rad of heading error.
    pub rotate_gain: f64,
}

/// Progress along the path, kept between calls so the robot drives the segments in order.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PursuitProgress {
    /// Index of the segment the robot is on (segment i joins point i and i+1). It only moves
    /// forward, one segment at a time, once the robot has driven the current one.
    pub segment: usize,
    /// Turning in place towards the steering point (until it is nearly dead ahead).
    pub turning_in_place: bool,
}

/// A turn in place goes on until the steering point is this close to dead ahead, rad: leaving
/// it at the entry angle would start an arc that swings off the path.
const TURN_IN_PLACE_DONE_RAD: f64 = 0.05;

/// One pure-pursuit output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PursuitCommand {
    /// Desired forward speed, m/s.
    pub linear_m_s: f64,
    /// Desired turn rate, rad/s.
    pub angular_rad_s: f64,
    /// The steering point, world frame, m.
    pub target: (f64, f64),
    /// On the last segment and within the goal tolerance of its end (or past it).
    pub finished: bool,
}

/// Segments shorter than this are points, m: they have no direction and are skipped.
const DEGENERATE_SEGMENT_M: f64 = 1e-9;

/// One pure-pursuit step on `path` (world points, m) from `pose`.
///
/// The path is driven segment by segment in order (`progress`), so a path that passes the
/// same place twice (a loop back to the start, a figure eight, a there-and-back) is driven
/// whole. Corners that turn by more than `rotate_in_place_angle_rad` are stop points: the
/// robot drives onto them, turns in place and goes on, rather than turning off the path.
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
    let to_goal = distance(robot, last);
    let segments = path.len() - 1;
    let (target, remaining_m) = if segments == 0 {
        if to_goal <= params.goal_tolerance_m {
            return stop(last, true);
        }
        (last, to_goal)
    } else {
        advance(robot, path, progress, params);
        let segment = progress.segment;
        if segment == segments - 1 {
            let t = projection(robot, path[segment], last);
            // Past the end within the lookahead: the caller's final approach closes in.
            if to_goal <= params.goal_tolerance_m || (t >= 1.0 && to_goal <= params.lookahead_m) {
                return stop(last, true);
            }
        }
        let stop_point = next_stop_point(path, segment, params.rotate_in_place_angle_rad);
        (
            lookahead_point(robot, path, segment, stop_point, params.lookahead_m),
            remaining_to(robot, path, segment, stop_point),
        )
    };
    let (lx, ly) = pose.to_local(target.0, target.1);
    let bearing = ly.atan2(lx);
    let exit_turn_rad = TURN_IN_PLACE_DONE_RAD.min(params.rotate_in_place_angle_rad);
    progress.turning_in_place = if progress.turning_in_place {
        bearing.abs() > exit_turn_rad
    } else {
        bearing.abs() > params.rotate_in_place_angle_rad
    };
    if progress.turning_in_place {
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
    // Slow down towards the next point the robot must stop on (a sharp corner or the end).
    let ramp = if params.slow_down_radius_m > 0.0 {
        (remaining_m / params.slow_down_radius_m).min(1.0)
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

fn distance(a: (f64, f64), b: (f64, f64)) -> f64 {
    (b.0 - a.0).hypot(b.1 - a.1)
}

/// Where `p` projects on the line through `a` and `b`: 0 at `a`, 1 at `b` (unclamped).
fn projection(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    if len2 <= DEGENERATE_SEGMENT_M * DEGENERATE_SEGMENT_M {
        return 1.0;
    }
    ((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2
}

/// Direction of the first segment from `from` on that is not a point, rad.
fn direction_from(path: &[(f64, f64)], from: usize) -> Option<f64> {
    (from..path.len().saturating_sub(1)).find_map(|i| {
        let (a, b) = (path[i], path[i + 1]);
        (distance(a, b) > DEGENERATE_SEGMENT_M).then(|| (b.1 - a.1).atan2(b.0 - a.0))
    })
}

/// True when the path turns at the end of segment `segment` by more than `sharp_rad`.
fn is_sharp_corner(path: &[(f64, f64)], segment: usize, sharp_rad: f64) -> bool {
    match (
        direction_from(path, segment),
        direction_from(path, segment + 1),
    ) {
        (Some(incoming), Some(outgoing)) => wrap_angle(outgoing - incoming).abs() > sharp_rad,
        _ => false,
    }
}

/// Index of the first point from the end of `segment` on that the robot must stop on: the
/// end of a sharp corner, or the last point.
fn next_stop_point(path: &[(f64, f64)], segment: usize, sharp_rad: f64) -> usize {
    let last_segment = path.len() - 2;
    (segment..last_segment)
        .find(|&i| is_sharp_corner(path, i, sharp_rad))
        .unwrap_or(last_segment)
        + 1
}

/// Move `progress` on past the segments the robot has driven: a segment is done when the
/// robot is past its end, or at a sharp corner within the goal tolerance of it, or at a
/// gentle corner nearer the next segment than this one (pure pursuit cuts those corners).
/// Only the next segment is ever compared, so a later part of the path that passes near the
/// robot (a loop, a crossing) is never jumped to.
fn advance(
    robot: (f64, f64),
    path: &[(f64, f64)],
    progress: &mut PursuitProgress,
    params: &PurePursuitParams,
) {
    let segments = path.len() - 1;
    progress.segment = progress.segment.min(segments - 1);
    while progress.segment + 1 < segments {
        let i = progress.segment;
        let (a, b) = (path[i], path[i + 1]);
        let done = distance(a, b) <= DEGENERATE_SEGMENT_M
            || projection(robot, a, b) >= 1.0
            || if is_sharp_corner(path, i, params.rotate_in_place_angle_rad) {
                distance(robot, b) <= params.goal_tolerance_m
            } else {
                distance(robot, b) <= params.lookahead_m
                    && point_segment_distance(robot, b, path[i + 2])
                        < point_segment_distance(robot, a, b)
            };
        if !done {
            break;
        }
        progress.segment += 1;
    }
}

/// Path length from the robot's place on `segment` to point `stop_point`, and at least the
/// straight distance to it, m.
fn remaining_to(robot: (f64, f64), path: &[(f64, f64)], segment: usize, stop_point: usize) -> f64 {
    let (a, b) = (path[segment], path[segment + 1]);
    let along = (1.0 - projection(robot, a, b).clamp(0.0, 1.0)) * distance(a, b)
        + path[segment + 1..=stop_point]
            .windows(2)
            .map(|w| distance(w[0], w[1]))
            .sum::<f64>();
    along.max(distance(robot, path[stop_point]))
}

/// The steering point: the first point at `lookahead_m` from the robot on the path from
/// segment `start` up to point `stop_point`, searched no further than twice the lookahead
/// along the path; the stop point when the rest up to it is closer; and when the robot is off
/// the path by more than the lookahead, the end of its current segment (rejoin, never skip).
fn lookahead_point(
    robot: (f64, f64),
    path: &[(f64, f64)],
    start: usize,
    stop_point: usize,
    lookahead_m: f64,
) -> (f64, f64) {
    let mut ahead_m = 0.0;
    for i in start..stop_point {
        let (a, b) = (path[i], path[i + 1]);
        if i == start {
            ahead_m = -projection(robot, a, b).clamp(0.0, 1.0) * distance(a, b);
        } else if ahead_m > 2.0 * lookahead_m {
            break;
        }
        ahead_m += distance(a, b);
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
    let stop = path[stop_point];
    if distance(robot, stop) <= lookahead_m {
        stop
    } else {
        path[start + 1]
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

    /// What driving `path` from `start` with a unicycle under pure pursuit did.
    struct Drive {
        end: Pose2,
        finished: bool,
        /// The trace, one pose per step.
        trace: Vec<Pose2>,
        distance_m: f64,
    }

    fn drive(path: &[(f64, f64)], start: Pose2) -> Drive {
        let mut pose = start;
        let mut progress = PursuitProgress::default();
        let dt = 0.02;
        let (mut trace, mut distance_m, mut finished) = (vec![pose], 0.0, false);
        for _ in 0..20_000 {
            let cmd = pure_pursuit(&pose, path, &mut progress, &PARAMS);
            if cmd.finished {
                finished = true;
                break;
            }
            let mid = pose.theta_rad + 0.5 * cmd.angular_rad_s * dt;
            pose = Pose2::new(
                pose.x_m + cmd.linear_m_s * dt * mid.cos(),
                pose.y_m + cmd.linear_m_s * dt * mid.sin(),
                pose.theta_rad + cmd.angular_rad_s * dt,
            );
            distance_m += cmd.linear_m_s.abs() * dt;
            trace.push(pose);
        }
        Drive {
            end: pose,
            finished,
            trace,
            distance_m,
        }
    }

    fn polyline_length(path: &[(f64, f64)]) -> f64 {
        path.windows(2).map(|w| distance(w[0], w[1])).sum()
    }

    /// How many of `waypoints` the trace came within `bound_m` of, in order (each one only
    /// counts after the one before it was reached).
    fn reached_in_order(trace: &[Pose2], waypoints: &[(f64, f64)], bound_m: f64) -> usize {
        let mut next = 0;
        for pose in trace {
            while next < waypoints.len()
                && distance((pose.x_m, pose.y_m), waypoints[next]) <= bound_m
            {
                next += 1;
            }
        }
        next
    }

    /// The distance driven is the path's length, short by at most twice the goal tolerance at
    /// each of `stops` points the robot stops on: it counts as there within the tolerance, and
    /// at a reversal the way back then starts that much early too.
    fn assert_driven_length(driven_m: f64, length_m: f64, stops: u32) {
        let shortest = length_m - 2.0 * f64::from(stops) * PARAMS.goal_tolerance_m - 0.01;
        assert!(
            (shortest..=length_m + 0.02).contains(&driven_m),
            "drove {driven_m} m of a {length_m} m path"
        );
    }

    fn worst_deviation(trace: &[Pose2], path: &[(f64, f64)]) -> f64 {
        trace
            .iter()
            .map(|p| crate::geometry::point_polyline_distance((p.x_m, p.y_m), path))
            .fold(0.0, f64::max)
    }

    #[test]
    fn a_closed_loop_is_driven_whole_not_finished_at_the_start() {
        let path = [(0.0, 0.0), (0.5, 0.0), (0.5, 0.5), (0.0, 0.5), (0.0, 0.0)];
        let first = pure_pursuit(
            &Pose2::default(),
            &path,
            &mut PursuitProgress::default(),
            &PARAMS,
        );
        assert!(!first.finished, "standing on the last point is not the end");
        assert!(first.linear_m_s > 0.0, "and the robot sets off: {first:?}");
        let run = drive(&path, Pose2::default());
        assert!(run.finished);
        assert_eq!(reached_in_order(&run.trace, &path[1..], 0.03), 4);
        assert!(
            run.end.distance_to(&Pose2::default()) <= 0.02,
            "{:?}",
            run.end
        );
        assert_driven_length(run.distance_m, 2.0, 4);
        let worst = worst_deviation(&run.trace, &path);
        assert!(worst < 0.03, "max deviation {worst}");
    }

    #[test]
    fn there_and_back_reaches_the_far_end_before_turning() {
        let path = [(0.0, 0.0), (1.0, 0.0), (0.0, 0.0)];
        let run = drive(&path, Pose2::default());
        assert!(run.finished);
        assert_eq!(reached_in_order(&run.trace, &path[1..], 0.03), 2);
        assert!(run.end.distance_to(&Pose2::default()) <= 0.02);
        assert_driven_length(run.distance_m, 2.0, 2);
        assert!(worst_deviation(&run.trace, &path) < 0.03);
    }

    #[test]
    fn a_figure_eight_is_driven_through_its_crossing_in_order() {
        // Lemniscate of Gerono: crosses itself at the origin, where it starts and ends.
        let n = 32;
        let path: Vec<(f64, f64)> = (0..=n)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / n as f64;
                (0.8 * t.sin(), 0.8 * t.sin() * t.cos())
            })
            .collect();
        let run = drive(&path, Pose2::new(0.0, 0.0, std::f64::consts::FRAC_PI_4));
        assert!(run.finished);
        let reached = reached_in_order(&run.trace, &path[1..], 0.05);
        assert_eq!(reached, n, "waypoints reached in order");
        let length = polyline_length(&path);
        assert!(
            (run.distance_m - length).abs() < 0.03 * length,
            "drove {} m of {length} m",
            run.distance_m
        );
        let worst = worst_deviation(&run.trace, &path);
        assert!(worst < 0.05, "max deviation {worst}");
    }

    #[test]
    fn a_later_segment_passing_near_the_robot_is_not_jumped_to() {
        // The robot is 3 cm off segment 0, early on it; the loop's last segment runs right
        // through the robot's place.
        let path = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.1, 1.0), (0.1, 0.0)];
        let mut progress = PursuitProgress::default();
        let cmd = pure_pursuit(&Pose2::new(0.1, 0.03, 0.0), &path, &mut progress, &PARAMS);
        assert_eq!(progress.segment, 0);
        assert!(!cmd.finished);
        assert!(cmd.target.1.abs() < 1e-12 && cmd.target.0 > 0.1, "{cmd:?}");
    }

    #[test]
    fn simulated_unicycle_follows_an_l_path_closely() {
        let path = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)];
        let run = drive(&path, Pose2::default());
        assert!(run.finished);
        assert!(
            run.end.distance_to(&Pose2::new(1.0, 1.0, 0.0)) <= 0.02,
            "{:?}",
            run.end
        );
        let worst = worst_deviation(&run.trace, &path);
        assert!(worst < 0.1, "max deviation {worst}");
    }
}
