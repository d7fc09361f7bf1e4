//! Slamtec RPLidar A1 serial protocol (standard scan) and a transport-agnostic driver.
//!
//! Implements `shared/specs/rplidar.md`:
//!
//! * request encoding ([`encode_request`], command constants),
//! * response descriptors ([`ResponseDescriptor`], [`find_descriptor`]),
//! * single-response payloads ([`DeviceInfo`], [`Health`], [`SampleRate`]),
//! * the 5-byte standard scan node ([`ScanNode`]),
//! * a streaming, resynchronising revolution assembler ([`ScanAssembler`]) that converts the
//!   lidar's clockwise angles into counter-clockwise robot-frame angles and keeps every node
//!   in acquisition order (the scan contract of `LidarScan`),
//! * a driver state machine ([`RplidarDriver`]) over any `Read + Write` byte stream, with the
//!   A1's DTR motor line abstracted behind [`MotorLine`].
//!
//! Nothing here panics on data coming from the device: every length is checked and every
//! buffer is bounded.

use std::collections::VecDeque;
use std::f64::consts::{PI, TAU};
use std::io::{ErrorKind, Read, Write};
use std::time::{Duration, Instant};

// ---------------------------------------------------------------------------------------------
// Protocol constants
// ---------------------------------------------------------------------------------------------

/// First byte of every request and of every response descriptor.
pub const SYNC_BYTE: u8 = 0xA5;
/// Second byte of a response descriptor.
pub const SYNC_BYTE2: u8 = 0x5A;
/// Bit 7 of a command byte: the request carries `size`, payload and checksum.
pub const CMD_FLAG_HAS_PAYLOAD: u8 = 0x80;

/// Leave the scan state. No response; wait ~100 ms before the next request.
pub const STOP: u8 = 0x25;
/// Reboot the lidar core. No response; the device may print a text banner.
pub const RESET: u8 = 0x40;
/// Start a standard scan (descriptor type 0x81, 5-byte nodes).
pub const SCAN: u8 = 0x20;
/// Start a standard scan regardless of rotation speed.
pub const FORCE_SCAN: u8 = 0x21;
/// Request device info (descriptor type 0x04, 20 bytes).
pub const GET_INFO: u8 = 0x50;
/// Request device health (descriptor type 0x06, 3 bytes).
pub const GET_HEALTH: u8 = 0x52;
/// Request sample durations (descriptor type 0x15, 4 bytes).
pub const GET_SAMPLERATE: u8 = 0x59;
/// Start an express scan (payload: u8 mode, u16 flags, u16 param). Not decoded by this module.
pub const EXPRESS_SCAN: u8 = 0x82;
/// Get a configuration entry (firmware >= 1.24).
pub const GET_LIDAR_CONF: u8 = 0x84;
/// Set the motor PWM (A2/A3 accessory board only; the A1 uses the DTR line).
pub const SET_MOTOR_PWM: u8 = 0xF0;
/// Query the accessory board flags (bit 0 = motor PWM control supported).
pub const GET_ACC_BOARD_FLAG: u8 = 0xFF;

/// Largest PWM accepted by [`SET_MOTOR_PWM`].
pub const MAX_MOTOR_PWM: u16 = 1023;
/// The SDK's default PWM for [`SET_MOTOR_PWM`].
pub const DEFAULT_MOTOR_PWM: u16 = 660;

/// Descriptor data type of standard scan nodes.
pub const ANS_TYPE_MEASUREMENT: u8 = 0x81;
/// Descriptor data type of legacy express scan capsules.
pub const ANS_TYPE_MEASUREMENT_CAPSULED: u8 = 0x82;
/// Descriptor data type of device info.
pub const ANS_TYPE_DEVINFO: u8 = 0x04;
/// Descriptor data type of device health.
pub const ANS_TYPE_DEVHEALTH: u8 = 0x06;
/// Descriptor data type of the sample rate.
pub const ANS_TYPE_SAMPLE_RATE: u8 = 0x15;

/// Length of a response descriptor on the wire.
pub const DESCRIPTOR_LEN: usize = 7;
/// Length of a standard scan node on the wire.
pub const SCAN_NODE_LEN: usize = 5;
/// Length of the device info payload.
pub const DEVICE_INFO_LEN: usize = 20;
/// Length of the health payload.
pub const HEALTH_LEN: usize = 3;
/// Length of the sample rate payload.
pub const SAMPLE_RATE_LEN: usize = 4;

/// Mask of the length bits of a descriptor's 32-bit length/mode word.
const DESCRIPTOR_LEN_MASK: u32 = 0x3FFF_FFFF;
/// Largest single-response payload the driver is willing to read (protects against garbage).
const MAX_SINGLE_PAYLOAD: u32 = 256;

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// A byte sequence from the device could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ParseError {
    /// The input has the wrong number of bytes.
    #[error("{what}: expected {expected} bytes, got {got}")]
    Length {
        /// What was being parsed.
        what: &'static str,
        /// Bytes required.
        expected: usize,
        /// Bytes supplied.
        got: usize,
    },
    /// A response descriptor does not start with `A5 5A`.
    #[error("response descriptor starts with {0:#04x} {1:#04x}, expected 0xa5 0x5a")]
    BadSync(u8, u8),
    /// A scan node fails its S/!S or C check bits.
    #[error("scan node fails its check bits (S={s}, !S={not_s}, C={c}; need !S = NOT S and C = 1)")]
    NodeCheck {
        /// Start bit.
        s: u8,
        /// Inverted start bit.
        not_s: u8,
        /// Check bit.
        c: u8,
    },
}

/// Errors of the [`RplidarDriver`].
#[derive(Debug, thiserror::Error)]
pub enum RplidarError {
    /// The byte stream failed (other than a read time-out, which means "no data yet").
    #[error("lidar serial I/O failed: {0}")]
    Io(#[from] std::io::Error),
    /// The device did not answer in time.
    #[error("timed out after {waited:?} waiting for {what} from the lidar")]
    Timeout {
        /// What the driver was waiting for.
        what: &'static str,
        /// How long it waited.
        waited: Duration,
    },
    /// A response descriptor arrived but does not fit the request.
    #[error(
        "unexpected response descriptor to {request}: got type {got_type:#04x}, length {got_len}, \
         mode {got_mode:?}; expected type {expected_type:#04x}"
    )]
    UnexpectedDescriptor {
        /// The request being answered.
        request: &'static str,
        /// Data type the request should produce.
        expected_type: u8,
        /// Data type received.
        got_type: u8,
        /// Length received.
        got_len: u32,
        /// Send mode received.
        got_mode: SendMode,
    },
    /// A payload could not be decoded.
    #[error("malformed lidar response: {0}")]
    Parse(#[from] ParseError),
    /// The lidar reports health ERROR; the reference driver refuses to scan.
    #[error(
        "lidar health is ERROR (error code {code:#06x}); refusing to start scanning \
         (a reset() may recover it)"
    )]
    HealthError {
        /// The device's error code.
        code: u16,
    },
    /// `read_revolutions` was called while not scanning.
    #[error("the lidar is not scanning: call start_scan() first")]
    NotScanning,
    /// A request that needs the idle state was issued while scanning.
    #[error("cannot send {0} while the lidar is scanning: call stop() first")]
    Busy(&'static str),
    /// No valid scan node arrived for longer than the no-data timeout. Calling
    /// [`RplidarDriver::start_scan`] again sends STOP and restarts; if that fails too, reopen
    /// the port ([`RplidarDriver::into_inner`]).
    #[error(
        "no valid scan data for {0:?}: the lidar may be unplugged or stalled; \
         stop, reopen the port and restart the scan"
    )]
    NoData(Duration),
}

// ---------------------------------------------------------------------------------------------
// Requests
// ---------------------------------------------------------------------------------------------

/// Encodes a request packet.
///
/// Without bit 7 of `cmd` set the packet is `A5 <cmd>` and `payload` is ignored. With it, the
/// packet is `A5 <cmd> <size> <payload...> <checksum>` where the checksum is the XOR of all the
/// preceding bytes. The size field is one byte, so only the first 255 payload bytes are sent.
pub fn encode_request(cmd: u8, payload: &[u8]) -> Vec<u8> {
    if cmd & CMD_FLAG_HAS_PAYLOAD == 0 {
        return vec![SYNC_BYTE, cmd];
    }
    let payload = payload.get(..usize::from(u8::MAX)).unwrap_or(payload);
    let size = u8::try_from(payload.len()).unwrap_or(u8::MAX);
    let mut out = Vec::with_capacity(payload.len() + 4);
    out.extend_from_slice(&[SYNC_BYTE, cmd, size]);
    out.extend_from_slice(payload);
    let checksum = out.iter().fold(0u8, |acc, b| acc ^ b);
    out.push(checksum);
    out
}

/// `SET_MOTOR_PWM` request (A2/A3 only); `pwm` is clamped to [`MAX_MOTOR_PWM`].
pub fn encode_set_motor_pwm(pwm: u16) -> Vec<u8> {
    encode_request(SET_MOTOR_PWM, &pwm.min(MAX_MOTOR_PWM).to_le_bytes())
}

/// Legacy `EXPRESS_SCAN` request (working mode 0, flags 0, param 0).
pub fn encode_express_scan_legacy() -> Vec<u8> {
    encode_request(EXPRESS_SCAN, &[0; 5])
}

// ---------------------------------------------------------------------------------------------
// Response descriptor
// ---------------------------------------------------------------------------------------------

/// Send mode of a response descriptor (bits 30..31 of the length word).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SendMode {
    /// One response unit.
    Single,
    /// A stream of response units until STOP.
    Multiple,
    /// Modes 2 and 3 are not defined by the protocol.
    Reserved(u8),
}

impl SendMode {
    /// Decodes the two mode bits (only the low two bits of `bits` are used).
    pub fn from_bits(bits: u8) -> Self {
        match bits & 0b11 {
            0 => SendMode::Single,
            1 => SendMode::Multiple,
            other => SendMode::Reserved(other),
        }
    }

    /// The two mode bits.
    pub fn bits(self) -> u8 {
        match self {
            SendMode::Single => 0,
            SendMode::Multiple => 1,
            SendMode::Reserved(b) => b & 0b11,
        }
    }
}

/// The 7-byte header the lidar sends before response data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ResponseDescriptor {
    /// Bytes per response unit (30 bits).
    pub len: u32,
    /// Single or multiple responses.
    pub mode: SendMode,
    /// Data type (e.g. [`ANS_TYPE_MEASUREMENT`]).
    pub data_type: u8,
}

impl ResponseDescriptor {
    /// Parses exactly [`DESCRIPTOR_LEN`] bytes starting with `A5 5A`.
    pub fn parse(bytes: &[u8]) -> Result<Self, ParseError> {
        let &[s1, s2, l0, l1, l2, l3, data_type] = bytes else {
            return Err(ParseError::Length {
                what: "response descriptor",
                expected: DESCRIPTOR_LEN,
                got: bytes.len(),
            });
        };
        if s1 != SYNC_BYTE || s2 != SYNC_BYTE2 {
            return Err(ParseError::BadSync(s1, s2));
        }
        let word = u32::from_le_bytes([l0, l1, l2, l3]);
        let mode_bits = u8::try_from(word >> 30).unwrap_or(0);
        Ok(ResponseDescriptor {
            len: word & DESCRIPTOR_LEN_MASK,
            mode: SendMode::from_bits(mode_bits),
            data_type,
        })
    }

    /// Encodes the descriptor (lengths above 30 bits are masked).
    pub fn to_bytes(&self) -> [u8; DESCRIPTOR_LEN] {
        let word = (self.len & DESCRIPTOR_LEN_MASK) | (u32::from(self.mode.bits()) << 30);
        let [l0, l1, l2, l3] = word.to_le_bytes();
        [SYNC_BYTE, SYNC_BYTE2, l0, l1, l2, l3, self.data_type]
    }
}

/// Finds the first complete descriptor (`A5 5A` + 5 bytes) in `buf`, skipping any garbage
/// before it. Returns the offset of its first byte and the descriptor.
pub fn find_descriptor(buf: &[u8]) -> Option<(usize, ResponseDescriptor)> {
    buf.windows(DESCRIPTOR_LEN)
        .enumerate()
        .find_map(|(i, w)| ResponseDescriptor::parse(w).ok().map(|d| (i, d)))
}

/// Offset of the first `A5 5A` pair in `buf`, or, if none, of a trailing lone `A5`.
fn find_sync(buf: &[u8]) -> Option<usize> {
    buf.windows(2)
        .position(|w| w == [SYNC_BYTE, SYNC_BYTE2])
        .or_else(|| match buf.last() {
            Some(&SYNC_BYTE) => Some(buf.len() - 1),
            _ => None,
        })
}

// ---------------------------------------------------------------------------------------------
// Single-response payloads
// ---------------------------------------------------------------------------------------------

/// Device info (response to [`GET_INFO`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct DeviceInfo {
    /// Model byte; the high nibble is the major id (A1 -> 0x1x).
    pub model: u8,
    /// Firmware major version (high byte of the u16).
    pub firmware_major: u8,
    /// Firmware minor version (low byte of the u16).
    pub firmware_minor: u8,
    /// Hardware version.
    pub hardware: u8,
    /// Serial number bytes.
    pub serial: [u8; 16],
}

impl DeviceInfo {
    /// Parses exactly [`DEVICE_INFO_LEN`] bytes.
    pub fn parse(bytes: &[u8]) -> Result<Self, ParseError> {
        let Ok(&[model, fw_minor, fw_major, hardware, ref serial @ ..]) =
            <&[u8; DEVICE_INFO_LEN]>::try_from(bytes)
        else {
            return Err(ParseError::Length {
                what: "device info",
                expected: DEVICE_INFO_LEN,
                got: bytes.len(),
            });
        };
        Ok(DeviceInfo {
            model,
            firmware_major: fw_major,
            firmware_minor: fw_minor,
            hardware,
            serial: *serial,
        })
    }

    /// Encodes the payload (inverse of [`DeviceInfo::parse`]).
    pub fn to_bytes(&self) -> [u8; DEVICE_INFO_LEN] {
        let mut out = [0u8; DEVICE_INFO_LEN];
        let (head, serial) = out.split_at_mut(4);
        head.copy_from_slice(&[
            self.model,
            self.firmware_minor,
            self.firmware_major,
            self.hardware,
        ]);
        serial.copy_from_slice(&self.serial);
        out
    }

    /// Major model id (high nibble of the model byte): 1 = A1, 2 = A2, 3 = A3, ...
    pub fn model_major_id(&self) -> u8 {
        self.model >> 4
    }

    /// Serial number as 32 upper-case hex digits (as the SDK prints it).
    pub fn serial_hex(&self) -> String {
        self.serial.iter().map(|b| format!("{b:02X}")).collect()
    }
}

/// Health status byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum HealthStatus {
    /// 0.
    Ok,
    /// 1.
    Warning,
    /// 2: the reference driver refuses to scan.
    Error,
    /// Any other value.
    Unknown(u8),
}

impl HealthStatus {
    /// Decodes the status byte.
    pub fn from_byte(b: u8) -> Self {
        match b {
            0 => HealthStatus::Ok,
            1 => HealthStatus::Warning,
            2 => HealthStatus::Error,
            other => HealthStatus::Unknown(other),
        }
    }

    /// The status byte.
    pub fn to_byte(self) -> u8 {
        match self {
            HealthStatus::Ok => 0,
            HealthStatus::Warning => 1,
            HealthStatus::Error => 2,
            HealthStatus::Unknown(b) => b,
        }
    }
}

/// Device health (response to [`GET_HEALTH`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Health {
    /// Status.
    pub status: HealthStatus,
    /// Device error code.
    pub error_code: u16,
}

impl Health {
    /// Parses exactly [`HEALTH_LEN`] bytes.
    pub fn parse(bytes: &[u8]) -> Result<Self, ParseError> {
        let &[status, e0, e1] = bytes else {
            return Err(ParseError::Length {
                what: "device health",
                expected: HEALTH_LEN,
                got: bytes.len(),
            });
        };
        Ok(Health {
            status: HealthStatus::from_byte(status),
            error_code: u16::from_le_bytes([e0, e1]),
        })
    }

    /// Encodes the payload.
    pub fn to_bytes(&self) -> [u8; HEALTH_LEN] {
        let [e0, e1] = self.error_code.to_le_bytes();
        [self.status.to_byte(), e0, e1]
    }
}

/// Sample durations (response to [`GET_SAMPLERATE`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SampleRate {
    /// Time per sample in standard scan mode, microseconds.
    pub std_sample_duration_us: u16,
    /// Time per sample in express scan mode, microseconds.
    pub express_sample_duration_us: u16,
}

impl SampleRate {
    /// Parses exactly [`SAMPLE_RATE_LEN`] bytes.
    pub fn parse(bytes: &[u8]) -> Result<Self, ParseError> {
        let &[a0, a1, b0, b1] = bytes else {
            return Err(ParseError::Length {
                what: "sample rate",
                expected: SAMPLE_RATE_LEN,
                got: bytes.len(),
            });
        };
        Ok(SampleRate {
            std_sample_duration_us: u16::from_le_bytes([a0, a1]),
            express_sample_duration_us: u16::from_le_bytes([b0, b1]),
        })
    }

    /// Encodes the payload.
    pub fn to_bytes(&self) -> [u8; SAMPLE_RATE_LEN] {
        let [a0, a1] = self.std_sample_duration_us.to_le_bytes();
        let [b0, b1] = self.express_sample_duration_us.to_le_bytes();
        [a0, a1, b0, b1]
    }

    /// Standard-scan samples per second (`None` if the duration is 0).
    pub fn std_samples_per_second(&self) -> Option<f32> {
        (self.std_sample_duration_us != 0).then(|| 1.0e6 / f32::from(self.std_sample_duration_us))
    }
}

// ---------------------------------------------------------------------------------------------
// Standard scan node
// ---------------------------------------------------------------------------------------------

/// One decoded standard scan node, as on the wire (clockwise angle).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanNode {
    /// S bit: first node of a new revolution.
    pub start: bool,
    /// Quality 0..63.
    pub quality: u8,
    /// Angle in degrees, clockwise seen from above (0..512 representable, 0..360 expected).
    pub angle_deg: f32,
    /// Distance in millimetres; 0 means no return.
    pub distance_mm: f32,
}

impl ScanNode {
    /// Decodes a node, or `None` if the S/!S or C check fails.
    pub fn decode(bytes: [u8; SCAN_NODE_LEN]) -> Option<Self> {
        let [b0, b1, b2, b3, b4] = bytes;
        let s = b0 & 1;
        let not_s = (b0 >> 1) & 1;
        let c = b1 & 1;
        if s ^ not_s != 1 || c != 1 {
            return None;
        }
        let angle_q6 = u16::from_le_bytes([b1, b2]) >> 1;
        let distance_q2 = u16::from_le_bytes([b3, b4]);
        Some(ScanNode {
            start: s == 1,
            quality: b0 >> 2,
            angle_deg: f32::from(angle_q6) / 64.0,
            distance_mm: f32::from(distance_q2) / 4.0,
        })
    }

    /// Decodes exactly [`SCAN_NODE_LEN`] bytes with a descriptive error.
    pub fn parse(bytes: &[u8]) -> Result<Self, ParseError> {
        let arr: [u8; SCAN_NODE_LEN] = bytes.try_into().map_err(|_| ParseError::Length {
            what: "scan node",
            expected: SCAN_NODE_LEN,
            got: bytes.len(),
        })?;
        let [b0, b1, ..] = arr;
        Self::decode(arr).ok_or(ParseError::NodeCheck {
            s: b0 & 1,
            not_s: (b0 >> 1) & 1,
            c: b1 & 1,
        })
    }
}

/// Encodes a valid standard scan node from raw wire quantities (for simulators and tests).
///
/// `quality` is truncated to 6 bits and `angle_q6` to 15 bits.
pub fn encode_scan_node(start: bool, quality: u8, angle_q6: u16, distance_q2: u16) -> [u8; 5] {
    let b0 = ((quality & 0x3F) << 2) | if start { 0b01 } else { 0b10 };
    let [a0, a1] = (((angle_q6 & 0x7FFF) << 1) | 1).to_le_bytes();
    let [d0, d1] = distance_q2.to_le_bytes();
    [b0, a0, a1, d0, d1]
}

// ---------------------------------------------------------------------------------------------
// Revolution assembly
// ---------------------------------------------------------------------------------------------

/// Wraps an angle to `[-pi, pi)`.
pub fn wrap_angle(rad: f32) -> f32 {
    robot_angle(0.0, -f64::from(rad))
}

/// `wrap(mount_yaw - angle_cw)` computed in f64, returned as f32 in `[-pi, pi)`.
fn robot_angle(mount_yaw_rad: f32, angle_cw_rad: f64) -> f32 {
    let x = f64::from(mount_yaw_rad) - angle_cw_rad;
    let wrapped = (x + PI).rem_euclid(TAU) - PI;
    // Rounding to f32 can land exactly on +pi (f32 pi > f64 pi); fold it onto -pi.
    let mut a = wrapped as f32;
    if !a.is_finite() {
        a = 0.0;
    }
    if a >= std::f32::consts::PI {
        a -= std::f32::consts::TAU;
    }
    // Normalise -0.0 to 0.0 so sorting by total order behaves as expected.
    a + 0.0
}

/// One sample (node) of a revolution, in the robot frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarSample {
    /// Counter-clockwise angle in `[-pi, pi)`, 0 = robot forward (after mount yaw).
    pub angle_rad: f32,
    /// Range in metres; 0.0 for a zero-distance node (no return).
    pub range_m: f32,
    /// Quality 0..63, as the device sent it (also for no-return nodes).
    pub quality: u8,
}

/// One complete 360-degree revolution: every node from one S=1 node up to the next, in the
/// order the device measured and sent them (clockwise), no-return nodes included.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Revolution {
    /// Every node's sample, in acquisition order.
    pub samples: Vec<LidarSample>,
}

impl Revolution {
    /// Nodes in this revolution, including zero-distance ones.
    pub fn node_count(&self) -> usize {
        self.samples.len()
    }

    /// The samples with a return (range > 0).
    pub fn returns(&self) -> impl Iterator<Item = &LidarSample> {
        self.samples.iter().filter(|s| s.range_m > 0.0)
    }
}

/// Counters of a [`ScanAssembler`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AssemblerStats {
    /// Nodes that passed the check bits (including zero-distance and discarded ones).
    pub nodes_ok: u64,
    /// Bytes dropped one at a time while resynchronising.
    pub resync_bytes_dropped: u64,
    /// Valid nodes with distance 0 (no return), kept in the output with range 0.0.
    pub invalid_distance: u64,
    /// Revolutions emitted.
    pub revolutions: u64,
    /// Valid nodes discarded because they preceded the first S=1 node (partial revolution).
    pub partial_nodes_discarded: u64,
    /// Revolutions discarded for exceeding [`ScanAssembler::MAX_NODES_PER_REVOLUTION`].
    pub oversized_revolutions: u64,
}

/// Streaming decoder from the byte stream following a `0x81` descriptor to revolutions.
///
/// Bytes are examined through a 5-byte window: a window that passes the node check is
/// consumed as a node; one that fails drops its first byte (counted in
/// [`AssemblerStats::resync_bytes_dropped`]) and is re-tested once the next byte arrives.
/// Internal memory is bounded: at most 4 pending bytes and
/// [`ScanAssembler::MAX_NODES_PER_REVOLUTION`] samples. Revolutions keep every node in
/// acquisition order (see [`Revolution`]).
#[derive(Debug, Clone)]
pub struct ScanAssembler {
    mount_yaw_rad: f32,
    window: [u8; SCAN_NODE_LEN],
    window_len: usize,
    in_revolution: bool,
    current: Vec<LidarSample>,
    stats: AssemblerStats,
}

impl Default for ScanAssembler {
    fn default() -> Self {
        Self::new(0.0)
    }
}

impl ScanAssembler {
    /// A revolution longer than this is discarded (an A1 produces ~360-720 nodes per turn).
    pub const MAX_NODES_PER_REVOLUTION: usize = 8192;

    /// New assembler. `mount_yaw_rad` is the robot-frame CCW yaw of the lidar's 0-degree mark
    /// (0 = the lidar's 0 degrees faces robot forward).
    pub fn new(mount_yaw_rad: f32) -> Self {
        ScanAssembler {
            mount_yaw_rad: if mount_yaw_rad.is_finite() {
                mount_yaw_rad
            } else {
                0.0
            },
            window: [0; SCAN_NODE_LEN],
            window_len: 0,
            in_revolution: false,
            current: Vec::new(),
            stats: AssemblerStats::default(),
        }
    }

    /// Mount yaw used for the conversion.
    pub fn mount_yaw_rad(&self) -> f32 {
        self.mount_yaw_rad
    }

    /// Counters so far.
    pub fn stats(&self) -> AssemblerStats {
        self.stats
    }

    /// Bytes held waiting for the rest of a node (0..=4).
    pub fn pending_bytes(&self) -> usize {
        self.window_len
    }

    /// Forgets pending bytes and the revolution in progress (e.g. after a scan restart); the
    /// next revolution starts at the next S=1 node. Counters are kept.
    pub fn reset(&mut self) {
        self.window_len = 0;
        self.in_revolution = false;
        self.current.clear();
    }

    /// Converts one node to a robot-frame sample (range 0.0 for a zero-distance node).
    pub fn to_sample(&self, node: &ScanNode) -> LidarSample {
        LidarSample {
            angle_rad: robot_angle(self.mount_yaw_rad, f64::from(node.angle_deg).to_radians()),
            range_m: if node.distance_mm > 0.0 {
                node.distance_mm / 1000.0
            } else {
                0.0
            },
            quality: node.quality,
        }
    }

    /// Feeds bytes; returns every revolution completed by them, oldest first.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Revolution> {
        let mut out = Vec::new();
        for &b in bytes {
            if let Some(slot) = self.window.get_mut(self.window_len) {
                *slot = b;
                self.window_len += 1;
            }
            if self.window_len < SCAN_NODE_LEN {
                continue;
            }
            match ScanNode::decode(self.window) {
                Some(node) => {
                    self.window_len = 0;
                    if let Some(rev) = self.on_node(&node) {
                        out.push(rev);
                    }
                }
                None => {
                    self.window.copy_within(1.., 0);
                    self.window_len = SCAN_NODE_LEN - 1;
                    self.stats.resync_bytes_dropped += 1;
                }
            }
        }
        out
    }

    fn on_node(&mut self, node: &ScanNode) -> Option<Revolution> {
        self.stats.nodes_ok += 1;
        let mut finished = None;
        if node.start {
            if self.in_revolution {
                finished = Some(self.finish_revolution());
            }
            self.in_revolution = true;
        }
        let sample = self.to_sample(node);
        if sample.range_m == 0.0 {
            self.stats.invalid_distance += 1;
        }
        if !self.in_revolution {
            self.stats.partial_nodes_discarded += 1;
            return finished;
        }
        if self.current.len() >= Self::MAX_NODES_PER_REVOLUTION {
            self.stats.oversized_revolutions += 1;
            self.in_revolution = false;
            self.current.clear();
            return finished;
        }
        self.current.push(sample);
        finished
    }

    fn finish_revolution(&mut self) -> Revolution {
        // Acquisition order is kept: consumers read each beam's time from its position.
        let samples = std::mem::replace(&mut self.current, Vec::with_capacity(1024));
        self.stats.revolutions += 1;
        Revolution { samples }
    }
}

// ---------------------------------------------------------------------------------------------
// Motor line
// ---------------------------------------------------------------------------------------------

/// The A1's motor-enable line (the USB adapter's DTR). `Err` means the line could not be set
/// (e.g. a pseudo-terminal has no modem lines); the driver records it and carries on.
///
/// Closures `FnMut(bool) -> Result<(), String>` implement it. With a real serial port, motor
/// on = DTR **cleared**: see [`dtr_level_for_motor`].
pub trait MotorLine {
    /// Turns the motor on or off.
    fn set_motor(&mut self, on: bool) -> Result<(), String>;
}

impl<F: FnMut(bool) -> Result<(), String>> MotorLine for F {
    fn set_motor(&mut self, on: bool) -> Result<(), String> {
        self(on)
    }
}

/// A port without a motor-control line: every call reports so.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoMotorLine;

impl MotorLine for NoMotorLine {
    fn set_motor(&mut self, _on: bool) -> Result<(), String> {
        Err("no motor-control line".to_string())
    }
}

/// DTR level to write for a motor state on an A1: the SDK asserts DTR to stop the motor and
/// clears it to run it, so this returns `!on`.
pub fn dtr_level_for_motor(on: bool) -> bool {
    !on
}

/// Outcome of a motor command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MotorStatus {
    /// The line was set.
    Applied,
    /// The line could not be set; not fatal (the motor may be always on, or absent).
    Unavailable(String),
}

// ---------------------------------------------------------------------------------------------
// Driver
// ---------------------------------------------------------------------------------------------

/// Timing and mounting configuration of the [`RplidarDriver`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriverConfig {
    /// Overall deadline for one request's response (descriptor and payload). SDK: 2 s.
    pub response_timeout: Duration,
    /// Pause after STOP before the next request. SDK: 100 ms.
    pub stop_settle: Duration,
    /// Pause after RESET while the core reboots.
    pub reset_settle: Duration,
    /// Pause after turning the motor on in [`RplidarDriver::start`].
    pub motor_spin_up: Duration,
    /// While scanning, no valid node for this long makes `read_revolutions` fail with
    /// [`RplidarError::NoData`].
    pub no_data_timeout: Duration,
    /// Longest time spent discarding input after STOP/RESET.
    pub flush_limit: Duration,
    /// Robot-frame CCW yaw of the lidar's 0-degree mark.
    pub mount_yaw_rad: f32,
}

impl Default for DriverConfig {
    fn default() -> Self {
        DriverConfig {
            response_timeout: Duration::from_secs(2),
            stop_settle: Duration::from_millis(100),
            reset_settle: Duration::from_millis(800),
            motor_spin_up: Duration::from_secs(1),
            no_data_timeout: Duration::from_secs(2),
            flush_limit: Duration::from_millis(500),
            mount_yaw_rad: 0.0,
        }
    }
}

/// Driver state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriverState {
    /// Not scanning; requests may be sent.
    Idle,
    /// A standard scan is streaming.
    Scanning,
}

/// Counters of the driver's byte handling outside the scan stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriverStats {
    /// Bytes skipped while searching for a response descriptor.
    pub garbage_bytes_skipped: u64,
    /// Bytes discarded when flushing input after STOP/RESET.
    pub bytes_flushed: u64,
    /// Descriptors seen that did not match the pending request (skipped).
    pub mismatched_descriptors: u64,
}

/// What [`RplidarDriver::start`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct StartReport {
    /// Device info.
    pub info: DeviceInfo,
    /// Health (OK or WARNING; ERROR refuses to start).
    pub health: Health,
    /// Outcome of turning the motor on.
    pub motor: MotorStatus,
}

/// Which response a request expects.
struct Expect {
    request: &'static str,
    data_type: u8,
    min_len: u32,
    max_len: u32,
    mode: SendMode,
}

/// Largest number of bytes kept in the receive buffer.
const RX_CAP: usize = 4096;
/// Bytes read per `read` call.
const READ_CHUNK: usize = 1024;
/// Reads per `read_revolutions` call at most (each may block up to the port's timeout).
const MAX_READS_PER_CALL: usize = 16;
/// Upper bound on bytes discarded by one flush.
const FLUSH_MAX_BYTES: u64 = 1 << 20;

/// RPLidar driver over any byte stream with a read time-out (a serial port, a pseudo-terminal,
/// an in-memory fake). `ErrorKind::TimedOut`/`WouldBlock`/`Ok(0)` from `read` mean "no data yet".
pub struct RplidarDriver<P: Read + Write> {
    port: P,
    motor: Box<dyn MotorLine + Send>,
    config: DriverConfig,
    state: DriverState,
    rx: VecDeque<u8>,
    assembler: ScanAssembler,
    stats: DriverStats,
    last_motor: Option<MotorStatus>,
    last_node_at: Instant,
    nodes_at_last_check: u64,
}

impl<P: Read + Write> RplidarDriver<P> {
    /// Driver without a motor-control line (motor commands report [`MotorStatus::Unavailable`]).
    pub fn new(port: P, config: DriverConfig) -> Self {
        Self::with_motor_line(port, NoMotorLine, config)
    }

    /// Driver with a motor-control hook (e.g. a closure setting the port's DTR).
    pub fn with_motor_line(
        port: P,
        motor: impl MotorLine + Send + 'static,
        config: DriverConfig,
    ) -> Self {
        RplidarDriver {
            port,
            motor: Box::new(motor),
            assembler: ScanAssembler::new(config.mount_yaw_rad),
            config,
            state: DriverState::Idle,
            rx: VecDeque::new(),
            stats: DriverStats::default(),
            last_motor: None,
            last_node_at: Instant::now(),
            nodes_at_last_check: 0,
        }
    }

    /// Current state.
    pub fn state(&self) -> DriverState {
        self.state
    }

    /// Configuration.
    pub fn config(&self) -> &DriverConfig {
        &self.config
    }

    /// Byte-handling counters.
    pub fn stats(&self) -> DriverStats {
        self.stats
    }

    /// Scan-stream counters.
    pub fn assembler_stats(&self) -> AssemblerStats {
        self.assembler.stats()
    }

    /// Outcome of the last motor command, if any.
    pub fn last_motor_status(&self) -> Option<&MotorStatus> {
        self.last_motor.as_ref()
    }

    /// The underlying stream.
    pub fn port(&self) -> &P {
        &self.port
    }

    /// The underlying stream, mutably.
    pub fn port_mut(&mut self) -> &mut P {
        &mut self.port
    }

    /// Gives the stream back (e.g. to reopen it after [`RplidarError::NoData`]).
    pub fn into_inner(self) -> P {
        self.port
    }

    /// Sets the motor line. A missing line is reported, never an error.
    pub fn set_motor(&mut self, on: bool) -> MotorStatus {
        let status = match self.motor.set_motor(on) {
            Ok(()) => MotorStatus::Applied,
            Err(why) => MotorStatus::Unavailable(why),
        };
        self.last_motor = Some(status.clone());
        status
    }

    /// Sends a raw request.
    pub fn send_request(&mut self, cmd: u8, payload: &[u8]) -> Result<(), RplidarError> {
        let packet = encode_request(cmd, payload);
        self.port.write_all(&packet)?;
        self.port.flush()?;
        Ok(())
    }

    /// STOP: leaves the scan state, waits `stop_settle` and discards pending input.
    pub fn stop(&mut self) -> Result<(), RplidarError> {
        self.send_request(STOP, &[])?;
        self.state = DriverState::Idle;
        self.assembler.reset();
        sleep(self.config.stop_settle);
        self.flush_input()
    }

    /// RESET: reboots the core, waits `reset_settle` and discards input (the boot banner).
    pub fn reset(&mut self) -> Result<(), RplidarError> {
        self.send_request(RESET, &[])?;
        self.state = DriverState::Idle;
        self.assembler.reset();
        sleep(self.config.reset_settle);
        self.flush_input()
    }

    /// GET_INFO.
    pub fn get_info(&mut self) -> Result<DeviceInfo, RplidarError> {
        let payload = self.request_single(
            GET_INFO,
            Expect {
                request: "GET_INFO",
                data_type: ANS_TYPE_DEVINFO,
                min_len: DEVICE_INFO_LEN as u32,
                max_len: MAX_SINGLE_PAYLOAD,
                mode: SendMode::Single,
            },
        )?;
        Ok(DeviceInfo::parse(
            payload.get(..DEVICE_INFO_LEN).unwrap_or(&payload),
        )?)
    }

    /// GET_HEALTH.
    pub fn get_health(&mut self) -> Result<Health, RplidarError> {
        let payload = self.request_single(
            GET_HEALTH,
            Expect {
                request: "GET_HEALTH",
                data_type: ANS_TYPE_DEVHEALTH,
                min_len: HEALTH_LEN as u32,
                max_len: MAX_SINGLE_PAYLOAD,
                mode: SendMode::Single,
            },
        )?;
        Ok(Health::parse(
            payload.get(..HEALTH_LEN).unwrap_or(&payload),
        )?)
    }

    /// GET_SAMPLERATE.
    pub fn get_sample_rate(&mut self) -> Result<SampleRate, RplidarError> {
        let payload = self.request_single(
            GET_SAMPLERATE,
            Expect {
                request: "GET_SAMPLERATE",
                data_type: ANS_TYPE_SAMPLE_RATE,
                min_len: SAMPLE_RATE_LEN as u32,
                max_len: MAX_SINGLE_PAYLOAD,
                mode: SendMode::Single,
            },
        )?;
        Ok(SampleRate::parse(
            payload.get(..SAMPLE_RATE_LEN).unwrap_or(&payload),
        )?)
    }

    /// SCAN: starts a standard scan (stopping a running one first).
    pub fn start_scan(&mut self) -> Result<(), RplidarError> {
        self.start_scan_with(false)
    }

    /// SCAN or, with `force`, FORCE_SCAN.
    pub fn start_scan_with(&mut self, force: bool) -> Result<(), RplidarError> {
        if self.state == DriverState::Scanning {
            self.stop()?;
        }
        let (cmd, request) = if force {
            (FORCE_SCAN, "FORCE_SCAN")
        } else {
            (SCAN, "SCAN")
        };
        self.send_request(cmd, &[])?;
        let deadline = Instant::now() + self.config.response_timeout;
        self.read_descriptor(
            &Expect {
                request,
                data_type: ANS_TYPE_MEASUREMENT,
                min_len: SCAN_NODE_LEN as u32,
                max_len: SCAN_NODE_LEN as u32,
                mode: SendMode::Multiple,
            },
            deadline,
        )?;
        self.assembler.reset();
        self.state = DriverState::Scanning;
        self.last_node_at = Instant::now();
        self.nodes_at_last_check = self.assembler.stats().nodes_ok;
        Ok(())
    }

    /// Reads whatever scan data is available and returns the revolutions it completed.
    ///
    /// Performs at most a few reads (each may block up to the stream's read time-out). A read
    /// time-out is not an error; no valid node for `no_data_timeout` is
    /// ([`RplidarError::NoData`]).
    pub fn read_revolutions(&mut self) -> Result<Vec<Revolution>, RplidarError> {
        if self.state != DriverState::Scanning {
            return Err(RplidarError::NotScanning);
        }
        let mut revs = Vec::new();
        if !self.rx.is_empty() {
            let (a, b) = self.rx.as_slices();
            revs.extend(self.assembler.push(a));
            revs.extend(self.assembler.push(b));
            self.rx.clear();
        }
        let mut buf = [0u8; READ_CHUNK];
        for _ in 0..MAX_READS_PER_CALL {
            match self.port.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => {
                    let data = buf.get(..n).unwrap_or(&buf);
                    revs.extend(self.assembler.push(data));
                    if n < buf.len() {
                        break;
                    }
                }
                Err(e) if is_no_data(&e) => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => {
                    if revs.is_empty() {
                        return Err(e.into());
                    }
                    break;
                }
            }
        }
        let nodes = self.assembler.stats().nodes_ok;
        let now = Instant::now();
        if nodes != self.nodes_at_last_check {
            self.nodes_at_last_check = nodes;
            self.last_node_at = now;
        } else {
            let silent = now.saturating_duration_since(self.last_node_at);
            if silent > self.config.no_data_timeout {
                return Err(RplidarError::NoData(silent));
            }
        }
        Ok(revs)
    }

    /// Section 7 start-up: motor on, spin-up pause, STOP + flush, GET_INFO, GET_HEALTH
    /// (ERROR refuses, turning the motor off again), SCAN.
    pub fn start(&mut self) -> Result<StartReport, RplidarError> {
        let motor = self.set_motor(true);
        sleep(self.config.motor_spin_up);
        self.stop()?;
        let info = self.get_info()?;
        let health = self.get_health()?;
        if health.status == HealthStatus::Error {
            self.set_motor(false);
            return Err(RplidarError::HealthError {
                code: health.error_code,
            });
        }
        self.start_scan()?;
        Ok(StartReport {
            info,
            health,
            motor,
        })
    }

    /// STOP, then motor off. The motor is switched off even if STOP fails; the STOP error is
    /// returned.
    pub fn shutdown(&mut self) -> Result<MotorStatus, RplidarError> {
        let stopped = self.send_request(STOP, &[]);
        self.state = DriverState::Idle;
        self.assembler.reset();
        self.rx.clear();
        let motor = self.set_motor(false);
        stopped.map(|()| motor)
    }

    // --- internals ---------------------------------------------------------------------------

    fn request_single(&mut self, cmd: u8, expect: Expect) -> Result<Vec<u8>, RplidarError> {
        if self.state == DriverState::Scanning {
            return Err(RplidarError::Busy(expect.request));
        }
        self.send_request(cmd, &[])?;
        let deadline = Instant::now() + self.config.response_timeout;
        let desc = self.read_descriptor(&expect, deadline)?;
        let len = usize::try_from(desc.len).unwrap_or(usize::MAX);
        self.read_exact_until(len, expect.request, deadline)
    }

    /// One read into `rx`. Returns the number of bytes added (0 = no data yet).
    fn fill_rx(&mut self) -> Result<usize, RplidarError> {
        let mut buf = [0u8; READ_CHUNK];
        let n = loop {
            match self.port.read(&mut buf) {
                Ok(n) => break n,
                Err(e) if is_no_data(&e) => break 0,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(e.into()),
            }
        };
        let data = buf.get(..n).unwrap_or(&buf);
        self.rx.extend(data);
        // Keep the buffer bounded: the oldest bytes go first.
        while self.rx.len() > RX_CAP {
            self.rx.pop_front();
            self.stats.garbage_bytes_skipped += 1;
        }
        if n == 0 {
            // A non-blocking or EOF stream would otherwise spin.
            sleep(Duration::from_millis(1));
        }
        Ok(n)
    }

    /// Searches `rx`/the stream for a descriptor matching `expect`, skipping garbage and
    /// non-matching descriptors, until `deadline`.
    fn read_descriptor(
        &mut self,
        expect: &Expect,
        deadline: Instant,
    ) -> Result<ResponseDescriptor, RplidarError> {
        let started = Instant::now();
        let mut mismatch: Option<ResponseDescriptor> = None;
        loop {
            loop {
                let Some(pos) = find_sync(self.rx.make_contiguous()) else {
                    let n = self.rx.len();
                    self.rx.clear();
                    self.stats.garbage_bytes_skipped += n as u64;
                    break;
                };
                self.rx.drain(..pos);
                self.stats.garbage_bytes_skipped += pos as u64;
                let buf = self.rx.make_contiguous();
                let Some(head) = buf.get(..DESCRIPTOR_LEN) else {
                    break; // need more bytes
                };
                match ResponseDescriptor::parse(head) {
                    Ok(d) if expect.matches(&d) => {
                        self.rx.drain(..DESCRIPTOR_LEN);
                        return Ok(d);
                    }
                    Ok(d) => {
                        mismatch = Some(d);
                        self.stats.mismatched_descriptors += 1;
                    }
                    Err(_) => {}
                }
                // Not ours: skip the sync byte and keep looking.
                self.rx.pop_front();
                self.stats.garbage_bytes_skipped += 1;
            }
            if Instant::now() >= deadline {
                return Err(match mismatch {
                    Some(d) => RplidarError::UnexpectedDescriptor {
                        request: expect.request,
                        expected_type: expect.data_type,
                        got_type: d.data_type,
                        got_len: d.len,
                        got_mode: d.mode,
                    },
                    None => RplidarError::Timeout {
                        what: expect.request_descriptor_name(),
                        waited: started.elapsed(),
                    },
                });
            }
            self.fill_rx()?;
        }
    }

    /// Takes `len` bytes from `rx`/the stream before `deadline`.
    fn read_exact_until(
        &mut self,
        len: usize,
        what: &'static str,
        deadline: Instant,
    ) -> Result<Vec<u8>, RplidarError> {
        let started = Instant::now();
        while self.rx.len() < len {
            if Instant::now() >= deadline {
                return Err(RplidarError::Timeout {
                    what: payload_name(what),
                    waited: started.elapsed(),
                });
            }
            self.fill_rx()?;
        }
        Ok(self.rx.drain(..len).collect())
    }

    /// Discards input until the stream is quiet, `flush_limit` passes or a byte cap is hit.
    fn flush_input(&mut self) -> Result<(), RplidarError> {
        self.stats.bytes_flushed += self.rx.len() as u64;
        self.rx.clear();
        let until = Instant::now() + self.config.flush_limit;
        let mut flushed = 0u64;
        let mut buf = [0u8; READ_CHUNK];
        while Instant::now() < until && flushed < FLUSH_MAX_BYTES {
            match self.port.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => flushed += n as u64,
                Err(e) if is_no_data(&e) => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(e.into()),
            }
        }
        self.stats.bytes_flushed += flushed;
        Ok(())
    }
}

impl Expect {
    fn matches(&self, d: &ResponseDescriptor) -> bool {
        d.data_type == self.data_type
            && d.mode == self.mode
            && (self.min_len..=self.max_len).contains(&d.len)
    }

    fn request_descriptor_name(&self) -> &'static str {
        match self.data_type {
            ANS_TYPE_DEVINFO => "the GET_INFO response descriptor",
            ANS_TYPE_DEVHEALTH => "the GET_HEALTH response descriptor",
            ANS_TYPE_SAMPLE_RATE => "the GET_SAMPLERATE response descriptor",
            _ => "the SCAN response descriptor",
        }
    }
}

fn payload_name(request: &'static str) -> &'static str {
    match request {
        "GET_INFO" => "the GET_INFO payload",
        "GET_HEALTH" => "the GET_HEALTH payload",
        "GET_SAMPLERATE" => "the GET_SAMPLERATE payload",
        _ => "a response payload",
    }
}

fn is_no_data(e: &std::io::Error) -> bool {
    matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock)
}

fn sleep(d: Duration) {
    if !d.is_zero() {
        std::thread::sleep(d);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f32::consts::{FRAC_PI_2, PI as PI32};
    use std::sync::{Arc, Mutex};

    // --- helpers -------------------------------------------------------------------------

    /// Raw wire quantities of one node.
    #[derive(Debug, Clone, Copy)]
    struct RawNode {
        start: bool,
        quality: u8,
        angle_q6: u16,
        distance_q2: u16,
    }

    impl RawNode {
        fn bytes(&self) -> [u8; 5] {
            encode_scan_node(self.start, self.quality, self.angle_q6, self.distance_q2)
        }
    }

    fn stream(nodes: &[RawNode]) -> Vec<u8> {
        nodes.iter().flat_map(|n| n.bytes()).collect()
    }

    /// Reference model: the revolutions a perfect decoder emits for `nodes`.
    fn model_revolutions(nodes: &[RawNode], yaw: f32) -> Vec<Revolution> {
        let conv = ScanAssembler::new(yaw);
        let mut out = Vec::new();
        let mut current: Option<Revolution> = None;
        for n in nodes {
            if n.start {
                if let Some(rev) = current.take() {
                    out.push(rev);
                }
                current = Some(Revolution::default());
            }
            if let Some(rev) = current.as_mut() {
                let node = ScanNode::decode(n.bytes()).expect("model nodes are valid");
                rev.samples.push(conv.to_sample(&node));
            }
        }
        out
    }

    /// A realistic revolution set: `revs` turns of `per_rev` nodes plus one extra start node.
    fn realistic_nodes(revs: usize, per_rev: usize) -> Vec<RawNode> {
        let mut nodes = Vec::new();
        // A partial revolution first (discarded).
        for i in 0..17u32 {
            nodes.push(RawNode {
                start: false,
                quality: 40,
                angle_q6: (20_000 + i * 64) as u16,
                distance_q2: 3000,
            });
        }
        for r in 0..revs {
            for i in 0..per_rev {
                let angle = (i as u32 * 360 * 64 / per_rev as u32 + 13 + r as u32) as u16;
                let dist = if i % 50 == 7 {
                    0
                } else {
                    (4000 + (i * 37 + r * 11) % 3000) as u16
                };
                nodes.push(RawNode {
                    start: i == 0,
                    quality: (10 + i % 50) as u8,
                    angle_q6: angle,
                    distance_q2: dist,
                });
            }
        }
        nodes.push(RawNode {
            start: true,
            quality: 47,
            angle_q6: 5,
            distance_q2: 1000,
        });
        nodes
    }

    fn assert_close(a: f32, b: f32) {
        assert!((a - b).abs() < 1e-5, "{a} != {b}");
    }

    fn is_subsequence(needle: &[Revolution], hay: &[Revolution]) -> bool {
        let mut it = hay.iter();
        needle.iter().all(|n| it.any(|h| h == n))
    }

    // --- requests ------------------------------------------------------------------------

    #[test]
    fn worked_requests_from_spec() {
        assert_eq!(encode_request(STOP, &[]), [0xA5, 0x25]);
        assert_eq!(encode_request(RESET, &[]), [0xA5, 0x40]);
        assert_eq!(encode_request(SCAN, &[]), [0xA5, 0x20]);
        assert_eq!(encode_request(FORCE_SCAN, &[]), [0xA5, 0x21]);
        assert_eq!(encode_request(GET_HEALTH, &[]), [0xA5, 0x52]);
        assert_eq!(encode_request(GET_INFO, &[]), [0xA5, 0x50]);
        assert_eq!(encode_request(GET_SAMPLERATE, &[]), [0xA5, 0x59]);
        assert_eq!(
            encode_request(EXPRESS_SCAN, &[0, 0, 0, 0, 0]),
            [0xA5, 0x82, 0x05, 0x00, 0x00, 0x00, 0x00, 0x00, 0x22]
        );
        assert_eq!(
            encode_express_scan_legacy(),
            [0xA5, 0x82, 0x05, 0x00, 0x00, 0x00, 0x00, 0x00, 0x22]
        );
        assert_eq!(
            encode_request(SET_MOTOR_PWM, &660u16.to_le_bytes()),
            [0xA5, 0xF0, 0x02, 0x94, 0x02, 0xC1]
        );
        assert_eq!(
            encode_set_motor_pwm(DEFAULT_MOTOR_PWM),
            [0xA5, 0xF0, 0x02, 0x94, 0x02, 0xC1]
        );
        assert_eq!(
            encode_set_motor_pwm(0),
            [0xA5, 0xF0, 0x02, 0x00, 0x00, 0x57]
        );
    }

    #[test]
    fn payload_only_with_bit7_and_size_is_one_byte() {
        assert_eq!(encode_request(GET_INFO, &[1, 2, 3]), [0xA5, 0x50]);
        assert_eq!(
            encode_request(GET_ACC_BOARD_FLAG, &[0; 4]).len(),
            2 + 1 + 4 + 1
        );
        assert_eq!(encode_request(0x80, &[]), [0xA5, 0x80, 0x00, 0x25]);
        let long = encode_request(GET_LIDAR_CONF, &[7u8; 300]);
        assert_eq!(long.len(), 3 + 255 + 1);
        assert_eq!(long.get(2), Some(&255));
        assert_eq!(
            encode_set_motor_pwm(5000),
            encode_set_motor_pwm(MAX_MOTOR_PWM)
        );
    }

    // --- descriptors ---------------------------------------------------------------------

    #[test]
    fn worked_descriptors_from_spec() {
        let cases: [([u8; 7], u32, SendMode, u8); 5] = [
            (
                [0xA5, 0x5A, 0x05, 0, 0, 0x40, 0x81],
                5,
                SendMode::Multiple,
                0x81,
            ),
            (
                [0xA5, 0x5A, 0x54, 0, 0, 0x40, 0x82],
                84,
                SendMode::Multiple,
                0x82,
            ),
            (
                [0xA5, 0x5A, 0x03, 0, 0, 0x00, 0x06],
                3,
                SendMode::Single,
                0x06,
            ),
            (
                [0xA5, 0x5A, 0x14, 0, 0, 0x00, 0x04],
                20,
                SendMode::Single,
                0x04,
            ),
            (
                [0xA5, 0x5A, 0x04, 0, 0, 0x00, 0x15],
                4,
                SendMode::Single,
                0x15,
            ),
        ];
        for (bytes, len, mode, data_type) in cases {
            let d = ResponseDescriptor::parse(&bytes).unwrap();
            assert_eq!(
                d,
                ResponseDescriptor {
                    len,
                    mode,
                    data_type
                }
            );
            assert_eq!(d.to_bytes(), bytes);
        }
    }

    #[test]
    fn descriptor_errors_and_modes() {
        assert_eq!(
            ResponseDescriptor::parse(&[0xA5, 0x5A, 0, 0, 0, 0]),
            Err(ParseError::Length {
                what: "response descriptor",
                expected: 7,
                got: 6
            })
        );
        let err = ResponseDescriptor::parse(&[0xA5, 0x55, 0, 0, 0, 0, 0]).unwrap_err();
        assert_eq!(err, ParseError::BadSync(0xA5, 0x55));
        assert!(err.to_string().contains("0xa5 0x55"), "{err}");
        let d = ResponseDescriptor::parse(&[0xA5, 0x5A, 0xFF, 0xFF, 0xFF, 0xFF, 0]).unwrap();
        assert_eq!(d.len, 0x3FFF_FFFF);
        assert_eq!(d.mode, SendMode::Reserved(3));
        assert_eq!(SendMode::from_bits(2), SendMode::Reserved(2));
    }

    #[test]
    fn find_descriptor_skips_garbage() {
        let mut buf = vec![0x00, 0xA5, 0xA5, 0x13, 0x5A];
        buf.extend_from_slice(&[0xA5, 0x5A, 0x03, 0, 0, 0, 0x06, 0x00]);
        let (at, d) = find_descriptor(&buf).unwrap();
        assert_eq!(at, 5);
        assert_eq!(d.data_type, ANS_TYPE_DEVHEALTH);
        assert_eq!(find_descriptor(&[0xA5, 0x5A, 0x03]), None);
        assert_eq!(find_sync(&[1, 2, 0xA5]), Some(2));
        assert_eq!(find_sync(&[1, 2, 3]), None);
    }

    // --- payloads ------------------------------------------------------------------------

    #[test]
    fn device_info_layout() {
        let mut bytes = vec![0x18, 0x1D, 0x01, 0x07];
        bytes.extend(0u8..16);
        let info = DeviceInfo::parse(&bytes).unwrap();
        assert_eq!(info.model, 0x18);
        assert_eq!(info.model_major_id(), 1);
        assert_eq!((info.firmware_major, info.firmware_minor), (1, 29));
        assert_eq!(info.hardware, 7);
        assert_eq!(info.serial, core::array::from_fn(|i| i as u8));
        assert_eq!(info.serial_hex(), "000102030405060708090A0B0C0D0E0F");
        assert_eq!(info.to_bytes().as_slice(), bytes.as_slice());
        assert!(matches!(
            DeviceInfo::parse(&bytes[..19]),
            Err(ParseError::Length { got: 19, .. })
        ));
    }

    #[test]
    fn health_and_sample_rate_layout() {
        let h = Health::parse(&[0, 0, 0]).unwrap();
        assert_eq!(h.status, HealthStatus::Ok);
        let h = Health::parse(&[2, 0x34, 0x12]).unwrap();
        assert_eq!(
            h,
            Health {
                status: HealthStatus::Error,
                error_code: 0x1234
            }
        );
        assert_eq!(h.to_bytes(), [2, 0x34, 0x12]);
        assert_eq!(
            Health::parse(&[1, 0, 0]).unwrap().status,
            HealthStatus::Warning
        );
        assert_eq!(
            Health::parse(&[9, 0, 0]).unwrap().status,
            HealthStatus::Unknown(9)
        );
        assert!(Health::parse(&[0, 0]).is_err());

        let r = SampleRate::parse(&[0xF4, 0x01, 0xFA, 0x00]).unwrap();
        assert_eq!(r.std_sample_duration_us, 500);
        assert_eq!(r.express_sample_duration_us, 250);
        assert_eq!(r.std_samples_per_second(), Some(2000.0));
        assert_eq!(r.to_bytes(), [0xF4, 0x01, 0xFA, 0x00]);
        assert!(SampleRate::parse(&[0; 5]).is_err());
    }

    // --- nodes ---------------------------------------------------------------------------

    #[test]
    fn worked_node_from_spec() {
        let n = ScanNode::decode([0xBD, 0x41, 0x2D, 0x4A, 0x13]).unwrap();
        assert_eq!(
            n,
            ScanNode {
                start: true,
                quality: 47,
                angle_deg: 90.5,
                distance_mm: 1234.5
            }
        );
        assert_eq!(
            encode_scan_node(true, 47, 5792, 4938),
            [0xBD, 0x41, 0x2D, 0x4A, 0x13]
        );
        assert_eq!(ScanNode::parse(&[0xBD, 0x41, 0x2D, 0x4A, 0x13]), Ok(n));
    }

    #[test]
    fn node_check_failures() {
        // S = !S = 1, S = !S = 0, C = 0.
        assert_eq!(ScanNode::decode([0xBF, 0x41, 0x2D, 0x4A, 0x13]), None);
        assert_eq!(ScanNode::decode([0xBC, 0x41, 0x2D, 0x4A, 0x13]), None);
        assert_eq!(ScanNode::decode([0xBD, 0x40, 0x2D, 0x4A, 0x13]), None);
        let err = ScanNode::parse(&[0xBD, 0x40, 0x2D, 0x4A, 0x13]).unwrap_err();
        assert_eq!(
            err,
            ParseError::NodeCheck {
                s: 1,
                not_s: 0,
                c: 0
            }
        );
        assert!(err.to_string().contains("C=0"), "{err}");
        assert!(matches!(
            ScanNode::parse(&[0xBD]),
            Err(ParseError::Length { got: 1, .. })
        ));
        // !S set, S clear: a valid non-start node.
        let n = ScanNode::decode(encode_scan_node(false, 63, 0x7FFF, 0xFFFF)).unwrap();
        assert!(!n.start);
        assert_eq!(n.quality, 63);
        assert_close(n.angle_deg, 32767.0 / 64.0);
        assert_close(n.distance_mm, 65535.0 / 4.0);
    }

    // --- frame conversion ----------------------------------------------------------------

    fn one_sample(yaw: f32, angle_deg_q6: u16) -> f32 {
        let a = ScanAssembler::new(yaw);
        let node = ScanNode::decode(encode_scan_node(false, 1, angle_deg_q6, 400)).unwrap();
        a.to_sample(&node).angle_rad
    }

    #[test]
    fn clockwise_to_ccw_with_yaw_zero() {
        assert_close(one_sample(0.0, 90 * 64), -FRAC_PI_2);
        assert_eq!(one_sample(0.0, 0), 0.0);
        assert_close(one_sample(0.0, 180 * 64), -PI32);
        assert_close(one_sample(0.0, 270 * 64), FRAC_PI_2);
        assert_close(one_sample(0.0, 45 * 64), -PI32 / 4.0);
        assert_close(one_sample(0.0, 360 * 64), 0.0);
    }

    #[test]
    fn clockwise_to_ccw_with_yaw_pi() {
        assert_close(one_sample(PI32, 90 * 64), FRAC_PI_2);
        assert_close(one_sample(PI32, 0), -PI32);
        assert_close(one_sample(PI32, 180 * 64), 0.0);
        assert_close(one_sample(PI32, 270 * 64), -FRAC_PI_2);
    }

    #[test]
    fn wrap_is_half_open() {
        // f32 PI is slightly above the real pi, so it wraps to just above -pi.
        assert_close(wrap_angle(PI32), -PI32);
        assert!(wrap_angle(PI32) >= -PI32);
        // A value that rounds to f32 PI after wrapping is folded onto -pi.
        assert_eq!(robot_angle(0.0, -std::f64::consts::PI), -PI32);
        assert_eq!(robot_angle(0.0, std::f64::consts::PI), -PI32);
        assert_close(wrap_angle(3.0 * PI32 / 2.0), -FRAC_PI_2);
        assert_eq!(wrap_angle(0.0), 0.0);
        assert_eq!(wrap_angle(-0.0).to_bits(), 0.0f32.to_bits());
        assert_eq!(wrap_angle(f32::NAN), 0.0);
        for a in [1e-9f32, -1e-9, 7.0, -7.0, 1000.0, -1000.0] {
            let w = wrap_angle(a);
            assert!((-PI32..PI32).contains(&w), "{a} -> {w}");
        }
    }

    #[test]
    fn range_and_quality_conversion() {
        let a = ScanAssembler::default();
        let n = ScanNode::decode([0xBD, 0x41, 0x2D, 0x4A, 0x13]).unwrap();
        let s = a.to_sample(&n);
        assert_close(s.range_m, 1.2345);
        assert_eq!(s.quality, 47);
        let zero = ScanNode::decode(encode_scan_node(false, 5, 64, 0)).unwrap();
        assert_eq!(a.to_sample(&zero).range_m, 0.0);
        assert_eq!(
            a.to_sample(&zero).quality,
            5,
            "no-return nodes keep their quality"
        );
    }

    // --- assembler -----------------------------------------------------------------------

    #[test]
    fn splits_revolutions_and_discards_first_partial() {
        let nodes = realistic_nodes(3, 360);
        let bytes = stream(&nodes);
        let mut a = ScanAssembler::new(0.0);
        let revs = a.push(&bytes);
        assert_eq!(revs.len(), 3);
        assert_eq!(revs, model_revolutions(&nodes, 0.0));
        for r in &revs {
            assert_eq!(r.node_count(), 360);
            assert_eq!(r.returns().count(), 360 - 8); // i % 50 == 7 has distance 0
            // Acquisition order: the robot-frame angle turns clockwise (decreases, wrapped).
            assert!(r.samples.windows(2).all(|w| {
                let step = f64::from(w[1].angle_rad) - f64::from(w[0].angle_rad);
                crate::geometry::wrap_angle(step) < 0.0
            }));
            for (i, s) in r.samples.iter().enumerate() {
                assert_eq!(s.range_m == 0.0, i % 50 == 7, "beam {i}");
                assert_eq!(s.quality as usize, 10 + i % 50, "quality kept, beam {i}");
            }
        }
        let st = a.stats();
        assert_eq!(st.revolutions, 3);
        assert_eq!(st.partial_nodes_discarded, 17);
        assert_eq!(st.nodes_ok, nodes.len() as u64);
        assert_eq!(st.invalid_distance, 3 * 8);
        assert_eq!(st.resync_bytes_dropped, 0);
        assert_eq!(a.pending_bytes(), 0);
    }

    #[test]
    fn revolution_is_emitted_only_at_the_next_start() {
        let nodes = realistic_nodes(1, 10);
        let bytes = stream(&nodes);
        let (body, last) = bytes.split_at(bytes.len() - 5);
        let mut a = ScanAssembler::default();
        assert!(a.push(body).is_empty());
        let (l1, l2) = last.split_at(3);
        assert!(a.push(l1).is_empty());
        assert_eq!(a.pending_bytes(), 3);
        let revs = a.push(l2);
        assert_eq!(revs.len(), 1);
        assert_eq!(revs[0].node_count(), 10);
    }

    #[test]
    fn byte_by_byte_equals_one_push() {
        let nodes = realistic_nodes(4, 100);
        let bytes = stream(&nodes);
        let mut whole = ScanAssembler::new(0.3);
        let expected = whole.push(&bytes);
        let mut split = ScanAssembler::new(0.3);
        let got: Vec<Revolution> = bytes.iter().flat_map(|b| split.push(&[*b])).collect();
        assert_eq!(got, expected);
        assert_eq!(split.stats(), whole.stats());
    }

    #[test]
    fn samples_keep_acquisition_order() {
        // Clockwise 10, 100, 200, 350 deg -> CCW -10, -100, 160, 10 deg.
        let mut nodes: Vec<RawNode> = [10u16, 100, 200, 350]
            .iter()
            .enumerate()
            .map(|(i, d)| RawNode {
                start: i == 0,
                quality: i as u8,
                angle_q6: d * 64,
                distance_q2: 400,
            })
            .collect();
        nodes.push(RawNode {
            start: true,
            quality: 0,
            angle_q6: 0,
            distance_q2: 4,
        });
        let revs = ScanAssembler::default().push(&stream(&nodes));
        let deg: Vec<f32> = revs[0]
            .samples
            .iter()
            .map(|s| s.angle_rad.to_degrees().round())
            .collect();
        assert_eq!(deg, [-10.0, -100.0, 160.0, 10.0]);
        let q: Vec<u8> = revs[0].samples.iter().map(|s| s.quality).collect();
        assert_eq!(q, [0, 1, 2, 3]);
    }

    #[test]
    fn resync_after_garbage() {
        let nodes = realistic_nodes(3, 200);
        let mut bytes = vec![0x00, 0x00, 0xFF, 0x03];
        bytes.extend(stream(&nodes));
        let mut a = ScanAssembler::default();
        let revs = a.push(&bytes);
        assert_eq!(revs, model_revolutions(&nodes, 0.0));
        assert_eq!(a.stats().resync_bytes_dropped, 4);
    }

    #[test]
    fn lost_byte_in_realistic_stream_only_costs_its_revolution() {
        let nodes = realistic_nodes(4, 360);
        let expected = model_revolutions(&nodes, 0.0);
        assert_eq!(expected.len(), 4);
        let mut bytes = stream(&nodes);
        // Lose the angle byte of a node in the middle of the second revolution.
        let lost = (17 + 360 + 100) * 5 + 2;
        bytes.remove(lost);
        let mut a = ScanAssembler::default();
        let revs = a.push(&bytes);
        let st = a.stats();
        assert!(st.resync_bytes_dropped >= 1, "{st:?}");
        assert_eq!(revs.first(), Some(&expected[0]));
        assert!(is_subsequence(&expected[2..], &revs), "{st:?}");
        assert!(!revs.contains(&expected[1]));
        // Whatever was salvaged of revolution 1 sits between revolutions 0 and 2.
        let salvaged: usize = revs[1..revs.len() - 2].iter().map(|r| r.node_count()).sum();
        assert!(
            salvaged < 360 && salvaged > 300,
            "salvaged {salvaged}, {st:?}"
        );
    }

    #[test]
    fn zero_distance_kept_as_no_return_and_counted() {
        let nodes = vec![
            RawNode {
                start: true,
                quality: 1,
                angle_q6: 64,
                distance_q2: 0,
            },
            RawNode {
                start: false,
                quality: 1,
                angle_q6: 128,
                distance_q2: 0,
            },
            RawNode {
                start: false,
                quality: 1,
                angle_q6: 192,
                distance_q2: 8,
            },
            RawNode {
                start: true,
                quality: 1,
                angle_q6: 1,
                distance_q2: 0,
            },
            RawNode {
                start: true,
                quality: 1,
                angle_q6: 1,
                distance_q2: 4,
            },
        ];
        let mut a = ScanAssembler::default();
        let revs = a.push(&stream(&nodes));
        assert_eq!(revs.len(), 2);
        assert_eq!((revs[0].node_count(), revs[0].returns().count()), (3, 1));
        assert_eq!((revs[1].node_count(), revs[1].returns().count()), (1, 0));
        let ranges: Vec<f32> = revs[0].samples.iter().map(|s| s.range_m).collect();
        assert_eq!(ranges, [0.0, 0.0, 0.002]);
        assert_eq!(a.stats().invalid_distance, 3);
    }

    #[test]
    fn oversized_revolution_is_discarded_and_memory_bounded() {
        let mut a = ScanAssembler::default();
        let start = encode_scan_node(true, 1, 0, 400);
        let body = encode_scan_node(false, 1, 64, 400);
        let mut bytes = start.to_vec();
        for _ in 0..ScanAssembler::MAX_NODES_PER_REVOLUTION + 10 {
            bytes.extend_from_slice(&body);
        }
        bytes.extend_from_slice(&start);
        bytes.extend_from_slice(&body);
        bytes.extend_from_slice(&start);
        let revs = a.push(&bytes);
        assert_eq!(a.stats().oversized_revolutions, 1);
        assert_eq!(revs.len(), 1);
        assert_eq!(revs[0].node_count(), 2);
        assert!(a.current.capacity() <= 2 * ScanAssembler::MAX_NODES_PER_REVOLUTION);
    }

    #[test]
    fn reset_drops_pending_state() {
        let nodes = realistic_nodes(2, 20);
        let bytes = stream(&nodes);
        let mut a = ScanAssembler::default();
        a.push(&bytes[..(17 + 30) * 5 + 2]);
        a.reset();
        assert_eq!(a.pending_bytes(), 0);
        // After reset the next start begins a fresh revolution.
        let revs = a.push(&bytes[(17 + 40) * 5..]);
        assert!(revs.is_empty());
        assert_eq!(a.stats().revolutions, 1);
    }

    // --- fake device ---------------------------------------------------------------------

    /// In-memory lidar: parses requests written to it and queues canned answers.
    struct FakeLidar {
        to_host: VecDeque<u8>,
        inbox: Vec<u8>,
        commands: Vec<u8>,
        info: DeviceInfo,
        health: Health,
        rate: SampleRate,
        garbage_before_reply: Vec<u8>,
        /// Bytes streamed after SCAN, handed out `scan_chunk` at a time.
        scan_stream: VecDeque<u8>,
        scan_chunk: usize,
        /// Bytes sent in the same burst as the scan descriptor.
        scan_prefix: usize,
        streaming: bool,
        max_read: usize,
        silent: bool,
        no_data_error: ErrorKind,
        fail_reads: Option<ErrorKind>,
        /// Answer GET_INFO with this descriptor instead.
        info_descriptor: Option<ResponseDescriptor>,
    }

    impl FakeLidar {
        fn new() -> Self {
            FakeLidar {
                to_host: VecDeque::new(),
                inbox: Vec::new(),
                commands: Vec::new(),
                info: DeviceInfo {
                    model: 0x18,
                    firmware_major: 1,
                    firmware_minor: 29,
                    hardware: 7,
                    serial: [0xAB; 16],
                },
                health: Health {
                    status: HealthStatus::Ok,
                    error_code: 0,
                },
                rate: SampleRate {
                    std_sample_duration_us: 500,
                    express_sample_duration_us: 250,
                },
                garbage_before_reply: Vec::new(),
                scan_stream: VecDeque::new(),
                scan_chunk: 64,
                scan_prefix: 0,
                streaming: false,
                max_read: usize::MAX,
                silent: false,
                no_data_error: ErrorKind::TimedOut,
                fail_reads: None,
                info_descriptor: None,
            }
        }

        fn reply(&mut self, desc: ResponseDescriptor, payload: &[u8]) {
            self.to_host
                .extend(self.garbage_before_reply.iter().copied());
            self.to_host.extend(desc.to_bytes());
            self.to_host.extend(payload.iter().copied());
        }

        fn handle(&mut self, cmd: u8) {
            self.commands.push(cmd);
            if self.silent {
                return;
            }
            let single = |len: usize, data_type: u8| ResponseDescriptor {
                len: len as u32,
                mode: SendMode::Single,
                data_type,
            };
            match cmd {
                STOP => self.streaming = false,
                RESET => {
                    self.streaming = false;
                    self.to_host
                        .extend(b"RP LIDAR System.\r\nFirmware Ver 1.29 - rc9\r\n".iter());
                }
                GET_INFO => {
                    let d = self
                        .info_descriptor
                        .unwrap_or(single(DEVICE_INFO_LEN, ANS_TYPE_DEVINFO));
                    self.reply(d, &self.info.to_bytes());
                }
                GET_HEALTH => self.reply(
                    single(HEALTH_LEN, ANS_TYPE_DEVHEALTH),
                    &self.health.to_bytes(),
                ),
                GET_SAMPLERATE => self.reply(
                    single(SAMPLE_RATE_LEN, ANS_TYPE_SAMPLE_RATE),
                    &self.rate.to_bytes(),
                ),
                SCAN | FORCE_SCAN => {
                    let d = ResponseDescriptor {
                        len: 5,
                        mode: SendMode::Multiple,
                        data_type: ANS_TYPE_MEASUREMENT,
                    };
                    self.reply(d, &[]);
                    for _ in 0..self.scan_prefix {
                        if let Some(b) = self.scan_stream.pop_front() {
                            self.to_host.push_back(b);
                        }
                    }
                    self.streaming = true;
                }
                _ => {}
            }
        }
    }

    impl Write for FakeLidar {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.inbox.extend_from_slice(buf);
            loop {
                let Some(start) = self.inbox.iter().position(|&b| b == SYNC_BYTE) else {
                    self.inbox.clear();
                    break;
                };
                self.inbox.drain(..start);
                let Some(&cmd) = self.inbox.get(1) else { break };
                let total = if cmd & CMD_FLAG_HAS_PAYLOAD != 0 {
                    match self.inbox.get(2) {
                        Some(&size) => 4 + usize::from(size),
                        None => break,
                    }
                } else {
                    2
                };
                if self.inbox.len() < total {
                    break;
                }
                self.inbox.drain(..total);
                self.handle(cmd);
            }
            Ok(buf.len())
        }

        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Read for FakeLidar {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            if let Some(kind) = self.fail_reads {
                return Err(kind.into());
            }
            if self.to_host.is_empty() && self.streaming {
                for _ in 0..self.scan_chunk {
                    match self.scan_stream.pop_front() {
                        Some(b) => self.to_host.push_back(b),
                        None => break,
                    }
                }
            }
            if self.to_host.is_empty() {
                return Err(self.no_data_error.into());
            }
            let n = buf.len().min(self.max_read).min(self.to_host.len());
            for (dst, src) in buf.iter_mut().zip(self.to_host.drain(..n)) {
                *dst = src;
            }
            Ok(n)
        }
    }

    fn fast_config() -> DriverConfig {
        DriverConfig {
            response_timeout: Duration::from_millis(300),
            stop_settle: Duration::ZERO,
            reset_settle: Duration::ZERO,
            motor_spin_up: Duration::ZERO,
            no_data_timeout: Duration::from_secs(5),
            flush_limit: Duration::from_millis(100),
            mount_yaw_rad: 0.0,
        }
    }

    type MotorLog = Arc<Mutex<Vec<bool>>>;

    fn driver_with_log(fake: FakeLidar) -> (RplidarDriver<FakeLidar>, MotorLog) {
        let log: MotorLog = Arc::default();
        let l = Arc::clone(&log);
        let motor = move |on: bool| -> Result<(), String> {
            l.lock().map_err(|e| e.to_string())?.push(on);
            Ok(())
        };
        (
            RplidarDriver::with_motor_line(fake, motor, fast_config()),
            log,
        )
    }

    fn drain_revolutions(d: &mut RplidarDriver<FakeLidar>) -> Vec<Revolution> {
        let mut out = Vec::new();
        for _ in 0..10_000 {
            out.extend(d.read_revolutions().unwrap());
            if d.port().scan_stream.is_empty() && d.port().to_host.is_empty() {
                out.extend(d.read_revolutions().unwrap());
                break;
            }
        }
        out
    }

    // --- driver --------------------------------------------------------------------------

    #[test]
    fn driver_get_info_skips_garbage() {
        let mut fake = FakeLidar::new();
        fake.garbage_before_reply = vec![0x00, 0xA5, 0x13, 0x5A, 0xA5];
        fake.max_read = 3;
        let expected = fake.info;
        let mut d = RplidarDriver::new(fake, fast_config());
        assert_eq!(d.get_info().unwrap(), expected);
        assert_eq!(d.stats().garbage_bytes_skipped, 5);
        assert_eq!(d.port().commands, [GET_INFO]);
    }

    #[test]
    fn driver_get_health_and_sample_rate() {
        let mut fake = FakeLidar::new();
        fake.health = Health {
            status: HealthStatus::Warning,
            error_code: 0x0102,
        };
        let mut d = RplidarDriver::new(fake, fast_config());
        assert_eq!(
            d.get_health().unwrap(),
            Health {
                status: HealthStatus::Warning,
                error_code: 0x0102
            }
        );
        let rate = d.get_sample_rate().unwrap();
        assert_eq!(rate.std_sample_duration_us, 500);
        assert_eq!(d.port().commands, [GET_HEALTH, GET_SAMPLERATE]);
    }

    #[test]
    fn driver_start_and_stream_revolutions() {
        let nodes = realistic_nodes(5, 360);
        let mut fake = FakeLidar::new();
        // A previous run left the lidar streaming: stale bytes are waiting.
        fake.to_host.extend(stream(&nodes[..100]));
        fake.scan_stream = stream(&nodes).into();
        fake.scan_chunk = 333;
        fake.max_read = 200;
        fake.scan_prefix = 12; // nodes arrive in the same burst as the descriptor
        let (mut d, log) = driver_with_log(fake);
        let report = d.start().unwrap();
        assert_eq!(report.motor, MotorStatus::Applied);
        assert_eq!(report.health.status, HealthStatus::Ok);
        assert_eq!(report.info.model_major_id(), 1);
        assert_eq!(d.state(), DriverState::Scanning);
        assert_eq!(d.port().commands, [STOP, GET_INFO, GET_HEALTH, SCAN]);
        assert_eq!(d.stats().bytes_flushed, 500);
        let revs = drain_revolutions(&mut d);
        assert_eq!(revs, model_revolutions(&nodes, 0.0));
        assert_eq!(d.assembler_stats().revolutions, 5);
        assert_eq!(d.assembler_stats().resync_bytes_dropped, 0);
        assert_eq!(d.shutdown().unwrap(), MotorStatus::Applied);
        assert_eq!(d.state(), DriverState::Idle);
        assert_eq!(d.port().commands.last(), Some(&STOP));
        assert_eq!(*log.lock().unwrap(), [true, false]);
    }

    #[test]
    fn driver_applies_mount_yaw() {
        let nodes = realistic_nodes(2, 90);
        let mut fake = FakeLidar::new();
        fake.scan_stream = stream(&nodes).into();
        let mut cfg = fast_config();
        cfg.mount_yaw_rad = PI32;
        let mut d = RplidarDriver::new(fake, cfg);
        d.start_scan().unwrap();
        let revs = drain_revolutions(&mut d);
        assert_eq!(revs, model_revolutions(&nodes, PI32));
    }

    #[test]
    fn driver_without_motor_line_is_not_fatal() {
        let mut fake = FakeLidar::new();
        fake.scan_stream = stream(&realistic_nodes(1, 10)).into();
        let mut d = RplidarDriver::new(fake, fast_config());
        let report = d.start().unwrap();
        assert_eq!(
            report.motor,
            MotorStatus::Unavailable("no motor-control line".into())
        );
        assert_eq!(d.drain_all_for_test(), 1);
        let motor = d.shutdown().unwrap();
        assert!(matches!(motor, MotorStatus::Unavailable(_)));
    }

    impl RplidarDriver<FakeLidar> {
        fn drain_all_for_test(&mut self) -> usize {
            drain_revolutions(self).len()
        }
    }

    #[test]
    fn driver_refuses_to_start_on_health_error() {
        let mut fake = FakeLidar::new();
        fake.health = Health {
            status: HealthStatus::Error,
            error_code: 0x8001,
        };
        let (mut d, log) = driver_with_log(fake);
        let err = d.start().unwrap_err();
        assert!(matches!(err, RplidarError::HealthError { code: 0x8001 }));
        let msg = err.to_string();
        assert!(msg.contains("ERROR") && msg.contains("0x8001"), "{msg}");
        assert_eq!(d.state(), DriverState::Idle);
        assert!(!d.port().commands.contains(&SCAN));
        assert_eq!(*log.lock().unwrap(), [true, false]);
    }

    #[test]
    fn driver_times_out_on_silent_device() {
        let mut fake = FakeLidar::new();
        fake.silent = true;
        fake.no_data_error = ErrorKind::WouldBlock;
        let mut cfg = fast_config();
        cfg.response_timeout = Duration::from_millis(50);
        let mut d = RplidarDriver::new(fake, cfg);
        let t0 = Instant::now();
        let err = d.get_info().unwrap_err();
        assert!(t0.elapsed() >= Duration::from_millis(50));
        assert!(t0.elapsed() < Duration::from_secs(2));
        assert!(matches!(err, RplidarError::Timeout { .. }), "{err:?}");
        assert!(err.to_string().contains("GET_INFO"), "{err}");
    }

    #[test]
    fn driver_times_out_on_truncated_payload() {
        let mut fake = FakeLidar::new();
        fake.silent = true;
        fake.to_host
            .extend([0xA5, 0x5A, 0x14, 0, 0, 0, 0x04, 1, 2, 3]);
        let mut cfg = fast_config();
        cfg.response_timeout = Duration::from_millis(30);
        let mut d = RplidarDriver::new(fake, cfg);
        let err = d.get_info().unwrap_err();
        assert!(err.to_string().contains("GET_INFO payload"), "{err}");
    }

    #[test]
    fn driver_reports_unexpected_descriptor() {
        let mut fake = FakeLidar::new();
        fake.info_descriptor = Some(ResponseDescriptor {
            len: 3,
            mode: SendMode::Single,
            data_type: ANS_TYPE_DEVHEALTH,
        });
        let mut cfg = fast_config();
        cfg.response_timeout = Duration::from_millis(30);
        let mut d = RplidarDriver::new(fake, cfg);
        let err = d.get_info().unwrap_err();
        assert!(
            matches!(
                err,
                RplidarError::UnexpectedDescriptor {
                    expected_type: ANS_TYPE_DEVINFO,
                    got_type: ANS_TYPE_DEVHEALTH,
                    ..
                }
            ),
            "{err:?}"
        );
        assert_eq!(d.stats().mismatched_descriptors, 1);
    }

    #[test]
    fn driver_state_errors() {
        let mut fake = FakeLidar::new();
        fake.scan_stream = stream(&realistic_nodes(1, 10)).into();
        let mut d = RplidarDriver::new(fake, fast_config());
        assert!(matches!(
            d.read_revolutions(),
            Err(RplidarError::NotScanning)
        ));
        d.start_scan().unwrap();
        let err = d.get_info().unwrap_err();
        assert!(matches!(err, RplidarError::Busy("GET_INFO")));
        assert!(err.to_string().contains("stop()"), "{err}");
        d.stop().unwrap();
        assert_eq!(d.get_info().unwrap().firmware_minor, 29);
        // start_scan while scanning stops first.
        d.start_scan().unwrap();
        d.start_scan_with(true).unwrap();
        assert_eq!(
            d.port().commands,
            [SCAN, STOP, GET_INFO, SCAN, STOP, FORCE_SCAN]
        );
    }

    #[test]
    fn driver_timeouts_are_not_fatal_but_long_silence_is() {
        let mut fake = FakeLidar::new();
        fake.no_data_error = ErrorKind::TimedOut;
        let mut cfg = fast_config();
        cfg.no_data_timeout = Duration::from_millis(40);
        let mut d = RplidarDriver::new(fake, cfg);
        d.start_scan().unwrap();
        assert!(d.read_revolutions().unwrap().is_empty());
        std::thread::sleep(Duration::from_millis(60));
        let err = d.read_revolutions().unwrap_err();
        assert!(matches!(err, RplidarError::NoData(_)), "{err:?}");
        assert!(err.to_string().contains("reopen"), "{err}");
        // Data resumes: the watchdog is satisfied again.
        d.port_mut().scan_stream = stream(&realistic_nodes(1, 10)).into();
        assert_eq!(d.drain_all_for_test(), 1);
    }

    #[test]
    fn garbage_only_stream_trips_the_watchdog() {
        let mut fake = FakeLidar::new();
        // 0x00 bytes never form a valid node.
        fake.scan_stream = vec![0u8; 100_000].into();
        let mut cfg = fast_config();
        cfg.no_data_timeout = Duration::from_millis(20);
        let mut d = RplidarDriver::new(fake, cfg);
        d.start_scan().unwrap();
        std::thread::sleep(Duration::from_millis(30));
        assert!(matches!(d.read_revolutions(), Err(RplidarError::NoData(_))));
    }

    #[test]
    fn driver_fatal_io_error_propagates() {
        let mut d = RplidarDriver::new(FakeLidar::new(), fast_config());
        d.start_scan().unwrap();
        d.port_mut().fail_reads = Some(ErrorKind::BrokenPipe);
        let err = d.read_revolutions().unwrap_err();
        assert!(matches!(err, RplidarError::Io(_)), "{err:?}");
        assert!(
            err.to_string().starts_with("lidar serial I/O failed"),
            "{err}"
        );
    }

    #[test]
    fn driver_reset_discards_banner() {
        let mut d = RplidarDriver::new(FakeLidar::new(), fast_config());
        d.reset().unwrap();
        assert!(d.stats().bytes_flushed > 20);
        assert_eq!(d.get_info().unwrap().hardware, 7);
        assert_eq!(d.port().commands, [RESET, GET_INFO]);
    }

    #[test]
    fn driver_is_send_with_a_send_port() {
        fn assert_send<T: Send>() {}
        assert_send::<RplidarDriver<FakeLidar>>();
        assert_send::<ScanAssembler>();
    }

    #[test]
    fn dtr_polarity() {
        assert!(!dtr_level_for_motor(true));
        assert!(dtr_level_for_motor(false));
    }

    // --- properties ----------------------------------------------------------------------

    fn raw_node() -> impl Strategy<Value = RawNode> {
        (
            prop::bool::weighted(0.05),
            0u8..64,
            0u16..0x8000,
            any::<u16>(),
        )
            .prop_map(|(start, quality, angle_q6, distance_q2)| RawNode {
                start,
                quality,
                angle_q6,
                distance_q2,
            })
    }

    /// Nodes whose misaligned 5-byte windows all fail the check (angle_q6 odd, distance_q2
    /// with bits 0 and 1 clear and bit 8 == bit 9): offset 1 has S = !S = 1, offset 2 has
    /// C = 0, offset 3 has S = !S = 0, offset 4 has S = !S.
    fn self_sync_node() -> impl Strategy<Value = RawNode> {
        raw_node().prop_map(|mut n| {
            n.angle_q6 |= 1;
            let d = n.distance_q2 & !0b11;
            n.distance_q2 = (d & !(1 << 9)) | (((d >> 8) & 1) << 9);
            n
        })
    }

    #[derive(Debug, Clone)]
    enum Corruption {
        /// XOR a byte of the node with a non-zero mask.
        Flip(usize, u8),
        /// Lose a byte of the node.
        Drop(usize),
        /// Insert a garbage byte before the node.
        Insert(u8),
    }

    fn corruption() -> impl Strategy<Value = Corruption> {
        prop_oneof![
            (0usize..5, 1u8..=255).prop_map(|(o, m)| Corruption::Flip(o, m)),
            (0usize..5).prop_map(Corruption::Drop),
            any::<u8>().prop_map(Corruption::Insert),
        ]
    }

    /// Builds the corrupted stream; returns it, each node's start offset and whether the node's
    /// own bytes are intact, and a per-byte "dirty" mask.
    fn corrupt(
        nodes: &[RawNode],
        garbage: &[u8],
        hits: &std::collections::BTreeMap<usize, Corruption>,
    ) -> (Vec<u8>, Vec<(usize, bool)>, Vec<bool>) {
        let mut out = garbage.to_vec();
        let mut dirty = vec![true; garbage.len()];
        let mut layout = Vec::new();
        for (i, n) in nodes.iter().enumerate() {
            let mut b = n.bytes().to_vec();
            let mut intact = true;
            match hits.get(&i) {
                Some(Corruption::Flip(o, m)) => {
                    b[*o] ^= m;
                    intact = false;
                }
                Some(Corruption::Drop(o)) => {
                    b.remove(*o);
                    intact = false;
                }
                Some(Corruption::Insert(g)) => {
                    out.push(*g);
                    dirty.push(true);
                }
                None => {}
            }
            layout.push((out.len(), intact));
            dirty.extend(std::iter::repeat_n(!intact, b.len()));
            out.extend(b);
        }
        (out, layout, dirty)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn arbitrary_bytes_never_panic_the_assembler(
            bytes in prop::collection::vec(any::<u8>(), 0..4096),
            cuts in prop::collection::vec(0usize..4096, 0..8),
            yaw in -10.0f32..10.0,
        ) {
            let mut a = ScanAssembler::new(yaw);
            let mut cuts: Vec<usize> = cuts.into_iter().map(|c| c.min(bytes.len())).collect();
            cuts.sort_unstable();
            let mut prev = 0;
            let mut revs = Vec::new();
            for c in cuts.into_iter().chain([bytes.len()]) {
                revs.extend(a.push(&bytes[prev..c]));
                prev = c;
            }
            let st = a.stats();
            // Every byte is accounted for exactly once.
            prop_assert_eq!(
                st.nodes_ok * 5 + st.resync_bytes_dropped + a.pending_bytes() as u64,
                bytes.len() as u64
            );
            prop_assert_eq!(st.revolutions, revs.len() as u64);
            for r in &revs {
                prop_assert!(r.node_count() <= ScanAssembler::MAX_NODES_PER_REVOLUTION);
                for s in &r.samples {
                    prop_assert!((-PI32..PI32).contains(&s.angle_rad));
                    prop_assert!(s.range_m.is_finite() && s.range_m >= 0.0 && s.quality < 64);
                }
            }
        }

        #[test]
        fn arbitrary_bytes_never_panic_the_parsers(
            bytes in prop::collection::vec(any::<u8>(), 0..64),
        ) {
            if let Ok(d) = ResponseDescriptor::parse(&bytes) {
                prop_assert_eq!(d.to_bytes().to_vec(), bytes.clone());
            }
            if let Some((at, d)) = find_descriptor(&bytes) {
                prop_assert_eq!(bytes[at..at + 7].to_vec(), d.to_bytes().to_vec());
                prop_assert!(bytes[..at + 1].windows(2).filter(|w| *w == [0xA5, 0x5A]).count() <= 1);
            }
            if let Ok(i) = DeviceInfo::parse(&bytes) {
                prop_assert_eq!(i.to_bytes().to_vec(), bytes.clone());
            }
            let _ = Health::parse(&bytes);
            let _ = SampleRate::parse(&bytes);
            let _ = ScanNode::parse(&bytes);
            let _ = find_sync(&bytes);
        }

        #[test]
        fn clean_stream_any_chunking_matches_the_model(
            nodes in prop::collection::vec(raw_node(), 0..400),
            cuts in prop::collection::vec(0usize..2000, 0..10),
            yaw in -4.0f32..4.0,
        ) {
            let bytes = stream(&nodes);
            let mut cuts: Vec<usize> = cuts.into_iter().map(|c| c.min(bytes.len())).collect();
            cuts.sort_unstable();
            let mut a = ScanAssembler::new(yaw);
            let mut prev = 0;
            let mut revs = Vec::new();
            for c in cuts.into_iter().chain([bytes.len()]) {
                revs.extend(a.push(&bytes[prev..c]));
                prev = c;
            }
            prop_assert_eq!(revs, model_revolutions(&nodes, yaw));
            prop_assert_eq!(a.stats().resync_bytes_dropped, 0);
        }

        /// Guarantee for self-synchronising node streams (see `self_sync_node`) with leading
        /// garbage and single-byte corruptions (flip, loss, insertion) of distinct nodes:
        /// a misaligned window can only be accepted if it contains a dirty byte, so every
        /// intact node whose 4 preceding bytes are clean is decoded exactly, and every
        /// revolution whose nodes (and the next start node) are all such nodes is emitted
        /// exactly and in order (extra, spurious revolutions may appear around corruption).
        #[test]
        fn corrupted_self_sync_stream_keeps_untouched_revolutions(
            nodes in prop::collection::vec(self_sync_node(), 1..400),
            garbage in prop::collection::vec(any::<u8>(), 0..12),
            hits in prop::collection::btree_map(0usize..400, corruption(), 0..6),
        ) {
            let (bytes, layout, dirty) = corrupt(&nodes, &garbage, &hits);
            let decodable: Vec<bool> = layout
                .iter()
                .map(|&(s, intact)| intact && dirty[s.saturating_sub(4)..s].iter().all(|d| !d))
                .collect();
            // Revolutions of the model with the node range each one spans (start..=next start).
            let mut expected = Vec::new();
            let starts: Vec<usize> = (0..nodes.len()).filter(|&i| nodes[i].start).collect();
            let all = model_revolutions(&nodes, 0.0);
            for (rev, w) in all.iter().zip(starts.windows(2)) {
                if decodable[w[0]..=w[1]].iter().all(|&d| d) {
                    expected.push(rev.clone());
                }
            }
            let mut a = ScanAssembler::default();
            let revs = a.push(&bytes);
            prop_assert!(is_subsequence(&expected, &revs),
                "expected {} guaranteed revolutions in order, got {}", expected.len(), revs.len());
            if hits.is_empty() && garbage.is_empty() {
                prop_assert_eq!(&revs, &all);
            }
        }

        /// Without any structure in the data no resync guarantee exists (misaligned windows
        /// pass the check with probability ~1/4 each), but everything before the first
        /// corrupted byte is exact: revolutions completed before it are emitted unchanged.
        #[test]
        fn arbitrary_stream_is_exact_up_to_first_corruption(
            nodes in prop::collection::vec(raw_node(), 1..400),
            hits in prop::collection::btree_map(0usize..400, corruption(), 1..4),
        ) {
            let (bytes, layout, _) = corrupt(&nodes, &[], &hits);
            let first_hit = *hits.keys().next().unwrap();
            let clean_nodes = &nodes[..first_hit.min(nodes.len())];
            let expected = model_revolutions(clean_nodes, 0.0);
            let mut a = ScanAssembler::default();
            let revs = a.push(&bytes);
            prop_assert!(layout.len() == nodes.len());
            prop_assert!(revs.len() >= expected.len());
            prop_assert_eq!(&revs[..expected.len()], expected.as_slice());
        }

        #[test]
        fn driver_streams_like_the_assembler(
            nodes in prop::collection::vec(raw_node(), 0..300),
            chunk in 1usize..700,
            max_read in 1usize..700,
            prefix in 0usize..40,
        ) {
            let mut fake = FakeLidar::new();
            fake.scan_stream = stream(&nodes).into();
            fake.scan_chunk = chunk;
            fake.max_read = max_read;
            fake.scan_prefix = prefix;
            let mut d = RplidarDriver::new(fake, fast_config());
            d.start_scan().unwrap();
            let revs = drain_revolutions(&mut d);
            prop_assert_eq!(revs, model_revolutions(&nodes, 0.0));
        }
    }
}
