//! Best-effort real-time setup of the cycle thread (SCHED_FIFO, mlockall, CPU affinity).

/// What real-time setup achieved; reported, never fatal (an unprivileged user still gets a run).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RtSetup {
    /// The SCHED_FIFO priority in force, if it was granted.
    pub sched_fifo_priority: Option<i32>,
    /// `mlockall` succeeded.
    pub memory_locked: bool,
    /// The CPU the thread is pinned to, if pinning succeeded.
    pub cpu: Option<usize>,
    /// Bytes of the calling thread's stack touched in advance ([`prefault_stack`]).
    pub stack_prefaulted: usize,
    /// What was refused, for the log and the report.
    pub notes: Vec<String>,
}

/// Stack the cycle threads touch in advance: far more than a cycle uses (a few KiB of frames
/// and outboxes), well inside Rust's default 2 MiB thread stack.
pub const PREFAULT_STACK_BYTES: usize = 256 * 1024;

/// Touches `bytes` of the calling thread's stack so that its pages are mapped (and, after
/// `mlockall(MCL_CURRENT | MCL_FUTURE)`, locked) before the cycle starts: the first deep call
/// inside the loop does not take a page fault. Returns the bytes touched. Not RT-safe in
/// spirit (startup only), though it does not allocate.
#[inline(never)]
pub fn prefault_stack(bytes: usize) -> usize {
    const CHUNK: usize = 16 * 1024;
    #[inline(never)]
    fn touch(left: usize) -> usize {
        let mut buf = [0u8; CHUNK];
        // Write one byte per page; black_box keeps the buffer and the writes.
        for i in (0..CHUNK).step_by(4096) {
            buf[i] = 1;
        }
        std::hint::black_box(&mut buf);
        if left > CHUNK {
            CHUNK + touch(left - CHUNK)
        } else {
            CHUNK
        }
    }
    touch(bytes.max(1))
}

/// Tries SCHED_FIFO at `priority` for the calling thread, `mlockall`, and pinning to `cpu`.
/// Call once from the cycle thread before its loop (it allocates its notes).
pub fn setup_current_thread(
    priority: Option<i32>,
    lock_memory: bool,
    cpu: Option<usize>,
) -> RtSetup {
    let mut out = RtSetup::default();
    if let Some(prio) = priority {
        let param = libc::sched_param {
            sched_priority: prio,
        };
        // SAFETY: plain syscall on the calling thread with a valid parameter struct.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            out.sched_fifo_priority = Some(prio);
        } else {
            out.notes.push(format!(
                "SCHED_FIFO {prio} refused ({}); running SCHED_OTHER",
                std::io::Error::last_os_error()
            ));
        }
    }
    if lock_memory {
        // SAFETY: mlockall has no memory-safety preconditions.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            out.memory_locked = true;
        } else {
            out.notes.push(format!(
                "mlockall refused ({})",
                std::io::Error::last_os_error()
            ));
        }
    }
    // After mlockall: the touched pages stay resident.
    out.stack_prefaulted = prefault_stack(PREFAULT_STACK_BYTES);
    if let Some(cpu) = cpu {
        // SAFETY: cpu_set_t is plain data; CPU_SET stays in bounds for cpu < CPU_SETSIZE.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if cpu < libc::CPU_SETSIZE as usize {
                libc::CPU_SET(cpu, &mut set);
                if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 {
                    out.cpu = Some(cpu);
                } else {
                    out.notes.push(format!(
                        "pinning to CPU {cpu} refused ({})",
                        std::io::Error::last_os_error()
                    ));
                }
            } else {
                out.notes.push(format!("CPU {cpu} out of range"));
            }
        }
    }
    out
}

/// Why [`keep_off_cpu`] could not keep the calling thread off a CPU.
#[derive(Debug, thiserror::Error)]
pub enum KeepOffCpuError {
    /// Fewer than two CPUs are online.
    #[error("only {online} CPU: cannot keep CPU {cpu} free")]
    TooFewCpus {
        /// CPUs online.
        online: usize,
        /// The CPU to keep free.
        cpu: usize,
    },
    /// No CPU besides `cpu` is usable (in range of `CPU_SETSIZE`).
    #[error("no CPU left besides {cpu}")]
    NoCpuLeft {
        /// The CPU to keep free.
        cpu: usize,
    },
    /// `sched_setaffinity` failed.
    #[error("keeping threads off CPU {cpu} refused ({source})")]
    Refused {
        /// The CPU to keep free.
        cpu: usize,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}

/// Keeps the calling thread (and every thread it creates from now on, e.g. an HTTP runtime)
/// off `cpu`, so that the cycle thread pinned there shares it with nothing else of this
/// process. Call early in `main`, before starting other threads. Not RT-safe (startup only).
pub fn keep_off_cpu(cpu: usize) -> Result<(), KeepOffCpuError> {
    let online = std::thread::available_parallelism().map_or(1, |n| n.get());
    if online < 2 {
        return Err(KeepOffCpuError::TooFewCpus { online, cpu });
    }
    // SAFETY: cpu_set_t is plain data; CPU_SET stays in bounds below CPU_SETSIZE.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        let mut any = false;
        for c in (0..online).filter(|&c| c != cpu && c < libc::CPU_SETSIZE as usize) {
            libc::CPU_SET(c, &mut set);
            any = true;
        }
        if !any {
            return Err(KeepOffCpuError::NoCpuLeft { cpu });
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(KeepOffCpuError::Refused {
                cpu,
                source: std::io::Error::last_os_error(),
            });
        }
    }
    Ok(())
}

/// The spin tail (us) of `--tuned`: the benchmark's setting (docs/performance.md), up to
/// 15 % of one CPU at 1 kHz.
pub const TUNED_SPIN_US: u64 = 150;

/// The CPU `--tuned` pins a cycle to: the highest this thread may run on, if it may run on
/// two or more (one is left for the rest of the process and the host). None otherwise. Not
/// RT-safe (startup only).
pub fn tuned_cpu() -> Option<usize> {
    // SAFETY: cpu_set_t is plain data filled by sched_getaffinity; CPU_ISSET stays in bounds.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return None;
        }
        let allowed: Vec<usize> = (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect();
        (allowed.len() >= 2).then(|| allowed[allowed.len() - 1])
    }
}

/// How `--tuned` resolves the CPU and the spin tail: explicit values win; else, with two or
/// more CPUs, [`tuned_cpu`] and [`TUNED_SPIN_US`]; else none and no spin (`note` says why).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tuning {
    /// CPU to pin the cycle to.
    pub cpu: Option<usize>,
    /// Spin tail (us).
    pub spin_us: u64,
    /// What `--tuned` did, for the start-up message (None without `--tuned`).
    pub note: Option<String>,
}

impl Tuning {
    /// Resolves `--tuned` against the explicit `--cpu` / `--spin-us`, with `tuned_cpu` the
    /// CPU found (see [`tuned_cpu`]). Pure: the caller passes what the host has.
    pub fn resolve(
        tuned: bool,
        cpu: Option<usize>,
        spin_us: Option<u64>,
        tuned_cpu: Option<usize>,
    ) -> Self {
        if !tuned {
            return Self {
                cpu,
                spin_us: spin_us.unwrap_or(0),
                note: None,
            };
        }
        let Some(found) = tuned_cpu else {
            return Self {
                cpu,
                spin_us: spin_us.unwrap_or(0),
                note: Some("--tuned: fewer than two CPUs, no pinning and no spin tail".into()),
            };
        };
        let cpu = cpu.unwrap_or(found);
        let spin_us = spin_us.unwrap_or(TUNED_SPIN_US);
        Self {
            cpu: Some(cpu),
            spin_us,
            note: Some(format!(
                "--tuned: cycle on CPU {cpu} (the rest of the process off it), spin tail {spin_us} us"
            )),
        }
    }
}

#[cfg(test)]
mod tuning_tests {
    use super::*;

    #[test]
    fn tuned_fills_in_only_what_is_not_given() {
        let plain = Tuning::resolve(false, None, None, Some(3));
        assert_eq!((plain.cpu, plain.spin_us, plain.note), (None, 0, None));
        let t = Tuning::resolve(true, None, None, Some(3));
        assert_eq!((t.cpu, t.spin_us), (Some(3), TUNED_SPIN_US));
        assert!(t.note.unwrap().contains("CPU 3"));
        let explicit = Tuning::resolve(true, Some(1), Some(40), Some(3));
        assert_eq!((explicit.cpu, explicit.spin_us), (Some(1), 40));
        let single = Tuning::resolve(true, None, None, None);
        assert_eq!((single.cpu, single.spin_us), (None, 0));
        assert!(single.note.unwrap().contains("fewer than two"));
    }

    #[test]
    fn the_tuned_cpu_is_one_this_thread_may_use() {
        let online = std::thread::available_parallelism().map_or(1, |n| n.get());
        match tuned_cpu() {
            Some(c) => {
                assert!(online >= 2);
                // SAFETY: as in tuned_cpu.
                let allowed = unsafe {
                    let mut set: libc::cpu_set_t = std::mem::zeroed();
                    libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set);
                    libc::CPU_ISSET(c, &set)
                };
                assert!(allowed);
            }
            None => assert!(online < 2),
        }
    }
}
