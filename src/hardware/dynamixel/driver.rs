//! The blocking XL-320 driver over any `Read + Write` port: per-transaction timeouts, flushing
//! of stale input, waiting for the addressed servo's status, and the link counters.
//!
//! Kept apart from the codec because this is the part that touches the port and the clock;
//! its tests run it against the in-memory servo of `emulator.rs`.

use std::io::{self, ErrorKind, Read, Write};
use std::time::{Duration, Instant};

use super::codec::*;

// ---------------------------------------------------------------------------------------------
// Timing
// ---------------------------------------------------------------------------------------------

/// Default per-transaction timeout (the SDK formula gives ~34 ms for short packets over USB).
pub const DEFAULT_TIMEOUT: Duration = Duration::from_millis(50);
/// Longest time spent discarding stale input before a transaction.
const FLUSH_BUDGET: Duration = Duration::from_millis(2);
/// Most stale bytes discarded before a transaction (a chattering line must not stall us).
const FLUSH_MAX_BYTES: usize = 4096;
/// Pause between polls when the port has no data.
const IDLE_POLL: Duration = Duration::from_micros(200);

// ---------------------------------------------------------------------------------------------
// Driver
// ---------------------------------------------------------------------------------------------

/// Errors of the XL-320 driver.
#[derive(Debug, thiserror::Error)]
pub enum Xl320Error {
    /// The byte stream failed.
    #[error("serial I/O error: {0}")]
    Io(#[from] io::Error),
    /// No status packet from the addressed servo within the transaction timeout.
    #[error("no status packet from servo {id} within {timeout:?}")]
    Timeout {
        /// Addressed servo.
        id: u8,
        /// The timeout that expired.
        timeout: Duration,
    },
    /// The servo answered with a non-zero error byte.
    #[error("servo {id} reported: {error}")]
    Servo {
        /// Answering servo.
        id: u8,
        /// Decoded error byte.
        error: StatusError,
    },
    /// The status packet carried the wrong number of parameter bytes.
    #[error("servo {id} returned {got} parameter bytes, expected {expected}")]
    UnexpectedLength {
        /// Answering servo.
        id: u8,
        /// Bytes expected.
        expected: usize,
        /// Bytes received.
        got: usize,
    },
    /// The id is not usable for this operation.
    #[error(
        "invalid servo id {id} (unicast ids are 0..=252; broadcast 254 only where no reply is needed)"
    )]
    InvalidId {
        /// Offending id.
        id: u8,
    },
    /// A value is out of its register's range; nothing was sent.
    #[error("{what} {value} out of range 0..={max}")]
    OutOfRange {
        /// Which value.
        what: &'static str,
        /// Offending value.
        value: u32,
        /// Largest allowed value.
        max: u32,
    },
    /// The operation needs a status packet that the configured status return level suppresses.
    #[error("status return level {level} suppresses the status packet this operation needs")]
    NoStatusReturn {
        /// Configured level.
        level: u8,
    },
    /// The encoded packet would exceed [`MAX_PACKET_LEN`]; nothing was sent.
    #[error("packet of {len} bytes exceeds the {max}-byte limit", max = MAX_PACKET_LEN)]
    PacketTooLong {
        /// Encoded size.
        len: usize,
    },
    /// A malformed request; nothing was sent.
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
}

/// Link counters of an [`Xl320`] driver.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Decoder counters (CRC errors, echoes, discarded bytes...).
    pub decoder: DecoderStats,
    /// Valid status packets from an id other than the addressed one (ignored).
    pub foreign_status: u64,
    /// Stale bytes discarded before transactions.
    pub flushed_bytes: u64,
    /// Transactions that timed out.
    pub timeouts: u64,
}

/// Blocking XL-320 driver over any byte stream.
///
/// The stream should return from `read` soon when no data is pending: `ErrorKind::TimedOut`,
/// `ErrorKind::WouldBlock` and `Ok(0)` are all treated as "no data yet". A serial port's own
/// read timeout should therefore be short (a few ms); the transaction timeout is enforced here
/// with [`Instant`] between reads.
///
/// Each transaction discards stale input (for at most ~2 ms / 4 KiB), resets the decoder, sends
/// the instruction and, when a status is expected, waits for a status packet from the addressed
/// id; echoes of our own instruction and statuses from other ids are ignored. Protocol 2.0 has
/// no sequence numbers, so a late answer to an earlier timed-out transaction that arrives after
/// the flush cannot be told apart; READ results are at least length-checked.
pub struct Xl320<P: Read + Write> {
    port: P,
    timeout: Duration,
    status_return_level: u8,
    alert_is_error: bool,
    decoder: PacketDecoder,
    foreign_status: u64,
    flushed_bytes: u64,
    timeouts: u64,
    /// The servo refused the 14-byte state read (Access Error): read the defined ranges.
    state_by_fields: bool,
}

impl<P: Read + Write> Xl320<P> {
    /// Driver with [`DEFAULT_TIMEOUT`] and status return level 2 (the servo default).
    pub fn new(port: P) -> Self {
        Self::with_timeout(port, DEFAULT_TIMEOUT)
    }

    /// Driver with a custom per-transaction timeout.
    pub fn with_timeout(port: P, timeout: Duration) -> Self {
        Self {
            port,
            timeout,
            status_return_level: 2,
            alert_is_error: true,
            decoder: PacketDecoder::new(),
            foreign_status: 0,
            flushed_bytes: 0,
            timeouts: 0,
            state_by_fields: false,
        }
    }

    /// Per-transaction timeout.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// Changes the per-transaction timeout.
    pub fn set_timeout(&mut self, timeout: Duration) {
        self.timeout = timeout;
    }

    /// The status return level the driver assumes (0, 1 or 2; default 2).
    pub fn status_return_level(&self) -> u8 {
        self.status_return_level
    }

    /// Tells the driver which Status Return Level (addr 17) the servos use. This does not write
    /// the register: 0 = only PING answered, 1 = PING and READ, 2 = everything.
    pub fn set_status_return_level(&mut self, level: u8) {
        self.status_return_level = level;
    }

    /// Whether a status whose only problem is the alert bit is an error (default true).
    ///
    /// With an alert but no result code the instruction *was* executed. [`Self::read_state`],
    /// [`Self::hardware_error_status`] and [`Self::reboot`] always tolerate the alert bit,
    /// since they are how an alert is diagnosed and cleared.
    pub fn set_alert_is_error(&mut self, alert_is_error: bool) {
        self.alert_is_error = alert_is_error;
    }

    /// Link counters.
    pub fn stats(&self) -> LinkStats {
        LinkStats {
            decoder: self.decoder.stats(),
            foreign_status: self.foreign_status,
            flushed_bytes: self.flushed_bytes,
            timeouts: self.timeouts,
        }
    }

    /// The underlying stream.
    pub fn port(&self) -> &P {
        &self.port
    }

    /// The underlying stream, mutably.
    pub fn port_mut(&mut self) -> &mut P {
        &mut self.port
    }

    /// Gives the stream back.
    pub fn into_inner(self) -> P {
        self.port
    }

    /// PING: returns (model number, firmware version). PING is answered at every status return
    /// level. Broadcast ping is refused (several servos would answer).
    pub fn ping(&mut self, id: u8) -> Result<(u16, u8), Xl320Error> {
        check_unicast(id)?;
        let status = self.transact(id, INST_PING, &[], true, !self.alert_is_error)?;
        match status.as_ref().map(|s| s.params.as_slice()) {
            Some(&[m0, m1, firmware]) => Ok((u16::from_le_bytes([m0, m1]), firmware)),
            other => Err(Xl320Error::UnexpectedLength {
                id,
                expected: 3,
                got: other.map_or(0, <[u8]>::len),
            }),
        }
    }

    /// READ `len` bytes from `addr`.
    pub fn read(&mut self, id: u8, addr: u16, len: u16) -> Result<Vec<u8>, Xl320Error> {
        self.read_inner(id, addr, len, !self.alert_is_error)
            .map(|(data, _)| data)
    }

    /// WRITE `data` at `addr`. Waits for the status when the status return level is 2 and the id
    /// is not broadcast.
    pub fn write(&mut self, id: u8, addr: u16, data: &[u8]) -> Result<(), Xl320Error> {
        if data.is_empty() {
            return Err(Xl320Error::InvalidArgument(
                "WRITE needs at least one data byte".into(),
            ));
        }
        self.command(
            id,
            INST_WRITE,
            &write_params(addr, data),
            !self.alert_is_error,
        )
    }

    /// Torque Enable (addr 24).
    pub fn set_torque(&mut self, id: u8, on: bool) -> Result<(), Xl320Error> {
        self.write(id, ADDR_TORQUE_ENABLE, &[u8::from(on)])
    }

    /// LED colour (addr 25): bit0 red, bit1 green, bit2 blue (0..=7).
    pub fn set_led(&mut self, id: u8, color: u8) -> Result<(), Xl320Error> {
        check_range("LED colour", color.into(), 7)?;
        self.write(id, ADDR_LED, &[color])
    }

    /// Goal Position (addr 30), 0..=1023; out-of-range values are refused before sending.
    pub fn set_goal_position(&mut self, id: u8, pos: u16) -> Result<(), Xl320Error> {
        check_range("goal position", pos.into(), MAX_POSITION.into())?;
        self.write(id, ADDR_GOAL_POSITION, &pos.to_le_bytes())
    }

    /// Goal position in degrees (0..=300), converted by [`deg_to_position`].
    pub fn set_goal_deg(&mut self, id: u8, deg: f64) -> Result<(), Xl320Error> {
        let pos = deg_to_position(deg).ok_or_else(|| {
            Xl320Error::InvalidArgument(format!("goal angle {deg} deg outside 0..=300 deg"))
        })?;
        self.set_goal_position(id, pos)
    }

    /// Moving Speed (addr 32): 0..=1023 in joint mode, 0..=2047 in wheel mode.
    pub fn set_moving_speed(&mut self, id: u8, speed: u16) -> Result<(), Xl320Error> {
        check_range("moving speed", speed.into(), 2047)?;
        self.write(id, ADDR_MOVING_SPEED, &speed.to_le_bytes())
    }

    /// Torque Limit (addr 35), 0..=1023.
    pub fn set_torque_limit(&mut self, id: u8, limit: u16) -> Result<(), Xl320Error> {
        check_range("torque limit", limit.into(), 1023)?;
        self.write(id, ADDR_TORQUE_LIMIT, &limit.to_le_bytes())
    }

    /// Present Position (addr 37).
    pub fn present_position(&mut self, id: u8) -> Result<u16, Xl320Error> {
        let data = self.read(id, ADDR_PRESENT_POSITION, 2)?;
        le_u16(&data, id)
    }

    /// Present Load (addr 41).
    pub fn present_load(&mut self, id: u8) -> Result<Load, Xl320Error> {
        let data = self.read(id, ADDR_PRESENT_LOAD, 2)?;
        le_u16(&data, id).map(Load::from_raw)
    }

    /// Hardware Error Status (addr 50); tolerates the alert bit.
    pub fn hardware_error_status(&mut self, id: u8) -> Result<u8, Xl320Error> {
        let (data, _) = self.read_inner(id, ADDR_HARDWARE_ERROR_STATUS, 1, true)?;
        data.first().copied().ok_or(Xl320Error::UnexpectedLength {
            id,
            expected: 1,
            got: 0,
        })
    }

    /// One READ of addresses 37..=50 (14 bytes). Tolerates the alert bit, reporting it in
    /// [`ServoState::alert`] next to `hardware_error`.
    pub fn read_state(&mut self, id: u8) -> Result<ServoState, Xl320Error> {
        if !self.state_by_fields {
            match self.read_inner(id, ADDR_PRESENT_POSITION, STATE_BLOCK_LEN, true) {
                Err(Xl320Error::Servo { error, .. })
                    if error.result == Some(ResultError::Access) =>
                {
                    // 37..50 spans the undefined 43, 44 and 48, which the Protocol 2.0
                    // manual allows a servo to refuse: read the defined ranges from now on.
                    self.state_by_fields = true;
                }
                other => return self.state_from(id, other),
            }
        }
        let mut block = vec![0u8; usize::from(STATE_BLOCK_LEN)];
        let mut alert = false;
        for (addr, len) in STATE_FIELD_RANGES {
            let (data, error) = self.read_inner(id, addr, len, true)?;
            alert |= error.alert;
            let at = usize::from(addr - ADDR_PRESENT_POSITION);
            match block.get_mut(at..at + usize::from(len)) {
                Some(slot) if data.len() == slot.len() => slot.copy_from_slice(&data),
                _ => {
                    return Err(Xl320Error::UnexpectedLength {
                        id,
                        expected: len.into(),
                        got: data.len(),
                    });
                }
            }
        }
        self.state_from(
            id,
            Ok((
                block,
                StatusError {
                    alert,
                    result: None,
                },
            )),
        )
    }

    /// Whether state reads go field range by field range (the servo refused the block read).
    pub fn reads_state_by_fields(&self) -> bool {
        self.state_by_fields
    }

    fn state_from(
        &self,
        id: u8,
        read: Result<(Vec<u8>, StatusError), Xl320Error>,
    ) -> Result<ServoState, Xl320Error> {
        let (data, error) = read?;
        let mut state = ServoState::from_block(&data).ok_or(Xl320Error::UnexpectedLength {
            id,
            expected: STATE_BLOCK_LEN.into(),
            got: data.len(),
        })?;
        state.alert = error.alert;
        Ok(state)
    }

    /// REBOOT (clears an alert shutdown); tolerates the alert bit.
    pub fn reboot(&mut self, id: u8) -> Result<(), Xl320Error> {
        self.command(id, INST_REBOOT, &[], true)
    }

    /// SYNC_WRITE to several servos at once (broadcast, no status).
    pub fn sync_write(&mut self, addr: u16, entries: &[(u8, &[u8])]) -> Result<(), Xl320Error> {
        let params = sync_write_params(addr, entries)?;
        self.transact(BROADCAST_ID, INST_SYNC_WRITE, &params, false, true)
            .map(|_| ())
    }

    fn read_inner(
        &mut self,
        id: u8,
        addr: u16,
        len: u16,
        allow_alert: bool,
    ) -> Result<(Vec<u8>, StatusError), Xl320Error> {
        check_unicast(id)?;
        if self.status_return_level == 0 {
            return Err(Xl320Error::NoStatusReturn {
                level: self.status_return_level,
            });
        }
        let status = self
            .transact(id, INST_READ, &read_params(addr, len), true, allow_alert)?
            .ok_or(Xl320Error::Timeout {
                id,
                timeout: self.timeout,
            })?;
        if status.params.len() != usize::from(len) {
            return Err(Xl320Error::UnexpectedLength {
                id,
                expected: len.into(),
                got: status.params.len(),
            });
        }
        Ok((status.params, status.error))
    }

    /// An instruction whose status (if any) carries no data.
    fn command(
        &mut self,
        id: u8,
        instruction: u8,
        params: &[u8],
        allow_alert: bool,
    ) -> Result<(), Xl320Error> {
        if id != BROADCAST_ID {
            check_unicast(id)?;
        }
        let wait = id != BROADCAST_ID && self.status_return_level >= 2;
        self.transact(id, instruction, params, wait, allow_alert)
            .map(|_| ())
    }

    fn transact(
        &mut self,
        id: u8,
        instruction: u8,
        params: &[u8],
        wait: bool,
        allow_alert: bool,
    ) -> Result<Option<StatusPacket>, Xl320Error> {
        let packet = encode_instruction(id, instruction, params);
        if packet.len() > MAX_PACKET_LEN {
            return Err(Xl320Error::PacketTooLong { len: packet.len() });
        }
        self.clear_input()?;
        self.decoder.reset();
        let deadline = Instant::now() + self.timeout;
        self.send(id, &packet, deadline)?;
        if !wait {
            return Ok(None);
        }
        let status = self.await_status(id, deadline)?;
        let error = status.error;
        if error.result.is_some() || (error.alert && !allow_alert) {
            return Err(Xl320Error::Servo { id, error });
        }
        Ok(Some(status))
    }

    fn timed_out(&mut self, id: u8) -> Xl320Error {
        self.timeouts += 1;
        Xl320Error::Timeout {
            id,
            timeout: self.timeout,
        }
    }

    /// Reads and discards whatever is pending, without waiting for more.
    fn clear_input(&mut self) -> Result<(), Xl320Error> {
        let start = Instant::now();
        let mut buf = [0u8; 256];
        let mut discarded = 0usize;
        while discarded < FLUSH_MAX_BYTES && start.elapsed() < FLUSH_BUDGET {
            match self.port.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => discarded += n.min(buf.len()),
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(e.into()),
            }
        }
        self.flushed_bytes += discarded as u64;
        Ok(())
    }

    fn send(&mut self, id: u8, packet: &[u8], deadline: Instant) -> Result<(), Xl320Error> {
        let mut rest = packet;
        while !rest.is_empty() {
            match self.port.write(rest) {
                Ok(0) => return Err(io::Error::from(ErrorKind::WriteZero).into()),
                Ok(n) => rest = rest.get(n..).unwrap_or_default(),
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    if Instant::now() >= deadline {
                        return Err(self.timed_out(id));
                    }
                    std::thread::sleep(IDLE_POLL);
                }
                Err(e) => return Err(e.into()),
            }
        }
        self.port.flush()?;
        Ok(())
    }

    fn await_status(&mut self, id: u8, deadline: Instant) -> Result<StatusPacket, Xl320Error> {
        let mut buf = [0u8; 256];
        loop {
            let n = match self.port.read(&mut buf) {
                Ok(n) => n.min(buf.len()),
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => 0,
                Err(e) if e.kind() == ErrorKind::Interrupted => 0,
                Err(e) => return Err(e.into()),
            };
            if n > 0 {
                for status in self.decoder.push(buf.get(..n).unwrap_or_default()) {
                    if status.id == id {
                        return Ok(status);
                    }
                    self.foreign_status += 1;
                }
            }
            if Instant::now() >= deadline {
                return Err(self.timed_out(id));
            }
            if n == 0 {
                std::thread::sleep(IDLE_POLL);
            }
        }
    }
}

fn check_unicast(id: u8) -> Result<(), Xl320Error> {
    if id > MAX_ID {
        Err(Xl320Error::InvalidId { id })
    } else {
        Ok(())
    }
}

fn check_range(what: &'static str, value: u32, max: u32) -> Result<(), Xl320Error> {
    if value > max {
        Err(Xl320Error::OutOfRange { what, value, max })
    } else {
        Ok(())
    }
}

fn le_u16(data: &[u8], id: u8) -> Result<u16, Xl320Error> {
    match data {
        &[lo, hi] => Ok(u16::from_le_bytes([lo, hi])),
        _ => Err(Xl320Error::UnexpectedLength {
            id,
            expected: 2,
            got: data.len(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::dynamixel::codec::tests::hex;
    use crate::hardware::dynamixel::emulator::EmulatedXl320;

    // -----------------------------------------------------------------------------------------
    // Helpers
    // -----------------------------------------------------------------------------------------

    fn driver(emu: EmulatedXl320) -> Xl320<EmulatedXl320> {
        Xl320::new(emu)
    }

    /// Takes the bytes the host sent so far.
    fn sent(drv: &mut Xl320<EmulatedXl320>) -> Vec<u8> {
        std::mem::take(&mut drv.port_mut().received)
    }

    // -----------------------------------------------------------------------------------------
    // Driver against the emulator
    // -----------------------------------------------------------------------------------------

    #[test]
    fn driver_ping_sends_spec_bytes() {
        let mut drv = driver(EmulatedXl320::new(1));
        assert_eq!(drv.ping(1).unwrap(), (350, 29));
        assert_eq!(sent(&mut drv), hex("FF FF FD 00 01 03 00 01 19 4E"));
    }

    #[test]
    fn driver_goal_position_and_present_position() {
        let mut emu = EmulatedXl320::new(1);
        emu.set_u8(ADDR_CONTROL_MODE, JOINT_MODE);
        let mut drv = driver(emu);
        drv.set_torque(1, true).unwrap();
        assert_eq!(
            sent(&mut drv),
            hex("FF FF FD 00 01 06 00 03 18 00 01 38 E2")
        );
        drv.set_goal_position(1, 512).unwrap();
        assert_eq!(
            sent(&mut drv),
            hex("FF FF FD 00 01 07 00 03 1E 00 00 02 53 C5")
        );
        assert_eq!(drv.present_position(1).unwrap(), 512);
        assert_eq!(
            sent(&mut drv),
            hex("FF FF FD 00 01 07 00 02 25 00 02 00 2D 95")
        );
        drv.set_goal_position(1, 700).unwrap();
        assert_eq!(drv.present_position(1).unwrap(), 700);
        drv.set_goal_deg(1, 300.0).unwrap();
        assert_eq!(drv.port().get_u16(ADDR_GOAL_POSITION), 1023);
        drv.set_led(1, 2).unwrap();
        drv.set_moving_speed(1, 200).unwrap();
        drv.set_torque_limit(1, 800).unwrap();
        let emu = drv.port();
        assert_eq!(emu.get_u8(ADDR_LED), 2);
        assert_eq!(emu.get_u16(ADDR_MOVING_SPEED), 200);
        assert_eq!(emu.get_u16(ADDR_TORQUE_LIMIT), 800);
    }

    #[test]
    fn driver_range_checks_send_nothing() {
        let mut drv = driver(EmulatedXl320::new(1));
        let err = drv.set_goal_position(1, 1024).unwrap_err();
        assert!(matches!(
            err,
            Xl320Error::OutOfRange {
                value: 1024,
                max: 1023,
                ..
            }
        ));
        assert!(err.to_string().contains("goal position 1024"));
        assert!(drv.set_goal_deg(1, 301.0).is_err());
        assert!(drv.set_led(1, 8).is_err());
        assert!(drv.set_torque_limit(1, 1024).is_err());
        assert!(drv.set_moving_speed(1, 2048).is_err());
        assert!(matches!(
            drv.ping(BROADCAST_ID),
            Err(Xl320Error::InvalidId { id: 0xFE })
        ));
        assert!(matches!(
            drv.read(253, 0, 1),
            Err(Xl320Error::InvalidId { id: 253 })
        ));
        assert!(matches!(
            drv.write(1, 0, &[]),
            Err(Xl320Error::InvalidArgument(_))
        ));
        assert!(matches!(
            drv.write(1, 0, &[0; 2000]),
            Err(Xl320Error::PacketTooLong { .. })
        ));
        assert!(sent(&mut drv).is_empty());
    }

    #[test]
    fn read_state_falls_back_to_defined_ranges_when_the_block_read_is_refused() {
        let mut emu = EmulatedXl320::new(3);
        emu.set_u16(ADDR_PRESENT_POSITION, 300);
        emu.set_u16(ADDR_PRESENT_LOAD, 1024 + 200);
        emu.set_u8(ADDR_PRESENT_VOLTAGE, 73);
        emu.set_u8(ADDR_MOVING, 1);
        emu.set_u8(ADDR_HARDWARE_ERROR_STATUS, 4);
        let mut drv = driver(emu);
        let s = drv.read_state(3).unwrap();
        let mut want = encode_instruction(3, INST_READ, &read_params(37, 14));
        for (addr, len) in STATE_FIELD_RANGES {
            want.extend(encode_instruction(3, INST_READ, &read_params(addr, len)));
        }
        assert_eq!(sent(&mut drv), want);
        assert!(drv.reads_state_by_fields());
        assert_eq!(s.position, 300);
        assert_eq!(s.load.magnitude_permille, 200);
        assert_eq!(s.voltage_decivolts, 73);
        assert!(s.moving);
        assert_eq!(s.hardware_error, 4);
        // From then on: the ranges only.
        drv.read_state(3).unwrap();
        let mut want = Vec::new();
        for (addr, len) in STATE_FIELD_RANGES {
            want.extend(encode_instruction(3, INST_READ, &read_params(addr, len)));
        }
        assert_eq!(sent(&mut drv), want);
    }

    #[test]
    fn driver_read_state_single_read() {
        let mut emu = EmulatedXl320::new(3);
        // A servo that returns the undefined 43, 44 and 48 as filler.
        emu.refuse_undefined_reads = false;
        emu.set_u16(ADDR_PRESENT_POSITION, 300);
        emu.set_u16(ADDR_PRESENT_SPEED, 1024 + 50);
        emu.set_u16(ADDR_PRESENT_LOAD, 1024 + 200);
        emu.set_u8(ADDR_PRESENT_VOLTAGE, 73);
        emu.set_u8(ADDR_PRESENT_TEMPERATURE, 41);
        emu.set_u8(ADDR_MOVING, 1);
        let mut drv = driver(emu);
        let s = drv.read_state(3).unwrap();
        assert_eq!(
            sent(&mut drv),
            encode_instruction(3, INST_READ, &read_params(37, 14))
        );
        assert_eq!(s.position, 300);
        assert_eq!(
            s.speed,
            Speed {
                magnitude: 50,
                clockwise: true
            }
        );
        assert_eq!(
            s.load,
            Load {
                magnitude_permille: 200,
                clockwise: true
            }
        );
        assert_eq!((s.voltage_decivolts, s.temperature_c), (73, 41));
        assert!(s.moving && !s.registered_instruction && !s.alert);
        assert_eq!(s.hardware_error, 0);
        assert_eq!(
            drv.present_load(3).unwrap(),
            Load {
                magnitude_permille: 200,
                clockwise: true
            }
        );
    }

    #[test]
    fn driver_eeprom_write_with_torque_on_is_access_error() {
        let mut drv = driver(EmulatedXl320::new(1));
        drv.write(1, ADDR_CCW_ANGLE_LIMIT, &900u16.to_le_bytes())
            .unwrap();
        drv.set_torque(1, true).unwrap();
        let err = drv
            .write(1, ADDR_CCW_ANGLE_LIMIT, &800u16.to_le_bytes())
            .unwrap_err();
        match err {
            Xl320Error::Servo { id: 1, error } => {
                assert_eq!(error.result, Some(ResultError::Access));
                assert!(!error.alert);
            }
            other => panic!("expected an access error, got {other:?}"),
        }
        assert_eq!(drv.port().get_u16(ADDR_CCW_ANGLE_LIMIT), 900);
        drv.set_torque(1, false).unwrap();
        drv.write(1, ADDR_CCW_ANGLE_LIMIT, &800u16.to_le_bytes())
            .unwrap();
        assert_eq!(drv.port().get_u16(ADDR_CCW_ANGLE_LIMIT), 800);
        // read-only register and out-of-table read
        assert!(matches!(
            drv.write(1, ADDR_PRESENT_POSITION, &[0, 0]),
            Err(Xl320Error::Servo {
                error: StatusError {
                    result: Some(ResultError::Access),
                    ..
                },
                ..
            })
        ));
        assert!(matches!(
            drv.read(1, 60, 10),
            Err(Xl320Error::Servo {
                error: StatusError {
                    result: Some(ResultError::DataRange),
                    ..
                },
                ..
            })
        ));
    }

    #[test]
    fn driver_alert_handling() {
        let mut emu = EmulatedXl320::new(1);
        emu.set_u8(ADDR_HARDWARE_ERROR_STATUS, HW_ERROR_OVERLOAD);
        let mut drv = driver(emu);
        // Strict by default: the alert bit fails ordinary operations...
        assert!(matches!(
            drv.present_position(1),
            Err(Xl320Error::Servo {
                id: 1,
                error: StatusError {
                    alert: true,
                    result: None
                }
            })
        ));
        // ...but diagnosis works.
        let s = drv.read_state(1).unwrap();
        assert!(s.alert);
        assert_eq!(s.hardware_error, HW_ERROR_OVERLOAD);
        assert_eq!(drv.hardware_error_status(1).unwrap(), HW_ERROR_OVERLOAD);
        drv.set_alert_is_error(false);
        assert_eq!(drv.present_position(1).unwrap(), 512);
        drv.set_alert_is_error(true);
        drv.reboot(1).unwrap();
        assert_eq!(drv.present_position(1).unwrap(), 512);
    }

    #[test]
    fn driver_timeout_when_servo_silent() {
        let mut emu = EmulatedXl320::new(1);
        emu.mute = true;
        emu.empty_read = ErrorKind::TimedOut;
        let mut drv = Xl320::with_timeout(emu, Duration::from_millis(5));
        let start = Instant::now();
        let err = drv.ping(1).unwrap_err();
        let waited = start.elapsed();
        assert!(matches!(err, Xl320Error::Timeout { id: 1, .. }), "{err:?}");
        assert!(waited >= Duration::from_millis(5) && waited < Duration::from_secs(2));
        // Wrong id: nobody answers.
        drv.port_mut().mute = false;
        assert!(matches!(
            drv.ping(9),
            Err(Xl320Error::Timeout { id: 9, .. })
        ));
        assert_eq!(drv.stats().timeouts, 2);
        assert_eq!(err.to_string(), "no status packet from servo 1 within 5ms");
    }

    #[test]
    fn driver_ignores_echo_foreign_ids_noise_and_stale_input() {
        let mut emu = EmulatedXl320::new(1);
        emu.echo = true;
        emu.max_read_chunk = 3;
        // stale answer from an earlier transaction, pending before we start
        emu.inject(&encode_status(1, StatusError::NONE, &[0xEE, 0xEE, 0xEE]));
        // before the real reply: foreign status, noise, a corrupted copy of a status
        let mut corrupted = encode_status(1, StatusError::NONE, &[0x01, 0x00, 0x07]);
        corrupted[10] ^= 0x01;
        let mut preface = encode_status(7, StatusError::NONE, &[0x5E, 0x01, 0x1D]);
        preface.extend_from_slice(&hex("00 FF FF 13 FD"));
        preface.extend_from_slice(&corrupted);
        emu.before_next_reply(&preface);
        let mut drv = driver(emu);
        assert_eq!(drv.ping(1).unwrap(), (350, 29));
        let stats = drv.stats();
        assert_eq!(stats.foreign_status, 1);
        assert_eq!(stats.flushed_bytes, 14);
        assert_eq!(stats.decoder.ignored_instructions, 1);
        assert_eq!(stats.decoder.crc_errors, 1);
        assert_eq!(drv.port().pending(), 0);
    }

    #[test]
    fn driver_status_return_levels_and_broadcast() {
        let mut emu = EmulatedXl320::new(1);
        emu.set_u8(ADDR_STATUS_RETURN_LEVEL, 1);
        let mut drv = driver(emu);
        drv.set_status_return_level(1);
        assert_eq!(drv.status_return_level(), 1);
        drv.set_torque(1, true).unwrap(); // no status awaited
        assert_eq!(drv.port().get_u8(ADDR_TORQUE_ENABLE), 1);
        assert_eq!(drv.present_position(1).unwrap(), 512);
        drv.set_status_return_level(0);
        assert!(matches!(
            drv.read(1, 0, 2),
            Err(Xl320Error::NoStatusReturn { level: 0 })
        ));
        assert_eq!(drv.ping(1).unwrap().0, 350);
        drv.set_status_return_level(2);
        drv.write(BROADCAST_ID, ADDR_LED, &[5]).unwrap();
        assert_eq!(drv.port().get_u8(ADDR_LED), 5);
        assert_eq!(drv.port().pending(), 0);
        assert_eq!(drv.stats().timeouts, 0);
    }

    #[test]
    fn driver_sync_write_sends_spec_bytes() {
        let mut emu = EmulatedXl320::new(1);
        emu.set_u8(ADDR_CONTROL_MODE, JOINT_MODE);
        emu.set_u8(ADDR_TORQUE_ENABLE, 1);
        emu.set_u16(ADDR_PRESENT_POSITION, 100);
        let mut drv = driver(emu);
        drv.sync_write(
            ADDR_GOAL_POSITION,
            &[(1, &512u16.to_le_bytes()), (2, &0x1FFu16.to_le_bytes())],
        )
        .unwrap();
        assert_eq!(
            sent(&mut drv),
            hex("FF FF FD 00 FE 0D 00 83 1E 00 02 00 01 00 02 02 FF 01 05 AD")
        );
        assert_eq!(drv.port().get_u16(ADDR_PRESENT_POSITION), 512);
        assert!(drv.sync_write(30, &[]).is_err());
        assert!(drv.sync_write(30, &[(1, &[1, 2]), (2, &[1])]).is_err());
        assert_eq!(drv.port().instructions_handled, 1);
    }

    #[test]
    fn driver_stuffed_write_and_read_round_trip() {
        // Punch (51..52) and the gap at 53 accept arbitrary bytes in the emulator.
        let mut emu = EmulatedXl320::new(1);
        emu.refuse_undefined_reads = false;
        let mut drv = driver(emu);
        drv.write(1, ADDR_PUNCH, &[0xFF, 0xFF, 0xFD]).unwrap();
        let wire = sent(&mut drv);
        assert_eq!(
            wire,
            encode_instruction(1, INST_WRITE, &hex("33 00 FF FF FD"))
        );
        assert!(wire.windows(4).any(|w| w == [0xFF, 0xFF, 0xFD, 0xFD]));
        assert_eq!(drv.read(1, ADDR_PUNCH, 3).unwrap(), vec![0xFF, 0xFF, 0xFD]);
        assert_eq!(drv.into_inner().get_u16(ADDR_PUNCH), 0xFFFF);
    }

    #[test]
    fn driver_unknown_instruction_reports_instruction_error() {
        let mut drv = driver(EmulatedXl320::new(1));
        let err = drv.command(1, INST_ACTION, &[], false).unwrap_err();
        assert!(matches!(
            err,
            Xl320Error::Servo {
                error: StatusError {
                    result: Some(ResultError::Instruction),
                    ..
                },
                ..
            }
        ));
        assert!(drv.timeout() == DEFAULT_TIMEOUT);
        drv.set_timeout(Duration::from_millis(10));
        assert_eq!(drv.timeout(), Duration::from_millis(10));
    }
}
