//! The MBot control board link: a thread that owns the serial port, decodes sensor frames,
//! and sends the velocity command at the control rate. It is also the safety layer: a
//! watchdog sends zero whenever the command or the sensor data is stale, a lost port is
//! reopened while nothing moves, and shutting down sends a zero command as the last frame.

use super::link_thread::{LinkThread, lock};
use super::mbot_serial::{
    DecoderStats, EncodersMsg, FrameDecoder, ImuMsg, MbotMessage, MotorCommandMsg, OdometryMsg,
    Timesync,
};
use super::port::{PortOpener, SerialStream, is_no_data};
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Link timing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MbotLinkConfig {
    /// Motor command period (the board's control rate).
    pub command_period: Duration,
    /// Zero the motors when the newest command or sensor frame is older than this.
    pub watchdog_timeout: Duration,
    /// Drop a partial frame after this long without bytes.
    pub frame_timeout: Duration,
    /// Wait between attempts to reopen a lost port.
    pub reconnect_period: Duration,
}

impl Default for MbotLinkConfig {
    fn default() -> Self {
        Self {
            command_period: Duration::from_millis(20),
            watchdog_timeout: Duration::from_millis(150),
            frame_timeout: Duration::from_millis(100),
            reconnect_period: Duration::from_secs(1),
        }
    }
}

/// What the link has received and done; a snapshot is cheap to take.
#[derive(Clone, Debug, Default)]
pub struct MbotStatus {
    /// Newest encoder frame and when it arrived.
    pub encoders: Option<(EncodersMsg, Instant)>,
    /// Encoder frames received.
    pub encoder_frames: u64,
    /// Newest IMU frame and when it arrived.
    pub imu: Option<(ImuMsg, Instant)>,
    /// IMU frames received.
    pub imu_frames: u64,
    /// Newest odometry frame from the board.
    pub odometry: Option<OdometryMsg>,
    /// Port open.
    pub connected: bool,
    /// Decoder counters (checksum errors, resyncs...).
    pub decoder: DecoderStats,
    /// Motor command frames written.
    pub commands_sent: u64,
    /// Times the watchdog zeroed the motors.
    pub watchdog_stops: u64,
    /// Watchdog holding the motors at zero now.
    pub watchdog_active: bool,
    /// Port losses.
    pub disconnects: u64,
    /// Last port error (kept after a reconnect, for the record).
    pub last_error: Option<String>,
    /// The link thread is running (false once it stopped, also after a panic).
    pub running: bool,
}

impl MbotStatus {
    /// Any frame decoded since the start.
    pub fn frames_seen(&self) -> bool {
        self.decoder.frames_ok > 0
    }
}

#[derive(Default)]
struct Shared {
    status: MbotStatus,
    command: Option<(f32, f32, Instant)>,
}

/// A running link. Dropping it stops the thread after a final zero command.
pub struct MbotLink {
    shared: Arc<Mutex<Shared>>,
    _thread: Option<LinkThread>,
}

/// A cheap handle for systems: read the status, set the command.
#[derive(Clone)]
pub struct MbotHandle {
    shared: Arc<Mutex<Shared>>,
}

impl MbotHandle {
    /// Wait until the first encoder frame arrives. Err names why not: interrupted by `stop`,
    /// or no data within `timeout` (with the port's last error).
    pub fn wait_for_data(
        &self,
        port: &str,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<(), String> {
        let waited = Instant::now();
        while self.status().encoders.is_none() {
            if stop() {
                return Err("interrupted while waiting for the MBot".into());
            }
            if waited.elapsed() > timeout {
                let why = self
                    .status()
                    .last_error
                    .unwrap_or_else(|| "no frames".into());
                return Err(format!(
                    "no data from the MBot on {port} within {:.1} s ({why})",
                    timeout.as_secs_f64()
                ));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(())
    }

    /// Latest status.
    pub fn status(&self) -> MbotStatus {
        lock(&self.shared).status.clone()
    }

    /// Set the body velocity command (m/s, rad/s); the link sends it every period while it
    /// stays fresh.
    pub fn set_velocity(&self, linear_m_s: f32, angular_rad_s: f32) {
        let safe = |v: f32| if v.is_finite() { v } else { 0.0 };
        lock(&self.shared).command = Some((safe(linear_m_s), safe(angular_rad_s), Instant::now()));
    }
}

impl MbotLink {
    /// Start the link thread; `open` is called to connect and again after a loss.
    pub fn spawn(mut open: PortOpener, config: MbotLinkConfig) -> Self {
        let shared = Arc::new(Mutex::new(Shared::default()));
        let thread = {
            let shared = shared.clone();
            LinkThread::spawn("mbot-link", move |stop| {
                run(&mut open, &config, &shared, stop)
            })
        };
        let thread = thread
            .map_err(|e| lock(&shared).status.last_error = Some(format!("no link thread: {e}")))
            .ok();
        Self {
            shared,
            _thread: thread,
        }
    }

    /// A handle for the schedule.
    pub fn handle(&self) -> MbotHandle {
        MbotHandle {
            shared: self.shared.clone(),
        }
    }

    /// Send a final zero command and stop the thread (dropping the link does the same).
    pub fn shutdown(self) {}
}

fn now_utime_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

fn motor_frame(linear: f32, angular: f32) -> Vec<u8> {
    MbotMessage::MotorCommand(MotorCommandMsg {
        utime_us: now_utime_us(),
        trans_v_m_s: linear,
        angular_v_rad_s: angular,
    })
    .encode()
}

/// Owns the open port; whatever ends the thread (a stop, a panic), its last frame is zero.
struct PortGuard<'a> {
    port: Option<Box<dyn SerialStream>>,
    shared: &'a Mutex<Shared>,
}

impl Drop for PortGuard<'_> {
    fn drop(&mut self) {
        if let Some(p) = self.port.as_mut() {
            let _ = p.write_all(&motor_frame(0.0, 0.0)).and_then(|()| p.flush());
            let mut s = lock(self.shared);
            s.status.commands_sent += 1;
            s.status.connected = false;
        }
        lock(self.shared).status.running = false;
    }
}

fn run(open: &mut PortOpener, config: &MbotLinkConfig, shared: &Mutex<Shared>, stop: &AtomicBool) {
    lock(shared).status.running = true;
    let mut guard = PortGuard { port: None, shared };
    let port = &mut guard.port;
    let mut decoder = FrameDecoder::new();
    let mut last_open_attempt: Option<Instant> = None;
    let mut last_timesync = Instant::now();
    let mut last_command_sent = Instant::now();
    let mut last_byte = Instant::now();
    let mut buf = [0u8; 512];
    while !stop.load(Ordering::SeqCst) {
        let Some(p) = port.as_mut() else {
            let due = last_open_attempt.is_none_or(|t| t.elapsed() >= config.reconnect_period);
            if !due {
                std::thread::sleep(Duration::from_millis(10));
                continue;
            }
            last_open_attempt = Some(Instant::now());
            match open() {
                Ok(mut p) => {
                    // The board runs nothing until its first timesync; start it and stop it.
                    let mut hello = MbotMessage::Timesync(Timesync {
                        utime_us: now_utime_us(),
                    })
                    .encode();
                    hello.extend(motor_frame(0.0, 0.0));
                    if p.write_all(&hello).and_then(|()| p.flush()).is_ok() {
                        tracing::info!("mbot: connected");
                        decoder = FrameDecoder::new();
                        last_timesync = Instant::now();
                        let mut s = lock(shared);
                        s.status.connected = true;
                        *port = Some(p);
                    }
                }
                Err(e) => {
                    let message = e.to_string();
                    let mut s = lock(shared);
                    if s.status.last_error.as_deref() != Some(&message) {
                        tracing::error!("mbot: cannot open the port: {message}; retrying");
                    }
                    s.status.last_error = Some(message);
                }
            }
            continue;
        };
        let mut lost: Option<String> = None;
        match p.read(&mut buf) {
            // A serial port that was hung up reads as end of file, at once and forever.
            Ok(0) => lost = Some("port hung up".into()),
            Ok(n) => {
                last_byte = Instant::now();
                let messages = decoder.push(buf.get(..n).unwrap_or(&[]));
                absorb(shared, messages, &decoder);
            }
            Err(e) if is_no_data(&e) => {}
            Err(e) => lost = Some(e.to_string()),
        }
        if decoder.has_partial() && last_byte.elapsed() > config.frame_timeout {
            let messages = decoder.expire_partial();
            absorb(shared, messages, &decoder);
        }
        // Command, or zero when the command or the sensor data is stale.
        if lost.is_none() && last_command_sent.elapsed() >= config.command_period {
            let frame = {
                let mut s = lock(shared);
                let sensors_fresh = s
                    .status
                    .encoders
                    .as_ref()
                    .is_some_and(|(_, t)| t.elapsed() <= config.watchdog_timeout);
                let command = s
                    .command
                    .filter(|(_, _, t)| t.elapsed() <= config.watchdog_timeout);
                let (frame, stopped) = match command {
                    Some((v, w, _)) if sensors_fresh => (motor_frame(v, w), false),
                    _ => (motor_frame(0.0, 0.0), true),
                };
                if stopped && !s.status.watchdog_active && s.command.is_some() {
                    s.status.watchdog_stops += 1;
                    tracing::warn!(
                        "mbot: watchdog: {} stale, motors zeroed",
                        if sensors_fresh {
                            "command"
                        } else {
                            "sensor data"
                        }
                    );
                }
                s.status.watchdog_active = stopped;
                frame
            };
            match p.write_all(&frame).and_then(|()| p.flush()) {
                Ok(()) => {
                    last_command_sent = Instant::now();
                    lock(shared).status.commands_sent += 1;
                }
                Err(e) => lost = Some(e.to_string()),
            }
        }
        if lost.is_none() && last_timesync.elapsed() >= Duration::from_secs(1) {
            let frame = MbotMessage::Timesync(Timesync {
                utime_us: now_utime_us(),
            })
            .encode();
            if let Err(e) = p.write_all(&frame) {
                lost = Some(e.to_string());
            }
            last_timesync = Instant::now();
        }
        if let Some(message) = lost {
            tracing::error!("mbot: port lost: {message}; the robot stays stopped until it is back");
            *port = None;
            let mut s = lock(shared);
            s.status.connected = false;
            s.status.disconnects += 1;
            s.status.last_error = Some(message);
            // Nothing commanded before the loss is sent after it: a new command must come.
            s.command = None;
            s.status.encoders = None;
        }
    }
    // Dropping the guard sends the last frame: zero.
}

fn absorb(shared: &Mutex<Shared>, messages: Vec<MbotMessage>, decoder: &FrameDecoder) {
    let now = Instant::now();
    let mut s = lock(shared);
    for message in messages {
        match message {
            MbotMessage::Encoders(e) => {
                s.status.encoders = Some((e, now));
                s.status.encoder_frames += 1;
            }
            MbotMessage::Imu(i) => {
                s.status.imu = Some((i, now));
                s.status.imu_frames += 1;
            }
            MbotMessage::Odometry(o) => s.status.odometry = Some(o),
            _ => {}
        }
    }
    s.status.decoder = *decoder.stats();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::mbot_serial::EncodersMsg;
    use crate::hardware::port::MemoryPort;
    use std::io::{ErrorKind, Read};

    /// An in-memory board connection: the test feeds `inbox`, the link's frames land in
    /// `written`; after `fail_after_writes` writes the "cable is pulled".
    #[derive(Default)]
    struct Wire {
        inbox: Vec<u8>,
        written: Vec<u8>,
        writes: usize,
        fail_after_writes: Option<usize>,
    }

    impl Read for Wire {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            if self.fail_after_writes.is_some_and(|n| self.writes >= n) {
                return Err(std::io::Error::new(ErrorKind::BrokenPipe, "unplugged"));
            }
            if self.inbox.is_empty() {
                return Err(std::io::Error::new(ErrorKind::TimedOut, "no data"));
            }
            let n = buf.len().min(self.inbox.len());
            buf[..n].copy_from_slice(&self.inbox[..n]);
            self.inbox.drain(..n);
            Ok(n)
        }
    }

    impl Write for Wire {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if self.fail_after_writes.is_some_and(|n| self.writes >= n) {
                return Err(std::io::Error::new(ErrorKind::BrokenPipe, "unplugged"));
            }
            self.writes += 1;
            self.written.extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    type FakePort = MemoryPort<Wire>;

    fn motor_commands(bytes: &[u8]) -> Vec<(f32, f32)> {
        FrameDecoder::new()
            .push(bytes)
            .into_iter()
            .filter_map(|m| match m {
                MbotMessage::MotorCommand(c) => Some((c.trans_v_m_s, c.angular_v_rad_s)),
                _ => None,
            })
            .collect()
    }

    fn encoder_frame(ticks: i64) -> Vec<u8> {
        MbotMessage::Encoders(EncodersMsg {
            utime_us: 1,
            left_ticks: ticks,
            right_ticks: ticks,
            left_delta: 0,
            right_delta: 0,
        })
        .encode()
    }

    fn wait(mut cond: impl FnMut() -> bool) {
        let deadline = Instant::now() + Duration::from_secs(3);
        while !cond() {
            assert!(Instant::now() < deadline, "timed out");
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    #[test]
    fn lost_port_is_reported_and_reopened_and_restarts_from_a_stop() {
        let first = FakePort::new(Wire::default());
        first.device().fail_after_writes = Some(30);
        let second = FakePort::new(Wire::default());
        let ports = Arc::new(Mutex::new(vec![second.clone(), first.clone()]));
        let opener_ports = ports.clone();
        let link = MbotLink::spawn(
            Box::new(move || {
                let p = opener_ports
                    .lock()
                    .map_err(|_| std::io::Error::other("poisoned"))?
                    .pop()
                    .ok_or_else(|| std::io::Error::other("no more ports"))?;
                Ok(Box::new(p) as Box<dyn SerialStream>)
            }),
            MbotLinkConfig {
                reconnect_period: Duration::from_millis(50),
                ..MbotLinkConfig::default()
            },
        );
        let handle = link.handle();
        // Feed sensor frames on whichever wire is live and keep commanding motion.
        let feeding = Arc::new(AtomicBool::new(true));
        let feeder = {
            let (first, second, feeding, handle) = (
                first.clone(),
                second.clone(),
                feeding.clone(),
                handle.clone(),
            );
            std::thread::spawn(move || {
                let mut ticks = 0;
                while feeding.load(Ordering::SeqCst) {
                    ticks += 10;
                    for wire in [&first, &second] {
                        wire.device().inbox.extend(encoder_frame(ticks));
                    }
                    handle.set_velocity(0.2, 0.0);
                    std::thread::sleep(Duration::from_millis(20));
                }
            })
        };
        wait(|| handle.status().disconnects == 1);
        let lost = handle.status();
        assert!(
            lost.last_error
                .as_deref()
                .is_some_and(|e| e.contains("unplugged")),
            "{lost:?}"
        );
        let before_loss = motor_commands(&first.device().written);
        assert!(
            before_loss.iter().any(|&(v, _)| v == 0.2),
            "drove before the loss"
        );
        wait(|| handle.status().connected && motor_commands(&second.device().written).len() > 5);
        let after = motor_commands(&second.device().written);
        // The first frame on the new connection is the stop sent at connect.
        assert_eq!(after.first(), Some(&(0.0, 0.0)));
        feeding.store(false, Ordering::SeqCst);
        let _ = feeder.join();
        link.shutdown();
        let all = motor_commands(&second.device().written);
        assert_eq!(all.last(), Some(&(0.0, 0.0)), "zero is the last frame");
    }

    #[test]
    fn stale_command_is_replaced_by_zero() {
        let port = FakePort::new(Wire::default());
        let opener_port = port.clone();
        let link = MbotLink::spawn(
            Box::new(move || Ok(Box::new(opener_port.clone()) as Box<dyn SerialStream>)),
            MbotLinkConfig::default(),
        );
        let handle = link.handle();
        let stop = Arc::new(AtomicBool::new(false));
        let feeder = {
            let (port, stop) = (port.clone(), stop.clone());
            std::thread::spawn(move || {
                while !stop.load(Ordering::SeqCst) {
                    port.device().inbox.extend(encoder_frame(0));
                    std::thread::sleep(Duration::from_millis(20));
                }
            })
        };
        wait(|| handle.status().encoders.is_some());
        handle.set_velocity(0.3, 0.5);
        std::thread::sleep(Duration::from_millis(60));
        let sent = motor_commands(&port.device().written);
        assert!(sent.contains(&(0.3, 0.5)), "{sent:?}");
        // No new command for longer than the watchdog: zeros follow.
        std::thread::sleep(Duration::from_millis(300));
        let sent = motor_commands(&port.device().written);
        assert_eq!(sent.last(), Some(&(0.0, 0.0)));
        assert!(handle.status().watchdog_stops >= 1);
        stop.store(true, Ordering::SeqCst);
        let _ = feeder.join();
        link.shutdown();
    }
}
