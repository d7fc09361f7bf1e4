//! The control board's console port (CDC 0): printf text, never protocol. Read only to find
//! the boot banner (`* MBot Classic Firmware v1.2.0 *`), and drained all the while: a console
//! left unread makes the current firmware skip frames (spec section 9).

use super::link_thread::{LinkThread, lock};
use super::port::{is_no_data, open_serial};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

/// A thread draining the console and keeping the first banner line it sees.
pub struct BannerReader {
    banner: Arc<Mutex<Option<String>>>,
    _thread: LinkThread,
}

/// The banner in a console line, if it is one.
pub fn banner_in(line: &str) -> Option<&str> {
    let text = line.trim().trim_matches('*').trim();
    (text.starts_with("MBot") && text.contains("Firmware")).then_some(text)
}

impl BannerReader {
    /// Open `path` and start draining it.
    pub fn open(path: &str) -> std::io::Result<Self> {
        let mut port = open_serial(path, 115_200)?;
        // The current firmware writes its CDC ports only while DTR is held.
        let _ = port.set_dtr(true);
        let banner = Arc::new(Mutex::new(None));
        let found = banner.clone();
        let thread = LinkThread::spawn("mbot-console", move |stop| {
            let mut line = Vec::new();
            let mut buf = [0u8; 256];
            while !stop.load(Ordering::SeqCst) {
                match port.read(&mut buf) {
                    Ok(0) => break,
                    Ok(n) => {
                        for &b in buf.get(..n).unwrap_or_default() {
                            if b == b'\n' || b == b'\r' || line.len() >= 256 {
                                let text = String::from_utf8_lossy(&line);
                                if let Some(b) = banner_in(&text) {
                                    lock(&found).get_or_insert_with(|| b.to_string());
                                }
                                line.clear();
                            } else {
                                line.push(b);
                            }
                        }
                    }
                    Err(e) if is_no_data(&e) => {}
                    Err(_) => break,
                }
            }
        })?;
        Ok(Self {
            banner,
            _thread: thread,
        })
    }

    /// The banner, once it was printed (only at boot: reset the board to see it).
    pub fn banner(&self) -> Option<String> {
        lock(&self.banner).clone()
    }
}

#[cfg(test)]
mod tests {
    use super::banner_in;

    #[test]
    fn finds_the_banner_line() {
        assert_eq!(
            banner_in("* MBot Classic Firmware v1.2.0 *\r"),
            Some("MBot Classic Firmware v1.2.0")
        );
        assert_eq!(banner_in("\x1b[2J| enc | 12 |"), None);
    }
}
