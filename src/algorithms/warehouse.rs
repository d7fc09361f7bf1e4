//! The warehouse's geometry, plain functions: a crate's pose from one of its tags, where the
//! robot stands to pick it up by a face, and where the crates go in the goal zone.

use crate::algorithms::particle_filter::TagMeasurement;
use crate::geometry::{Pose2, wrap_angle};
use crate::map::{CellClass, OccupancyGrid};
use std::f64::consts::{FRAC_PI_2, PI};

/// A crate's centre and a face's heading in the map frame from a measurement of the tag on
/// that face, taken by a robot at `robot`: the tag sits in the middle of the face, looking
/// out along the face's normal, so the centre is half a side behind it.
pub fn crate_from_tag(robot: &Pose2, tag: &TagMeasurement, side_m: f64) -> Pose2 {
    let t = tag_in_map(robot, tag);
    let half = 0.5 * side_m;
    Pose2::new(
        t.x_m - half * t.theta_rad.cos(),
        t.y_m - half * t.theta_rad.sin(),
        t.theta_rad,
    )
}

/// A tag's centre and facing in the map frame from its measurement by a robot at `robot`
/// (the inverse of `TagMeasurement::predicted`).
pub fn tag_in_map(robot: &Pose2, tag: &TagMeasurement) -> Pose2 {
    let (x, y) = robot.transform_point(
        tag.range_m * tag.bearing_rad.cos(),
        tag.range_m * tag.bearing_rad.sin(),
    );
    Pose2::new(x, y, wrap_angle(robot.theta_rad + tag.yaw_rad))
}

/// The mean of crate poses measured from any of its faces: the centres' mean, and the faces'
/// heading reduced to a quarter turn (a cube looks the same turned by one) as a circular
/// mean of four times the angle. None for no poses.
pub fn mean_crate_pose(poses: &[Pose2]) -> Option<Pose2> {
    if poses.is_empty() {
        return None;
    }
    let n = poses.len() as f64;
    let (mut x, mut y, mut s, mut c) = (0.0, 0.0, 0.0, 0.0);
    for p in poses {
        x += p.x_m;
        y += p.y_m;
        s += (4.0 * p.theta_rad).sin();
        c += (4.0 * p.theta_rad).cos();
    }
    Some(Pose2::new(x / n, y / n, s.atan2(c) / 4.0))
}

/// The outward normals of a crate's four faces, the one facing `from` first, then the two
/// beside it, then the far one: the order to try approaches in.
pub fn faces_towards(crate_pose: &Pose2, from: [f64; 2]) -> [f64; 4] {
    let towards = (from[1] - crate_pose.y_m).atan2(from[0] - crate_pose.x_m);
    let mut faces = [0.0f64; 4];
    for (k, f) in faces.iter_mut().enumerate() {
        *f = wrap_angle(crate_pose.theta_rad + k as f64 * FRAC_PI_2);
    }
    faces.sort_by(|a, b| {
        wrap_angle(a - towards)
            .abs()
            .total_cmp(&wrap_angle(b - towards).abs())
    });
    faces
}

/// The robot's pose `distance_m` out from the centre of the crate at `centre` along the
/// face normal `face_rad`, facing the crate.
pub fn pose_facing(centre: [f64; 2], face_rad: f64, distance_m: f64) -> Pose2 {
    let (s, c) = face_rad.sin_cos();
    Pose2::new(
        centre[0] + distance_m * c,
        centre[1] + distance_m * s,
        wrap_angle(face_rad + PI),
    )
}

/// Where the crates go in a square goal zone: stacks of at most `levels` crates, side by
/// side along x through the zone's centre, `gap_m` between them. Slot `k` of `count` is
/// (centre, level): the lowest levels of a stack first, then the next stack. None when the
/// stacks do not fit in the zone (with half a gap to its edge).
pub fn stack_slots(
    zone_centre: [f64; 2],
    zone_side_m: f64,
    crate_side_m: f64,
    gap_m: f64,
    levels: usize,
    count: usize,
) -> Option<Vec<([f64; 2], usize)>> {
    let levels = levels.max(1);
    let stacks = count.div_ceil(levels);
    let pitch = crate_side_m + gap_m;
    let width = stacks as f64 * pitch;
    if count > 0 && width > zone_side_m {
        return None;
    }
    let first = zone_centre[0] - 0.5 * (stacks as f64 - 1.0) * pitch;
    Some(
        (0..count)
            .map(|k| {
                let stack = k / levels;
                ([first + stack as f64 * pitch, zone_centre[1]], k % levels)
            })
            .collect(),
    )
}

/// How many crates of `crate_side_m` high a fork lifting `lift_height_m` can stack: one on
/// the floor, and one more for each crate the raised fork's load clears by `clearance_m`.
pub fn stack_levels(lift_height_m: f64, crate_side_m: f64, clearance_m: f64) -> usize {
    if crate_side_m <= 0.0 || !lift_height_m.is_finite() {
        return 1;
    }
    let above = ((lift_height_m - clearance_m) / crate_side_m).floor();
    1 + above.clamp(0.0, 8.0) as usize
}

/// Things in the map that could be crates: groups of occupied cells (touching, diagonals
/// included) whose bounding box is at most `max_extent_m` either way and that are at least
/// `min_cells` cells; their centres, m. The lidar maps a crate long before the camera is near
/// enough to read its tag: these are the places to go and look.
pub fn crate_candidates(
    grid: &OccupancyGrid,
    max_extent_m: f64,
    min_cells: usize,
) -> Vec<[f64; 2]> {
    let g = *grid.geometry();
    let (w, h) = (g.width, g.height);
    let occupied = |i: usize| CellClass::of(grid.cells[i]) == CellClass::Occupied;
    let mut seen = vec![false; w * h];
    let mut stack = Vec::new();
    let mut found = Vec::new();
    let max_cells_across = (max_extent_m / g.resolution_m).floor() as usize;
    for start in 0..w * h {
        if seen[start] || !occupied(start) {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        let (mut sx, mut sy, mut n) = (0usize, 0usize, 0usize);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            (sx, sy, n) = (sx + x, sy + y, n + 1);
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if !seen[j] && occupied(j) {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        let small = x1 - x0 < max_cells_across && y1 - y0 < max_cells_across;
        if small && n >= min_cells {
            let (cx, cy) = g.cell_center(0, 0);
            found.push([
                cx + sx as f64 / n as f64 * g.resolution_m,
                cy + sy as f64 / n as f64 * g.resolution_m,
            ]);
        }
    }
    found
}

/// The share of the cells whose centres lie in the square of side `side_m` about `centre`
/// that the map knows to be free (0 when no cell's centre is in it).
pub fn free_share(grid: &OccupancyGrid, centre: [f64; 2], side_m: f64) -> f64 {
    let g = grid.geometry();
    let half = 0.5 * side_m;
    let (mut free, mut all) = (0usize, 0usize);
    for y in 0..g.height {
        for x in 0..g.width {
            let (cx, cy) = g.cell_center(x as i64, y as i64);
            if (cx - centre[0]).abs() <= half && (cy - centre[1]).abs() <= half {
                all += 1;
                if CellClass::of(grid.cells[g.index(x, y)]) == CellClass::Free {
                    free += 1;
                }
            }
        }
    }
    if all == 0 {
        0.0
    } else {
        free as f64 / all as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tag_gives_the_crate_behind_it() {
        // A robot at (1, 0) facing +x sees a tag 0.5 m straight ahead looking back at it.
        let robot = Pose2::new(1.0, 0.0, 0.0);
        let tag = TagMeasurement {
            id: 11,
            range_m: 0.5,
            bearing_rad: 0.0,
            yaw_rad: PI,
        };
        let c = crate_from_tag(&robot, &tag, 0.12);
        assert!((c.x_m - 1.56).abs() < 1e-12 && c.y_m.abs() < 1e-12, "{c:?}");
        // Turned: the robot faces +y and the tag is 0.3 m to its right, looking at -x.
        let robot = Pose2::new(0.0, 0.0, FRAC_PI_2);
        let tag = TagMeasurement {
            id: 11,
            range_m: 0.3,
            bearing_rad: -FRAC_PI_2,
            yaw_rad: FRAC_PI_2,
        };
        let c = crate_from_tag(&robot, &tag, 0.2);
        assert!((c.x_m - 0.4).abs() < 1e-12 && c.y_m.abs() < 1e-12, "{c:?}");
    }

    #[test]
    fn the_mean_pose_takes_faces_a_quarter_turn_apart_as_one_heading() {
        let poses = [
            Pose2::new(1.0, 2.0, 0.1),
            Pose2::new(1.2, 2.2, 0.1 + FRAC_PI_2),
            Pose2::new(1.1, 2.1, 0.1 - PI),
        ];
        let m = mean_crate_pose(&poses).expect("poses");
        assert!((m.x_m - 1.1).abs() < 1e-12 && (m.y_m - 2.1).abs() < 1e-12);
        assert!((m.theta_rad - 0.1).abs() < 1e-9, "{}", m.theta_rad);
        // Across the quarter-turn wrap: 44 and -44 degrees are 2 degrees apart.
        let near_wrap = [
            Pose2::new(0.0, 0.0, 44f64.to_radians()),
            Pose2::new(0.0, 0.0, -44f64.to_radians()),
        ];
        let m = mean_crate_pose(&near_wrap).expect("poses");
        assert!(
            (wrap_angle(4.0 * m.theta_rad) - PI).abs() < 1e-9
                || (wrap_angle(4.0 * m.theta_rad) + PI).abs() < 1e-9
        );
        assert_eq!(mean_crate_pose(&[]), None);
    }

    #[test]
    fn the_face_towards_the_robot_comes_first_and_the_far_one_last() {
        let crate_pose = Pose2::new(0.0, 0.0, 0.2);
        let faces = faces_towards(&crate_pose, [-1.0, 0.1]);
        assert!(
            (wrap_angle(faces[0] - (0.2 + PI))).abs() < 1e-12,
            "{faces:?}"
        );
        assert!((wrap_angle(faces[3] - 0.2)).abs() < 1e-12, "{faces:?}");
        let stand = pose_facing([0.0, 0.0], faces[0], 0.3);
        assert!(stand.x_m < -0.28 && (wrap_angle(stand.theta_rad - 0.2)).abs() < 1e-12);
    }

    #[test]
    fn slots_fill_a_stack_then_the_next_within_the_zone() {
        let slots = stack_slots([1.0, 1.0], 0.5, 0.12, 0.1, 2, 3).expect("fits");
        assert_eq!(slots.len(), 3);
        assert_eq!(slots[0].1, 0);
        assert_eq!(slots[1], (slots[0].0, 1), "on the first crate");
        assert_eq!(slots[2].1, 0);
        assert!((slots[2].0[0] - slots[0].0[0] - 0.22).abs() < 1e-12);
        assert!((0.5 * (slots[0].0[0] + slots[2].0[0]) - 1.0).abs() < 1e-12);
        // Three stacks of one do not fit in a 0.5 m zone at this gap.
        assert_eq!(stack_slots([0.0, 0.0], 0.5, 0.12, 0.1, 1, 3), None);
        assert_eq!(stack_levels(0.15, 0.12, 0.01), 2);
        assert_eq!(stack_levels(0.1, 0.12, 0.01), 1);
        assert_eq!(stack_levels(0.3, 0.12, 0.01), 3);
    }
    #[test]
    fn small_blobs_are_candidates_and_walls_and_boxes_are_not() {
        let mut grid = OccupancyGrid::new(0.0, 0.0, 60, 60, 0.05);
        let mut fill = |x0: i64, y0: i64, x1: i64, y1: i64| {
            for y in y0..=y1 {
                for x in x0..=x1 {
                    if let Some(c) = grid.cell_mut(x, y) {
                        *c = 100;
                    }
                }
            }
        };
        // A crate's 3 x 3 cells, a wall 2 cells thick across the grid, a 0.4 m box, and a
        // single speck.
        fill(10, 10, 12, 12);
        fill(0, 40, 59, 41);
        fill(30, 10, 37, 17);
        fill(50, 20, 50, 20);
        let found = crate_candidates(&grid, 0.25, 2);
        assert_eq!(found.len(), 1, "{found:?}");
        let (cx, cy) = grid.geometry().cell_center(11, 11);
        assert!((found[0][0] - cx).abs() < 1e-9 && (found[0][1] - cy).abs() < 1e-9);
    }

    #[test]
    fn the_free_share_counts_the_known_free_cells_of_a_square() {
        let mut grid = OccupancyGrid::new(0.0, 0.0, 20, 20, 0.05);
        assert_eq!(free_share(&grid, [0.5, 0.5], 0.5), 0.0, "all unknown");
        for c in grid.cells.iter_mut() {
            *c = -50;
        }
        assert_eq!(free_share(&grid, [0.5, 0.5], 0.5), 1.0);
        // A crate in the middle: 4 of the 100 cells occupied.
        for (x, y) in [(9, 9), (10, 9), (9, 10), (10, 10)] {
            if let Some(c) = grid.cell_mut(x, y) {
                *c = 100;
            }
        }
        assert!((free_share(&grid, [0.5, 0.5], 0.5) - 0.96).abs() < 1e-12);
        assert_eq!(free_share(&grid, [5.0, 5.0], 0.5), 0.0, "outside the map");
    }
}
