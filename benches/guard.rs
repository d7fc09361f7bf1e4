//! Cost of the collision guard per control tick (issue 19's goal: at most 20 us median with a
//! 360-beam scan and 2 s of memory). The worst case for it: a corridor 0.5 m wide, closed
//! 0.6 m ahead, so that thousands of remembered returns lie near the robot and its arc.

use botlab::algorithms::collision_guard::{CollisionGuard, GuardParams, ScanBeams};
use botlab::geometry::{Pose2, wrap_angle};
use criterion::{Criterion, criterion_group, criterion_main};
use std::f64::consts::TAU;
use std::hint::black_box;

#[path = "common/cpu_time.rs"]
mod cpu_time;
use cpu_time::report_cpu_time;

const BEAMS: usize = 360;
const SCAN_PERIOD_S: f64 = 1.0 / 5.5;
const HALF_WIDTH_M: f64 = 0.25;
const END_WALL_X_M: f64 = 1.5;
const SPEED_M_S: f64 = 0.25;

/// The shipped setting: the embedded robot.ron and control.ron, as `sim` and `run` use them.
fn params() -> GuardParams {
    let configs = botlab::config::ConfigSet::load(None).expect("embedded config");
    botlab::systems::guard::guard_params(&configs.control, &configs.robot)
}

/// The robot driving along the corridor's axis at `SPEED_M_S`.
fn pose_at(t: f64) -> Pose2 {
    Pose2::new(SPEED_M_S * t, 0.0, 0.0)
}

/// Range from `pose` along robot-frame angle `a` to the corridor's walls (the end wall only
/// with `closed`).
fn cast(pose: &Pose2, a: f64, closed: bool) -> f32 {
    let heading = pose.theta_rad + a;
    let (dy, dx) = heading.sin_cos();
    let mut r = f64::INFINITY;
    if dy.abs() > 1e-12 {
        let wall = if dy > 0.0 {
            HALF_WIDTH_M
        } else {
            -HALF_WIDTH_M
        };
        r = r.min((wall - pose.y_m) / dy);
    }
    if closed && dx > 1e-12 {
        r = r.min((END_WALL_X_M - pose.x_m) / dx);
    }
    if r.is_finite() && r <= 8.0 {
        r as f32
    } else {
        0.0
    }
}

struct Revolution {
    ranges: Vec<f32>,
    angles: Vec<f32>,
    times: Vec<f64>,
}

/// The clockwise revolution that ends at `end_s`, every beam from the pose at its own time.
fn revolution(end_s: f64, closed: bool) -> Revolution {
    let start = end_s - SCAN_PERIOD_S;
    let times: Vec<f64> = (0..BEAMS)
        .map(|i| start + SCAN_PERIOD_S * i as f64 / BEAMS as f64)
        .collect();
    let angles: Vec<f32> = (0..BEAMS)
        .map(|i| wrap_angle(-(i as f64) * TAU / BEAMS as f64) as f32)
        .collect();
    let ranges = times
        .iter()
        .zip(&angles)
        .map(|(&t, &a)| cast(&pose_at(t), f64::from(a), closed))
        .collect();
    Revolution {
        ranges,
        angles,
        times,
    }
}

fn beams(r: &Revolution) -> ScanBeams<'_> {
    ScanBeams {
        ranges_m: &r.ranges,
        angles_rad: &r.angles,
        times_s: &r.times,
        mount_m: (0.0, 0.0),
    }
}

fn guard(c: &mut Criterion) {
    let p = params();
    // The 2 s of memory (control.ron's `memory_s`).
    let memory_s = 2.0;
    // 2 s of driving: 11 revolutions in the memory, the newest ending now.
    let now_s = 4.0;
    let revolutions: Vec<Revolution> = (0..12)
        .map(|k| revolution(now_s - SCAN_PERIOD_S * f64::from(11 - k), true))
        .collect();
    let mut g = CollisionGuard::default();
    for r in &revolutions {
        let end = r.times[BEAMS - 1];
        g.add_scan(beams(r), end, memory_s, &pose_at(end), &p, |t| {
            Some(pose_at(t))
        });
    }
    let robot = pose_at(now_s);
    let command = (0.3, 0.3);
    let verdict = g.check(&robot, command, &p, None);
    println!(
        "guard: {} returns remembered, closest {:.3} m, fraction {:.3} of ({}, {})",
        g.memory().len(),
        verdict.closest_return_m,
        verdict.fraction,
        command.0,
        command.1
    );
    report_cpu_time("guard_check_2s_memory", 1000, || {
        black_box(g.check(black_box(&robot), black_box(command), &p, None));
    });
    // A tick with a new revolution: take it in (and forget the oldest), then check. In an
    // open-ended corridor every revolution along the axis has the same ranges, so one
    // revolution, its times moved on by a period each call, is the robot driving on for ever.
    let open: Vec<Revolution> = (0..12)
        .map(|k| revolution(now_s - SCAN_PERIOD_S * f64::from(11 - k), false))
        .collect();
    let mut moving = CollisionGuard::default();
    for r in &open {
        let end = r.times[BEAMS - 1];
        moving.add_scan(beams(r), end, memory_s, &pose_at(end), &p, |t| {
            Some(pose_at(t))
        });
    }
    let mut newest = revolution(now_s, false);
    let mut scan_now_s = now_s;
    let mut scan_tick = || {
        scan_now_s += SCAN_PERIOD_S;
        for t in &mut newest.times {
            *t += SCAN_PERIOD_S;
        }
        let robot = pose_at(scan_now_s);
        moving.add_scan(beams(&newest), scan_now_s, memory_s, &robot, &p, |t| {
            Some(pose_at(t))
        });
        black_box(moving.check(&robot, command, &p, None));
    };
    report_cpu_time("guard_tick_with_new_scan", 100, &mut scan_tick);
    c.bench_function("guard_check_2s_memory", |b| {
        b.iter(|| g.check(black_box(&robot), black_box(command), &p, None))
    });
    c.bench_function("guard_tick_with_new_scan", |b| b.iter(&mut scan_tick));
    println!(
        "guard_tick_with_new_scan: {} returns remembered",
        moving.memory().len()
    );
}

criterion_group!(benches, guard);
criterion_main!(benches);
