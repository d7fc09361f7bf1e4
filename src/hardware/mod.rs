//! The real robot: drivers for the MBot control board, the RPLidar and the forklift servo,
//! each a plain type over any `Read + Write` byte stream, and the hardware plugin that writes
//! the same sensor components as the simulator and reads the same command components.

pub mod dynamixel;
pub mod mbot_serial;
pub mod rplidar;
