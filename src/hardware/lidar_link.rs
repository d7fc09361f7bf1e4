//! The RPLidar link: a thread that starts the lidar, reads whole revolutions, stamps them
//! and hands the newest to the schedule; it restarts the lidar when data stops or the port
//! is lost.

use super::link_thread::{LinkThread, lock};
use super::port::{PortOpener, SerialStream};
use super::rplidar::{DriverConfig, Revolution, RplidarDriver, wrap_angle};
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
        let status = Arc::new(Mutex::new(LidarStatus::default()));
        let thread = {
            let status = status.clone();
            LinkThread::spawn("lidar-link", move |stop| {
                run(&mut open, mount_yaw_rad, spin_up, &status, stop)
            })
        };
        let thread = thread
            .map_err(|e| lock(&status).last_error = Some(format!("no link thread: {e}")))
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

/// CW angle of a robot-frame sample, for spreading its acquisition time over the revolution.
pub fn clockwise_fraction(angle_rad: f32, mount_yaw_rad: f32) -> f64 {
    let cw = f64::from(wrap_angle(mount_yaw_rad - angle_rad));
    cw.rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU
}
