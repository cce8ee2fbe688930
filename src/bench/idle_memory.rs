//! How fast this machine reads memory it has already read, straight after an idle pause and
//! without one: on the VMs measured, a pause of 30 ms or more left reads of a buffer in cache
//! several times slower for milliseconds after, which is the gap between a detection timed warm
//! and one timed after a pause (docs/performance.md, "Warm against paired").

use std::time::{Duration, Instant};

/// Medians of one buffer's read times, warm and after a pause.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdleMemory {
    pub bytes: usize,
    /// Seconds to read it straight after reading it.
    pub warm: f64,
    /// Seconds to read it after `pause` asleep.
    pub after_pause: f64,
}

/// Reads a `bytes`-long buffer one cache line at a time, `samples` times warm and `samples`
/// times after sleeping `pause`, alternated so a drift of the machine reaches both alike.
pub fn idle_memory(bytes: usize, pause: Duration, samples: usize) -> IdleMemory {
    let buf: Vec<u8> = (0..bytes).map(|i| i as u8).collect();
    let (mut warm, mut after_pause) = (Vec::new(), Vec::new());
    let mut sink = 0u64;
    for _ in 0..samples.max(1) {
        sink ^= read_lines(&buf).1;
        let (t, s) = read_lines(&buf);
        warm.push(t);
        std::thread::sleep(pause);
        let (t, z) = read_lines(&buf);
        after_pause.push(t);
        sink ^= s ^ z;
    }
    std::hint::black_box(sink);
    IdleMemory {
        bytes,
        warm: crate::eval::median(&warm).unwrap_or(f64::NAN),
        after_pause: crate::eval::median(&after_pause).unwrap_or(f64::NAN),
    }
}

/// Seconds to read one byte of every 64-byte line of `buf`, and their sum.
fn read_lines(buf: &[u8]) -> (f64, u64) {
    let t = Instant::now();
    let sum = buf.chunks(64).fold(0u64, |s, line| {
        s.wrapping_add(u64::from(std::hint::black_box(line[0])))
    });
    (t.elapsed().as_secs_f64(), sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_whole_buffer_and_times_both_cases() {
        let buf: Vec<u8> = (0..256u32).map(|i| i as u8).collect();
        // One byte in 64: lines start at 0, 64, 128 and 192.
        assert_eq!(read_lines(&buf).1, 64 + 128 + 192);
        let m = idle_memory(1 << 16, Duration::from_millis(1), 3);
        assert_eq!(m.bytes, 1 << 16);
        assert!(m.warm > 0.0 && m.warm.is_finite(), "{m:?}");
        assert!(m.after_pause > 0.0 && m.after_pause.is_finite(), "{m:?}");
    }
}
