//! Grids and their file formats (botlab `.map`, ROS map_server PGM+YAML).
//!
//! * [`GridGeometry`]: where a grid lies and the cell <-> world conversions;
//! * [`Grid`]: a dense grid of any cell type; [`OccupancyGrid`] is the log-odds `Grid<i8>`;
//! * the formats: botlab `.map` text, ROS YAML + PGM, and [`load_map_file`] /
//!   [`save_map_file`] choosing by extension.

mod botlab_format;
mod error;
mod files;
mod geometry;
mod grid;
mod occupancy_grid;
mod ros_format;
#[cfg(test)]
pub(crate) mod test_support;
pub mod test_worlds;

pub use botlab_format::*;
pub use error::{MAX_CELLS, MapError};
pub use files::*;
pub use geometry::{GridGeometry, NEIGHBOURS_8};
pub use grid::Grid;
pub use occupancy_grid::*;
pub use ros_format::*;
