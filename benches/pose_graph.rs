//! Speed of the pose-graph optimiser on a Manhattan-world-like graph of the size a building
//! log gives (Intel: ~13,600 scans, a keyframe every 0.5 m / 0.5 rad gives a few thousand
//! nodes): 3,500 nodes, 3,499 odometry edges and 1,500 loop closures from a random walk on a
//! 1 m lattice. Timed: a full optimisation from the odometry chain, and a warm-started
//! re-optimisation after one new closure (what the back end does each time it closes a loop).

use botlab::algorithms::pose_graph::{
    Edge, EdgeKind, Mat3, OptimiseParams, PoseGraph, RobustLoss, optimise,
};
use botlab::geometry::Pose2;
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::collections::HashMap;
use std::f64::consts::FRAC_PI_2;
use std::hint::black_box;

const NODES: usize = 3_500;
const LOOP_CLOSURES: usize = 1_500;
const LATTICE: i32 = 20;

fn information(sigma_xy_m: f64, sigma_theta_rad: f64) -> Mat3 {
    let (a, b) = (sigma_xy_m.powi(-2), sigma_theta_rad.powi(-2));
    [[a, 0.0, 0.0], [0.0, a, 0.0], [0.0, 0.0, b]]
}

/// The walk's true poses, its graph (nodes from chained noisy odometry) and one spare closure
/// for the incremental case.
fn grid_walk(seed: u64) -> (Vec<Pose2>, PoseGraph, Edge) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut cell, mut heading) = ((0i32, 0i32), 0i32);
    let mut truth = Vec::with_capacity(NODES);
    let mut visits: HashMap<(i32, i32), usize> = HashMap::new();
    let mut closures = Vec::new();
    for k in 0..NODES {
        let pose = Pose2::new(
            f64::from(cell.0),
            f64::from(cell.1),
            f64::from(heading) * FRAC_PI_2,
        );
        truth.push(pose);
        if let Some(&earlier) = visits.get(&cell)
            && k - earlier > 10
            && rng.random_bool(0.5)
        {
            closures.push((earlier, k));
        }
        visits.insert(cell, k);
        // Mostly straight on, sometimes a turn; never off the lattice.
        loop {
            let turn = match rng.random_range(0..10) {
                0 | 1 => 1,
                2 | 3 => 3,
                _ => 0,
            };
            let h = (heading + turn) % 4;
            let next = match h {
                0 => (cell.0 + 1, cell.1),
                1 => (cell.0, cell.1 + 1),
                2 => (cell.0 - 1, cell.1),
                _ => (cell.0, cell.1 - 1),
            };
            if (0..LATTICE).contains(&next.0) && (0..LATTICE).contains(&next.1) {
                (cell, heading) = (next, h);
                break;
            }
        }
    }
    let (nxy, nth) = (
        Normal::new(0.0, 0.02).expect("valid sigma"),
        Normal::new(0.0, 0.01).expect("valid sigma"),
    );
    let mut nodes = vec![truth[0]];
    let mut edges = Vec::new();
    for k in 1..NODES {
        let exact = truth[k - 1].between(&truth[k]);
        let measurement = Pose2::new(
            exact.x_m + nxy.sample(&mut rng),
            exact.y_m + nxy.sample(&mut rng),
            exact.theta_rad + nth.sample(&mut rng),
        );
        nodes.push(nodes[k - 1].compose(&measurement));
        edges.push(Edge {
            from: k - 1,
            to: k,
            measurement,
            information: information(0.02, 0.01),
            kind: EdgeKind::Odometry,
        });
    }
    let closure = |(from, to): (usize, usize)| Edge {
        from,
        to,
        measurement: truth[from].between(&truth[to]),
        information: information(0.05, 0.02),
        kind: EdgeKind::LoopClosure,
    };
    let spare = closure(closures.pop().expect("the walk revisits cells"));
    edges.extend(closures.into_iter().take(LOOP_CLOSURES).map(closure));
    (truth, PoseGraph { nodes, edges }, spare)
}

fn rms_position_error(estimate: &[Pose2], truth: &[Pose2]) -> f64 {
    let sum: f64 = estimate
        .iter()
        .zip(truth)
        .map(|(e, t)| e.distance_to(t).powi(2))
        .sum();
    (sum / truth.len() as f64).sqrt()
}

fn pose_graph(c: &mut Criterion) {
    let (truth, initial, spare) = grid_walk(21);
    let params = OptimiseParams {
        loop_closure_loss: RobustLoss::Huber { delta: 3.0 },
        max_iterations: 200,
        ..OptimiseParams::default()
    };
    let mut optimised = initial.clone();
    let report = optimise(&mut optimised, &params).expect("valid graph");
    println!(
        "full: {} nodes, {} edges; {} iterations (converged {}), cost {:.1} -> {:.1}; \
         position RMS {:.3} m (odometry) -> {:.3} m",
        initial.nodes.len(),
        initial.edges.len(),
        report.iterations,
        report.converged,
        report.initial_cost,
        report.final_cost,
        rms_position_error(&initial.nodes, &truth),
        rms_position_error(&optimised.nodes, &truth),
    );
    // The same graph started from the truth: whether the odometry start reaches its optimum.
    let mut from_truth = PoseGraph {
        nodes: truth.clone(),
        edges: initial.edges.clone(),
    };
    let report = optimise(&mut from_truth, &params).expect("valid graph");
    println!(
        "from the truth: cost {:.1} -> {:.1}, position RMS {:.3} m; {} closures flagged",
        report.initial_cost,
        report.final_cost,
        rms_position_error(&from_truth.nodes, &truth),
        report.rejected_loop_closures.len(),
    );
    let mut warm = optimised.clone();
    warm.edges.push(spare);
    let mut check = warm.clone();
    let report = optimise(&mut check, &params).expect("valid graph");
    println!(
        "incremental: {} iterations, cost {:.1} -> {:.1}",
        report.iterations, report.initial_cost, report.final_cost
    );

    let mut group = c.benchmark_group("pose_graph");
    group.sample_size(10);
    group.bench_function("full_3500_nodes_from_odometry", |b| {
        b.iter_batched(
            || initial.clone(),
            |mut g| black_box(optimise(&mut g, &params).map(|r| r.iterations)),
            BatchSize::LargeInput,
        )
    });
    group.bench_function("incremental_one_new_closure_warm", |b| {
        b.iter_batched(
            || warm.clone(),
            |mut g| black_box(optimise(&mut g, &params).map(|r| r.iterations)),
            BatchSize::LargeInput,
        )
    });
    group.finish();
}

criterion_group!(benches, pose_graph);
criterion_main!(benches);
