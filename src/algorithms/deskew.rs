//! Deskewing a lidar scan: every beam referred to the robot's pose at one instant of the
//! scan, through the odometry at the beam's own time (the robot moves while the lidar turns).

use crate::config::LidarMount;
use crate::geometry::Pose2;

/// Writes into `out_ranges_m` / `out_angles_rad` (cleared first) the beams of a scan referred
/// to the robot's pose at `scan_pose` (the odometry at the scan's reference beam): each
/// endpoint seen from `beam_poses[i]` (the odometry at beam i's own time), as range and
/// angle from the lidar's origin. No-return and bad beams are copied unchanged. Beams beyond
/// the shortest of the three inputs are dropped. Allocates only to grow the outputs.
pub fn deskew_beams_into(
    ranges_m: &[f32],
    angles_rad: &[f32],
    beam_poses: &[Pose2],
    scan_pose: &Pose2,
    mount: &LidarMount,
    out_ranges_m: &mut Vec<f32>,
    out_angles_rad: &mut Vec<f32>,
) {
    let n = ranges_m.len().min(angles_rad.len()).min(beam_poses.len());
    let (mx, my) = (mount.x_m, mount.y_m);
    out_ranges_m.clear();
    out_angles_rad.clear();
    for i in 0..n {
        let (r, a) = (ranges_m[i], angles_rad[i]);
        if !(r.is_finite() && r > 0.0 && a.is_finite()) {
            out_ranges_m.push(r);
            out_angles_rad.push(a);
            continue;
        }
        let relative = scan_pose.between(&beam_poses[i]);
        let (s, c) = f64::from(a).sin_cos();
        let (qx, qy) = relative.transform_point(mx + f64::from(r) * c, my + f64::from(r) * s);
        let (dx, dy) = (qx - mx, qy - my);
        out_ranges_m.push(dx.hypot(dy) as f32);
        out_angles_rad.push(dy.atan2(dx) as f32);
    }
}
