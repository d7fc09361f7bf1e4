//! The calibration board: an AprilGrid-style grid of tag36h11 tags (Kalibr's board, without
//! its corner squares), and the correspondences a frame's detections give.

use crate::algorithms::apriltag::TagDetection;
use crate::algorithms::apriltag::pose::tag_corners;
use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

/// A grid of `rows` x `columns` tag36h11 tags, ids `first_id` onward row by row from the
/// top-left (as printed), black squares of side `tag_size_m` with `spacing_m` between
/// neighbouring squares. The board's frame: origin at the grid's centre, x to the right and
/// y up as printed, z out of its face (the tags' own frame, for every tag).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AprilGrid {
    /// Tags down the board.
    pub rows: u32,
    /// Tags across the board.
    pub columns: u32,
    /// Side of each tag's black square, m.
    pub tag_size_m: f64,
    /// Gap between neighbouring tags' black squares, m (at least two modules, a quarter of
    /// the tag, so that each keeps its white ring).
    pub spacing_m: f64,
    /// The top-left tag's id.
    pub first_id: u32,
}

impl Default for AprilGrid {
    /// Kalibr's usual board scaled to A4: 6 x 6 tags of 24 mm, 7.2 mm apart (ratio 0.3).
    fn default() -> Self {
        Self {
            rows: 6,
            columns: 6,
            tag_size_m: 0.024,
            spacing_m: 0.0072,
            first_id: 0,
        }
    }
}

impl AprilGrid {
    /// The first field out of range and why.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if !(1..=40).contains(&self.rows) {
            return Err(("rows", format!("{} is outside 1..=40", self.rows)));
        }
        if !(1..=40).contains(&self.columns) {
            return Err(("columns", format!("{} is outside 1..=40", self.columns)));
        }
        if !(self.tag_size_m > 0.0 && self.tag_size_m <= 2.0) {
            return Err((
                "tag_size_m",
                format!("{} is outside (0, 2] m", self.tag_size_m),
            ));
        }
        let min_spacing = self.tag_size_m / 4.0;
        if !(self.spacing_m >= min_spacing - 1e-12 && self.spacing_m <= 10.0 * self.tag_size_m) {
            return Err((
                "spacing_m",
                format!(
                    "{} is outside {min_spacing}..={} m (a quarter of the tag to ten tags)",
                    self.spacing_m,
                    10.0 * self.tag_size_m
                ),
            ));
        }
        let last = u64::from(self.first_id) + u64::from(self.rows) * u64::from(self.columns);
        if last > u64::from(crate::algorithms::apriltag::TAG36H11_COUNT) {
            return Err((
                "first_id",
                format!(
                    "tags {} to {} are not all in tag36h11 (0..=586)",
                    self.first_id,
                    last - 1
                ),
            ));
        }
        Ok(())
    }

    /// The number of tags.
    pub fn tag_count(&self) -> u32 {
        self.rows * self.columns
    }

    /// The centre of tag `id` in the board's frame; None for an id not on the board.
    pub fn tag_centre(&self, id: u32) -> Option<DVec3> {
        let index = id.checked_sub(self.first_id)?;
        if index >= self.tag_count() {
            return None;
        }
        let (row, column) = (
            f64::from(index / self.columns),
            f64::from(index % self.columns),
        );
        let pitch = self.tag_size_m + self.spacing_m;
        Some(DVec3::new(
            (column - f64::from(self.columns - 1) / 2.0) * pitch,
            (f64::from(self.rows - 1) / 2.0 - row) * pitch,
            0.0,
        ))
    }

    /// The black-square corners of tag `id` in the board's frame, in
    /// [`TagDetection::corners_px`]' order.
    pub fn tag_corners(&self, id: u32) -> Option<[DVec3; 4]> {
        let centre = self.tag_centre(id)?;
        Some(tag_corners(self.tag_size_m).map(|c| c + centre))
    }

    /// The board's outline: half its width and half its height, m, out to the outer tags'
    /// white rings.
    pub fn half_extent(&self) -> DVec2 {
        let pitch = self.tag_size_m + self.spacing_m;
        let ring = self.tag_size_m * 10.0 / 8.0;
        DVec2::new(
            (f64::from(self.columns - 1) * pitch + ring) / 2.0,
            (f64::from(self.rows - 1) * pitch + ring) / 2.0,
        )
    }
}

/// One view's correspondences: board points (z = 0) and where the frame shows them, px.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BoardView {
    /// Board-plane points, m (x, y of the board's frame).
    pub board: Vec<DVec2>,
    /// Their pixels.
    pub pixels: Vec<DVec2>,
    /// Board tags seen.
    pub tags: usize,
}

/// The correspondences of a frame's detections of `grid`'s tags (other ids ignored; a tag
/// seen twice, which a real board cannot show, is dropped).
pub fn board_view(grid: &AprilGrid, detections: &[TagDetection]) -> BoardView {
    let mut view = BoardView::default();
    for d in detections {
        let twice = detections.iter().filter(|e| e.id == d.id).count() > 1;
        let Some(corners) = grid.tag_corners(d.id).filter(|_| !twice) else {
            continue;
        };
        for (c, [u, v]) in corners.iter().zip(d.corners_px) {
            view.board.push(DVec2::new(c.x, c.y));
            view.pixels.push(DVec2::new(u, v));
        }
        view.tags += 1;
    }
    view
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_are_laid_out_row_by_row_from_the_top_left() {
        let grid = AprilGrid {
            rows: 2,
            columns: 3,
            tag_size_m: 0.04,
            spacing_m: 0.01,
            first_id: 10,
        };
        assert!(grid.check().is_ok());
        let top_left = grid.tag_centre(10).expect("on the board");
        assert!((top_left - DVec3::new(-0.05, 0.025, 0.0)).length() < 1e-12);
        let bottom_right = grid.tag_centre(15).expect("on the board");
        assert!((bottom_right - DVec3::new(0.05, -0.025, 0.0)).length() < 1e-12);
        assert!(grid.tag_centre(9).is_none() && grid.tag_centre(16).is_none());
        // Bottom-left corner first, as the detector gives them.
        let corners = grid.tag_corners(10).expect("on the board");
        assert!((corners[0] - DVec3::new(-0.07, 0.005, 0.0)).length() < 1e-12);
    }

    #[test]
    fn bad_boards_name_their_field() {
        let good = AprilGrid::default();
        assert!(good.check().is_ok());
        let cases = [
            (AprilGrid { rows: 0, ..good }, "rows"),
            (
                AprilGrid {
                    tag_size_m: -1.0,
                    ..good
                },
                "tag_size_m",
            ),
            (
                AprilGrid {
                    spacing_m: 0.001,
                    ..good
                },
                "spacing_m",
            ),
            (
                AprilGrid {
                    first_id: 580,
                    ..good
                },
                "first_id",
            ),
        ];
        for (grid, field) in cases {
            assert_eq!(grid.check().err().map(|e| e.0), Some(field), "{grid:?}");
        }
    }
}
