//! The RPLidar link: a thread that starts the lidar, reads whole revolutions, stamps them
//! and hands the newest to the schedule; it restarts the lidar when data stops or the port
//! is lost.

use super::link_thread::{LinkThread, lock};
use super::port::{PortOpener, SerialStream};
use super::rplidar::{DriverConfig, Revolution, RplidarDriver};
use crate::components::LidarScan;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A revolution and when its last sample arrived.
#[derive(Clone, Debug)]
pub struct StampedRevolution {
    /// The samples, robot frame.
    pub revolution: Revolution,
    /// Arrival of the revolution's end.
    pub received: Instant,
    /// Counts revolutions since start.
    pub sequence: u64,
}

/// What the lidar link has.
#[derive(Clone, Debug, Default)]
pub struct LidarStatus {
    /// Newest revolution.
    pub latest: Option<StampedRevolution>,
    /// Scanning now.
    pub scanning: bool,
    /// Restarts after a loss or a stall.
    pub restarts: u64,
    /// Last error.
    pub last_error: Option<String>,
    /// The link thread is running (false once it ended, also after a panic).
    pub running: bool,
}

/// Clears `running` however the thread ends.
struct RunningGuard<'a>(&'a Mutex<LidarStatus>);

impl Drop for RunningGuard<'_> {
    fn drop(&mut self) {
        let mut s = lock(self.0);
        s.running = false;
        s.scanning = false;
    }
}

/// A running lidar link; dropping it stops the lidar (STOP, motor off).
pub struct LidarLink {
    status: Arc<Mutex<LidarStatus>>,
    _thread: Option<LinkThread>,
}

/// A cheap handle for systems.
#[derive(Clone)]
pub struct LidarHandle {
    status: Arc<Mutex<LidarStatus>>,
}

impl LidarHandle {
    /// Latest status.
    pub fn status(&self) -> LidarStatus {
        lock(&self.status).clone()
    }
}

/// A motor line on a port that may not have one (a pseudo-terminal has no DTR).
struct DtrMotor(Option<Box<dyn SerialStream>>);

impl LidarLink {
    /// Start the link; `mount_yaw_rad` turns the lidar's clockwise angles into the robot frame.
    pub fn spawn(mut open: PortOpener, mount_yaw_rad: f32, spin_up: Duration) -> Self {
        // Running from the start: the schedule must not see a link that has not begun yet
        // as one that ended.
        let status = Arc::new(Mutex::new(LidarStatus {
            running: true,
            ..LidarStatus::default()
        }));
        let thread = {
            let status = status.clone();
            LinkThread::spawn("lidar-link", move |stop| {
                let _running = RunningGuard(&status);
                run(&mut open, mount_yaw_rad, spin_up, &status, stop)
            })
        };
        let thread = thread
            .map_err(|e| {
                let mut s = lock(&status);
                s.last_error = Some(format!("no link thread: {e}"));
                s.running = false;
            })
            .ok();
        Self {
            status,
            _thread: thread,
        }
    }

    /// A handle for the schedule.
    pub fn handle(&self) -> LidarHandle {
        LidarHandle {
            status: self.status.clone(),
        }
    }

    /// Stop the lidar (STOP, motor off) and the thread; dropping the link does the same.
    pub fn shutdown(self) {}
}

fn run(
    open: &mut PortOpener,
    mount_yaw_rad: f32,
    spin_up: Duration,
    status: &Mutex<LidarStatus>,
    stop: &AtomicBool,
) {
    let config = DriverConfig {
        motor_spin_up: spin_up,
        mount_yaw_rad,
        ..DriverConfig::default()
    };
    let mut sequence = 0;
    let mut first = true;
    while !stop.load(Ordering::SeqCst) {
        if !first {
            // Reconnect period (the reference driver retries every 2 s).
            for _ in 0..20 {
                if stop.load(Ordering::SeqCst) {
                    return;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
            lock(status).restarts += 1;
        }
        first = false;
        let port = match open() {
            Ok(p) => p,
            Err(e) => {
                report(status, format!("cannot open the lidar port: {e}"));
                continue;
            }
        };
        let motor = DtrMotor(port.try_clone_stream());
        let mut driver = RplidarDriver::with_motor_line(port, motor, config);
        match driver.start() {
            Ok(report) => tracing::info!(
                "lidar: model {:#04x} firmware {}.{} health {:?}; motor line: {:?}",
                report.info.model,
                report.info.firmware_major,
                report.info.firmware_minor,
                report.health.status,
                report.motor
            ),
            Err(e) => {
                report(status, format!("lidar start failed: {e}"));
                continue;
            }
        }
        lock(status).scanning = true;
        while !stop.load(Ordering::SeqCst) {
            match driver.read_revolutions() {
                Ok(revolutions) if revolutions.is_empty() => {
                    // Normally the read waited for the port's timeout; a hung-up port returns
                    // at once, and this keeps that from spinning a core until NoData.
                    std::thread::sleep(Duration::from_millis(2));
                }
                Ok(revolutions) => {
                    let now = Instant::now();
                    if let Some(revolution) = revolutions.into_iter().last() {
                        sequence += 1;
                        lock(status).latest = Some(StampedRevolution {
                            revolution,
                            received: now,
                            sequence,
                        });
                    }
                }
                Err(e) => {
                    report(status, format!("lidar: {e}; restarting"));
                    break;
                }
            }
        }
        lock(status).scanning = false;
        let _ = driver.shutdown();
    }
}

fn report(status: &Mutex<LidarStatus>, message: String) {
    tracing::error!("{message}");
    let mut s = lock(status);
    s.scanning = false;
    s.last_error = Some(message);
}

impl super::rplidar::MotorLine for DtrMotor {
    fn set_motor(&mut self, on: bool) -> Result<(), String> {
        match self.0.as_mut() {
            Some(port) => port.set_dtr(super::rplidar::dtr_level_for_motor(on)),
            None => Err("no motor-control line".into()),
        }
    }
}

/// The `LidarScan` of one revolution (see the scan contract on `LidarScan`): every node in
/// acquisition order, no-returns as 0.0 with their quality, and each beam's time from the
/// device's timing. The A1 measures at a constant sample rate and streams the nodes as it
/// measures them, so the nodes spread evenly by arrival order over the revolution's period:
/// with `n` nodes, the last one was measured one sample (`period_s / n`) before the next
/// revolution's start node completed it at `end_s`, and node `i` `n - i` samples before.
pub fn revolution_scan(
    revolution: &Revolution,
    end_s: f64,
    period_s: f64,
    sequence: u64,
) -> LidarScan {
    let samples = &revolution.samples;
    let n = samples.len();
    let sample_s = if period_s.is_finite() && period_s > 0.0 && n > 0 {
        period_s / n as f64
    } else {
        0.0
    };
    LidarScan {
        ranges_m: samples.iter().map(|s| s.range_m).collect(),
        angles_rad: samples.iter().map(|s| s.angle_rad).collect(),
        quality: samples.iter().map(|s| s.quality).collect(),
        times_s: (0..n).map(|i| end_s - (n - i) as f64 * sample_s).collect(),
        sequence,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::rplidar::LidarSample;

    #[test]
    fn beam_times_spread_by_arrival_over_the_period() {
        let revolution = Revolution {
            samples: (0..4)
                .map(|i| LidarSample {
                    angle_rad: -0.5 * i as f32,
                    range_m: if i == 2 { 0.0 } else { 1.0 },
                    quality: 10 * i as u8,
                })
                .collect(),
        };
        let scan = revolution_scan(&revolution, 10.0, 0.2, 7);
        assert_eq!(scan.check_contract(), Ok(()));
        assert_eq!(scan.times_s, [9.8, 9.85, 9.9, 9.95]);
        assert_eq!(scan.ranges_m, [1.0, 1.0, 0.0, 1.0]);
        assert_eq!(scan.quality, [0, 10, 20, 30]);
        assert_eq!(scan.sequence, 7);
        // A nonsense period gives one instant for all, never a panic or NaN.
        let scan = revolution_scan(&revolution, 10.0, f64::NAN, 8);
        assert!(scan.times_s.iter().all(|&t| t == 10.0));
        assert!(revolution_scan(&Revolution::default(), 1.0, 0.2, 1).is_empty());
    }
}
