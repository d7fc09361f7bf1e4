//! Record stage: the trajectory file and run statistics.

use crate::components::*;
use crate::geometry::Pose2;
use crate::resources::Clock;
use bevy_ecs::prelude::*;
use std::io::Write;

/// The trajectory file's header, exactly.
pub const TRAJECTORY_HEADER: &str =
    "t,true_x,true_y,true_theta,est_x,est_y,est_theta,odom_x,odom_y,odom_theta";

/// Streams one trajectory row per tick, flushed every 50 rows (one second at 50 Hz), so a run
/// that is killed outright loses at most its last second; a normal end, Ctrl-C or SIGTERM
/// flushes everything. The first write error is kept and reported, later rows are dropped.
///
/// The truth columns are the platform's: a simulator hands this tick's true pose in
/// ([`TrajectoryRecorder::truth_columns`]) before the row is written; elsewhere they stay
/// empty. The recorder only writes it out: nothing reads the truth back from it.
#[derive(Resource)]
pub struct TrajectoryRecorder {
    writer: Box<dyn Write + Send + Sync>,
    /// The true pose for the next row, if the platform has one.
    truth: Option<Pose2>,
    /// The first write error, if any.
    pub error: Option<String>,
    /// Rows written.
    pub rows: u64,
}

impl TrajectoryRecorder {
    /// A recorder that writes the header now.
    pub fn new(mut writer: Box<dyn Write + Send + Sync>) -> Self {
        let error = writeln!(writer, "{TRAJECTORY_HEADER}")
            .err()
            .map(|e| e.to_string());
        Self {
            writer,
            truth: None,
            error,
            rows: 0,
        }
    }

    /// The true pose for this tick's row (the simulator's, in Record before
    /// [`record_system`]).
    pub fn truth_columns(&mut self, truth: Pose2) {
        self.truth = Some(truth);
    }

    /// A recorder that discards everything (benchmarks).
    pub fn discard() -> Self {
        Self::new(Box::new(std::io::sink()))
    }

    /// Flush buffered rows.
    pub fn flush(&mut self) -> Result<(), String> {
        if let Some(e) = &self.error {
            return Err(e.clone());
        }
        self.writer.flush().map_err(|e| e.to_string())
    }

    fn write_row(&mut self, t: f64, est: Pose2, odom: Pose2) {
        let truth = self.truth.take();
        if self.error.is_some() {
            return;
        }
        let truth = truth.map_or_else(
            || ",,".to_string(),
            |p| format!("{:.6},{:.6},{:.6}", p.x_m, p.y_m, p.theta_rad),
        );
        let result = writeln!(
            self.writer,
            "{t:.3},{truth},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6}",
            est.x_m, est.y_m, est.theta_rad, odom.x_m, odom.y_m, odom.theta_rad
        );
        match result {
            Ok(()) => {
                self.rows += 1;
                if self.rows.is_multiple_of(50)
                    && let Err(e) = self.writer.flush()
                {
                    self.error = Some(e.to_string());
                }
            }
            Err(e) => self.error = Some(e.to_string()),
        }
    }
}

/// Totals of a run.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq)]
pub struct RunStats {
    /// Ticks recorded.
    pub ticks: u64,
    /// Path length of the odometry pose, m.
    pub odometry_distance_m: f64,
    /// Lidar revolutions received.
    pub lidar_scans: u64,
    last_odometry: Option<Pose2>,
}

/// Write this tick's row and update the totals. The truth columns hold what the platform
/// handed in this tick (only a simulator has a truth).
pub fn record_system(
    clock: Res<Clock>,
    mut recorder: ResMut<TrajectoryRecorder>,
    mut stats: ResMut<RunStats>,
    query: Query<(&EstimatedPose, &OdometryPose, &LidarScan), With<Robot>>,
) {
    for (estimate, odometry, scan) in &query {
        stats.lidar_scans = scan.sequence;
        recorder.write_row(clock.now_s, estimate.0, odometry.0);
        if let Some(last) = stats.last_odometry {
            stats.odometry_distance_m += last.distance_to(&odometry.0);
        }
        stats.last_odometry = Some(odometry.0);
    }
    stats.ticks += 1;
}
