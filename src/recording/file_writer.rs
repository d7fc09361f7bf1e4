//! The recording's file writes, on a thread of their own. The MCAP writer hands over whole
//! chunks (it buffers each in memory: see [`crate::recording::Recorder::open`]); this writer
//! passes them in blocks to a thread that writes them to the file. The control loop then only
//! copies bytes: the system calls, and a slow disk (an SD card stalls for hundreds of
//! milliseconds now and then), are the I/O thread's. A bounded queue keeps memory bounded: when
//! the disk falls that far behind, the loop waits for it rather than drop data.

use std::fs::File;
use std::io::{self, Write};
use std::sync::mpsc::{SyncSender, sync_channel};
use std::thread::JoinHandle;

/// Bytes gathered before a block goes to the I/O thread.
const BLOCK_BYTES: usize = 256 * 1024;
/// Blocks queued before the writer waits for the disk (16 MiB: seconds of recording).
const QUEUED_BLOCKS: usize = 64;

/// A `Write` into a file through a background thread. Call [`Self::finish`] to write the
/// rest and learn whether every write succeeded.
pub struct BackgroundFileWriter {
    block: Vec<u8>,
    queue: Option<SyncSender<Vec<u8>>>,
    thread: Option<JoinHandle<io::Result<()>>>,
}

impl BackgroundFileWriter {
    /// Start the I/O thread writing to `file`.
    pub fn new(file: File) -> io::Result<Self> {
        let (queue, blocks) = sync_channel::<Vec<u8>>(QUEUED_BLOCKS);
        let thread = std::thread::Builder::new()
            .name("recording-io".into())
            .spawn(move || {
                let mut file = file;
                for block in blocks {
                    // On an error the thread ends; the next send fails and `finish` reports it.
                    file.write_all(&block)?;
                }
                file.flush()
            })?;
        Ok(Self {
            block: Vec::with_capacity(BLOCK_BYTES),
            queue: Some(queue),
            thread: Some(thread),
        })
    }

    /// Queue the gathered bytes.
    fn send_block(&mut self) -> io::Result<()> {
        if self.block.is_empty() {
            return Ok(());
        }
        let block = std::mem::replace(&mut self.block, Vec::with_capacity(BLOCK_BYTES));
        let sent = self.queue.as_ref().map(|queue| queue.send(block));
        match sent {
            Some(Ok(())) => Ok(()),
            // The thread ended early: a write failed. Say why.
            _ => Err(self
                .join()
                .err()
                .unwrap_or_else(|| io::Error::other("the recording's I/O thread stopped"))),
        }
    }

    /// Wait for the thread; its result.
    fn join(&mut self) -> io::Result<()> {
        self.queue = None;
        match self.thread.take() {
            Some(thread) => thread
                .join()
                .unwrap_or_else(|_| Err(io::Error::other("the recording's I/O thread panicked"))),
            None => Ok(()),
        }
    }

    /// Write what is left, wait until the file has every byte (handed to the OS; not synced to
    /// the disk), and report the first error of any write.
    pub fn finish(&mut self) -> io::Result<()> {
        self.send_block()?;
        self.join()
    }
}

impl Write for BackgroundFileWriter {
    fn write(&mut self, bytes: &[u8]) -> io::Result<usize> {
        self.block.extend_from_slice(bytes);
        if self.block.len() >= BLOCK_BYTES {
            self.send_block()?;
        }
        Ok(bytes.len())
    }

    /// Hands the gathered bytes to the I/O thread (it does not wait for the disk).
    fn flush(&mut self) -> io::Result<()> {
        self.send_block()
    }
}

impl Drop for BackgroundFileWriter {
    fn drop(&mut self) {
        // Not finished (an early return): still write what there is.
        let _ = self.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_byte_arrives_in_order() {
        let dir = std::env::temp_dir().join(format!("botlab-file-writer-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("bytes");
        let mut writer = BackgroundFileWriter::new(File::create(&path).expect("create"))
            .expect("the thread starts");
        // Writes of every size, some larger than a block, the total not a multiple of one.
        let mut expected = Vec::new();
        for n in 0..3000usize {
            let len = (n * 37) % 1500 + if n % 500 == 7 { 300_000 } else { 0 };
            let piece: Vec<u8> = (0..len).map(|i| (i ^ n) as u8).collect();
            writer.write_all(&piece).expect("write");
            expected.extend_from_slice(&piece);
        }
        writer.finish().expect("finish");
        assert!(expected.len() > 3 * BLOCK_BYTES);
        assert_eq!(std::fs::read(&path).expect("read back"), expected);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_failing_disk_is_an_error_not_a_hang() {
        // /dev/full fails every write with "no space left on device".
        let Ok(full) = std::fs::OpenOptions::new().write(true).open("/dev/full") else {
            return;
        };
        let mut writer = BackgroundFileWriter::new(full).expect("the thread starts");
        let block = vec![7u8; BLOCK_BYTES];
        // The first block's failure surfaces on a later write or at the end, never as a hang
        // (the queue is bounded, the thread has ended).
        let mut first_error = None;
        for _ in 0..(QUEUED_BLOCKS + 4) {
            if let Err(e) = writer.write_all(&block) {
                first_error = Some(e);
                break;
            }
        }
        let error = first_error
            .or(writer.finish().err())
            .expect("the failure is reported");
        assert_eq!(error.kind(), io::ErrorKind::StorageFull, "{error}");
    }
}
