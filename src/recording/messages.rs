//! Plain conversions from the stack's data to Foxglove's well-known schemas (no World).

use crate::config::LidarMount;
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;
use foxglove::messages::{
    Color, Duration, FrameTransform, Grid, LaserScan, LinePrimitive, PackedElementField, Point3,
    Pose, PoseInFrame, Quaternion, SceneEntity, SceneUpdate, TextPrimitive, Timestamp, Vector2,
    Vector3, line_primitive, packed_element_field::NumericType,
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

/// What the collision guard decided on one tick, for `/guard`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuardDrawing {
    /// The command before the guard (m/s, rad/s).
    pub commanded: (f64, f64),
    /// The command let through.
    pub guarded: (f64, f64),
    /// The share of the command let through (1: untouched, 0: stopped).
    pub fraction: f64,
    /// Radius of the disc kept clear (robot radius plus margin), m.
    pub guard_radius_m: f64,
    /// Arc length the guarded command reaches, held then braked, m.
    pub reach_m: f64,
}

/// Segments of the drawn circles.
const DISC_SEGMENTS: usize = 32;
/// Segments of the drawn arc.
const ARC_SEGMENTS: usize = 16;

/// `/guard` as a Foxglove scene in the robot's frame (`base_link`), one entity replaced each
/// message: the disc kept clear around the robot, the arc the guarded command drives (held,
/// then braked) and the disc where it would stop. Green when the command went through,
/// amber when slowed, red when stopped; the text gives the share let through.
pub fn guard_scene(t_s: f64, guard: &GuardDrawing) -> SceneUpdate {
    let colour = if guard.fraction >= 1.0 {
        Color {
            r: 0.1,
            g: 0.75,
            b: 0.2,
            a: 0.9,
        }
    } else if guard.fraction > 0.0 {
        Color {
            r: 1.0,
            g: 0.6,
            b: 0.0,
            a: 0.9,
        }
    } else {
        Color {
            r: 0.9,
            g: 0.1,
            b: 0.1,
            a: 0.9,
        }
    };
    let arc: Vec<Point3> =
        crate::algorithms::collision_guard::arc_points(guard.guarded, guard.reach_m, ARC_SEGMENTS)
            .map(|(x, y)| Point3 { x, y, z: 0.0 })
            .collect();
    let end = arc.last().copied().unwrap_or(Point3 {
        x: 0.0,
        y: 0.0,
        z: 0.0,
    });
    let line = |r#type: line_primitive::Type, points: Vec<Point3>| LinePrimitive {
        r#type: r#type as i32,
        pose: Some(pose3(&Pose2::default())),
        thickness: 0.01,
        scale_invariant: false,
        points,
        color: Some(colour),
        colors: Vec::new(),
        indices: Vec::new(),
    };
    let circle = |centre: Point3| {
        (0..DISC_SEGMENTS)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / DISC_SEGMENTS as f64;
                Point3 {
                    x: centre.x + guard.guard_radius_m * a.cos(),
                    y: centre.y + guard.guard_radius_m * a.sin(),
                    z: 0.0,
                }
            })
            .collect::<Vec<_>>()
    };
    let origin = Point3 {
        x: 0.0,
        y: 0.0,
        z: 0.0,
    };
    let mut lines = vec![line(line_primitive::Type::LineLoop, circle(origin))];
    if guard.reach_m > 0.0 {
        lines.push(line(line_primitive::Type::LineStrip, arc));
        lines.push(line(line_primitive::Type::LineLoop, circle(end)));
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            timestamp: Some(timestamp(t_s)),
            frame_id: BASE_FRAME.to_string(),
            id: "guard".to_string(),
            // Gone half a second after the guard stops reporting (a run that ended).
            lifetime: Some(Duration::new(0, 500_000_000)),
            frame_locked: true,
            lines,
            texts: vec![TextPrimitive {
                pose: Some(pose3(&Pose2::new(0.0, guard.guard_radius_m + 0.05, 0.0))),
                billboard: true,
                font_size: 12.0,
                scale_invariant: true,
                color: Some(colour),
                text: format!(
                    "guard {:.0} %: {:.2} m/s {:.2} rad/s",
                    100.0 * guard.fraction,
                    guard.guarded.0,
                    guard.guarded.1
                ),
            }],
            ..SceneEntity::default()
        }],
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

    /// Driving straight at 0.2 m/s with 0.3 m of reach: green, the disc, the arc ending
    /// 0.3 m ahead and the disc there; stopped: red, the disc alone.
    #[test]
    fn the_guard_scene_draws_the_disc_the_arc_and_where_it_stops() {
        let free = GuardDrawing {
            commanded: (0.2, 0.0),
            guarded: (0.2, 0.0),
            fraction: 1.0,
            guard_radius_m: 0.13,
            reach_m: 0.3,
        };
        let scene = guard_scene(1.5, &free);
        let entity = &scene.entities[0];
        assert_eq!(entity.frame_id, BASE_FRAME);
        assert_eq!(entity.lines.len(), 3);
        let end = entity.lines[1].points.last().expect("arc");
        assert!((end.x - 0.3).abs() < 1e-9 && end.y.abs() < 1e-9, "{end:?}");
        for p in &entity.lines[2].points {
            assert!(((p.x - 0.3).hypot(p.y) - 0.13).abs() < 1e-9);
        }
        assert!(entity.lines[0].color.is_some_and(|c| c.g > c.r));

        // A left turn bends the arc to +y.
        let turning = guard_scene(
            1.5,
            &GuardDrawing {
                guarded: (0.2, 1.0),
                ..free
            },
        );
        let end = turning.entities[0].lines[1]
            .points
            .last()
            .copied()
            .expect("arc");
        assert!(end.y > 0.0, "{end:?}");

        let stopped = guard_scene(
            2.0,
            &GuardDrawing {
                guarded: (0.0, 0.0),
                fraction: 0.0,
                reach_m: 0.0,
                ..free
            },
        );
        let entity = &stopped.entities[0];
        assert_eq!(entity.lines.len(), 1);
        assert!(entity.lines[0].color.is_some_and(|c| c.r > c.g));
        assert!(
            entity.texts[0].text.starts_with("guard 0 %"),
            "{}",
            entity.texts[0].text
        );
    }
}
