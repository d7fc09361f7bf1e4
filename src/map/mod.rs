//! Occupancy grids and their file formats (botlab `.map`, ROS map_server PGM+YAML).

mod occupancy_grid;

pub use occupancy_grid::*;
