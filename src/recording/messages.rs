//! Plain conversions from the stack's data to Foxglove's well-known schemas (no World).

use crate::config::LidarMount;
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;
use foxglove::messages::{
    FrameTransform, Grid, LaserScan, PackedElementField, Pose, PoseInFrame, Quaternion, Timestamp,
    Vector2, Vector3, packed_element_field::NumericType,
};

/// Frame of the estimate (the robot's map).
pub const MAP_FRAME: &str = "map";
/// Frame of the odometry.
pub const ODOM_FRAME: &str = "odom";
/// The robot body (wheel axle centre).
pub const BASE_FRAME: &str = "base_link";
/// The lidar's origin.
pub const LASER_FRAME: &str = "laser";
/// Frame of the simulator's truth (the world's; it coincides with `map` at the start).
pub const WORLD_FRAME: &str = "world";

/// The run clock's `t` as a Foxglove timestamp (seconds since the run started).
pub fn timestamp(t_s: f64) -> Timestamp {
    let nanos = nanos(t_s);
    Timestamp::new(
        (nanos / 1_000_000_000) as u32,
        (nanos % 1_000_000_000) as u32,
    )
}

/// The run clock's `t` in nanoseconds (negative and non-finite times clamp to 0).
pub fn nanos(t_s: f64) -> u64 {
    if t_s.is_finite() && t_s > 0.0 {
        (t_s * 1e9).round() as u64
    } else {
        0
    }
}

/// A planar pose as a 3-D pose (rotation about z).
pub fn pose3(pose: &Pose2) -> Pose {
    Pose {
        position: Some(Vector3 {
            x: pose.x_m,
            y: pose.y_m,
            z: 0.0,
        }),
        orientation: Some(yaw_quaternion(pose.theta_rad)),
    }
}

/// The rotation by `yaw` about z.
pub fn yaw_quaternion(yaw_rad: f64) -> Quaternion {
    let half = 0.5 * yaw_rad;
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: half.sin(),
        w: half.cos(),
    }
}

/// `pose` in `frame` at `t_s`.
pub fn pose_in_frame(t_s: f64, frame: &str, pose: &Pose2) -> PoseInFrame {
    PoseInFrame {
        timestamp: Some(timestamp(t_s)),
        frame_id: frame.to_string(),
        pose: Some(pose3(pose)),
    }
}

/// The transform placing `child` at `pose` in `parent`.
pub fn frame_transform(t_s: f64, parent: &str, child: &str, pose: &Pose2) -> FrameTransform {
    FrameTransform {
        timestamp: Some(timestamp(t_s)),
        parent_frame_id: parent.to_string(),
        child_frame_id: child.to_string(),
        translation: Some(Vector3 {
            x: pose.x_m,
            y: pose.y_m,
            z: 0.0,
        }),
        rotation: Some(yaw_quaternion(pose.theta_rad)),
    }
}

/// The tf chain map → odom → base_link → laser: `estimate` is the robot in the map,
/// `odometry` in the odometry frame, so map → odom is `estimate ∘ odometry⁻¹`.
pub fn tf_chain(
    t_s: f64,
    estimate: &Pose2,
    odometry: &Pose2,
    mount: &LidarMount,
) -> [FrameTransform; 3] {
    let map_to_odom = estimate.compose(&odometry.inverse());
    let laser = Pose2::new(mount.x_m, mount.y_m, mount.yaw_rad);
    [
        frame_transform(t_s, MAP_FRAME, ODOM_FRAME, &map_to_odom),
        frame_transform(t_s, ODOM_FRAME, BASE_FRAME, odometry),
        frame_transform(t_s, BASE_FRAME, LASER_FRAME, &laser),
    ]
}

/// Refill `out` (its vectors keep their capacity) with a scan whose beams are in the robot
/// frame, as a LaserScan in the laser frame. LaserScan spaces its beams evenly from
/// `start_angle` to `end_angle`: the first and last beams' angles, unwrapped along the sweep
/// (clockwise, or counter-clockwise for a ROS 2 bag's scans; the exact per-beam angles and
/// times are on `/raw/scan`). No-returns (range 0) become NaN,
/// which the Foxglove app does not draw.
pub fn fill_laser_scan(
    out: &mut LaserScan,
    t_s: f64,
    ranges_m: &[f32],
    angles_rad: &[f32],
    quality: &[u8],
    mount_yaw_rad: f64,
) {
    let n = ranges_m.len().min(angles_rad.len()).min(quality.len());
    out.timestamp = Some(timestamp(t_s));
    if out.frame_id != LASER_FRAME {
        out.frame_id = LASER_FRAME.to_string();
    }
    out.pose = Some(pose3(&Pose2::default()));
    out.ranges.clear();
    out.intensities.clear();
    if n == 0 {
        out.start_angle = 0.0;
        out.end_angle = 0.0;
        return;
    }
    let start = f64::from(angles_rad[0]) - mount_yaw_rad;
    // The sweep is the sum of the beam-to-beam steps: at most one turn, either way.
    let sweep: f64 = angles_rad[..n]
        .windows(2)
        .map(|w| crate::geometry::wrap_angle(f64::from(w[1]) - f64::from(w[0])))
        .sum();
    out.start_angle = start;
    out.end_angle = start + sweep;
    out.ranges.extend(ranges_m[..n].iter().map(|&r| {
        if r > 0.0 && r.is_finite() {
            f64::from(r)
        } else {
            f64::NAN
        }
    }));
    out.intensities
        .extend(quality[..n].iter().map(|&q| f64::from(q)));
}

/// The occupancy grid as a Foxglove Grid of one INT8 field `log_odds` (> 0 occupied, < 0
/// free, 0 unknown); rows bottom to top, x fastest, as `OccupancyGrid` stores them.
pub fn grid_message(t_s: f64, frame: &str, grid: &OccupancyGrid) -> Grid {
    let g = grid.geometry();
    let data: Vec<u8> = grid.cells.iter().map(|&c| c as u8).collect();
    Grid {
        timestamp: Some(timestamp(t_s)),
        frame_id: frame.to_string(),
        pose: Some(pose3(&Pose2::new(g.origin_x_m, g.origin_y_m, 0.0))),
        column_count: g.width as u32,
        cell_size: Some(Vector2 {
            x: g.resolution_m,
            y: g.resolution_m,
        }),
        row_stride: g.width as u32,
        cell_stride: 1,
        fields: vec![PackedElementField {
            name: "log_odds".to_string(),
            offset: 0,
            r#type: NumericType::Int8 as i32,
        }],
        data: data.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::GridGeometry;

    #[test]
    fn timestamps_are_the_run_clock() {
        assert_eq!(timestamp(12.5), Timestamp::new(12, 500_000_000));
        assert_eq!(nanos(-1.0), 0);
        assert_eq!(nanos(f64::NAN), 0);
        assert_eq!(nanos(0.02), 20_000_000);
    }

    #[test]
    fn the_tf_chain_composes_to_the_estimate() {
        let estimate = Pose2::new(1.0, 2.0, 0.5);
        let odometry = Pose2::new(0.7, 1.5, 0.3);
        let mount = LidarMount {
            x_m: 0.05,
            y_m: 0.0,
            yaw_rad: 0.1,
        };
        let [map_odom, odom_base, base_laser] = tf_chain(1.0, &estimate, &odometry, &mount);
        let pose_of = |t: &FrameTransform| {
            let (v, q) = (t.translation.unwrap(), t.rotation.unwrap());
            Pose2::new(v.x, v.y, 2.0 * q.z.atan2(q.w))
        };
        let composed = pose_of(&map_odom).compose(&pose_of(&odom_base));
        assert!(composed.distance_to(&estimate) < 1e-12);
        assert!(composed.heading_error_to(&estimate).abs() < 1e-12);
        assert_eq!(base_laser.child_frame_id, LASER_FRAME);
        assert!((pose_of(&base_laser).theta_rad - 0.1).abs() < 1e-12);
    }

    #[test]
    fn a_scan_refills_in_place_and_sweeps_clockwise() {
        let mut scan = LaserScan::default();
        let angles = [0.0f32, -0.5, -1.0, -1.5];
        fill_laser_scan(
            &mut scan,
            1.0,
            &[1.0, 0.0, 2.0, 3.0],
            &angles,
            &[47, 0, 47, 47],
            0.0,
        );
        assert_eq!(scan.ranges.len(), 4);
        assert!(scan.ranges[1].is_nan());
        assert!((scan.end_angle - scan.start_angle + 1.5).abs() < 1e-6);
        let capacity = scan.ranges.capacity();
        fill_laser_scan(&mut scan, 2.0, &[1.0; 3], &angles[..3], &[47; 3], 0.0);
        assert_eq!(scan.ranges.len(), 3);
        assert_eq!(scan.ranges.capacity(), capacity);
        // Beams across the ±pi seam still sweep clockwise.
        fill_laser_scan(&mut scan, 3.0, &[1.0; 2], &[-3.0, 3.0], &[47; 2], 0.0);
        assert!(scan.end_angle < scan.start_angle);
        // A ROS 2 bag's counter-clockwise scan sweeps the other way.
        fill_laser_scan(&mut scan, 4.0, &[1.0; 3], &[3.0, -3.2, -2.9], &[47; 3], 0.0);
        let step = (-3.2f32 + std::f32::consts::TAU - 3.0) + 0.3;
        assert!((scan.end_angle - scan.start_angle - f64::from(step)).abs() < 1e-5);
    }

    #[test]
    fn grids_keep_their_cells_and_geometry() {
        let geometry = GridGeometry::new(-1.0, -2.0, 3, 2, 0.05);
        let grid = OccupancyGrid::from_cells(geometry, vec![0, -127, 127, 5, -5, 0]).unwrap();
        let message = grid_message(0.0, MAP_FRAME, &grid);
        assert_eq!(message.column_count, 3);
        assert_eq!(message.data.len(), 6);
        assert_eq!(message.data[2] as i8, 127);
        assert_eq!(message.data[1] as i8, -127);
        let origin = message.pose.unwrap().position.unwrap();
        assert_eq!((origin.x, origin.y), (-1.0, -2.0));
    }
}
