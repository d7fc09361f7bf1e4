//! The progress watchdog: has the mission got anywhere lately?
//!
//! Progress is what every mission shares, measured from the robot's own data: a waypoint of
//! the current path reached, the distance to the waypoint being driven to shrunk by
//! `min_progress_m` below its best, new cells known on a map being built (explore), and
//! turning while the filter localizes. A new path alone is not progress: a mission that
//! replans every tick without moving is exactly the stall this catches.

use serde::Serialize;

/// The watchdog's limits (`control.ron` `watchdog`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WatchdogLimits {
    /// No progress this long is a stall, s.
    pub no_progress_timeout_s: f64,
    /// The distance to the target must shrink this much below its best to count, m.
    pub min_progress_m: f64,
    /// This many newly known map cells count as progress.
    pub min_new_cells: usize,
    /// Turning this much while localizing counts as progress, rad.
    pub min_localizing_turn_rad: f64,
}

/// What the robot's data says this tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProgressSample {
    /// Run time, s.
    pub now_s: f64,
    /// The follower's path and the waypoint it drives to (None: no path).
    pub target: Option<(u64, usize)>,
    /// The follower finished that path.
    pub path_finished: bool,
    /// Distance from the estimate to that waypoint, m.
    pub distance_to_target_m: Option<f64>,
    /// Known (not unknown) cells of the map being built, when one is.
    pub known_cells: Option<usize>,
    /// The mission waits for the estimator (turning, or driving a move to tell candidate
    /// poses apart, counts).
    pub localizing: bool,
    /// Odometry heading, rad (turns are summed from its changes).
    pub heading_rad: f64,
    /// Odometry position, m (while localizing, `min_progress_m` from where progress was last
    /// counted is progress).
    pub position_m: [f64; 2],
}

/// What the watchdog makes of it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum WatchdogVerdict {
    /// Progress within the timeout.
    Progressing,
    /// No progress for this long, s (the timeout or more).
    Stalled(f64),
}

/// The watchdog's figures, for `summary.json`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct WatchdogReport {
    /// Recoveries started (replans after a stall).
    pub recoveries: u32,
    /// The longest time without progress while the mission ran, s.
    pub longest_without_progress_s: f64,
}

/// The watchdog's state over a run.
#[derive(Clone, Debug, Default)]
pub struct ProgressWatchdog {
    last_progress_s: Option<f64>,
    target: Option<(u64, usize)>,
    best_distance_m: Option<f64>,
    known_cells: Option<usize>,
    turned_rad: f64,
    last_heading_rad: Option<f64>,
    /// Odometry position when progress was last counted (None: take the next sample's).
    moved_from_m: Option<[f64; 2]>,
    in_a_row: u32,
    /// The run's figures.
    pub report: WatchdogReport,
}

impl ProgressWatchdog {
    /// Look at this tick's sample; the first sample starts the clock.
    pub fn observe(&mut self, s: &ProgressSample, limits: &WatchdogLimits) -> WatchdogVerdict {
        let since = *self.last_progress_s.get_or_insert(s.now_s);
        let mut progressed = false;
        // Waypoints reached: a later waypoint of the same path, or the path finished.
        match (self.target, s.target) {
            (Some((old_path, old_wp)), Some((path, wp))) if path == old_path => {
                if wp > old_wp {
                    progressed = true;
                    self.best_distance_m = None;
                }
            }
            // A new path (or none): its target starts afresh, but is not progress by itself.
            _ => self.best_distance_m = None,
        }
        self.target = s.target;
        if s.path_finished {
            progressed = true;
        }
        if let Some(d) = s.distance_to_target_m.filter(|d| d.is_finite()) {
            match self.best_distance_m {
                Some(best) if d <= best - limits.min_progress_m => {
                    progressed = true;
                    self.best_distance_m = Some(d);
                }
                Some(_) => {}
                None => self.best_distance_m = Some(d),
            }
        }
        if let Some(cells) = s.known_cells {
            match self.known_cells {
                Some(before) if cells >= before + limits.min_new_cells => {
                    progressed = true;
                    self.known_cells = Some(cells);
                }
                Some(_) => {}
                None => self.known_cells = Some(cells),
            }
        }
        if let Some(last) = self.last_heading_rad {
            self.turned_rad += crate::geometry::wrap_angle(s.heading_rad - last).abs();
        }
        self.last_heading_rad = Some(s.heading_rad);
        let from = *self.moved_from_m.get_or_insert(s.position_m);
        let moved_m = (s.position_m[0] - from[0]).hypot(s.position_m[1] - from[1]);
        if s.localizing
            && (self.turned_rad >= limits.min_localizing_turn_rad
                || moved_m >= limits.min_progress_m)
        {
            progressed = true;
        }
        if progressed {
            self.progress_at(s.now_s);
            self.in_a_row = 0;
            return WatchdogVerdict::Progressing;
        }
        let without = s.now_s - since;
        self.report.longest_without_progress_s =
            self.report.longest_without_progress_s.max(without);
        if without >= limits.no_progress_timeout_s {
            WatchdogVerdict::Stalled(without)
        } else {
            WatchdogVerdict::Progressing
        }
    }

    /// A recovery was started at `now_s`: the clock starts again.
    pub fn recovering(&mut self, now_s: f64) {
        self.report.recoveries += 1;
        self.in_a_row += 1;
        self.progress_at(now_s);
        self.best_distance_m = None;
    }

    /// Recoveries since the last real progress, none after progress.
    pub fn recoveries_in_a_row(&self) -> u32 {
        self.in_a_row
    }

    fn progress_at(&mut self, now_s: f64) {
        self.last_progress_s = Some(now_s);
        self.turned_rad = 0.0;
        self.moved_from_m = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: WatchdogLimits = WatchdogLimits {
        no_progress_timeout_s: 10.0,
        min_progress_m: 0.1,
        min_new_cells: 20,
        min_localizing_turn_rad: 0.5,
    };

    fn sample(now_s: f64) -> ProgressSample {
        ProgressSample {
            now_s,
            target: Some((1, 0)),
            path_finished: false,
            distance_to_target_m: Some(2.0),
            known_cells: None,
            localizing: false,
            heading_rad: 0.0,
            position_m: [0.0, 0.0],
        }
    }

    #[test]
    fn standing_still_is_a_stall_after_the_timeout_and_not_before() {
        let mut w = ProgressWatchdog::default();
        for i in 0..=100 {
            let t = f64::from(i) * 0.1;
            let v = w.observe(&sample(t), &LIMITS);
            if t < 10.0 - 1e-9 {
                assert_eq!(v, WatchdogVerdict::Progressing, "t = {t}");
            }
        }
        assert!(
            matches!(w.observe(&sample(10.1), &LIMITS), WatchdogVerdict::Stalled(s) if s >= 10.0)
        );
    }

    #[test]
    fn driving_towards_the_target_and_reaching_waypoints_are_progress() {
        let mut w = ProgressWatchdog::default();
        // Closing in by 5 cm a second: progress every 2 s, never a stall.
        for i in 0..300 {
            let t = f64::from(i) * 0.1;
            let mut s = sample(t);
            s.distance_to_target_m = Some(20.0 - 0.05 * t);
            assert_eq!(w.observe(&s, &LIMITS), WatchdogVerdict::Progressing);
        }
        assert!(w.report.longest_without_progress_s < 2.1);
        // A later waypoint of the same path at the same distance is progress too.
        let mut w = ProgressWatchdog::default();
        for i in 0..300 {
            let t = f64::from(i) * 0.1;
            let mut s = sample(t);
            s.target = Some((1, i as usize / 50));
            assert_eq!(w.observe(&s, &LIMITS), WatchdogVerdict::Progressing);
        }
    }

    #[test]
    fn a_new_path_every_tick_is_not_progress() {
        let mut w = ProgressWatchdog::default();
        let mut stalled = false;
        for i in 0..200 {
            let mut s = sample(f64::from(i) * 0.1);
            s.target = Some((i as u64 + 1, 0));
            stalled |= matches!(w.observe(&s, &LIMITS), WatchdogVerdict::Stalled(_));
        }
        assert!(stalled, "a replan loop without motion must stall");
    }

    #[test]
    fn new_cells_and_turning_while_localizing_are_progress() {
        let mut w = ProgressWatchdog::default();
        for i in 0..300 {
            let mut s = sample(f64::from(i) * 0.1);
            s.known_cells = Some(1000 + 5 * i as usize);
            assert_eq!(w.observe(&s, &LIMITS), WatchdogVerdict::Progressing);
        }
        let mut w = ProgressWatchdog::default();
        for i in 0..300 {
            let mut s = sample(f64::from(i) * 0.1);
            s.localizing = true;
            s.heading_rad = crate::geometry::wrap_angle(0.05 * f64::from(i));
            assert_eq!(w.observe(&s, &LIMITS), WatchdogVerdict::Progressing);
        }
        // Turning is not progress for a mission that should be driving.
        let mut w = ProgressWatchdog::default();
        let mut stalled = false;
        for i in 0..200 {
            let mut s = sample(f64::from(i) * 0.1);
            s.heading_rad = crate::geometry::wrap_angle(0.05 * f64::from(i));
            stalled |= matches!(w.observe(&s, &LIMITS), WatchdogVerdict::Stalled(_));
        }
        assert!(stalled);
    }

    #[test]
    fn recoveries_count_in_a_row_until_real_progress() {
        let mut w = ProgressWatchdog::default();
        w.observe(&sample(0.0), &LIMITS);
        w.recovering(10.0);
        w.recovering(20.0);
        assert_eq!(w.recoveries_in_a_row(), 2);
        let mut s = sample(21.0);
        s.path_finished = true;
        w.observe(&s, &LIMITS);
        assert_eq!(w.recoveries_in_a_row(), 0);
        assert_eq!(w.report.recoveries, 2);
    }

    /// A move driven to tell candidate poses apart (a straight 1.5 m at 0.12 m/s) is
    /// progress while localizing; the same drive back and forth over 5 cm is not.
    #[test]
    fn driving_a_move_while_localizing_is_progress_and_dithering_is_not() {
        let mut w = ProgressWatchdog::default();
        for i in 0..125 {
            let t = f64::from(i) * 0.1;
            let mut s = sample(t);
            s.localizing = true;
            s.distance_to_target_m = None;
            s.position_m = [0.012 * f64::from(i), 0.0];
            assert_eq!(
                w.observe(&s, &LIMITS),
                WatchdogVerdict::Progressing,
                "t = {t}"
            );
        }
        assert!(w.report.longest_without_progress_s < 1.0);
        let mut w = ProgressWatchdog::default();
        let mut stalled = false;
        for i in 0..200 {
            let mut s = sample(f64::from(i) * 0.1);
            s.localizing = true;
            s.distance_to_target_m = None;
            s.position_m = [0.05 * f64::from(i % 2), 0.0];
            stalled |= matches!(w.observe(&s, &LIMITS), WatchdogVerdict::Stalled(_));
        }
        assert!(stalled, "5 cm back and forth is not progress");
    }
}
