//! Emulated MBot control board (RP2040 "Pico", ROB550 W23 firmware behaviour) on a pty.
//!
//! Behaviour (`shared/specs/mbot-serial.md`):
//!
//! * Sends nothing until the first `MBOT_TIMESYNC` arrives; that one fixes the clock offset
//!   (later ones are recorded and ignored, as in the firmware).
//! * Then, every control tick (20 ms, 50 Hz), sends `MBOT_ENCODERS`, `ODOMETRY`, `MBOT_IMU`,
//!   in that order, all stamped with the same `utime`.
//! * Holds the last `MBOT_MOTOR_COMMAND` forever (no command timeout) and drives a
//!   differential-drive plant with it: per-wheel, per-direction gain, first-order lag,
//!   cumulative encoder counts (floor of the continuous wheel position), `i16` deltas.
//! * `ODOMETRY` is integrated from the quantised encoder deltas (like the firmware), so it
//!   drifts from [`EmulatedMbot::true_pose`] (integrated from the continuous wheel motion)
//!   exactly as a real robot's would with mismatched gains.
//! * Gyro z (deg/s) = true yaw rate + bias + seeded Gaussian noise; the DMP yaw (Tait-Bryan
//!   index 2) is the true heading.
//! * `RESET_ENCODERS` overwrites the counters, `RESET_ODOMETRY` the odometry pose (the true
//!   pose, i.e. where the robot is in the world, is not affected).
//!
//! Malformed input never panics the emulator: frames go through the crate's
//! [`FrameDecoder`], which drops and counts bad ones.

use std::f64::consts::{PI, TAU};
use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use botlab::hardware::mbot_serial::{
    DecoderStats, EncodersMsg, FrameDecoder, ImuMsg, MbotMessage, MotorCommandMsg, OdometryMsg,
    Timesync,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{EmulatorThread, PtyLink, gaussian, lock};

/// Standard gravity, m/s^2 (the IMU's z accelerometer reading at rest).
const GRAVITY_M_S2: f32 = 9.806_65;
/// A partial frame with no new byte for this long is dropped (spec section 6, rule 4).
const PARTIAL_FRAME_TIMEOUT: Duration = Duration::from_millis(100);
/// Output queue bound: ~1 s of sensor traffic (3 frames of 36 + 28 + 68 bytes per tick).
const OUT_QUEUE_CAP: usize = 16 * 1024;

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

/// Configuration of an [`EmulatedMbot`]. Defaults: current mbot_firmware geometry
/// (R = 0.04185 m, track 0.15572 m, 3744 counts/rev), 50 Hz, ideal motors with a 50 ms lag,
/// noiseless gyro.
#[derive(Debug, Clone, PartialEq)]
pub struct MbotEmulatorConfig {
    /// Wheel radius, metres.
    pub wheel_radius_m: f64,
    /// Distance between the wheels, metres.
    pub track_width_m: f64,
    /// Encoder counts per wheel revolution.
    pub counts_per_revolution: f64,
    /// Control loop period (W23 firmware: 20 ms).
    pub tick_period: Duration,
    /// Actual/commanded wheel speed.
    pub wheel_gains: WheelGains,
    /// First-order lag time constant of each wheel, seconds (0 = instantaneous).
    pub motor_time_constant_s: f64,
    /// Wheel speed limit, m/s (applied to the target before the gain).
    pub max_wheel_speed_m_s: f64,
    /// Sign of the reported counts per wheel `[left, right]` (+1 or -1): a board wired with
    /// the wrong polarity. The firmware's odometry uses the reported counts too.
    pub encoder_polarity: [i64; 2],
    /// Standard deviation of the gyro z noise, deg/s.
    pub gyro_noise_std_deg_s: f64,
    /// Constant gyro z bias, deg/s.
    pub gyro_bias_deg_s: f64,
    /// Seed of the noise generator (runs are deterministic for a given seed and input).
    pub seed: u64,
    /// Wrap the odometry heading to `[0, 2*pi)` like the reference firmware (else unwrapped).
    pub wrap_odometry_theta: bool,
    /// Whether sensor frames are sent once synchronised (see [`EmulatedMbot::set_sensor_output`]).
    pub sensor_output: bool,
}

impl Default for MbotEmulatorConfig {
    fn default() -> Self {
        MbotEmulatorConfig {
            wheel_radius_m: 0.04185,
            track_width_m: 0.15572,
            counts_per_revolution: 3744.0,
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
    /// Timesync frames received (only the first one is used).
    pub timesyncs_received: u64,
    /// RESET_ENCODERS frames applied.
    pub encoder_resets: u64,
    /// RESET_ODOMETRY frames applied.
    pub odometry_resets: u64,
    /// Messages of a topic the board does not consume (e.g. ODOMETRY sent by the host).
    pub ignored_messages: u64,
    /// Non-time-out I/O errors on the pty master.
    pub io_errors: u64,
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
    commands: Vec<(Instant, MotorCommandMsg)>,
    timesyncs: Vec<(Instant, Timesync)>,
    decoder: DecoderStats,
    stats: MbotEmulatorStats,
    truth: MbotTrueState,
    last_encoders: Option<EncodersMsg>,
    last_odometry: Option<OdometryMsg>,
    last_imu: Option<ImuMsg>,
    last_io_error: Option<String>,
    synced_at: Option<Instant>,
    gains: WheelGains,
}

/// A thread emulating the MBot control board behind a pseudo-terminal.
pub struct EmulatedMbot {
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
        let board = Board::new(
            config,
            link,
            Arc::clone(&shared),
            Arc::clone(&sensor_output),
            Arc::clone(&stop),
        );
        let thread = EmulatorThread::spawn("emulated-mbot", stop, move || board.run())?;
        Ok(EmulatedMbot {
            path,
            shared,
            sensor_output,
            thread,
        })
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

    /// Every motor command frame received, in order, with its arrival time.
    pub fn received_commands(&self) -> Vec<(Instant, MotorCommandMsg)> {
        lock(&self.shared).commands.clone()
    }

    /// The command being applied (the last one received).
    pub fn last_command(&self) -> Option<MotorCommandMsg> {
        lock(&self.shared).commands.last().map(|&(_, c)| c)
    }

    /// Every timesync frame received, with its arrival time.
    pub fn received_timesyncs(&self) -> Vec<(Instant, Timesync)> {
        lock(&self.shared).timesyncs.clone()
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
    pub fn last_encoders(&self) -> Option<EncodersMsg> {
        lock(&self.shared).last_encoders
    }

    pub fn last_odometry(&self) -> Option<OdometryMsg> {
        lock(&self.shared).last_odometry
    }

    pub fn last_imu(&self) -> Option<ImuMsg> {
        lock(&self.shared).last_imu
    }

    /// Frames decoded from the host (any known topic).
    pub fn frames_received_ok(&self) -> u64 {
        lock(&self.shared).decoder.frames_ok
    }

    /// Frames from the host rejected by the decoder: bad length checksum, bad message
    /// checksum, wrong length, unknown topic, or a partial frame that timed out.
    pub fn decode_errors(&self) -> u64 {
        let d = lock(&self.shared).decoder;
        d.length_checksum_errors
            + d.message_checksum_errors
            + d.wrong_length
            + d.unknown_topic
            + d.partial_timeouts
    }

    /// The decoder's detailed counters for the host -> board direction.
    pub fn decoder_stats(&self) -> DecoderStats {
        lock(&self.shared).decoder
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

/// The board: link, decoder and plant, owned by the emulator thread.
struct Board {
    cfg: MbotEmulatorConfig,
    link: PtyLink,
    decoder: FrameDecoder,
    shared: Arc<Mutex<Shared>>,
    sensor_output: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    rng: ChaCha8Rng,
    boot: Instant,
    /// `utime = pico_us + offset`, fixed by the first timesync.
    offset_us: Option<i128>,
    next_tick: Instant,
    command: MotorCommandMsg,
    gains: WheelGains,
    last_rx: Instant,
    // Plant.
    wheel_speed: [f64; 2],
    /// Continuous wheel positions in counts (before polarity).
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
            decoder: FrameDecoder::new(),
            shared,
            sensor_output,
            stop,
            boot: now,
            offset_us: None,
            next_tick: now,
            command: MotorCommandMsg::default(),
            last_rx: now,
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
                    let msgs = self.decoder.push(buf.get(..n).unwrap_or_default());
                    self.handle_all(msgs);
                }
                Ok(_) => {}
                Err(e) => {
                    self.io_error(&e);
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
            if self.decoder.has_partial() && self.last_rx.elapsed() > PARTIAL_FRAME_TIMEOUT {
                let msgs = self.decoder.expire_partial();
                self.handle_all(msgs);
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
            let decoder = *self.decoder.stats();
            lock(&self.shared).decoder = decoder;
        }
    }

    fn io_error(&mut self, e: &io::Error) {
        let mut s = lock(&self.shared);
        s.stats.io_errors += 1;
        s.last_io_error = Some(e.to_string());
    }

    fn handle_all(&mut self, msgs: Vec<MbotMessage>) {
        for m in msgs {
            self.handle(m);
        }
    }

    fn handle(&mut self, msg: MbotMessage) {
        let now = Instant::now();
        match msg {
            MbotMessage::Timesync(t) => {
                let mut s = lock(&self.shared);
                s.timesyncs.push((now, t));
                s.stats.timesyncs_received += 1;
                if self.offset_us.is_none() {
                    let pico_us = now.saturating_duration_since(self.boot).as_micros() as i128;
                    self.offset_us = Some(i128::from(t.utime_us) - pico_us);
                    self.next_tick = now + self.cfg.tick_period;
                    s.synced_at = Some(now);
                }
            }
            MbotMessage::MotorCommand(c) => {
                self.command = c;
                lock(&self.shared).commands.push((now, c));
            }
            MbotMessage::ResetEncoders(e) => {
                let [pl, pr] = self.cfg.encoder_polarity;
                self.reported = [e.left_ticks, e.right_ticks];
                // Continuous positions are in un-flipped counts.
                self.wheel_counts = [
                    e.left_ticks.saturating_mul(pl.signum()) as f64,
                    e.right_ticks.saturating_mul(pr.signum()) as f64,
                ];
                let mut s = lock(&self.shared);
                s.stats.encoder_resets += 1;
                s.truth.ticks = self.reported;
            }
            MbotMessage::ResetOdometry(o) => {
                self.odom_x = f64::from(o.x_m);
                self.odom_y = f64::from(o.y_m);
                self.odom_theta = f64::from(o.theta_rad);
                lock(&self.shared).stats.odometry_resets += 1;
            }
            MbotMessage::Odometry(_) | MbotMessage::Imu(_) | MbotMessage::Encoders(_) => {
                lock(&self.shared).stats.ignored_messages += 1;
            }
        }
    }

    fn metres_per_count(&self) -> f64 {
        TAU * self.cfg.wheel_radius_m / self.cfg.counts_per_revolution
    }

    /// One control tick: plant, encoders, odometry, IMU; frames out if enabled.
    fn tick(&mut self, tick_time: Instant) {
        self.gains = lock(&self.shared).gains;
        let dt = self.cfg.tick_period.as_secs_f64();
        let tau = self.cfg.motor_time_constant_s;
        let half_track = self.cfg.track_width_m / 2.0;
        let v = f64::from(self.command.trans_v_m_s);
        let w = f64::from(self.command.angular_v_rad_s);
        let limit = self.cfg.max_wheel_speed_m_s;
        let clamp = |s: f64| {
            if s.is_finite() {
                s.clamp(-limit, limit)
            } else {
                0.0
            }
        };
        let targets = [clamp(v - w * half_track), clamp(v + w * half_track)];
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

        // Encoders: floor of the continuous position, polarity applied, i16 deltas.
        let mpc = self.metres_per_count();
        let mut ticks = [0i64; 2];
        let mut deltas = [0i64; 2];
        for i in 0..2 {
            self.wheel_counts[i] += dist[i] / mpc;
            let pol = self.cfg.encoder_polarity[i].signum();
            // Float-to-int casts saturate; the arithmetic does too (host-chosen resets may
            // sit at the extremes of i64).
            ticks[i] = pol.saturating_mul(self.wheel_counts[i].floor() as i64);
            deltas[i] = ticks[i].saturating_sub(self.reported[i]);
        }
        self.reported = ticks;

        // Firmware odometry from the reported deltas.
        let dl = deltas[0] as f64 * mpc;
        let dr = deltas[1] as f64 * mpc;
        let ods = (dl + dr) / 2.0;
        let odth = (dr - dl) / self.cfg.track_width_m;
        let omid = self.odom_theta + odth / 2.0;
        self.odom_x += ods * omid.cos();
        self.odom_y += ods * omid.sin();
        self.odom_theta += odth;
        if self.cfg.wrap_odometry_theta {
            self.odom_theta = self.odom_theta.rem_euclid(TAU);
        }

        let pico_us = tick_time.saturating_duration_since(self.boot).as_micros() as i128;
        let utime = (pico_us + self.offset_us.unwrap_or(0)).clamp(0, i128::from(u64::MAX)) as u64;
        let to_i16 = |d: i64| d.clamp(i64::from(i16::MIN), i64::from(i16::MAX)) as i16;
        let encoders = EncodersMsg {
            utime_us: utime,
            left_ticks: ticks[0],
            right_ticks: ticks[1],
            left_delta: to_i16(deltas[0]),
            right_delta: to_i16(deltas[1]),
        };
        let odometry = OdometryMsg {
            utime_us: utime,
            x_m: self.odom_x as f32,
            y_m: self.odom_y as f32,
            theta_rad: self.odom_theta as f32,
        };
        let noise = if self.cfg.gyro_noise_std_deg_s > 0.0 {
            self.cfg.gyro_noise_std_deg_s * gaussian(&mut self.rng)
        } else {
            0.0
        };
        let gyro_z = yaw_rate.to_degrees() + self.cfg.gyro_bias_deg_s + noise;
        let v_before = (before[0] + before[1]) / 2.0;
        let v_after = (self.wheel_speed[0] + self.wheel_speed[1]) / 2.0;
        let imu = ImuMsg {
            utime_us: utime,
            gyro_deg_s: [0.0, 0.0, gyro_z as f32],
            accel_m_s2: [
                ((v_after - v_before) / dt) as f32,
                (v_after * yaw_rate) as f32,
                GRAVITY_M_S2,
            ],
            mag_ut: [0.0; 3],
            tait_bryan_rad: [0.0, 0.0, wrap_pi(self.theta) as f32],
            temperature_c: 25.0,
        };

        let (mut sent, mut dropped) = (0, 0);
        if self.sensor_output.load(Ordering::SeqCst) {
            // The tick's three frames are queued (or dropped) together, so the host always
            // sees them in order.
            let mut burst = MbotMessage::Encoders(encoders).encode();
            burst.extend(MbotMessage::Odometry(odometry).encode());
            burst.extend(MbotMessage::Imu(imu).encode());
            if self.link.queue(&burst) {
                sent = 3;
            } else {
                dropped = 3;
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
        s.last_encoders = Some(encoders);
        s.last_odometry = Some(odometry);
        s.last_imu = Some(imu);
    }
}
