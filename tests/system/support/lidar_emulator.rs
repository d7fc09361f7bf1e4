//! Emulated Slamtec RPLidar A1 (standard scan) on a pty.
//!
//! Behaviour (`shared/specs/rplidar.md`):
//!
//! * Requests are parsed from the byte stream (`A5 cmd`, or `A5 cmd size payload checksum`
//!   when bit 7 of `cmd` is set; a bad checksum drops the candidate's sync byte and hunts on).
//! * `STOP` leaves the scan state (no answer). `RESET` stops, "reboots" for
//!   [`LidarEmulatorConfig::reset_duration`] (requests are ignored meanwhile), then prints a
//!   text banner. `GET_INFO`, `GET_HEALTH`, `GET_SAMPLERATE` answer with a descriptor and
//!   payload when idle (ignored while scanning: stop first, as the SDK does).
//! * `SCAN`/`FORCE_SCAN` (also while scanning: restart) answer `A5 5A 05 00 00 40 81` and
//!   stream 5-byte standard nodes in real time: [`LidarEmulatorConfig::nodes_per_revolution`]
//!   nodes per turn at [`LidarEmulatorConfig::revolutions_per_s`], clockwise angles, the start
//!   flag on the first node of each revolution.
//! * Ranges come from a [`RangeModel`]; a seeded fraction of nodes has distance 0 (no return).
//! * Other commands (express scan, configuration, motor PWM) are recorded and ignored, as an
//!   A1 without an accessory board would for the ones it does not know.
//!
//! The motor line (DTR) cannot be observed on a pty; the emulated motor always spins.

use std::fmt;
use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use botlab::hardware::rplidar::{
    ANS_TYPE_DEVHEALTH, ANS_TYPE_DEVINFO, ANS_TYPE_MEASUREMENT, ANS_TYPE_SAMPLE_RATE,
    CMD_FLAG_HAS_PAYLOAD, DEVICE_INFO_LEN, DeviceInfo, FORCE_SCAN, GET_HEALTH, GET_INFO,
    GET_SAMPLERATE, HEALTH_LEN, Health, HealthStatus, RESET, ResponseDescriptor, SAMPLE_RATE_LEN,
    SCAN, SCAN_NODE_LEN, STOP, SYNC_BYTE, SampleRate, SendMode, encode_scan_node,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{EmulatorThread, PtyLink, gaussian, lock};

/// A partial request with no new byte for this long is dropped.
const PARTIAL_REQUEST_TIMEOUT: Duration = Duration::from_millis(50);
/// Output queue bound: ~1.5 s of scan data at 5.5 Hz x 360 nodes.
const OUT_QUEUE_CAP: usize = 16 * 1024;
/// Nodes are emitted in batches at most this far apart.
const BATCH_PERIOD: Duration = Duration::from_millis(4);
/// Largest distance representable on the wire (q2 fixed point in a u16), metres.
const MAX_RANGE_M: f64 = 65_535.0 / 4000.0;

/// Where the ranges come from.
#[derive(Clone)]
pub enum RangeModel {
    /// The lidar at the centre of an axis-aligned square room of the given half-width (m):
    /// range = `h / max(|cos a|, |sin a|)`. Default: 2 m (a 4 m x 4 m room).
    SquareRoom { half_width_m: f64 },
    /// Any function of the wire angle: degrees, **clockwise** from the lidar's 0 mark, in
    /// `[0, 360)`, exactly as encoded in the node (after q6 rounding). Returns metres; a
    /// non-finite or non-positive value produces a zero-distance (invalid) node.
    /// The driver's robot-frame CCW angle is `wrap(mount_yaw - angle_cw)`.
    Function(Arc<dyn Fn(f64) -> f64 + Send + Sync>),
}

impl RangeModel {
    /// Wraps a closure of the clockwise wire angle in degrees.
    pub fn function(f: impl Fn(f64) -> f64 + Send + Sync + 'static) -> Self {
        RangeModel::Function(Arc::new(f))
    }

    /// Range in metres at the clockwise wire angle `angle_cw_deg`.
    pub fn range_m(&self, angle_cw_deg: f64) -> f64 {
        match self {
            RangeModel::SquareRoom { half_width_m } => {
                let a = angle_cw_deg.to_radians();
                half_width_m / a.cos().abs().max(a.sin().abs())
            }
            RangeModel::Function(f) => f(angle_cw_deg),
        }
    }
}

impl Default for RangeModel {
    fn default() -> Self {
        RangeModel::SquareRoom { half_width_m: 2.0 }
    }
}

impl fmt::Debug for RangeModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RangeModel::SquareRoom { half_width_m } => f
                .debug_struct("SquareRoom")
                .field("half_width_m", half_width_m)
                .finish(),
            RangeModel::Function(_) => f.write_str("Function(..)"),
        }
    }
}

/// Configuration of an [`EmulatedLidar`].
#[derive(Debug, Clone)]
pub struct LidarEmulatorConfig {
    /// Rotation rate, revolutions per second (A1: ~5.5).
    pub revolutions_per_s: f64,
    /// Nodes per revolution (A1 standard scan: ~360).
    pub nodes_per_revolution: usize,
    /// Wire angle of the first node of each revolution, degrees clockwise.
    pub angle_offset_deg: f64,
    /// Ranges.
    pub range: RangeModel,
    /// Fraction of nodes sent with distance 0 (no return), 0..=1.
    pub invalid_fraction: f64,
    /// Standard deviation of Gaussian range noise, metres (0 = exact).
    pub range_noise_std_m: f64,
    /// Quality of valid nodes (0..63); invalid nodes have quality 0.
    pub quality: u8,
    /// Seed for the invalid-node choice and the noise.
    pub seed: u64,
    /// GET_INFO payload (default: model 0x18, firmware 1.29, hardware 7).
    pub device_info: DeviceInfo,
    /// GET_HEALTH payload (default OK, error code 0); changeable with
    /// [`EmulatedLidar::set_health`].
    pub health: Health,
    /// Time the core "reboots" after RESET before it answers again.
    pub reset_duration: Duration,
    /// Text printed after a RESET (the A1 prints a boot banner).
    pub reset_banner: Vec<u8>,
}

impl Default for LidarEmulatorConfig {
    fn default() -> Self {
        LidarEmulatorConfig {
            revolutions_per_s: 5.5,
            nodes_per_revolution: 360,
            angle_offset_deg: 0.0,
            range: RangeModel::default(),
            invalid_fraction: 0.0,
            range_noise_std_m: 0.0,
            quality: 47,
            seed: 0x4C49_4441,
            device_info: DeviceInfo {
                model: 0x18,
                firmware_major: 1,
                firmware_minor: 29,
                hardware: 7,
                serial: *b"EMULATED-A1M8-01",
            },
            health: Health {
                status: HealthStatus::Ok,
                error_code: 0,
            },
            reset_duration: Duration::from_millis(20),
            reset_banner: b"RP LIDAR System.\r\nFirmware Ver 1.29 - rc0, HW Ver 7\r\nmodel: 24\r\n"
                .to_vec(),
        }
    }
}

/// Counters of an [`EmulatedLidar`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LidarEmulatorStats {
    /// Nodes queued for the host.
    pub nodes_sent: u64,
    /// Of those, zero-distance nodes.
    pub invalid_nodes_sent: u64,
    /// Nodes not sent because streaming was paused (the rotation goes on).
    pub nodes_skipped_paused: u64,
    /// Nodes dropped because the host stopped reading and the output queue filled.
    pub nodes_dropped: u64,
    /// Revolutions started (nodes with the start flag sent).
    pub revolutions_started: u64,
    /// SCAN/FORCE_SCAN requests that started a scan.
    pub scans_started: u64,
    /// Answers (descriptor + payload) sent to GET_INFO/GET_HEALTH/GET_SAMPLERATE.
    pub answers_sent: u64,
    /// Requests ignored (while scanning or rebooting, or unsupported).
    pub requests_ignored: u64,
    /// Candidate requests dropped for a bad checksum or a time-out.
    pub bad_requests: u64,
    /// Bytes before a sync byte, skipped by the request parser.
    pub garbage_bytes: u64,
    /// Non-time-out I/O errors on the pty master.
    pub io_errors: u64,
}

#[derive(Debug)]
struct Shared {
    requests: Vec<(Instant, u8, Vec<u8>)>,
    stats: LidarEmulatorStats,
    health: Health,
    range: RangeModel,
    invalid_fraction: f64,
    scanning: bool,
    last_io_error: Option<String>,
}

/// A thread emulating an RPLidar A1 behind a pseudo-terminal.
pub struct EmulatedLidar {
    path: String,
    shared: Arc<Mutex<Shared>>,
    paused: Arc<AtomicBool>,
    thread: EmulatorThread,
}

impl EmulatedLidar {
    /// Opens a pty and starts the lidar's thread.
    pub fn spawn(config: LidarEmulatorConfig) -> io::Result<EmulatedLidar> {
        if !(config.revolutions_per_s > 0.0
            && config.revolutions_per_s.is_finite()
            && config.nodes_per_revolution > 0
            && (0.0..=1.0).contains(&config.invalid_fraction))
        {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("invalid lidar emulator configuration: {config:?}"),
            ));
        }
        let link = PtyLink::open(OUT_QUEUE_CAP)?;
        let path = link.path().to_string();
        let shared = Arc::new(Mutex::new(Shared {
            requests: Vec::new(),
            stats: LidarEmulatorStats::default(),
            health: config.health,
            range: config.range.clone(),
            invalid_fraction: config.invalid_fraction,
            scanning: false,
            last_io_error: None,
        }));
        let paused = Arc::new(AtomicBool::new(false));
        let stop = Arc::new(AtomicBool::new(false));
        let core = Core {
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            cfg: config,
            link,
            shared: Arc::clone(&shared),
            paused: Arc::clone(&paused),
            stop: Arc::clone(&stop),
            rx: Vec::new(),
            last_rx: Instant::now(),
            mode: Mode::Idle,
        };
        let thread = EmulatorThread::spawn("emulated-lidar", stop, move || core.run())?;
        Ok(EmulatedLidar {
            path,
            shared,
            paused,
            thread,
        })
    }

    /// Path of the pty slave to open as the lidar's serial port.
    pub fn port_path(&self) -> String {
        self.path.clone()
    }

    /// `true` stops sending nodes while staying in the scan state (the head keeps turning,
    /// so the nodes of the paused time are lost); `false` resumes mid-revolution.
    pub fn set_streaming_paused(&self, paused: bool) {
        self.paused.store(paused, Ordering::SeqCst);
    }

    /// Health reported from now on.
    pub fn set_health(&self, health: Health) {
        lock(&self.shared).health = health;
    }

    /// Range model used from the next node on.
    pub fn set_range_model(&self, range: RangeModel) {
        lock(&self.shared).range = range;
    }

    /// Fraction of zero-distance nodes from the next node on (clamped to 0..=1).
    pub fn set_invalid_fraction(&self, fraction: f64) {
        lock(&self.shared).invalid_fraction = if fraction.is_finite() {
            fraction.clamp(0.0, 1.0)
        } else {
            0.0
        };
    }

    /// Command bytes of every complete request received, in order (including ignored ones).
    pub fn requests_received(&self) -> Vec<u8> {
        lock(&self.shared)
            .requests
            .iter()
            .map(|&(_, cmd, _)| cmd)
            .collect()
    }

    /// Every complete request with its arrival time and payload.
    pub fn request_log(&self) -> Vec<(Instant, u8, Vec<u8>)> {
        lock(&self.shared).requests.clone()
    }

    /// Whether a scan is in progress.
    pub fn is_scanning(&self) -> bool {
        lock(&self.shared).scanning
    }

    /// Emulator counters.
    pub fn stats(&self) -> LidarEmulatorStats {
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

#[derive(Debug, Clone, Copy)]
enum Mode {
    Idle,
    /// Streaming since `started`; `next` is the index of the next node due.
    Scanning {
        started: Instant,
        next: u64,
    },
    Rebooting {
        until: Instant,
    },
}

/// The lidar core, owned by the emulator thread.
struct Core {
    cfg: LidarEmulatorConfig,
    link: PtyLink,
    shared: Arc<Mutex<Shared>>,
    paused: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    rng: ChaCha8Rng,
    /// Unparsed request bytes (bounded: a request is at most 259 bytes).
    rx: Vec<u8>,
    last_rx: Instant,
    mode: Mode,
}

/// Outcome of parsing the front of the request buffer.
enum Parsed {
    NeedMore,
    /// Bytes dropped; look again.
    Skipped,
    Request(u8, Vec<u8>),
}

impl Core {
    fn run(mut self) {
        let mut buf = [0u8; 512];
        while !self.stop.load(Ordering::SeqCst) {
            match self.link.read(&mut buf, BATCH_PERIOD) {
                Ok(n) if n > 0 => {
                    self.last_rx = Instant::now();
                    self.rx.extend_from_slice(buf.get(..n).unwrap_or_default());
                    self.parse_requests();
                }
                Ok(_) => {}
                Err(e) => {
                    self.io_error(&e);
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
            if !self.rx.is_empty() && self.last_rx.elapsed() > PARTIAL_REQUEST_TIMEOUT {
                // Drop the stale candidate's sync byte and hunt on.
                self.rx.remove(0);
                lock(&self.shared).stats.bad_requests += 1;
                self.parse_requests();
            }
            if let Mode::Rebooting { until } = self.mode
                && Instant::now() >= until
            {
                self.mode = Mode::Idle;
                let banner = self.cfg.reset_banner.clone();
                self.link.queue(&banner);
            }
            self.stream();
            if let Err(e) = self.link.pump() {
                self.io_error(&e);
            }
        }
    }

    fn io_error(&mut self, e: &io::Error) {
        let mut s = lock(&self.shared);
        s.stats.io_errors += 1;
        s.last_io_error = Some(e.to_string());
    }

    fn parse_requests(&mut self) {
        loop {
            match self.parse_one() {
                Parsed::NeedMore => return,
                Parsed::Skipped => {}
                Parsed::Request(cmd, payload) => {
                    lock(&self.shared)
                        .requests
                        .push((Instant::now(), cmd, payload));
                    self.handle(cmd);
                }
            }
        }
    }

    fn parse_one(&mut self) -> Parsed {
        let Some(&first) = self.rx.first() else {
            return Parsed::NeedMore;
        };
        if first != SYNC_BYTE {
            let junk = self
                .rx
                .iter()
                .position(|&b| b == SYNC_BYTE)
                .unwrap_or(self.rx.len());
            self.rx.drain(..junk);
            lock(&self.shared).stats.garbage_bytes += junk as u64;
            return Parsed::Skipped;
        }
        let Some(&cmd) = self.rx.get(1) else {
            return Parsed::NeedMore;
        };
        if cmd & CMD_FLAG_HAS_PAYLOAD == 0 {
            self.rx.drain(..2);
            return Parsed::Request(cmd, Vec::new());
        }
        let Some(&size) = self.rx.get(2) else {
            return Parsed::NeedMore;
        };
        let total = 3 + usize::from(size) + 1;
        let Some(packet) = self.rx.get(..total) else {
            return Parsed::NeedMore;
        };
        let (body, checksum) = packet.split_at(total - 1);
        let xor = body.iter().fold(0u8, |acc, b| acc ^ b);
        if checksum.first() != Some(&xor) {
            self.rx.remove(0);
            lock(&self.shared).stats.bad_requests += 1;
            return Parsed::Skipped;
        }
        let payload = body.get(3..).unwrap_or_default().to_vec();
        self.rx.drain(..total);
        Parsed::Request(cmd, payload)
    }

    fn handle(&mut self, cmd: u8) {
        let rebooting = matches!(self.mode, Mode::Rebooting { .. });
        let scanning = matches!(self.mode, Mode::Scanning { .. });
        match cmd {
            _ if rebooting => self.ignored(),
            STOP => self.set_mode(Mode::Idle),
            RESET => {
                let until = Instant::now() + self.cfg.reset_duration;
                self.set_mode(Mode::Rebooting { until });
            }
            SCAN | FORCE_SCAN => {
                self.answer(ANS_TYPE_MEASUREMENT, SCAN_NODE_LEN, SendMode::Multiple, &[]);
                self.set_mode(Mode::Scanning {
                    started: Instant::now(),
                    next: 0,
                });
                lock(&self.shared).stats.scans_started += 1;
            }
            _ if scanning => self.ignored(),
            GET_INFO => {
                let info = self.cfg.device_info.to_bytes();
                self.answer(ANS_TYPE_DEVINFO, DEVICE_INFO_LEN, SendMode::Single, &info);
            }
            GET_HEALTH => {
                let health = lock(&self.shared).health.to_bytes();
                self.answer(ANS_TYPE_DEVHEALTH, HEALTH_LEN, SendMode::Single, &health);
            }
            GET_SAMPLERATE => {
                let node_rate = self.cfg.revolutions_per_s * self.cfg.nodes_per_revolution as f64;
                let std_us = (1.0e6 / node_rate).round().clamp(1.0, f64::from(u16::MAX)) as u16;
                let rate = SampleRate {
                    std_sample_duration_us: std_us,
                    express_sample_duration_us: (std_us / 2).max(1),
                };
                self.answer(
                    ANS_TYPE_SAMPLE_RATE,
                    SAMPLE_RATE_LEN,
                    SendMode::Single,
                    &rate.to_bytes(),
                );
            }
            _ => self.ignored(),
        }
    }

    fn ignored(&mut self) {
        lock(&self.shared).stats.requests_ignored += 1;
    }

    fn set_mode(&mut self, mode: Mode) {
        self.mode = mode;
        lock(&self.shared).scanning = matches!(mode, Mode::Scanning { .. });
    }

    /// Queues a descriptor and its payload as one message.
    fn answer(&mut self, data_type: u8, len: usize, mode: SendMode, payload: &[u8]) {
        let desc = ResponseDescriptor {
            len: len as u32,
            mode,
            data_type,
        };
        let mut out = desc.to_bytes().to_vec();
        out.extend_from_slice(payload);
        self.link.queue(&out);
        if mode == SendMode::Single {
            lock(&self.shared).stats.answers_sent += 1;
        }
    }

    /// Emits the nodes that are due by now.
    fn stream(&mut self) {
        let Mode::Scanning { started, next } = self.mode else {
            return;
        };
        let per_rev = self.cfg.nodes_per_revolution as u64;
        let node_rate = self.cfg.revolutions_per_s * per_rev as f64;
        let due = (started.elapsed().as_secs_f64() * node_rate).floor() as u64;
        if due <= next {
            return;
        }
        // More than two revolutions behind (the thread stalled): skip ahead, like a UART
        // overrun would, rather than bursting.
        let first = next.max(due.saturating_sub(2 * per_rev));
        let paused = self.paused.load(Ordering::SeqCst);
        let (range, invalid_fraction) = {
            let s = lock(&self.shared);
            (s.range.clone(), s.invalid_fraction)
        };
        let mut bytes = Vec::with_capacity((due - first) as usize * SCAN_NODE_LEN);
        let mut st = LidarEmulatorStats::default();
        for k in first..due {
            if paused {
                st.nodes_skipped_paused += 1;
                continue;
            }
            let index = k % per_rev;
            let start = index == 0;
            let angle = (self.cfg.angle_offset_deg + index as f64 * 360.0 / per_rev as f64)
                .rem_euclid(360.0);
            let angle_q6 = ((angle * 64.0).round() as u32 % (360 * 64)) as u16;
            let wire_angle = f64::from(angle_q6) / 64.0;
            let mut distance_q2 = 0u16;
            if !(invalid_fraction > 0.0 && self.rng.random::<f64>() < invalid_fraction) {
                let mut r = range.range_m(wire_angle);
                if self.cfg.range_noise_std_m > 0.0 {
                    r += self.cfg.range_noise_std_m * gaussian(&mut self.rng);
                }
                if r.is_finite() && r > 0.0 {
                    distance_q2 = (r.min(MAX_RANGE_M) * 4000.0).round() as u16;
                }
            }
            let quality = if distance_q2 == 0 {
                0
            } else {
                self.cfg.quality
            };
            bytes.extend_from_slice(&encode_scan_node(start, quality, angle_q6, distance_q2));
            st.nodes_sent += 1;
            st.invalid_nodes_sent += u64::from(distance_q2 == 0);
            st.revolutions_started += u64::from(start);
        }
        self.mode = Mode::Scanning { started, next: due };
        if !bytes.is_empty() && !self.link.queue(&bytes) {
            st.nodes_dropped = st.nodes_sent;
            st.nodes_sent = 0;
            st.invalid_nodes_sent = 0;
            st.revolutions_started = 0;
        }
        let mut s = lock(&self.shared);
        s.stats.nodes_sent += st.nodes_sent;
        s.stats.invalid_nodes_sent += st.invalid_nodes_sent;
        s.stats.nodes_skipped_paused += st.nodes_skipped_paused;
        s.stats.nodes_dropped += st.nodes_dropped;
        s.stats.revolutions_started += st.revolutions_started;
    }
}
