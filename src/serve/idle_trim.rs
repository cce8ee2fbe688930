//! Hands the heap's freed memory back to the kernel once the server has gone idle. While busy,
//! glibc keeps freed blocks for the next detection (`crate::heap`), and under open streams its
//! arenas fragment to well over the live data (docs/performance.md, "Memory"); a replica that
//! has gone quiet need not go on holding that.

use std::time::Duration;

use prometheus::IntCounter;
use tokio::time::{Instant, MissedTickBehavior};

use super::admission::Admission;
use super::shutdown::Stop;

/// How often the server looks whether it has gone idle: work is noticed within it, so a trim
/// comes between `idle - TICK` and `idle + TICK` after the work ends.
const TICK: Duration = Duration::from_secs(1);

/// Once `idle` has passed with no cloud admitted or in flight after some work, trims the heap
/// once; then waits for more work before trimming again. Ends when the server stops.
pub async fn run(admission: Admission, idle: Duration, trims: IntCounter, stop: Stop) {
    let mut tick = tokio::time::interval(TICK);
    tick.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let stopped = stop.wait();
    tokio::pin!(stopped);
    let mut seen = admission.admitted();
    let mut last_work = Instant::now();
    // The start-up's model loading and warm-up count as work.
    let mut worked = true;
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            () = &mut stopped => return,
        }
        let admitted = admission.admitted();
        if admitted != seen || admission.in_flight() > 0 {
            seen = admitted;
            last_work = Instant::now();
            worked = true;
        } else if worked && last_work.elapsed() >= idle {
            worked = false;
            let started = Instant::now();
            let released = tokio::task::spawn_blocking(crate::heap::release_freed)
                .await
                .unwrap_or(false);
            trims.inc();
            tracing::info!(
                idle_s = idle.as_secs_f64(),
                released,
                took_ms = started.elapsed().as_secs_f64() * 1e3,
                "idle: freed heap memory handed back to the kernel"
            );
        }
    }
}
