//! Opening serial ports. Drivers take any `Read + Write`; this is where a real port comes from.

use std::io::{Read, Write};
use std::time::Duration;

/// A byte stream a driver can own on its own thread.
pub trait SerialStream: Read + Write + Send {
    /// Set the DTR modem line. A pseudo-terminal has none: an error there means "no
    /// motor-control line", not a fatal fault.
    fn set_dtr(&mut self, level: bool) -> Result<(), String>;

    /// A second handle on the same port (for a modem line owned by another party), if the
    /// port can give one.
    fn try_clone_stream(&self) -> Option<Box<dyn SerialStream>>;
}

impl SerialStream for serialport::TTYPort {
    fn set_dtr(&mut self, level: bool) -> Result<(), String> {
        serialport::SerialPort::write_data_terminal_ready(self, level).map_err(|e| e.to_string())
    }

    fn try_clone_stream(&self) -> Option<Box<dyn SerialStream>> {
        self.try_clone_native()
            .ok()
            .map(|p| Box::new(p) as Box<dyn SerialStream>)
    }
}

/// Open `path` raw 8N1 at `baud` with a short read timeout, so reader threads poll.
pub fn open_serial(path: &str, baud: u32) -> std::io::Result<Box<dyn SerialStream>> {
    let mut port = serialport::new(path, baud)
        .timeout(Duration::from_millis(10))
        .open_native()
        .map_err(|e| std::io::Error::other(format!("{path}: {e}")))?;
    // Another process sharing the port would interleave frames.
    let _ = port.set_exclusive(true);
    Ok(Box::new(port))
}

/// Makes a fresh connection each time it is called (the first time and after a loss).
pub type PortOpener = Box<dyn FnMut() -> std::io::Result<Box<dyn SerialStream>> + Send>;

/// An opener for a named serial port.
pub fn serial_opener(path: String, baud: u32) -> PortOpener {
    Box::new(move || open_serial(&path, baud))
}

/// Is this read error just "no data yet"?
pub fn is_no_data(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::TimedOut
            | std::io::ErrorKind::WouldBlock
            | std::io::ErrorKind::Interrupted
    )
}

/// An in-memory device behind a shared lock, as a [`SerialStream`] for link tests: the test
/// keeps a clone to feed and inspect the device while the link thread owns the other.
#[cfg(test)]
pub(crate) struct MemoryPort<T>(pub std::sync::Arc<std::sync::Mutex<T>>);

#[cfg(test)]
impl<T> Clone for MemoryPort<T> {
    fn clone(&self) -> Self {
        Self(self.0.clone())
    }
}

#[cfg(test)]
impl<T> MemoryPort<T> {
    /// A port on `device`.
    pub fn new(device: T) -> Self {
        Self(std::sync::Arc::new(std::sync::Mutex::new(device)))
    }

    /// Lock the device.
    pub fn device(&self) -> std::sync::MutexGuard<'_, T> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

#[cfg(test)]
impl<T: Read> Read for MemoryPort<T> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let result = self.device().read(buf);
        if matches!(&result, Err(e) if is_no_data(e)) {
            // Like a real port's read timeout: don't let the link spin.
            std::thread::sleep(Duration::from_millis(1));
        }
        result
    }
}

#[cfg(test)]
impl<T: Write> Write for MemoryPort<T> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.device().write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.device().flush()
    }
}

#[cfg(test)]
impl<T: Read + Write + Send + 'static> SerialStream for MemoryPort<T> {
    fn set_dtr(&mut self, _level: bool) -> Result<(), String> {
        Err("no modem lines".into())
    }
    fn try_clone_stream(&self) -> Option<Box<dyn SerialStream>> {
        Some(Box::new(self.clone()))
    }
}
