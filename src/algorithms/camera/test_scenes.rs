//! Scenes for the camera's and the detector's tests and benches: a room with one tag on a
//! wall and the robot placed to look at it from a given distance and angle, and tag-free
//! views of the test worlds (walls, floor, crates without tags).

use super::model::CameraMount;
use super::scene::PlacedCrate;
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;
use crate::worlds::objects::{CratePlacement, TagPlacement};
use rand::RngExt;
use std::f64::consts::PI;

/// An id outside tag36h11: a crate printed with it shows no tag.
pub const NO_TAG: u32 = 100_000;

/// A 6 m x 6 m room of 0.05 m cells (one-cell walls on its border, origin at its centre) and
/// a tag of `size_m` on the middle of its east wall's inner face (x = 2.95), facing west.
pub fn tag_room(id: u32, size_m: f64) -> (OccupancyGrid, TagPlacement) {
    let n = 120;
    let mut grid = OccupancyGrid::new(-3.0, -3.0, n, n, 0.05);
    for i in 0..n as i64 {
        for j in 1..n as i64 - 1 {
            grid.set(i, j, -127);
        }
        grid.set(i, 0, 127);
        grid.set(i, n as i64 - 1, 127);
        grid.set(0, i, 127);
        grid.set(n as i64 - 1, i, 127);
    }
    let tag = TagPlacement {
        id,
        x: 2.95,
        y: 0.0,
        yaw: PI,
        size_m,
    };
    (grid, tag)
}

/// The robot's pose that puts the camera's optical centre `distance_m` from the tag's centre
/// (horizontally), `angle_rad` off the tag's normal (CCW seen from above), its optical axis
/// `look_offset_rad` (CCW) off the line to the tag's centre.
pub fn robot_viewing_tag(
    tag: &TagPlacement,
    mount: &CameraMount,
    distance_m: f64,
    angle_rad: f64,
    look_offset_rad: f64,
) -> Pose2 {
    let direction = tag.yaw + angle_rad;
    let camera = (
        tag.x + distance_m * direction.cos(),
        tag.y + distance_m * direction.sin(),
    );
    let heading = direction + PI + look_offset_rad - mount.yaw_rad;
    let (s, c) = heading.sin_cos();
    Pose2::new(
        camera.0 - (c * mount.x_m - s * mount.y_m),
        camera.1 - (s * mount.x_m + c * mount.y_m),
        heading,
    )
}

/// A random tag-free view: the robot somewhere free in `grid` (cells with log-odds < 0),
/// heading anywhere, with up to three tagless crates (some stacked) in front of it within
/// 1.5 m.
pub fn random_tag_free_view<R: rand::Rng + ?Sized>(
    grid: &OccupancyGrid,
    rng: &mut R,
) -> (Pose2, Vec<PlacedCrate>) {
    let g = *grid.geometry();
    let free: Vec<usize> = grid
        .cells
        .iter()
        .enumerate()
        .filter(|(_, v)| **v < 0)
        .map(|(i, _)| i)
        .collect();
    let index = free[rng.random_range(0..free.len())];
    let (x, y) = g.cell_center((index % g.width) as i64, (index / g.width) as i64);
    let heading = rng.random_range(-PI..PI);
    let robot = Pose2::new(x, y, heading);
    let crates = (0..rng.random_range(0..=3u32))
        .map(|k| {
            let ahead = rng.random_range(0.3..1.5);
            let side = rng.random_range(-0.5..0.5);
            let (cx, cy) = robot.transform_point(ahead, side);
            let size_m = rng.random_range(0.08..0.2);
            PlacedCrate {
                placement: CratePlacement {
                    id: k,
                    x: cx,
                    y: cy,
                    yaw: rng.random_range(-PI..PI),
                    size_m,
                    tag: NO_TAG,
                },
                z_m: if k == 2 { size_m } else { 0.0 },
            }
        })
        .collect();
    (robot, crates)
}

/// Poses of a calibration board (camera_from_board, the board's frame as
/// [`crate::algorithms::camera_calibration::AprilGrid`]'s) for `count` views: 0.28 to
/// 0.44 m away, tilted up to about 0.55 rad about both of its axes, rolled up to 0.3 rad and
/// moved about the image so that its corners reach the lens' distorted edges. Deterministic.
pub fn calibration_board_poses(count: usize) -> Vec<glam::DAffine3> {
    use glam::{DAffine3, DMat3, DVec3, EulerRot};
    // Facing the camera: the board's x along the image's, its y up the image, its face
    // toward the camera.
    let facing = DMat3::from_rotation_x(PI);
    (0..count)
        .map(|k| {
            let k = k as f64;
            let tilt = DMat3::from_euler(
                EulerRot::XYZ,
                0.55 * (2.1 * k + 0.4).sin(),
                0.55 * (1.3 * k + 1.1).cos(),
                0.3 * (0.7 * k).sin(),
            );
            let z = 0.36 + 0.08 * (0.9 * k).sin();
            let t = DVec3::new(0.06 * (1.7 * k).sin(), 0.045 * (2.3 * k).cos(), z);
            DAffine3::from_mat3_translation(facing * tilt, t)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_camera_lands_where_asked_and_looks_at_the_tag() {
        let (_, tag) = tag_room(3, 0.08);
        let mount = CameraMount {
            x_m: 0.09,
            y_m: 0.01,
            z_m: 0.12,
            yaw_rad: 0.2,
            pitch_rad: 0.0,
        };
        let robot = robot_viewing_tag(&tag, &mount, 1.0, 0.5, 0.0);
        let pose = mount.world_from_camera(&robot);
        let centre = pose.translation;
        assert!(((centre.x - tag.x).hypot(centre.y - tag.y) - 1.0).abs() < 1e-9);
        let axis = pose.transform_vector3(glam::DVec3::Z);
        let to_tag = glam::DVec3::new(tag.x - centre.x, tag.y - centre.y, 0.0).normalize();
        assert!((axis - to_tag).length() < 1e-9, "{axis} {to_tag}");
        let bearing = (centre.y - tag.y).atan2(centre.x - tag.x);
        assert!((crate::geometry::wrap_angle(bearing - tag.yaw) - 0.5).abs() < 1e-9);
    }
}
