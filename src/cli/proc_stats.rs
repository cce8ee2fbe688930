//! A process's resident memory and open file descriptors from /proc, and a thread that samples
//! them (with a caller's counters) at a fixed period, for the load commands' flatness checks.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;

/// Resident and peak resident memory of a process, in MiB, from /proc.
pub fn rss_mib(pid: u32) -> Option<(f64, f64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|kb| kb.parse::<f64>().ok())
            .map(|kb| kb / 1024.0)
    };
    Some((field("VmRSS:")?, field("VmHWM:")?))
}

/// CPU seconds (user + system, all threads, live and exited) a process has used, from
/// /proc/PID/stat: clock ticks, so a reading is good to 1/CLK_TCK (10 ms at the usual 100 Hz).
pub fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let (user, system) = stat_cpu_ticks(&stat)?;
    ticks_to_seconds(user + system)
}

/// CPU seconds (user + system) the live threads of a process whose names start with `prefix`
/// have used, from /proc/PID/task/*/stat (a thread's name is cut to 15 bytes there).
pub fn threads_cpu_seconds(pid: u32, prefix: &str) -> Option<f64> {
    let mut ticks = 0;
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))
        .ok()?
        .flatten()
    {
        let stat = std::fs::read_to_string(task.path().join("stat"));
        // A thread that exited since the listing is simply not counted.
        let Ok(stat) = stat else { continue };
        let name = stat
            .find('(')
            .zip(stat.rfind(')'))
            .map(|(a, b)| &stat[a + 1..b]);
        if name.is_some_and(|n| n.starts_with(prefix)) {
            let (user, system) = stat_cpu_ticks(&stat)?;
            ticks += user + system;
        }
    }
    ticks_to_seconds(ticks)
}

/// Clock ticks of /proc's stat files in seconds.
fn ticks_to_seconds(ticks: u64) -> Option<f64> {
    // SAFETY: sysconf reads a constant of the running system; no memory is passed.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    (hz > 0).then(|| ticks as f64 / hz as f64)
}

/// utime and stime (fields 14 and 15) of a /proc/PID/stat line. The command name (field 2) is
/// in parentheses and may itself hold spaces and parentheses, so fields count from the last ')'.
fn stat_cpu_ticks(stat: &str) -> Option<(u64, u64)> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let mut fields = rest.split_whitespace().skip(11);
    Some((fields.next()?.parse().ok()?, fields.next()?.parse().ok()?))
}

/// Open file descriptors of a process (entries of /proc/PID/fd).
pub fn open_fds(pid: u32) -> Option<usize> {
    Some(std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count())
}

/// One sample: seconds since the sampler started, the process's memory and descriptors, and
/// whatever the caller counts (requests by ending, say).
#[derive(Debug, Clone, Serialize)]
pub struct ProcSample<C> {
    pub t_s: f64,
    pub rss_mib: Option<f64>,
    pub fds: Option<usize>,
    pub counts: C,
}

/// Samples a process every `period` on its own thread until stopped.
pub struct ProcSampler<C> {
    running: Arc<AtomicBool>,
    thread: JoinHandle<Vec<ProcSample<C>>>,
}

impl<C: Send + 'static> ProcSampler<C> {
    /// Starts sampling `pid` (or only the counters where there is none).
    pub fn start(
        pid: Option<u32>,
        period: Duration,
        counts: impl Fn() -> C + Send + 'static,
    ) -> Self {
        let running = Arc::new(AtomicBool::new(true));
        let on = running.clone();
        let thread = std::thread::spawn(move || {
            let origin = Instant::now();
            let mut samples = Vec::new();
            let mut next = origin;
            while on.load(Ordering::Relaxed) {
                samples.push(ProcSample {
                    t_s: origin.elapsed().as_secs_f64(),
                    rss_mib: pid.and_then(rss_mib).map(|(rss, _)| rss),
                    fds: pid.and_then(open_fds),
                    counts: counts(),
                });
                next += period;
                // sleep in short steps so that stop() returns promptly
                while on.load(Ordering::Relaxed) && Instant::now() < next {
                    std::thread::sleep((next - Instant::now()).min(Duration::from_millis(50)));
                }
            }
            samples
        });
        Self { running, thread }
    }

    /// Stops the thread and returns its samples.
    pub fn stop(self) -> Vec<ProcSample<C>> {
        self.running.store(false, Ordering::Relaxed);
        self.thread.join().unwrap_or_default()
    }
}

/// How a series settled after warm-up: its first and last values, the range, and the
/// least-squares slope per minute.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Drift {
    pub first: f64,
    pub last: f64,
    pub min: f64,
    pub max: f64,
    pub slope_per_min: f64,
}

impl Drift {
    /// The drift of `(t_s, value)` points; None with fewer than two.
    pub fn of(points: &[(f64, f64)]) -> Option<Self> {
        if points.len() < 2 {
            return None;
        }
        let n = points.len() as f64;
        let (mt, mv) = points
            .iter()
            .fold((0.0, 0.0), |(a, b), (t, v)| (a + t / n, b + v / n));
        let (sxy, sxx) = points.iter().fold((0.0, 0.0), |(xy, xx), (t, v)| {
            (xy + (t - mt) * (v - mv), xx + (t - mt) * (t - mt))
        });
        let values = points.iter().map(|p| p.1);
        Some(Self {
            first: points[0].1,
            last: points[points.len() - 1].1,
            min: values.clone().fold(f64::INFINITY, f64::min),
            max: values.fold(f64::NEG_INFINITY, f64::max),
            slope_per_min: if sxx > 0.0 { 60.0 * sxy / sxx } else { 0.0 },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stat_cpu_fields_count_from_the_last_parenthesis() {
        // field 3 onwards: state ppid pgrp session tty tpgid flags minflt cminflt majflt
        // cmajflt utime stime
        let line = "4242 (usip (worker) 2) S 1 4242 4242 0 -1 4194560 900 0 3 0 1234 56 0 0 20";
        assert_eq!(stat_cpu_ticks(line), Some((1234, 56)));
        assert_eq!(stat_cpu_ticks("4242 (usip) S 1"), None);
    }

    #[test]
    fn this_process_cpu_time_grows_with_its_work() {
        let pid = std::process::id();
        let before = cpu_seconds(pid).expect("/proc/self/stat is readable on Linux");
        let spin = Instant::now();
        let mut x = 1u64;
        while spin.elapsed() < Duration::from_millis(300) {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
        let used = cpu_seconds(pid).unwrap() - before;
        // 300 ms of spinning on this thread, read at 10 ms resolution; other test threads add
        assert!(used >= 0.2, "{used} s of CPU after 300 ms spinning");
    }

    #[test]
    fn a_named_thread_cpu_time_counts_under_its_prefix_only() {
        let pid = std::process::id();
        let (ready, go) = std::sync::mpsc::channel();
        let spinner = std::thread::Builder::new()
            .name("usip-spin-test-thread".into())
            .spawn(move || {
                let spin = Instant::now();
                let mut x = 1u64;
                while spin.elapsed() < Duration::from_millis(300) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
                // Still alive while the test reads it.
                ready.send(()).unwrap();
                std::thread::sleep(Duration::from_millis(200));
            })
            .unwrap();
        go.recv().unwrap();
        let named = threads_cpu_seconds(pid, "usip-spin-test").unwrap();
        let other = threads_cpu_seconds(pid, "usip-no-such-thread").unwrap();
        spinner.join().unwrap();
        // 300 ms of spinning at 10 ms resolution, under a name cut to 15 bytes
        assert!(named >= 0.2, "{named} s");
        assert_eq!(other, 0.0);
        assert_eq!(threads_cpu_seconds(u32::MAX, "usip"), None);
    }

    #[test]
    fn reads_rss_and_descriptors_of_this_process() {
        let (rss, peak) = rss_mib(std::process::id()).unwrap();
        assert!(rss > 0.0 && peak >= rss);
        // 200 files held, then released: the other tests of this binary open a few of their own
        // at the same time, so the difference is 200 within a small margin
        let pid = std::process::id();
        let files: Vec<_> = (0..200)
            .map(|_| std::fs::File::open("/proc/self/status").unwrap())
            .collect();
        let held = open_fds(pid).unwrap();
        drop(files);
        let released = open_fds(pid).unwrap();
        let diff = held as i64 - released as i64;
        assert!((diff - 200).abs() <= 8, "{held} held, {released} released");
        assert_eq!(open_fds(u32::MAX), None);
    }

    #[test]
    fn sampler_takes_a_sample_each_period_with_the_counters() {
        let ticks = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let t = ticks.clone();
        let sampler = ProcSampler::start(
            Some(std::process::id()),
            Duration::from_millis(20),
            move || t.fetch_add(1, Ordering::Relaxed),
        );
        std::thread::sleep(Duration::from_millis(150));
        let samples = sampler.stop();
        assert!(samples.len() >= 4, "{} samples", samples.len());
        assert!(
            samples
                .windows(2)
                .all(|w| w[1].t_s > w[0].t_s && w[1].counts == w[0].counts + 1)
        );
        assert!(
            samples
                .iter()
                .all(|s| s.rss_mib.is_some() && s.fds.is_some())
        );
    }

    #[test]
    fn drift_fits_the_slope_per_minute() {
        let line: Vec<(f64, f64)> = (0..10)
            .map(|i| (i as f64, 100.0 + 0.5 * i as f64))
            .collect();
        let d = Drift::of(&line).unwrap();
        assert!((d.slope_per_min - 30.0).abs() < 1e-9);
        assert_eq!(
            (d.first, d.last, d.min, d.max),
            (100.0, 104.5, 100.0, 104.5)
        );
        assert!(Drift::of(&line[..1]).is_none());
    }
}
