//! System test: step response of the simulated control board's wheel-speed loop.
//!
//! Only the simulator (motors, encoders, control board) is in the schedule: no core stack, so
//! nothing overwrites the `VelocityCommand` the test sets. The true wheel speeds of the
//! simulator (`SimState`) must follow the wheel targets (`WheelSpeedCommand`) of a body
//! velocity step: settled to within 5 % in under 0.3 s, overshooting by at most 10 %.

use bevy_ecs::prelude::{Entity, With};
use botlab::app::{AppBuilder, Platform};
use botlab::components::Robot;
use botlab::components::{VelocityCommand, WheelSpeedCommand};
use botlab::config::ConfigSet;
use botlab::map::OccupancyGrid;
use botlab::resources::Clock;
use botlab::sim::{SimState, SimStats, TruePose};

const SETTLE_BAND: f64 = 0.05;
const SETTLE_BOUND_S: f64 = 0.3;
const OVERSHOOT_BOUND: f64 = 0.10;
const STEP_DURATION_S: f64 = 2.0;

/// An 8 m x 8 m grid of free cells around the origin: 2 s at any of the steps stays far inside.
fn free_world() -> OccupancyGrid {
    let mut grid = OccupancyGrid::new(-4.0, -4.0, 160, 160, 0.05);
    grid.cells.fill(-127);
    grid
}

/// One wheel's response to a step to `target` starting at `step_time_s`.
#[derive(Debug)]
struct Response {
    target_rad_s: f64,
    /// From the step to the first sample after which the speed stays within the band, s.
    settle_s: Option<f64>,
    /// Peak beyond the target, as a fraction of the target.
    overshoot: f64,
    final_rad_s: f64,
}

fn analyse(step_time_s: f64, target: f64, samples: &[(f64, f64)]) -> Response {
    let within = |speed: f64| (speed - target).abs() <= SETTLE_BAND * target.abs();
    let last_outside = samples.iter().rposition(|&(_, s)| !within(s));
    let settle_s = match last_outside {
        None => Some(0.0),
        Some(i) if i + 1 < samples.len() => Some(samples[i + 1].0 - step_time_s),
        Some(_) => None, // still outside at the end
    };
    // Speeds normalised so the target is +1: overshoot is the peak above 1.
    let peak = samples
        .iter()
        .map(|&(_, s)| s / target)
        .fold(f64::NEG_INFINITY, f64::max);
    Response {
        target_rad_s: target,
        settle_s,
        overshoot: (peak - 1.0).max(0.0),
        final_rad_s: samples.last().map_or(f64::NAN, |&(_, s)| s),
    }
}

/// Hold `command` for `STEP_DURATION_S` from rest; returns (left, right) responses.
fn step_response(name: &str, linear_m_s: f64, angular_rad_s: f64) -> (Response, Response) {
    let configs = ConfigSet::load(None).expect("embedded defaults");
    let mut app = AppBuilder::new(&configs, 1).build(Platform::Sim {
        world: free_world(),
        objects: Default::default(),
    });
    let robot = app
        .world
        .query_filtered::<Entity, With<Robot>>()
        .single(&app.world)
        .expect("one robot");
    app.world.entity_mut(robot).insert(VelocityCommand {
        linear_m_s,
        angular_rad_s,
        time_s: 0.0,
    });

    let period = app.world.resource::<Clock>().period_s;
    let ticks = (STEP_DURATION_S / period).round() as usize;
    let mut left = Vec::with_capacity(ticks);
    let mut right = Vec::with_capacity(ticks);
    let mut targets: Option<WheelSpeedCommand> = None;
    // The board first sees the command in the first tick's Actuate stage, at this clock time;
    // its duty acts on the physics from then on.
    let mut step_time_s = None;
    for _ in 0..ticks {
        app.step();
        let now = app.world.resource::<Clock>().now_s;
        let command = *app
            .world
            .get::<VelocityCommand>(robot)
            .expect("velocity command");
        assert_eq!(
            (command.linear_m_s, command.angular_rad_s),
            (linear_m_s, angular_rad_s),
            "nothing but the test writes the command"
        );
        let wheel = *app
            .world
            .get::<WheelSpeedCommand>(robot)
            .expect("wheel targets");
        match targets {
            None => targets = Some(wheel),
            Some(t) => assert_eq!(t, wheel, "a constant command gives constant wheel targets"),
        }
        let state = app.world.resource::<SimState>();
        if step_time_s.is_none() {
            step_time_s = Some(now);
            // The physics of this first tick ran before the board had a duty: still at rest.
            assert_eq!(state.left_speed_rad_s, 0.0);
            assert_eq!(state.right_speed_rad_s, 0.0);
            continue;
        }
        left.push((now, state.left_speed_rad_s));
        right.push((now, state.right_speed_rad_s));
    }
    let targets = targets.expect("ticks ran");
    let step_time_s = step_time_s.expect("ticks ran");
    assert_eq!(
        app.world.resource::<SimStats>().collisions,
        0,
        "{name}: the free world has no walls"
    );
    crate::common::assert_sound_run(&app, name);
    let truth = app.world.get::<TruePose>(robot).expect("true pose").0;

    let l = analyse(step_time_s, targets.left_rad_s, &left);
    let r = analyse(step_time_s, targets.right_rad_s, &right);
    for (wheel, resp) in [("left", &l), ("right", &r)] {
        println!(
            "{name}: {wheel} wheel target {:+.3} rad/s: settle (5 %) {} s, overshoot {:.2} %, \
             final {:+.3} rad/s",
            resp.target_rad_s,
            resp.settle_s
                .map_or_else(|| "never".to_string(), |s| format!("{s:.3}")),
            resp.overshoot * 100.0,
            resp.final_rad_s,
        );
    }
    println!(
        "{name}: true pose after {STEP_DURATION_S} s: ({:+.3}, {:+.3}, {:+.3})",
        truth.x_m, truth.y_m, truth.theta_rad
    );
    (l, r)
}

fn check(name: &str, linear_m_s: f64, angular_rad_s: f64) -> (Response, Response) {
    let (l, r) = step_response(name, linear_m_s, angular_rad_s);
    for (wheel, resp) in [("left", &l), ("right", &r)] {
        assert!(
            resp.target_rad_s.abs() > 1.0,
            "{name}: {wheel} target {} rad/s is a real step",
            resp.target_rad_s
        );
        let settle = resp
            .settle_s
            .unwrap_or_else(|| panic!("{name}: {wheel} wheel never settled: {resp:?}"));
        assert!(
            settle < SETTLE_BOUND_S,
            "{name}: {wheel} wheel settles in {settle:.3} s (bound {SETTLE_BOUND_S} s): {resp:?}"
        );
        assert!(
            resp.overshoot <= OVERSHOOT_BOUND,
            "{name}: {wheel} wheel overshoots by {:.2} % (bound {} %): {resp:?}",
            resp.overshoot * 100.0,
            OVERSHOOT_BOUND * 100.0
        );
    }
    (l, r)
}

#[test]
fn forward_step_0_25_m_s() {
    let (l, r) = check("forward 0.25 m/s", 0.25, 0.0);
    assert!(l.target_rad_s > 0.0 && l.target_rad_s == r.target_rad_s);
}

#[test]
fn turn_step_1_5_rad_s() {
    let (l, r) = check("turn 1.5 rad/s", 0.0, 1.5);
    assert!(l.target_rad_s < 0.0 && r.target_rad_s > 0.0, "CCW turn");
    assert!((l.target_rad_s + r.target_rad_s).abs() < 1e-12, "in place");
}

#[test]
fn reverse_step_minus_0_2_m_s() {
    let (l, r) = check("reverse -0.2 m/s", -0.2, 0.0);
    assert!(l.target_rad_s < 0.0 && l.target_rad_s == r.target_rad_s);
}
