//! Speed of the particle filter's stages on a shared world, with a 360-beam scan cast from
//! a free pose; also the structure-of-arrays layout of `ParticleSet` against an array of
//! structs for the sensor model and resampling.

use botlab::algorithms::particle_filter::{
    ActionModelParams, LikelihoodField, OdometryMotion, ParticleSet, RecoveryAverages,
    ResamplingParams, ScanEndpoints, SensorModelParams, apply_action_model, init_around,
    resample_if_needed, sensor_update, sensor_update_parallel, systematic_resample,
};
use botlab::algorithms::raycast::cast_ray;
use botlab::config::LidarMount;
use botlab::geometry::{Pose2, wrap_angle};
use botlab::map::{OccupancyGrid, load_map_file};
use criterion::{BatchSize, BenchmarkId, Criterion, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::path::Path;

const BEAMS: usize = 360;
const MAP: &str = "maps/drive_square_10mx10m_5cm.map";

#[path = "common/cpu_time.rs"]
mod cpu_time;
use cpu_time::report_cpu_time;

/// Brute-force distance (m) from each cell centre to the nearest occupied cell centre.
fn brute_force_distances(grid: &OccupancyGrid) -> Vec<f32> {
    let occupied: Vec<(i64, i64)> = (0..grid.height as i64)
        .flat_map(|y| (0..grid.width as i64).map(move |x| (x, y)))
        .filter(|&(x, y)| grid.is_occupied(x, y))
        .collect();
    let mut out = Vec::with_capacity(grid.width * grid.height);
    for y in 0..grid.height as i64 {
        for x in 0..grid.width as i64 {
            let d2 = occupied
                .iter()
                .map(|&(ox, oy)| (ox - x).pow(2) + (oy - y).pow(2))
                .min()
                .map_or(f64::INFINITY, |d2| d2 as f64);
            out.push((d2.sqrt() * grid.resolution_m) as f32);
        }
    }
    out
}

struct Scene {
    field: LikelihoodField,
    beams: ScanEndpoints,
    pose: Pose2,
}

fn scene() -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(MAP);
    let grid = load_map_file(&path).expect("the shared world loads");
    let distances = brute_force_distances(&grid);
    // A free pose inside the walls: of the cells on a coarse lattice with 0.3 m clearance,
    // the one whose scan has the most returns (then the most clearance).
    let cast = |x: f64, y: f64, theta: f64, i: usize| {
        let a = wrap_angle(-(i as f64) * std::f64::consts::TAU / BEAMS as f64);
        cast_ray(&grid, x, y, theta + a, 12.0)
    };
    let (mut best, mut best_key) = ((0.0, 0.0), (0usize, 0.0f32));
    for cy in (0..grid.height).step_by(10) {
        for cx in (0..grid.width).step_by(10) {
            let clearance = distances[cy * grid.width + cx];
            if clearance < 0.3 {
                continue;
            }
            let (x, y) = grid.cell_center(cx as i64, cy as i64);
            let returns = (0..BEAMS).filter(|&i| cast(x, y, 0.3, i).is_some()).count();
            if (returns, clearance) > best_key {
                best_key = (returns, clearance);
                best = (x, y);
            }
        }
    }
    let (cx, cy) = best;
    let pose = Pose2::new(cx, cy, 0.3);
    let params = SensorModelParams {
        beam_stride: 1,
        ..Default::default()
    };
    let field = LikelihoodField::new(&distances, grid.geometry(), &params).expect("sizes match");
    let angles: Vec<f32> = (0..BEAMS)
        .map(|i| wrap_angle(-(i as f64) * std::f64::consts::TAU / BEAMS as f64) as f32)
        .collect();
    let ranges: Vec<f32> = angles
        .iter()
        .map(|&a| {
            cast_ray(
                &grid,
                pose.x_m,
                pose.y_m,
                pose.theta_rad + f64::from(a),
                12.0,
            )
            .unwrap_or(0.0) as f32
        })
        .collect();
    let mount = LidarMount {
        x_m: 0.0,
        y_m: 0.0,
        yaw_rad: 0.0,
    };
    let mut beams = ScanEndpoints::default();
    field.prepare_scan(&mut beams, &ranges, &angles, &mount);
    println!(
        "{MAP}: pose ({cx:.2}, {cy:.2}), {} of {BEAMS} beams return",
        beams.len()
    );
    Scene { field, beams, pose }
}

fn particles_around(pose: &Pose2, count: usize, seed: u64) -> ParticleSet {
    let mut set = ParticleSet::with_capacity(count);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    init_around(&mut set, pose, 0.3, 0.3, count, &mut rng);
    set
}

/// The array-of-structs layout, for comparison.
#[derive(Clone, Copy)]
struct Particle {
    x: f32,
    y: f32,
    theta: f32,
    log_weight: f64,
}

fn to_aos(set: &ParticleSet) -> Vec<Particle> {
    (0..set.len())
        .map(|i| Particle {
            x: set.xs()[i],
            y: set.ys()[i],
            theta: set.thetas()[i],
            log_weight: set.log_weights()[i],
        })
        .collect()
}

/// The same sensor update as `sensor_update` on the array of structs.
fn aos_sensor_update(particles: &mut [Particle], field: &LikelihoodField, beams: &ScanEndpoints) {
    let scale = field.params().likelihood_scale;
    let mut max = f64::NEG_INFINITY;
    for p in particles.iter_mut() {
        let ll = f64::from(field.score(beams, p.x, p.y, p.theta));
        p.log_weight = (p.log_weight + scale * ll).max(-700.0);
        max = max.max(p.log_weight);
    }
    let sum: f64 = particles.iter().map(|p| (p.log_weight - max).exp()).sum();
    let log_sum = max + sum.ln();
    for p in particles.iter_mut() {
        p.log_weight = (p.log_weight - log_sum).max(-700.0);
    }
}

/// The same systematic resampling as `systematic_resample` on the array of structs.
fn aos_systematic(
    particles: &mut Vec<Particle>,
    next: &mut Vec<Particle>,
    weights: &mut Vec<f64>,
    u0: f64,
) {
    weights.clear();
    weights.extend(particles.iter().map(|p| p.log_weight.exp()));
    let total: f64 = weights.iter().sum();
    let count = particles.len();
    let step = total / count as f64;
    let (mut i, mut cumulative) = (0, weights[0]);
    next.clear();
    for j in 0..count {
        let pointer = (u0 + j as f64) * step;
        while cumulative < pointer && i < count - 1 {
            i += 1;
            cumulative += weights[i];
        }
        next.push(particles[i]);
    }
    std::mem::swap(particles, next);
    let uniform = -(count as f64).ln();
    particles.iter_mut().for_each(|p| p.log_weight = uniform);
}

fn sensor_model(c: &mut Criterion) {
    let s = scene();
    let mut group = c.benchmark_group("sensor_model_360_beams");
    for count in [1_000, 10_000] {
        let mut set = particles_around(&s.pose, count, 1);
        report_cpu_time(&format!("sensor_model_360_beams/soa/{count}"), 10, || {
            black_box(sensor_update(&mut set, &s.field, &s.beams));
        });
        group.bench_function(BenchmarkId::new("soa", count), |b| {
            b.iter(|| black_box(sensor_update(&mut set, &s.field, &s.beams)))
        });
        let mut aos = to_aos(&particles_around(&s.pose, count, 1));
        group.bench_function(BenchmarkId::new("aos", count), |b| {
            b.iter(|| aos_sensor_update(black_box(&mut aos), &s.field, &s.beams))
        });
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("thread pool");
            let mut set = particles_around(&s.pose, count, 1);
            group.bench_function(
                BenchmarkId::new(format!("soa_rayon_{threads}_threads"), count),
                |b| {
                    b.iter(|| {
                        black_box(
                            pool.install(|| sensor_update_parallel(&mut set, &s.field, &s.beams)),
                        )
                    })
                },
            );
        }
    }
    group.finish();
}

fn resampling(c: &mut Criterion) {
    let s = scene();
    let count = 10_000;
    let mut weighted = particles_around(&s.pose, count, 2);
    sensor_update(&mut weighted, &s.field, &s.beams);
    let mut group = c.benchmark_group("resample_10000");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut set = weighted.clone();
    set.reserve(count);
    report_cpu_time("resample_10000/soa_systematic", 20, || {
        // Resampling makes the weights uniform: each call starts from the weighted set.
        set.clone_from(&weighted);
        systematic_resample(&mut set, count, &mut rng);
    });
    // What the restoring copy alone costs, to subtract from the figure above.
    report_cpu_time("resample_10000/restoring_copy_alone", 20, || {
        set.clone_from(&weighted);
        black_box(&mut set);
    });
    group.bench_function("soa_systematic", |b| {
        b.iter_batched_ref(
            || {
                let mut set = weighted.clone();
                set.reserve(count);
                set
            },
            |set| systematic_resample(set, count, &mut rng),
            BatchSize::SmallInput,
        )
    });
    let aos = to_aos(&weighted);
    group.bench_function("aos_systematic", |b| {
        b.iter_batched_ref(
            || {
                (
                    aos.clone(),
                    Vec::with_capacity(count),
                    Vec::with_capacity(count),
                )
            },
            |(particles, next, weights)| {
                let u0 = rng.random::<f64>();
                aos_systematic(particles, next, weights, u0)
            },
            BatchSize::SmallInput,
        )
    });
    let params = ResamplingParams {
        ess_threshold_fraction: 1.0,
        max_particles: count,
        ..Default::default()
    };
    group.bench_function("soa_kld", |b| {
        b.iter_batched_ref(
            || {
                let mut set = weighted.clone();
                set.reserve(count);
                set
            },
            |set| {
                black_box(resample_if_needed(
                    set,
                    &params,
                    &RecoveryAverages::default(),
                    None,
                    &mut rng,
                ))
            },
            BatchSize::SmallInput,
        )
    });
    group.finish();
}

fn action_and_full_update(c: &mut Criterion) {
    let s = scene();
    let count = 1_000;
    let action = ActionModelParams::default();
    let from = Pose2::new(0.0, 0.0, 0.0);
    let to = Pose2::new(0.05, 0.01, 0.05);
    let motion =
        OdometryMotion::between(&from, &to, action.in_place_translation_m).expect("finite poses");
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut set = particles_around(&s.pose, count, 5);
    c.bench_function("action_model_1000", |b| {
        b.iter(|| apply_action_model(&mut set, &motion, &action, &mut rng))
    });
    let params = ResamplingParams {
        ess_threshold_fraction: 1.0, // resample every time: the worst case
        min_particles: count,
        max_particles: count,
        ..Default::default()
    };
    let start = particles_around(&s.pose, count, 6);
    c.bench_function("full_update_1000", |b| {
        b.iter_batched_ref(
            || {
                let mut set = start.clone();
                set.reserve(count);
                set
            },
            |set| {
                apply_action_model(set, &motion, &action, &mut rng);
                sensor_update(set, &s.field, &s.beams);
                black_box(resample_if_needed(
                    set,
                    &params,
                    &RecoveryAverages::default(),
                    None,
                    &mut rng,
                ))
            },
            BatchSize::SmallInput,
        )
    });
}

criterion_group!(benches, sensor_model, resampling, action_and_full_update);
criterion_main!(benches);
