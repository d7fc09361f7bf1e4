//! Where to drive to tell ambiguous poses apart: among short straight moves in the robot
//! frame that are free for every candidate on the map, the one from whose end point each
//! candidate's predicted scan (ray casts on the map from its corresponding pose) is least
//! explained by the others, scored as the evidence check scores keyframes (the graded inlier
//! fraction on the distance grid). That is what the check needs to see: a view where the
//! candidates' scans merely differ by a few centimetres a beam (a wall a little further away)
//! tells them apart less than one where a box or a door of one candidate falls on free space
//! of the other.

use super::global_match::{DistanceMap, GlobalMatchParams, inlier_fraction};
use crate::algorithms::raycast::cast_ray;
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;

/// Directions tried (evenly over a full turn, robot frame).
pub const MOVE_DIRECTIONS: usize = 16;
/// Lengths tried, m.
pub const MOVE_LENGTHS_M: [f64; 5] = [0.3, 0.6, 0.9, 1.2, 1.5];
/// Beams of each predicted scan (as many as a keyframe keeps of a 360-beam scan).
const PREDICTED_BEAMS: usize = 90;
/// Of two moves whose views tell the candidates apart within this share, the shorter.
const ALIKE_SHARE: f64 = 0.02;

/// A straight move in the robot frame: turn to `direction_rad`, then drive `length_m`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StraightMove {
    /// Direction, robot frame, rad.
    pub direction_rad: f64,
    /// Length, m.
    pub length_m: f64,
    /// Mean over ordered candidate pairs of the share of one candidate's predicted scan that
    /// the other's pose leaves unexplained (1 - graded inlier fraction), in [0, 1].
    pub unexplained_share: f64,
}

/// The move (of [`MOVE_DIRECTIONS`] x [`MOVE_LENGTHS_M`]) whose end poses' predicted scans
/// the other candidates explain least (see the module; `params` as the evidence check's:
/// its inlier distance and point range), among those whose whole segment is free (map
/// log-odds below 0) and at least `clearance_m` from every obstacle (`distances`) for every
/// candidate, and whose view leaves at least `1 - near_best_ratio` of a scan unexplained
/// (less could not rule a twin out even alone). `None` with fewer than two candidates or no
/// such move (exact twins: nothing to drive to).
pub fn choose_disambiguating_move(
    map: &OccupancyGrid,
    distances: &DistanceMap,
    candidates: &[Pose2],
    clearance_m: f64,
    params: &GlobalMatchParams,
) -> Option<StraightMove> {
    if candidates.len() < 2 {
        return None;
    }
    let mut best: Option<StraightMove> = None;
    let mut scans: Vec<Vec<[f32; 2]>> = vec![Vec::with_capacity(PREDICTED_BEAMS); candidates.len()];
    let max_range_m = params.max_point_range_m;
    for k in 0..MOVE_DIRECTIONS {
        let direction = k as f64 * std::f64::consts::TAU / MOVE_DIRECTIONS as f64;
        let (s, c) = direction.sin_cos();
        let mut free_to_m = 0.0;
        for &length in &MOVE_LENGTHS_M {
            // Free along the new part of the segment, for every candidate.
            let mut along = free_to_m;
            let free = loop {
                along += 0.05;
                if along > length + 1e-9 {
                    break true;
                }
                let ok = candidates.iter().all(|p| {
                    let (x, y) = p.transform_point(along * c, along * s);
                    let cell_free = map
                        .geometry()
                        .cell_of(x, y)
                        .is_some_and(|(ix, iy)| map.get(ix, iy) < 0);
                    cell_free && f64::from(distances.distance_at(x as f32, y as f32)) >= clearance_m
                });
                if !ok {
                    break false;
                }
            };
            if !free {
                break;
            }
            free_to_m = length;
            let ends: Vec<Pose2> = candidates
                .iter()
                .map(|p| p.compose(&Pose2::new(length * c, length * s, direction)))
                .collect();
            // Each candidate's predicted scan: its returns in the end pose's frame (no return
            // within the range is no point, as in a keyframe).
            for (end, scan) in ends.iter().zip(&mut scans) {
                scan.clear();
                for j in 0..PREDICTED_BEAMS {
                    let a = j as f64 * std::f64::consts::TAU / PREDICTED_BEAMS as f64;
                    if let Some(r) = cast_ray(map, end.x_m, end.y_m, end.theta_rad + a, max_range_m)
                    {
                        scan.push([(r * a.cos()) as f32, (r * a.sin()) as f32]);
                    }
                }
            }
            let (mut sum, mut pairs) = (0.0, 0usize);
            for (i, scan) in scans.iter().enumerate() {
                for (j, other) in ends.iter().enumerate() {
                    if i != j {
                        sum += 1.0 - inlier_fraction(distances, scan, params, other);
                        pairs += 1;
                    }
                }
            }
            let unexplained = sum / pairs.max(1) as f64;
            // A view that leaves less of a twin's scan unexplained than the check's margin
            // could not rule it out even alone: not worth the drive.
            let telling = unexplained >= 1.0 - params.near_best_ratio;
            let better = best.is_none_or(|b| unexplained > b.unexplained_share + ALIKE_SHARE);
            if telling && better {
                best = Some(StraightMove {
                    direction_rad: crate::geometry::wrap_angle(direction),
                    length_m: length,
                    unexplained_share: unexplained,
                });
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::test_worlds::identical_rooms;

    fn distances_of(map: &OccupancyGrid) -> Vec<f32> {
        let g = *map.geometry();
        let walls: Vec<(f64, f64)> = (0..g.height as i64)
            .flat_map(|y| (0..g.width as i64).map(move |x| (x, y)))
            .filter(|&(x, y)| map.get(x, y) > 0)
            .map(|(x, y)| g.cell_center(x, y))
            .collect();
        (0..g.height as i64)
            .flat_map(|y| (0..g.width as i64).map(move |x| (x, y)))
            .map(|(x, y)| {
                let (cx, cy) = g.cell_center(x, y);
                // From the wall cell's face, as the likelihood field measures: a ray's end on
                // a cell boundary scores alike on either side.
                let centres = walls
                    .iter()
                    .filter(|w| (w.0 - cx).abs() < 0.5 && (w.1 - cy).abs() < 0.5)
                    .map(|w| ((w.0 - cx).powi(2) + (w.1 - cy).powi(2)).sqrt() as f32)
                    .fold(0.5f32, f32::min);
                (centres - 0.5 * g.resolution_m as f32).max(0.0)
            })
            .collect()
    }

    #[test]
    fn the_move_is_free_for_both_candidates_and_tells_them_apart() {
        let map = identical_rooms();
        let d = distances_of(&map);
        let distances = DistanceMap {
            distances_m: &d,
            geometry: map.geometry(),
        };
        // The two box-less middle rooms, a half turn apart.
        let a = Pose2::new(0.3, -1.2, 0.0);
        let b = Pose2::new(-0.3, 1.2, std::f64::consts::PI);
        // The shipped check (slam.ron): a view must leave 7 % of a twin's scan unexplained.
        let params = <crate::config::SlamConfig as crate::config::ConfigFile>::embedded()
            .expect("embedded slam.ron")
            .localization
            .global_match;
        let m =
            choose_disambiguating_move(&map, &distances, &[a, b], 0.2, &params).expect("a move");
        assert!(m.unexplained_share > 0.05, "{m:?}");
        for p in [a, b] {
            let end = p.compose(&Pose2::new(
                m.length_m * m.direction_rad.cos(),
                m.length_m * m.direction_rad.sin(),
                0.0,
            ));
            assert!(
                f64::from(distances.distance_at(end.x_m as f32, end.y_m as f32)) >= 0.2,
                "{m:?} ends near a wall from {p:?}"
            );
        }
        // Exact twins (the mirror hall, a half turn about its centre): no view tells them
        // apart, so no move is worth driving.
        let hall = crate::map::test_worlds::mirror_hall();
        let d = distances_of(&hall);
        let hall_distances = DistanceMap {
            distances_m: &d,
            geometry: hall.geometry(),
        };
        let p = Pose2::new(-1.0, 0.8, 0.3);
        let twin = Pose2::new(1.0, -0.8, 0.3 + std::f64::consts::PI);
        assert_eq!(
            choose_disambiguating_move(&hall, &hall_distances, &[p, twin], 0.2, &params),
            None
        );
        // One candidate: nothing to tell apart.
        assert!(choose_disambiguating_move(&map, &distances, &[a], 0.2, &params).is_none());
    }
}
