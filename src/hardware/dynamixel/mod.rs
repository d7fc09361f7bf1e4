//! ROBOTIS Dynamixel Protocol 2.0 and an XL-320 driver (the MBot forklift gripper servo).
//!
//! Everything here follows `shared/specs/dynamixel-xl320.md`:
//!
//! * [`crc16`]: CRC-16/BUYPASS (poly 0x8005, init 0, no reflection, no final XOR), table built at
//!   compile time by a `const fn`.
//! * [`stuff`] / [`unstuff`]: byte stuffing (`FF FF FD` -> `FF FF FD FD`) of the
//!   instruction + parameter region.
//! * [`encode_instruction`] / [`encode_status`]: packet encoders (length counts stuffed bytes, CRC
//!   over the stuffed packet, CRC sent low byte first).
//! * [`PacketDecoder`]: streaming, resynchronising status packet decoder with bounded memory.
//! * [`Xl320`]: a blocking driver over any `Read + Write` byte stream with a per-transaction
//!   timeout.
//!
//! The wire codec (`codec.rs`, plain functions on bytes) and the driver over the port
//! (`driver.rs`) are separate files; both are re-exported here, so callers name everything as
//! `dynamixel::Item`.
//!
//! Nothing in this module panics on device data: every access to received bytes is bounds
//! checked.

mod codec;
mod driver;
#[cfg(test)]
pub(crate) mod emulator;

pub use codec::*;
pub use driver::*;

/// The emulated servo, at the path other modules' tests import it from
/// (`dynamixel::tests::EmulatedXl320`).
#[cfg(test)]
pub(crate) use emulator as tests;
