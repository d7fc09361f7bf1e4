//! The RPLidar A1 wire codec, as plain functions on bytes: protocol constants, request
//! encoding, response descriptors, the single-response payloads and the 5-byte standard
//! scan node.
//!
//! Kept apart from the assembler and the driver because none of it keeps state or does I/O:
//! it is tested against the spec's worked bytes alone.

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
pub(super) fn find_sync(buf: &[u8]) -> Option<usize> {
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

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use proptest::prelude::*;

    pub(crate) fn assert_close(a: f32, b: f32) {
        assert!((a - b).abs() < 1e-5, "{a} != {b}");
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

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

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
    }
}
