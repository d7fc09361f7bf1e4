//! Emulated Dynamixel XL-320 (the forklift servo) on a pty, Protocol 2.0
//! (`shared/specs/dynamixel-xl320.md`): PING, READ and WRITE of its control table, and a fork
//! that moves to Goal Position at a fixed speed with the torque on in joint mode, stopping
//! against an obstruction with its load at the maximum. Packets are encoded and checked
//! with botlab's public codec (CRC, stuffing, status encoder); the motion is the emulator's.

use super::{EmulatorThread, PtyLink, lock};
use botlab::hardware::dynamixel::{
    ADDR_CONTROL_MODE, ADDR_GOAL_POSITION, ADDR_HARDWARE_ERROR_STATUS, ADDR_ID, ADDR_MODEL_NUMBER,
    ADDR_MOVING, ADDR_PRESENT_LOAD, ADDR_PRESENT_POSITION, ADDR_TORQUE_ENABLE, INST_PING,
    INST_READ, INST_WRITE, JOINT_MODE, ResultError, StatusError, XL320_MODEL_NUMBER, crc16,
    encode_status, unstuff,
};
use std::io;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const TABLE_LEN: usize = 64;

/// The servo's state, shared with the test.
#[derive(Clone, Debug)]
pub struct ServoModel {
    /// The control table.
    pub table: [u8; TABLE_LEN],
    /// The fork's true position, units.
    pub position: f64,
    /// Speed towards the goal, units/s.
    pub speed_units_s: f64,
    /// The fork cannot pass this position (a jam), units.
    pub obstruction: Option<f64>,
    /// Answer nothing (unpowered).
    pub mute: bool,
    /// What the fork carries adds this to the load while the torque is on, per-mille (a
    /// test sets it from its crates).
    pub payload_permille: u16,
}

impl ServoModel {
    fn u16_at(&self, addr: u16) -> u16 {
        let a = usize::from(addr);
        u16::from_le_bytes([self.table[a], self.table[a + 1]])
    }

    fn set_u16(&mut self, addr: u16, value: u16) {
        let a = usize::from(addr);
        self.table[a..a + 2].copy_from_slice(&value.to_le_bytes());
    }

    /// Torque Enable.
    pub fn torque(&self) -> bool {
        self.table[usize::from(ADDR_TORQUE_ENABLE)] != 0
    }

    /// Control Mode (1 wheel, 2 joint).
    pub fn control_mode(&self) -> u8 {
        self.table[usize::from(ADDR_CONTROL_MODE)]
    }

    /// Hardware Error Status.
    pub fn set_hardware_error(&mut self, bits: u8) {
        self.table[usize::from(ADDR_HARDWARE_ERROR_STATUS)] = bits;
    }

    /// Advance the fork by `dt_s` and refresh the present values.
    fn advance(&mut self, dt_s: f64) {
        let goal = f64::from(self.u16_at(ADDR_GOAL_POSITION));
        let driving = self.torque() && self.control_mode() == JOINT_MODE;
        let mut load = 0.0;
        let mut moving = false;
        if driving && (goal - self.position).abs() > 0.5 {
            let step =
                (goal - self.position).clamp(-self.speed_units_s * dt_s, self.speed_units_s * dt_s);
            let mut next = self.position + step;
            load = 150.0;
            moving = true;
            if let Some(jam) = self.obstruction {
                let crosses =
                    (self.position <= jam && next > jam) || (self.position >= jam && next < jam);
                if crosses || (next - jam).abs() < 1e-9 {
                    next = jam;
                    load = 1000.0;
                }
            }
            self.position = next;
        }
        self.set_u16(ADDR_PRESENT_POSITION, self.position.round() as u16);
        if self.torque() {
            load += f64::from(self.payload_permille);
        }
        self.set_u16(ADDR_PRESENT_LOAD, load.min(1023.0) as u16);
        self.table[usize::from(ADDR_MOVING)] = u8::from(moving);
    }

    /// Answer one instruction packet (id, instruction, unstuffed parameters).
    fn handle(&mut self, id: u8, instruction: u8, params: &[u8]) -> Option<Vec<u8>> {
        let me = self.table[usize::from(ADDR_ID)];
        if id != me || self.mute {
            return None;
        }
        let alert = self.table[usize::from(ADDR_HARDWARE_ERROR_STATUS)] != 0;
        let status = |code: u8, data: &[u8]| {
            let error = StatusError {
                alert,
                result: ResultError::from_code(code),
            };
            encode_status(me, error, data)
        };
        Some(match (instruction, params) {
            (INST_PING, _) => {
                let [m0, m1] = XL320_MODEL_NUMBER.to_le_bytes();
                status(0, &[m0, m1, 29])
            }
            (INST_READ, &[a0, a1, l0, l1]) => {
                let start = usize::from(u16::from_le_bytes([a0, a1]));
                let end = start + usize::from(u16::from_le_bytes([l0, l1]));
                match self.table.get(start..end) {
                    Some(data) if end > start => status(0, data),
                    _ => status(4, &[]),
                }
            }
            (INST_WRITE, &[a0, a1, ref data @ ..]) if !data.is_empty() => {
                let start = usize::from(u16::from_le_bytes([a0, a1]));
                let end = start + data.len();
                // Present values (37..) are read-only; the EEPROM (below 24) is locked with
                // the torque on.
                let locked = (start..end).any(|a| (37..=50).contains(&a) || a < 3)
                    || (self.torque() && start < 24);
                match self.table.get_mut(start..end) {
                    Some(slots) if !locked => {
                        slots.copy_from_slice(data);
                        status(0, &[])
                    }
                    Some(_) => status(7, &[]),
                    None => status(4, &[]),
                }
            }
            _ => status(2, &[]),
        })
    }
}

/// An XL-320 behind a pseudo-terminal.
pub struct EmulatedXl320 {
    path: String,
    model: Arc<Mutex<ServoModel>>,
    _thread: EmulatorThread,
}

impl EmulatedXl320 {
    /// ID 1, left in wheel mode with the torque off, the fork resting at `position`, moving at
    /// 400 units/s (the simulator's servo).
    pub fn spawn(position: u16) -> io::Result<Self> {
        let mut model = ServoModel {
            table: [0; TABLE_LEN],
            position: f64::from(position),
            speed_units_s: 400.0,
            obstruction: None,
            mute: false,
            payload_permille: 0,
        };
        model.set_u16(ADDR_MODEL_NUMBER, XL320_MODEL_NUMBER);
        model.table[usize::from(ADDR_ID)] = 1;
        model.table[usize::from(ADDR_CONTROL_MODE)] = 1;
        model.set_u16(ADDR_GOAL_POSITION, position);
        model.advance(0.0);
        let model = Arc::new(Mutex::new(model));
        let mut link = PtyLink::open(1 << 16)?;
        let path = link.path().to_string();
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (model, stop) = (model.clone(), stop.clone());
            EmulatorThread::spawn("emulated-xl320", stop.clone(), move || {
                let mut buf = Vec::new();
                let mut chunk = [0u8; 512];
                let mut last = Instant::now();
                while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                    let n = link.read(&mut chunk, Duration::from_millis(2)).unwrap_or(0);
                    buf.extend_from_slice(&chunk[..n]);
                    let now = Instant::now();
                    let mut m = lock(&model);
                    m.advance((now - last).as_secs_f64());
                    last = now;
                    for reply in take_packets(&mut buf)
                        .into_iter()
                        .filter_map(|(id, inst, params)| m.handle(id, inst, &params))
                    {
                        link.queue(&reply);
                    }
                    drop(m);
                    let _ = link.pump();
                }
            })?
        };
        Ok(Self {
            path,
            model,
            _thread: thread,
        })
    }

    /// The pty slave to open as the servo's port.
    pub fn port_path(&self) -> String {
        self.path.clone()
    }

    /// The servo's state (read or change it).
    pub fn model(&self) -> std::sync::MutexGuard<'_, ServoModel> {
        lock(&self.model)
    }
}

/// The complete CRC-valid instruction packets at the front of `buf` (id, instruction,
/// unstuffed parameters); bytes before a header and bad packets are dropped.
fn take_packets(buf: &mut Vec<u8>) -> Vec<(u8, u8, Vec<u8>)> {
    let mut packets = Vec::new();
    loop {
        let Some(start) = buf.windows(4).position(|w| w == [0xFF, 0xFF, 0xFD, 0x00]) else {
            // Keep a possible partial header.
            let keep = buf.len().min(3);
            buf.drain(..buf.len() - keep);
            return packets;
        };
        buf.drain(..start);
        if buf.len() < 7 {
            return packets;
        }
        let len = usize::from(u16::from_le_bytes([buf[5], buf[6]]));
        let total = 7 + len;
        if len < 3 {
            buf.drain(..4);
            continue;
        }
        if buf.len() < total {
            return packets;
        }
        let packet: Vec<u8> = buf.drain(..total).collect();
        let crc = u16::from_le_bytes([packet[total - 2], packet[total - 1]]);
        if crc16(&packet[..total - 2]) == crc {
            packets.push((packet[4], packet[7], unstuff(&packet[8..total - 2])));
        }
    }
}
