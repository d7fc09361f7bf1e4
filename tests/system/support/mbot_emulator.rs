//! Emulated MBot control board (RP2040 "Pico") on a pty, in either firmware generation.
//!
//! Both generations (`shared/specs/mbot-serial.md` = W23, `mbot-serial-current.md` =
//! current), framed and encoded by [`super::mbot_wire`] from the specs, not by botlab's codec:
//!
//! * Nothing is sent until the first `MBOT_TIMESYNC` (201) arrives.
//! * W23 ([`Firmware::W23`]): the first timesync fixes the clock; every 20 ms tick sends
//!   ENCODERS (240, 28 bytes: i16 deltas), ODOMETRY (210), IMU (220, 60 bytes, gyro in
//!   deg/s). Topic 230 is a 16-byte body velocity command, held forever.
//! * Current ([`Firmware::Current`]): every timesync re-fixes the clock; each tick (40 ms,
//!   the v1.x releases' 25 Hz) sends 221 ENCODERS (48 bytes, three i64 slots, raw counts
//!   that exclude this tick's delta), 210, 220 IMU (76 bytes, rad/s), 234, 232, 223, 233.
//!   214 is the body velocity command, 230 raw PWM duties, 231 wheel velocities; the last one
//!   is held. If no timesync came for more than 1 s the motors stop and the stream stops
//!   until the next timesync (`MBOT_TIMEOUT_US`). Slot 1 (right) is mirrored: its raw count
//!   falls when the robot drives forward.
//! * Commands are executed whatever their length, as the firmware does (a short payload
//!   reads as zeros here, stack garbage on the board): every command frame is recorded, so a
//!   test can prove that only zeros ever reached a board of the wrong generation.
//! * The plant: per-wheel, per-direction gain, first-order lag, cumulative encoder counts
//!   (floor of the continuous wheel position). ODOMETRY is integrated from the quantised
//!   counts, so it drifts from [`EmulatedMbot::true_pose`] as a real robot's would.
//! * [`EmulatedMbot::turn_wheels_by_hand`]: a person turning the wheels of the unpowered
//!   robot (for `botlab calibrate encoders`).

use std::f64::consts::{PI, TAU};
use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::mbot_wire::{Payload, WireParser, WireStats, f32_at, frame, i64_at};
use super::{EmulatorThread, PtyLink, gaussian, lock};

/// Standard gravity, m/s^2 (the IMU's z accelerometer reading at rest).
const GRAVITY_M_S2: f32 = 9.806_65;
/// A partial frame with no new byte for this long is dropped (spec section 6, rule 4).
const PARTIAL_FRAME_TIMEOUT: Duration = Duration::from_millis(100);
/// Output queue bound: ~1 s of sensor traffic.
const OUT_QUEUE_CAP: usize = 16 * 1024;
/// Current firmware: motors and stream stop when the last timesync is older (strictly).
pub const CURRENT_SYNC_TIMEOUT: Duration = Duration::from_secs(1);
/// Current firmware, Classic: base radius b (centre to wheel), m.
const CURRENT_BASE_RADIUS_M: f64 = 0.07786;
/// Wheel surface speed at PWM duty 1.0 in the emulated PWM mode, m/s.
const PWM_FULL_SPEED_M_S: f64 = 0.6;

/// Which firmware the emulated board runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Firmware {
    /// ROB550 W23.
    W23,
    /// Current mbot_firmware v1.x (Classic build).
    Current,
}

/// Multiplier from commanded to actual wheel speed, per wheel and direction of rotation
/// (forward = positive wheel speed). 1.0 = a perfect motor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelGains {
    pub left_forward: f64,
    pub left_reverse: f64,
    pub right_forward: f64,
    pub right_reverse: f64,
}

impl Default for WheelGains {
    fn default() -> Self {
        WheelGains {
            left_forward: 1.0,
            left_reverse: 1.0,
            right_forward: 1.0,
            right_reverse: 1.0,
        }
    }
}

impl WheelGains {
    /// Gain for the left wheel at `target` m/s.
    pub fn left(&self, target: f64) -> f64 {
        if target >= 0.0 {
            self.left_forward
        } else {
            self.left_reverse
        }
    }

    /// Gain for the right wheel at `target` m/s.
    pub fn right(&self, target: f64) -> f64 {
        if target >= 0.0 {
            self.right_forward
        } else {
            self.right_reverse
        }
    }
}

/// Configuration of an [`EmulatedMbot`]. `default()` is the W23 board ([`Self::w23`]).
#[derive(Debug, Clone, PartialEq)]
pub struct MbotEmulatorConfig {
    /// Firmware generation.
    pub firmware: Firmware,
    /// Wheel radius, metres.
    pub wheel_radius_m: f64,
    /// Distance between the wheels, metres.
    pub track_width_m: f64,
    /// Encoder counts per wheel revolution.
    pub counts_per_revolution: f64,
    /// Control loop period.
    pub tick_period: Duration,
    /// Actual/commanded wheel speed.
    pub wheel_gains: WheelGains,
    /// First-order lag time constant of each wheel, seconds (0 = instantaneous).
    pub motor_time_constant_s: f64,
    /// Wheel speed limit, m/s (applied to the target before the gain).
    pub max_wheel_speed_m_s: f64,
    /// Sign of the reported counts per wheel `[left, right]` for forward motion (+1 or -1).
    pub encoder_polarity: [i64; 2],
    /// Standard deviation of the gyro z noise, deg/s.
    pub gyro_noise_std_deg_s: f64,
    /// Constant gyro z bias, deg/s.
    pub gyro_bias_deg_s: f64,
    /// Seed of the noise generator (runs are deterministic for a given seed and input).
    pub seed: u64,
    /// Wrap the odometry heading like the firmware (W23 `[0, 2pi)`, current `(-pi, pi]`).
    pub wrap_odometry_theta: bool,
    /// Whether sensor frames are sent once synchronised (see [`EmulatedMbot::set_sensor_output`]).
    pub sensor_output: bool,
}

impl MbotEmulatorConfig {
    /// The W23 board: 1560 counts per turn, 50 Hz, both counts up when driving forward.
    pub fn w23() -> Self {
        MbotEmulatorConfig {
            firmware: Firmware::W23,
            wheel_radius_m: 0.04185,
            track_width_m: 0.15572,
            counts_per_revolution: 1560.0,
            tick_period: Duration::from_millis(20),
            wheel_gains: WheelGains::default(),
            motor_time_constant_s: 0.05,
            max_wheel_speed_m_s: f64::INFINITY,
            encoder_polarity: [1, 1],
            gyro_noise_std_deg_s: 0.0,
            gyro_bias_deg_s: 0.0,
            seed: 0x4D42_4F54,
            wrap_odometry_theta: true,
            sensor_output: true,
        }
    }

    /// The current board (mbot_firmware v1.2 Classic): 3744 counts per turn, 25 Hz, the
    /// right slot mirrored.
    pub fn current() -> Self {
        MbotEmulatorConfig {
            firmware: Firmware::Current,
            counts_per_revolution: 3744.0,
            tick_period: Duration::from_millis(40),
            encoder_polarity: [1, -1],
            ..Self::w23()
        }
    }

    /// The board of `firmware` with its defaults.
    pub fn of(firmware: Firmware) -> Self {
        match firmware {
            Firmware::W23 => Self::w23(),
            Firmware::Current => Self::current(),
        }
    }
}

impl Default for MbotEmulatorConfig {
    fn default() -> Self {
        Self::w23()
    }
}

/// Counters of an [`EmulatedMbot`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MbotEmulatorStats {
    /// Control ticks run (after synchronisation), whether or not output was on.
    pub control_ticks: u64,
    /// Sensor frames queued for the host.
    pub frames_sent: u64,
    /// Sensor frames dropped because the host stopped reading and the queue filled.
    pub frames_dropped: u64,
    /// Timesync frames received.
    pub timesyncs_received: u64,
    /// Encoder reset frames applied.
    pub encoder_resets: u64,
    /// Odometry reset frames applied.
    pub odometry_resets: u64,
    /// Well-formed frames of a topic the board does not consume.
    pub ignored_messages: u64,
    /// Command frames whose payload length is not the topic's (executed anyway).
    pub wrong_length_commands: u64,
    /// Current firmware: times the 1 s timesync watchdog stopped the board.
    pub sync_timeouts: u64,
    /// Non-time-out I/O errors on the pty master.
    pub io_errors: u64,
}

/// What a command frame asked for, in the meaning the board's firmware gives its topic.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BoardCommand {
    /// Body velocity (W23 230, current 214): m/s, rad/s.
    Velocity { linear_m_s: f32, angular_rad_s: f32 },
    /// Current 230: per-slot PWM duties.
    Pwm([f32; 3]),
    /// Current 231: per-slot wheel velocities, rad/s.
    WheelVelocity([f32; 3]),
}

/// One command frame as received.
#[derive(Debug, Clone, PartialEq)]
pub struct ReceivedCommand {
    pub topic: u16,
    pub payload_len: usize,
    pub command: BoardCommand,
}

impl ReceivedCommand {
    /// Every value is zero (a stop).
    pub fn is_zero(&self) -> bool {
        match self.command {
            BoardCommand::Velocity {
                linear_m_s,
                angular_rad_s,
            } => linear_m_s == 0.0 && angular_rad_s == 0.0,
            BoardCommand::Pwm(v) | BoardCommand::WheelVelocity(v) => v.iter().all(|x| *x == 0.0),
        }
    }

    /// The body velocity, if this is a velocity command.
    pub fn velocity(&self) -> Option<(f32, f32)> {
        match self.command {
            BoardCommand::Velocity {
                linear_m_s,
                angular_rad_s,
            } => Some((linear_m_s, angular_rad_s)),
            _ => None,
        }
    }
}

/// The last encoder frame, as sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmuEncoders {
    pub utime_us: u64,
    /// Raw counts `[left, right]` (after polarity).
    pub ticks: [i64; 2],
    pub deltas: [i64; 2],
}

/// The last odometry frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EmuPose {
    pub utime_us: u64,
    pub x_m: f32,
    pub y_m: f32,
    pub theta_rad: f32,
}

/// The last IMU frame (z rate in deg/s whatever the wire unit).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EmuImu {
    pub utime_us: u64,
    pub gyro_z_deg_s: f32,
}

/// The plant's ground truth.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MbotTrueState {
    /// World pose: x, y (m), heading (rad, unwrapped: accumulates whole turns).
    pub x_m: f64,
    pub y_m: f64,
    pub theta_rad: f64,
    /// Actual wheel speeds `[left, right]`, m/s.
    pub wheel_speed_m_s: [f64; 2],
    /// Counters as reported (after polarity) `[left, right]`.
    pub ticks: [i64; 2],
    /// True yaw rate over the last tick, rad/s.
    pub yaw_rate_rad_s: f64,
}

/// State shared between the emulator thread and the test.
#[derive(Debug, Default)]
struct Shared {
    commands: Vec<(Instant, ReceivedCommand)>,
    timesyncs: Vec<(Instant, u64)>,
    wire: WireStats,
    unknown_topics: u64,
    stats: MbotEmulatorStats,
    truth: MbotTrueState,
    last_encoders: Option<EmuEncoders>,
    last_odometry: Option<EmuPose>,
    last_imu: Option<EmuImu>,
    last_io_error: Option<String>,
    synced_at: Option<Instant>,
    gains: WheelGains,
    /// Wheel turns `[left, right]` still to be made by hand, and the rate, turns/s.
    hand_turns: [f64; 2],
    hand_rate: f64,
}

/// A thread emulating the MBot control board behind a pseudo-terminal.
pub struct EmulatedMbot {
    firmware: Firmware,
    path: String,
    shared: Arc<Mutex<Shared>>,
    sensor_output: Arc<AtomicBool>,
    thread: EmulatorThread,
}

impl EmulatedMbot {
    /// Opens a pty and starts the board's thread.
    pub fn spawn(config: MbotEmulatorConfig) -> io::Result<EmulatedMbot> {
        if !(config.wheel_radius_m > 0.0
            && config.track_width_m > 0.0
            && config.counts_per_revolution > 0.0
            && !config.tick_period.is_zero()
            && config.motor_time_constant_s >= 0.0)
        {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("invalid MBot emulator geometry/timing: {config:?}"),
            ));
        }
        let link = PtyLink::open(OUT_QUEUE_CAP)?;
        let path = link.path().to_string();
        let shared = Arc::new(Mutex::new(Shared {
            gains: config.wheel_gains,
            ..Shared::default()
        }));
        let sensor_output = Arc::new(AtomicBool::new(config.sensor_output));
        let stop = Arc::new(AtomicBool::new(false));
        let firmware = config.firmware;
        let board = Board::new(
            config,
            link,
            Arc::clone(&shared),
            Arc::clone(&sensor_output),
            Arc::clone(&stop),
        );
        let thread = EmulatorThread::spawn("emulated-mbot", stop, move || board.run())?;
        Ok(EmulatedMbot {
            firmware,
            path,
            shared,
            sensor_output,
            thread,
        })
    }

    /// The firmware it runs.
    pub fn firmware(&self) -> Firmware {
        self.firmware
    }

    /// Path of the pty slave to open as the board's serial port.
    pub fn port_path(&self) -> String {
        self.path.clone()
    }

    /// `false` "kills the data": no more sensor frames (the plant keeps moving and commands
    /// are still read). `true` resumes.
    pub fn set_sensor_output(&self, on: bool) {
        self.sensor_output.store(on, Ordering::SeqCst);
    }

    /// Whether sensor output is on.
    pub fn sensor_output(&self) -> bool {
        self.sensor_output.load(Ordering::SeqCst)
    }

    /// Changes the motor gains from the next tick on.
    pub fn set_wheel_gains(&self, gains: WheelGains) {
        lock(&self.shared).gains = gains;
    }

    /// A person turns the wheels by hand: `turns` wheel revolutions `[left, right]` (positive
    /// = the direction that drives the robot forward), at `turns_per_s`. The robot is lifted:
    /// the pose does not change.
    pub fn turn_wheels_by_hand(&self, turns: [f64; 2], turns_per_s: f64) {
        let mut s = lock(&self.shared);
        s.hand_turns = [s.hand_turns[0] + turns[0], s.hand_turns[1] + turns[1]];
        s.hand_rate = turns_per_s.abs().max(1e-3);
    }

    /// Turns by hand not yet made.
    pub fn hand_turns_pending(&self) -> bool {
        lock(&self.shared).hand_turns.iter().any(|t| t.abs() > 1e-9)
    }

    /// Every command frame received, in order, with its arrival time.
    pub fn received_commands(&self) -> Vec<(Instant, ReceivedCommand)> {
        lock(&self.shared).commands.clone()
    }

    /// The last command frame received.
    pub fn last_command(&self) -> Option<ReceivedCommand> {
        lock(&self.shared).commands.last().map(|(_, c)| c.clone())
    }

    /// Every timesync received (its utime, us), with its arrival time.
    pub fn received_timesyncs(&self) -> Vec<(Instant, u64)> {
        lock(&self.shared).timesyncs.clone()
    }

    /// Longest time between two consecutive timesyncs so far.
    pub fn max_timesync_gap(&self) -> Option<Duration> {
        let s = lock(&self.shared);
        s.timesyncs.windows(2).map(|w| w[1].0 - w[0].0).max()
    }

    /// When the first timesync arrived (the control loop runs from then on).
    pub fn synced_at(&self) -> Option<Instant> {
        lock(&self.shared).synced_at
    }

    /// The plant's integrated pose `(x m, y m, theta rad)`, theta wrapped to `(-pi, pi]`.
    pub fn true_pose(&self) -> (f64, f64, f64) {
        let t = lock(&self.shared).truth;
        (t.x_m, t.y_m, wrap_pi(t.theta_rad))
    }

    /// The plant's full ground truth (unwrapped heading, wheel speeds, counters).
    pub fn true_state(&self) -> MbotTrueState {
        lock(&self.shared).truth
    }

    /// The last frames produced (even while output is off).
    pub fn last_encoders(&self) -> Option<EmuEncoders> {
        lock(&self.shared).last_encoders
    }

    pub fn last_odometry(&self) -> Option<EmuPose> {
        lock(&self.shared).last_odometry
    }

    pub fn last_imu(&self) -> Option<EmuImu> {
        lock(&self.shared).last_imu
    }

    /// Well-formed frames received from the host.
    pub fn frames_received_ok(&self) -> u64 {
        lock(&self.shared).wire.frames_ok
    }

    /// Frames from the host rejected: bad header or checksum, a partial frame that timed
    /// out, or an id this firmware has not registered.
    pub fn decode_errors(&self) -> u64 {
        let s = lock(&self.shared);
        let w = s.wire;
        w.header_errors + w.checksum_errors + w.partial_timeouts + s.unknown_topics
    }

    /// The framing counters for the host -> board direction.
    pub fn decoder_stats(&self) -> WireStats {
        lock(&self.shared).wire
    }

    /// Emulator counters.
    pub fn stats(&self) -> MbotEmulatorStats {
        lock(&self.shared).stats
    }

    /// The last non-time-out I/O error on the pty master, if any.
    pub fn last_io_error(&self) -> Option<String> {
        lock(&self.shared).last_io_error.clone()
    }

    /// Stops the thread and closes the pty. Re-raises a panic of the emulator thread.
    pub fn stop(self) {
        self.thread.stop();
    }
}

/// Wraps to `(-pi, pi]`.
fn wrap_pi(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI { w + TAU } else { w }
}

/// The board: link, parser and plant, owned by the emulator thread.
struct Board {
    cfg: MbotEmulatorConfig,
    link: PtyLink,
    parser: WireParser,
    shared: Arc<Mutex<Shared>>,
    sensor_output: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    rng: ChaCha8Rng,
    boot: Instant,
    /// `utime = pico_us + offset`, fixed by the (first, on W23) timesync.
    offset_us: Option<i128>,
    last_sync: Instant,
    /// Current firmware: stopped by the timesync watchdog (COMMS_ERROR).
    sync_lost: bool,
    next_tick: Instant,
    command: BoardCommand,
    gains: WheelGains,
    last_rx: Instant,
    last_tick_utime: Option<u64>,
    // Plant.
    wheel_speed: [f64; 2],
    /// Continuous wheel positions in counts (before polarity, forward positive).
    wheel_counts: [f64; 2],
    /// Last reported counters (after polarity), for the deltas.
    reported: [i64; 2],
    x: f64,
    y: f64,
    theta: f64,
    // Firmware odometry.
    odom_x: f64,
    odom_y: f64,
    odom_theta: f64,
}

impl Board {
    fn new(
        cfg: MbotEmulatorConfig,
        link: PtyLink,
        shared: Arc<Mutex<Shared>>,
        sensor_output: Arc<AtomicBool>,
        stop: Arc<AtomicBool>,
    ) -> Self {
        let now = Instant::now();
        Board {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            gains: cfg.wheel_gains,
            cfg,
            link,
            parser: WireParser::default(),
            shared,
            sensor_output,
            stop,
            boot: now,
            offset_us: None,
            last_sync: now,
            sync_lost: false,
            next_tick: now,
            command: BoardCommand::Velocity {
                linear_m_s: 0.0,
                angular_rad_s: 0.0,
            },
            last_rx: now,
            last_tick_utime: None,
            wheel_speed: [0.0; 2],
            wheel_counts: [0.0; 2],
            reported: [0; 2],
            x: 0.0,
            y: 0.0,
            theta: 0.0,
            odom_x: 0.0,
            odom_y: 0.0,
            odom_theta: 0.0,
        }
    }

    fn run(mut self) {
        let mut buf = [0u8; 512];
        while !self.stop.load(Ordering::SeqCst) {
            let now = Instant::now();
            let wait = if self.offset_us.is_some() {
                self.next_tick.saturating_duration_since(now)
            } else {
                Duration::from_millis(10)
            };
            match self.link.read(&mut buf, wait) {
                Ok(n) if n > 0 => {
                    self.last_rx = Instant::now();
                    let frames = self.parser.push(buf.get(..n).unwrap_or_default());
                    self.handle_all(frames);
                }
                Ok(_) => {}
                Err(e) => {
                    self.io_error(&e);
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
            if self.parser.has_partial() && self.last_rx.elapsed() > PARTIAL_FRAME_TIMEOUT {
                let frames = self.parser.expire_partial();
                self.handle_all(frames);
            }
            if self.offset_us.is_some() && Instant::now() >= self.next_tick {
                let tick_time = self.next_tick;
                self.next_tick += self.cfg.tick_period;
                // Fell far behind (e.g. the machine stalled): re-anchor instead of bursting.
                if Instant::now() > self.next_tick + 5 * self.cfg.tick_period {
                    self.next_tick = Instant::now() + self.cfg.tick_period;
                }
                self.tick(tick_time);
            }
            if let Err(e) = self.link.pump() {
                self.io_error(&e);
            }
            let wire = self.parser.stats;
            lock(&self.shared).wire = wire;
        }
    }

    fn io_error(&mut self, e: &io::Error) {
        let mut s = lock(&self.shared);
        s.stats.io_errors += 1;
        s.last_io_error = Some(e.to_string());
    }

    fn handle_all(&mut self, frames: Vec<(u16, Vec<u8>)>) {
        for (topic, payload) in frames {
            self.handle(topic, &payload);
        }
    }

    fn record_command(
        &mut self,
        topic: u16,
        payload: &[u8],
        expected_len: usize,
        command: BoardCommand,
    ) {
        self.command = command;
        let mut s = lock(&self.shared);
        if payload.len() != expected_len {
            s.stats.wrong_length_commands += 1;
        }
        s.commands.push((
            Instant::now(),
            ReceivedCommand {
                topic,
                payload_len: payload.len(),
                command,
            },
        ));
    }

    fn handle(&mut self, topic: u16, payload: &[u8]) {
        let now = Instant::now();
        let slots = |p: &[u8]| [f32_at(p, 8), f32_at(p, 12), f32_at(p, 16)];
        match (self.cfg.firmware, topic) {
            (_, 201) => {
                let utime = u64::from_le_bytes(super::mbot_wire::field(payload, 0));
                let mut s = lock(&self.shared);
                s.timesyncs.push((now, utime));
                s.stats.timesyncs_received += 1;
                let first = self.offset_us.is_none();
                // W23 uses only the first timesync; the current firmware every one.
                if first || self.cfg.firmware == Firmware::Current {
                    let pico_us = now.saturating_duration_since(self.boot).as_micros() as i128;
                    self.offset_us = Some(i128::from(utime) - pico_us);
                }
                self.last_sync = now;
                self.sync_lost = false;
                if first {
                    self.next_tick = now + self.cfg.tick_period;
                    s.synced_at = Some(now);
                }
            }
            (Firmware::W23, 230) => {
                let command = BoardCommand::Velocity {
                    linear_m_s: f32_at(payload, 8),
                    angular_rad_s: f32_at(payload, 12),
                };
                self.record_command(topic, payload, 16, command);
            }
            (Firmware::Current, 214) => {
                let command = BoardCommand::Velocity {
                    linear_m_s: f32_at(payload, 8),
                    angular_rad_s: f32_at(payload, 16),
                };
                self.record_command(topic, payload, 20, command);
            }
            (Firmware::Current, 230) => {
                self.record_command(topic, payload, 20, BoardCommand::Pwm(slots(payload)));
            }
            (Firmware::Current, 231) => {
                let command = BoardCommand::WheelVelocity(slots(payload));
                self.record_command(topic, payload, 20, command);
            }
            (Firmware::W23, 242) | (Firmware::Current, 222) => {
                let ticks = [i64_at(payload, 8), i64_at(payload, 16)];
                let ticks = if self.cfg.firmware == Firmware::Current {
                    // The board's counters are i32.
                    ticks.map(|t| i64::from(t as i32))
                } else {
                    ticks
                };
                self.reported = ticks;
                let polarity = self.cfg.encoder_polarity;
                for ((counts, t), p) in self.wheel_counts.iter_mut().zip(ticks).zip(polarity) {
                    *counts = t.saturating_mul(p.signum()) as f64;
                }
                let mut s = lock(&self.shared);
                s.stats.encoder_resets += 1;
                s.truth.ticks = self.reported;
            }
            (_, 211) => {
                self.odom_x = f64::from(f32_at(payload, 8));
                self.odom_y = f64::from(f32_at(payload, 12));
                self.odom_theta = f64::from(f32_at(payload, 16));
                lock(&self.shared).stats.odometry_resets += 1;
            }
            // Ids the firmware registered without a callback (board -> Pi topics).
            (Firmware::W23, 210 | 220 | 240)
            | (Firmware::Current, 210 | 220 | 221 | 223 | 232..=234) => {
                lock(&self.shared).stats.ignored_messages += 1;
            }
            _ => lock(&self.shared).unknown_topics += 1,
        }
    }

    fn metres_per_count(&self) -> f64 {
        TAU * self.cfg.wheel_radius_m / self.cfg.counts_per_revolution
    }

    /// Wheel surface speed targets `[left, right]`, m/s, forward positive, from the held
    /// command as this firmware reads it.
    fn wheel_targets(&self) -> [f64; 2] {
        let half_track = match self.cfg.firmware {
            Firmware::W23 => self.cfg.track_width_m / 2.0,
            Firmware::Current => CURRENT_BASE_RADIUS_M,
        };
        let r = self.cfg.wheel_radius_m;
        match self.command {
            BoardCommand::Velocity {
                linear_m_s,
                angular_rad_s,
            } => {
                let (v, w) = (f64::from(linear_m_s), f64::from(angular_rad_s));
                [v - w * half_track, v + w * half_track]
            }
            // Slot 1 is mirrored: positive duty on it turns the right wheel backwards.
            BoardCommand::Pwm([a, b, _]) => [
                f64::from(a.clamp(-1.0, 1.0)) * PWM_FULL_SPEED_M_S,
                -f64::from(b.clamp(-1.0, 1.0)) * PWM_FULL_SPEED_M_S,
            ],
            BoardCommand::WheelVelocity([a, b, _]) => [f64::from(a) * r, -f64::from(b) * r],
        }
    }

    /// One control tick: plant, encoders, odometry, IMU; frames out if enabled.
    fn tick(&mut self, tick_time: Instant) {
        let (gains, hand_turns, hand_rate) = {
            let s = lock(&self.shared);
            (s.gains, s.hand_turns, s.hand_rate)
        };
        self.gains = gains;
        let dt = self.cfg.tick_period.as_secs_f64();
        let tau = self.cfg.motor_time_constant_s;
        let current = self.cfg.firmware == Firmware::Current;
        if current
            && !self.sync_lost
            && tick_time.saturating_duration_since(self.last_sync) > CURRENT_SYNC_TIMEOUT
        {
            self.sync_lost = true;
            lock(&self.shared).stats.sync_timeouts += 1;
        }
        let limit = self.cfg.max_wheel_speed_m_s;
        let clamp = |s: f64| {
            if s.is_finite() {
                s.clamp(-limit, limit)
            } else {
                0.0
            }
        };
        // The watchdog sets both duties to zero directly.
        let targets = if self.sync_lost {
            [0.0; 2]
        } else {
            self.wheel_targets().map(clamp)
        };
        let goals = [
            targets[0] * self.gains.left(targets[0]),
            targets[1] * self.gains.right(targets[1]),
        ];

        // Exact solution of the first-order lag over dt: speed and distance travelled.
        let decay = if tau > 0.0 { (-dt / tau).exp() } else { 0.0 };
        let mut dist = [0.0; 2];
        let before = self.wheel_speed;
        for i in 0..2 {
            let (v0, g) = (self.wheel_speed[i], goals[i]);
            dist[i] = g * dt + (v0 - g) * tau * (1.0 - decay);
            self.wheel_speed[i] = g + (v0 - g) * decay;
        }

        // True pose (midpoint heading).
        let ds = (dist[0] + dist[1]) / 2.0;
        let dtheta = (dist[1] - dist[0]) / self.cfg.track_width_m;
        let mid = self.theta + dtheta / 2.0;
        self.x += ds * mid.cos();
        self.y += ds * mid.sin();
        self.theta += dtheta;
        let yaw_rate = dtheta / dt;

        // Turning by hand moves the wheels, not the (lifted) robot.
        let mut hand = [0.0; 2];
        let mut left_over = hand_turns;
        for i in 0..2 {
            let step = (hand_rate * dt).min(hand_turns[i].abs()) * hand_turns[i].signum();
            hand[i] = step * self.cfg.counts_per_revolution;
            left_over[i] -= step;
        }
        lock(&self.shared).hand_turns = left_over;

        // Encoders: floor of the continuous position, polarity applied.
        let mpc = self.metres_per_count();
        let mut ticks = [0i64; 2];
        let mut deltas = [0i64; 2];
        for i in 0..2 {
            self.wheel_counts[i] += dist[i] / mpc + hand[i];
            let pol = self.cfg.encoder_polarity[i].signum();
            // Float-to-int casts saturate; the arithmetic does too.
            ticks[i] = pol.saturating_mul(self.wheel_counts[i].floor() as i64);
            deltas[i] = ticks[i].saturating_sub(self.reported[i]);
        }
        let previous = self.reported;
        self.reported = ticks;

        // Firmware odometry from the deltas, turned forward-positive.
        let dl = (deltas[0] * self.cfg.encoder_polarity[0].signum()) as f64 * mpc;
        let dr = (deltas[1] * self.cfg.encoder_polarity[1].signum()) as f64 * mpc;
        let ods = (dl + dr) / 2.0;
        let odth = (dr - dl) / self.cfg.track_width_m;
        let omid = self.odom_theta + odth / 2.0;
        self.odom_x += ods * omid.cos();
        self.odom_y += ods * omid.sin();
        self.odom_theta += odth;
        if self.cfg.wrap_odometry_theta {
            self.odom_theta = match self.cfg.firmware {
                Firmware::W23 => self.odom_theta.rem_euclid(TAU),
                Firmware::Current => wrap_pi(self.odom_theta),
            };
        }

        let pico_us = tick_time.saturating_duration_since(self.boot).as_micros() as i128;
        let utime = (pico_us + self.offset_us.unwrap_or(0)).clamp(0, i128::from(i64::MAX)) as u64;
        let noise = if self.cfg.gyro_noise_std_deg_s > 0.0 {
            self.cfg.gyro_noise_std_deg_s * gaussian(&mut self.rng)
        } else {
            0.0
        };
        let gyro_z_deg_s = yaw_rate.to_degrees() + self.cfg.gyro_bias_deg_s + noise;
        let v_before = (before[0] + before[1]) / 2.0;
        let v_after = (self.wheel_speed[0] + self.wheel_speed[1]) / 2.0;
        let accel = [
            ((v_after - v_before) / dt) as f32,
            (v_after * yaw_rate) as f32,
            GRAVITY_M_S2,
        ];
        let odometry = EmuPose {
            utime_us: utime,
            x_m: self.odom_x as f32,
            y_m: self.odom_y as f32,
            theta_rad: self.odom_theta as f32,
        };
        let to_i16 = |d: i64| d.clamp(i64::from(i16::MIN), i64::from(i16::MAX)) as i16;
        let odometry_payload = Payload::default()
            .u64(utime)
            .f32s(&[odometry.x_m, odometry.y_m, odometry.theta_rad])
            .0;
        let burst: Vec<Vec<u8>> = match self.cfg.firmware {
            Firmware::W23 => vec![
                frame(
                    240,
                    &Payload::default()
                        .u64(utime)
                        .i64(ticks[0])
                        .i64(ticks[1])
                        .i16(to_i16(deltas[0]))
                        .i16(to_i16(deltas[1]))
                        .0,
                ),
                frame(210, &odometry_payload),
                frame(
                    220,
                    &Payload::default()
                        .u64(utime)
                        .f32s(&[0.0, 0.0, gyro_z_deg_s as f32])
                        .f32s(&accel)
                        .f32s(&[0.0; 3])
                        .f32s(&[0.0, 0.0, wrap_pi(self.theta) as f32])
                        .f32(25.0)
                        .0,
                ),
            ],
            Firmware::Current => {
                let to_i32 = |d: i64| d.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32;
                let delta_time = self
                    .last_tick_utime
                    .map_or(0, |t| to_i32(utime as i64 - t as i64));
                let yaw = wrap_pi(self.theta) as f32;
                let r = self.cfg.wheel_radius_m;
                // Motor velocities in the firmware's mirrored convention (slot 1 negated).
                let motor_vel = [
                    (self.wheel_speed[0] / r) as f32,
                    (-self.wheel_speed[1] / r) as f32,
                    0.0,
                ];
                let vel = [(v_after) as f32, 0.0, yaw_rate as f32];
                let duty = |v: f64| (v / PWM_FULL_SPEED_M_S).clamp(-1.0, 1.0) as f32;
                vec![
                    // The counts exclude this tick's delta (read before the delta).
                    frame(
                        221,
                        &Payload::default()
                            .u64(utime)
                            .i64(previous[0])
                            .i64(previous[1])
                            .i64(0)
                            .i32(to_i32(deltas[0]))
                            .i32(to_i32(deltas[1]))
                            .i32(0)
                            .i32(delta_time)
                            .0,
                    ),
                    frame(210, &odometry_payload),
                    frame(
                        220,
                        &Payload::default()
                            .u64(utime)
                            .f32s(&[0.0, 0.0, gyro_z_deg_s.to_radians() as f32])
                            .f32s(&accel)
                            .f32s(&[20.0, 0.0, -40.0])
                            .f32s(&[0.0, 0.0, yaw])
                            .f32s(&[(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()])
                            .f32(0.0)
                            .0,
                    ),
                    frame(234, &Payload::default().u64(utime).f32s(&vel).0),
                    frame(232, &Payload::default().u64(utime).f32s(&motor_vel).0),
                    frame(
                        223,
                        &Payload::default()
                            .u64(utime)
                            .i16(0)
                            .i16(0)
                            .i16(0)
                            .i16(3000)
                            .f32s(&[0.0, 0.0, 0.0, 5.0 * 3.0 / 4096.0 * 3000.0])
                            .0,
                    ),
                    frame(
                        233,
                        &Payload::default()
                            .u64(utime)
                            .f32s(&[duty(goals[0]), duty(-goals[1]), 0.0])
                            .0,
                    ),
                ]
            }
        };
        self.last_tick_utime = Some(utime);
        let n_frames = burst.len() as u64;
        let (mut sent, mut dropped) = (0, 0);
        // The current firmware streams only while synced (COMMS_OK).
        if self.sensor_output.load(Ordering::SeqCst) && !self.sync_lost {
            // The tick's frames are queued (or dropped) together, in order.
            if self.link.queue(&burst.concat()) {
                sent = n_frames;
            } else {
                dropped = n_frames;
            }
        }

        let mut s = lock(&self.shared);
        s.stats.control_ticks += 1;
        s.stats.frames_sent += sent;
        s.stats.frames_dropped += dropped;
        s.truth = MbotTrueState {
            x_m: self.x,
            y_m: self.y,
            theta_rad: self.theta,
            wheel_speed_m_s: self.wheel_speed,
            ticks,
            yaw_rate_rad_s: yaw_rate,
        };
        s.last_encoders = Some(EmuEncoders {
            utime_us: utime,
            ticks,
            deltas,
        });
        s.last_odometry = Some(odometry);
        s.last_imu = Some(EmuImu {
            utime_us: utime,
            gyro_z_deg_s: gyro_z_deg_s as f32,
        });
    }
}
