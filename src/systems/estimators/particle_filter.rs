//! The particle filter of the `slam` and `mcl` estimators: action model, sensor model (the
//! lidar's, then the known tags' in `tag_update`), resampling and publishing, five chained
//! systems over one `ParticleFilter` component, publishing `EstimatedPose`. The algorithms
//! are plain functions in `crate::algorithms::{particle_filter, distance_transform}`.

use super::{EstimateSteps, EstimatorSetup};
use crate::algorithms::particle_filter::{
    Candidate, DistanceMap, Evidence, FreeCells, FreeSpace, GateCorrection, GlobalMatchParams,
    GlobalMatcher, KeyframePolicy, LikelihoodField, MotionNoise, OdometryGate, OdometryMotion,
    PoseMatch, SensorModelParams, apply_action_model, distinct_poses, estimate_pose,
    evidence_check, find_clusters, init_around, init_global, keep_only_near, moved_enough,
    resample_if_needed, reseed_around, sensor_update, sensor_update_parallel, shift_particles,
    tracked_evidence_check, use_depth_inside_obstacles,
};
use crate::components::*;
use crate::config::{RobotConfig, SlamConfig};
use crate::geometry::Pose2;
use crate::map::{Grid, OccupancyGrid};
use crate::resources::{Clock, EstimatorRng};
use bevy_ecs::prelude::*;
use std::sync::Arc;

/// What the filter's map is: the one being built (SLAM) or a known one (MCL), which decides
/// whether a lost robot gets random particles (augmented MCL) and can count as lost.
#[derive(Resource, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParticleFilterRole {
    /// SLAM: the map follows the filter, so there is nothing to recover against.
    Mapping,
    /// MCL on a known map: random injection when the fit drops; lost when it stays low.
    KnownMap,
}

/// SLAM's odometry gate (`particle_filter::OdometryGate`), on the robot of a mapping filter.
#[derive(Component, Clone, Debug, Default)]
pub struct SlamOdometryGate(pub OdometryGate);

/// The particle filter's set-up: its components on the robot (the map `known`, or an empty
/// one of the platform's geometry), the estimate of a global start, and its four chained
/// systems in [`EstimateSteps::Estimator`].
/// When a scan becomes a keyframe of the evidence check, from slam.ron (the bench builds its
/// keyframes through this too, so that it measures what the robot runs).
pub fn keyframe_policy(config: &SlamConfig) -> KeyframePolicy {
    let l = &config.localization;
    KeyframePolicy {
        capacity: l.keyframes,
        min_distance_m: l.keyframe_distance_m,
        min_rotation_rad: l.keyframe_rotation_rad,
        beam_stride: config.filter.sensor.beam_stride.max(1) * 2,
        min_range_m: config.filter.sensor.min_range_m,
        max_range_m: l.global_match.max_point_range_m,
    }
}

pub fn add_particle_filter(
    world: &mut World,
    schedule: &mut Schedule,
    setup: &EstimatorSetup,
    role: ParticleFilterRole,
    known: Option<OccupancyGrid>,
    init: FilterInit,
) {
    let config = world.resource::<SlamConfig>().clone();
    let parts = localization_components(&config, known, setup.map_geometry, init);
    if init == FilterInit::Global {
        // A global start knows nothing of the start pose: until the filter has a cluster,
        // the estimate is the middle of the map's free cells.
        let free = &parts.2.free_cells;
        let n = free.len().max(1) as f64;
        let (sx, sy) = free.iter().fold((0.0, 0.0), |(x, y), c| {
            (x + f64::from(c[0]), y + f64::from(c[1]))
        });
        world
            .entity_mut(setup.robot)
            .insert(EstimatedPose(Pose2::new(sx / n, sy / n, 0.0)));
    }
    world
        .entity_mut(setup.robot)
        .insert((parts, super::tag_update::TagEvidenceBuffer::default()));
    if role == ParticleFilterRole::Mapping {
        world
            .entity_mut(setup.robot)
            .insert(SlamOdometryGate::default());
    }
    world.insert_resource(role);
    schedule.add_systems(
        (
            pf_action_system,
            pf_sensor_system,
            super::tag_update::pf_tag_system,
            pf_resample_system,
            pf_publish_system,
        )
            .chain()
            .in_set(EstimateSteps::Estimator),
    );
}

/// The free cells' centres of `grid` (log-odds below 0), for global starts and injection.
pub fn free_cell_centres(grid: &OccupancyGrid) -> Vec<[f32; 2]> {
    let g = grid.geometry();
    let mut out = Vec::new();
    for y in 0..g.height as i64 {
        for x in 0..g.width as i64 {
            if grid.get(x, y) < 0 {
                let (cx, cy) = grid.cell_center(x, y);
                out.push([cx as f32, cy as f32]);
            }
        }
    }
    out
}

/// Recompute `likelihood` from `map` when the map changed (obstacles: log-odds above
/// `obstacle_log_odds`), with the sensor model `params`. Reuses the distance grid and the
/// transform's workspace.
pub fn refresh_likelihood(
    likelihood: &mut MapLikelihood,
    map: &RobotMap,
    config: &SlamConfig,
    params: &SensorModelParams,
) {
    if likelihood.field.is_some() && likelihood.revision == map.revision {
        return;
    }
    let threshold = config.localization.obstacle_log_odds;
    let g = *map.grid.geometry();
    // The field is looked up at the cell of each beam endpoint: on the map's own cells a
    // particle anywhere in a cell scores the same, and the estimate wanders by up to half a
    // cell. A finer field (each map cell split `upsample` times per side) measures distances
    // to the obstacle cells' faces more finely.
    let f = config.localization.likelihood_upsample.max(1) as usize;
    let fine = crate::map::GridGeometry::new(
        g.origin_x_m,
        g.origin_y_m,
        g.width * f,
        g.height * f,
        g.resolution_m / f as f64,
    );
    let obstacles = likelihood
        .obstacles
        .get_or_insert_with(|| Grid::filled(fine, false));
    if *obstacles.geometry() != fine {
        obstacles.reshape(fine, false);
    }
    let mut any_obstacle = false;
    for y in 0..fine.height {
        let row = (y / f) * g.width;
        for x in 0..fine.width {
            let occupied = map.grid.cells[row + x / f] > threshold;
            any_obstacle |= occupied;
            obstacles.cells[y * fine.width + x] = occupied;
        }
    }
    let distances = likelihood
        .distances
        .get_or_insert_with(|| Grid::filled(fine, f32::INFINITY));
    // Distances beyond the hit term's reach all score the same: cap them.
    let cap = (params.sigma_hit_m * 8.0) as f32;
    likelihood
        .transform
        .compute_clamped(obstacles, |&o| o, cap, distances);
    if params.score_depth_in_obstacles && any_obstacle {
        // The same mask, turned to the known-free cells: each obstacle cell's depth.
        for y in 0..fine.height {
            let row = (y / f) * g.width;
            for x in 0..fine.width {
                obstacles.cells[y * fine.width + x] = map.grid.cells[row + x / f] < 0;
            }
        }
        let depths = likelihood
            .depths
            .get_or_insert_with(|| Grid::filled(fine, f32::INFINITY));
        if *depths.geometry() != fine {
            depths.reshape(fine, f32::INFINITY);
        }
        likelihood
            .transform
            .compute_clamped(obstacles, |&free| free, cap, depths);
        use_depth_inside_obstacles(&mut distances.cells, &depths.cells);
        // Back to the obstacle mask, which the field's users read.
        for y in 0..fine.height {
            let row = (y / f) * g.width;
            for x in 0..fine.width {
                obstacles.cells[y * fine.width + x] = map.grid.cells[row + x / f] > threshold;
            }
        }
    }
    likelihood.revision = map.revision;
    // The transform measures centre to centre, but a beam ends on an obstacle cell's face,
    // half a (fine) cell before its centre: measured from the face, a true endpoint scores
    // best instead of one pushed into the wall.
    let half_cell = (0.5 * fine.resolution_m) as f32;
    for d in &mut distances.cells {
        *d = (*d - half_cell).max(0.0);
    }
    if !any_obstacle {
        likelihood.field = None;
        return;
    }
    // Rebuilt in place (no allocation per scan) once there is a field.
    let rebuilt = match &mut likelihood.field {
        Some(field) => field.rebuild(&distances.cells, &fine, params).is_ok(),
        None => {
            likelihood.field = LikelihoodField::new(&distances.cells, &fine, params).ok();
            true
        }
    };
    if !rebuilt {
        likelihood.field = None;
    }
}

/// Action model: on a new scan, refer it to its last beam's time and move the particles by
/// the odometry since their last update (when the robot moved far enough). The first scan
/// starts the filter.
pub fn pf_action_system(
    config: Res<SlamConfig>,
    mut rng: ResMut<EstimatorRng>,
    mut query: Query<
        (
            &LidarScan,
            &OdometryHistory,
            &OdometryPose,
            &mut ParticleFilter,
        ),
        With<Robot>,
    >,
) {
    for (scan, history, odometry, mut filter) in &mut query {
        let filter = &mut *filter;
        filter.step = FilterStep::NoScan;
        if scan.sequence == 0 || scan.sequence == filter.last_scan_sequence {
            continue;
        }
        filter.last_scan_sequence = scan.sequence;
        let beams = scan.common_len();
        let scan_time = scan.times_s[..beams]
            .iter()
            .rev()
            .copied()
            .find(|t| t.is_finite());
        let Some(scan_time) = scan_time else {
            continue;
        };
        let scan_odometry = history
            .pose_at_clamped(scan_time)
            .map_or(odometry.0, |(pose, _)| pose);
        filter.scan_time_s = scan_time;
        filter.scan_odometry = scan_odometry;
        filter.beam_odometry.clear();
        for &t in &scan.times_s[..beams] {
            let pose = history
                .pose_at_clamped(t)
                .map_or(scan_odometry, |(pose, _)| pose);
            filter.beam_odometry.push(pose);
        }
        let l = &config.localization;
        match filter.last_odometry {
            None => {
                match filter.init {
                    FilterInit::AtStart => init_around(
                        &mut filter.particles,
                        &scan_odometry,
                        l.start_std_xy_m,
                        l.start_std_theta_rad,
                        l.tracking_particles,
                        &mut rng.0,
                    ),
                    FilterInit::Global => {
                        let free = FreeCells {
                            centres_m: &filter.free_cells,
                            cell_size_m: filter.free_cell_size_m,
                        };
                        init_global(&mut filter.particles, &free, l.global_particles, &mut rng.0);
                    }
                }
                filter.last_odometry = Some((scan_time, scan_odometry));
                if filter.init == FilterInit::AtStart {
                    // The start pose is known: the first estimate is the start itself.
                    if let Some(e) = estimate_pose(&mut filter.particles, &config.filter.estimate) {
                        filter.estimate = Some((e, scan_odometry));
                    }
                }
                filter.step = FilterStep::Updated;
            }
            Some((_, last)) => {
                if !moved_enough(&last, &scan_odometry, &config.filter.action) {
                    filter.step = FilterStep::ScanOnly;
                    continue;
                }
                if let Some(motion) = OdometryMotion::between(
                    &last,
                    &scan_odometry,
                    config.filter.action.in_place_translation_m,
                ) {
                    apply_action_model(
                        &mut filter.particles,
                        &motion,
                        &config.filter.action,
                        &mut rng.0,
                    );
                }
                filter.last_odometry = Some((scan_time, scan_odometry));
                filter.step = FilterStep::Updated;
            }
        }
    }
}

/// Sensor model: weigh the particles by the likelihood field of the robot's map, with every
/// beam referred to the scan's time through the odometry at its own time.
pub fn pf_sensor_system(
    config: Res<SlamConfig>,
    robot: Res<RobotConfig>,
    role: Res<ParticleFilterRole>,
    mut query: Query<(&LidarScan, &MapLikelihood, &mut ParticleFilter), With<Robot>>,
) {
    for (scan, likelihood, mut filter) in &mut query {
        let filter = &mut *filter;
        if filter.step != FilterStep::Updated {
            continue;
        }
        let Some(field) = &likelihood.field else {
            filter.scans_without_map += 1;
            continue;
        };
        deskew(scan, &robot, filter);
        field.prepare_scan(
            &mut filter.endpoints,
            &filter.deskewed_ranges_m,
            &filter.deskewed_angles_rad,
            &robot.lidar_mount,
        );
        let update = if config.localization.parallel_sensor_model {
            sensor_update_parallel(&mut filter.particles, field, &filter.endpoints)
        } else {
            sensor_update(&mut filter.particles, field, &filter.endpoints)
        };
        // Random injection is for a lost robot on a known map; SLAM's map follows the filter.
        if *role == ParticleFilterRole::KnownMap
            && let Some(mean) = update.mean_beam_likelihood
        {
            filter.recovery.observe(mean, &config.filter.resampling);
        }
        filter.updates += 1;
    }
}

/// Refer every beam of `scan` to the robot's pose at the scan's last beam: its endpoint seen
/// from the odometry pose at its own time, expressed as range and angle from the lidar at
/// the scan's time. No-return and bad beams are copied unchanged (the sensor model skips
/// them).
fn deskew(scan: &LidarScan, robot: &RobotConfig, filter: &mut ParticleFilter) {
    let n = scan.common_len();
    crate::algorithms::deskew::deskew_beams_into(
        &scan.ranges_m[..n],
        &scan.angles_rad[..n],
        &filter.beam_odometry,
        &filter.scan_odometry,
        &robot.lidar_mount,
        &mut filter.deskewed_ranges_m,
        &mut filter.deskewed_angles_rad,
    );
}

/// Resampling (low variance, KLD-adaptive count, augmented-MCL injection on a known map),
/// then the estimate, the clusters and the localization status.
#[allow(clippy::too_many_arguments)]
pub fn pf_resample_system(
    config: Res<SlamConfig>,
    robot: Res<RobotConfig>,
    clock: Res<Clock>,
    role: Res<ParticleFilterRole>,
    mut rng: ResMut<EstimatorRng>,
    mut query: Query<
        (
            &mut ParticleFilter,
            &mut LocalizationStatus,
            &MapLikelihood,
            Option<&mut SlamOdometryGate>,
        ),
        With<Robot>,
    >,
) {
    for (mut filter, mut status, likelihood, gate) in &mut query {
        let filter = &mut *filter;
        if filter.step != FilterStep::Updated || filter.updates == 0 {
            continue;
        }
        let free = FreeCells {
            centres_m: &filter.free_cells,
            cell_size_m: filter.free_cell_size_m,
        };
        let free = (*role == ParticleFilterRole::KnownMap && !filter.free_cells.is_empty())
            .then_some(&free);
        resample_if_needed(
            &mut filter.particles,
            &config.filter.resampling,
            &filter.recovery,
            free,
            &mut rng.0,
        );
        let l = &config.localization;
        let mut new_keyframe = false;
        if *role == ParticleFilterRole::KnownMap {
            let policy = keyframe_policy(&config);
            new_keyframe = filter.keyframes.offer(
                &filter.scan_odometry,
                &filter.deskewed_ranges_m,
                &filter.deskewed_angles_rad,
                &robot.lidar_mount,
                &policy,
            );
        }
        find_clusters(
            &mut filter.particles,
            &config.filter.estimate,
            l.max_candidates,
            &mut filter.clusters,
        );
        let mut estimate = estimate_pose(&mut filter.particles, &config.filter.estimate);
        if let (Some(e), Some(mut gate)) = (&mut estimate, gate) {
            gate_against_odometry(&mut gate.0, filter, e, &config);
        }
        if let Some(mut e) = estimate {
            status.std_xy_m = e.covariance[0][0].max(e.covariance[1][1]).max(0.0).sqrt();
            status.std_theta_rad = e.covariance[2][2].max(0.0).sqrt();
            status.cluster_weight = e.cluster_weight;
            status.runner_up_weight = filter.clusters.get(1).map_or(0.0, |c| c.weight);
            let tight = status.std_xy_m <= l.converged_std_xy_m
                && status.std_theta_rad <= l.converged_std_theta_rad;
            let heavy = e.cluster_weight >= l.min_best_weight;
            match *role {
                // SLAM's map follows the filter: there is no other place to be.
                ParticleFilterRole::Mapping => {
                    status.state = if tight && heavy {
                        LocalizationState::Locked
                    } else {
                        LocalizationState::Localizing
                    };
                }
                ParticleFilterRole::KnownMap => {
                    let rule = tight && heavy && status.runner_up_weight <= l.max_runner_up_weight;
                    let correction = update_known_map_state(
                        filter,
                        &mut status,
                        likelihood,
                        &config,
                        &e.pose,
                        rule,
                        new_keyframe,
                        clock.now_s,
                        &mut rng.0,
                    );
                    if let Some(c) = correction {
                        e.pose = c.apply_to(&e.pose);
                    }
                }
            }
            status.converged = status.state == LocalizationState::Locked;
            if status.converged && status.first_converged_s.is_none() {
                status.first_converged_s = Some(clock.now_s);
                tracing::info!(
                    "localization converged at t = {:.1} s: ({:+.3}, {:+.3}, {:+.3})",
                    clock.now_s,
                    e.pose.x_m,
                    e.pose.y_m,
                    e.pose.theta_rad
                );
            }
            filter.estimate = Some((e, filter.scan_odometry));
        }
        filter.rule_last_theta_rad = Some(filter.scan_odometry.theta_rad);
        status.particles = filter.particles.len();
    }
}

/// SLAM's odometry gate on this update's estimate `e`: when the estimate left odometry's
/// further than the action model's noise allows, the particles and `e` move back rigidly.
fn gate_against_odometry(
    gate: &mut OdometryGate,
    filter: &mut ParticleFilter,
    e: &mut crate::algorithms::particle_filter::PoseEstimate,
    config: &SlamConfig,
) {
    let action = &config.filter.action;
    let noise = gate
        .last_odometry()
        .and_then(|last| {
            OdometryMotion::between(&last, &filter.scan_odometry, action.in_place_translation_m)
        })
        .map_or(MotionNoise::default(), |motion| {
            MotionNoise::of(&motion, action)
        });
    if let Some(correction) = gate.update(
        &e.pose,
        &filter.scan_odometry,
        noise,
        &config.filter.odometry_gate,
    ) {
        shift_particles(&mut filter.particles, &correction);
        e.pose = correction.apply_to(&e.pose);
        tracing::trace!(
            "odometry gate: estimate moved back by ({:+.4}, {:+.4}) m, {:+.4} rad",
            correction.dx_m,
            correction.dy_m,
            correction.dtheta_rad
        );
    }
}

/// How long after a whole-map evidence check starts its verdict is applied, in scan time, s:
/// at the first filter update at least this much later, the Estimate stage waits for the
/// check if it is still running. The rule counts scans, not the clock, so a simulated run
/// gives the same results on any machine; on the robot it waits only for a check longer
/// than this (at the lidar's 5.5 Hz the verdict comes two scans, 0.36 s, after the start).
pub const EVIDENCE_VERDICT_DELAY_S: f64 = 0.2;

/// The localization state on a known map, one filter update: a lock is lost when the fit
/// drops; a lock is declared when the cluster rule (`rule`: best cluster tight and heavy,
/// runner-up light) has held for `confirm_scans` updates or a full turn and the evidence
/// check finds no other pose on the map that explains the recent scans nearly as well.
/// The whole-map check runs on a worker thread (tens to hundreds of milliseconds in a maze,
/// which the control loop must not lose); its verdict is applied
/// [`EVIDENCE_VERDICT_DELAY_S`] of scan time later, carried to that scan by odometry, and
/// only while the filter still holds the hypothesis it was started with. No second one
/// starts meanwhile.
/// While the candidates of an exhaustive check are tracked (ambiguous), each new keyframe
/// (`new_keyframe`) is checked against them, whatever the cluster rule says: the filter
/// spreads its particles over the candidates then, and the rule would wait for resampling
/// to pick one by luck. When the one pose that explains the scans is the filter's own
/// hypothesis a few centimetres off (along a featureless corridor, the filter's likelihood
/// barely tells), the lock is taken there: the particles are shifted onto it, and the shift
/// is returned for the estimate.
#[allow(clippy::too_many_arguments)]
fn update_known_map_state(
    filter: &mut ParticleFilter,
    status: &mut LocalizationStatus,
    likelihood: &MapLikelihood,
    config: &SlamConfig,
    best: &Pose2,
    rule: bool,
    new_keyframe: bool,
    now_s: f64,
    rng: &mut impl rand::Rng,
) -> Option<GateCorrection> {
    let l = &config.localization;
    // Joined whatever the state, so that the matcher (its caches) comes back.
    let finished = take_due_check(filter, status);
    let fit_dropped = filter.recovery.injection_probability() > l.lost_injection_probability;
    if status.state == LocalizationState::Locked {
        if fit_dropped {
            status.state = LocalizationState::Lost;
            filter.rule_held_updates = 0;
            filter.rule_held_rotation_rad = 0.0;
            // The odometry that placed the old keyframes may not hold across what happened
            // (a kidnap): match only scans from now on, and search the whole map again.
            filter.keyframes.clear();
            filter.evidence_complete = false;
            discard_pending_check(filter);
            tracing::warn!(
                "localization lost at t = {now_s:.1} s: the scans fit worse than they used to \
                 (injection probability {:.2}); not driving on the old pose",
                filter.recovery.injection_probability()
            );
        }
        return None;
    }
    if rule && !fit_dropped {
        filter.rule_held_updates += 1;
        if let Some(last) = filter.rule_last_theta_rad {
            filter.rule_held_rotation_rad +=
                crate::geometry::wrap_angle(filter.scan_odometry.theta_rad - last).abs();
        }
    } else {
        filter.rule_held_updates = 0;
        filter.rule_held_rotation_rad = 0.0;
    }
    tracing::trace!(
        "t = {now_s:.1} s: {:?}, rule {rule} (held {} updates, {:.2} rad), fit dropped \
         {fit_dropped}, clusters {:?}",
        status.state,
        filter.rule_held_updates,
        filter.rule_held_rotation_rad,
        filter
            .clusters
            .iter()
            .map(|c| (c.pose, c.weight))
            .collect::<Vec<_>>()
    );
    let held = filter.rule_held_updates >= l.confirm_scans
        || filter.rule_held_rotation_rad >= std::f64::consts::TAU;
    let start_whole_map = held && filter.pending_check.is_none() && finished.is_none();
    if let Some(finished) = finished {
        // The whole-map verdict, then (it could not rule the others out) the tracked
        // candidates on this scan's keyframes, as when the check ran inline.
        let moved = finished.scan_odometry.between(&filter.scan_odometry);
        let mut verdict = carry_verdict(
            finished.verdict,
            &finished.best,
            &moved,
            best,
            &l.global_match,
        );
        let mut took = finished.took_s;
        let tracked = verdict == Evidence::Inconclusive && filter.evidence_complete;
        if tracked {
            let (evidence, seconds) = check_tracked_evidence(filter, likelihood, config, best);
            verdict = evidence;
            took += seconds;
        }
        return apply_evidence(
            filter,
            status,
            config,
            best,
            Verdict {
                evidence: verdict,
                tracked,
                took_s: took,
                keyframes: finished.keyframes,
            },
            now_s,
            rng,
        );
    }
    if start_whole_map {
        filter.rule_held_updates = 0;
        filter.rule_held_rotation_rad = 0.0;
        // No distance grid: nothing to check against (as before the check was moved off).
        if !start_evidence_check(filter, likelihood, config, best) {
            return apply_evidence(
                filter,
                status,
                config,
                best,
                Verdict {
                    evidence: Evidence::Unique,
                    tracked: false,
                    took_s: 0.0,
                    keyframes: filter.keyframes.len(),
                },
                now_s,
                rng,
            );
        }
        update_candidates(filter, status, config);
        return None;
    }
    let track =
        new_keyframe && filter.evidence_complete && status.state == LocalizationState::Ambiguous;
    if track {
        let (verdict, took) = check_tracked_evidence(filter, likelihood, config, best);
        status.evidence_checks += 1;
        status.evidence_check_total_s += took;
        status.evidence_check_max_s = status.evidence_check_max_s.max(took);
        filter.rule_held_updates = 0;
        filter.rule_held_rotation_rad = 0.0;
        return apply_evidence(
            filter,
            status,
            config,
            best,
            Verdict {
                evidence: verdict,
                tracked: true,
                took_s: took,
                keyframes: filter.keyframes.len(),
            },
            now_s,
            rng,
        );
    }
    update_candidates(filter, status, config);
    None
}

/// An evidence check's verdict on this scan, with how it was reached.
struct Verdict {
    /// Poses in this scan's frame.
    evidence: Evidence,
    /// The tracked check decided (over the candidates of an earlier exhaustive check).
    tracked: bool,
    /// The check's time, s.
    took_s: f64,
    /// Keyframes matched.
    keyframes: usize,
}

/// Act on an evidence check's verdict: lock (on the filter's pose, or on the one pose that
/// explains the scans when it is the filter's a few centimetres off), or track the
/// hypotheses the filter lacks. Returns the shift of the particles, if any.
fn apply_evidence(
    filter: &mut ParticleFilter,
    status: &mut LocalizationStatus,
    config: &SlamConfig,
    best: &Pose2,
    verdict: Verdict,
    now_s: f64,
    rng: &mut impl rand::Rng,
) -> Option<GateCorrection> {
    let l = &config.localization;
    let Verdict {
        evidence: mut verdict,
        tracked,
        took_s: took,
        keyframes,
    } = verdict;
    tracing::debug!(
        "evidence check{} at t = {now_s:.1} s on {keyframes} keyframes ({:.1} ms): \
         {verdict:?}; near-best {:?}",
        if tracked { " (tracked candidates)" } else { "" },
        took * 1e3,
        filter
            .matches
            .iter()
            .map(|m| (m.pose, m.inlier_fraction))
            .collect::<Vec<_>>()
    );
    // The filter's own hypothesis, polished: the same lock, on the better pose.
    let mut correction = None;
    if let Evidence::Elsewhere(poses) = &verdict
        && let [p] = poses.as_slice()
        && !distinct_poses(p, best, &l.global_match)
    {
        let c = GateCorrection {
            pivot_x_m: best.x_m,
            pivot_y_m: best.y_m,
            dx_m: p.x_m - best.x_m,
            dy_m: p.y_m - best.y_m,
            dtheta_rad: crate::geometry::wrap_angle(p.theta_rad - best.theta_rad),
        };
        tracing::debug!(
            "evidence check at t = {now_s:.1} s: the filter's pose, moved by ({:+.3}, \
             {:+.3}) m and {:+.3} rad, explains the scans and no other pose does",
            c.dx_m,
            c.dy_m,
            c.dtheta_rad
        );
        shift_particles(&mut filter.particles, &c);
        correction = Some(c);
        verdict = Evidence::Unique;
    }
    match verdict {
        Evidence::Unique => {
            if status.state == LocalizationState::Lost || status.first_converged_s.is_some() {
                tracing::info!(
                    "localization locked again at t = {now_s:.1} s: ({:+.3}, {:+.3}, {:+.3})",
                    best.x_m,
                    best.y_m,
                    best.theta_rad
                );
            }
            if tracked {
                // The other candidates are ruled out: so are the particles there.
                keep_only_near(&mut filter.particles, best, &l.global_match);
            }
            status.state = LocalizationState::Locked;
            status.candidates.clear();
            filter.evidence_complete = false;
            // A check started before this lock judged other scans.
            discard_pending_check(filter);
            return correction;
        }
        Evidence::Elsewhere(poses) | Evidence::Several(poses) => {
            // Track every hypothesis the filter had lost, so that the scans to come
            // decide between them.
            let missing: Vec<Pose2> = poses
                .iter()
                .filter(|p| {
                    !filter
                        .clusters
                        .iter()
                        .any(|c| c.weight >= 0.01 && !distinct_poses(&c.pose, p, &l.global_match))
                })
                .copied()
                .collect();
            let share = l.reseed_share * missing.len() as f64 / poses.len().max(1) as f64;
            reseed_around(
                &mut filter.particles,
                &missing,
                share,
                l.reseed_std_xy_m,
                l.reseed_std_theta_rad,
                rng,
            );
            // A set that lists every pose explaining the scans: later checks may track it.
            filter.evidence_complete = tracked || poses.len() < l.max_candidates;
            if filter.evidence_complete || poses.len() >= 2 {
                filter.evidence_poses = poses.clone();
                filter.evidence_odometry = filter.scan_odometry;
            }
            if poses.len() >= 2 {
                let was = status.state;
                status.state = LocalizationState::Ambiguous;
                if was != LocalizationState::Ambiguous {
                    tracing::warn!(
                        "localization ambiguous at t = {now_s:.1} s: {} poses explain the \
                         last {keyframes} scans alike (check {:.1} ms); driving to tell them \
                         apart",
                        poses.len(),
                        took * 1e3
                    );
                }
            }
        }
        Evidence::Inconclusive => {}
    }
    update_candidates(filter, status, config);
    None
}

/// While ambiguous: the candidates carried forward by odometry, each with the filter's
/// weight near it, into the status.
fn update_candidates(
    filter: &ParticleFilter,
    status: &mut LocalizationStatus,
    config: &SlamConfig,
) {
    if status.state != LocalizationState::Ambiguous {
        return;
    }
    let params = &config.localization.global_match;
    let moved = filter.evidence_odometry.between(&filter.scan_odometry);
    status.candidates.clear();
    for p in &filter.evidence_poses {
        let pose = p.compose(&moved);
        let (weight, particles) = filter
            .clusters
            .iter()
            .filter(|c| !distinct_poses(&c.pose, &pose, params))
            .fold((0.0, 0), |(w, n), c| (w + c.weight, n + c.particles));
        status.candidates.push(Candidate {
            pose,
            weight,
            particles,
        });
    }
    status
        .candidates
        .sort_by(|a, b| b.weight.total_cmp(&a.weight));
}

/// A whole-map verdict reached at an earlier scan, carried to this one: its poses moved by
/// `moved` (the odometry from the check's scan to this one). `Unique` says the filter's pose
/// of then (`started_best`) is the only one that explains the scans: it holds only while the
/// filter's best now (`best`) is still that pose carried forward; otherwise the filter has
/// moved to another hypothesis meanwhile and the verdict says nothing of it (inconclusive).
fn carry_verdict(
    verdict: Evidence,
    started_best: &Pose2,
    moved: &Pose2,
    best: &Pose2,
    params: &GlobalMatchParams,
) -> Evidence {
    let carry = |poses: Vec<Pose2>| poses.iter().map(|p| p.compose(moved)).collect();
    match verdict {
        Evidence::Unique if distinct_poses(&started_best.compose(moved), best, params) => {
            Evidence::Inconclusive
        }
        Evidence::Elsewhere(poses) => Evidence::Elsewhere(carry(poses)),
        Evidence::Several(poses) => Evidence::Several(carry(poses)),
        other => other,
    }
}

/// A whole-map check whose verdict is due (the first filter update
/// [`EVIDENCE_VERDICT_DELAY_S`] of scan time after it started), joined, with what it was
/// started from.
struct FinishedCheck {
    verdict: Evidence,
    took_s: f64,
    scan_odometry: Pose2,
    best: Pose2,
    keyframes: usize,
}

/// Join the pending whole-map check when its verdict is due (waiting for the worker if it
/// is still searching: that wait is the control loop's loss, recorded in the status), take
/// the matcher back, and return the verdict unless the check was discarded.
fn take_due_check(
    filter: &mut ParticleFilter,
    status: &mut LocalizationStatus,
) -> Option<FinishedCheck> {
    let started_s = filter.pending_check.as_ref()?.started_scan_time_s;
    let elapsed_s = filter.scan_time_s - started_s;
    if elapsed_s < EVIDENCE_VERDICT_DELAY_S {
        return None;
    }
    let pending = filter.pending_check.take()?;
    let waiting = std::time::Instant::now();
    let outcome = match pending.work {
        EvidenceWork::Done(outcome) => *outcome,
        EvidenceWork::Worker(worker) => worker.join().unwrap_or_else(|_| {
            tracing::error!("the evidence check's worker thread panicked: no verdict");
            EvidenceCheckOutcome {
                verdict: Evidence::Inconclusive,
                matches: Vec::new(),
                matcher: GlobalMatcher::default(),
                took_s: 0.0,
            }
        }),
    };
    let waited = waiting.elapsed().as_secs_f64();
    status.evidence_wait_total_s += waited;
    status.evidence_wait_max_s = status.evidence_wait_max_s.max(waited);
    status.evidence_wait_realtime_max_s = status
        .evidence_wait_realtime_max_s
        .max(outcome.took_s - elapsed_s);
    status.evidence_checks += 1;
    status.evidence_check_total_s += outcome.took_s;
    status.evidence_check_max_s = status.evidence_check_max_s.max(outcome.took_s);
    filter.matcher = outcome.matcher;
    filter.matches = outcome.matches;
    (!pending.discarded).then_some(FinishedCheck {
        verdict: outcome.verdict,
        took_s: outcome.took_s,
        scan_odometry: pending.scan_odometry,
        best: pending.best,
        keyframes: pending.keyframes,
    })
}

/// The pending whole-map check, if any, judged a situation that is gone (a lock, a restart,
/// a loss): its verdict will be dropped.
fn discard_pending_check(filter: &mut ParticleFilter) {
    if let Some(pending) = &mut filter.pending_check {
        pending.discarded = true;
    }
}

/// Start the whole-map evidence check on the filter's keyframes (see
/// `particle_filter::evidence_check`) on a worker thread, with the matcher moved into it.
/// Returns false when the map has no distance grid (nothing to check against).
fn start_evidence_check(
    filter: &mut ParticleFilter,
    likelihood: &MapLikelihood,
    config: &SlamConfig,
    best: &Pose2,
) -> bool {
    let Some(map) = evidence_map_snapshot(filter, likelihood) else {
        return false;
    };
    gather_views(filter);
    let views = filter.views.clone();
    let params = config.localization.global_match;
    let max_candidates = config.localization.max_candidates;
    let job = |matcher, matches| WholeMapJob {
        map: map.clone(),
        views: views.clone(),
        best: *best,
        params,
        max_candidates,
        matcher,
        matches,
    };
    let on_worker = job(
        std::mem::take(&mut filter.matcher),
        std::mem::take(&mut filter.matches),
    );
    let work = match std::thread::Builder::new()
        .name("evidence-check".into())
        .spawn(move || on_worker.run())
    {
        Ok(worker) => EvidenceWork::Worker(worker),
        Err(e) => {
            // The loop loses the check's time, but the verdict is held back all the same, so
            // the run stays what its seed makes it (the matcher's caches change no result).
            tracing::warn!("evidence check: no worker thread ({e}); checking inline");
            EvidenceWork::Done(Box::new(job(GlobalMatcher::default(), Vec::new()).run()))
        }
    };
    filter.pending_check = Some(PendingEvidenceCheck {
        work,
        started_scan_time_s: filter.scan_time_s,
        scan_odometry: filter.scan_odometry,
        best: *best,
        keyframes: filter.keyframes.len(),
        discarded: false,
    });
    true
}

/// A whole-map check with everything it needs, owned: it runs on a worker thread.
struct WholeMapJob {
    map: Arc<EvidenceMapSnapshot>,
    views: EvidenceViews,
    best: Pose2,
    params: GlobalMatchParams,
    max_candidates: usize,
    matcher: GlobalMatcher,
    matches: Vec<PoseMatch>,
}

impl WholeMapJob {
    fn run(mut self) -> EvidenceCheckOutcome {
        let started = std::time::Instant::now();
        let (distances, free_space) = evidence_maps(
            &self.map.distances,
            self.map.obstacles.as_ref(),
            &self.params,
            &self.views,
        );
        let verdict = evidence_check(
            &mut self.matcher,
            &distances,
            &self.map.free_cells,
            &self.views.points,
            free_space.as_ref(),
            &self.best,
            &self.params,
            self.max_candidates,
            &mut self.matches,
        );
        EvidenceCheckOutcome {
            verdict,
            matches: self.matches,
            matcher: self.matcher,
            took_s: started.elapsed().as_secs_f64(),
        }
    }
}

/// The whole-map check's inputs from `likelihood`'s map, copied once per map revision (MCL's
/// map never changes: once a run) and shared by the checks; None without a distance grid.
fn evidence_map_snapshot(
    filter: &mut ParticleFilter,
    likelihood: &MapLikelihood,
) -> Option<Arc<EvidenceMapSnapshot>> {
    let distances = likelihood.distances.as_ref()?;
    if let Some(snapshot) = &filter.evidence_map
        && snapshot.revision == likelihood.revision
    {
        return Some(snapshot.clone());
    }
    let started = std::time::Instant::now();
    let snapshot = Arc::new(EvidenceMapSnapshot {
        revision: likelihood.revision,
        distances: distances.clone(),
        obstacles: likelihood
            .obstacles
            .as_ref()
            .filter(|o| o.geometry() == distances.geometry())
            .cloned(),
        free_cells: filter.free_cells.clone(),
    });
    tracing::debug!(
        "evidence check: map revision {} copied for the worker ({} x {} cells, {} free \
         cells) in {:.2} ms",
        snapshot.revision,
        distances.geometry().width,
        distances.geometry().height,
        snapshot.free_cells.len(),
        started.elapsed().as_secs_f64() * 1e3
    );
    filter.evidence_map = Some(snapshot.clone());
    Some(snapshot)
}

/// The keyframes' beams relative to the current scan's pose into the filter's `views`.
fn gather_views(filter: &mut ParticleFilter) {
    let v = &mut filter.views;
    filter
        .keyframes
        .beams_relative_to(&filter.scan_odometry, &mut v.points, &mut v.origins);
    filter
        .keyframes
        .views_relative_to(&filter.scan_odometry, &mut v.keyframes);
}

/// The distance grid and (with `global_match.free_space`) the beams' free space on the
/// obstacle mask the distances were computed from, for `views`.
fn evidence_maps<'a>(
    distances: &'a Grid<f32>,
    obstacles: Option<&'a Grid<bool>>,
    params: &GlobalMatchParams,
    views: &'a EvidenceViews,
) -> (DistanceMap<'a>, Option<FreeSpace<'a>>) {
    let map = DistanceMap {
        distances_m: &distances.cells,
        geometry: distances.geometry(),
    };
    let free_space = obstacles
        .filter(|o| params.free_space && o.geometry() == distances.geometry())
        .map(|o| FreeSpace {
            origins: &views.origins,
            obstacles: &o.cells,
            view_sizes: &views.keyframes.sizes,
            clear_ends: &views.keyframes.clear_ends,
            clear_origins: &views.keyframes.clear_origins,
            clear_sizes: &views.keyframes.clear_sizes,
        });
    (map, free_space)
}

/// The last ambiguous check's candidates carried forward by odometry to this scan.
fn carried_evidence_poses(filter: &ParticleFilter) -> Vec<Pose2> {
    let moved = filter.evidence_odometry.between(&filter.scan_odometry);
    filter
        .evidence_poses
        .iter()
        .map(|p| p.compose(&moved))
        .collect()
}

/// The evidence check over the last ambiguous check's candidates carried to this scan (the
/// complete candidate set of an earlier check; see `particle_filter::tracked_evidence_check`),
/// inline: it matches only the candidates (about a millisecond). Returns the verdict and the
/// time it took, s.
fn check_tracked_evidence(
    filter: &mut ParticleFilter,
    likelihood: &MapLikelihood,
    config: &SlamConfig,
    best: &Pose2,
) -> (Evidence, f64) {
    let started = std::time::Instant::now();
    let verdict = tracked_verdict(filter, likelihood, config, best);
    (verdict, started.elapsed().as_secs_f64())
}

fn tracked_verdict(
    filter: &mut ParticleFilter,
    likelihood: &MapLikelihood,
    config: &SlamConfig,
    best: &Pose2,
) -> Evidence {
    let candidates = carried_evidence_poses(filter);
    gather_views(filter);
    let Some(distances) = likelihood.distances.as_ref() else {
        return Evidence::Inconclusive;
    };
    let params = &config.localization.global_match;
    let (map, free_space) = evidence_maps(
        distances,
        likelihood.obstacles.as_ref(),
        params,
        &filter.views,
    );
    tracked_evidence_check(
        &mut filter.tracked_matcher,
        &map,
        &filter.views.points,
        free_space.as_ref(),
        best,
        &candidates,
        params,
        &mut filter.matches,
    )
}

/// Re-initialises the filter around `pose` (map frame; e.g. an operator's initial pose):
/// `count` particles with the given spreads, the lock to be earned again by the cluster rule
/// and the evidence check (a global filter) or at once (a filter that need not localize).
/// The pose refers to the odometry of the last scan.
pub fn reinitialise_around(
    filter: &mut ParticleFilter,
    status: &mut LocalizationStatus,
    pose: &Pose2,
    std_xy_m: f64,
    std_theta_rad: f64,
    count: usize,
    rng: &mut impl rand::Rng,
) {
    init_around(
        &mut filter.particles,
        pose,
        std_xy_m,
        std_theta_rad,
        count,
        rng,
    );
    filter.recovery = Default::default();
    filter.keyframes.clear();
    filter.evidence_complete = false;
    discard_pending_check(filter);
    filter.rule_held_updates = 0;
    filter.rule_held_rotation_rad = 0.0;
    filter.clusters.clear();
    status.candidates.clear();
    status.state = if status.required {
        LocalizationState::Localizing
    } else {
        LocalizationState::Locked
    };
    status.converged = status.state == LocalizationState::Locked;
    filter.estimate = Some((
        crate::algorithms::particle_filter::PoseEstimate {
            pose: *pose,
            covariance: [
                [std_xy_m * std_xy_m, 0.0, 0.0],
                [0.0, std_xy_m * std_xy_m, 0.0],
                [0.0, 0.0, std_theta_rad * std_theta_rad],
            ],
            cluster_weight: 1.0,
            cluster_particles: filter.particles.len(),
        },
        filter.scan_odometry,
    ));
}

/// Publish the filter's estimate carried forward by the odometry since its scan (the filter
/// runs at the lidar's rate, the controllers at the control rate).
pub fn pf_publish_system(
    mut query: Query<(&OdometryPose, &ParticleFilter, &mut EstimatedPose), With<Robot>>,
) {
    for (odometry, filter, mut estimate) in &mut query {
        if let Some(pose) = filter.map_pose_of(&odometry.0) {
            estimate.0 = pose;
        }
    }
}

/// The components a particle-filter estimator needs on the robot: the map (`known` for MCL,
/// an empty one of `geometry` for SLAM), its likelihood field and the filter.
pub fn localization_components(
    config: &SlamConfig,
    known: Option<OccupancyGrid>,
    empty_geometry: crate::map::GridGeometry,
    init: FilterInit,
) -> (RobotMap, MapLikelihood, ParticleFilter, LocalizationStatus) {
    // A known map was built elsewhere (another run, another mapper): its walls are not where
    // this lidar's own mapper puts them to the range noise, so its field is wider.
    let mut params = config.filter.sensor;
    if known.is_some() {
        params.sigma_hit_m = config.localization.known_map_sigma_hit_m;
    }
    let grid = known.unwrap_or_else(|| Grid::filled(empty_geometry, 0));
    let map = RobotMap { grid, revision: 1 };
    let mut likelihood = MapLikelihood::default();
    refresh_likelihood(&mut likelihood, &map, config, &params);
    let mut filter = ParticleFilter::new(init);
    filter.free_cells = free_cell_centres(&map.grid);
    filter.free_cell_size_m = map.grid.geometry().resolution_m as f32;
    // A filter started at the start pose knows where it is; a global one does not yet.
    let state = match init {
        FilterInit::AtStart => LocalizationState::Locked,
        FilterInit::Global => LocalizationState::Localizing,
    };
    let status = LocalizationStatus {
        required: init == FilterInit::Global,
        state,
        converged: state == LocalizationState::Locked,
        ..LocalizationStatus::default()
    };
    (map, likelihood, filter, status)
}

/// Start the filter again around `pose` (map frame; an operator's initial pose estimate),
/// where the robot is now (odometry pose `odometry` at `now_s`): `tracking_particles` drawn
/// from the Gaussian of an `--init pose` start, the augmented-MCL averages forgotten, the
/// estimate at once the new pose. The status turns unconverged and required, so that the
/// mission holds (turning in place) until the filter has locked again.
pub fn restart_filter_around(
    filter: &mut ParticleFilter,
    status: &mut LocalizationStatus,
    pose: &Pose2,
    odometry: &Pose2,
    now_s: f64,
    config: &SlamConfig,
    rng: &mut impl rand::Rng,
) {
    let l = &config.localization;
    filter.last_odometry = Some((now_s, *odometry));
    filter.scan_odometry = *odometry;
    // The operator's pose is a hint, not a lock: the filter must lock again by the same rule
    // (clusters, then the evidence check) before the mission drives on it.
    status.required = true;
    reinitialise_around(
        filter,
        status,
        pose,
        l.start_std_xy_m,
        l.start_std_theta_rad,
        l.tracking_particles,
        rng,
    );
    filter.estimate =
        estimate_pose(&mut filter.particles, &config.filter.estimate).map(|e| (e, *odometry));
    status.particles = filter.particles.len();
}

#[cfg(test)]
mod tests {
    use super::*;

    fn near(a: &Pose2, b: &Pose2) -> bool {
        (a.x_m - b.x_m).abs() < 1e-9
            && (a.y_m - b.y_m).abs() < 1e-9
            && crate::geometry::wrap_angle(a.theta_rad - b.theta_rad).abs() < 1e-9
    }

    #[test]
    fn a_unique_verdict_holds_only_while_the_filter_keeps_the_pose_it_was_started_with() {
        let params = GlobalMatchParams::default();
        let started = Pose2::new(1.0, 2.0, 0.5);
        // Since the check's scan the robot drove 0.1 m and turned 0.4 rad.
        let moved = Pose2::new(0.1, 0.0, 0.4);
        let carried = started.compose(&moved);
        let unique =
            |best: &Pose2| carry_verdict(Evidence::Unique, &started, &moved, best, &params);
        assert_eq!(unique(&carried), Evidence::Unique);
        let nudged = Pose2::new(carried.x_m + 0.05, carried.y_m, carried.theta_rad - 0.05);
        assert_eq!(
            unique(&nudged),
            Evidence::Unique,
            "the same hypothesis, refined"
        );
        // Not carried forward: the pose of then is 0.4 rad off the robot's now.
        assert_eq!(unique(&started), Evidence::Inconclusive);
        // The filter jumped to a twin 2 m away meanwhile: the check said nothing of it.
        let twin = Pose2::new(carried.x_m + 2.0, carried.y_m, carried.theta_rad);
        assert_eq!(unique(&twin), Evidence::Inconclusive);
    }

    #[test]
    fn a_verdicts_poses_are_carried_by_the_odometry_since_its_scan() {
        let params = GlobalMatchParams::default();
        let moved = Pose2::new(0.2, 0.0, 0.3);
        let poses = vec![
            Pose2::new(1.0, 2.0, 0.0),
            Pose2::new(-1.0, 0.0, std::f64::consts::PI),
        ];
        // Forward 0.2 m along each pose's own heading, then the turn.
        let expected = [
            Pose2::new(1.2, 2.0, 0.3),
            Pose2::new(-1.2, 0.0, std::f64::consts::PI + 0.3),
        ];
        let best = Pose2::new(5.0, 5.0, 0.0);
        for verdict in [
            Evidence::Several(poses.clone()),
            Evidence::Elsewhere(poses.clone()),
        ] {
            let carried = match carry_verdict(verdict, &poses[0], &moved, &best, &params) {
                Evidence::Several(c) | Evidence::Elsewhere(c) => c,
                other => panic!("{other:?}"),
            };
            assert_eq!(carried.len(), 2);
            for (c, e) in carried.iter().zip(&expected) {
                assert!(near(c, e), "{c:?} != {e:?}");
            }
        }
        assert_eq!(
            carry_verdict(Evidence::Inconclusive, &poses[0], &moved, &best, &params),
            Evidence::Inconclusive
        );
    }
}
