//! The engine's measured pace (seconds a cloud), which admission reads to refuse on arrival a
//! request whose deadline the work already admitted would outlast.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// Admission reckons the work ahead this much slower than measured: a refused caller can retry
/// elsewhere at once, an admitted one that expires has wasted its whole wait.
pub const ADMISSION_MARGIN: f64 = 2.0;

/// Written by the engine after each pass, read by admission on every arrival; lock-free, since
/// a shared number is all the two sides exchange.
#[derive(Debug)]
pub struct Pace {
    /// f64 bits of the seconds a cloud to reckon with; 0 until the engine has measured one.
    seconds_per_cloud: AtomicU64,
    /// f64 bits of the fastest seconds a cloud measured (u64::MAX until one is): a stall can
    /// slow the last pass but never this, so a deadline under it is too short for the work.
    fastest: AtomicU64,
    /// Forward passes the engine runs at once, which share the work ahead.
    passes: usize,
}

impl Pace {
    pub fn new(passes: usize) -> Self {
        Self {
            seconds_per_cloud: AtomicU64::new(0),
            fastest: AtomicU64::new(u64::MAX),
            passes: passes.max(1),
        }
    }

    pub fn record(&self, seconds_per_cloud: f64) {
        if seconds_per_cloud.is_finite() && seconds_per_cloud > 0.0 {
            self.seconds_per_cloud
                .store(seconds_per_cloud.to_bits(), Ordering::Relaxed);
            // positive finite f64s order as their bits do
            self.fastest
                .fetch_min(seconds_per_cloud.to_bits(), Ordering::Relaxed);
        }
    }

    /// The least time `own` clouds can take with nothing ahead of them: the fastest pace
    /// measured, a pass a cloud, the passes side by side; None before a measurement.
    pub fn least_work(&self, own: usize) -> Option<Duration> {
        let bits = self.fastest.load(Ordering::Relaxed);
        if bits == u64::MAX {
            return None;
        }
        let rounds = own.max(1).div_ceil(self.passes);
        Duration::try_from_secs_f64(f64::from_bits(bits) * rounds as f64).ok()
    }

    pub fn seconds_per_cloud(&self) -> Option<f64> {
        let s = f64::from_bits(self.seconds_per_cloud.load(Ordering::Relaxed));
        (s > 0.0).then_some(s)
    }

    /// How long until a request's last cloud would have its keypoints, `ahead` clouds being
    /// admitted before it (queued, computing or still decoding) and `own` its own, with the
    /// margin applied; None before the engine has measured a cloud.
    pub fn expected_wait(&self, ahead: usize, own: usize) -> Option<Duration> {
        let per_cloud = self.seconds_per_cloud()?;
        let seconds = per_cloud * (ahead + own) as f64 / self.passes as f64 * ADMISSION_MARGIN;
        Duration::try_from_secs_f64(seconds).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_work_ahead_is_shared_by_the_passes_and_reckoned_slow() {
        let pace = Pace::new(2);
        assert_eq!(pace.expected_wait(3, 1), None, "nothing measured yet");
        pace.record(0.2);
        // (3 + 1) clouds x 200 ms / 2 passes x 2 = 800 ms.
        let wait = pace.expected_wait(3, 1).unwrap();
        assert!((wait.as_secs_f64() - 0.8).abs() < 1e-9, "{wait:?}");
        pace.record(f64::NAN);
        pace.record(-1.0);
        assert_eq!(pace.seconds_per_cloud(), Some(0.2), "nonsense is ignored");
    }

    #[test]
    fn the_least_work_is_the_fastest_pace_and_a_stall_does_not_raise_it() {
        let pace = Pace::new(2);
        assert_eq!(pace.least_work(1), None, "nothing measured yet");
        pace.record(0.03);
        pace.record(5.0); // a pass across a SIGSTOP
        assert_eq!(pace.seconds_per_cloud(), Some(5.0));
        let ms = |d: Duration| (d.as_secs_f64() * 1e3).round();
        assert_eq!(ms(pace.least_work(1).unwrap()), 30.0);
        // two clouds run side by side on two passes; three need a second round
        assert_eq!(ms(pace.least_work(2).unwrap()), 30.0);
        assert_eq!(ms(pace.least_work(3).unwrap()), 60.0);
    }
}
