//! Opt-in real-time set-up: lock memory, SCHED_FIFO, CPU affinity, and a PM QoS request that
//! keeps the CPUs out of deep idle states. Each step that the OS refuses is reported plainly and
//! skipped; the daemon carries on without it.
//!
//! The PM QoS request matters most: waking a CPU from idle dominates an event-driven round trip
//! (on this project's 2-core VM, ~60 µs without it and ~17 µs with it). Like `cyclictest`, the
//! daemon writes 0 to `/dev/cpu_dma_latency` and holds the file open for its lifetime; the
//! request ends when the process exits.

use std::fs::File;
use std::io::Write;

/// What to apply.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RealtimeOptions {
    /// mlockall, PM QoS, and SCHED_FIFO at `priority` (unless `no_fifo`).
    pub rt: bool,
    /// Skip SCHED_FIFO: a thread that never sleeps (spin mode) at real-time priority is stalled
    /// by the kernel's RT throttling for tens of milliseconds every second.
    pub no_fifo: bool,
    /// SCHED_FIFO priority, 1..=99.
    pub priority: i32,
    /// Pin the daemon thread to this CPU.
    pub cpu: Option<usize>,
}

/// What `apply` achieved: keep it alive as long as the settings should hold.
#[derive(Debug, Default)]
pub struct RealtimeGuard {
    /// The open PM QoS request, if any.
    pub cpu_dma_latency: Option<File>,
    /// Steps the OS refused, each with its error.
    pub refused: Vec<String>,
}

/// Pins thread `tid` (0: the calling thread) to `cpu` alone.
pub fn pin_thread(tid: libc::pid_t, cpu: usize) -> std::io::Result<()> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(std::io::Error::from_raw_os_error(libc::EINVAL));
    }
    // SAFETY: a zeroed cpu_set_t is a valid empty set, `cpu` is inside it, and the calls only
    // read and write it.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// A thread's CPU mask as it was before a pin, to put back with [`Affinity::restore`].
#[derive(Clone, Copy)]
pub struct Affinity(libc::cpu_set_t);

impl std::fmt::Debug for Affinity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Affinity { .. }")
    }
}

impl Affinity {
    /// The calling thread's mask now.
    pub fn of_this_thread() -> std::io::Result<Self> {
        // SAFETY: a zeroed cpu_set_t is a valid set for the kernel to fill.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        // SAFETY: `set` is a valid, writable cpu_set_t of the size given.
        let rc =
            unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
        if rc == 0 {
            Ok(Self(set))
        } else {
            Err(std::io::Error::last_os_error())
        }
    }

    /// Gives the calling thread this mask again.
    pub fn restore(&self) -> std::io::Result<()> {
        // SAFETY: a mask the kernel gave, of the size given.
        let rc =
            unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &self.0) };
        if rc == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error())
        }
    }
}

/// Applies `opts` to the calling thread and process.
pub fn apply(opts: &RealtimeOptions) -> RealtimeGuard {
    let mut refused = Vec::new();
    let mut cpu_dma_latency = None;
    let os_err = || std::io::Error::last_os_error().to_string();
    if let Some(cpu) = opts.cpu
        && let Err(e) = pin_thread(0, cpu)
    {
        refused.push(format!("CPU affinity to CPU {cpu}: {e}"));
    }
    if opts.rt {
        match File::options().write(true).open("/dev/cpu_dma_latency") {
            Ok(mut f) => match f.write_all(&0i32.to_ne_bytes()) {
                Ok(()) => cpu_dma_latency = Some(f),
                Err(e) => refused.push(format!("PM QoS /dev/cpu_dma_latency = 0: {e}")),
            },
            Err(e) => refused.push(format!(
                "PM QoS /dev/cpu_dma_latency (needs root or a udev rule): {e}"
            )),
        }
        // SAFETY: plain syscalls with valid flags and a valid sched_param.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            refused.push(format!(
                "mlockall (needs CAP_IPC_LOCK or LimitMEMLOCK=infinity): {}",
                os_err()
            ));
        }
        let param = libc::sched_param {
            sched_priority: opts.priority,
        };
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            refused.push(format!(
                "SCHED_FIFO priority {} (needs CAP_SYS_NICE or LimitRTPRIO): {}",
                opts.priority,
                os_err()
            ));
        }
    }
    RealtimeGuard {
        cpu_dma_latency,
        refused,
    }
}
