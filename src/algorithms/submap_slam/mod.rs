//! Submap SLAM (issue 21): Cartographer's 2D design on plain data.
//!
//! - **Front end (local SLAM):** each scan is matched against the older of two active submaps
//!   (a small correlative search around the odometry's prediction, then Gauss-Newton on the
//!   bicubic probabilities, [`scan_matching`]). A scan that moved the robot past the motion
//!   filter is inserted into both active submaps and becomes a node. A submap receives
//!   `scans_per_submap` insertions alone and as many again beside its successor, then is
//!   finished. Its cost per scan depends on the scan and the submap, never on the map's area.
//! - **Back end (global SLAM):** nodes joined by the front end's relative poses; every
//!   `loop_sample_every`-th node is matched against nearby finished submaps by branch and bound
//!   ([`branch_and_bound`]) in a window that grows with the path since the submap, refined, and
//!   kept above `loop_min_score`; a kept match becomes an edge from the submap's node nearest
//!   to the match (the submap is rigid in the local frame, so its nodes' local poses place it).
//!   The graph is optimised ([`crate::algorithms::pose_graph::optimise`], Huber on closures)
//!   every `optimise_every_nodes` nodes that brought a closure; closures the robust loss turned
//!   down (weight < 0.5) are dropped and the graph optimised again.
//! - **Poses out:** a scan's global pose is its node's (or the node before it) optimised pose
//!   composed with the front end's motion since; new scans follow the newest correction.
//! - **Map out:** every node's scan inserted at its optimised pose into a grid that grows
//!   ([`probability_grid`]), whenever asked.

pub mod branch_and_bound;
pub mod probability_grid;
pub mod scan_matching;

use crate::algorithms::pose_graph::{
    Edge, EdgeKind, OptimiseParams, OptimiseReport, PoseGraph, optimise_dropping_rejected,
};
use crate::geometry::{Pose2, wrap_angle};
use branch_and_bound::{PrecomputationStack, SearchBuffers, SearchWindow};
use probability_grid::{ByteGrid, InsertionTables, ProbabilityGrid};
use scan_matching::{MatcherParams, correlative_search, refine};
use std::collections::VecDeque;
use std::sync::Arc;

/// Settings (stated constants; Cartographer's 2D defaults where it has one).
#[derive(Clone, Debug, PartialEq)]
pub struct SubmapSlamParams {
    /// Cell side of the submaps and of the map, m.
    pub resolution_m: f64,
    /// Probability of a hit (Cartographer 0.55) ...
    pub hit_probability: f32,
    /// ... and of a miss (0.49).
    pub miss_probability: f32,
    /// Insertions a submap takes alone (and again beside its successor).
    pub scans_per_submap: usize,
    /// A scan becomes a node after this much motion, m ...
    pub motion_filter_distance_m: f64,
    /// ... or this much turning, rad ...
    pub motion_filter_angle_rad: f64,
    /// ... or this long, s.
    pub motion_filter_time_s: f64,
    /// The front end's matcher.
    pub matcher: MatcherParams,
    /// Front-end edge position standard deviation at zero motion, m ...
    pub chain_std_xy_m: f64,
    /// ... plus this per metre driven.
    pub chain_std_xy_per_m: f64,
    /// Front-end edge heading standard deviation at zero motion, rad ...
    pub chain_std_theta_rad: f64,
    /// ... plus this per radian turned.
    pub chain_std_theta_per_rad: f64,
    /// Loop closure search for every this-many-th node.
    pub loop_sample_every: usize,
    /// Submaps whose nearest node is farther than this from the node are not searched, m.
    pub loop_max_distance_m: f64,
    /// Search window half-width at zero path, m ...
    pub loop_window_xy_base_m: f64,
    /// ... plus this per metre of path since the submap ...
    pub loop_window_xy_per_m: f64,
    /// ... at most this, m.
    pub loop_window_xy_max_m: f64,
    /// Heading window at zero path, rad ...
    pub loop_window_theta_base_rad: f64,
    /// ... plus this per metre of path ...
    pub loop_window_theta_per_m: f64,
    /// ... at most this, rad.
    pub loop_window_theta_max_rad: f64,
    /// Least score (mean probability byte / 255) of a kept closure.
    pub loop_min_score: f64,
    /// The closure search's heading step moves a point this far by one cell, m.
    pub loop_step_reference_range_m: f64,
    /// Points of a node's scan used in the closure search, at most.
    pub loop_max_points: usize,
    /// Submaps searched per sampled node at most (nearest first).
    pub loop_max_submaps: usize,
    /// Branch-and-bound depth (coarsest block 2^depth cells).
    pub branch_and_bound_depth: usize,
    /// Precomputed submaps kept (each is rebuilt in a few ms when needed again).
    pub precomputation_cache: usize,
    /// A closure counts as this much path in the search window's growth, m ...
    pub loop_closure_path_m: f64,
    /// ... if it spans at least this much of the chain, m: one nearer (to the submaps just
    /// behind) says little the front end did not, and a run of them would shrink every window.
    pub loop_shortcut_min_path_m: f64,
    /// Closure position standard deviation, m.
    pub closure_std_xy_m: f64,
    /// Closure heading standard deviation, rad.
    pub closure_std_theta_rad: f64,
    /// Optimise after this many nodes, if a closure came since the last optimisation.
    pub optimise_every_nodes: usize,
    /// The optimiser.
    pub optimise: OptimiseParams,
}

impl Default for SubmapSlamParams {
    fn default() -> Self {
        Self {
            resolution_m: 0.05,
            hit_probability: 0.55,
            miss_probability: 0.49,
            scans_per_submap: 90,
            motion_filter_distance_m: 0.2,
            motion_filter_angle_rad: 1f64.to_radians(),
            motion_filter_time_s: 5.0,
            matcher: MatcherParams::default(),
            chain_std_xy_m: 0.005,
            chain_std_xy_per_m: 0.02,
            chain_std_theta_rad: 0.002,
            chain_std_theta_per_rad: 0.02,
            loop_sample_every: 3,
            loop_max_distance_m: 15.0,
            loop_window_xy_base_m: 1.0,
            loop_window_xy_per_m: 0.03,
            loop_window_xy_max_m: 5.0,
            loop_window_theta_base_rad: 5f64.to_radians(),
            loop_window_theta_per_m: 0.005,
            loop_window_theta_max_rad: 30f64.to_radians(),
            loop_min_score: 0.55,
            loop_step_reference_range_m: 10.0,
            loop_max_points: 90,
            loop_max_submaps: 4,
            branch_and_bound_depth: 6,
            precomputation_cache: 24,
            loop_closure_path_m: 2.0,
            loop_shortcut_min_path_m: 30.0,
            closure_std_xy_m: 0.02,
            closure_std_theta_rad: 0.005,
            optimise_every_nodes: 90,
            optimise: OptimiseParams {
                max_iterations: 20,
                relative_cost_tolerance: 1e-6,
                ..OptimiseParams::default()
            },
        }
    }
}

/// One scan for the front end: the odometry at its time and its beams in the robot frame.
#[derive(Clone, Copy, Debug)]
pub struct ScanInput<'a> {
    /// Time of the scan, s.
    pub time_s: f64,
    /// The odometry pose at the scan.
    pub odometry: Pose2,
    /// The lidar's origin in the robot frame, m.
    pub sensor_origin: [f32; 2],
    /// Beam endpoints that returned, robot frame, m.
    pub hits: &'a [[f32; 2]],
    /// Far ends of no-return beams (free space up to there), robot frame, m.
    pub misses: &'a [[f32; 2]],
}

/// A node: an inserted scan.
#[derive(Clone, Debug)]
pub struct Node {
    /// Its front-end (local-frame) pose.
    pub local: Pose2,
    /// Its optimised pose.
    pub global: Pose2,
    /// Front-end path length at it, m.
    pub path_m: f64,
    /// Its time, s.
    pub time_s: f64,
    /// The lidar's origin, robot frame.
    pub sensor_origin: [f32; 2],
    /// Its hits, robot frame.
    pub hits: Arc<Vec<[f32; 2]>>,
    /// Its no-return ends, robot frame.
    pub misses: Arc<Vec<[f32; 2]>>,
}

/// A submap: a probability grid in the local frame and the nodes inserted into it.
#[derive(Clone, Debug)]
pub struct Submap {
    /// The grid while active.
    pub grid: ProbabilityGrid,
    /// The finished grid, cropped and quantised.
    pub finished: Option<Arc<ByteGrid>>,
    /// Insertions received.
    pub insertions: usize,
    /// Nodes inserted (indices), in order.
    pub nodes: Vec<usize>,
}

/// What the back end did, counted.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SubmapSlamStats {
    /// Scans matched.
    pub scans: usize,
    /// Branch-and-bound searches run.
    pub loop_searches: usize,
    /// Closures kept (before the optimiser's rejection).
    pub closures_found: usize,
    /// Closures dropped after an optimisation.
    pub closures_rejected: usize,
    /// Optimisations run.
    pub optimisations: usize,
    /// Precomputation stacks built.
    pub stacks_built: usize,
    /// Scans matched from the repeated-motion prediction rather than the odometry's.
    pub repeated_motion_wins: usize,
    /// Wall time in the front end's matching, s (measurement only; nothing depends on it).
    pub match_s: f64,
    /// ... in insertion, s.
    pub insert_s: f64,
    /// ... in loop searches, s.
    pub loop_s: f64,
    /// ... in optimisation, s.
    pub optimise_s: f64,
}

/// A closure: node `to`'s pose measured in node `from`'s frame.
#[derive(Clone, Copy, Debug)]
struct Closure {
    from: usize,
    to: usize,
    measurement: Pose2,
}

/// The whole SLAM (see the module).
#[derive(Debug)]
pub struct SubmapSlam {
    params: SubmapSlamParams,
    tables: InsertionTables,
    /// Front end: the last scan's local pose and its odometry.
    last: Option<(Pose2, Pose2)>,
    /// The front end's motion from the scan before the last to the last.
    last_motion: Pose2,
    /// Front-end path length so far, m.
    path_m: f64,
    /// Active submaps (indices), oldest first.
    active: Vec<usize>,
    /// All submaps.
    pub submaps: Vec<Submap>,
    /// All nodes.
    pub nodes: Vec<Node>,
    closures: Vec<Closure>,
    /// Nodes since the last optimisation, and whether a closure came.
    since_optimise: usize,
    pending_closure: bool,
    /// global = correction ∘ local, from the newest optimisation.
    correction: Pose2,
    /// Per scan: its newest node at or before it and its local pose.
    scans: Vec<(usize, Pose2)>,
    cache: VecDeque<(usize, Arc<PrecomputationStack>)>,
    /// Path through the graph from node `graph_paths_origin` to each older node, m.
    graph_paths: Vec<f64>,
    graph_paths_origin: usize,
    graph_paths_stale: bool,
    buffers: SearchBuffers,
    rotated: Vec<[i32; 2]>,
    placed_hits: Vec<[f64; 2]>,
    placed_misses: Vec<[f64; 2]>,
    /// Counters.
    pub stats: SubmapSlamStats,
    /// The newest optimisation's report.
    pub last_report: Option<OptimiseReport>,
}

impl SubmapSlam {
    /// An empty SLAM.
    pub fn new(params: SubmapSlamParams) -> Self {
        Self {
            tables: InsertionTables::new(params.hit_probability, params.miss_probability),
            params,
            last: None,
            last_motion: Pose2::default(),
            path_m: 0.0,
            active: Vec::new(),
            submaps: Vec::new(),
            nodes: Vec::new(),
            closures: Vec::new(),
            since_optimise: 0,
            pending_closure: false,
            correction: Pose2::default(),
            scans: Vec::new(),
            cache: VecDeque::new(),
            graph_paths: Vec::new(),
            graph_paths_origin: 0,
            graph_paths_stale: true,
            buffers: SearchBuffers::default(),
            rotated: Vec::new(),
            placed_hits: Vec::new(),
            placed_misses: Vec::new(),
            stats: SubmapSlamStats::default(),
            last_report: None,
        }
    }

    /// The settings.
    pub fn params(&self) -> &SubmapSlamParams {
        &self.params
    }

    /// Process one scan; returns its global pose estimate.
    pub fn add_scan(&mut self, scan: ScanInput<'_>) -> Pose2 {
        self.stats.scans += 1;
        let predicted = match self.last {
            None => scan.odometry,
            Some((local, odometry)) => local.compose(&odometry.between(&scan.odometry)),
        };
        // The scan-to-scan motion repeated: a second prediction, for logs whose odometry
        // goes stale for a few scans and then jumps (Intel's FLASER odometry does both).
        let repeated = self.last.map(|(local, _)| local.compose(&self.last_motion));
        let clock = std::time::Instant::now();
        let local = match self.active.first() {
            Some(&s) if !scan.hits.is_empty() && self.submaps[s].insertions > 0 => {
                let grid = &self.submaps[s].grid;
                let (start, predicted) = if self.params.matcher.linear_window_m > 0.0 {
                    let mut best = correlative_search(
                        grid,
                        scan.hits,
                        &predicted,
                        &self.params.matcher,
                        &mut self.rotated,
                    );
                    let mut centre = predicted;
                    if let Some(other) = repeated
                        && (other.distance_to(&predicted) > self.params.resolution_m
                            || wrap_angle(other.theta_rad - predicted.theta_rad).abs()
                                > self.params.matcher.angular_window_rad * 0.25)
                    {
                        let second = correlative_search(
                            grid,
                            scan.hits,
                            &other,
                            &self.params.matcher,
                            &mut self.rotated,
                        );
                        if second.1 > best.1 {
                            best = second;
                            centre = other;
                            self.stats.repeated_motion_wins += 1;
                        }
                    }
                    (best.0, centre)
                } else {
                    (predicted, predicted)
                };
                // Cartographer's priors: the translation on the odometry's prediction (along a
                // corridor the scan cannot place the robot, and the correlative search's flat
                // optimum there is arbitrary), the heading on the correlative search's.
                let prior = Pose2::new(predicted.x_m, predicted.y_m, start.theta_rad);
                refine(grid, scan.hits, &prior, &start, &self.params.matcher)
            }
            _ => predicted,
        };
        self.stats.match_s += clock.elapsed().as_secs_f64();
        if let Some((previous, _)) = self.last {
            self.path_m += previous.distance_to(&local);
            self.last_motion = previous.between(&local);
        }
        self.last = Some((local, scan.odometry));
        let insert = match self.nodes.last() {
            None => true,
            Some(node) => {
                node.local.distance_to(&local) >= self.params.motion_filter_distance_m
                    || wrap_angle(local.theta_rad - node.local.theta_rad).abs()
                        >= self.params.motion_filter_angle_rad
                    || scan.time_s - node.time_s >= self.params.motion_filter_time_s
            }
        };
        if insert {
            self.insert_node(&scan, local);
        }
        let node = self.nodes.len().saturating_sub(1);
        self.scans.push((node, local));
        self.correction.compose(&local)
    }

    fn insert_node(&mut self, scan: &ScanInput<'_>, local: Pose2) {
        let index = self.nodes.len();
        // Place the beams in the local frame.
        let place = |p: &[f32; 2]| {
            let (x, y) = local.transform_point(f64::from(p[0]), f64::from(p[1]));
            [x, y]
        };
        self.placed_hits.clear();
        self.placed_hits.extend(scan.hits.iter().map(place));
        self.placed_misses.clear();
        self.placed_misses.extend(scan.misses.iter().map(place));
        let origin = place(&scan.sensor_origin);
        let clock = std::time::Instant::now();
        if self.active.is_empty() {
            self.add_submap();
        }
        for &s in &self.active {
            let submap = &mut self.submaps[s];
            submap
                .grid
                .insert(&self.tables, origin, &self.placed_hits, &self.placed_misses);
            submap.insertions += 1;
            submap.nodes.push(index);
        }
        let n = self.params.scans_per_submap.max(1);
        if let Some(&front) = self.active.first()
            && self.submaps[front].insertions >= 2 * n
        {
            let grid = self.submaps[front].grid.cropped_u8();
            let submap = &mut self.submaps[front];
            submap.finished = Some(Arc::new(grid));
            // The active grid is no longer needed: its cropped bytes are what closures use.
            submap.grid = ProbabilityGrid::new(self.params.resolution_m);
            self.active.remove(0);
        }
        if let Some(&back) = self.active.last()
            && self.submaps[back].insertions >= n
        {
            self.add_submap();
        }
        let global = self.correction.compose(&local);
        self.nodes.push(Node {
            local,
            global,
            path_m: self.path_m,
            time_s: scan.time_s,
            sensor_origin: scan.sensor_origin,
            hits: Arc::new(scan.hits.to_vec()),
            misses: Arc::new(scan.misses.to_vec()),
        });
        self.since_optimise += 1;
        self.stats.insert_s += clock.elapsed().as_secs_f64();
        if index.is_multiple_of(self.params.loop_sample_every.max(1)) {
            let clock = std::time::Instant::now();
            self.search_closures(index);
            self.stats.loop_s += clock.elapsed().as_secs_f64();
        }
        if self.since_optimise >= self.params.optimise_every_nodes && self.pending_closure {
            let clock = std::time::Instant::now();
            self.optimise();
            self.stats.optimise_s += clock.elapsed().as_secs_f64();
        }
    }

    fn add_submap(&mut self) {
        self.submaps.push(Submap {
            grid: ProbabilityGrid::new(self.params.resolution_m),
            finished: None,
            insertions: 0,
            nodes: Vec::new(),
        });
        self.active.push(self.submaps.len() - 1);
    }

    fn stack(&mut self, submap: usize) -> Option<Arc<PrecomputationStack>> {
        if let Some(k) = self.cache.iter().position(|(s, _)| *s == submap) {
            let entry = self.cache.remove(k)?;
            let stack = entry.1.clone();
            self.cache.push_back(entry);
            return Some(stack);
        }
        let grid = self.submaps[submap].finished.clone()?;
        let stack = Arc::new(PrecomputationStack::new(
            &grid,
            self.params.branch_and_bound_depth,
        ));
        self.stats.stacks_built += 1;
        self.cache.push_back((submap, stack.clone()));
        while self.cache.len() > self.params.precomputation_cache.max(1) {
            self.cache.pop_front();
        }
        Some(stack)
    }

    /// Match node `index` against nearby finished submaps.
    fn search_closures(&mut self, index: usize) {
        let node = &self.nodes[index];
        let global = node.global;
        // Every k-th beam, at most `loop_max_points`: the search's cost is linear in them, and
        // a closure needs the room's shape, not every beam (Cartographer's loop-closure
        // voxel filter keeps about 100 points, too).
        let stride = node
            .hits
            .len()
            .div_ceil(self.params.loop_max_points.max(1))
            .max(1);
        let hits: Vec<[f32; 2]> = node.hits.iter().step_by(stride).copied().collect();
        if hits.is_empty() {
            return;
        }
        // Finished submaps by the distance of their nearest node (graph poses).
        let mut near: Vec<(f64, usize, usize)> = Vec::new();
        for (s, submap) in self.submaps.iter().enumerate() {
            if submap.finished.is_none() || submap.nodes.contains(&index) {
                continue;
            }
            let mut best: Option<(f64, usize)> = None;
            for &m in &submap.nodes {
                let d = self.nodes[m].global.distance_to(&global);
                if best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, m));
                }
            }
            if let Some((d, m)) = best
                && d <= self.params.loop_max_distance_m
            {
                near.push((d, s, m));
            }
        }
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        near.truncate(self.params.loop_max_submaps);
        for (_, s, anchor) in near {
            let Some(stack) = self.stack(s) else {
                continue;
            };
            let anchor_node = &self.nodes[anchor];
            // The node's pose in the submap's (local) frame, as the graph has it now.
            let predicted = anchor_node
                .local
                .compose(&anchor_node.global.between(&global));
            // The uncertainty between the two grows with the path between them through the
            // graph (closures are short cuts), not along the chain alone.
            let travelled = self.graph_path(anchor, index);
            let p = &self.params;
            let window_xy = (p.loop_window_xy_base_m + p.loop_window_xy_per_m * travelled)
                .min(p.loop_window_xy_max_m);
            let window_theta = (p.loop_window_theta_base_rad
                + p.loop_window_theta_per_m * travelled)
                .min(p.loop_window_theta_max_rad);
            self.stats.loop_searches += 1;
            let Some(found) = branch_and_bound::search(
                &stack,
                &hits,
                &predicted,
                &SearchWindow {
                    linear_m: window_xy,
                    angular_rad: window_theta,
                    min_score: p.loop_min_score,
                    step_reference_range_m: p.loop_step_reference_range_m,
                },
                &mut self.buffers,
            ) else {
                continue;
            };
            let Some(grid) = self.submaps[s].finished.clone() else {
                continue;
            };
            let free = MatcherParams {
                translation_weight: 0.0,
                rotation_weight: 0.0,
                ..self.params.matcher
            };
            let refined = refine(grid.as_ref(), &hits, &found.pose, &found.pose, &free);
            let refined = if refined.distance_to(&found.pose) <= 2.0 * p.resolution_m {
                refined
            } else {
                found.pose
            };
            // Edge from the submap's node nearest to the match.
            let from = self.submaps[s]
                .nodes
                .iter()
                .copied()
                .min_by(|&a, &b| {
                    self.nodes[a]
                        .local
                        .distance_to(&refined)
                        .total_cmp(&self.nodes[b].local.distance_to(&refined))
                })
                .unwrap_or(anchor);
            self.closures.push(Closure {
                from,
                to: index,
                measurement: self.nodes[from].local.between(&refined),
            });
            self.stats.closures_found += 1;
            self.pending_closure = true;
        }
    }

    /// Path through the graph from node `to` (the newest) back to node `node`, m: chain edges
    /// count their length, closures `loop_closure_path_m`. Dijkstra from the newest node, run
    /// again only after an optimisation (otherwise the distances grow by the chain's path).
    fn graph_path(&mut self, node: usize, to: usize) -> f64 {
        let along_chain = (self.nodes[to].path_m - self.nodes[node].path_m).abs();
        if self.graph_paths_stale || self.graph_paths.is_empty() {
            self.refresh_graph_paths(to);
        }
        let origin = self.graph_paths_origin;
        let Some(&from_origin) = self.graph_paths.get(node) else {
            return along_chain;
        };
        let since = (self.nodes[to].path_m - self.nodes[origin].path_m).abs();
        (from_origin + since).min(along_chain)
    }

    fn refresh_graph_paths(&mut self, origin: usize) {
        use std::cmp::Reverse;
        use std::collections::BinaryHeap;
        let n = origin + 1;
        let mut adjacency: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
        for c in &self.closures {
            let span = (self.nodes[c.to].path_m - self.nodes[c.from].path_m).abs();
            if c.from < n && c.to < n && span >= self.params.loop_shortcut_min_path_m {
                adjacency[c.from].push((c.to, self.params.loop_closure_path_m));
                adjacency[c.to].push((c.from, self.params.loop_closure_path_m));
            }
        }
        let mut distance = vec![f64::INFINITY; n];
        let mut heap = BinaryHeap::new();
        distance[origin] = 0.0;
        // Distances are non-negative: their bit patterns order as the values do.
        heap.push(Reverse((0u64, origin)));
        while let Some(Reverse((bits, k))) = heap.pop() {
            let d = f64::from_bits(bits);
            if d > distance[k] {
                continue;
            }
            let mut relax =
                |j: usize, length: f64, heap: &mut BinaryHeap<Reverse<(u64, usize)>>| {
                    let candidate = d + length;
                    if candidate < distance[j] {
                        distance[j] = candidate;
                        heap.push(Reverse((candidate.to_bits(), j)));
                    }
                };
            if k > 0 {
                let length = (self.nodes[k].path_m - self.nodes[k - 1].path_m).abs();
                relax(k - 1, length, &mut heap);
            }
            if k + 1 < n {
                let length = (self.nodes[k + 1].path_m - self.nodes[k].path_m).abs();
                relax(k + 1, length, &mut heap);
            }
            for &(j, length) in &adjacency[k] {
                relax(j, length, &mut heap);
            }
        }
        self.graph_paths = distance;
        self.graph_paths_origin = origin;
        self.graph_paths_stale = false;
    }

    fn information(std_xy: f64, std_theta: f64) -> [[f64; 3]; 3] {
        let (a, b) = (1.0 / (std_xy * std_xy), 1.0 / (std_theta * std_theta));
        [[a, 0.0, 0.0], [0.0, a, 0.0], [0.0, 0.0, b]]
    }

    /// The pose graph now: nodes at their global poses, the chain, the closures.
    fn graph(&self) -> PoseGraph {
        let p = &self.params;
        let mut edges = Vec::with_capacity(self.nodes.len() + self.closures.len());
        for k in 1..self.nodes.len() {
            let (a, b) = (&self.nodes[k - 1], &self.nodes[k]);
            let measurement = a.local.between(&b.local);
            let d = measurement.x_m.hypot(measurement.y_m);
            edges.push(Edge {
                from: k - 1,
                to: k,
                measurement,
                information: Self::information(
                    p.chain_std_xy_m + p.chain_std_xy_per_m * d,
                    p.chain_std_theta_rad + p.chain_std_theta_per_rad * measurement.theta_rad.abs(),
                ),
                kind: EdgeKind::Odometry,
            });
        }
        for c in &self.closures {
            edges.push(Edge {
                from: c.from,
                to: c.to,
                measurement: c.measurement,
                information: Self::information(p.closure_std_xy_m, p.closure_std_theta_rad),
                kind: EdgeKind::LoopClosure,
            });
        }
        PoseGraph {
            nodes: self.nodes.iter().map(|n| n.global).collect(),
            edges,
        }
    }

    /// Optimise the graph now (also called at the end of a log).
    pub fn optimise(&mut self) {
        self.since_optimise = 0;
        self.pending_closure = false;
        if self.closures.is_empty() || self.nodes.len() < 2 {
            return;
        }
        let chain = self.nodes.len() - 1;
        let mut graph = self.graph();
        let Ok((report, dropped)) =
            optimise_dropping_rejected(&mut graph, &self.params.optimise, 3)
        else {
            return;
        };
        self.stats.optimisations += 1;
        for (node, pose) in self.nodes.iter_mut().zip(&graph.nodes) {
            node.global = *pose;
        }
        // The graph's edges are the chain, then the closures in order.
        let rejected: Vec<usize> = dropped
            .iter()
            .filter_map(|&e| e.checked_sub(chain))
            .collect();
        self.last_report = Some(report);
        self.stats.closures_rejected += rejected.len();
        let mut k = 0;
        self.closures.retain(|_| {
            let keep = rejected.binary_search(&k).is_err();
            k += 1;
            keep
        });
        if let Some(newest) = self.nodes.last() {
            self.correction = newest.global.compose(&newest.local.inverse());
        }
        // Only closures the estimate has taken in shorten the windows: before the
        // optimisation the poses still carry the drift they measured.
        self.graph_paths_stale = true;
    }

    /// Every scan's global pose, in order: its node's optimised pose and the front end's
    /// motion since.
    pub fn scan_poses(&self) -> Vec<Pose2> {
        self.scans
            .iter()
            .map(|(node, local)| match self.nodes.get(*node) {
                Some(n) => n.global.compose(&n.local.between(local)),
                None => self.correction.compose(local),
            })
            .collect()
    }

    /// The map: every node's scan at its optimised pose, on a grid covering what was seen.
    pub fn map(&self) -> ProbabilityGrid {
        let mut grid = ProbabilityGrid::new(self.params.resolution_m);
        let mut hits = Vec::new();
        let mut misses = Vec::new();
        for node in &self.nodes {
            let place = |p: &[f32; 2]| {
                let (x, y) = node
                    .global
                    .transform_point(f64::from(p[0]), f64::from(p[1]));
                [x, y]
            };
            hits.clear();
            hits.extend(node.hits.iter().map(place));
            misses.clear();
            misses.extend(node.misses.iter().map(place));
            grid.insert(&self.tables, place(&node.sensor_origin), &hits, &misses);
        }
        grid
    }

    /// Bytes held by the grids (active, finished, cached precomputations) and the nodes' beams.
    pub fn memory_bytes(&self) -> usize {
        let grids: usize = self
            .submaps
            .iter()
            .map(|s| s.grid.cells.len() * 2 + s.finished.as_ref().map_or(0, |g| g.cells.len()))
            .sum();
        let stacks: usize = self.cache.iter().map(|(_, s)| s.bytes()).sum();
        let beams: usize = self
            .nodes
            .iter()
            .map(|n| (n.hits.len() + n.misses.len()) * 8)
            .sum();
        grids + stacks + beams
    }
}
