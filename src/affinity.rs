//! Pinning compute threads to distinct CPUs of the process's allowed set.
//!
//! After an idle spell the kernel may wake two compute threads on one CPU and take several
//! milliseconds to spread them: on a 2-core Intel Xeon with AMX (family 6 model 167) a detection 300 ms after the last one took
//! 36 ms unpinned against 22 ms warm, and 25-30 ms pinned (docs/performance.md).

/// Whether a compute pool pins its workers, one to each allowed CPU in turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Pinning {
    /// Pin where the pool has a worker for every allowed CPU: each CPU then gets one, as the
    /// kernel would spread them, while a smaller pool stays free to use the idle CPUs rather
    /// than crowd the first ones (several processes would all pick those).
    Auto,
    On,
    Off,
}

impl Pinning {
    /// Whether a pool of `threads` workers pins, given the process's allowed CPUs.
    pub fn pins(self, threads: usize, cpus: &[usize]) -> bool {
        match self {
            Pinning::On => !cpus.is_empty(),
            Pinning::Off => false,
            Pinning::Auto => !cpus.is_empty() && threads >= cpus.len(),
        }
    }
}

/// The CPUs this process may run on, ascending (empty where the set cannot be read).
pub fn allowed_cpus() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set, and sched_getaffinity writes at most
    // its size; pid 0 is the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&cpu| libc::CPU_ISSET(cpu, &set))
            .collect()
    }
}

/// Pins the calling thread to `cpus[index % cpus.len()]` and returns that CPU, so a pool's
/// workers 0, 1, ... take distinct CPUs while there are enough of them.
pub fn pin_current_thread(cpus: &[usize], index: usize) -> std::io::Result<usize> {
    let Some(&cpu) = cpus.get(index % cpus.len().max(1)) else {
        return Err(std::io::Error::other("no allowed CPU to pin to"));
    };
    // SAFETY: as in `allowed_cpus`; CPU_SET is given a CPU below CPU_SETSIZE, which
    // `allowed_cpus` only returns.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        Ok(cpu)
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The calling thread's CPU now.
    fn current_cpu() -> Option<usize> {
        // SAFETY: sched_getcpu takes nothing and returns an int.
        let cpu = unsafe { libc::sched_getcpu() };
        usize::try_from(cpu).ok()
    }

    #[test]
    fn auto_pins_only_a_pool_that_covers_every_allowed_cpu() {
        let four = [0, 1, 2, 3];
        assert!(Pinning::Auto.pins(4, &four));
        assert!(Pinning::Auto.pins(8, &four));
        assert!(!Pinning::Auto.pins(2, &four));
        assert!(Pinning::On.pins(2, &four));
        assert!(!Pinning::Off.pins(4, &four));
        // An unreadable set never pins.
        assert!(!Pinning::Auto.pins(4, &[]) && !Pinning::On.pins(4, &[]));
    }

    #[test]
    fn workers_pinned_in_turn_run_on_distinct_allowed_cpus() {
        let cpus = allowed_cpus();
        assert!(
            !cpus.is_empty(),
            "the allowed set of a running process is never empty"
        );
        let threads = cpus.len().min(4);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .start_handler({
                let cpus = cpus.clone();
                move |i| {
                    pin_current_thread(&cpus, i).expect("an allowed CPU");
                }
            })
            .build()
            .unwrap();
        let mut seen: Vec<usize> = pool.broadcast(|_| current_cpu().expect("a CPU"));
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen.len(), threads, "each worker on its own CPU: {seen:?}");
        assert!(seen.iter().all(|c| cpus.contains(c)));
        // This thread's own set is untouched.
        assert_eq!(allowed_cpus(), cpus);
    }
}
