//! The `graph-slam` estimator: `slam`'s front end (the particle filter localizing against the
//! map being built, and its mapper) with a pose-graph back end behind it (issue 21).
//!
//! - **Keyframes:** a node every `keyframe_distance_m` or `keyframe_rotation_rad` of the front
//!   end's motion, keeping its scan (deskewed, robot frame) and its front-end pose. The odometry
//!   edge between consecutive nodes is the front end's relative pose, with a stated constant
//!   motion model: standard deviations `odometry_std_xy_m + odometry_std_xy_per_m * d` and
//!   `odometry_std_theta_rad + odometry_std_theta_per_rad * |dθ| + odometry_std_theta_per_m *
//!   d` (`odometry_from_spread: true` takes the particle spreads instead, inflated 3 times;
//!   measured worse).
//! - **Back end** (`algorithms::loop_closure`): for each new node, candidates, submap match,
//!   verification, optimisation (Huber on closures), the map rebuilt from every kept scan at
//!   its node's optimised pose. It runs on a worker thread with owned inputs; its result is
//!   applied at the first scan at least `apply_after_scans` scans after it started, joining the
//!   worker if it is still running: counted in scans, not wall time, so a run is the same on
//!   any machine (the evidence check's pattern, `particle_filter.rs`). No second job starts
//!   while one is pending.
//! - **Applying a result:** the graph's poses become the optimised ones (later nodes follow by
//!   their odometry edges); when the map was rebuilt it replaces the robot's map (the scans
//!   kept since the job started are added at their corrected poses), and the front end is
//!   moved by the newest job node's correction (a pose update: particles, estimate, and the
//!   odometry gate's reference), so mapping goes on in the corrected frame.
//! - A CARMEN replay's `scan_poses.csv` (the relation metric's input) holds the graph's poses:
//!   each scan moves with the keyframe before it, as the trajectory an offline graph SLAM
//!   reports.

use super::particle_filter::{
    ParticleFilterRole, SlamOdometryGate, add_particle_filter, refresh_likelihood,
};
use super::slam::slam_mapping_system;
use super::{EstimatorCapabilities, EstimatorNeeds, EstimatorPlugin, EstimatorSetup};
use crate::algorithms::loop_closure::{
    BackEndJob, BackEndOutcome, BackEndParams, KeptScan, LoopClosureParams, MapScan, deskew_scan,
    diagonal_information, integrate_kept_scan,
};
use crate::algorithms::mapping::BeamDirections;
use crate::algorithms::particle_filter::{GateCorrection, GlobalMatcher, shift_particles};
use crate::algorithms::pose_graph::{Edge, EdgeKind, OptimiseParams, PoseGraph};
use crate::components::*;
use crate::config::{RobotConfig, SlamConfig};
use crate::geometry::{Pose2, wrap_angle};
use crate::replay::carmen::ScanPoses;
use crate::schedule::RobotSystems;
use bevy_ecs::prelude::*;
use std::sync::Arc;

/// Graph SLAM: particle-filter front end, pose-graph back end with loop closure.
pub struct GraphSlam;

/// The graph's settings (stated constants; see the module).
#[derive(Clone, Debug)]
pub struct GraphSlamParams {
    /// A new node after this much front-end motion, m ...
    pub keyframe_distance_m: f64,
    /// ... or this much turning, rad.
    pub keyframe_rotation_rad: f64,
    /// Odometry edge position std at zero motion, m.
    pub odometry_std_xy_m: f64,
    /// ... plus this per metre driven.
    pub odometry_std_xy_per_m: f64,
    /// Odometry edge heading std at zero motion, rad.
    pub odometry_std_theta_rad: f64,
    /// ... plus this per radian turned ...
    pub odometry_std_theta_per_rad: f64,
    /// ... plus this per metre driven, rad.
    pub odometry_std_theta_per_m: f64,
    /// Odometry edges from the front end's spread (`true`: each node's particle spread,
    /// `spread_inflation` times the root sum of squares of the two nodes', plus the zero-motion
    /// floors) or from the constant motion model above (`false`).
    pub odometry_from_spread: bool,
    /// The particle filter's spread is overconfident (issue 20: its std within a factor of 3
    /// of the true error is the goal), so it is inflated by this.
    pub spread_inflation: f64,
    /// A back-end result is applied this many scans after its job started.
    pub apply_after_scans: u64,
    /// Candidates and verification.
    pub loop_closure: LoopClosureParams,
    /// The optimiser.
    pub optimise: OptimiseParams,
    /// The map is rebuilt when a node moved more than this, m ...
    pub rebuild_xy_m: f64,
    /// ... or turned more than this, rad.
    pub rebuild_theta_rad: f64,
}

impl Default for GraphSlamParams {
    fn default() -> Self {
        Self {
            keyframe_distance_m: 0.5,
            keyframe_rotation_rad: 0.5,
            odometry_std_xy_m: 0.01,
            odometry_std_xy_per_m: 0.05,
            odometry_std_theta_rad: 0.005,
            odometry_std_theta_per_rad: 0.05,
            odometry_std_theta_per_m: 0.01,
            // The spread model made maze seed 1 worse (2.1 cm against 0.8 cm): the particle
            // cloud's heading spread is not the relative error of consecutive nodes.
            odometry_from_spread: false,
            spread_inflation: 3.0,
            // Two scans as the evidence check's 0.2 s at 5.5 Hz, and one more: a job matches
            // two candidates and may optimise and rebuild.
            apply_after_scans: 3,
            loop_closure: LoopClosureParams::default(),
            optimise: OptimiseParams::default(),
            rebuild_xy_m: 0.02,
            rebuild_theta_rad: 0.01,
        }
    }
}

impl GraphSlamParams {
    /// The information of an odometry edge between nodes whose front-end spreads (std xy m,
    /// std theta rad) are `a` and `b`, measuring `motion`.
    pub fn edge_information(
        &self,
        motion: &Pose2,
        a: (f64, f64),
        b: (f64, f64),
    ) -> crate::algorithms::pose_graph::Mat3 {
        if !self.odometry_from_spread {
            return self.odometry_information(motion);
        }
        let k = self.spread_inflation;
        diagonal_information(
            self.odometry_std_xy_m + k * a.0.hypot(b.0),
            self.odometry_std_theta_rad + k * a.1.hypot(b.1),
        )
    }

    /// The information of an odometry edge measuring `motion`.
    pub fn odometry_information(&self, motion: &Pose2) -> crate::algorithms::pose_graph::Mat3 {
        let d = motion.x_m.hypot(motion.y_m);
        diagonal_information(
            self.odometry_std_xy_m + self.odometry_std_xy_per_m * d,
            self.odometry_std_theta_rad
                + self.odometry_std_theta_per_rad * motion.theta_rad.abs()
                + self.odometry_std_theta_per_m * d,
        )
    }
}

/// What the back end has done, for the logs and the tests.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GraphSlamStats {
    /// Back-end jobs run (one per node that found no job pending).
    pub jobs: u64,
    /// Candidates matched.
    pub candidates: u64,
    /// Loop closures in the graph.
    pub closures: u64,
    /// Candidates turned down by verification.
    pub rejected: u64,
    /// Verified closures the optimiser's robust loss turned down.
    pub dropped_by_optimiser: u64,
    /// Maps rebuilt (and front-end pose updates).
    pub rebuilds: u64,
    /// Worker time, s.
    pub back_end_total_s: f64,
    /// Longest job, s.
    pub back_end_max_s: f64,
    /// Time the schedule waited for a job, s.
    pub wait_total_s: f64,
}

/// A back-end job in flight.
enum BackEndWork {
    Worker(std::thread::JoinHandle<(BackEndOutcome, f64)>),
    Done(Box<(BackEndOutcome, f64)>),
}

struct PendingBackEnd {
    work: BackEndWork,
    /// `GraphSlamState::scans` when it started.
    started_scan: u64,
    /// Nodes and map scans the job had.
    nodes: usize,
    map_scans: usize,
}

/// The graph on the robot.
#[derive(Component)]
pub struct GraphSlamState {
    /// Settings.
    pub params: GraphSlamParams,
    /// Nodes (the graph's current poses, map frame) and edges.
    pub graph: PoseGraph,
    /// Each node's front-end pose, in the front end's current frame.
    pub front_end: Vec<Pose2>,
    /// Each node's front-end path from the start, m.
    pub travelled_m: Vec<f64>,
    /// Each node's front-end spread: position std (m) and heading std (rad).
    pub spread: Vec<(f64, f64)>,
    /// Each node's scan endpoints, robot frame.
    pub node_points: Vec<Arc<Vec<[f32; 2]>>>,
    /// Every scan of a filter update, placed relative to the node before it.
    pub map_scans: Vec<MapScan>,
    /// What the back end did.
    pub stats: GraphSlamStats,
    back_end: Arc<BackEndParams>,
    matcher: Option<GlobalMatcher>,
    pending: Option<PendingBackEnd>,
    /// Scans seen with an estimate.
    scans: u64,
    path_m: f64,
    last_pose: Option<Pose2>,
    /// Per `ScanPoses` entry: the node it moves with and its pose relative to that node's
    /// front-end pose.
    scan_anchors: Vec<Option<(usize, Pose2)>>,
}

impl GraphSlamState {
    /// An empty graph.
    pub fn new(params: GraphSlamParams, back_end: BackEndParams) -> Self {
        Self {
            params,
            graph: PoseGraph::default(),
            front_end: Vec::new(),
            travelled_m: Vec::new(),
            spread: Vec::new(),
            node_points: Vec::new(),
            map_scans: Vec::new(),
            stats: GraphSlamStats::default(),
            back_end: Arc::new(back_end),
            matcher: Some(GlobalMatcher::default()),
            pending: None,
            scans: 0,
            path_m: 0.0,
            last_pose: None,
            scan_anchors: Vec::new(),
        }
    }

    /// Add a node at front-end pose `pose` with `scan`; returns its index.
    fn add_node(&mut self, pose: Pose2, spread: (f64, f64), scan: &KeptScan) -> usize {
        let k = self.graph.nodes.len();
        if let Some(k1) = k.checked_sub(1) {
            let motion = self.front_end[k1].between(&pose);
            let placed = self.graph.nodes[k1].compose(&motion);
            self.graph.nodes.push(placed);
            self.graph.edges.push(Edge {
                from: k1,
                to: k,
                measurement: motion,
                information: self
                    .params
                    .edge_information(&motion, self.spread[k1], spread),
                kind: EdgeKind::Odometry,
            });
        } else {
            self.graph.nodes.push(pose);
        }
        self.front_end.push(pose);
        self.spread.push(spread);
        self.travelled_m.push(self.path_m);
        let lc = &self.params.loop_closure;
        self.node_points.push(Arc::new(scan.endpoints(
            &self.back_end.mount,
            lc.matcher.max_point_range_m,
            1,
        )));
        k
    }

    /// Whether `pose` is a keyframe's distance or turn from the last node.
    fn is_keyframe(&self, pose: &Pose2) -> bool {
        self.front_end.last().is_none_or(|last| {
            last.distance_to(pose) >= self.params.keyframe_distance_m
                || wrap_angle(pose.theta_rad - last.theta_rad).abs()
                    >= self.params.keyframe_rotation_rad
        })
    }

    /// Start the back end on the graph as it stands (its newest node the one to close).
    fn start_job(&mut self) {
        let job = |matcher| BackEndJob {
            graph: self.graph.clone(),
            travelled_m: self.travelled_m.clone(),
            node_points: self.node_points.clone(),
            map_scans: self.map_scans.clone(),
            params: self.back_end.clone(),
            matcher,
        };
        let timed = |job: BackEndJob| {
            let started = std::time::Instant::now();
            let outcome = job.run();
            (outcome, started.elapsed().as_secs_f64())
        };
        let on_worker = job(self.matcher.take().unwrap_or_default());
        let work = match std::thread::Builder::new()
            .name("graph-slam".into())
            .spawn(move || timed(on_worker))
        {
            Ok(worker) => BackEndWork::Worker(worker),
            Err(e) => {
                // The result is still held back the same number of scans: the run stays what
                // its seed makes it (the matcher's caches change no result).
                tracing::warn!("graph-slam: no worker thread ({e}); running the back end inline");
                BackEndWork::Done(Box::new(timed(job(GlobalMatcher::default()))))
            }
        };
        self.stats.jobs += 1;
        self.pending = Some(PendingBackEnd {
            work,
            started_scan: self.scans,
            nodes: self.graph.nodes.len(),
            map_scans: self.map_scans.len(),
        });
    }

    /// The pending job's result when it is due (joined), else None.
    fn take_due(&mut self) -> Option<(BackEndOutcome, PendingBackEnd)> {
        let due = self
            .pending
            .as_ref()
            .is_some_and(|p| self.scans - p.started_scan >= self.params.apply_after_scans);
        if !due {
            return None;
        }
        let mut pending = self.pending.take()?;
        let waiting = std::time::Instant::now();
        let work = std::mem::replace(
            &mut pending.work,
            BackEndWork::Done(Box::new((BackEndOutcome::default(), 0.0))),
        );
        let (outcome, took) = match work {
            BackEndWork::Done(done) => *done,
            BackEndWork::Worker(worker) => worker.join().unwrap_or_else(|_| {
                tracing::error!("graph-slam: the back end's worker thread panicked: no result");
                (BackEndOutcome::default(), 0.0)
            }),
        };
        self.stats.wait_total_s += waiting.elapsed().as_secs_f64();
        self.stats.back_end_total_s += took;
        self.stats.back_end_max_s = self.stats.back_end_max_s.max(took);
        Some((outcome, pending))
    }
}

impl EstimatorPlugin for GraphSlam {
    fn name(&self) -> &'static str {
        "graph-slam"
    }

    fn about(&self) -> &'static str {
        "SLAM's particle filter with a pose-graph back end: loop closure, optimised map"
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
            particle_filter: true,
        }
    }

    fn build(&self, world: &mut World, schedule: &mut Schedule, setup: &EstimatorSetup) {
        add_particle_filter(
            world,
            schedule,
            setup,
            ParticleFilterRole::Mapping,
            None,
            FilterInit::AtStart,
        );
        let slam = world.resource::<SlamConfig>().clone();
        let robot = world.resource::<RobotConfig>().clone();
        let params = GraphSlamParams::default();
        let back_end = BackEndParams {
            loop_closure: params.loop_closure,
            optimise: params.optimise,
            rebuild_xy_m: params.rebuild_xy_m,
            rebuild_theta_rad: params.rebuild_theta_rad,
            mapping: slam.mapping.clone(),
            mount: robot.lidar_mount,
            map_geometry: setup.map_geometry,
        };
        world
            .entity_mut(setup.robot)
            .insert(GraphSlamState::new(params, back_end));
        schedule.add_systems(
            (slam_mapping_system, graph_slam_system)
                .chain()
                .in_set(RobotSystems::Map),
        );
    }
}

/// After SLAM's mapping: keep the scan, add a node on a keyframe, apply a due back-end
/// result, start the back end on a new node.
#[allow(clippy::type_complexity)]
pub fn graph_slam_system(
    config: Res<SlamConfig>,
    robot: Res<RobotConfig>,
    clock: Res<crate::resources::Clock>,
    mut scan_poses: Option<ResMut<ScanPoses>>,
    mut query: Query<
        (
            &LidarScan,
            &mut ParticleFilter,
            &mut RobotMap,
            &mut MapLikelihood,
            &mut GraphSlamState,
            Option<&mut SlamOdometryGate>,
        ),
        With<Robot>,
    >,
) {
    for (scan, mut filter, mut map, mut likelihood, mut state, gate) in &mut query {
        let state = &mut *state;
        if let Some(poses) = scan_poses.as_deref() {
            anchor_scan_poses(state, poses);
        }
        let filter = &mut *filter;
        if filter.step == FilterStep::NoScan {
            continue;
        }
        let Some(pose) = filter.map_pose_of(&filter.scan_odometry) else {
            continue;
        };
        state.scans += 1;
        if let Some(last) = state.last_pose {
            state.path_m += last.distance_to(&pose);
        }
        state.last_pose = Some(pose);
        let mut new_node = false;
        if filter.step == FilterStep::Updated {
            let n = scan.common_len().min(filter.beam_odometry.len());
            let kept = deskew_scan(
                &scan.ranges_m[..n],
                &scan.angles_rad[..n],
                &filter.beam_odometry[..n],
                &filter.scan_odometry,
                &robot.lidar_mount,
            );
            if state.is_keyframe(&pose) {
                let spread = filter.estimate.as_ref().map_or((0.0, 0.0), |(e, _)| {
                    let c = &e.covariance;
                    (
                        c[0][0].max(c[1][1]).max(0.0).sqrt(),
                        c[2][2].max(0.0).sqrt(),
                    )
                });
                state.add_node(pose, spread, &kept);
                new_node = true;
            }
            if let Some(node) = state.front_end.len().checked_sub(1) {
                let relative = state.front_end[node].between(&pose);
                state.map_scans.push(MapScan {
                    node,
                    relative,
                    scan: Arc::new(kept),
                });
            }
        }
        if let Some((outcome, pending)) = state.take_due() {
            let corrected = apply_outcome(
                state,
                outcome,
                &pending,
                filter,
                &mut map,
                gate.map(|g| g.into_inner()),
                clock.now_s,
            );
            if corrected {
                refresh_likelihood(&mut likelihood, &map, &config, &config.filter.sensor);
            }
            if let Some(poses) = scan_poses.as_deref_mut() {
                rewrite_scan_poses(state, poses);
            }
        }
        if new_node && state.pending.is_none() && state.graph.nodes.len() > 1 {
            state.start_job();
        }
    }
}

/// Apply a back-end result; returns whether the map was replaced (its field to refresh).
fn apply_outcome(
    state: &mut GraphSlamState,
    outcome: BackEndOutcome,
    pending: &PendingBackEnd,
    filter: &mut ParticleFilter,
    map: &mut RobotMap,
    gate: Option<&mut SlamOdometryGate>,
    now_s: f64,
) -> bool {
    let BackEndOutcome {
        closures,
        verdicts,
        dropped_by_optimiser,
        optimised,
        map: rebuilt,
        error,
        matcher,
    } = outcome;
    state.matcher = Some(matcher);
    let stats = &mut state.stats;
    stats.candidates += verdicts.len() as u64;
    stats.rejected += verdicts.iter().filter(|(_, v)| v.is_some()).count() as u64;
    stats.dropped_by_optimiser += dropped_by_optimiser as u64;
    for (node, verdict) in &verdicts {
        if let Some(r) = verdict {
            tracing::debug!(
                "graph-slam: t = {now_s:.1} s: node {} -> node {node} not a closure: {r:?}",
                pending.nodes - 1
            );
        }
    }
    if let Some(e) = error {
        tracing::warn!("graph-slam: t = {now_s:.1} s: optimisation failed ({e}); graph kept");
        return false;
    }
    let Some(optimised) = optimised else {
        return false;
    };
    let newest = pending.nodes - 1;
    let before = state.front_end[newest];
    let after = optimised[newest];
    stats.closures += closures.len() as u64;
    state.graph.edges.extend(closures.iter().copied());
    state.graph.nodes[..pending.nodes].copy_from_slice(&optimised[..pending.nodes]);
    for k in pending.nodes..state.graph.nodes.len() {
        let motion = state.front_end[k - 1].between(&state.front_end[k]);
        state.graph.nodes[k] = state.graph.nodes[k - 1].compose(&motion);
    }
    let correction = GateCorrection {
        pivot_x_m: before.x_m,
        pivot_y_m: before.y_m,
        dx_m: after.x_m - before.x_m,
        dy_m: after.y_m - before.y_m,
        dtheta_rad: wrap_angle(after.theta_rad - before.theta_rad),
    };
    tracing::info!(
        "graph-slam: t = {now_s:.1} s: loop closed, node {newest} -> nodes {:?}; the newest \
         node moves ({:+.3}, {:+.3}) m, {:+.2} deg; {} closures, {} rejected, {} rebuilds{}",
        closures.iter().map(|e| e.from).collect::<Vec<_>>(),
        correction.dx_m,
        correction.dy_m,
        correction.dtheta_rad.to_degrees(),
        stats.closures,
        stats.rejected,
        stats.rebuilds + u64::from(rebuilt.is_some()),
        if rebuilt.is_some() {
            "; map rebuilt"
        } else {
            ""
        }
    );
    let Some(mut grid) = rebuilt else {
        return false;
    };
    // The scans kept since the job started, at their nodes' corrected poses.
    let mut directions = BeamDirections::default();
    for s in &state.map_scans[pending.map_scans.min(state.map_scans.len())..] {
        let pose = state.graph.nodes[s.node].compose(&s.relative);
        integrate_kept_scan(
            &mut grid,
            &s.scan,
            &pose,
            &state.back_end.mount,
            &state.back_end.mapping,
            &mut directions,
        );
    }
    if *grid.geometry() == *map.grid.geometry() {
        map.grid = grid;
        map.revision += 1;
    }
    // The pose update: the front end moves with the newest job node into the optimised frame.
    shift_particles(&mut filter.particles, &correction);
    if let Some((estimate, _)) = &mut filter.estimate {
        estimate.pose = correction.apply_to(&estimate.pose);
    }
    if let Some(gate) = gate {
        // Its reference is in the old frame: the shift is not an innovation to clip.
        gate.0.reset();
    }
    for p in &mut state.front_end {
        *p = correction.apply_to(p);
    }
    state.last_pose = state.last_pose.map(|p| correction.apply_to(&p));
    state.stats.rebuilds += 1;
    true
}

/// Anchor the scan poses recorded since the last call to the newest node.
fn anchor_scan_poses(state: &mut GraphSlamState, poses: &ScanPoses) {
    let newest = state.front_end.len().checked_sub(1);
    for (_, pose) in poses.poses.iter().skip(state.scan_anchors.len()) {
        state
            .scan_anchors
            .push(newest.map(|n| (n, state.front_end[n].between(pose))));
    }
}

/// Every anchored scan pose at its node's graph pose.
fn rewrite_scan_poses(state: &GraphSlamState, poses: &mut ScanPoses) {
    for ((_, pose), anchor) in poses.poses.iter_mut().zip(&state.scan_anchors) {
        if let Some((node, relative)) = anchor
            && let Some(node_pose) = state.graph.nodes.get(*node)
        {
            *pose = node_pose.compose(relative);
        }
    }
}
