//! Pure algorithms on plain data. Nothing here knows about the ECS, the simulator or the
//! hardware; each is unit-tested on its own.

pub mod forklift;
pub mod kinematics;
pub mod least_squares;
pub mod motion;
pub mod odometry;
pub mod particle_filter;
pub mod pid;
pub mod pure_pursuit;
pub mod raycast;
pub mod wheel_control;
