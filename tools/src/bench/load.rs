//! What the bench holds or runs beside its measurements: `/dev/cpu_dma_latency` held at 0 µs
//! (the `dma-latency` strategy), and the bounded CPU load on the other core (`--load cpu`).

use std::time::{Duration, Instant};

use runtime::placement::{self, Priority, RolePlacement};

use super::report::DmaLatencyGrant;

/// `/dev/cpu_dma_latency` held at 0 µs for as long as this lives: the kernel keeps every idle
/// CPU out of deep states while the file is open (measured here: a cross-core hop falls to about
/// 6 µs). `granted` says what was read back, or why it was refused.
pub(super) struct DmaLatencyHold {
    _file: Option<std::fs::File>,
    pub(super) granted: DmaLatencyGrant,
}

impl DmaLatencyHold {
    pub(super) fn hold() -> DmaLatencyHold {
        use std::io::{Read, Seek, Write};
        let path = "/dev/cpu_dma_latency";
        let refused = |reason: String| DmaLatencyHold {
            _file: None,
            granted: DmaLatencyGrant { requested_us: 0, read_back_us: None, read_back: None, refused: Some(reason) },
        };
        let mut file = match std::fs::OpenOptions::new().read(true).write(true).open(path) {
            Ok(file) => file,
            Err(e) => return refused(format!("open {path}: {e}")),
        };
        if let Err(e) = file.write_all(&0i32.to_ne_bytes()) {
            return refused(format!("write 0 to {path}: {e}"));
        }
        let mut value = [0u8; 4];
        let read_back = file.rewind().and_then(|_| file.read_exact(&mut value)).map(|_| i32::from_ne_bytes(value));
        let granted = match read_back {
            Ok(us) => DmaLatencyGrant { requested_us: 0, read_back_us: Some(us), read_back: None, refused: None },
            Err(e) => DmaLatencyGrant { requested_us: 0, read_back_us: None, read_back: Some(format!("unreadable: {e}")), refused: None },
        };
        DmaLatencyHold { _file: Some(file), granted }
    }
}

/// A bounded CPU load on one core: a thread pinned there under the normal scheduler, spinning
/// 2 ms out of every 4 (50 % duty: both cores spinning, as measured on the development machines, makes the host
/// take the CPU away for 9-15 ms).
pub(super) struct CpuLoad {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

pub(super) const LOAD_ON: Duration = Duration::from_millis(2);
pub(super) const LOAD_OFF: Duration = Duration::from_millis(2);

impl CpuLoad {
    pub(super) fn start(core: usize) -> CpuLoad {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            placement::apply(&RolePlacement { core: Some(core), priority: Priority::Normal, lock_memory: false });
            while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                let on = Instant::now();
                while on.elapsed() < LOAD_ON {
                    std::hint::spin_loop();
                }
                std::thread::sleep(LOAD_OFF);
            }
        });
        CpuLoad { stop, thread: Some(thread) }
    }
}

impl Drop for CpuLoad {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}
