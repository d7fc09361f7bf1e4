//! An in-memory XL-320 on the other end of a `Read + Write` stream, for tests: the driver's
//! here and the gripper link's (`hardware::gripper_link`).
//!
//! Its own file because it is test support of some size (a control table, the instruction
//! handling), not a test of either the codec or the driver.

use std::collections::VecDeque;
use std::io::{self, ErrorKind, Read, Write};

use super::*;

/// Size of the emulated control table.
pub const EMU_TABLE_LEN: usize = 64;

/// An in-memory XL-320 on the other end of a `Read + Write` stream.
///
/// Bytes written by the host are parsed as Protocol 2.0 instruction packets (bad CRC:
/// silently dropped, as the host then times out). PING, READ, WRITE, REBOOT and SYNC_WRITE
/// are answered per the spec, honouring the Status Return Level (addr 17) and the ID (addr 3);
/// other instructions get an Instruction Error. Reads by the host return queued reply bytes
/// and `empty_read` (default `WouldBlock`) when nothing is queued.
pub struct EmulatedXl320 {
    table: [u8; EMU_TABLE_LEN],
    rx: PacketDecoder,
    tx: VecDeque<u8>,
    before_next_reply: Vec<u8>,
    /// Every byte the host wrote.
    pub received: Vec<u8>,
    /// Number of CRC-valid instruction packets addressed to this servo (or broadcast).
    pub instructions_handled: usize,
    /// Echo every byte written by the host back into the read stream (half-duplex adapter).
    pub echo: bool,
    /// Never answer (servo absent or unpowered).
    pub mute: bool,
    /// Largest chunk returned by one `read` call.
    pub max_read_chunk: usize,
    /// Error kind returned by `read` when no byte is queued.
    pub empty_read: ErrorKind,
    /// Refuse (Access Error) a READ that spans an undefined address, as the Protocol
    /// 2.0 manual allows; `false` returns the gaps as filler.
    pub refuse_undefined_reads: bool,
}

impl Default for EmulatedXl320 {
    fn default() -> Self {
        Self::new(1)
    }
}

impl EmulatedXl320 {
    /// A servo with factory defaults, the given id, firmware 29, resting at position 512.
    pub fn new(id: u8) -> Self {
        let mut emu = Self {
            table: [0; EMU_TABLE_LEN],
            rx: PacketDecoder::new(),
            tx: VecDeque::new(),
            before_next_reply: Vec::new(),
            received: Vec::new(),
            instructions_handled: 0,
            echo: false,
            mute: false,
            max_read_chunk: usize::MAX,
            empty_read: ErrorKind::WouldBlock,
            refuse_undefined_reads: true,
        };
        emu.set_u16(ADDR_MODEL_NUMBER, XL320_MODEL_NUMBER);
        emu.set_u8(ADDR_FIRMWARE_VERSION, 29);
        emu.set_u8(ADDR_ID, id);
        emu.set_u8(ADDR_BAUD_RATE, 3);
        emu.set_u8(ADDR_RETURN_DELAY_TIME, 250);
        emu.set_u16(ADDR_CW_ANGLE_LIMIT, 0);
        emu.set_u16(ADDR_CCW_ANGLE_LIMIT, 1023);
        // Left in wheel mode by a previous user: Goal Position is ignored until the host
        // sets joint mode.
        emu.set_u8(ADDR_CONTROL_MODE, 1);
        emu.set_u8(12, 65); // temperature limit
        emu.set_u8(13, 60); // min voltage
        emu.set_u8(14, 90); // max voltage
        emu.set_u16(ADDR_MAX_TORQUE, 1023);
        emu.set_u8(ADDR_STATUS_RETURN_LEVEL, 2);
        emu.set_u8(ADDR_SHUTDOWN, 3);
        emu.set_u8(29, 32); // P gain
        emu.set_u16(ADDR_GOAL_POSITION, 512);
        emu.set_u16(ADDR_TORQUE_LIMIT, 1023);
        emu.set_u16(ADDR_PRESENT_POSITION, 512);
        emu.set_u8(ADDR_PRESENT_VOLTAGE, 74);
        emu.set_u8(ADDR_PRESENT_TEMPERATURE, 31);
        emu.set_u16(ADDR_PUNCH, 32);
        emu
    }

    /// Sets one byte of the control table (no access checks).
    pub fn set_u8(&mut self, addr: u16, value: u8) {
        if let Some(slot) = self.table.get_mut(usize::from(addr)) {
            *slot = value;
        }
    }

    /// Sets a little-endian u16 of the control table (no access checks).
    pub fn set_u16(&mut self, addr: u16, value: u16) {
        let [lo, hi] = value.to_le_bytes();
        self.set_u8(addr, lo);
        self.set_u8(addr + 1, hi);
    }

    /// One byte of the control table.
    pub fn get_u8(&self, addr: u16) -> u8 {
        self.table.get(usize::from(addr)).copied().unwrap_or(0)
    }

    /// A little-endian u16 of the control table.
    pub fn get_u16(&self, addr: u16) -> u16 {
        u16::from_le_bytes([self.get_u8(addr), self.get_u8(addr + 1)])
    }

    /// Puts bytes in the read stream now (stale input, noise...).
    pub fn inject(&mut self, bytes: &[u8]) {
        self.tx.extend(bytes.iter().copied());
    }

    /// Bytes sent just before the next reply (foreign statuses, corrupted packets...).
    pub fn before_next_reply(&mut self, bytes: &[u8]) {
        self.before_next_reply.extend_from_slice(bytes);
    }

    /// Bytes queued for the host.
    pub fn pending(&self) -> usize {
        self.tx.len()
    }

    fn id(&self) -> u8 {
        self.get_u8(ADDR_ID)
    }

    fn reply(&mut self, error_code: u8, params: &[u8]) {
        if self.mute {
            return;
        }
        let alert = self.get_u8(ADDR_HARDWARE_ERROR_STATUS) != 0;
        let error = StatusError {
            alert,
            result: ResultError::from_code(error_code),
        };
        let packet = encode_status(self.id(), error, params);
        let preface = std::mem::take(&mut self.before_next_reply);
        self.tx.extend(preface);
        self.tx.extend(packet);
    }

    fn read_only(addr: usize) -> bool {
        addr <= 2 || (37..=50).contains(&addr)
    }

    fn eeprom(addr: usize) -> bool {
        addr < 24
    }
}

/// Control-table addresses that hold no item (spec section 7's gaps, and past the end).
fn undefined_address(addr: usize) -> bool {
    matches!(addr, 10 | 19..=23 | 26 | 34 | 43 | 44 | 48) || addr >= 53
}

impl EmulatedXl320 {
    /// Applies a WRITE; returns the result code (0 = ok).
    fn apply_write(&mut self, addr: u16, data: &[u8]) -> u8 {
        let start = usize::from(addr);
        let end = start + data.len();
        if data.is_empty() || end > EMU_TABLE_LEN {
            return 4; // data range
        }
        if (start..end).any(Self::read_only) {
            return 7; // access
        }
        if self.get_u8(ADDR_TORQUE_ENABLE) != 0 && (start..end).any(Self::eeprom) {
            return 7; // access: EEPROM locked while torque is on
        }
        let goal = usize::from(ADDR_GOAL_POSITION);
        if start <= goal && end >= goal + 2 {
            let lo = data.get(goal - start).copied().unwrap_or(0);
            let hi = data.get(goal + 1 - start).copied().unwrap_or(0);
            if u16::from_le_bytes([lo, hi]) > MAX_POSITION {
                return 4; // data range
            }
        }
        if let Some(slots) = self.table.get_mut(start..end) {
            slots.copy_from_slice(data);
        }
        // Instant motion: a torque-enabled servo in joint mode "arrives" immediately.
        if self.get_u8(ADDR_TORQUE_ENABLE) != 0 && self.get_u8(ADDR_CONTROL_MODE) == JOINT_MODE {
            let goal = self.get_u16(ADDR_GOAL_POSITION);
            self.set_u16(ADDR_PRESENT_POSITION, goal);
        }
        0
    }

    fn handle(&mut self, frame: Frame) {
        let broadcast = frame.id == BROADCAST_ID;
        if frame.id != self.id() && !broadcast {
            return;
        }
        self.instructions_handled += 1;
        let level = self.get_u8(ADDR_STATUS_RETURN_LEVEL);
        let p = frame.body.as_slice();
        match frame.instruction {
            INST_PING => {
                let [m0, m1] = self.get_u16(ADDR_MODEL_NUMBER).to_le_bytes();
                let fw = self.get_u8(ADDR_FIRMWARE_VERSION);
                self.reply(0, &[m0, m1, fw]);
            }
            INST_READ => {
                if broadcast || level < 1 {
                    return;
                }
                let &[a0, a1, l0, l1] = p else {
                    self.reply(5, &[]);
                    return;
                };
                let start = usize::from(u16::from_le_bytes([a0, a1]));
                let end = start + usize::from(u16::from_le_bytes([l0, l1]));
                if end <= EMU_TABLE_LEN
                    && self.refuse_undefined_reads
                    && (start..end).any(undefined_address)
                {
                    self.reply(7, &[]);
                    return;
                }
                match self.table.get(start..end) {
                    Some(data) if end > start => {
                        let data = data.to_vec();
                        self.reply(0, &data);
                    }
                    _ => self.reply(4, &[]),
                }
            }
            INST_WRITE => {
                let code = match p {
                    [a0, a1, data @ ..] if !data.is_empty() => {
                        self.apply_write(u16::from_le_bytes([*a0, *a1]), data)
                    }
                    _ => 5,
                };
                if !broadcast && level >= 2 {
                    self.reply(code, &[]);
                }
            }
            INST_REBOOT => {
                self.set_u8(ADDR_TORQUE_ENABLE, 0);
                self.set_u8(ADDR_HARDWARE_ERROR_STATUS, 0);
                if !broadcast && level >= 2 {
                    self.reply(0, &[]);
                }
            }
            INST_SYNC_WRITE => {
                let &[a0, a1, l0, l1, ref entries @ ..] = p else {
                    return;
                };
                let len = usize::from(u16::from_le_bytes([l0, l1]));
                if len == 0 {
                    return;
                }
                let me = self.id();
                for entry in entries.chunks_exact(len + 1) {
                    if let Some((&id, data)) = entry.split_first()
                        && id == me
                    {
                        self.apply_write(u16::from_le_bytes([a0, a1]), data);
                    }
                }
            }
            _ => {
                if !broadcast && level >= 2 {
                    self.reply(2, &[]);
                }
            }
        }
    }
}

impl Write for EmulatedXl320 {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.received.extend_from_slice(buf);
        if self.echo {
            self.tx.extend(buf.iter().copied());
        }
        for frame in self.rx.push_frames(buf) {
            if frame.instruction != INST_STATUS {
                self.handle(frame);
            }
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl Read for EmulatedXl320 {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.tx.is_empty() {
            return Err(io::Error::from(self.empty_read));
        }
        let n = buf.len().min(self.max_read_chunk).min(self.tx.len());
        for (slot, byte) in buf.iter_mut().zip(self.tx.drain(..n)) {
            *slot = byte;
        }
        Ok(n)
    }
}
