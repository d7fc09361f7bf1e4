//! Stepping an assembled app until its mission ends.

use super::outputs::Outcome;
use super::progress::RunProgress;
use crate::components::EstimatedPose;
use crate::config::{ConfigWatcher, ReloadOutcome};
use crate::geometry::Pose2;
use crate::resources::Clock;
use crate::schedule::RobotApp;
use crate::systems::{Mission, MissionStatus};
use std::time::{Duration, Instant};

/// Step until the mission ends or time runs out, then end the estimator
/// ([`crate::systems::estimators::finish_estimator`]: an offline back end's last
/// optimisation). `realtime` paces to the wall clock; `watcher` applies config edits between
/// ticks; `progress` gets a line every 10 s of sim time, and a terminal shows a bar of run
/// time against `max_sim_time_s`. Returns the outcome and the config reloads applied and
/// rejected.
pub fn run_until_done(
    app: &mut RobotApp,
    max_sim_time_s: f64,
    realtime: bool,
    watcher: Option<&mut ConfigWatcher>,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> (Outcome, u64, u64) {
    let result = step_until_done(app, max_sim_time_s, realtime, watcher, stop, progress);
    crate::systems::estimators::finish_estimator(&mut app.world);
    result
}

fn step_until_done(
    app: &mut RobotApp,
    max_sim_time_s: f64,
    realtime: bool,
    mut watcher: Option<&mut ConfigWatcher>,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> (Outcome, u64, u64) {
    let period = Duration::from_secs_f64(app.world.resource::<Clock>().period_s);
    let mut next_tick = Instant::now();
    let (mut applied, mut rejected) = (0, 0);
    let mut next_progress_s = 10.0;
    let mut bar = RunProgress::new(max_sim_time_s);
    loop {
        if let Some(w) = watcher.as_deref_mut() {
            for outcome in w.poll(&mut app.world) {
                match outcome {
                    ReloadOutcome::Applied { .. } => applied += 1,
                    ReloadOutcome::Unchanged(_) | ReloadOutcome::UnknownFile(_) => {}
                    ReloadOutcome::Rejected(_) => rejected += 1,
                }
            }
        }
        app.step();
        let now = app.world.resource::<Clock>().now_s;
        let status = app.world.resource::<Mission>().status.clone();
        bar.set(now);
        if now >= next_progress_s {
            next_progress_s += 10.0;
            let pose = first_estimate(app);
            let line = format!(
                "t = {now:6.1} s  mission {:?}  estimate ({:+.3}, {:+.3}, {:+.3})",
                status, pose.x_m, pose.y_m, pose.theta_rad
            );
            bar.println(|| progress(&line));
        }
        match status {
            MissionStatus::Succeeded => return (Outcome::Succeeded, applied, rejected),
            MissionStatus::Failed(why) => return (Outcome::Failed(why), applied, rejected),
            _ => {}
        }
        if now >= max_sim_time_s {
            return (Outcome::TimedOut, applied, rejected);
        }
        if stop() {
            return (Outcome::Interrupted, applied, rejected);
        }
        if realtime {
            // After a stall, skip the missed ticks rather than run them back to back: a burst
            // would let the command ramp faster than the acceleration limits allow.
            next_tick += period;
            let now = Instant::now();
            if next_tick > now {
                std::thread::sleep(next_tick - now);
            } else {
                next_tick = now;
            }
        }
    }
}

fn first_estimate(app: &mut RobotApp) -> Pose2 {
    app.world
        .query::<&EstimatedPose>()
        .iter(&app.world)
        .next()
        .map(|p| p.0)
        .unwrap_or_default()
}
