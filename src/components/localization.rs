use crate::algorithms::distance_transform::DistanceTransform;
use crate::algorithms::particle_filter::{
    Candidate, Evidence, GlobalMatcher, KeyframeViews, LikelihoodField, ParticleSet, PoseEstimate,
    PoseMatch, RecoveryAverages, ScanEndpoints, ScanKeyframes,
};
use crate::geometry::Pose2;
use crate::map::{Grid, OccupancyGrid};
use bevy_ecs::prelude::Component;
use std::sync::Arc;

/// The robot's own map, in the estimator's frame: the known map (`mcl`) or the one being
/// built (`slam`). Never the simulator's world, even when it came from the same file.
#[derive(Component, Clone, Debug)]
pub struct RobotMap {
    /// Log-odds cells.
    pub grid: OccupancyGrid,
    /// Bumped on every change, so derived grids know when to recompute.
    pub revision: u64,
}

/// The likelihood field of `RobotMap` (distance transform, then the sensor model's table),
/// with the buffers reused between recomputations.
#[derive(Component, Default)]
pub struct MapLikelihood {
    /// The field; `None` until the map holds an obstacle.
    pub field: Option<LikelihoodField>,
    /// The `RobotMap` revision it was computed from.
    pub revision: u64,
    /// The obstacle cells on the field's (finer) grid.
    pub obstacles: Option<Grid<bool>>,
    /// Metres from each cell to the nearest obstacle.
    pub distances: Option<Grid<f32>>,
    /// Metres from each obstacle cell to the nearest known-free cell (its depth).
    pub depths: Option<Grid<f32>>,
    /// Distance-transform workspace.
    pub transform: DistanceTransform,
}

/// How the filter started (`--init`).
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum FilterInit {
    /// Around the start pose (SLAM, MCL with `--init pose`).
    #[value(name = "pose")]
    #[serde(rename = "pose")]
    AtStart,
    /// Uniformly over the map's free cells (MCL with `--init global`): the mission then
    /// waits, turning in place, until the filter has converged.
    Global,
}

impl FilterInit {
    /// The name on the command line and in a recording's labels.
    pub fn name(self) -> &'static str {
        match self {
            Self::AtStart => "pose",
            Self::Global => "global",
        }
    }
}

/// What the filter did with this tick's data, for the systems after it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FilterStep {
    /// No new scan this tick.
    #[default]
    NoScan,
    /// A new scan, but the robot had not moved enough to update the filter.
    ScanOnly,
    /// A new scan after enough motion: action, sensor and resampling ran.
    Updated,
}

/// The recent keyframes' beams relative to the current scan's pose, as the evidence checks
/// take them.
#[derive(Clone, Debug, Default)]
pub struct EvidenceViews {
    /// The keyframes' points.
    pub points: Vec<[f32; 2]>,
    /// Each point's beam origin (the check's free-space term).
    pub origins: Vec<[f32; 2]>,
    /// Per keyframe (newest first), its point count and clear beams: each view is judged on
    /// its own too.
    pub keyframes: KeyframeViews,
}

/// One map revision's inputs of the whole-map evidence check, owned so that a worker thread
/// can search while the schedule runs on; shared by every check on that revision (MCL's map
/// does not change).
#[derive(Debug)]
pub struct EvidenceMapSnapshot {
    /// The `RobotMap` revision they were copied from.
    pub revision: u64,
    /// The likelihood field's distance grid.
    pub distances: Grid<f32>,
    /// The obstacle mask the distances were computed from (the beams' free space), when it
    /// is on the same grid.
    pub obstacles: Option<Grid<bool>>,
    /// The map's free-cell centres: where the robot may be.
    pub free_cells: Vec<[f32; 2]>,
}

/// What a whole-map check hands back: its verdict (poses at the scan it started on), its
/// near-best poses, the matcher with its caches, and its own time.
#[derive(Debug)]
pub struct EvidenceCheckOutcome {
    /// The verdict.
    pub verdict: Evidence,
    /// The search's near-best poses.
    pub matches: Vec<PoseMatch>,
    /// The matcher, back for the next check.
    pub matcher: GlobalMatcher,
    /// The check's own time, s (measured where it ran).
    pub took_s: f64,
}

/// Where a whole-map check runs: on a worker thread, or (the thread could not be started)
/// done already, its verdict held back all the same.
#[derive(Debug)]
pub enum EvidenceWork {
    /// Running on a worker thread.
    Worker(std::thread::JoinHandle<EvidenceCheckOutcome>),
    /// Done inline.
    Done(Box<EvidenceCheckOutcome>),
}

/// A whole-map evidence check under way, with what it started from: its verdict is applied
/// at a fixed scan time after `started_scan_time_s`, whatever the machine's speed.
#[derive(Debug)]
pub struct PendingEvidenceCheck {
    /// The check.
    pub work: EvidenceWork,
    /// The scan time it started at, s.
    pub started_scan_time_s: f64,
    /// The odometry pose of that scan: the verdict's poses refer to it.
    pub scan_odometry: Pose2,
    /// The filter's best pose then.
    pub best: Pose2,
    /// Keyframes it matched.
    pub keyframes: usize,
    /// The filter restarted or lost its lock since: the verdict is of another situation and
    /// is dropped (the matcher still comes back).
    pub discarded: bool,
}

/// The particle filter of the `slam` and `mcl` estimators: particles (contiguous, in one
/// component: resampling replaces the whole set every scan), the odometry they were last
/// moved to, and the reused per-scan buffers.
#[derive(Component)]
pub struct ParticleFilter {
    /// The particles.
    pub particles: ParticleSet,
    /// Augmented-MCL likelihood averages.
    pub recovery: RecoveryAverages,
    /// How it starts.
    pub init: FilterInit,
    /// Odometry pose (and its time) the particles were last moved to.
    pub last_odometry: Option<(f64, Pose2)>,
    /// Sequence number of the last scan looked at.
    pub last_scan_sequence: u64,
    /// What happened this tick.
    pub step: FilterStep,
    /// Time the current scan is referred to (its last beam), s.
    pub scan_time_s: f64,
    /// Odometry pose at `scan_time_s`.
    pub scan_odometry: Pose2,
    /// The latest estimate and the odometry pose it refers to.
    pub estimate: Option<(PoseEstimate, Pose2)>,
    /// Filter updates run.
    pub updates: u64,
    /// Scans the sensor model skipped because the map held no obstacle yet.
    pub scans_without_map: u64,
    /// Free-cell centres of a known map, for global starts and random injection.
    pub free_cells: Vec<[f32; 2]>,
    /// Cell side of `free_cells`, m.
    pub free_cell_size_m: f32,
    /// Per-beam robot poses (odometry frame) of the current scan.
    pub beam_odometry: Vec<Pose2>,
    /// Scan ranges and angles referred to `scan_time_s` (moving-scan correction).
    pub deskewed_ranges_m: Vec<f32>,
    /// See `deskewed_ranges_m`.
    pub deskewed_angles_rad: Vec<f32>,
    /// Beam endpoints for the sensor model.
    pub endpoints: ScanEndpoints,
    /// Per-beam map-frame poses for the mapper.
    pub beam_map_poses: Vec<Pose2>,
    /// This update's clusters, heaviest first (the filter's hypotheses).
    pub clusters: Vec<Candidate>,
    /// Odometry heading of the previous filter update, rad.
    pub rule_last_theta_rad: Option<f64>,
    /// How long the cluster rule has held: filter updates ...
    pub rule_held_updates: u32,
    /// ... and odometry rotation accumulated meanwhile, rad.
    pub rule_held_rotation_rad: f64,
    /// Recent scans for the evidence check.
    pub keyframes: ScanKeyframes,
    /// The whole-map evidence check's search caches and buffers (on the worker while a check
    /// runs there).
    pub matcher: GlobalMatcher,
    /// The tracked check's buffers (it may run while the whole-map check has the matcher).
    pub tracked_matcher: GlobalMatcher,
    /// The keyframes' beams relative to the current scan's pose, for the evidence checks.
    pub views: EvidenceViews,
    /// The whole-map check's inputs copied from the map (once per map revision).
    pub evidence_map: Option<Arc<EvidenceMapSnapshot>>,
    /// The whole-map check running on a worker thread, if one is.
    pub pending_check: Option<PendingEvidenceCheck>,
    /// The evidence check's near-best poses.
    pub matches: Vec<PoseMatch>,
    /// The last ambiguous check's candidate poses (map frame) ...
    pub evidence_poses: Vec<Pose2>,
    /// ... and the odometry pose they refer to.
    pub evidence_odometry: Pose2,
    /// `evidence_poses` are every pose that explained the scans (an exhaustive check's, not
    /// cut at `max_candidates`), or what a tracked check kept of such a set: the robot is at
    /// one of them.
    pub evidence_complete: bool,
}

impl ParticleFilter {
    /// A filter that starts at the first scan.
    pub fn new(init: FilterInit) -> Self {
        Self {
            particles: ParticleSet::new(),
            recovery: RecoveryAverages::default(),
            init,
            last_odometry: None,
            last_scan_sequence: 0,
            step: FilterStep::NoScan,
            scan_time_s: 0.0,
            scan_odometry: Pose2::default(),
            estimate: None,
            updates: 0,
            scans_without_map: 0,
            free_cells: Vec::new(),
            free_cell_size_m: 0.0,
            beam_odometry: Vec::new(),
            deskewed_ranges_m: Vec::new(),
            deskewed_angles_rad: Vec::new(),
            endpoints: ScanEndpoints::default(),
            beam_map_poses: Vec::new(),
            clusters: Vec::with_capacity(8),
            rule_last_theta_rad: None,
            rule_held_updates: 0,
            rule_held_rotation_rad: 0.0,
            keyframes: ScanKeyframes::default(),
            matcher: GlobalMatcher::default(),
            tracked_matcher: GlobalMatcher::default(),
            views: EvidenceViews::default(),
            evidence_map: None,
            pending_check: None,
            matches: Vec::new(),
            evidence_poses: Vec::new(),
            evidence_odometry: Pose2::default(),
            evidence_complete: false,
        }
    }

    /// The map-frame pose corresponding to odometry pose `odometry`: the latest estimate
    /// carried forward by the odometry since (None before the first estimate).
    pub fn map_pose_of(&self, odometry: &Pose2) -> Option<Pose2> {
        self.estimate
            .as_ref()
            .map(|(estimate, at)| estimate.pose.compose(&at.between(odometry)))
    }
}

/// Where the localization stands, for the missions and the summary.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum LocalizationState {
    /// Not yet one clear hypothesis (a global start, before its cluster rule holds).
    #[default]
    Localizing,
    /// Several poses explain the recent scans nearly equally well (the candidates are in
    /// [`LocalizationStatus::candidates`]): the robot drives to tell them apart.
    Ambiguous,
    /// One hypothesis, checked against the whole map: the estimate can be driven on.
    Locked,
    /// Was locked, but the scans fit worse than they used to (augmented MCL's
    /// `w_fast < w_slow`, a kidnap): not driven on until locked again.
    Lost,
}

impl LocalizationState {
    /// The name in `summary.json` and log lines.
    pub fn name(self) -> &'static str {
        match self {
            Self::Localizing => "localizing",
            Self::Ambiguous => "ambiguous",
            Self::Locked => "locked",
            Self::Lost => "lost",
        }
    }
}

/// Whether the estimator knows where it is, for missions that must not drive on a guess.
#[derive(Component, Clone, Debug, Default, PartialEq)]
pub struct LocalizationStatus {
    /// Localizing, ambiguous, locked or lost.
    pub state: LocalizationState,
    /// The estimate is trustworthy: `state` is `Locked`.
    pub converged: bool,
    /// The mission must wait for convergence before it drives (MCL with `--init global`).
    pub required: bool,
    /// Position standard deviation of the best cluster, m.
    pub std_xy_m: f64,
    /// Heading standard deviation of the best cluster, rad.
    pub std_theta_rad: f64,
    /// Share of the weight in the best cluster.
    pub cluster_weight: f64,
    /// Share of the weight in the runner-up cluster (0 when there is none).
    pub runner_up_weight: f64,
    /// While `Ambiguous`: the poses that explain the scans, with the filter's weight near
    /// each (heaviest first).
    pub candidates: Vec<Candidate>,
    /// Particles in the filter.
    pub particles: usize,
    /// First time the filter converged, s.
    pub first_converged_s: Option<f64>,
    /// Evidence checks run (global self-similarity searches) and their total time, s.
    pub evidence_checks: u32,
    /// See `evidence_checks`.
    pub evidence_check_total_s: f64,
    /// The longest evidence check, s (a whole-map check's own time on its worker).
    pub evidence_check_max_s: f64,
    /// How long the Estimate stage waited for whole-map checks' verdicts, in all and at most,
    /// s: the control loop's loss. In simulation, which runs faster than the scans' time, about
    /// each check's time.
    pub evidence_wait_total_s: f64,
    /// See `evidence_wait_total_s`.
    pub evidence_wait_max_s: f64,
    /// The longest wait a run in real time would have had (on the robot): a check's time less
    /// the scan time between its start and its verdict, s.
    pub evidence_wait_realtime_max_s: f64,
}

impl LocalizationStatus {
    /// `localization ambiguous: K candidates (x, y, theta, weight), ...`, or `None` when
    /// not ambiguous.
    pub fn ambiguity_message(&self) -> Option<String> {
        if self.state != LocalizationState::Ambiguous {
            return None;
        }
        let list: Vec<String> = self
            .candidates
            .iter()
            .map(|c| {
                format!(
                    "({:+.2}, {:+.2}, {:+.2}, {:.2})",
                    c.pose.x_m, c.pose.y_m, c.pose.theta_rad, c.weight
                )
            })
            .collect();
        Some(format!(
            "localization ambiguous: {} candidates (x, y, theta, weight), {}",
            self.candidates.len(),
            list.join(", ")
        ))
    }
}
