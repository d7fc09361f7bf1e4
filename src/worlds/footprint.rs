//! A crate's footprint on the floor: an oriented square, and the geometry the world file's
//! checks and the simulator (lidar, collisions, the fork) ask of it. Exact, not rasterised:
//! a 0.12 m crate is under three 0.05 m cells wide, and turned crates would lose their shape.

use super::objects::CratePlacement;
use crate::geometry::Pose2;
use crate::map::GridGeometry;

/// Overlaps thinner than this are touching, m (two crates side by side, a crate on a cell
/// boundary).
const TOUCH_M: f64 = 1e-9;

/// An oriented square: its centre and heading (`pose`, the heading a face's normal) and half
/// its side.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Footprint {
    /// Centre and heading.
    pub pose: Pose2,
    /// Half the side, m.
    pub half_m: f64,
}

impl CratePlacement {
    /// Where the crate stands as placed.
    pub fn footprint(&self) -> Footprint {
        Footprint::new(Pose2::new(self.x, self.y, self.yaw), self.size_m)
    }
}

impl Footprint {
    /// The square of side `side_m` at `pose`.
    pub fn new(pose: Pose2, side_m: f64) -> Self {
        Self {
            pose,
            half_m: 0.5 * side_m,
        }
    }

    /// The four corners, counter-clockwise from the one at local (+half, +half).
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let h = self.half_m;
        [(h, h), (-h, h), (-h, -h), (h, -h)].map(|(x, y)| {
            let (wx, wy) = self.pose.transform_point(x, y);
            [wx, wy]
        })
    }

    /// Whether the point lies inside or on the square.
    pub fn contains(&self, x_m: f64, y_m: f64) -> bool {
        let (lx, ly) = self.pose.to_local(x_m, y_m);
        lx.abs() <= self.half_m && ly.abs() <= self.half_m
    }

    /// Distance along the ray from `(x_m, y_m)` heading `angle_rad` to where it enters the
    /// square, within `max_m`: 0 from inside, None when it misses (a slab test in the
    /// square's frame).
    pub fn ray_entry(&self, x_m: f64, y_m: f64, angle_rad: f64, max_m: f64) -> Option<f64> {
        let (ox, oy) = self.pose.to_local(x_m, y_m);
        let (s, c) = (angle_rad - self.pose.theta_rad).sin_cos();
        let (mut enter, mut leave) = (0.0f64, max_m);
        for (o, d) in [(ox, c), (oy, s)] {
            if d.abs() < 1e-12 {
                if o.abs() > self.half_m {
                    return None;
                }
            } else {
                let (t0, t1) = ((-self.half_m - o) / d, (self.half_m - o) / d);
                enter = enter.max(t0.min(t1));
                leave = leave.min(t0.max(t1));
            }
        }
        (enter <= leave).then_some(enter)
    }

    /// Distance from the point to the square, m (0 inside).
    pub fn distance_to(&self, x_m: f64, y_m: f64) -> f64 {
        let (lx, ly) = self.pose.to_local(x_m, y_m);
        let dx = (lx.abs() - self.half_m).max(0.0);
        let dy = (ly.abs() - self.half_m).max(0.0);
        dx.hypot(dy)
    }

    /// Whether a disc of `radius_m` at the point overlaps the square (touching is not).
    pub fn overlaps_disc(&self, x_m: f64, y_m: f64, radius_m: f64) -> bool {
        self.distance_to(x_m, y_m) < radius_m - TOUCH_M
    }

    /// Whether the two squares overlap (touching is not): separating axes, the faces of both.
    pub fn overlaps(&self, other: &Footprint) -> bool {
        let (a, b) = (self.corners(), other.corners());
        [self.pose.theta_rad, other.pose.theta_rad]
            .iter()
            .flat_map(|&t| [t, t + std::f64::consts::FRAC_PI_2])
            .all(|axis| {
                let (s, c) = axis.sin_cos();
                let project = |ps: &[[f64; 2]; 4]| {
                    ps.iter()
                        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                            let v = p[0] * c + p[1] * s;
                            (lo.min(v), hi.max(v))
                        })
                };
                let ((a0, a1), (b0, b1)) = (project(&a), project(&b));
                a1 - TOUCH_M > b0 && b1 - TOUCH_M > a0
            })
    }

    /// The cells of `geometry` the square overlaps (touching a cell's edge is not), inside
    /// the grid or not.
    pub fn cells(&self, geometry: &GridGeometry) -> Vec<(i64, i64)> {
        let corners = self.corners();
        let res = geometry.resolution_m;
        let span = |k: usize, origin: f64| {
            let lo = corners.iter().map(|c| c[k]).fold(f64::INFINITY, f64::min);
            let hi = corners
                .iter()
                .map(|c| c[k])
                .fold(f64::NEG_INFINITY, f64::max);
            (
                ((lo - origin) / res).floor() as i64,
                ((hi - origin) / res).floor() as i64,
            )
        };
        let (x0, x1) = span(0, geometry.origin_x_m);
        let (y0, y1) = span(1, geometry.origin_y_m);
        let mut cells = Vec::new();
        for cy in y0..=y1 {
            for cx in x0..=x1 {
                let (ccx, ccy) = geometry.cell_center(cx, cy);
                let cell = Footprint::new(Pose2::new(ccx, ccy, 0.0), res);
                if self.overlaps(&cell) {
                    cells.push((cx, cy));
                }
            }
        }
        cells
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_4;

    fn square(x: f64, y: f64, yaw: f64, side: f64) -> Footprint {
        Footprint::new(Pose2::new(x, y, yaw), side)
    }

    #[test]
    fn rays_enter_the_square_at_its_face_or_miss_it() {
        let s = square(1.0, 0.0, 0.0, 0.2);
        let d = s.ray_entry(0.0, 0.0, 0.0, 5.0).expect("hits");
        assert!((d - 0.9).abs() < 1e-12, "{d}");
        assert_eq!(s.ray_entry(0.0, 0.0, 0.0, 0.8), None, "out of range");
        assert_eq!(s.ray_entry(0.0, 0.0, std::f64::consts::PI, 5.0), None);
        assert_eq!(s.ray_entry(0.0, 0.2, 0.0, 5.0), None, "passes above");
        assert_eq!(s.ray_entry(1.0, 0.05, 2.0, 5.0), Some(0.0), "from inside");
        // Turned 45 degrees: the corner points at the origin, sqrt(2) * 0.1 from the centre.
        let d = square(1.0, 0.0, FRAC_PI_4, 0.2)
            .ray_entry(0.0, 0.0, 0.0, 5.0)
            .expect("hits");
        assert!((d - (1.0 - 0.1 * 2f64.sqrt())).abs() < 1e-12, "{d}");
    }

    #[test]
    fn discs_and_squares_overlap_only_past_touching() {
        let s = square(0.0, 0.0, 0.0, 0.2);
        assert!(s.overlaps_disc(0.19, 0.0, 0.1));
        assert!(!s.overlaps_disc(0.2, 0.0, 0.1), "touching");
        // Off the corner: the distance is to the corner.
        assert!(!s.overlaps_disc(0.175, 0.175, 0.1));
        assert!(s.overlaps_disc(0.16, 0.16, 0.1));
        assert!(s.contains(0.1, -0.1) && !s.contains(0.1001, 0.0));
        let side_by_side = square(0.2, 0.0, 0.0, 0.2);
        assert!(!s.overlaps(&side_by_side));
        assert!(s.overlaps(&square(0.19, 0.0, 0.0, 0.2)));
        // A diamond whose corner reaches past the face, and one that stops short of it.
        assert!(s.overlaps(&square(0.2, 0.0, FRAC_PI_4, 0.2)));
        assert!(!s.overlaps(&square(0.25, 0.0, FRAC_PI_4, 0.2)));
        // Separated only along a diamond's own axis (the corners' box would overlap).
        assert!(!s.overlaps(&square(0.22, 0.22, FRAC_PI_4, 0.2)));
    }

    #[test]
    fn the_cells_a_square_covers() {
        let geometry = GridGeometry::new(0.0, 0.0, 20, 20, 0.05);
        // Aligned with the cell edges: exactly 2 x 2 cells.
        let mut cells = square(0.5, 0.5, 0.0, 0.1).cells(&geometry);
        cells.sort();
        assert_eq!(cells, vec![(9, 9), (9, 10), (10, 9), (10, 10)]);
        // Turned 45 degrees, 0.1 m side: its corners reach 0.0707 m, into a 4 x 4 box of
        // cells but not its corner cells.
        let cells = square(0.5, 0.5, FRAC_PI_4, 0.1).cells(&geometry);
        assert_eq!(cells.len(), 12, "{cells:?}");
        assert!(!cells.contains(&(8, 8)));
    }
}
