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

    proptest! {
        #[test]
        fn wrapped_angles_stay_in_range(a in -1e6f64..1e6) {
            let w = wrap_angle(a);
            prop_assert!((-PI..PI).contains(&w));
            prop_assert!(((a - w) / (2.0 * PI) - ((a - w) / (2.0 * PI)).round()).abs() < 1e-6);
        }
    }
}
