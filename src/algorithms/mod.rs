//! Pure algorithms on plain data. Nothing here knows about the ECS, the simulator or the
//! hardware; each is unit-tested on its own.

pub mod apriltag;
pub mod beam_points;
pub mod camera;
pub mod camera_calibration;
pub mod collision_guard;
pub mod deskew;
pub mod distance_transform;
pub mod forklift;
pub mod frontiers;
pub mod kinematics;
pub mod least_squares;
pub mod loop_closure;
pub mod mapping;
pub mod motion;
pub mod odometry;
pub mod particle_filter;
pub mod pid;
pub mod planning;
pub mod pose_graph;
pub mod progress_watchdog;
pub mod pure_pursuit;
pub mod ray_walk;
pub mod raycast;
pub mod submap_occupancy;
pub mod submap_slam;
pub mod teleop;
pub mod warehouse;
pub mod wheel_control;
