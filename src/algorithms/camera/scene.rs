//! What the simulated camera sees, as geometry: the walls (the grid's occupied cells standing
//! `wall_height_m` high), the floor, the crates (cubes) and the tags on walls and crates.
//! Ray intersections here; shading and the image pipeline in [`super::render`].

use crate::algorithms::ray_walk::walk_segment;
use crate::map::OccupancyGrid;
use crate::worlds::objects::{CratePlacement, TagPlacement};
use glam::{DVec2, DVec3};
use std::f64::consts::FRAC_PI_2;
use std::ops::ControlFlow;

/// How far in front of its wall or crate side a tag's paper lies, m (so that it wins the
/// depth test against the surface it is stuck on).
pub const TAG_STANDOFF_M: f64 = 0.001;

/// A crate and the height of its bottom (0 on the floor; a stacked crate sits on another).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlacedCrate {
    /// The crate.
    pub placement: CratePlacement,
    /// Height of its bottom face above the floor, m.
    pub z_m: f64,
}

/// The scene a frame is rendered from.
#[derive(Clone, Copy, Debug)]
pub struct SceneView<'a> {
    /// The walls: occupied cells.
    pub grid: &'a OccupancyGrid,
    /// Tags on the walls.
    pub tags: &'a [TagPlacement],
    /// Crates and their heights.
    pub crates: &'a [PlacedCrate],
    /// Height of every wall, m.
    pub wall_height_m: f64,
    /// Height of a wall tag's centre, m.
    pub wall_tag_centre_z_m: f64,
    /// A crate's tag (its black square) over the crate's side.
    pub crate_tag_fraction: f64,
}

impl<'a> SceneView<'a> {
    /// The scene of `grid`, `tags` and `crates` with the simulated image's wall height, tag
    /// height and crate tag size.
    pub fn new(
        grid: &'a OccupancyGrid,
        tags: &'a [TagPlacement],
        crates: &'a [PlacedCrate],
        params: &super::SimImageParams,
    ) -> Self {
        Self {
            grid,
            tags,
            crates,
            wall_height_m: params.wall_height_m,
            wall_tag_centre_z_m: params.wall_tag_centre_z_m,
            crate_tag_fraction: params.crate_tag_fraction,
        }
    }
}

/// A tag in the world: a flat square facing `right × up`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TagQuad {
    /// The tag's id.
    pub id: u32,
    /// Centre of the printed square, world, m.
    pub centre: DVec3,
    /// Unit vector to the tag's right as seen facing it.
    pub right: DVec3,
    /// Unit vector to the tag's top.
    pub up: DVec3,
    /// Side of the black square, m.
    pub size_m: f64,
}

impl TagQuad {
    /// A tag facing horizontally along `yaw` (rad), upright.
    pub fn upright(id: u32, centre: DVec3, yaw: f64, size_m: f64) -> Self {
        let (s, c) = yaw.sin_cos();
        Self {
            id,
            centre,
            right: DVec3::new(-s, c, 0.0),
            up: DVec3::Z,
            size_m,
        }
    }

    /// The direction the printed face looks.
    pub fn normal(&self) -> DVec3 {
        self.right.cross(self.up)
    }

    /// The black square's corners, world: bottom-left, bottom-right, top-right, top-left as
    /// seen facing the tag (the order of the detector's corners).
    pub fn black_corners(&self) -> [DVec3; 4] {
        let (r, u) = (self.right * self.size_m / 2.0, self.up * self.size_m / 2.0);
        let c = self.centre;
        [c - r - u, c + r - u, c + r + u, c - r + u]
    }

    /// The module (row from the top, column from the left, 0..10 with the white ring) that
    /// the point `p` on the tag's plane falls in; None outside the printed square.
    pub fn module_at(&self, p: DVec3) -> Option<(usize, usize)> {
        let module = self.size_m / super::super::apriltag::TAG36H11_BLACK_MODULES as f64;
        let half = super::super::apriltag::TAG36H11_MODULES as f64 / 2.0;
        let offset = p - self.centre;
        let column = (offset.dot(self.right) / module + half).floor();
        let row = (half - offset.dot(self.up) / module).floor();
        let n = super::super::apriltag::TAG36H11_MODULES as f64;
        ((0.0..n).contains(&column) && (0.0..n).contains(&row))
            .then_some((row as usize, column as usize))
    }
}

impl SceneView<'_> {
    /// Every tag of the scene: the wall tags, then four per crate (one on each side).
    pub fn tag_quads(&self) -> Vec<TagQuad> {
        let mut quads: Vec<TagQuad> = self
            .tags
            .iter()
            .map(|t| {
                let (s, c) = t.yaw.sin_cos();
                let centre = DVec3::new(t.x, t.y, self.wall_tag_centre_z_m)
                    + DVec3::new(c, s, 0.0) * TAG_STANDOFF_M;
                TagQuad::upright(t.id, centre, t.yaw, t.size_m)
            })
            .collect();
        for placed in self.crates {
            let b = &placed.placement;
            for side in 0..4 {
                let yaw = b.yaw + f64::from(side) * FRAC_PI_2;
                let (s, c) = yaw.sin_cos();
                let centre = DVec3::new(b.x, b.y, placed.z_m + b.size_m / 2.0)
                    + DVec3::new(c, s, 0.0) * (b.size_m / 2.0 + TAG_STANDOFF_M);
                quads.push(TagQuad::upright(
                    b.tag,
                    centre,
                    yaw,
                    b.size_m * self.crate_tag_fraction,
                ));
            }
        }
        quads
    }
}

/// What a ray meets first.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Surface {
    /// The floor at world (x, y).
    Floor(DVec2),
    /// A wall's side facing along x (`true`) or y (`false`).
    WallSide {
        /// Whether the face's normal is along x.
        x_facing: bool,
    },
    /// A wall's top.
    WallTop,
    /// A crate's side (`x_facing` in the crate's frame) or top.
    Crate {
        /// Which face: 0 and 1 the sides, 2 the top.
        face: u8,
    },
    /// Nothing: above the walls or beyond them.
    Background,
}

/// A ray's first surface and its distance along the ray (the ray's parameter: metres for a
/// unit direction; infinite for the background).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// The ray parameter of the hit.
    pub t: f64,
    /// What was hit.
    pub surface: Surface,
}

impl Hit {
    const BACKGROUND: Hit = Hit {
        t: f64::INFINITY,
        surface: Surface::Background,
    };
}

/// The floor (or the background) along the ray `origin + t * dir`, ignoring walls.
pub fn floor_or_background(origin: DVec3, dir: DVec3) -> Hit {
    if origin.z > 0.0 && dir.z < 0.0 {
        let t = -origin.z / dir.z;
        let p = origin + dir * t;
        Hit {
            t,
            surface: Surface::Floor(DVec2::new(p.x, p.y)),
        }
    } else {
        Hit::BACKGROUND
    }
}

/// The horizontal distance past which no wall can be met from `origin` (beyond the grid's
/// farthest corner), m.
pub fn walk_reach(grid: &OccupancyGrid, origin: DVec3) -> f64 {
    let g = grid.geometry();
    let (x0, y0) = (g.origin_x_m, g.origin_y_m);
    let (x1, y1) = (x0 + g.width_m(), y0 + g.height_m());
    let far_x = (origin.x - x0).abs().max((origin.x - x1).abs());
    let far_y = (origin.y - y0).abs().max((origin.y - y1).abs());
    far_x.hypot(far_y) + g.resolution_m
}

/// The first occupied cell along the horizontal segment from `a` to `b` (world, m): the
/// horizontal distance from `a` where it is entered and the cell's face entered through
/// (`Some(true)`: a face normal to x; None: `a` lies in the cell).
pub fn first_wall(grid: &OccupancyGrid, a: DVec2, b: DVec2) -> Option<(f64, Option<bool>, f64)> {
    let g = grid.geometry();
    let mut previous: Option<(usize, usize)> = None;
    let mut found = None;
    let _ = walk_segment(g, (a.x, a.y), (b.x, b.y), |cell| {
        if grid.cells.get(cell.index).is_some_and(|&v| v > 0) {
            found = Some((cell.x, cell.y, cell.entry_m, previous));
            ControlFlow::Break(())
        } else {
            previous = Some((cell.x, cell.y));
            ControlFlow::Continue(())
        }
    });
    let (x, y, entry, previous) = found?;
    if entry <= 0.0 && g.cell_of(a.x, a.y).is_some() {
        return Some((0.0, None, 0.0));
    }
    let dir = (b - a).normalize_or_zero();
    // The face crossed: from the cell walked before, else (entering the grid there) the
    // grid's edge the entry point lies on.
    let x_facing = match previous {
        Some((px, _)) => px != x,
        None => {
            let p = a + dir * entry;
            let x_edges = [g.origin_x_m, g.origin_x_m + g.width_m()];
            let y_edges = [g.origin_y_m, g.origin_y_m + g.height_m()];
            let dx = x_edges
                .iter()
                .map(|e| (p.x - e).abs())
                .fold(f64::INFINITY, f64::min);
            let dy = y_edges
                .iter()
                .map(|e| (p.y - e).abs())
                .fold(f64::INFINITY, f64::min);
            dx <= dy
        }
    };
    let (lx, ly) = g.cell_lower_left(x as i64, y as i64);
    let r = g.resolution_m;
    let coordinate = if x_facing {
        if dir.x > 0.0 { lx } else { lx + r }
    } else if dir.y > 0.0 {
        ly
    } else {
        ly + r
    };
    Some((entry, Some(x_facing), coordinate))
}

/// The walls and floor along the ray `origin + t * dir`, exactly: a walk of the grid along
/// the ray's horizontal projection over the part of the ray between the floor and the walls'
/// top. Works from anywhere (above the walls too); the renderer's reference.
pub fn trace_walls_exact(
    grid: &OccupancyGrid,
    wall_height_m: f64,
    origin: DVec3,
    dir: DVec3,
) -> Hit {
    let floor = floor_or_background(origin, dir);
    let horizontal = DVec2::new(dir.x, dir.y);
    let h = horizontal.length();
    if h < 1e-12 {
        return floor;
    }
    let reach_t = walk_reach(grid, origin) / h;
    // The ray's parameters where it is between the floor and the walls' top.
    let (mut t_a, mut t_b) = if dir.z.abs() < 1e-12 {
        if (0.0..=wall_height_m).contains(&origin.z) {
            (0.0, reach_t)
        } else {
            return floor;
        }
    } else {
        let t0 = -origin.z / dir.z;
        let t1 = (wall_height_m - origin.z) / dir.z;
        (t0.min(t1), t0.max(t1))
    };
    t_a = t_a.max(0.0);
    t_b = t_b.min(reach_t);
    if t_a >= t_b {
        return floor;
    }
    let p = |t: f64| DVec2::new(origin.x + dir.x * t, origin.y + dir.y * t);
    let Some((entry_m, face, _)) = first_wall(grid, p(t_a), p(t_b)) else {
        return floor;
    };
    let t = t_a + entry_m / h;
    let surface = match face {
        Some(x_facing) => Surface::WallSide { x_facing },
        // In the cell at the slab's start: through its top when coming from above.
        None if t_a > 0.0 && origin.z > wall_height_m => Surface::WallTop,
        None => Surface::WallSide { x_facing: true },
    };
    Hit { t, surface }
}

/// A crate as a box in its own frame, for ray tests.
#[derive(Clone, Copy, Debug)]
pub struct CrateBox {
    centre: DVec3,
    cos: f64,
    sin: f64,
    half: f64,
}

impl CrateBox {
    /// The box of a placed crate.
    pub fn new(placed: &PlacedCrate) -> Self {
        let b = &placed.placement;
        let half = b.size_m / 2.0;
        Self {
            centre: DVec3::new(b.x, b.y, placed.z_m + half),
            cos: b.yaw.cos(),
            sin: b.yaw.sin(),
            half,
        }
    }

    /// The eight corners, world.
    pub fn corners(&self) -> [DVec3; 8] {
        let mut out = [DVec3::ZERO; 8];
        for (i, corner) in out.iter_mut().enumerate() {
            let sx = if i & 1 == 0 { -1.0 } else { 1.0 };
            let sy = if i & 2 == 0 { -1.0 } else { 1.0 };
            let sz = if i & 4 == 0 { -1.0 } else { 1.0 };
            let (lx, ly) = (sx * self.half, sy * self.half);
            *corner = self.centre
                + DVec3::new(
                    self.cos * lx - self.sin * ly,
                    self.sin * lx + self.cos * ly,
                    sz * self.half,
                );
        }
        out
    }

    /// Where the ray `origin + t * dir` enters the box (t > 0) and through which face.
    pub fn intersect(&self, origin: DVec3, dir: DVec3) -> Option<Hit> {
        let o = origin - self.centre;
        // Into the crate's frame: rotate by -yaw.
        let local_o = [
            self.cos * o.x + self.sin * o.y,
            -self.sin * o.x + self.cos * o.y,
            o.z,
        ];
        let local_d = [
            self.cos * dir.x + self.sin * dir.y,
            -self.sin * dir.x + self.cos * dir.y,
            dir.z,
        ];
        let (mut t_enter, mut t_exit, mut face) = (f64::NEG_INFINITY, f64::INFINITY, 0u8);
        for axis in 0..3 {
            let (o, d) = (local_o[axis], local_d[axis]);
            if d.abs() < 1e-15 {
                if o.abs() > self.half {
                    return None;
                }
                continue;
            }
            let (a, b) = ((-self.half - o) / d, (self.half - o) / d);
            let (near, far) = if a < b { (a, b) } else { (b, a) };
            if near > t_enter {
                t_enter = near;
                face = axis as u8;
            }
            t_exit = t_exit.min(far);
        }
        (t_enter <= t_exit && t_enter > 0.0).then_some(Hit {
            t: t_enter,
            surface: Surface::Crate { face },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::raycast::tests::room;

    #[test]
    fn a_level_ray_meets_the_wall_at_the_lidars_distance() {
        let grid = room();
        for (dir, x_facing) in [(DVec3::X, true), (DVec3::Y, false), (-DVec3::X, true)] {
            let hit = trace_walls_exact(&grid, 0.25, DVec3::new(0.0, 0.0, 0.1), dir);
            assert!((hit.t - 0.95).abs() < 1e-9, "{hit:?}");
            assert_eq!(hit.surface, Surface::WallSide { x_facing });
        }
    }

    #[test]
    fn rays_over_the_wall_top_see_the_background_and_down_the_floor() {
        let grid = room();
        // Rising 0.2 over 0.95 m: at the wall, z = 0.1 + 0.2 > 0.25.
        let up = DVec3::new(0.95, 0.0, 0.2).normalize();
        let hit = trace_walls_exact(&grid, 0.25, DVec3::new(0.0, 0.0, 0.1), up);
        assert_eq!(hit.surface, Surface::Background);
        let down = DVec3::new(0.5, 0.0, -0.1).normalize();
        let hit = trace_walls_exact(&grid, 0.25, DVec3::new(0.0, 0.0, 0.1), down);
        let Surface::Floor(p) = hit.surface else {
            panic!("{hit:?}");
        };
        assert!((p - DVec2::new(0.5, 0.0)).length() < 1e-9, "{p}");
    }

    #[test]
    fn from_above_the_walls_their_tops_are_seen() {
        let grid = room();
        // From 1 m up at the centre, down toward the wall top at x = 0.975.
        let origin = DVec3::new(0.0, 0.0, 1.0);
        let dir = (DVec3::new(0.975, 0.0, 0.25) - origin).normalize();
        let hit = trace_walls_exact(&grid, 0.25, origin, dir);
        assert_eq!(hit.surface, Surface::WallTop, "{hit:?}");
    }

    #[test]
    fn a_crate_is_entered_through_its_near_side() {
        let crate_box = CrateBox::new(&PlacedCrate {
            placement: CratePlacement {
                id: 1,
                x: 1.0,
                y: 0.0,
                yaw: 0.3,
                size_m: 0.1,
                tag: 0,
            },
            z_m: 0.0,
        });
        let hit = crate_box
            .intersect(DVec3::new(0.0, 0.0, 0.05), DVec3::X)
            .expect("ahead");
        // The near face, rotated 0.3 rad, crosses y = 0 at x = 1 - 0.05 / cos(0.3).
        assert!(
            (hit.t - (1.0 - 0.05 / 0.3f64.cos())).abs() < 1e-9,
            "{hit:?}"
        );
        assert!(
            crate_box
                .intersect(DVec3::new(0.0, 0.0, 0.2), DVec3::X)
                .is_none()
        );
        assert!(
            crate_box
                .intersect(DVec3::new(0.0, 0.0, 0.05), -DVec3::X)
                .is_none()
        );
    }

    #[test]
    fn a_tag_quad_maps_its_corners_and_modules() {
        let quad = TagQuad::upright(5, DVec3::new(1.0, 0.0, 0.1), std::f64::consts::PI, 0.08);
        // Facing -x: its right (as seen facing it) is -y.
        assert!((quad.normal() + DVec3::X).length() < 1e-12);
        let [bl, br, tr, tl] = quad.black_corners();
        assert!((bl - DVec3::new(1.0, 0.04, 0.06)).length() < 1e-12, "{bl}");
        assert!((br - DVec3::new(1.0, -0.04, 0.06)).length() < 1e-12, "{br}");
        assert!((tr - DVec3::new(1.0, -0.04, 0.14)).length() < 1e-12, "{tr}");
        assert!((tl - DVec3::new(1.0, 0.04, 0.14)).length() < 1e-12, "{tl}");
        // Just inside the black square's top-left corner: row 1, column 1.
        let inside = tl + (quad.right - quad.up) * 0.001;
        assert_eq!(quad.module_at(inside), Some((1, 1)));
        // The white ring is one module (0.01 m) wide outside it.
        assert_eq!(
            quad.module_at(tl + (quad.up - quad.right) * 0.005),
            Some((0, 0))
        );
        assert_eq!(quad.module_at(tl + (quad.up - quad.right) * 0.011), None);
    }
}
