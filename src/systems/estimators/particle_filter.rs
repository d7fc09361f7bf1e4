//! The particle filter of the `slam` and `mcl` estimators: action model, sensor model,
//! resampling and publishing, four chained systems over one `ParticleFilter` component,
//! publishing `EstimatedPose`. The algorithms are plain functions in
//! `crate::algorithms::{particle_filter, distance_transform}`.

use super::{EstimateSteps, EstimatorSetup};
use crate::algorithms::particle_filter::{
    Candidate, DistanceMap, Evidence, FreeCells, FreeSpace, GateCorrection, KeyframePolicy,
    KeyframeViews, LikelihoodField, MotionNoise, OdometryGate, OdometryMotion, SensorModelParams,
    apply_action_model, distinct_poses, estimate_pose, evidence_check, find_clusters, init_around,
    init_global, keep_only_near, moved_enough, resample_if_needed, reseed_around, sensor_update,
    sensor_update_parallel, shift_particles, tracked_evidence_check, use_depth_inside_obstacles,
};
use crate::components::*;
use crate::config::{RobotConfig, SlamConfig};
use crate::geometry::Pose2;
use crate::map::{Grid, OccupancyGrid};
use crate::resources::{Clock, EstimatorRng};
use bevy_ecs::prelude::*;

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
    world.entity_mut(setup.robot).insert(parts);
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
    let n = scan.common_len().min(filter.beam_odometry.len());
    let (mx, my) = (robot.lidar_mount.x_m, robot.lidar_mount.y_m);
    filter.deskewed_ranges_m.clear();
    filter.deskewed_angles_rad.clear();
    for i in 0..n {
        let (r, a) = (scan.ranges_m[i], scan.angles_rad[i]);
        if !(r.is_finite() && r > 0.0 && a.is_finite()) {
            filter.deskewed_ranges_m.push(r);
            filter.deskewed_angles_rad.push(a);
            continue;
        }
        let relative = filter.scan_odometry.between(&filter.beam_odometry[i]);
        let (s, c) = f64::from(a).sin_cos();
        let (ex, ey) = (mx + f64::from(r) * c, my + f64::from(r) * s);
        let (qx, qy) = relative.transform_point(ex, ey);
        let (dx, dy) = (qx - mx, qy - my);
        filter.deskewed_ranges_m.push(dx.hypot(dy) as f32);
        filter.deskewed_angles_rad.push(dy.atan2(dx) as f32);
    }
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

/// The localization state on a known map, one filter update: a lock is lost when the fit
/// drops; a lock is declared when the cluster rule (`rule`: best cluster tight and heavy,
/// runner-up light) has held for `confirm_scans` updates or a full turn and the evidence
/// check finds no other pose on the map that explains the recent scans nearly as well.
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
    let track = !held
        && new_keyframe
        && filter.evidence_complete
        && status.state == LocalizationState::Ambiguous;
    if held || track {
        let started = std::time::Instant::now();
        let mut verdict = if held {
            check_evidence(filter, likelihood, config, best)
        } else {
            Evidence::Inconclusive
        };
        let tracked = verdict == Evidence::Inconclusive && filter.evidence_complete;
        if tracked {
            verdict = check_tracked_evidence(filter, likelihood, config, best);
        }
        let took = started.elapsed().as_secs_f64();
        status.evidence_checks += 1;
        status.evidence_check_total_s += took;
        status.evidence_check_max_s = status.evidence_check_max_s.max(took);
        tracing::debug!(
            "evidence check{} at t = {now_s:.1} s on {} keyframes ({:.1} ms): {verdict:?}; \
             near-best {:?}",
            if tracked { " (tracked candidates)" } else { "" },
            filter.keyframes.len(),
            took * 1e3,
            filter
                .matches
                .iter()
                .map(|m| (m.pose, m.inlier_fraction))
                .collect::<Vec<_>>()
        );
        filter.rule_held_updates = 0;
        filter.rule_held_rotation_rad = 0.0;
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
                return correction;
            }
            Evidence::Elsewhere(poses) | Evidence::Several(poses) => {
                // Track every hypothesis the filter had lost, so that the scans to come
                // decide between them.
                let missing: Vec<Pose2> = poses
                    .iter()
                    .filter(|p| {
                        !filter.clusters.iter().any(|c| {
                            c.weight >= 0.01 && !distinct_poses(&c.pose, p, &l.global_match)
                        })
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
                             last {} scans alike (check {:.1} ms); driving to tell them apart",
                            poses.len(),
                            filter.keyframes.len(),
                            took * 1e3
                        );
                    }
                }
            }
            Evidence::Inconclusive => {}
        }
    }
    if status.state == LocalizationState::Ambiguous {
        // The candidates carried forward by odometry, each with the filter's weight near it.
        let moved = filter.evidence_odometry.between(&filter.scan_odometry);
        status.candidates.clear();
        for p in &filter.evidence_poses {
            let pose = p.compose(&moved);
            let (weight, particles) = filter
                .clusters
                .iter()
                .filter(|c| !distinct_poses(&c.pose, &pose, &l.global_match))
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
    None
}

/// The keyframes' beams relative to the current scan's pose into the filter's buffers: the
/// points and their origins, and per view their counts and clear beams.
fn gather_views(filter: &mut ParticleFilter) {
    filter.keyframes.beams_relative_to(
        &filter.scan_odometry,
        &mut filter.match_points,
        &mut filter.match_origins,
    );
    filter
        .keyframes
        .views_relative_to(&filter.scan_odometry, &mut filter.match_views);
}

/// The distance grid and (with `global_match.free_space`) the beams' free space on the
/// obstacle mask the distances were computed from, for the views [`gather_views`] put in the
/// filter's buffers.
fn evidence_maps<'a>(
    likelihood: &'a MapLikelihood,
    config: &SlamConfig,
    origins: &'a [[f32; 2]],
    views: &'a KeyframeViews,
) -> Option<(DistanceMap<'a>, Option<FreeSpace<'a>>)> {
    let distances = likelihood.distances.as_ref()?;
    let map = DistanceMap {
        distances_m: &distances.cells,
        geometry: distances.geometry(),
    };
    let free_space = likelihood
        .obstacles
        .as_ref()
        .filter(|o| {
            config.localization.global_match.free_space && o.geometry() == distances.geometry()
        })
        .map(|o| FreeSpace {
            origins,
            obstacles: &o.cells,
            view_sizes: &views.sizes,
            clear_ends: &views.clear_ends,
            clear_origins: &views.clear_origins,
            clear_sizes: &views.clear_sizes,
        });
    Some((map, free_space))
}

/// The evidence check on the filter's keyframes (see `particle_filter::evidence_check`).
fn check_evidence(
    filter: &mut ParticleFilter,
    likelihood: &MapLikelihood,
    config: &SlamConfig,
    best: &Pose2,
) -> Evidence {
    let l = &config.localization;
    gather_views(filter);
    let Some((map, free_space)) = evidence_maps(
        likelihood,
        config,
        &filter.match_origins,
        &filter.match_views,
    ) else {
        return Evidence::Unique;
    };
    evidence_check(
        &mut filter.matcher,
        &map,
        &filter.free_cells,
        &filter.match_points,
        free_space.as_ref(),
        best,
        &l.global_match,
        l.max_candidates,
        &mut filter.matches,
    )
}

/// The evidence check over the complete candidate set of an earlier check, carried forward
/// by odometry (see `particle_filter::tracked_evidence_check`).
fn check_tracked_evidence(
    filter: &mut ParticleFilter,
    likelihood: &MapLikelihood,
    config: &SlamConfig,
    best: &Pose2,
) -> Evidence {
    gather_views(filter);
    let moved = filter.evidence_odometry.between(&filter.scan_odometry);
    let candidates: Vec<Pose2> = filter
        .evidence_poses
        .iter()
        .map(|p| p.compose(&moved))
        .collect();
    let Some((map, free_space)) = evidence_maps(
        likelihood,
        config,
        &filter.match_origins,
        &filter.match_views,
    ) else {
        return Evidence::Inconclusive;
    };
    tracked_evidence_check(
        &mut filter.matcher,
        &map,
        &filter.match_points,
        free_space.as_ref(),
        best,
        &candidates,
        &config.localization.global_match,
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
