//! The real robot: drivers for the MBot control board, the RPLidar and the forklift servo,
//! each a plain type over any `Read + Write` byte stream, and the hardware plugin that writes
//! the same sensor components as the simulator and reads the same command components.

pub mod board;
pub mod console;
pub mod dynamixel;
pub mod frame_folder;
pub mod lidar_link;
pub mod link_thread;
pub mod mbot_frame;
pub mod mbot_link;
pub mod mbot_reading;
pub mod mbot_serial;
pub mod mbot_serial_current;
pub mod plugin;
pub mod port;
pub mod rplidar;
#[cfg(feature = "v4l")]
pub mod v4l_camera;

pub use plugin::{HardwareLinks, HardwarePlugin};
pub mod gripper_link;
pub mod rig;
