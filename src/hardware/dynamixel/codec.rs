//! Dynamixel Protocol 2.0 wire codec and the XL-320 control table, as plain functions on
//! bytes: constants, [`crc16`], [`stuff`] / [`unstuff`], the packet encoders, the streaming
//! [`PacketDecoder`] and the decoding of register values ([`ServoState`], [`Load`], [`Speed`]).
//!
//! Kept apart from the driver because none of it does I/O: it is tested against the spec's
//! worked packets and by property tests without any port or clock.

use std::fmt;

use super::driver::Xl320Error;

// ---------------------------------------------------------------------------------------------
// Constants
// ---------------------------------------------------------------------------------------------

/// Packet header `FF FF FD`.
pub const HEADER: [u8; 3] = [0xFF, 0xFF, 0xFD];
/// Byte inserted after every `FF FF FD` inside the stuffed region.
pub const STUFFING_BYTE: u8 = 0xFD;
/// Largest packet (in bytes, header to CRC) the decoder accepts; the SDK buffers 1024 bytes.
pub const MAX_PACKET_LEN: usize = 1024;
/// Largest value of the length field accepted by the decoder (`MAX_PACKET_LEN - 7`).
pub const MAX_LENGTH_FIELD: usize = MAX_PACKET_LEN - 7;

/// Broadcast id: instructions to it get no status (except PING / SYNC_READ / BULK_READ).
pub const BROADCAST_ID: u8 = 0xFE;
/// Highest unicast id.
pub const MAX_ID: u8 = 252;
/// Model number reported by an XL-320.
pub const XL320_MODEL_NUMBER: u16 = 350;
/// Highest goal/present position value (0..=1023 spans 0..=300 degrees).
pub const MAX_POSITION: u16 = 1023;
/// Full mechanical range covered by positions 0..=1023, in degrees.
pub const POSITION_RANGE_DEG: f64 = 300.0;

/// Instruction codes (DynamixelSDK `packet_handler.h`).
pub const INST_PING: u8 = 0x01;
/// READ: params addr u16, len u16.
pub const INST_READ: u8 = 0x02;
/// WRITE: params addr u16, data...
pub const INST_WRITE: u8 = 0x03;
/// REG_WRITE: params addr u16, data... (executed on ACTION).
pub const INST_REG_WRITE: u8 = 0x04;
/// ACTION: executes a pending REG_WRITE.
pub const INST_ACTION: u8 = 0x05;
/// FACTORY_RESET: param u8 (see `FACTORY_RESET_*`).
pub const INST_FACTORY_RESET: u8 = 0x06;
/// REBOOT.
pub const INST_REBOOT: u8 = 0x08;
/// CLEAR: newer models only, do not use on the XL-320.
pub const INST_CLEAR: u8 = 0x10;
/// Status packet marker.
pub const INST_STATUS: u8 = 0x55;
/// SYNC_READ: addr u16, len u16, ids...
pub const INST_SYNC_READ: u8 = 0x82;
/// SYNC_WRITE: addr u16, len u16, then per servo id, `data[len]`.
pub const INST_SYNC_WRITE: u8 = 0x83;
/// BULK_READ: per servo id, addr u16, len u16.
pub const INST_BULK_READ: u8 = 0x92;
/// BULK_WRITE: per servo id, addr u16, len u16, `data[len]`.
pub const INST_BULK_WRITE: u8 = 0x93;

/// FACTORY_RESET parameter: reset everything.
pub const FACTORY_RESET_ALL: u8 = 0xFF;
/// FACTORY_RESET parameter: reset all but the ID.
pub const FACTORY_RESET_EXCEPT_ID: u8 = 0x01;
/// FACTORY_RESET parameter: reset all but the ID and baud rate.
pub const FACTORY_RESET_EXCEPT_ID_AND_BAUD: u8 = 0x02;

/// XL-320 control table: Model Number (2 bytes, R).
pub const ADDR_MODEL_NUMBER: u16 = 0;
/// Firmware Version (1, R).
pub const ADDR_FIRMWARE_VERSION: u16 = 2;
/// ID (1, RW, EEPROM).
pub const ADDR_ID: u16 = 3;
/// Baud Rate (1, RW, EEPROM).
pub const ADDR_BAUD_RATE: u16 = 4;
/// Return Delay Time (1, RW, EEPROM).
pub const ADDR_RETURN_DELAY_TIME: u16 = 5;
/// CW Angle Limit (2, RW, EEPROM).
pub const ADDR_CW_ANGLE_LIMIT: u16 = 6;
/// CCW Angle Limit (2, RW, EEPROM).
pub const ADDR_CCW_ANGLE_LIMIT: u16 = 8;
/// Control Mode (1, RW, EEPROM): 1 wheel, 2 joint.
pub const ADDR_CONTROL_MODE: u16 = 11;
/// Max Torque (2, RW, EEPROM).
pub const ADDR_MAX_TORQUE: u16 = 15;
/// Status Return Level (1, RW, EEPROM).
pub const ADDR_STATUS_RETURN_LEVEL: u16 = 17;
/// Shutdown (1, RW, EEPROM).
pub const ADDR_SHUTDOWN: u16 = 18;
/// Torque Enable (1, RW).
pub const ADDR_TORQUE_ENABLE: u16 = 24;
/// LED (1, RW): bit0 red, bit1 green, bit2 blue.
pub const ADDR_LED: u16 = 25;
/// Goal Position (2, RW).
pub const ADDR_GOAL_POSITION: u16 = 30;
/// Moving Speed (2, RW).
pub const ADDR_MOVING_SPEED: u16 = 32;
/// Torque Limit (2, RW).
pub const ADDR_TORQUE_LIMIT: u16 = 35;
/// Present Position (2, R).
pub const ADDR_PRESENT_POSITION: u16 = 37;
/// Present Speed (2, R).
pub const ADDR_PRESENT_SPEED: u16 = 39;
/// Present Load (2, R).
pub const ADDR_PRESENT_LOAD: u16 = 41;
/// Present Voltage (1, R), 0.1 V units.
pub const ADDR_PRESENT_VOLTAGE: u16 = 45;
/// Present Temperature (1, R), degrees C.
pub const ADDR_PRESENT_TEMPERATURE: u16 = 46;
/// Registered Instruction (1, R).
pub const ADDR_REGISTERED_INSTRUCTION: u16 = 47;
/// Moving (1, R).
pub const ADDR_MOVING: u16 = 49;
/// Hardware Error Status (1, R): same bits as Shutdown.
pub const ADDR_HARDWARE_ERROR_STATUS: u16 = 50;
/// Punch (2, RW).
pub const ADDR_PUNCH: u16 = 51;
/// Number of bytes read by [`Xl320::read_state`] (addresses 37..=50).
pub const STATE_BLOCK_LEN: u16 = 14;
/// The defined ranges inside the state block (43, 44 and 48 are undefined): position, speed,
/// load; voltage, temperature, registered instruction; moving, hardware error.
pub const STATE_FIELD_RANGES: [(u16, u16); 3] = [(37, 6), (45, 3), (49, 2)];
/// Control Mode value of joint (position) mode; 1 is wheel mode, which ignores Goal Position.
pub const JOINT_MODE: u8 = 2;

/// Hardware error / shutdown bit: overload.
pub const HW_ERROR_OVERLOAD: u8 = 0x01;
/// Hardware error / shutdown bit: overheating.
pub const HW_ERROR_OVERHEATING: u8 = 0x02;
/// Hardware error / shutdown bit: input voltage.
pub const HW_ERROR_INPUT_VOLTAGE: u8 = 0x04;

// ---------------------------------------------------------------------------------------------
// CRC
// ---------------------------------------------------------------------------------------------

const fn make_crc_table() -> [u16; 256] {
    let mut table = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = (i as u16) << 8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x8005
            } else {
                crc << 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
}

static CRC_TABLE: [u16; 256] = make_crc_table();

/// CRC-16/BUYPASS as used by Protocol 2.0 (check value of `b"123456789"` is `0xFEE8`).
pub fn crc16(bytes: &[u8]) -> u16 {
    bytes.iter().fold(0u16, |crc, &b| {
        let index = ((crc >> 8) as u8) ^ b;
        (crc << 8) ^ CRC_TABLE[usize::from(index)]
    })
}

// ---------------------------------------------------------------------------------------------
// Byte stuffing
// ---------------------------------------------------------------------------------------------

/// Inserts an `FD` after every occurrence of `FF FF FD` in `data`.
///
/// Occurrences cannot overlap and the inserted byte can never complete a new occurrence, so the
/// output has length `data.len() + (number of occurrences)` and contains no `FF FF FD` that is
/// followed by anything but `FD` (i.e. never a packet header).
pub fn stuff(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len() + data.len() / 3);
    for (i, &b) in data.iter().enumerate() {
        out.push(b);
        if data.get(..=i).is_some_and(|seen| seen.ends_with(&HEADER)) {
            out.push(STUFFING_BYTE);
        }
    }
    out
}

/// Removes stuffing: every `FF FF FD FD` becomes `FF FF FD`.
///
/// Lenient: an `FF FF FD` not followed by `FD` is copied unchanged. `unstuff(&stuff(x)) == x`.
pub fn unstuff(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len());
    for (i, &b) in data.iter().enumerate() {
        let after_pattern = data.get(..i).is_some_and(|seen| seen.ends_with(&HEADER));
        if !(b == STUFFING_BYTE && after_pattern) {
            out.push(b);
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------
// Encoding
// ---------------------------------------------------------------------------------------------

/// Builds a complete Protocol 2.0 packet: header, reserved 0, id, length, then the stuffed
/// `instruction + params` region and the CRC (low byte first) over everything before it.
///
/// The length field is `stuffed region + 2`. A region too long for the u16 length field (more
/// than 65533 stuffed bytes) yields a saturated, invalid length; such a packet exceeds
/// [`MAX_PACKET_LEN`] and the driver refuses to send anything that large.
pub fn encode_instruction(id: u8, instruction: u8, params: &[u8]) -> Vec<u8> {
    let mut region = Vec::with_capacity(params.len() + 1);
    region.push(instruction);
    region.extend_from_slice(params);
    let region = stuff(&region);
    let length = u16::try_from(region.len() + 2).unwrap_or(u16::MAX);

    let mut packet = Vec::with_capacity(region.len() + 10);
    packet.extend_from_slice(&HEADER);
    packet.push(0x00);
    packet.push(id);
    packet.extend_from_slice(&length.to_le_bytes());
    packet.extend_from_slice(&region);
    let crc = crc16(&packet);
    packet.extend_from_slice(&crc.to_le_bytes());
    packet
}

/// Builds a status packet (`instruction = 0x55`, then the error byte, then params).
pub fn encode_status(id: u8, error: StatusError, params: &[u8]) -> Vec<u8> {
    let mut body = Vec::with_capacity(params.len() + 1);
    body.push(error.to_byte());
    body.extend_from_slice(params);
    encode_instruction(id, INST_STATUS, &body)
}

/// Parameters of a READ instruction: `addr u16 LE, len u16 LE`.
pub fn read_params(addr: u16, len: u16) -> [u8; 4] {
    let [a0, a1] = addr.to_le_bytes();
    let [l0, l1] = len.to_le_bytes();
    [a0, a1, l0, l1]
}

/// Parameters of a WRITE instruction: `addr u16 LE, data...`.
pub fn write_params(addr: u16, data: &[u8]) -> Vec<u8> {
    let mut params = Vec::with_capacity(data.len() + 2);
    params.extend_from_slice(&addr.to_le_bytes());
    params.extend_from_slice(data);
    params
}

/// Parameters of a SYNC_WRITE instruction: `addr u16, len u16`, then per servo `id, data[len]`.
///
/// All entries must carry the same, non-zero number of bytes, and there must be at least one.
pub fn sync_write_params(addr: u16, entries: &[(u8, &[u8])]) -> Result<Vec<u8>, Xl320Error> {
    let Some(&(_, first)) = entries.first() else {
        return Err(Xl320Error::InvalidArgument(
            "SYNC_WRITE needs at least one servo".into(),
        ));
    };
    if first.is_empty() {
        return Err(Xl320Error::InvalidArgument(
            "SYNC_WRITE data must not be empty".into(),
        ));
    }
    let len = u16::try_from(first.len())
        .map_err(|_| Xl320Error::InvalidArgument("SYNC_WRITE data too long".into()))?;
    let mut params = Vec::with_capacity(4 + entries.len() * (first.len() + 1));
    params.extend_from_slice(&read_params(addr, len));
    for &(id, data) in entries {
        if id > MAX_ID {
            return Err(Xl320Error::InvalidId { id });
        }
        if data.len() != first.len() {
            return Err(Xl320Error::InvalidArgument(format!(
                "SYNC_WRITE data for id {id} has {} bytes, expected {}",
                data.len(),
                first.len()
            )));
        }
        params.push(id);
        params.extend_from_slice(data);
    }
    Ok(params)
}

// ---------------------------------------------------------------------------------------------
// Status error byte
// ---------------------------------------------------------------------------------------------

/// The result code in bits 0-6 of a status packet's error byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ResultError {
    /// 1: the instruction could not be processed.
    ResultFail,
    /// 2: undefined instruction, or ACTION without REG_WRITE.
    Instruction,
    /// 3: the servo saw a CRC mismatch.
    Crc,
    /// 4: data to be written is out of range.
    DataRange,
    /// 5: data length does not fit the item.
    DataLength,
    /// 6: data is outside the configured limit.
    DataLimit,
    /// 7: write to read-only, read of write-only, or EEPROM write with torque on.
    Access,
    /// Any other non-zero code (8..=127).
    Unknown(u8),
}

impl ResultError {
    /// Decodes a result code (bits 0-6); `None` for 0 (success).
    pub fn from_code(code: u8) -> Option<Self> {
        Some(match code & 0x7F {
            0 => return None,
            1 => Self::ResultFail,
            2 => Self::Instruction,
            3 => Self::Crc,
            4 => Self::DataRange,
            5 => Self::DataLength,
            6 => Self::DataLimit,
            7 => Self::Access,
            other => Self::Unknown(other),
        })
    }

    /// The numeric result code (1..=127).
    pub fn code(self) -> u8 {
        match self {
            Self::ResultFail => 1,
            Self::Instruction => 2,
            Self::Crc => 3,
            Self::DataRange => 4,
            Self::DataLength => 5,
            Self::DataLimit => 6,
            Self::Access => 7,
            Self::Unknown(code) => code & 0x7F,
        }
    }
}

impl fmt::Display for ResultError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::ResultFail => f.write_str("result fail (instruction could not be processed)"),
            Self::Instruction => {
                f.write_str("instruction error (undefined instruction or ACTION without REG_WRITE)")
            }
            Self::Crc => f.write_str("CRC error (servo received a corrupted packet)"),
            Self::DataRange => f.write_str("data range error (value out of range)"),
            Self::DataLength => f.write_str("data length error (wrong number of bytes)"),
            Self::DataLimit => f.write_str("data limit error (value outside the limit)"),
            Self::Access => f.write_str(
                "access error (read-only item, write-only item, or EEPROM write with torque on)",
            ),
            Self::Unknown(code) => write!(f, "unknown result code {code}"),
        }
    }
}

/// Decoded error byte of a status packet: alert flag (bit 7) and result code (bits 0-6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct StatusError {
    /// Bit 7: the servo has a hardware problem; read Hardware Error Status (addr 50).
    pub alert: bool,
    /// Bits 0-6, `None` when 0.
    pub result: Option<ResultError>,
}

impl StatusError {
    /// No alert, no result error.
    pub const NONE: Self = Self {
        alert: false,
        result: None,
    };

    /// Decodes the error byte (lossless: `from_byte(b).to_byte() == b`).
    pub fn from_byte(byte: u8) -> Self {
        Self {
            alert: byte & 0x80 != 0,
            result: ResultError::from_code(byte & 0x7F),
        }
    }

    /// Encodes back to the error byte.
    pub fn to_byte(self) -> u8 {
        let alert = if self.alert { 0x80 } else { 0 };
        alert | self.result.map_or(0, ResultError::code)
    }

    /// True when neither the alert bit nor a result code is set.
    pub fn is_ok(self) -> bool {
        !self.alert && self.result.is_none()
    }
}

impl fmt::Display for StatusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.result, self.alert) {
            (None, false) => f.write_str("no error"),
            (Some(r), false) => write!(f, "{r}"),
            (None, true) => f.write_str(
                "hardware alert (instruction executed; read Hardware Error Status, addr 50)",
            ),
            (Some(r), true) => write!(f, "{r}, with hardware alert set"),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Decoding
// ---------------------------------------------------------------------------------------------

/// A decoded (CRC-checked, unstuffed) status packet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StatusPacket {
    /// Id of the answering servo.
    pub id: u8,
    /// Decoded error byte.
    pub error: StatusError,
    /// Parameters after unstuffing.
    pub params: Vec<u8>,
}

/// Counters kept by [`PacketDecoder`] (cumulative; [`PacketDecoder::reset`] keeps them).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Status packets delivered.
    pub status_packets: u64,
    /// Frames whose CRC did not match (dropped; search resumed after their header start).
    pub crc_errors: u64,
    /// CRC-valid packets whose instruction is not 0x55 (e.g. echo of our own instruction).
    pub ignored_instructions: u64,
    /// Headers with an impossible length field (< 3 or > [`MAX_LENGTH_FIELD`]) and CRC-valid
    /// status packets too short to hold the error byte.
    pub malformed: u64,
    /// Bytes thrown away while searching for a header (including the first byte of every
    /// rejected frame).
    pub discarded_bytes: u64,
}

/// A CRC-valid frame of any instruction: `body` is the unstuffed region after the instruction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct Frame {
    pub(super) id: u8,
    pub(super) instruction: u8,
    pub(super) body: Vec<u8>,
}

enum Scan {
    /// A header (`FF FF FD` followed by a byte other than `FD`) starts here.
    Header(usize),
    /// No header yet; bytes from here on may still become one.
    NeedMore(usize),
}

fn find_header(buf: &[u8], from: usize) -> Scan {
    let mut p = from;
    while let Some(rest) = buf.get(p..) {
        if rest.is_empty() {
            break;
        }
        match rest.get(3) {
            Some(&reserved) => {
                if rest.starts_with(&HEADER) && reserved != STUFFING_BYTE {
                    return Scan::Header(p);
                }
            }
            None => {
                if HEADER.starts_with(rest) {
                    return Scan::NeedMore(p);
                }
            }
        }
        p += 1;
    }
    Scan::NeedMore(buf.len())
}

/// Streaming status packet decoder.
///
/// Resynchronisation follows the SDK: search for `FF FF FD` whose next byte is not `FD`, discard
/// everything before it, wait for the length field, then for `length + 7` bytes, verify the CRC
/// on the bytes as received, and only then remove stuffing. A CRC mismatch (or an impossible
/// length) drops the frame, is counted, and the search resumes one byte after the header start,
/// so a genuine packet hidden inside a bogus frame is still found. CRC-valid packets whose
/// instruction is not 0x55 (echoes of instruction packets) are skipped and counted.
///
/// Memory is bounded: after every `push` fewer than [`MAX_PACKET_LEN`] bytes stay buffered,
/// whatever the input.
#[derive(Debug, Clone, Default)]
pub struct PacketDecoder {
    buf: Vec<u8>,
    stats: DecoderStats,
}

impl PacketDecoder {
    /// A decoder with an empty buffer and zeroed counters.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds bytes; returns every status packet completed by them, in stream order.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<StatusPacket> {
        let mut packets = Vec::new();
        for frame in self.push_frames(bytes) {
            if frame.instruction != INST_STATUS {
                self.stats.ignored_instructions += 1;
                continue;
            }
            let Some((&error, params)) = frame.body.split_first() else {
                self.stats.malformed += 1;
                continue;
            };
            self.stats.status_packets += 1;
            packets.push(StatusPacket {
                id: frame.id,
                error: StatusError::from_byte(error),
                params: params.to_vec(),
            });
        }
        packets
    }

    /// Counters since construction.
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Number of bytes currently held (always `< MAX_PACKET_LEN` between calls).
    pub fn buffered_len(&self) -> usize {
        self.buf.len()
    }

    /// Drops any partial packet; counters are kept.
    pub fn reset(&mut self) {
        self.buf.clear();
    }

    /// Feeds bytes and returns every CRC-valid frame, whatever its instruction.
    pub(super) fn push_frames(&mut self, bytes: &[u8]) -> Vec<Frame> {
        let mut frames = Vec::new();
        // Feeding at most one packet's worth at a time keeps the buffer below 2 * MAX_PACKET_LEN
        // during processing and below MAX_PACKET_LEN afterwards.
        for chunk in bytes.chunks(MAX_PACKET_LEN) {
            self.buf.extend_from_slice(chunk);
            self.process(&mut frames);
        }
        frames
    }

    fn process(&mut self, frames: &mut Vec<Frame>) {
        let mut pos = 0usize;
        loop {
            let start = match find_header(&self.buf, pos) {
                Scan::NeedMore(keep) => {
                    self.stats.discarded_bytes += (keep - pos) as u64;
                    pos = keep;
                    break;
                }
                Scan::Header(start) => start,
            };
            self.stats.discarded_bytes += (start - pos) as u64;
            pos = start;

            let avail = self.buf.get(start..).unwrap_or_default();
            let (Some(&len_lo), Some(&len_hi)) = (avail.get(5), avail.get(6)) else {
                break; // wait for the length field
            };
            let length = usize::from(u16::from_le_bytes([len_lo, len_hi]));
            if !(3..=MAX_LENGTH_FIELD).contains(&length) {
                self.stats.malformed += 1;
                self.stats.discarded_bytes += 1;
                pos = start + 1;
                continue;
            }
            let total = length + 7;
            let Some(packet) = avail.get(..total) else {
                break; // wait for the rest of the packet
            };
            let (covered, crc_bytes) = packet.split_at(total - 2);
            let received_crc = match crc_bytes {
                &[lo, hi] => u16::from_le_bytes([lo, hi]),
                _ => 0, // unreachable: total - 2 leaves exactly two bytes
            };
            let (Some(&id), Some(&instruction), Some(stuffed_body)) =
                (covered.get(4), covered.get(7), covered.get(8..))
            else {
                // unreachable: length >= 3 means at least 8 covered bytes
                self.stats.malformed += 1;
                self.stats.discarded_bytes += 1;
                pos = start + 1;
                continue;
            };
            if crc16(covered) != received_crc {
                self.stats.crc_errors += 1;
                self.stats.discarded_bytes += 1;
                pos = start + 1;
                continue;
            }
            frames.push(Frame {
                id,
                instruction,
                body: unstuff(stuffed_body),
            });
            pos = start + total;
        }
        self.buf.drain(..pos.min(self.buf.len()));
    }
}

// ---------------------------------------------------------------------------------------------
// Values
// ---------------------------------------------------------------------------------------------

/// Position (0..=1023) to degrees (0..=300): `pos * 300 / 1023`. Values above 1023 are
/// converted by the same formula.
pub fn position_to_deg(pos: u16) -> f64 {
    f64::from(pos) * POSITION_RANGE_DEG / f64::from(MAX_POSITION)
}

/// Degrees to position: `round(deg * 1023 / 300)`; `None` when not finite or outside 0..=1023
/// after rounding (so -0.1 deg gives 0 but 300.2 deg gives `None`).
pub fn deg_to_position(deg: f64) -> Option<u16> {
    if !deg.is_finite() {
        return None;
    }
    let pos = (deg * f64::from(MAX_POSITION) / POSITION_RANGE_DEG).round();
    if (0.0..=f64::from(MAX_POSITION)).contains(&pos) {
        Some(pos as u16)
    } else {
        None
    }
}

/// Present Load: ~0.1 % of max torque per unit, bit 10 = direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Load {
    /// 0..=1023, about 0.1 % of maximum torque per unit.
    pub magnitude_permille: u16,
    /// Bit 10 set: load in the clockwise direction (1024..=2047).
    pub clockwise: bool,
}

impl Load {
    /// Decodes the raw register value (bits above 10 are ignored).
    pub fn from_raw(raw: u16) -> Self {
        Self {
            magnitude_permille: raw & 0x3FF,
            clockwise: raw & 0x400 != 0,
        }
    }
}

/// Present Speed: bit 10 = direction, ~0.111 rpm per unit in joint mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Speed {
    /// 0..=1023.
    pub magnitude: u16,
    /// Bit 10 set: turning clockwise (1024..=2047).
    pub clockwise: bool,
}

impl Speed {
    /// Decodes the raw register value (bits above 10 are ignored).
    pub fn from_raw(raw: u16) -> Self {
        Self {
            magnitude: raw & 0x3FF,
            clockwise: raw & 0x400 != 0,
        }
    }
}

/// Snapshot of addresses 37..=50 read in one READ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ServoState {
    /// Present Position (37), 0..=1023.
    pub position: u16,
    /// Present Speed (39).
    pub speed: Speed,
    /// Present Load (41).
    pub load: Load,
    /// Present Voltage (45), 0.1 V units.
    pub voltage_decivolts: u8,
    /// Present Temperature (46), degrees C.
    pub temperature_c: u8,
    /// Registered Instruction (47): a REG_WRITE is pending.
    pub registered_instruction: bool,
    /// Moving (49).
    pub moving: bool,
    /// Hardware Error Status (50): `HW_ERROR_*` bits.
    pub hardware_error: u8,
    /// Alert bit of the status packet that carried this state.
    pub alert: bool,
}

impl ServoState {
    /// Parses the 14-byte block starting at address 37; `None` if it is shorter.
    /// `alert` is set to false (the driver fills it from the status packet).
    pub fn from_block(block: &[u8]) -> Option<Self> {
        let u16_at = |i: usize| -> Option<u16> {
            Some(u16::from_le_bytes([*block.get(i)?, *block.get(i + 1)?]))
        };
        let u8_at = |addr: u16| -> Option<u8> {
            block
                .get(usize::from(addr - ADDR_PRESENT_POSITION))
                .copied()
        };
        if block.len() < usize::from(STATE_BLOCK_LEN) {
            return None;
        }
        Some(Self {
            position: u16_at(0)?,
            speed: Speed::from_raw(u16_at(2)?),
            load: Load::from_raw(u16_at(4)?),
            voltage_decivolts: u8_at(ADDR_PRESENT_VOLTAGE)?,
            temperature_c: u8_at(ADDR_PRESENT_TEMPERATURE)?,
            registered_instruction: u8_at(ADDR_REGISTERED_INSTRUCTION)? != 0,
            moving: u8_at(ADDR_MOVING)? != 0,
            hardware_error: u8_at(ADDR_HARDWARE_ERROR_STATUS)?,
            alert: false,
        })
    }

    /// Present voltage in volts.
    pub fn voltage(&self) -> f64 {
        f64::from(self.voltage_decivolts) / 10.0
    }

    /// Present position in degrees.
    pub fn position_deg(&self) -> f64 {
        position_to_deg(self.position)
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use proptest::prelude::*;

    // -----------------------------------------------------------------------------------------
    // Helpers
    // -----------------------------------------------------------------------------------------

    /// Bytes written as in the spec (`"FF FF FD 00"`); shared with the driver's tests.
    pub(crate) fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|b| u8::from_str_radix(b, 16).unwrap())
            .collect()
    }

    fn decode_one(bytes: &[u8]) -> StatusPacket {
        let mut d = PacketDecoder::new();
        let mut packets = d.push(bytes);
        assert_eq!(
            packets.len(),
            1,
            "expected exactly one packet from {bytes:02X?}"
        );
        packets.remove(0)
    }

    fn crc16_bitwise(bytes: &[u8]) -> u16 {
        let mut crc = 0u16;
        for &b in bytes {
            crc ^= u16::from(b) << 8;
            for _ in 0..8 {
                crc = if crc & 0x8000 != 0 {
                    (crc << 1) ^ 0x8005
                } else {
                    crc << 1
                };
            }
        }
        crc
    }

    // -----------------------------------------------------------------------------------------
    // CRC
    // -----------------------------------------------------------------------------------------

    #[test]
    fn crc_check_value() {
        assert_eq!(crc16(b"123456789"), 0xFEE8);
        assert_eq!(crc16(b""), 0);
    }

    #[test]
    fn crc_table_first_entries_match_spec() {
        assert_eq!(
            CRC_TABLE[..8],
            [
                0x0000, 0x8005, 0x800F, 0x000A, 0x801B, 0x001E, 0x0014, 0x8011
            ]
        );
    }

    // -----------------------------------------------------------------------------------------
    // Section 6: worked packets
    // -----------------------------------------------------------------------------------------

    #[test]
    fn spec_ping() {
        assert_eq!(
            encode_instruction(1, INST_PING, &[]),
            hex("FF FF FD 00 01 03 00 01 19 4E")
        );
    }

    #[test]
    fn spec_status_to_ping() {
        let bytes = hex("FF FF FD 00 01 07 00 55 00 5E 01 1D 1F 47");
        let status = decode_one(&bytes);
        assert_eq!(status.id, 1);
        assert!(status.error.is_ok());
        assert_eq!(status.params, vec![0x5E, 0x01, 0x1D]);
        assert_eq!(
            u16::from_le_bytes([status.params[0], status.params[1]]),
            350
        );
        assert_eq!(status.params[2], 29);
        assert_eq!(encode_status(1, StatusError::NONE, &status.params), bytes);
    }

    #[test]
    fn spec_torque_enable() {
        assert_eq!(
            encode_instruction(1, INST_WRITE, &write_params(ADDR_TORQUE_ENABLE, &[1])),
            hex("FF FF FD 00 01 06 00 03 18 00 01 38 E2")
        );
    }

    #[test]
    fn spec_led_green() {
        assert_eq!(
            encode_instruction(1, INST_WRITE, &write_params(ADDR_LED, &[2])),
            hex("FF FF FD 00 01 06 00 03 19 00 02 25 62")
        );
    }

    #[test]
    fn spec_goal_position_512() {
        assert_eq!(
            encode_instruction(
                1,
                INST_WRITE,
                &write_params(ADDR_GOAL_POSITION, &512u16.to_le_bytes())
            ),
            hex("FF FF FD 00 01 07 00 03 1E 00 00 02 53 C5")
        );
    }

    #[test]
    fn spec_moving_speed_200() {
        assert_eq!(
            encode_instruction(
                1,
                INST_WRITE,
                &write_params(ADDR_MOVING_SPEED, &200u16.to_le_bytes())
            ),
            hex("FF FF FD 00 01 07 00 03 20 00 C8 00 59 6D")
        );
    }

    #[test]
    fn spec_read_present_position() {
        assert_eq!(
            encode_instruction(1, INST_READ, &read_params(ADDR_PRESENT_POSITION, 2)),
            hex("FF FF FD 00 01 07 00 02 25 00 02 00 2D 95")
        );
    }

    #[test]
    fn spec_status_position_512() {
        let bytes = hex("FF FF FD 00 01 06 00 55 00 00 02 C9 5B");
        let status = decode_one(&bytes);
        assert_eq!(status.id, 1);
        assert_eq!(status.error, StatusError::NONE);
        assert_eq!(status.params, 512u16.to_le_bytes().to_vec());
        assert_eq!(encode_status(1, StatusError::NONE, &[0x00, 0x02]), bytes);
    }

    #[test]
    fn spec_read_state_block() {
        assert_eq!(
            encode_instruction(
                1,
                INST_READ,
                &read_params(ADDR_PRESENT_POSITION, STATE_BLOCK_LEN)
            ),
            hex("FF FF FD 00 01 07 00 02 25 00 0E 00 2D BD")
        );
    }

    #[test]
    fn spec_reboot() {
        assert_eq!(
            encode_instruction(1, INST_REBOOT, &[]),
            hex("FF FF FD 00 01 03 00 08 2F 4E")
        );
    }

    #[test]
    fn spec_factory_reset_keep_id_and_baud() {
        assert_eq!(
            encode_instruction(1, INST_FACTORY_RESET, &[FACTORY_RESET_EXCEPT_ID_AND_BAUD]),
            hex("FF FF FD 00 01 04 00 06 02 AB E6")
        );
    }

    #[test]
    fn spec_sync_write_goal_positions() {
        let params = sync_write_params(
            ADDR_GOAL_POSITION,
            &[(1, &512u16.to_le_bytes()), (2, &0x1FFu16.to_le_bytes())],
        )
        .unwrap();
        assert_eq!(
            encode_instruction(BROADCAST_ID, INST_SYNC_WRITE, &params),
            hex("FF FF FD 00 FE 0D 00 83 1E 00 02 00 01 00 02 02 FF 01 05 AD")
        );
    }

    #[test]
    fn spec_stuffing_write() {
        let packet = encode_instruction(
            1,
            INST_WRITE,
            &write_params(ADDR_GOAL_POSITION, &[0xFF, 0xFF, 0xFD, 0x00]),
        );
        assert_eq!(
            packet,
            hex("FF FF FD 00 01 0A 00 03 1E 00 FF FF FD FD 00 81 8B")
        );
        assert_eq!(u16::from_le_bytes([packet[5], packet[6]]), 10);
    }

    #[test]
    fn every_spec_packet_has_consistent_length_and_crc() {
        for line in [
            "FF FF FD 00 01 03 00 01 19 4E",
            "FF FF FD 00 01 07 00 55 00 5E 01 1D 1F 47",
            "FF FF FD 00 01 06 00 03 18 00 01 38 E2",
            "FF FF FD 00 01 06 00 03 19 00 02 25 62",
            "FF FF FD 00 01 07 00 03 1E 00 00 02 53 C5",
            "FF FF FD 00 01 07 00 03 20 00 C8 00 59 6D",
            "FF FF FD 00 01 07 00 02 25 00 02 00 2D 95",
            "FF FF FD 00 01 06 00 55 00 00 02 C9 5B",
            "FF FF FD 00 01 07 00 02 25 00 0E 00 2D BD",
            "FF FF FD 00 01 03 00 08 2F 4E",
            "FF FF FD 00 01 04 00 06 02 AB E6",
            "FF FF FD 00 FE 0D 00 83 1E 00 02 00 01 00 02 02 FF 01 05 AD",
            "FF FF FD 00 01 0A 00 03 1E 00 FF FF FD FD 00 81 8B",
        ] {
            let p = hex(line);
            let n = p.len();
            assert_eq!(
                usize::from(u16::from_le_bytes([p[5], p[6]])) + 7,
                n,
                "{line}"
            );
            assert_eq!(
                crc16(&p[..n - 2]).to_le_bytes(),
                [p[n - 2], p[n - 1]],
                "{line}"
            );
            assert_eq!(crc16_bitwise(&p[..n - 2]), crc16(&p[..n - 2]));
        }
    }

    // -----------------------------------------------------------------------------------------
    // Stuffing and status errors
    // -----------------------------------------------------------------------------------------

    #[test]
    fn stuffing_examples() {
        assert_eq!(stuff(&hex("FF FF FD 00")), hex("FF FF FD FD 00"));
        assert_eq!(stuff(&hex("FF FF FD FD")), hex("FF FF FD FD FD"));
        assert_eq!(
            stuff(&hex("FF FF FD FF FF FD")),
            hex("FF FF FD FD FF FF FD FD")
        );
        assert_eq!(stuff(&hex("FF FF FF FD")), hex("FF FF FF FD FD"));
        assert_eq!(stuff(&hex("FF FD FD")), hex("FF FD FD"));
        assert_eq!(unstuff(&hex("FF FF FD FD 00")), hex("FF FF FD 00"));
        assert_eq!(unstuff(&hex("FF FF FD FD FD")), hex("FF FF FD FD"));
        // lenient on unstuffed input
        assert_eq!(unstuff(&hex("FF FF FD 00")), hex("FF FF FD 00"));
    }

    #[test]
    fn status_error_byte_table() {
        let cases = [
            (0x00, false, None),
            (0x01, false, Some(ResultError::ResultFail)),
            (0x02, false, Some(ResultError::Instruction)),
            (0x03, false, Some(ResultError::Crc)),
            (0x04, false, Some(ResultError::DataRange)),
            (0x05, false, Some(ResultError::DataLength)),
            (0x06, false, Some(ResultError::DataLimit)),
            (0x07, false, Some(ResultError::Access)),
            (0x08, false, Some(ResultError::Unknown(8))),
            (0x80, true, None),
            (0x87, true, Some(ResultError::Access)),
            (0xFF, true, Some(ResultError::Unknown(0x7F))),
        ];
        for (byte, alert, result) in cases {
            let e = StatusError::from_byte(byte);
            assert_eq!(e, StatusError { alert, result }, "byte {byte:#04X}");
            assert_eq!(e.to_byte(), byte);
            assert_eq!(e.is_ok(), byte == 0);
        }
    }

    #[test]
    fn status_error_from_packet_and_messages() {
        let bytes = encode_status(
            1,
            StatusError {
                alert: true,
                result: Some(ResultError::Access),
            },
            &[],
        );
        let status = decode_one(&bytes);
        assert_eq!(status.error.to_byte(), 0x87);
        assert!(status.params.is_empty());
        let msg = Xl320Error::Servo {
            id: 1,
            error: status.error,
        }
        .to_string();
        assert!(msg.contains("servo 1") && msg.contains("access error") && msg.contains("alert"));
    }

    // -----------------------------------------------------------------------------------------
    // Decoder
    // -----------------------------------------------------------------------------------------

    #[test]
    fn decoder_byte_by_byte_with_garbage() {
        let a = encode_status(1, StatusError::NONE, &[0x00, 0x02]);
        let b = encode_status(2, StatusError::from_byte(0x04), &[0xFF, 0xFF, 0xFD, 0x01]);
        let mut stream = hex("00 FF 12 FF FF 34 FF FF FD FD 99");
        stream.extend_from_slice(&a);
        stream.extend_from_slice(&hex("FF FF"));
        stream.extend_from_slice(&b);
        let mut d = PacketDecoder::new();
        let mut out = Vec::new();
        for &byte in &stream {
            out.extend(d.push(&[byte]));
        }
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].params, vec![0x00, 0x02]);
        assert_eq!(out[1].id, 2);
        assert_eq!(out[1].error.result, Some(ResultError::DataRange));
        assert_eq!(out[1].params, vec![0xFF, 0xFF, 0xFD, 0x01]);
        assert_eq!(d.stats().discarded_bytes, 11 + 2);
        assert_eq!(d.buffered_len(), 0);
    }

    #[test]
    fn decoder_bad_crc_resumes_inside_the_bad_frame() {
        // A header whose (bogus) length swallows a real packet that follows it.
        let good = encode_status(1, StatusError::NONE, &[0x2A]);
        let mut stream = hex("FF FF FD 00 07 20 00 55 00");
        stream.extend_from_slice(&good);
        stream.extend_from_slice(&[0u8; 40]); // completes the bogus frame (length 32 + 7)
        let mut d = PacketDecoder::new();
        let out = d.push(&stream);
        assert_eq!(
            out,
            vec![StatusPacket {
                id: 1,
                error: StatusError::NONE,
                params: vec![0x2A]
            }]
        );
        assert_eq!(d.stats().crc_errors, 1);
    }

    #[test]
    fn decoder_ignores_echoed_instructions_and_rejects_bad_lengths() {
        let mut stream = encode_instruction(1, INST_PING, &[]);
        stream.extend_from_slice(&hex("FF FF FD 00 01 02 00")); // length 2: impossible
        stream.extend_from_slice(&hex("FF FF FD 00 01 FF FF")); // length 65535: too long
        stream.extend_from_slice(&encode_instruction(1, INST_STATUS, &[])); // status w/o error
        stream.extend_from_slice(&encode_status(1, StatusError::NONE, &[1, 2, 3]));
        let mut d = PacketDecoder::new();
        let out = d.push(&stream);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].params, vec![1, 2, 3]);
        let s = d.stats();
        assert_eq!(s.ignored_instructions, 1);
        assert_eq!(s.malformed, 3);
        assert_eq!(s.status_packets, 1);
    }

    #[test]
    fn decoder_corrupted_packet_is_dropped_and_counted() {
        let mut bad = encode_status(1, StatusError::NONE, &[0x00, 0x02]);
        bad[9] ^= 0x10;
        let good = encode_status(1, StatusError::NONE, &[0x00, 0x03]);
        let mut d = PacketDecoder::new();
        let out = d.push(&[bad, good].concat());
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].params, vec![0x00, 0x03]);
        assert_eq!(d.stats().crc_errors, 1);
    }

    #[test]
    fn decoder_memory_stays_bounded_while_waiting() {
        let mut d = PacketDecoder::new();
        // Maximum legal length: the decoder waits for 1024 bytes.
        let mut header = hex("FF FF FD 00 01");
        header.extend_from_slice(&(MAX_LENGTH_FIELD as u16).to_le_bytes());
        d.push(&header);
        for _ in 0..100 {
            d.push(&[0x11; 100]);
            assert!(d.buffered_len() < MAX_PACKET_LEN);
        }
        assert_eq!(d.stats().crc_errors, 1);
        d.push(&vec![0xFF; 100_000]);
        assert!(d.buffered_len() <= 2);
    }

    // -----------------------------------------------------------------------------------------
    // Conversions
    // -----------------------------------------------------------------------------------------

    #[test]
    fn position_degree_conversions() {
        assert_eq!(position_to_deg(0), 0.0);
        assert_eq!(position_to_deg(1023), 300.0);
        assert!((position_to_deg(512) - 150.146_627).abs() < 1e-5);
        assert_eq!(deg_to_position(150.0), Some(512)); // 511.5 rounds away from zero
        assert_eq!(deg_to_position(0.0), Some(0));
        assert_eq!(deg_to_position(300.0), Some(1023));
        assert_eq!(deg_to_position(-0.1), Some(0));
        assert_eq!(deg_to_position(-1.0), None);
        assert_eq!(deg_to_position(300.2), None);
        assert_eq!(deg_to_position(f64::NAN), None);
        assert_eq!(deg_to_position(f64::INFINITY), None);
        for pos in 0..=MAX_POSITION {
            assert_eq!(deg_to_position(position_to_deg(pos)), Some(pos));
        }
    }

    #[test]
    fn load_and_speed_decoding() {
        assert_eq!(
            Load::from_raw(200),
            Load {
                magnitude_permille: 200,
                clockwise: false
            }
        );
        assert_eq!(
            Load::from_raw(1024 + 1023),
            Load {
                magnitude_permille: 1023,
                clockwise: true
            }
        );
        assert_eq!(
            Speed::from_raw(1024 + 5),
            Speed {
                magnitude: 5,
                clockwise: true
            }
        );
    }

    #[test]
    fn servo_state_parsing() {
        let block = [
            0x00, 0x02, // position 512
            0x32, 0x04, // speed 1074: CW 50
            0xC8, 0x00, // load 200 CCW
            0xAA, 0xBB, // 43-44 gap
            74, 40, 1, 0xCC, 1, 0x02,
        ];
        let s = ServoState::from_block(&block).unwrap();
        assert_eq!(s.position, 512);
        assert_eq!(
            s.speed,
            Speed {
                magnitude: 50,
                clockwise: true
            }
        );
        assert_eq!(s.load.magnitude_permille, 200);
        assert!(!s.load.clockwise);
        assert_eq!(s.voltage_decivolts, 74);
        assert!((s.voltage() - 7.4).abs() < 1e-9);
        assert_eq!(s.temperature_c, 40);
        assert!(s.registered_instruction);
        assert!(s.moving);
        assert_eq!(s.hardware_error, HW_ERROR_OVERHEATING);
        assert!(ServoState::from_block(&block[..13]).is_none());
    }

    // -----------------------------------------------------------------------------------------
    // Property tests
    // -----------------------------------------------------------------------------------------

    /// Bytes with plenty of `FF FF FD` / `FF FF` / `FD` runs so stuffing is exercised.
    fn tricky_bytes(max_tokens: usize) -> impl Strategy<Value = Vec<u8>> {
        prop::collection::vec(
            prop_oneof![
                4 => any::<u8>().prop_map(|b| vec![b]),
                1 => Just(vec![0xFF, 0xFF, 0xFD]),
                1 => Just(vec![0xFF, 0xFF]),
                1 => Just(vec![0xFD]),
            ],
            0..max_tokens,
        )
        .prop_map(|v| v.concat())
    }

    /// Garbage without 0xFF: it can never contain (or complete) a header.
    fn garbage() -> impl Strategy<Value = Vec<u8>> {
        prop::collection::vec(
            prop_oneof![0u8..=0xFE, Just(0xFD), Just(0x00), Just(0x55)],
            0..24,
        )
    }

    #[derive(Debug, Clone)]
    enum Segment {
        Status(StatusPacket),
        Echo {
            id: u8,
            instruction: u8,
            params: Vec<u8>,
        },
    }

    impl Segment {
        fn encode(&self) -> Vec<u8> {
            match self {
                Segment::Status(s) => encode_status(s.id, s.error, &s.params),
                Segment::Echo {
                    id,
                    instruction,
                    params,
                } => encode_instruction(*id, *instruction, params),
            }
        }
    }

    fn segment() -> impl Strategy<Value = Segment> {
        prop_oneof![
            4 => (any::<u8>(), any::<u8>(), tricky_bytes(24)).prop_map(|(id, e, params)| {
                Segment::Status(StatusPacket { id, error: StatusError::from_byte(e), params })
            }),
            1 => (any::<u8>(), any::<u8>(), tricky_bytes(12)).prop_map(|(id, i, params)| {
                let instruction = if i == INST_STATUS { INST_PING } else { i };
                Segment::Echo { id, instruction, params }
            }),
        ]
    }

    /// `(garbage before, packet, corruption: (position seed, xor mask))`.
    type Item = (Vec<u8>, Segment, Option<(usize, u8)>);

    fn is_header_at(stream: &[u8], p: usize) -> bool {
        stream.get(p..p + 3) == Some(&HEADER[..]) && stream.get(p + 3) != Some(&STUFFING_BYTE)
    }

    /// Builds the stream; returns it with the start offset of every packet.
    fn build_stream(items: &[Item], corrupt: &[bool], tail: &[u8]) -> (Vec<u8>, Vec<usize>) {
        let mut stream = Vec::new();
        let mut starts = Vec::new();
        for ((garbage, seg, corruption), &on) in items.iter().zip(corrupt) {
            stream.extend_from_slice(garbage);
            starts.push(stream.len());
            let mut packet = seg.encode();
            if let (true, Some((seed, mask))) = (on, corruption) {
                // Any byte but the header (0..3), reserved (3) and length field (5..7).
                let positions: Vec<usize> = std::iter::once(4).chain(7..packet.len()).collect();
                packet[positions[seed % positions.len()]] ^= mask;
            }
            stream.extend_from_slice(&packet);
        }
        stream.extend_from_slice(tail);
        (stream, starts)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        #[test]
        fn prop_crc_table_matches_bitwise(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
            prop_assert_eq!(crc16(&bytes), crc16_bitwise(&bytes));
        }

        #[test]
        fn prop_stuffing_round_trip(data in tricky_bytes(64)) {
            let stuffed = stuff(&data);
            prop_assert_eq!(unstuff(&stuffed), data.clone());
            let occurrences = data.windows(3).filter(|w| *w == HEADER).count();
            prop_assert_eq!(stuffed.len(), data.len() + occurrences);
            // The stuffed bytes never contain a header.
            for p in 0..stuffed.len() {
                if stuffed.get(p..p + 3) == Some(&HEADER[..]) {
                    prop_assert_eq!(stuffed.get(p + 3), Some(&STUFFING_BYTE));
                }
            }
        }

        #[test]
        fn prop_decoder_never_panics_and_stays_bounded(
            // About a third of the bytes are FF or FD, so headers, stuffing and bogus lengths
            // are frequent.
            bytes in prop::collection::vec(any::<u8>(), 0..6000).prop_map(|v| {
                v.into_iter()
                    .map(|b| match b {
                        0..=59 => 0xFF,
                        60..=89 => 0xFD,
                        _ => b,
                    })
                    .collect::<Vec<u8>>()
            }),
            chunk in 1usize..3000,
        ) {
            let mut d = PacketDecoder::new();
            for part in bytes.chunks(chunk) {
                for p in d.push(part) {
                    // whatever comes out is a well-formed status
                    prop_assert!(p.params.len() < MAX_PACKET_LEN);
                }
                prop_assert!(d.buffered_len() < MAX_PACKET_LEN);
            }
            let s = d.stats();
            prop_assert!(s.discarded_bytes + d.buffered_len() as u64 <= bytes.len() as u64);
        }

        /// Valid packets cut, spliced and overwritten at random: no panic, bounded buffer, and
        /// never more status packets out than complete status packets could fit in the input.
        #[test]
        fn prop_mutated_packets_never_panic(
            segments in prop::collection::vec(segment(), 1..10),
            edits in prop::collection::vec((any::<usize>(), any::<u8>(), 0u8..3), 0..20),
            chunk in 1usize..64,
        ) {
            let mut bytes: Vec<u8> = segments.iter().flat_map(Segment::encode).collect();
            for (at, value, kind) in edits {
                let at = at % (bytes.len() + 1);
                match kind {
                    0 => bytes.insert(at, value),
                    1 if at < bytes.len() => { bytes.remove(at); }
                    _ => if let Some(b) = bytes.get_mut(at) { *b = value },
                }
            }
            let mut d = PacketDecoder::new();
            let mut count = 0;
            for part in bytes.chunks(chunk) {
                count += d.push(part).len();
                prop_assert!(d.buffered_len() < MAX_PACKET_LEN);
            }
            prop_assert!(count <= bytes.len() / 11);
        }

        #[test]
        fn prop_encoded_status_decodes_exactly(id in any::<u8>(), e in any::<u8>(), params in tricky_bytes(200)) {
            let packet = encode_status(id, StatusError::from_byte(e), &params);
            let expected = StatusPacket { id, error: StatusError::from_byte(e), params };
            prop_assert_eq!(decode_one(&packet), expected);
        }

        /// Guarantee: in a stream made of (a) garbage containing no 0xFF byte, (b) valid status
        /// packets, (c) valid echoed instruction packets and (d) such packets with one byte
        /// changed anywhere except the header, reserved byte and length field, the decoder
        /// returns exactly the unchanged status packets, in order, whatever the chunking; it
        /// counts one CRC error per changed packet and one ignored instruction per unchanged
        /// echo, and every other byte is counted as discarded.
        ///
        /// Why it holds: garbage without 0xFF cannot start a header; unchanged packets are
        /// consumed whole at their true header (their stuffed bodies hold no header); a single
        /// changed byte keeps the framing and is always caught by CRC-16 (bursts <= 16 bits).
        /// After a CRC failure the decoder rescans the bytes of the bad packet itself, so the
        /// generator un-corrupts the rare packet whose bytes (with the 3 following bytes) would
        /// then form a header before the next packet: such a false header frames a random span
        /// that could pass the CRC by chance (p = 2^-16) and swallow the next packet. Changing
        /// the length field is excluded for the same reason.
        #[test]
        fn prop_stream_with_garbage_and_corruption(
            items in prop::collection::vec(
                (garbage(), segment(), prop::option::weighted(0.3, (any::<usize>(), 1u8..=255))),
                0..12,
            ),
            tail in garbage(),
            chunks in prop::collection::vec(1usize..40, 1..8),
        ) {
            let mut corrupt: Vec<bool> = items.iter().map(|(_, _, c)| c.is_some()).collect();
            let (stream, starts) = loop {
                let (stream, starts) = build_stream(&items, &corrupt, &tail);
                let mut changed = false;
                for k in 0..items.len() {
                    let next = starts.get(k + 1).copied().unwrap_or(stream.len());
                    if corrupt[k] && (starts[k] + 1..next).any(|p| is_header_at(&stream, p)) {
                        corrupt[k] = false;
                        changed = true;
                    }
                }
                if !changed {
                    break (stream, starts);
                }
            };
            prop_assert_eq!(starts.len(), items.len());

            let mut d = PacketDecoder::new();
            let mut got = Vec::new();
            let mut rest = stream.as_slice();
            for &size in chunks.iter().cycle() {
                if rest.is_empty() {
                    break;
                }
                let (part, remaining) = rest.split_at(size.min(rest.len()));
                got.extend(d.push(part));
                prop_assert!(d.buffered_len() < MAX_PACKET_LEN);
                rest = remaining;
            }

            let expected: Vec<StatusPacket> = items
                .iter()
                .zip(&corrupt)
                .filter_map(|((_, seg, _), &bad)| match seg {
                    Segment::Status(s) if !bad => Some(s.clone()),
                    _ => None,
                })
                .collect();
            prop_assert_eq!(&got, &expected);

            let stats = d.stats();
            let echoes = items
                .iter()
                .zip(&corrupt)
                .filter(|((_, seg, _), bad)| matches!(seg, Segment::Echo { .. }) && !**bad)
                .count();
            prop_assert_eq!(stats.ignored_instructions, echoes as u64);
            prop_assert_eq!(stats.crc_errors, corrupt.iter().filter(|c| **c).count() as u64);
            prop_assert_eq!(stats.malformed, 0);
            let garbage_len: usize =
                items.iter().map(|(g, _, _)| g.len()).sum::<usize>() + tail.len();
            let corrupted_len: usize = items
                .iter()
                .zip(&corrupt)
                .filter(|(_, bad)| **bad)
                .map(|((_, seg, _), _)| seg.encode().len())
                .sum();
            prop_assert_eq!(
                stats.discarded_bytes + d.buffered_len() as u64,
                (garbage_len + corrupted_len) as u64
            );
        }
    }
}
