//! LZF (liblzf, as PCL's `DATA binary_compressed` uses it): a decompressor that checks every
//! run and reference against both buffers, and a small greedy compressor for the PCD writer.
//!
//! The stream is a sequence of items, each opened by a control byte `c`:
//! - `c < 32`: a literal run of the next `c + 1` bytes;
//! - otherwise a back-reference: length `c >> 5`, plus the next byte when that is 7, plus 2;
//!   then the copy starts `((c & 0x1f) << 8) + next byte + 1` bytes back in the output (and may
//!   overlap what it writes, so a run of one byte repeats it).
//!
//! Written here rather than taken from a crate: the decompressor must refuse, before it
//! allocates, an output size that its input could not produce.

use thiserror::Error;

/// The most output one input byte can yield: a 3-byte reference (control, length, offset)
/// writes at most 7 + 255 + 2 = 264 bytes, 88 a byte; a literal run yields less than one.
pub(crate) const MAX_EXPANSION: usize = 88;

/// Longest literal run one control byte can open.
const MAX_LITERAL: usize = 32;
/// Longest back-reference: 7 + 255 + 2.
const MAX_MATCH: usize = 264;
/// Farthest a back-reference can reach: 13 bits of offset, plus one.
const MAX_OFFSET: usize = 1 << 13;
/// Shortest match worth a reference (a reference of 2 costs as much as the literals).
const MIN_MATCH: usize = 3;
/// Bits of the compressor's hash of three bytes: 16K positions remembered.
const HASH_BITS: u32 = 14;

/// Why a stream does not decode to the size it declares; `at` is the byte offset in the
/// compressed stream of the item at fault.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub(crate) enum LzfError {
    #[error(
        "{len} bytes cannot come from {input} compressed bytes (LZF expands at most {MAX_EXPANSION}x)"
    )]
    TooLarge { len: usize, input: usize },
    #[error("the item at byte {at} is cut off by the end of the data")]
    Truncated { at: usize },
    #[error(
        "the reference at byte {at} reaches {back} bytes back, before the output's start ({written} bytes written)"
    )]
    BeforeStart {
        at: usize,
        back: usize,
        written: usize,
    },
    #[error("the item at byte {at} writes past the declared {len} bytes")]
    Overrun { at: usize, len: usize },
    #[error("the data decodes to {got} bytes, not the declared {len}")]
    Short { got: usize, len: usize },
}

/// Decompresses `input`, which must decode to exactly `len` bytes; `len` is checked against
/// what `input` could expand to before anything is allocated.
pub(crate) fn decompress(input: &[u8], len: usize) -> Result<Vec<u8>, LzfError> {
    if len > input.len().saturating_mul(MAX_EXPANSION) {
        return Err(LzfError::TooLarge {
            len,
            input: input.len(),
        });
    }
    let mut out = Vec::with_capacity(len);
    let mut ip = 0;
    while let Some(&ctrl) = input.get(ip) {
        let at = ip;
        ip += 1;
        let overrun = |n: usize, out: &Vec<u8>| {
            // `out.len() <= len` holds throughout, so this cannot overflow.
            if n > len - out.len() {
                Err(LzfError::Overrun { at, len })
            } else {
                Ok(())
            }
        };
        if ctrl < 32 {
            let run = usize::from(ctrl) + 1;
            let bytes = input.get(ip..ip + run).ok_or(LzfError::Truncated { at })?;
            overrun(run, &out)?;
            out.extend_from_slice(bytes);
            ip += run;
            continue;
        }
        let mut n = usize::from(ctrl >> 5);
        if n == 7 {
            n += usize::from(*input.get(ip).ok_or(LzfError::Truncated { at })?);
            ip += 1;
        }
        let low = *input.get(ip).ok_or(LzfError::Truncated { at })?;
        ip += 1;
        n += 2;
        let back = (usize::from(ctrl & 0x1f) << 8) + usize::from(low) + 1;
        if back > out.len() {
            return Err(LzfError::BeforeStart {
                at,
                back,
                written: out.len(),
            });
        }
        overrun(n, &out)?;
        copy_back(&mut out, back, n);
    }
    if out.len() != len {
        return Err(LzfError::Short {
            got: out.len(),
            len,
        });
    }
    Ok(out)
}

/// Appends `n` bytes copied from `back` bytes before the end; the caller has checked `back`
/// is within `out`. A copy that overlaps its own output repeats the last `back` bytes.
fn copy_back(out: &mut Vec<u8>, back: usize, n: usize) {
    let from = out.len() - back;
    if back >= n {
        out.extend_from_within(from..from + n);
    } else {
        for k in 0..n {
            out.push(out[from + k]);
        }
    }
}

/// Compresses `input` greedily: at each position the most recent earlier position with the
/// same three bytes (by hash) is tried, and a match of 3 or more becomes a back-reference.
pub(crate) fn compress(input: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(input.len() + input.len() / MAX_LITERAL + 1);
    let mut table = vec![usize::MAX; 1 << HASH_BITS];
    let (mut i, mut literal) = (0, 0);
    while i + MIN_MATCH <= input.len() {
        let candidate = std::mem::replace(&mut table[hash(&input[i..i + MIN_MATCH])], i);
        match match_len(input, candidate, i) {
            Some(n) => {
                push_literals(&mut out, &input[literal..i]);
                push_reference(&mut out, n, i - candidate);
                i += n;
                literal = i;
            }
            None => i += 1,
        }
    }
    push_literals(&mut out, &input[literal..]);
    out
}

/// Index into the compressor's table for the three bytes at the start of `b`.
fn hash(b: &[u8]) -> usize {
    let v = u32::from(b[0]) << 16 | u32::from(b[1]) << 8 | u32::from(b[2]);
    // Fibonacci hashing: the top bits of a multiply by 2^32 / phi spread nearby values.
    (v.wrapping_mul(0x9E37_79B1) >> (32 - HASH_BITS)) as usize
}

/// Length of the match between `candidate` (an earlier position, or usize::MAX for none)
/// and `i`, when it is long enough and near enough for a reference.
fn match_len(input: &[u8], candidate: usize, i: usize) -> Option<usize> {
    if candidate >= i || i - candidate > MAX_OFFSET {
        return None;
    }
    let max = MAX_MATCH.min(input.len() - i);
    let n = (0..max)
        .take_while(|&k| input[candidate + k] == input[i + k])
        .count();
    (n >= MIN_MATCH).then_some(n)
}

/// Literal runs of at most 32 bytes, each after its control byte (run length - 1).
fn push_literals(out: &mut Vec<u8>, bytes: &[u8]) {
    for run in bytes.chunks(MAX_LITERAL) {
        out.push((run.len() - 1) as u8);
        out.extend_from_slice(run);
    }
}

/// A reference copying `n` (3..=264) bytes from `back` (1..=8192) bytes before.
fn push_reference(out: &mut Vec<u8>, n: usize, back: usize) {
    let (len, off) = (n - 2, back - 1);
    let high = (off >> 8) as u8;
    if len < 7 {
        out.push((len as u8) << 5 | high);
    } else {
        out.extend_from_slice(&[7 << 5 | high, (len - 7) as u8]);
    }
    out.push(off as u8);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_a_hand_written_stream() {
        // A literal run of 3 ("abc"), then 0x20 0x02: length 1 + 2 = 3 from 2 + 1 = 3 back.
        let stream = [0x02, b'a', b'b', b'c', 0x20, 0x02];
        assert_eq!(decompress(&stream, 6).unwrap(), b"abcabc");
        // "z", then 0xe0 0x05 0x00: length 7 + 5 + 2 = 14 from 1 back, overlapping itself.
        let stream = [0x00, b'z', 0xe0, 0x05, 0x00];
        assert_eq!(decompress(&stream, 15).unwrap(), [b'z'; 15]);
        // "ab", then 0x40 0x01: length 2 + 2 = 4 from 2 back, so "ab" repeats twice.
        let stream = [0x01, b'a', b'b', 0x40, 0x01];
        assert_eq!(decompress(&stream, 6).unwrap(), b"ababab");
        assert_eq!(decompress(&[], 0).unwrap(), b"");
    }

    #[test]
    fn round_trips_text_zeros_noise_and_every_length() {
        let mut inputs: Vec<Vec<u8>> = vec![
            Vec::new(),
            vec![0; 100_000],
            b"the quick brown fox jumps over the lazy dog; ".repeat(500),
        ];
        let mut state = 1u32;
        inputs.push(
            (0..50_000)
                .map(|_| {
                    state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (state >> 24) as u8
                })
                .collect(),
        );
        // Short inputs cover every boundary of the literal runs and the minimum match.
        inputs.extend((0..70).map(|n| (0..n).map(|k| (k % 5) as u8).collect()));
        for input in inputs {
            let packed = compress(&input);
            assert_eq!(decompress(&packed, input.len()).unwrap(), input);
            assert!(packed.len() <= input.len() + input.len() / 32 + 1);
        }
        // Zeros compress at nearly the best ratio: 3 bytes a 264-byte reference.
        let zeros = compress(&[0; 100_000]);
        assert!(zeros.len() < 100_000 / 80, "{}", zeros.len());
    }

    #[test]
    fn every_refusal_says_where() {
        let cases: [(&[u8], usize, LzfError); 6] = [
            (&[0x00, 1], 177, LzfError::TooLarge { len: 177, input: 2 }),
            (&[0x03, 1, 2], 4, LzfError::Truncated { at: 0 }),
            (&[0x00, 1, 0xe0], 10, LzfError::Truncated { at: 2 }),
            (&[0x00, 1, 0xe0, 0x01], 10, LzfError::Truncated { at: 2 }),
            (
                &[0x00, 1, 0x20, 0x01],
                4,
                LzfError::BeforeStart {
                    at: 2,
                    back: 2,
                    written: 1,
                },
            ),
            (
                &[0x00, 1, 0x20, 0x00],
                3,
                LzfError::Overrun { at: 2, len: 3 },
            ),
        ];
        for (stream, len, want) in cases {
            assert_eq!(decompress(stream, len), Err(want));
        }
        assert_eq!(
            decompress(&[0x01, 1, 2], 3),
            Err(LzfError::Short { got: 2, len: 3 })
        );
        assert_eq!(
            decompress(&[0x01, 1, 2], 1),
            Err(LzfError::Overrun { at: 0, len: 1 })
        );
    }

    #[test]
    fn the_expansion_bound_is_reached_and_not_exceeded() {
        // One literal then references of 264: (2 + 3k) bytes give 1 + 264k.
        let mut stream = vec![0x00, 7];
        for _ in 0..100 {
            stream.extend_from_slice(&[0xe0, 0xff, 0x00]);
        }
        let len = 1 + 264 * 100;
        assert_eq!(decompress(&stream, len).unwrap(), vec![7; len]);
        assert!(len <= stream.len() * MAX_EXPANSION);
    }

    #[test]
    fn arbitrary_and_truncated_streams_never_panic() {
        let input: Vec<u8> = b"abcabcabd".repeat(40);
        let packed = compress(&input);
        for cut in 0..packed.len() {
            assert!(decompress(&packed[..cut], input.len()).is_err());
        }
        let mut state = 7u32;
        for _ in 0..20_000 {
            let len = (state % 40) as usize;
            let stream: Vec<u8> = (0..len)
                .map(|_| {
                    state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (state >> 24) as u8
                })
                .collect();
            let _ = decompress(&stream, (state % 300) as usize);
        }
    }
}
