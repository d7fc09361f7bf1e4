//! The MBot control board link: a thread that owns the serial port, decodes sensor frames,
//! and sends the velocity command at the control rate. It is also the safety layer: a
//! watchdog sends zero whenever the command or the sensor data is stale, a lost port is
//! reopened while nothing moves, and shutting down sends a zero command as the last frame.

use super::board::{BoardChoice, BoardGeneration, GenerationDetector, KeepAlive};
use super::link_thread::{LinkThread, lock};
use super::mbot_frame::{AnyTopic, DecodeError, DecoderStats, FrameDecoderOf, RawFrame};
use super::mbot_reading::{BoardReading, EncoderReading, ImuReading, OdometryReading};
use super::mbot_serial::MbotMessage;
use super::mbot_serial_current::CurrentMessage;
use super::port::{PortOpener, SerialStream, is_no_data};
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Link timing and which board to expect.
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
    /// `--board`: detect the firmware generation, or refuse any but one.
    pub board: BoardChoice,
}

impl Default for MbotLinkConfig {
    fn default() -> Self {
        Self {
            command_period: Duration::from_millis(20),
            watchdog_timeout: Duration::from_millis(150),
            frame_timeout: Duration::from_millis(100),
            reconnect_period: Duration::from_secs(1),
            board: BoardChoice::Auto,
        }
    }
}

/// What the link has received and done; a snapshot is cheap to take.
#[derive(Clone, Debug, Default)]
pub struct MbotStatus {
    /// The board's firmware generation, once detected on this connection.
    pub generation: Option<BoardGeneration>,
    /// Why the link refuses to command this board (wrong `--board`, unrecognised stream).
    pub board_error: Option<String>,
    /// Newest encoder frame and when it arrived.
    pub encoders: Option<(EncoderReading, Instant)>,
    /// Encoder frames received.
    pub encoder_frames: u64,
    /// Newest IMU frame and when it arrived.
    pub imu: Option<(ImuReading, Instant)>,
    /// IMU frames received.
    pub imu_frames: u64,
    /// Newest odometry frame from the board.
    pub odometry: Option<OdometryReading>,
    /// Port open.
    pub connected: bool,
    /// Decoder counters (checksum errors, resyncs...).
    pub decoder: DecoderStats,
    /// Motor command frames written.
    pub commands_sent: u64,
    /// Timesync frames written.
    pub timesyncs_sent: u64,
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
    /// Wait until the board's generation is known and its first encoder frame arrived. Err
    /// names why not: interrupted by `stop`, a board the link refuses, or no data within
    /// `timeout` (with the port's last error).
    pub fn wait_for_data(
        &self,
        port: &str,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<BoardGeneration, String> {
        let waited = Instant::now();
        loop {
            let status = self.status();
            if let Some(why) = status.board_error {
                return Err(format!("{port}: {why}"));
            }
            if let (Some(generation), Some(_)) = (status.generation, status.encoders) {
                return Ok(generation);
            }
            if stop() {
                return Err("interrupted while waiting for the MBot".into());
            }
            if waited.elapsed() > timeout {
                let why = match (status.generation, status.last_error) {
                    (Some(g), _) => format!("a {g} board, but no encoder frames"),
                    (None, Some(e)) => e,
                    (None, None) if status.decoder.frames_ok > 0 => {
                        "frames arrived, none that names the firmware generation".into()
                    }
                    (None, None) => "no frames".into(),
                };
                return Err(format!(
                    "no data from the MBot on {port} within {:.1} s ({why})",
                    timeout.as_secs_f64()
                ));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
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
        // Running from the start: the schedule must not see a link that has not begun yet
        // as one that ended (`LinkHealth` would call it stopped and fail the mission).
        let mut initial = Shared::default();
        initial.status.running = true;
        let shared = Arc::new(Mutex::new(initial));
        let thread = {
            let shared = shared.clone();
            LinkThread::spawn("mbot-link", move |stop| {
                run(&mut open, &config, &shared, stop)
            })
        };
        let thread = thread
            .map_err(|e| {
                let mut s = lock(&shared);
                s.status.last_error = Some(format!("no link thread: {e}"));
                s.status.running = false;
            })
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

/// Owns the open port; whatever ends the thread (a stop, a panic), its last frame is zero
/// (in the board's own language: nothing is sent to a board whose generation is unknown).
struct PortGuard<'a> {
    port: Option<Box<dyn SerialStream>>,
    shared: &'a Mutex<Shared>,
}

impl Drop for PortGuard<'_> {
    fn drop(&mut self) {
        let generation = {
            let s = lock(self.shared);
            s.status
                .generation
                .filter(|_| s.status.board_error.is_none())
        };
        if let Some(p) = self.port.as_mut() {
            if let Some(g) = generation {
                let zero = g.velocity_frame(now_utime_us(), 0.0, 0.0);
                let _ = p.write_all(&zero).and_then(|()| p.flush());
                lock(self.shared).status.commands_sent += 1;
            }
            lock(self.shared).status.connected = false;
        }
        lock(self.shared).status.running = false;
    }
}

/// Per-connection protocol state.
struct Session {
    decoder: FrameDecoderOf<AnyTopic>,
    detector: GenerationDetector,
    /// Frames the generation's decoder refused (unknown topic, wrong size), on top of the
    /// framing counters.
    refused: DecoderStats,
}

impl Session {
    fn new() -> Self {
        Self {
            decoder: FrameDecoderOf::new(),
            detector: GenerationDetector::default(),
            refused: DecoderStats::default(),
        }
    }

    fn stats(&self) -> DecoderStats {
        let mut d = *self.decoder.stats();
        d.frames_ok = d
            .frames_ok
            .saturating_sub(self.refused.unknown_topic + self.refused.wrong_length);
        d.unknown_topic += self.refused.unknown_topic;
        d.wrong_length += self.refused.wrong_length;
        d
    }
}

fn run(open: &mut PortOpener, config: &MbotLinkConfig, shared: &Mutex<Shared>, stop: &AtomicBool) {
    lock(shared).status.running = true;
    let mut guard = PortGuard { port: None, shared };
    let port = &mut guard.port;
    let mut session = Session::new();
    let mut last_open_attempt: Option<Instant> = None;
    let clock = Instant::now();
    // Until the generation is known, sync at the faster (current-board) rate.
    let mut keep_alive = KeepAlive::new(BoardGeneration::Current.timesync_period());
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
                    // The current board talks only while DTR is asserted; a pty has no DTR.
                    let _ = p.set_dtr(true);
                    // Both generations start streaming on a timesync, and nothing else may
                    // be sent until the stream names the generation.
                    let hello = BoardGeneration::Current.timesync_frame(now_utime_us());
                    if p.write_all(&hello).and_then(|()| p.flush()).is_ok() {
                        tracing::info!(
                            "mbot: connected; waiting for the board to name its firmware"
                        );
                        session = Session::new();
                        keep_alive = KeepAlive::new(BoardGeneration::Current.timesync_period());
                        keep_alive.sent(clock.elapsed());
                        let mut s = lock(shared);
                        s.status.connected = true;
                        s.status.generation = None;
                        s.status.timesyncs_sent += 1;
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
        let mut frames = Vec::new();
        match p.read(&mut buf) {
            // A serial port that was hung up reads as end of file, at once and forever.
            Ok(0) => lost = Some("port hung up".into()),
            Ok(n) => {
                last_byte = Instant::now();
                frames = session.decoder.push(buf.get(..n).unwrap_or(&[]));
            }
            Err(e) if is_no_data(&e) => {}
            Err(e) => lost = Some(e.to_string()),
        }
        if session.decoder.has_partial() && last_byte.elapsed() > config.frame_timeout {
            frames.extend(session.decoder.expire_partial());
        }
        let newly_detected = absorb(shared, config.board, &mut session, frames);
        if let Some(g) = newly_detected {
            keep_alive.set_period(g.timesync_period());
            // First command on this connection: stop, in the board's own language.
            match p
                .write_all(&g.velocity_frame(now_utime_us(), 0.0, 0.0))
                .and_then(|()| p.flush())
            {
                Ok(()) => {
                    last_command_sent = Instant::now();
                    lock(shared).status.commands_sent += 1;
                }
                Err(e) => lost = Some(e.to_string()),
            }
        }
        let generation = {
            let s = lock(shared);
            s.status
                .generation
                .filter(|_| s.status.board_error.is_none())
        };
        // Command, or zero when the command or the sensor data is stale.
        if let Some(g) = generation
            && lost.is_none()
            && last_command_sent.elapsed() >= config.command_period
        {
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
                let ((v, w), stopped) = match command {
                    Some((v, w, _)) if sensors_fresh => ((v, w), false),
                    _ => ((0.0, 0.0), true),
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
                g.velocity_frame(now_utime_us(), v, w)
            };
            match p.write_all(&frame).and_then(|()| p.flush()) {
                Ok(()) => {
                    last_command_sent = Instant::now();
                    lock(shared).status.commands_sent += 1;
                }
                Err(e) => lost = Some(e.to_string()),
            }
        }
        if lost.is_none() && keep_alive.due(clock.elapsed()) {
            // Same bytes in both generations.
            let frame = BoardGeneration::Current.timesync_frame(now_utime_us());
            match p.write_all(&frame).and_then(|()| p.flush()) {
                Ok(()) => lock(shared).status.timesyncs_sent += 1,
                Err(e) => lost = Some(e.to_string()),
            }
            keep_alive.sent(clock.elapsed());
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
            // A reconnected port may be another board: detect again.
            s.status.generation = None;
        }
    }
    // Dropping the guard sends the last frame: zero.
}

/// Classify (until the generation is known) and decode `frames` into the status. Returns the
/// generation when this call detected it.
fn absorb(
    shared: &Mutex<Shared>,
    choice: BoardChoice,
    session: &mut Session,
    frames: Vec<RawFrame>,
) -> Option<BoardGeneration> {
    let now = Instant::now();
    let mut s = lock(shared);
    let mut detected = None;
    for frame in frames {
        if s.status.board_error.is_some() {
            break;
        }
        let generation = match s.status.generation {
            Some(g) => g,
            None => match session.detector.push(&frame) {
                Some(g) => match choice {
                    BoardChoice::Only(want) if want != g => {
                        let why = format!(
                            "--board {want}, but the board speaks the {g} firmware (it sent topic {} with {} bytes); nothing was sent but timesyncs",
                            frame.topic,
                            frame.payload.len()
                        );
                        tracing::error!("mbot: {why}");
                        s.status.board_error = Some(why);
                        break;
                    }
                    _ => {
                        tracing::info!("mbot: {g} firmware detected");
                        s.status.generation = Some(g);
                        detected = Some(g);
                        g
                    }
                },
                None if session.detector.gave_up() => {
                    let why = format!(
                        "unrecognised stream: {} frames, none of either MBot firmware generation: {}",
                        session.detector.frames(),
                        session.detector.describe()
                    );
                    tracing::error!("mbot: {why}");
                    s.status.board_error = Some(why);
                    break;
                }
                None => continue,
            },
        };
        // Each generation's codec names what it read in the one vocabulary of both.
        let reading = match generation {
            BoardGeneration::W23 => {
                MbotMessage::decode_payload(frame.topic, &frame.payload).map(|m| m.reading())
            }
            BoardGeneration::Current => {
                CurrentMessage::decode_payload(frame.topic, &frame.payload).map(|m| m.reading())
            }
        };
        match reading {
            Ok(Some(reading)) => absorb_reading(&mut s.status, reading, now),
            Ok(None) => {}
            Err(DecodeError::UnknownTopic { .. }) => session.refused.unknown_topic += 1,
            Err(DecodeError::WrongLength { .. }) => session.refused.wrong_length += 1,
        }
    }
    s.status.decoder = session.stats();
    detected
}

/// Keep a reading of either generation in the status.
fn absorb_reading(status: &mut MbotStatus, reading: BoardReading, now: Instant) {
    match reading {
        BoardReading::Encoders(e) => {
            status.encoders = Some((e, now));
            status.encoder_frames += 1;
        }
        BoardReading::Imu(i) => {
            status.imu = Some((i, now));
            status.imu_frames += 1;
        }
        BoardReading::Odometry(o) => status.odometry = Some(o),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::mbot_serial::{EncodersMsg, FrameDecoder, OdometryMsg};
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

    /// Plugins report, the core decides: the hardware plugin's Sense turns a pulled cable and
    /// the reopened port into `LinkHealth` (connected, lost, connected again on generation 1),
    /// and the core's odometry takes a new reference once for the new generation.
    #[test]
    fn the_plugin_reports_a_lost_and_reopened_port_as_link_health() {
        use crate::components::{DeviceLink, LinkHealth, LinkState};
        use crate::hardware::plugin::{HardwareLinks, hardware_sense_system};
        use crate::systems::odometry::OdometryState;
        use bevy_ecs::prelude::*;

        let first = FakePort::new(Wire::default());
        first.device().fail_after_writes = Some(30);
        let second = FakePort::new(Wire::default());
        // The first reopen fails (the cable is not back yet), the second finds the port.
        let ports = Arc::new(Mutex::new(vec![
            Some(second.clone()),
            None,
            Some(first.clone()),
        ]));
        let link = MbotLink::spawn(
            Box::new(move || {
                let p = ports
                    .lock()
                    .map_err(|_| std::io::Error::other("poisoned"))?
                    .pop()
                    .ok_or_else(|| std::io::Error::other("no more ports"))?
                    .ok_or_else(|| std::io::Error::other("no such port"))?;
                Ok(Box::new(p) as Box<dyn SerialStream>)
            }),
            MbotLinkConfig {
                // Long enough for the schedule below to see the loss.
                reconnect_period: Duration::from_millis(300),
                ..MbotLinkConfig::default()
            },
        );
        let handle = link.handle();
        let configs = crate::config::ConfigSet::load(None).expect("embedded defaults");
        let mut world = World::new();
        world.insert_resource(crate::resources::Clock::new(0.02));
        world.insert_resource(configs.robot.clone());
        world.insert_resource(configs.control.clone());
        world.insert_resource(HardwareLinks::new(
            handle.clone(),
            None,
            None,
            BoardGeneration::W23,
            Instant::now(),
        ));
        let robot = crate::systems::spawn_robot(&mut world, crate::geometry::Pose2::default());
        let mut schedule = Schedule::default();
        schedule.add_systems(
            (
                hardware_sense_system,
                crate::systems::odometry::odometry_system,
            )
                .chain(),
        );
        let mut seen: Vec<DeviceLink> = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut ticks = 0;
        loop {
            ticks += 10;
            for wire in [&first, &second] {
                wire.device().inbox.extend(encoder_frame(ticks));
            }
            handle.set_velocity(0.2, 0.0);
            schedule.run(&mut world);
            let health = world.get::<LinkHealth>(robot).expect("health");
            let mbot = health.mbot.clone().expect("the MBot link is reported");
            assert_eq!((&health.lidar, &health.forklift), (&None, &None));
            if seen.last() != Some(&mbot) {
                seen.push(mbot);
            }
            let back = seen.len() >= 2
                && seen[seen.len() - 2].is_lost()
                && seen[seen.len() - 1]
                    == DeviceLink {
                        state: LinkState::Connected,
                        generation: 1,
                    };
            if back || Instant::now() > deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        // States in the order seen (the first may be lost: the port was not open yet; never
        // stopped, also before the thread began).
        let states: Vec<(bool, u64)> = seen.iter().map(|l| (l.is_lost(), l.generation)).collect();
        let connected_0 = states.iter().position(|&s| s == (false, 0));
        assert!(connected_0.is_some(), "{seen:?}");
        assert_eq!(
            &states[connected_0.unwrap_or(0)..],
            &[(false, 0), (true, 1), (false, 1)],
            "{seen:?}"
        );
        assert!(seen.iter().all(|l| l.stopped().is_none()), "{seen:?}");
        let odometry = world.get::<OdometryState>(robot).expect("odometry");
        assert_eq!(odometry.link_resets, 1);
        link.shutdown();
    }

    /// Topics of every frame the link wrote.
    fn written_topics(bytes: &[u8]) -> Vec<u16> {
        FrameDecoderOf::<AnyTopic>::new()
            .push(bytes)
            .into_iter()
            .map(|f| f.topic)
            .collect()
    }

    fn refusal(frames: Vec<u8>, board: BoardChoice) -> (String, Vec<u16>) {
        let port = FakePort::new(Wire::default());
        port.device().inbox.extend(frames);
        let opener_port = port.clone();
        let link = MbotLink::spawn(
            Box::new(move || Ok(Box::new(opener_port.clone()) as Box<dyn SerialStream>)),
            MbotLinkConfig {
                board,
                ..MbotLinkConfig::default()
            },
        );
        let handle = link.handle();
        handle.set_velocity(0.3, 0.0);
        let why = handle
            .wait_for_data("fake", Duration::from_secs(3), &|| false)
            .expect_err("refused");
        link.shutdown();
        let topics = written_topics(&port.device().written);
        (why, topics)
    }

    #[test]
    fn unrecognised_stream_is_refused_naming_what_arrived_and_nothing_but_timesyncs_is_sent() {
        // Odometry frames are the same in both generations: never decisive.
        let odometry = MbotMessage::Odometry(OdometryMsg::default()).encode();
        let (why, topics) = refusal(odometry.repeat(50), BoardChoice::Auto);
        assert!(why.contains("unrecognised stream"), "{why}");
        assert!(why.contains("topic 210 (20 bytes) x40"), "{why}");
        assert!(
            !topics.is_empty() && topics.iter().all(|&t| t == 201),
            "{topics:?}"
        );
    }

    #[test]
    fn wrong_board_choice_is_refused_before_any_command() {
        let (why, topics) = refusal(
            encoder_frame(5).repeat(5),
            BoardChoice::Only(BoardGeneration::Current),
        );
        assert!(
            why.contains("--board current") && why.contains("w23"),
            "{why}"
        );
        assert!(topics.iter().all(|&t| t == 201), "{topics:?}");
    }

    #[test]
    fn current_board_gets_current_commands() {
        use crate::hardware::mbot_serial_current as cur;
        let port = FakePort::new(Wire::default());
        let opener_port = port.clone();
        let link = MbotLink::spawn(
            Box::new(move || Ok(Box::new(opener_port.clone()) as Box<dyn SerialStream>)),
            MbotLinkConfig::default(),
        );
        let handle = link.handle();
        let frame = |ticks: i64| {
            CurrentMessage::Encoders(cur::EncodersMsg {
                utime_us: 1,
                ticks: [ticks, -ticks, 0],
                ..cur::EncodersMsg::default()
            })
            .encode()
        };
        port.device().inbox.extend(frame(7));
        let board = handle
            .wait_for_data("fake", Duration::from_secs(3), &|| false)
            .expect("detected");
        assert_eq!(board, BoardGeneration::Current);
        assert_eq!(
            handle
                .status()
                .encoders
                .map(|(e, _)| (e.left_ticks, e.right_ticks)),
            Some((7, -7))
        );
        port.device().inbox.extend(frame(8));
        handle.set_velocity(0.25, 0.5);
        std::thread::sleep(Duration::from_millis(60));
        link.shutdown();
        let written = port.device().written.clone();
        let commands: Vec<CurrentMessage> = FrameDecoderOf::<cur::Current>::new()
            .push(&written)
            .into_iter()
            .filter(|m| m.topic() != cur::TOPIC_TIMESYNC)
            .collect();
        assert!(
            written_topics(&written)
                .iter()
                .all(|&t| t == 201 || t == 214)
        );
        assert!(commands.iter().any(|m| matches!(m, CurrentMessage::VelocityCommand(t) if t.vx_m_s == 0.25 && t.wz_rad_s == 0.5)), "{commands:?}");
        assert!(
            matches!(commands.last(), Some(CurrentMessage::VelocityCommand(t)) if t.vx_m_s == 0.0 && t.wz_rad_s == 0.0)
        );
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
