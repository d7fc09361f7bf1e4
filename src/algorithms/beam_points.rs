//! A lidar scan as the points a scan-to-submap SLAM inserts ([`super::submap_slam`]): the
//! endpoints of returned beams (hits) and the far ends of beams that returned nothing within
//! reach (misses, free space up to there), in the robot frame at the scan's reference pose.
//! Each beam is deskewed: its endpoint is seen from the odometry at the beam's own time and
//! referred to the odometry at the reference time, as [`super::deskew`] does for ranges.

use crate::config::LidarMount;
use crate::geometry::Pose2;

/// Which beams become hits and misses, and how far a miss reaches.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeamLimits {
    /// A point nearer the lidar than this is dropped (the robot's own body), m.
    pub min_range_m: f64,
    /// A return up to this far is a hit; farther, it is a miss, m.
    pub max_range_m: f64,
    /// A no-return beam, or one beyond `max_range_m`, marks free space this far, m.
    pub no_return_range_m: f64,
}

/// A scan's points in the robot frame at its reference pose.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ScanPoints {
    /// Endpoints of returned beams, m.
    pub hits: Vec<[f32; 2]>,
    /// Far ends of the beams that returned nothing within reach, m.
    pub misses: Vec<[f32; 2]>,
}

impl ScanPoints {
    /// Fill (cleared first) with the beams of a scan: ranges (0: no return), robot-frame
    /// angles, and each beam's odometry pose (`beam_poses[i]`; the beams past the shortest of
    /// the three are dropped), referred to `scan_pose`, the odometry at the scan's reference
    /// time. Non-finite and negative ranges and non-finite angles are dropped.
    pub fn fill(
        &mut self,
        ranges_m: &[f32],
        angles_rad: &[f32],
        beam_poses: &[Pose2],
        scan_pose: &Pose2,
        mount: &LidarMount,
        limits: &BeamLimits,
    ) {
        self.hits.clear();
        self.misses.clear();
        let n = ranges_m.len().min(angles_rad.len()).min(beam_poses.len());
        for i in 0..n {
            let (r, a) = (f64::from(ranges_m[i]), f64::from(angles_rad[i]));
            if !(r.is_finite() && r >= 0.0 && a.is_finite()) {
                continue;
            }
            let (range, list) = if r > 0.0 && r <= limits.max_range_m {
                (r, &mut self.hits)
            } else {
                (limits.no_return_range_m, &mut self.misses)
            };
            if range < limits.min_range_m {
                continue;
            }
            let (s, c) = a.sin_cos();
            let relative = scan_pose.between(&beam_poses[i]);
            let (x, y) = relative.transform_point(mount.x_m + range * c, mount.y_m + range * s);
            list.push([x as f32, y as f32]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: BeamLimits = BeamLimits {
        min_range_m: 0.1,
        max_range_m: 20.0,
        no_return_range_m: 5.0,
    };

    fn close(a: [f32; 2], b: [f64; 2]) -> bool {
        (f64::from(a[0]) - b[0]).abs() < 1e-5 && (f64::from(a[1]) - b[1]).abs() < 1e-5
    }

    #[test]
    fn returns_are_hits_and_the_rest_misses_at_the_no_return_range() {
        let mount = LidarMount {
            x_m: 0.1,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        let still = [Pose2::default(); 6];
        let ranges = [2.0, 0.0, 25.0, 0.05, f32::NAN, -1.0];
        let half_pi = std::f32::consts::FRAC_PI_2;
        let angles = [0.0, half_pi, 0.0, 0.0, 0.0, 0.0];
        let mut points = ScanPoints {
            hits: vec![[9.0; 2]],
            misses: vec![[9.0; 2]],
        };
        points.fill(&ranges, &angles, &still, &Pose2::default(), &mount, &LIMITS);
        let ScanPoints { hits, misses } = points;
        // The hit from the mount, 2 m ahead; the 0.05 m return is the robot's body.
        assert_eq!(hits.len(), 1);
        assert!(close(hits[0], [2.1, 0.0]), "{hits:?}");
        // The no-return beam and the 25 m return: free space 5 m along each.
        assert_eq!(misses.len(), 2);
        assert!(close(misses[0], [0.1, 5.0]), "{misses:?}");
        assert!(close(misses[1], [5.1, 0.0]), "{misses:?}");
    }

    #[test]
    fn a_beam_taken_after_a_turn_is_referred_to_the_scan_pose() {
        let mount = LidarMount {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        // The robot turned 90° left between the reference time and the beam: a beam straight
        // ahead then points along the reference pose's +y.
        let turned = Pose2::new(1.0, 0.0, std::f64::consts::FRAC_PI_2);
        let mut points = ScanPoints::default();
        let reference = Pose2::new(1.0, 0.0, 0.0);
        points.fill(
            &[2.0, 0.0],
            &[0.0, 0.0],
            &[turned, turned],
            &reference,
            &mount,
            &LIMITS,
        );
        assert!(close(points.hits[0], [0.0, 2.0]), "{points:?}");
        assert!(close(points.misses[0], [0.0, 5.0]), "{points:?}");
        // Beams past the shortest input are dropped.
        points.fill(
            &[2.0, 2.0],
            &[0.0, 0.0],
            &[turned],
            &turned,
            &mount,
            &LIMITS,
        );
        assert_eq!((points.hits.len(), points.misses.len()), (1, 0));
    }
}
