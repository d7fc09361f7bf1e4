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
//! One file per concern: `codec.rs` (bytes in, values out, no state), `assembler.rs` (nodes to
//! revolutions, no I/O) and `driver.rs` (the port and the clock); all are re-exported here, so
//! callers name everything as `rplidar::Item`.
//!
//! Nothing here panics on data coming from the device: every length is checked and every
//! buffer is bounded.

mod assembler;
mod codec;
mod driver;

pub use assembler::*;
pub use codec::*;
pub use driver::*;
