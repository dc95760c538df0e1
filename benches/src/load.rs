//! Background load on the same 2 cores: CPU-hog threads and a memory-churn thread.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

/// Running load; stops when dropped.
#[derive(Debug)]
pub struct Load {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl Load {
    /// `cpu_threads` spinning on arithmetic plus one thread allocating, touching and freeing
    /// buffers of 4 KiB to 4 MiB.
    pub fn start(cpu_threads: usize) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let mut threads = Vec::new();
        for i in 0..cpu_threads {
            let flag = Arc::clone(&stop);
            threads.push(std::thread::spawn(move || {
                let mut x = 1.0f64 + i as f64;
                while !flag.load(Ordering::Relaxed) {
                    for _ in 0..10_000 {
                        x = (x * 1.000_000_1).sin().abs() + 1.0;
                    }
                    std::hint::black_box(x);
                }
            }));
        }
        let flag = Arc::clone(&stop);
        threads.push(std::thread::spawn(move || {
            let mut size = 4096usize;
            while !flag.load(Ordering::Relaxed) {
                let mut buf = vec![0u8; size];
                for j in (0..buf.len()).step_by(4096) {
                    buf[j] = j as u8;
                }
                std::hint::black_box(&buf);
                size = if size >= 4 << 20 { 4096 } else { size * 2 };
            }
        }));
        Self { stop, threads }
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
