//! The `submap-slam` estimator (issue 21): [`SubmapSlam`], Cartographer's 2D design (scan to
//! submap matching, branch-and-bound loop closure, a pose graph), on the robot.
//!
//! - **Estimate:** each new scan becomes hits and misses in the robot frame at its last beam's
//!   time, each beam deskewed through the odometry at its own time
//!   ([`ScanPoints::fill`], slam.ron's `submap` limits), and goes to
//!   [`SubmapSlam::add_scan`] with the odometry at that time ([`OdometryHistory`]: a CARMEN
//!   log's scan gets its own odometry sample). The published estimate is the newest scan's
//!   pose composed with the odometry's motion since. The SLAM's frame is the odometry's, as
//!   `slam`'s map frame is the start frame. It reads no truth and draws no random number.
//! - **Map:** the robot's map is [`SubmapSlam`]'s, as log-odds ([`OccupancyRenderer`]): the
//!   new nodes drawn every [`DRAW_EVERY_NODES`], the whole graph again after an optimisation
//!   when due (at growing sizes, so that the drawing's cost stays about three whole maps a run); its
//!   grid covers the platform's map and grows to whatever the SLAM saw beyond it.
//! - **End of a run** ([`EstimatorPlugin::finish`]): a last optimisation; the map drawn anew
//!   from the final poses, without growth margin; a CARMEN replay's `scan_poses.csv` gets
//!   every scan's final pose ([`SubmapSlam::scan_poses`]), as the offline trajectory.
//! - The back end runs in the schedule, within the scan's own step (not on a worker thread).

use super::{
    EstimateSteps, EstimatorCapabilities, EstimatorNeeds, EstimatorPlugin, EstimatorSetup,
};
use crate::algorithms::beam_points::{BeamLimits, ScanPoints};
use crate::algorithms::submap_occupancy::OccupancyRenderer;
use crate::algorithms::submap_slam::{ScanInput, SubmapSlam, SubmapSlamParams};
use crate::components::*;
use crate::config::{RobotConfig, SlamConfig};
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;
use crate::replay::carmen::ScanPoses;
use crate::schedule::RobotSystems;
use bevy_ecs::prelude::*;
use std::collections::HashMap;

/// The robot's map is drawn again after this many new nodes (every 2 m or so of driving at
/// the SLAM's 0.2 m motion filter): often enough for the planner, whose own rate is slower.
pub const DRAW_EVERY_NODES: usize = 10;

/// Submap SLAM.
pub struct SubmapSlamEstimator;

/// The SLAM on the robot, and what the systems keep between scans.
#[derive(Component)]
pub struct SubmapSlamState {
    /// The SLAM.
    pub slam: SubmapSlam,
    renderer: OccupancyRenderer,
    /// The newest scan: its global pose and the odometry at it.
    last_scan: Option<(Pose2, Pose2)>,
    last_sequence: u64,
    /// Each scan given to the SLAM: its `LidarScan::sequence`, in order.
    sequences: Vec<u64>,
    beam_poses: Vec<Pose2>,
    points: ScanPoints,
}

impl SubmapSlamState {
    /// A SLAM with `params`, drawing onto maps that cover `base`.
    pub fn new(params: SubmapSlamParams, base: crate::map::GridGeometry) -> Self {
        let slam = SubmapSlam::new(params);
        Self {
            renderer: OccupancyRenderer::new(&slam, base),
            slam,
            last_scan: None,
            last_sequence: 0,
            sequences: Vec::new(),
            beam_poses: Vec::new(),
            points: ScanPoints::default(),
        }
    }

    /// The estimate at odometry `now`: the newest scan's pose and the motion since.
    pub fn estimate_at(&self, now: &Pose2) -> Pose2 {
        match &self.last_scan {
            Some((pose, at)) => pose.compose(&at.between(now)),
            None => *now,
        }
    }

    /// Each scan's final pose by its `LidarScan::sequence`.
    pub fn scan_poses_by_sequence(&self) -> HashMap<u64, Pose2> {
        self.sequences
            .iter()
            .copied()
            .zip(self.slam.scan_poses())
            .collect()
    }
}

impl EstimatorPlugin for SubmapSlamEstimator {
    fn name(&self) -> &'static str {
        "submap-slam"
    }

    fn about(&self) -> &'static str {
        "Submap SLAM (Cartographer's design): scan-to-submap matching, branch-and-bound loop \
         closure, pose graph; a map that grows"
    }

    fn needs(&self) -> EstimatorNeeds {
        EstimatorNeeds {
            known_map: false,
            global_init: false,
        }
    }

    fn capabilities(&self) -> EstimatorCapabilities {
        EstimatorCapabilities {
            builds_map: true,
            has_map: true,
            particle_filter: false,
        }
    }

    fn build(&self, world: &mut World, schedule: &mut Schedule, setup: &EstimatorSetup) {
        world.entity_mut(setup.robot).insert((
            SubmapSlamState::new(SubmapSlamParams::default(), setup.map_geometry),
            RobotMap {
                grid: OccupancyGrid::filled(setup.map_geometry, 0),
                revision: 1,
            },
        ));
        schedule.add_systems((
            submap_slam_system.in_set(EstimateSteps::Estimator),
            submap_slam_map_system.in_set(RobotSystems::Map),
        ));
    }

    fn finish(&self, world: &mut World) {
        let mut robots = world.query_filtered::<(
            &mut SubmapSlamState,
            &mut RobotMap,
            &mut EstimatedPose,
            &OdometryPose,
        ), With<Robot>>();
        let mut finals = Vec::new();
        for (mut state, mut map, mut estimate, odometry) in robots.iter_mut(world) {
            let state = &mut *state;
            state.slam.optimise();
            map.grid = state.renderer.finish(&state.slam);
            map.revision += 1;
            let by_sequence = state.scan_poses_by_sequence();
            if let (Some(&last), Some((_, at))) = (state.sequences.last(), state.last_scan)
                && let Some(&pose) = by_sequence.get(&last)
            {
                state.last_scan = Some((pose, at));
            }
            estimate.0 = state.estimate_at(&odometry.0);
            tracing::info!(
                "submap-slam: {} scans, {} nodes, {} submaps; {} closures kept of {} found, \
                 {} optimisations; front end {:.1} s, loop search {:.1} s, optimiser {:.1} s",
                state.slam.stats.scans,
                state.slam.nodes.len(),
                state.slam.submaps.len(),
                state.slam.stats.closures_found - state.slam.stats.closures_rejected,
                state.slam.stats.closures_found,
                state.slam.stats.optimisations,
                state.slam.stats.match_s + state.slam.stats.insert_s,
                state.slam.stats.loop_s,
                state.slam.stats.optimise_s,
            );
            finals.push(by_sequence);
        }
        if let (Some(mut poses), Some(by_sequence)) =
            (world.get_resource_mut::<ScanPoses>(), finals.first())
        {
            poses.rewrite(|sequence| by_sequence.get(&sequence).copied());
        }
    }
}

/// Estimate: a new scan to the SLAM; the estimate published every tick.
pub fn submap_slam_system(
    config: Res<SlamConfig>,
    robot: Res<RobotConfig>,
    mut query: Query<
        (
            &LidarScan,
            &OdometryHistory,
            &OdometryPose,
            &mut SubmapSlamState,
            &mut EstimatedPose,
        ),
        With<Robot>,
    >,
) {
    let c = &config.submap;
    let limits = BeamLimits {
        min_range_m: c.min_range_m,
        max_range_m: c.max_range_m,
        no_return_range_m: c.no_return_range_m,
    };
    for (scan, history, odometry, mut state, mut estimate) in &mut query {
        let state = &mut *state;
        if scan.sequence != 0 && scan.sequence != state.last_sequence {
            state.last_sequence = scan.sequence;
            add_scan(
                state,
                scan,
                history,
                &odometry.0,
                &robot.lidar_mount,
                &limits,
            );
        }
        estimate.0 = state.estimate_at(&odometry.0);
    }
}

/// One scan into the SLAM, referred to its last beam's time.
fn add_scan(
    state: &mut SubmapSlamState,
    scan: &LidarScan,
    history: &OdometryHistory,
    odometry: &Pose2,
    mount: &crate::config::LidarMount,
    limits: &BeamLimits,
) {
    let n = scan.common_len();
    let Some(time_s) = scan.times_s[..n]
        .iter()
        .rev()
        .copied()
        .find(|t| t.is_finite())
    else {
        return;
    };
    let at_scan = history
        .pose_at_clamped(time_s)
        .map_or(*odometry, |(pose, _)| pose);
    state.beam_poses.clear();
    state.beam_poses.extend(
        scan.times_s[..n]
            .iter()
            .map(|&t| history.pose_at_clamped(t).map_or(at_scan, |(pose, _)| pose)),
    );
    state.points.fill(
        &scan.ranges_m[..n],
        &scan.angles_rad[..n],
        &state.beam_poses,
        &at_scan,
        mount,
        limits,
    );
    let pose = state.slam.add_scan(ScanInput {
        time_s,
        odometry: at_scan,
        sensor_origin: [mount.x_m as f32, mount.y_m as f32],
        hits: &state.points.hits,
        misses: &state.points.misses,
    });
    state.last_scan = Some((pose, at_scan));
    state.sequences.push(scan.sequence);
}

/// Map: the robot's map drawn from the SLAM's every [`DRAW_EVERY_NODES`] nodes, and again
/// whole after an optimisation when due.
pub fn submap_slam_map_system(
    mut query: Query<(&mut SubmapSlamState, &mut RobotMap), With<Robot>>,
) {
    for (mut state, mut map) in &mut query {
        let state = &mut *state;
        let due = state.renderer.redraw_due(&state.slam)
            || state.slam.nodes.len() >= state.renderer.nodes_drawn() + DRAW_EVERY_NODES;
        if due && state.renderer.update(&state.slam, &mut map.grid) {
            map.revision += 1;
        }
    }
}
