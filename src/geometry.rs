//! Plain 2-D geometry shared by every layer: poses in SE(2) and angle helpers.

use glam::DVec2;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A pose in the plane: position in metres, heading in radians (counter-clockwise from +x).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    /// x position, metres.
    pub x_m: f64,
    /// y position, metres.
    pub y_m: f64,
    /// Heading, radians, wrapped to [-pi, pi).
    pub theta_rad: f64,
}

impl Pose2 {
    /// A pose from its parts; the heading is wrapped.
    pub fn new(x_m: f64, y_m: f64, theta_rad: f64) -> Self {
        Self {
            x_m,
            y_m,
            theta_rad: wrap_angle(theta_rad),
        }
    }

    /// The position as a vector, metres.
    pub fn position(&self) -> DVec2 {
        DVec2::new(self.x_m, self.y_m)
    }

    /// Euclidean distance between the positions of two poses, metres.
    pub fn distance_to(&self, other: &Pose2) -> f64 {
        self.position().distance(other.position())
    }

    /// Absolute heading difference, radians in [0, pi].
    pub fn heading_error_to(&self, other: &Pose2) -> f64 {
        wrap_angle(self.theta_rad - other.theta_rad).abs()
    }

    /// Transform a point given in this pose's frame into the world frame.
    pub fn transform_point(&self, local_x: f64, local_y: f64) -> (f64, f64) {
        let (s, c) = self.theta_rad.sin_cos();
        (
            self.x_m + c * local_x - s * local_y,
            self.y_m + s * local_x + c * local_y,
        )
    }

    /// Express a world point in this pose's frame (x forward, y left).
    pub fn to_local(&self, world_x: f64, world_y: f64) -> (f64, f64) {
        let (s, c) = self.theta_rad.sin_cos();
        let dx = world_x - self.x_m;
        let dy = world_y - self.y_m;
        (c * dx + s * dy, -s * dx + c * dy)
    }

    /// `self ⊕ other`: the pose `other`, given in this pose's frame, in the world frame.
    /// (The robot at `self` moves by `other` in its own frame.)
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        let (x_m, y_m) = self.transform_point(other.x_m, other.y_m);
        Pose2::new(x_m, y_m, self.theta_rad + other.theta_rad)
    }

    /// The inverse transform: `p.compose(&p.inverse())` is the identity.
    pub fn inverse(&self) -> Pose2 {
        let (s, c) = self.theta_rad.sin_cos();
        Pose2::new(
            -c * self.x_m - s * self.y_m,
            s * self.x_m - c * self.y_m,
            -self.theta_rad,
        )
    }

    /// The relative pose `self⁻¹ ⊕ other`: where `other` is in this pose's frame, so that
    /// `self.compose(&self.between(other)) == other` (the motion from `self` to `other`).
    pub fn between(&self, other: &Pose2) -> Pose2 {
        let (x_m, y_m) = self.to_local(other.x_m, other.y_m);
        Pose2::new(x_m, y_m, other.theta_rad - self.theta_rad)
    }

    /// The pose a fraction `s` of the way from `self` (s = 0) to `other` (s = 1): position
    /// linearly, heading along the shorter way round (so 179° to -179° passes through 180°,
    /// not 0°). `s` outside [0, 1] extrapolates.
    pub fn interpolate(&self, other: &Pose2, s: f64) -> Pose2 {
        Pose2::new(
            self.x_m + s * (other.x_m - self.x_m),
            self.y_m + s * (other.y_m - self.y_m),
            self.theta_rad + s * wrap_angle(other.theta_rad - self.theta_rad),
        )
    }
}

/// Wrap an angle to [-pi, pi).
pub fn wrap_angle(angle_rad: f64) -> f64 {
    if !angle_rad.is_finite() {
        return angle_rad;
    }
    let wrapped = (angle_rad + PI).rem_euclid(2.0 * PI) - PI;
    // rem_euclid can return exactly 2*pi for tiny negative inputs.
    if wrapped >= PI {
        wrapped - 2.0 * PI
    } else {
        wrapped
    }
}

/// Distance from point `p` to the segment `a`-`b`, metres.
pub fn point_segment_distance(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (p, a, b) = (DVec2::from(p), DVec2::from(a), DVec2::from(b));
    let ab = b - a;
    let len2 = ab.length_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    p.distance(a + t * ab)
}

/// Distance from a point to a polyline (open), metres; infinite for an empty polyline.
pub fn point_polyline_distance(p: (f64, f64), polyline: &[(f64, f64)]) -> f64 {
    match polyline {
        [] => f64::INFINITY,
        [only] => (p.0 - only.0).hypot(p.1 - only.1),
        _ => polyline
            .windows(2)
            .map(|w| point_segment_distance(p, w[0], w[1]))
            .fold(f64::INFINITY, f64::min),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn wrap_angle_maps_to_half_open_interval() {
        assert!((wrap_angle(3.0 * PI) - (-PI)).abs() < 1e-12);
        assert!((wrap_angle(-PI) - (-PI)).abs() < 1e-12);
        assert!((wrap_angle(PI) - (-PI)).abs() < 1e-12);
        assert!((wrap_angle(0.5) - 0.5).abs() < 1e-12);
        assert!((wrap_angle(-0.5 - 4.0 * PI) - (-0.5)).abs() < 1e-9);
    }

    #[test]
    fn local_and_world_transforms_are_inverse() {
        let pose = Pose2::new(1.0, -2.0, 0.7);
        let (wx, wy) = pose.transform_point(0.3, -0.4);
        let (lx, ly) = pose.to_local(wx, wy);
        assert!((lx - 0.3).abs() < 1e-12 && (ly + 0.4).abs() < 1e-12);
    }

    #[test]
    fn segment_distance_handles_ends_and_degenerate_segments() {
        assert!((point_segment_distance((0.5, 1.0), (0.0, 0.0), (1.0, 0.0)) - 1.0).abs() < 1e-12);
        assert!((point_segment_distance((2.0, 0.0), (0.0, 0.0), (1.0, 0.0)) - 1.0).abs() < 1e-12);
        assert!((point_segment_distance((3.0, 4.0), (0.0, 0.0), (0.0, 0.0)) - 5.0).abs() < 1e-12);
    }

    fn assert_pose_close(a: &Pose2, b: &Pose2) {
        assert!(
            a.distance_to(b) < 1e-9 && a.heading_error_to(b) < 1e-9,
            "{a:?} != {b:?}"
        );
    }

    #[test]
    fn compose_and_inverse_identities() {
        let a = Pose2::new(1.0, -2.0, 0.7);
        let b = Pose2::new(-0.3, 0.4, -2.9);
        let identity = Pose2::default();
        assert_pose_close(&a.compose(&a.inverse()), &identity);
        assert_pose_close(&a.inverse().compose(&a), &identity);
        assert_pose_close(&a.compose(&identity), &a);
        assert_pose_close(&identity.compose(&a), &a);
        assert_pose_close(&a.inverse().inverse(), &a);
        assert_pose_close(&a.compose(&a.between(&b)), &b);
        assert_pose_close(&a.between(&b), &a.inverse().compose(&b));
        // (a ⊕ b)⁻¹ = b⁻¹ ⊕ a⁻¹
        assert_pose_close(&a.compose(&b).inverse(), &b.inverse().compose(&a.inverse()));
        // A step forward of 1 m from a robot facing +y ends 1 m up.
        let up = Pose2::new(0.0, 0.0, FRAC_PI_2).compose(&Pose2::new(1.0, 0.0, 0.0));
        assert_pose_close(&up, &Pose2::new(0.0, 1.0, FRAC_PI_2));
        // compose agrees with transform_point.
        let (x, y) = a.transform_point(b.x_m, b.y_m);
        assert_pose_close(&a.compose(&b), &Pose2::new(x, y, a.theta_rad + b.theta_rad));
    }

    #[test]
    fn interpolation_takes_the_short_way_round_the_wrap() {
        let a = Pose2::new(0.0, 0.0, PI - 0.1);
        let b = Pose2::new(2.0, -4.0, -PI + 0.1);
        let mid = a.interpolate(&b, 0.5);
        assert!((mid.x_m - 1.0).abs() < 1e-12 && (mid.y_m + 2.0).abs() < 1e-12);
        assert!(
            mid.heading_error_to(&Pose2::new(0.0, 0.0, PI)) < 1e-12,
            "{mid:?}"
        );
        let quarter = a.interpolate(&b, 0.25);
        assert!(
            (quarter.theta_rad - (PI - 0.05)).abs() < 1e-12,
            "{quarter:?}"
        );
        let three_quarters = a.interpolate(&b, 0.75);
        assert!((three_quarters.theta_rad - (-PI + 0.05)).abs() < 1e-12);
        assert_pose_close(&a.interpolate(&b, 0.0), &a);
        assert_pose_close(&a.interpolate(&b, 1.0), &b);
        // Without a wrap it is the plain average.
        let c = Pose2::new(0.0, 0.0, -0.2).interpolate(&Pose2::new(0.0, 0.0, 0.6), 0.5);
        assert!((c.theta_rad - 0.2).abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn compose_between_round_trips(
            ax in -10.0f64..10.0, ay in -10.0f64..10.0, at in -4.0f64..4.0,
            bx in -10.0f64..10.0, by in -10.0f64..10.0, bt in -4.0f64..4.0,
        ) {
            let (a, b) = (Pose2::new(ax, ay, at), Pose2::new(bx, by, bt));
            let back = a.compose(&a.between(&b));
            prop_assert!(back.distance_to(&b) < 1e-9 && back.heading_error_to(&b) < 1e-9);
            let s = a.interpolate(&b, 0.5);
            prop_assert!((-PI..PI).contains(&s.theta_rad));
            // The midpoint heading is never further than half the turn from either end.
            let half = 0.5 * wrap_angle(b.theta_rad - a.theta_rad).abs();
            prop_assert!(s.heading_error_to(&a) <= half + 1e-9);
        }

        #[test]
        fn wrapped_angles_stay_in_range(a in -1e6f64..1e6) {
            let w = wrap_angle(a);
            prop_assert!((-PI..PI).contains(&w));
            prop_assert!(((a - w) / (2.0 * PI) - ((a - w) / (2.0 * PI)).round()).abs() < 1e-6);
        }
    }
}
