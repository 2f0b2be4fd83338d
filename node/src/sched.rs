//! Where and how urgently a process runs: CPU affinity, SCHED_FIFO, nice,
//! and the busy-poll round that respects them.

use std::sync::atomic::{AtomicBool, Ordering};
use std::thread;

use anyhow::{Result, bail};

/// Set once this process is pinned to a CPU of its own (`--cpu`).
pub(crate) static PINNED: AtomicBool = AtomicBool::new(false);

/// Run this process on `cpu` only (sched_setaffinity); busy-polls then
/// stop yielding.
pub fn pin_to_cpu(cpu: usize) -> Result<()> {
    run_on_cpus(&[cpu])?;
    PINNED.store(true, Ordering::Relaxed);
    Ok(())
}

/// Restrict the calling thread (and the threads and processes it starts
/// later) to `cpus`.
pub fn run_on_cpus(cpus: &[usize]) -> Result<()> {
    let online = thread::available_parallelism().map_or(1, |n| n.get());
    if cpus.is_empty() {
        bail!("no CPU given");
    }
    // SAFETY: a zeroed cpu_set_t is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &cpu in cpus {
        if cpu >= online || cpu >= libc::CPU_SETSIZE as usize {
            bail!("no CPU {cpu} (this machine has {online})");
        }
        // SAFETY: cpu is within the set's bounds (checked above).
        unsafe { libc::CPU_SET(cpu, &mut set) };
    }
    // SAFETY: a valid set of the size passed; pid 0 = the calling thread.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc != 0 {
        bail!("sched_setaffinity: {}", std::io::Error::last_os_error());
    }
    Ok(())
}

/// Set once this process runs at SCHED_FIFO (`--fifo`).
pub(crate) static FIFO: AtomicBool = AtomicBool::new(false);

/// Switch the calling thread to SCHED_FIFO `prio`.
pub fn run_fifo(prio: i32) -> Result<()> {
    let param = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: a valid sched_param; pid 0 = the calling thread.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        bail!(
            "SCHED_FIFO refused ({}): needs root, CAP_SYS_NICE or an rtprio limit (ulimit -r)",
            std::io::Error::last_os_error()
        );
    }
    FIFO.store(true, Ordering::Relaxed);
    Ok(())
}

/// Whether this process may use SCHED_FIFO (tried on a throwaway thread).
pub fn fifo_permitted() -> bool {
    thread::spawn(|| run_fifo(1).is_ok())
        .join()
        .unwrap_or(false)
}

/// Raise the calling thread's nice value to `nice` (never needs a
/// privilege; Linux applies it to this thread only).
pub fn lower_priority(nice: i32) {
    // SAFETY: setpriority only changes this thread's nice value.
    unsafe {
        libc::setpriority(libc::PRIO_PROCESS, 0, nice);
    }
}

/// Switch the calling thread (and the threads it starts later) to
/// SCHED_IDLE: it runs only when a core has nothing else to do, and any
/// ordinary task that wakes preempts it at once. For observers on the
/// robot's machine (recorders, viewers, bridges to other middleware): the
/// loop never waits for them. Never needs a privilege.
pub fn idle_policy() -> Result<()> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: a valid sched_param; pid 0 = the calling thread.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) } != 0 {
        bail!("SCHED_IDLE refused: {}", std::io::Error::last_os_error());
    }
    Ok(())
}

/// One round of the controller's busy-poll for the plant's state. Unpinned,
/// it gives the core away whenever anything else is ready to run there: on
/// two cores the plant and the controller can land on the same one, and a
/// plain spin then holds it for a whole scheduler slice (milliseconds) while
/// the plant it waits for cannot run (`sched_yield` is cheap when nothing
/// else is runnable). Pinned to a core of its own, it spins.
pub fn spin_round_for_peer() {
    if PINNED.load(Ordering::Relaxed) {
        std::hint::spin_loop();
    } else {
        // SAFETY: sched_yield has no arguments and no memory effects.
        unsafe {
            libc::sched_yield();
        }
    }
}

/// Whether this process was pinned to a CPU of its own (`--cpu`).
pub fn pinned() -> bool {
    PINNED.load(Ordering::Relaxed)
}

/// Whether this process runs at SCHED_FIFO (`--fifo`).
pub fn at_fifo() -> bool {
    FIFO.load(Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn allowed_cpus() -> Vec<usize> {
        // SAFETY: a zeroed set, filled by sched_getaffinity for this thread.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            assert_eq!(
                libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set),
                0
            );
            (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| libc::CPU_ISSET(c, &set))
                .collect()
        }
    }

    #[test]
    fn run_on_cpus_restricts_the_calling_thread_only() {
        let before = allowed_cpus();
        let inside = thread::spawn(|| {
            run_on_cpus(&[0]).unwrap();
            allowed_cpus()
        })
        .join()
        .unwrap();
        assert_eq!(inside, vec![0]);
        assert_eq!(allowed_cpus(), before, "the test thread was not touched");
        let err = run_on_cpus(&[usize::MAX]).unwrap_err().to_string();
        assert!(err.contains("no CPU"), "{err}");
        assert!(run_on_cpus(&[]).is_err());
    }
}
