//! botlab's system tests, one test binary: each module is one concern (a file per concern, as
//! before), and one binary links once and lets the real-time runs against the emulated boards
//! overlap with the CPU-bound SLAM tours instead of running binary after binary.
//!
//! Run one concern with `cargo test --test system slam::`.

mod common;
mod support;

mod ambiguity;
mod astar_suite;
mod bench_cmd;
mod calibration;
mod camera_calibration;
mod camera_replay;
mod carmen;
mod cli;
mod config_errors;
mod config_hot_reload;
mod course;
mod crates;
mod determinism;
mod emulators_smoke;
mod eval;
mod explore;
mod first_week;
mod forklift;
mod forklift_cli;
mod foxglove_console;
mod goto;
mod graph_slam;
mod guard;
mod maze_explore;
mod maze_mcl;
mod mcl;
mod monitor;
mod outputs;
mod path_mission;
mod patrol;
mod pictures;
mod random_streams;
mod recording;
mod recover;
mod render;
mod replay;
mod robot_camera;
mod robot_guard;
mod robot_replay;
mod robot_run;
mod robot_warehouse;
mod robot_world_lidar;
mod ros2_bag;
mod scan_contract;
mod sim_metrics;
mod slam;
mod square_mission;
mod submap_slam;
mod tags_mcl;
mod teleop;
mod truth_check;
mod truth_isolation;
mod warehouse;
mod watchdog;
mod wheel_speed_step;
mod world_kinds;
