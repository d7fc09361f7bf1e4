//! The real control board as a [`VelocityRig`] for `botlab calibrate --port`.

use super::board::{BoardChoice, BoardGeneration};
use super::mbot_link::{MbotHandle, MbotLink, MbotLinkConfig};
use super::port::serial_opener;
use crate::calibration::VelocityRig;
use crate::config::{ConfigSet, EncoderSpec};
use std::time::{Duration, Instant};

/// The MBot link, driven step by step.
pub struct LinkRig<'a> {
    link: Option<MbotLink>,
    handle: MbotHandle,
    board: BoardGeneration,
    encoder: EncoderSpec,
    period: Duration,
    started: Instant,
    stop: &'a dyn Fn() -> bool,
}

impl<'a> LinkRig<'a> {
    /// Open `port`, detect the board (refusing one `board` excludes) and wait up to 3 s for
    /// the first encoder frame.
    pub fn connect(
        port: &str,
        board: BoardChoice,
        configs: &ConfigSet,
        stop: &'a dyn Fn() -> bool,
    ) -> Result<Self, String> {
        let period = Duration::from_secs_f64(configs.robot.control_period_s());
        let link = MbotLink::spawn(
            serial_opener(port.to_string(), 115_200),
            MbotLinkConfig {
                command_period: period,
                watchdog_timeout: Duration::from_secs_f64(configs.control.sensor_timeout_s),
                board,
                ..MbotLinkConfig::default()
            },
        );
        let handle = link.handle();
        let board = match handle.wait_for_data(port, Duration::from_secs(3), stop) {
            Ok(board) => board,
            Err(why) => {
                link.shutdown();
                return Err(why);
            }
        };
        Ok(Self {
            link: Some(link),
            handle,
            board,
            encoder: *board.encoder(&configs.robot.encoders),
            period,
            started: Instant::now(),
            stop,
        })
    }

    /// The detected firmware generation.
    pub fn board(&self) -> BoardGeneration {
        self.board
    }

    /// Stop the robot (zero is the last frame) and close the link.
    pub fn shutdown(mut self) {
        if let Some(link) = self.link.take() {
            link.shutdown();
        }
    }
}

impl VelocityRig for LinkRig<'_> {
    fn drive(&mut self, linear_m_s: f64, angular_rad_s: f64, seconds: f64) -> Result<(), String> {
        let until = Instant::now() + Duration::from_secs_f64(seconds.max(0.0));
        while Instant::now() < until {
            if (self.stop)() {
                self.handle.set_velocity(0.0, 0.0);
                return Err("interrupted".into());
            }
            // Refresh the command so the link's watchdog keeps it alive.
            self.handle
                .set_velocity(linear_m_s as f32, angular_rad_s as f32);
            let status = self.handle.status();
            if !status.connected {
                return Err(status.last_error.unwrap_or_else(|| "port lost".into()));
            }
            std::thread::sleep(
                self.period
                    .min(until.saturating_duration_since(Instant::now())),
            );
        }
        Ok(())
    }

    fn encoders(&mut self) -> Result<(i64, i64, f64), String> {
        let status = self.handle.status();
        let (e, received) = status.encoders.ok_or("no encoder data")?;
        if received.elapsed() > Duration::from_millis(200) {
            return Err("encoder data stale".into());
        }
        // The board's own timestamps are steadier than our receive times.
        let t = if e.utime_us > 0 {
            e.utime_us as f64 * 1e-6
        } else {
            received
                .saturating_duration_since(self.started)
                .as_secs_f64()
        };
        Ok((e.left_ticks, e.right_ticks, t))
    }

    fn encoder(&self) -> EncoderSpec {
        self.encoder
    }

    fn board_position(&mut self) -> Option<(f64, f64)> {
        self.handle
            .status()
            .odometry
            .map(|o| (f64::from(o.x_m), f64::from(o.y_m)))
    }
}
