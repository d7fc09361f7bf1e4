//! The RPLidar driver state machine over any `Read + Write` port: requests and their
//! answers with time-outs, flushing, starting and stopping the scan, the no-data watchdog,
//! and the A1's DTR motor line behind [`MotorLine`].
//!
//! Kept apart from the codec and the assembler because this is the part that touches the
//! port and the clock; its tests run it against an in-memory fake lidar.

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::time::{Duration, Instant};

use super::assembler::*;
use super::codec::*;

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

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

/// Largest single-response payload the driver is willing to read (protects against garbage).
const MAX_SINGLE_PAYLOAD: u32 = 256;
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
    use crate::hardware::rplidar::assembler::tests::{
        model_revolutions, raw_node, realistic_nodes, stream,
    };
    use proptest::prelude::*;
    use std::f32::consts::PI as PI32;
    use std::sync::{Arc, Mutex};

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

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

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
