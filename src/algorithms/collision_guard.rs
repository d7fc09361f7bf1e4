//! The collision guard: the largest share of a velocity command that keeps the robot's disc
//! clear of every lidar return it has seen lately.
//!
//! The command (v, w) is simulated as the robot would drive it: held for `horizon_s`, then
//! braked to a full stop at the acceleration limits, both speeds together so that the centre
//! stays on the command's arc (radius v / w). Scaling v and w by the same fraction keeps that
//! arc, so a smaller fraction drives a prefix of it: the guard finds the arc length at which
//! the disc would first touch a return (a closed form per point: a line or a circle against a
//! circle, no time stepping) and solves for the fraction that stops short of it.
//!
//! Unlike Nav2's collision monitor (stop and slow-down polygons, an "approach" footprint stepped
//! through time) there is nothing to configure for safety: the disc is the robot's radius plus
//! a margin, the braking is control.ron's own limits.
//!
//! The returns come from [`ReturnMemory`]: every return of the last `memory_s` in the
//! odometry frame, so that a wall seen a moment ago is not forgotten when it comes inside the
//! lidar's minimum range. Odometry only: the guard never reads an estimate, so it keeps the
//! robot off the walls whatever an estimator believes.

use crate::algorithms::motion::VelocityLimits;
use crate::geometry::Pose2;
use std::collections::VecDeque;
use std::f64::consts::TAU;

/// Below this guarded forward speed the guard stops instead (m/s): creeping at a few mm/s
/// towards a return only hides that the robot is blocked.
pub const MIN_GUARDED_SPEED_M_S: f64 = 0.01;

/// A remembered return within this distance of the robot's centre is kept past its age: the
/// lidar cannot see it again there (the RPLidar A1 measures from 0.15 m), and dropping it would
/// let the robot drive into it. It ages out once the robot has moved away.
pub const BLIND_RANGE_M: f64 = 0.2;

/// What the guard needs to know of the robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuardParams {
    /// The robot's disc, m.
    pub robot_radius_m: f64,
    /// Clearance kept beyond the disc, m.
    pub margin_m: f64,
    /// The command is simulated held this long before braking, s.
    pub horizon_s: f64,
    /// Speed and acceleration limits (control.ron `limits`): braking, and how far the fastest
    /// command reaches.
    pub limits: VelocityLimits,
}

impl GuardParams {
    /// The disc kept clear: robot radius plus margin, m.
    pub fn guard_radius_m(&self) -> f64 {
        self.robot_radius_m + self.margin_m
    }

    /// Arc length the centre travels under (v, w): held for the horizon, then braked to a stop
    /// with both speeds reaching zero together, m. 0 for a turn in place.
    pub fn reach_m(&self, command: (f64, f64)) -> f64 {
        let v = command.0.abs();
        v * self.horizon_s + 0.5 * v * self.stop_time_s(command)
    }

    /// Time to brake (v, w) to zero at the acceleration limits, both together, s.
    fn stop_time_s(&self, command: (f64, f64)) -> f64 {
        (command.0.abs() / self.limits.max_linear_accel_m_s2.max(1e-9))
            .max(command.1.abs() / self.limits.max_angular_accel_rad_s2.max(1e-9))
    }

    /// Returns further than this from the robot cannot matter before the next scans see them
    /// again: the fastest command's reach plus the guard radius, with room to spare, m.
    pub fn memory_radius_m(&self) -> f64 {
        let fastest = self.reach_m((self.limits.max_linear_m_s, self.limits.max_angular_rad_s));
        (2.0 * (fastest + self.guard_radius_m())).max(1.0)
    }

    /// The clearance threshold for a robot whose closest return is `closest_m` from its
    /// centre: the guard radius, or inside it today's clearance (so that a robot too close to
    /// a wall may turn, back away or drive along it, but not come closer; no tolerance, which
    /// would let it creep in tick by tick).
    #[cfg(test)]
    fn threshold_m(&self, closest_m: f64) -> f64 {
        self.guard_radius_m().min(closest_m)
    }
}

/// The guard's answer for one command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuardVerdict {
    /// Share of the command that is safe, in [0, 1]: scale v and w by it.
    pub fraction: f64,
    /// The closest return to the robot's centre among the points given, m (infinite: none).
    pub closest_return_m: f64,
    /// How far along the command's arc the disc may go, m (infinite: nothing in the way).
    pub safe_arc_m: f64,
}

impl GuardVerdict {
    /// The whole command, nothing near.
    pub const CLEAR: GuardVerdict = GuardVerdict {
        fraction: 1.0,
        closest_return_m: f64::INFINITY,
        safe_arc_m: f64::INFINITY,
    };
}

/// The largest safe fraction of `command` (v m/s, w rad/s) given the returns `points` (robot
/// frame: x forward, y left, m, relative to the centre of the disc).
///
/// A point outside the guard radius must stay outside it along the whole simulated motion;
/// when a point is already inside, no point may come closer than the closest is now. So turning in
/// place, which moves no point, is always allowed, and so is backing away from a wall the robot
/// is too close to. A non-finite command is refused (fraction 0).
pub fn safe_fraction(
    points: &[(f64, f64)],
    command: (f64, f64),
    params: &GuardParams,
) -> GuardVerdict {
    let (v, w) = command;
    let closest_sq = points
        .iter()
        .fold(f64::INFINITY, |m, &(x, y)| m.min(x * x + y * y));
    let closest_return_m = closest_sq.sqrt();
    if !(v.is_finite() && w.is_finite()) {
        return GuardVerdict {
            fraction: 0.0,
            closest_return_m,
            safe_arc_m: 0.0,
        };
    }
    if v == 0.0 {
        // The centre does not move: no return comes closer.
        return GuardVerdict {
            closest_return_m,
            ..GuardVerdict::CLEAR
        };
    }
    // Squared without a square root's round trip, so that the closest point is exactly on
    // the threshold and takes the "inside" branch below.
    let threshold_sq = params.guard_radius_m().powi(2).min(closest_sq);
    let threshold = threshold_sq.sqrt();
    let full_reach = params.reach_m(command);
    // A point further than this from the centre cannot be touched by the whole motion.
    let relevant_sq = (full_reach + threshold).powi(2);
    // Mirror the problem so that the robot drives forward and turns left: backing up is
    // driving forward with x mirrored (and the turn reversed), a right turn is a left turn
    // with y mirrored.
    let sx = v.signum();
    let w_fwd = w * sx;
    let sy = if w_fwd < 0.0 { -1.0 } else { 1.0 };
    let v = v.abs();
    let w = w_fwd.abs();
    // Radius of the arc; beyond 1 km the arc is a line to within microns over a metre.
    let rho = if w > 0.0 { v / w } else { f64::INFINITY };
    let mut safe_arc_m = f64::INFINITY;
    if rho > 1e3 {
        for &(px, py) in points {
            let (px, py) = (px * sx, py * sy);
            let d_sq = px * px + py * py;
            if d_sq > relevant_sq {
                continue;
            }
            let contact = if d_sq <= threshold_sq {
                // Inside (or on the threshold): moving along +x brings it closer iff it is ahead.
                if px > 0.0 { 0.0 } else { f64::INFINITY }
            } else if py * py >= threshold_sq {
                f64::INFINITY
            } else {
                let entry = px - (threshold_sq - py * py).sqrt();
                if entry >= 0.0 { entry } else { f64::INFINITY }
            };
            safe_arc_m = safe_arc_m.min(contact);
        }
    } else {
        // The centre runs on the circle of radius rho about (0, rho), at angle phi from the
        // start: c(phi) = (rho sin phi, rho (1 - cos phi)). A point at distance D from the
        // circle's centre and angle psi on the same parametrisation is at distance^2
        // rho^2 + D^2 - 2 rho D cos(phi - psi) from the disc's centre.
        let inner_sq = if rho > threshold {
            (rho - threshold).powi(2)
        } else {
            -1.0
        };
        let outer_sq = (rho + threshold).powi(2);
        for &(px, py) in points {
            let (px, py) = (px * sx, py * sy);
            let d_sq = px * px + py * py;
            if d_sq > relevant_sq {
                continue;
            }
            let (qx, qy) = (px, py - rho);
            let big_d_sq = qx * qx + qy * qy;
            let inside = d_sq <= threshold_sq;
            if !inside && (big_d_sq <= inner_sq || big_d_sq >= outer_sq) {
                // Off the band the disc sweeps.
                continue;
            }
            let psi = qx.atan2(-qy);
            let phi = if inside {
                // Must not come closer: the distance falls at once iff psi is in (0, pi];
                // otherwise it grows and comes back to today's at phi = 2 pi + 2 psi.
                if psi > 0.0 { 0.0 } else { TAU + 2.0 * psi }
            } else {
                let big_d = big_d_sq.sqrt();
                let k = (rho * rho + big_d_sq - threshold_sq) / (2.0 * rho * big_d);
                if k >= 1.0 {
                    continue;
                }
                let alpha = k.max(-1.0).acos();
                (psi - alpha).rem_euclid(TAU)
            };
            safe_arc_m = safe_arc_m.min(phi * rho);
        }
    }
    let fraction = if safe_arc_m >= full_reach {
        1.0
    } else {
        // reach(s) = s v H + s^2 v T_stop / 2: the positive root of reach(s) = safe_arc.
        let a = 0.5 * v * params.stop_time_s((v, w));
        let b = v * params.horizon_s;
        let s = if a > 0.0 {
            (-b + (b * b + 4.0 * a * safe_arc_m).sqrt()) / (2.0 * a)
        } else if b > 0.0 {
            safe_arc_m / b
        } else {
            0.0
        };
        let s = s.clamp(0.0, 1.0);
        if s * v < MIN_GUARDED_SPEED_M_S {
            0.0
        } else {
            s
        }
    };
    GuardVerdict {
        fraction,
        closest_return_m,
        safe_arc_m,
    }
}

/// How far the disc may drive straight, forward (`forward`) or backwards, before it would break
/// the guard's rule for the returns `points` (robot frame), m: a return outside the guard
/// radius must stay outside it, and none may come closer than the closest is now (the rule of
/// [`safe_fraction`], without its reach limit). Infinite: nothing in the way.
pub fn straight_free_m(points: &[(f64, f64)], forward: bool, guard_radius_m: f64) -> f64 {
    let closest_sq = points
        .iter()
        .fold(f64::INFINITY, |m, &(x, y)| m.min(x * x + y * y));
    let threshold_sq = guard_radius_m.powi(2).min(closest_sq);
    let sx = if forward { 1.0 } else { -1.0 };
    points.iter().fold(f64::INFINITY, |free, &(px, py)| {
        let px = px * sx;
        let contact = if px * px + py * py <= threshold_sq {
            if px > 0.0 { 0.0 } else { f64::INFINITY }
        } else if py * py >= threshold_sq {
            f64::INFINITY
        } else {
            let entry = px - (threshold_sq - py * py).sqrt();
            if entry >= 0.0 { entry } else { f64::INFINITY }
        };
        free.min(contact)
    })
}

/// Which way a blocked robot backs off (true: forward): the way `preferred_forward` says (away
/// from the nearest returns) when that way is free for `distance_m`, else the way with more
/// free room, so that a back-off is not itself stopped at once while the other way is open.
pub fn back_off_forward(
    points: &[(f64, f64)],
    preferred_forward: bool,
    distance_m: f64,
    guard_radius_m: f64,
) -> bool {
    let preferred = straight_free_m(points, preferred_forward, guard_radius_m);
    if preferred >= distance_m {
        return preferred_forward;
    }
    let other = straight_free_m(points, !preferred_forward, guard_radius_m);
    if other > preferred {
        !preferred_forward
    } else {
        preferred_forward
    }
}

/// Points along the arc that (v, w) drives for `length_m`, robot frame, start included: for
/// drawing the prediction. `n` segments (at least 1).
pub fn arc_points(
    command: (f64, f64),
    length_m: f64,
    n: usize,
) -> impl Iterator<Item = (f64, f64)> {
    let (v, w) = command;
    let n = n.max(1);
    let dir = if v < 0.0 { -1.0 } else { 1.0 };
    // Heading change per metre driven along the arc.
    let curvature = if v != 0.0 { w / v.abs() } else { 0.0 };
    (0..=n).map(move |i| {
        let s = length_m * i as f64 / n as f64;
        let turn = curvature * s;
        if turn.abs() < 1e-9 {
            (dir * s, 0.0)
        } else {
            let rho = 1.0 / curvature;
            (dir * rho * turn.sin(), rho * (1.0 - turn.cos()))
        }
    })
}

/// One remembered return, odometry frame.
#[derive(Clone, Copy, Debug, PartialEq)]
struct RememberedReturn {
    x_m: f64,
    y_m: f64,
    time_s: f64,
}

/// Recent lidar returns in the odometry frame: each beam placed from the odometry pose at its
/// own time, so that, carried along by odometry, they stand where the walls are relative to
/// the robot now. Buffers are reused: after the first seconds nothing is allocated.
#[derive(Clone, Debug, Default)]
pub struct ReturnMemory {
    returns: VecDeque<RememberedReturn>,
}

/// One lidar revolution as the memory takes it: ranges, robot-frame angles, beam times.
#[derive(Clone, Copy, Debug)]
pub struct ScanBeams<'a> {
    /// Range per beam, m (0, negative or non-finite: no return).
    pub ranges_m: &'a [f32],
    /// Robot-frame direction per beam, rad.
    pub angles_rad: &'a [f32],
    /// Acquisition time per beam, s.
    pub times_s: &'a [f64],
    /// Lidar origin in the robot frame (x, y), m.
    pub mount_m: (f64, f64),
}

impl ReturnMemory {
    /// Returns remembered.
    pub fn len(&self) -> usize {
        self.returns.len()
    }

    /// Nothing remembered.
    pub fn is_empty(&self) -> bool {
        self.returns.is_empty()
    }

    /// Forget everything (a new odometry frame).
    pub fn clear(&mut self) {
        self.returns.clear();
    }

    /// Add a revolution's returns within `keep_radius_m` of the robot. `pose_at` gives the
    /// odometry pose at a beam's time (None: that beam is skipped).
    pub fn add_scan(
        &mut self,
        scan: ScanBeams<'_>,
        keep_radius_m: f64,
        mut pose_at: impl FnMut(f64) -> Option<Pose2>,
    ) {
        let n = scan
            .ranges_m
            .len()
            .min(scan.angles_rad.len())
            .min(scan.times_s.len());
        let keep_sq = keep_radius_m * keep_radius_m;
        for i in 0..n {
            let r = f64::from(scan.ranges_m[i]);
            let a = f64::from(scan.angles_rad[i]);
            if !(r.is_finite() && r > 0.0 && a.is_finite()) {
                continue;
            }
            let (lx, ly) = (scan.mount_m.0 + r * a.cos(), scan.mount_m.1 + r * a.sin());
            if lx * lx + ly * ly > keep_sq {
                continue;
            }
            let Some(pose) = pose_at(scan.times_s[i]) else {
                continue;
            };
            let (x_m, y_m) = pose.transform_point(lx, ly);
            self.returns.push_back(RememberedReturn {
                x_m,
                y_m,
                time_s: scan.times_s[i],
            });
        }
    }

    /// Drop returns older than `memory_s` (unless they lie in the lidar's blind range of the
    /// robot at `robot`, where no new scan would see them again) and returns further than
    /// `keep_radius_m` from it.
    pub fn prune(&mut self, now_s: f64, memory_s: f64, robot: &Pose2, keep_radius_m: f64) {
        let keep_sq = keep_radius_m * keep_radius_m;
        let blind_sq = BLIND_RANGE_M * BLIND_RANGE_M;
        let (ox, oy) = (robot.x_m, robot.y_m);
        self.returns.retain(|p| {
            let d_sq = (p.x_m - ox).powi(2) + (p.y_m - oy).powi(2);
            d_sq <= keep_sq && (now_s - p.time_s <= memory_s || d_sq < blind_sq)
        });
    }

    /// The returns within `radius_m` of the robot at `robot` (odometry frame), into `out` in
    /// the robot's frame (cleared first). Returns the distance of the closest remembered
    /// return from the robot's centre (infinite: none).
    pub fn robot_frame_points(
        &self,
        robot: &Pose2,
        radius_m: f64,
        out: &mut Vec<(f64, f64)>,
    ) -> f64 {
        out.clear();
        let (s, c) = robot.theta_rad.sin_cos();
        let (ox, oy) = (robot.x_m, robot.y_m);
        let radius_sq = radius_m * radius_m;
        let mut closest_sq = f64::INFINITY;
        for p in &self.returns {
            let (dx, dy) = (p.x_m - ox, p.y_m - oy);
            let d_sq = dx * dx + dy * dy;
            closest_sq = closest_sq.min(d_sq);
            if d_sq <= radius_sq {
                out.push((c * dx + s * dy, -s * dx + c * dy));
            }
        }
        closest_sq.sqrt()
    }
}

impl ReturnMemory {
    /// The direction away from the returns within `radius_m` of the robot at `robot`, in the
    /// robot's frame (a unit vector; each return pushes by the inverse of its distance, so
    /// the nearest weigh most). None when no return is that near, or they balance out.
    pub fn free_direction(&self, robot: &Pose2, radius_m: f64) -> Option<(f64, f64)> {
        let (s, c) = robot.theta_rad.sin_cos();
        let radius_sq = radius_m * radius_m;
        let (mut fx, mut fy) = (0.0, 0.0);
        for p in &self.returns {
            let (dx, dy) = (p.x_m - robot.x_m, p.y_m - robot.y_m);
            let d_sq = dx * dx + dy * dy;
            if d_sq <= radius_sq && d_sq > 1e-12 {
                // -p / |p|^2: unit direction away, weight 1 / |p|.
                fx -= (c * dx + s * dy) / d_sq;
                fy -= (-s * dx + c * dy) / d_sq;
            }
        }
        let norm = fx.hypot(fy);
        (norm > 1e-9).then(|| (fx / norm, fy / norm))
    }
}

/// A box ahead of the robot (robot frame: from its centre to `length_m` ahead, within
/// `half_width_m` of its axis) whose returns the guard lets come as close as they are: the
/// crate the fork moves in under, or out from under.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForkBox {
    /// How far ahead it reaches, m.
    pub length_m: f64,
    /// How far either side of the axis, m.
    pub half_width_m: f64,
}

impl ForkBox {
    /// Whether the robot-frame point lies in the box.
    pub fn contains(&self, (x, y): (f64, f64)) -> bool {
        (0.0..=self.length_m).contains(&x) && y.abs() <= self.half_width_m
    }
}

/// The guard's state between ticks: the memory and a reused buffer of robot-frame points.
#[derive(Clone, Debug, Default)]
pub struct CollisionGuard {
    memory: ReturnMemory,
    points: Vec<(f64, f64)>,
}

impl CollisionGuard {
    /// The remembered returns.
    pub fn memory(&self) -> &ReturnMemory {
        &self.memory
    }

    /// Take a new revolution into the memory and forget what is too old or too far, for the
    /// robot at `robot` (odometry frame) at `now_s`.
    pub fn add_scan(
        &mut self,
        scan: ScanBeams<'_>,
        now_s: f64,
        memory_s: f64,
        robot: &Pose2,
        params: &GuardParams,
        pose_at: impl FnMut(f64) -> Option<Pose2>,
    ) {
        let keep = params.memory_radius_m();
        self.memory.add_scan(scan, keep, pose_at);
        self.memory.prune(now_s, memory_s, robot, keep);
    }

    /// Which way the robot at `robot` backs off `distance_m` (true: forward), the free
    /// direction's way preferred ([`back_off_forward`]), from the returns within `radius_m`.
    pub fn back_off_forward(
        &mut self,
        robot: &Pose2,
        preferred_forward: bool,
        distance_m: f64,
        params: &GuardParams,
    ) -> bool {
        let radius_m = distance_m + 2.0 * params.guard_radius_m();
        self.memory
            .robot_frame_points(robot, radius_m, &mut self.points);
        back_off_forward(
            &self.points,
            preferred_forward,
            distance_m,
            params.guard_radius_m(),
        )
    }

    /// The verdict on `command` for the robot at `robot` (odometry frame). The closest return
    /// is of the whole memory. Returns in `fork_box` (the fork meeting a crate) are let be.
    pub fn check(
        &mut self,
        robot: &Pose2,
        command: (f64, f64),
        params: &GuardParams,
        fork_box: Option<ForkBox>,
    ) -> GuardVerdict {
        let relevant = params.reach_m(command) + params.guard_radius_m();
        let closest = self
            .memory
            .robot_frame_points(robot, relevant, &mut self.points);
        if let Some(b) = fork_box {
            self.points.retain(|&p| !b.contains(p));
        }
        GuardVerdict {
            closest_return_m: closest,
            ..safe_fraction(&self.points, command, params)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> GuardParams {
        GuardParams {
            robot_radius_m: 0.1,
            margin_m: 0.05,
            horizon_s: 0.4,
            limits: VelocityLimits {
                max_linear_m_s: 0.3,
                max_angular_rad_s: 2.0,
                max_linear_accel_m_s2: 0.6,
                max_angular_accel_rad_s2: 4.0,
            },
        }
    }

    /// A wall x = `x_m` as points every centimetre, y in [-1, 1].
    fn wall_ahead(x_m: f64) -> Vec<(f64, f64)> {
        (-100..=100).map(|i| (x_m, f64::from(i) * 0.01)).collect()
    }

    /// Where the disc's centre ends after `fraction` of (v, w), by stepping the motion finely.
    fn stepped_end_clearance(points: &[(f64, f64)], command: (f64, f64), p: &GuardParams) -> f64 {
        let (v, w) = command;
        let hold = p.horizon_s;
        let stop = p.stop_time_s(command);
        let dt = 1e-4;
        let (mut x, mut y, mut th, mut t) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        let mut clearance = f64::INFINITY;
        while t < hold + stop {
            let k = if t < hold {
                1.0
            } else {
                1.0 - (t - hold) / stop
            };
            x += v * k * th.cos() * dt;
            y += v * k * th.sin() * dt;
            th += w * k * dt;
            t += dt;
            for &(px, py) in points {
                clearance = clearance.min(((px - x).powi(2) + (py - y).powi(2)).sqrt());
            }
        }
        clearance
    }

    #[test]
    fn a_clear_path_keeps_the_whole_command() {
        let v = safe_fraction(&wall_ahead(2.0), (0.3, 0.0), &params());
        assert_eq!(v.fraction, 1.0);
        assert!((v.closest_return_m - 2.0).abs() < 1e-12);
    }

    #[test]
    fn straight_at_a_wall_the_fraction_stops_the_disc_at_the_guard_radius() {
        let p = params();
        for x in [0.2, 0.25, 0.3, 0.33] {
            let points = wall_ahead(x);
            let verdict = safe_fraction(&points, (0.3, 0.0), &p);
            assert!(verdict.fraction < 1.0, "{x}: {verdict:?}");
            assert!((verdict.safe_arc_m - (x - p.guard_radius_m())).abs() < 1e-9);
            let s = verdict.fraction;
            if s > 0.0 {
                // The scaled command held and braked ends exactly at the guard radius.
                let reach = p.reach_m((0.3 * s, 0.0));
                assert!((reach - verdict.safe_arc_m).abs() < 1e-9, "{x}: {reach}");
                let clearance = stepped_end_clearance(&points, (0.3 * s, 0.0), &p);
                assert!(clearance >= p.guard_radius_m() - 1e-3, "{x}: {clearance}");
            }
        }
        // Closer than the reach of the slowest guarded speed: stop.
        let v = safe_fraction(&wall_ahead(0.152), (0.3, 0.0), &p);
        assert_eq!(v.fraction, 0.0, "{v:?}");
    }

    #[test]
    fn arcs_are_checked_along_the_arc_not_the_line() {
        let p = params();
        // A point to the left-front: a straight command clears it, a left turn does not.
        let points = [(0.2, 0.2)];
        assert_eq!(safe_fraction(&points, (0.3, 0.0), &p).fraction, 1.0);
        let turning = safe_fraction(&points, (0.3, 1.5), &p);
        assert!(turning.fraction < 1.0, "{turning:?}");
        // The closed form agrees with stepping the motion: the guarded command just clears,
        // the whole command does not.
        let s = turning.fraction;
        assert!(s > 0.0);
        let guarded = stepped_end_clearance(&points, (0.3 * s, 1.5 * s), &p);
        assert!(
            (guarded - p.guard_radius_m()).abs() < 2e-3,
            "{guarded} vs {}",
            p.guard_radius_m()
        );
        let whole = stepped_end_clearance(&points, (0.3, 1.5), &p);
        assert!(whole < p.guard_radius_m() - 0.01, "{whole}");
        // Mirrored: the same point on the right against a right turn, and backing up.
        let right = safe_fraction(&[(0.2, -0.2)], (0.3, -1.5), &p);
        assert!((right.fraction - s).abs() < 1e-12);
        let back = safe_fraction(&[(-0.2, 0.2)], (-0.3, -1.5), &p);
        assert!((back.fraction - s).abs() < 1e-12, "{back:?}");
    }

    #[test]
    fn the_closed_form_matches_stepping_for_many_arcs() {
        let p = params();
        let points: Vec<(f64, f64)> = (0..60)
            .map(|i| {
                let a = f64::from(i) * 0.37;
                let r = 0.2 + 0.05 * f64::from(i % 7);
                (r * a.cos(), r * a.sin())
            })
            .collect();
        for &(v, w) in &[
            (0.3, 0.5),
            (0.2, -2.0),
            (-0.2, 1.0),
            (0.05, 2.0),
            (0.3, 0.01),
        ] {
            let verdict = safe_fraction(&points, (v, w), &p);
            let s = verdict.fraction;
            if s > 0.0 {
                let c = stepped_end_clearance(&points, (v * s, w * s), &p);
                assert!(
                    c >= p.threshold_m(verdict.closest_return_m) - 2e-3,
                    "({v}, {w}): {c}"
                );
            }
            if s < 1.0 && s > 0.0 {
                let c = stepped_end_clearance(&points, (v * s * 1.1, w * s * 1.1), &p);
                assert!(
                    c < p.threshold_m(verdict.closest_return_m),
                    "({v}, {w}) x1.1: {c}"
                );
            }
        }
    }

    #[test]
    fn turning_in_place_is_always_allowed() {
        let p = params();
        // Even with a return inside the disc.
        for points in [wall_ahead(0.3), wall_ahead(0.05), vec![]] {
            assert_eq!(safe_fraction(&points, (0.0, 2.0), &p).fraction, 1.0);
        }
    }

    #[test]
    fn inside_the_margin_the_robot_may_back_off_and_drive_along_but_not_closer() {
        let p = params();
        // A wall 0.12 m ahead (inside the 0.15 m guard radius).
        let ahead = wall_ahead(0.12);
        assert_eq!(safe_fraction(&ahead, (0.2, 0.0), &p).fraction, 0.0);
        assert_eq!(safe_fraction(&ahead, (-0.2, 0.0), &p).fraction, 1.0);
        // A wall 0.13 m to the left, driving along it: allowed; turning into it: stopped.
        let left: Vec<(f64, f64)> = (-100..=100).map(|i| (f64::from(i) * 0.01, 0.13)).collect();
        assert_eq!(safe_fraction(&left, (0.2, 0.0), &p).fraction, 1.0);
        assert!(safe_fraction(&left, (0.2, 1.0), &p).fraction < 0.5);
    }

    #[test]
    fn bad_commands_stop() {
        let p = params();
        for c in [(f64::NAN, 0.0), (0.1, f64::INFINITY)] {
            assert_eq!(safe_fraction(&[], c, &p).fraction, 0.0);
        }
    }

    #[test]
    fn arc_points_follow_the_arc() {
        let pts: Vec<_> = arc_points((0.2, 0.2), std::f64::consts::PI, 4).collect();
        // Radius 1 m, half a circle: ends at (0, 2).
        let end = pts[4];
        assert!(end.0.abs() < 1e-9 && (end.1 - 2.0).abs() < 1e-9, "{end:?}");
        let back: Vec<_> = arc_points((-0.2, 0.0), 1.0, 2).collect();
        assert_eq!(back[2], (-1.0, 0.0));
    }

    #[test]
    fn memory_carries_returns_along_odometry_and_keeps_the_blind_range() {
        let mut memory = ReturnMemory::default();
        // At t = 0 the robot at the origin sees a wall 0.5 m ahead.
        let ranges = [0.5f32, 0.0, f32::NAN];
        let angles = [0.0f32, 0.1, 0.2];
        let times = [0.0, 0.0, 0.0];
        let scan = ScanBeams {
            ranges_m: &ranges,
            angles_rad: &angles,
            times_s: &times,
            mount_m: (0.0, 0.0),
        };
        memory.add_scan(scan, 1.5, |_| Some(Pose2::default()));
        assert_eq!(memory.len(), 1, "no-returns are not remembered");
        // The robot has driven 0.4 m: the return is 0.1 m ahead, under the lidar's minimum.
        let robot = Pose2::new(0.4, 0.0, 0.0);
        let mut out = Vec::new();
        let closest = memory.robot_frame_points(&robot, 1.0, &mut out);
        assert!((closest - 0.1).abs() < 1e-12);
        assert!((out[0].0 - 0.1).abs() < 1e-12 && out[0].1.abs() < 1e-12);
        // Old, but in the blind range: kept. Once the robot is away: dropped.
        memory.prune(10.0, 2.0, &robot, 1.5);
        assert_eq!(memory.len(), 1);
        memory.prune(10.0, 2.0, &Pose2::default(), 1.5);
        assert!(memory.is_empty());
        // Too far to matter: never stored.
        memory.add_scan(
            ScanBeams {
                ranges_m: &[3.0],
                angles_rad: &[0.0],
                times_s: &[0.0],
                mount_m: (0.0, 0.0),
            },
            1.5,
            |_| Some(Pose2::default()),
        );
        assert!(memory.is_empty());
    }

    #[test]
    fn the_free_direction_points_away_from_the_nearest_returns() {
        let mut memory = ReturnMemory::default();
        // A wall 0.2 m ahead and a far one 0.45 m behind.
        let ranges = [0.2f32, 0.2, 0.2, 0.45];
        let angles = [-0.1f32, 0.0, 0.1, 3.1];
        memory.add_scan(
            ScanBeams {
                ranges_m: &ranges,
                angles_rad: &angles,
                times_s: &[0.0; 4],
                mount_m: (0.0, 0.0),
            },
            1.5,
            |_| Some(Pose2::default()),
        );
        let (fx, fy) = memory
            .free_direction(&Pose2::default(), 0.5)
            .expect("returns near");
        assert!(fx < -0.9 && fy.abs() < 0.1, "({fx}, {fy})");
        // Turned left by 90 degrees, the wall is on the robot's right: away is to its left.
        let (fx, fy) = memory
            .free_direction(&Pose2::new(0.0, 0.0, std::f64::consts::FRAC_PI_2), 0.5)
            .expect("returns near");
        assert!(fy > 0.9 && fx.abs() < 0.1, "({fx}, {fy})");
        assert_eq!(memory.free_direction(&Pose2::new(5.0, 0.0, 0.0), 0.5), None);
    }

    #[test]
    fn memory_places_each_beam_from_the_pose_at_its_time() {
        let mut memory = ReturnMemory::default();
        // Two beams straight ahead, 0.1 s apart, while the robot drove 0.05 m.
        memory.add_scan(
            ScanBeams {
                ranges_m: &[0.5, 0.45],
                angles_rad: &[0.0, 0.0],
                times_s: &[0.0, 0.1],
                mount_m: (0.02, 0.0),
            },
            1.5,
            |t| Some(Pose2::new(t * 0.5, 0.0, 0.0)),
        );
        let mut out = Vec::new();
        memory.robot_frame_points(&Pose2::default(), 1.0, &mut out);
        // Both beams hit the same wall at x = 0.52.
        for p in &out {
            assert!((p.0 - 0.52).abs() < 1e-6, "{p:?}");
        }
    }

    #[test]
    fn straight_free_room_is_where_the_disc_meets_the_guard_radius() {
        let r = 0.15;
        // A wall 0.5 m ahead: forward the disc may go 0.35 m, backwards as far as it likes.
        let ahead = wall_ahead(0.5);
        assert!((straight_free_m(&ahead, true, r) - 0.35).abs() < 1e-9);
        assert_eq!(straight_free_m(&ahead, false, r), f64::INFINITY);
        // A post already inside the guard radius, a little ahead on the left: no forward move
        // at all (it would come closer), backwards free.
        let post = [(0.02, 0.13)];
        assert_eq!(straight_free_m(&post, true, r), 0.0);
        assert_eq!(straight_free_m(&post, false, r), f64::INFINITY);
        // Beside the path, further than the radius: nothing in the way either way.
        assert_eq!(straight_free_m(&[(0.3, 0.2)], true, r), f64::INFINITY);
        assert_eq!(straight_free_m(&[], true, r), f64::INFINITY);
    }

    #[test]
    fn a_back_off_takes_the_free_way_when_the_preferred_one_is_blocked() {
        let r = 0.15;
        // The post just ahead blocks forward; preferring forward, the robot backs off.
        let post = [(0.02, 0.13)];
        assert!(!back_off_forward(&post, true, 0.15, r));
        assert!(!back_off_forward(&post, false, 0.15, r));
        // Walls both ways, the one behind nearer: forward, whatever was preferred.
        let mut both = wall_ahead(0.45);
        both.extend(wall_ahead(-0.2));
        assert!(back_off_forward(&both, false, 0.15, r));
        // Both ways free for the distance: the preferred way.
        let far = [(1.0, 0.0), (-1.0, 0.0)];
        assert!(back_off_forward(&far, true, 0.15, r));
        assert!(!back_off_forward(&far, false, 0.15, r));
        // Both ways equally blocked: the preferred way.
        let boxed = [(0.05, 0.12), (-0.05, 0.12)];
        assert!(back_off_forward(&boxed, true, 0.15, r));
        assert!(!back_off_forward(&boxed, false, 0.15, r));
    }
    #[test]
    fn the_fork_box_lets_a_crate_ahead_come_close_and_nothing_else() {
        let p = params();
        // A crate's face 0.2 m ahead.
        let face: Vec<(f64, f64)> = (-6..=6).map(|i| (0.2, f64::from(i) * 0.01)).collect();
        let b = ForkBox {
            length_m: 0.32,
            half_width_m: 0.09,
        };
        assert!(face.iter().all(|&q| b.contains(q)));
        assert!(!b.contains((0.12, 0.1)) && !b.contains((-0.05, 0.0)) && !b.contains((0.4, 0.0)));
        // Without the box, driving at it is slowed; with it, the face is let be.
        let command = (0.3, 0.0);
        assert!(safe_fraction(&face, command, &p).fraction < 0.5);
        let kept: Vec<(f64, f64)> = face.iter().copied().filter(|&q| !b.contains(q)).collect();
        assert_eq!(safe_fraction(&kept, command, &p).fraction, 1.0);
        // A post beside the box still counts.
        let mut beside = kept;
        beside.push((0.2, 0.11));
        assert!(safe_fraction(&beside, command, &p).fraction < 0.9);
    }
}
