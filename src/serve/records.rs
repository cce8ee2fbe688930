//! Packed records parsed as an HTTP body's chunks arrive. Each chunk is parsed while the
//! kernel's copy of it is still in cache, and the body is never gathered into one buffer
//! first: the decode and the copy were 43% of the HTTP I/O thread's time (docs/performance.md).

use crate::cloud::{PointCloud, kitti_bin};

use super::ServeError;
use super::wire::{FileFormat, Layout};

/// The opening bytes kept for [`FileFormat::sniff`] (its longest signature is 11).
const HEAD: usize = 16;

/// Largest record: XYZI's 16 bytes.
const MAX_RECORD: usize = 16;

/// A cloud of packed records, fed its bytes in pieces; [`Self::finish`] gives what
/// [`decode_cloud`](super::wire::decode_cloud) gives for the same bytes in one piece, errors included.
pub struct RecordReader {
    layout: Layout,
    max_points: usize,
    head: Vec<u8>,
    /// A record split between two pieces: its first `carried` bytes.
    carry: [u8; MAX_RECORD],
    carried: usize,
    points: Vec<[f32; 3]>,
    intensity: Vec<[f32; 1]>,
    received: usize,
}

impl RecordReader {
    /// A reader with room for `declared` bytes of records where the length is known; no more
    /// than `max_points` are ever stored, whatever arrives.
    pub fn new(layout: Layout, max_points: usize, declared: Option<usize>) -> Self {
        let room = declared.map_or(0, |len| (len / layout.record_bytes()).min(max_points));
        Self {
            layout,
            max_points,
            head: Vec::with_capacity(HEAD),
            carry: [0; MAX_RECORD],
            carried: 0,
            points: Vec::with_capacity(room),
            intensity: Vec::with_capacity(if layout == Layout::Xyzi { room } else { 0 }),
            received: 0,
        }
    }

    /// Parses the next piece of the body.
    pub fn push(&mut self, mut bytes: &[u8]) {
        self.received += bytes.len();
        let take = (HEAD - self.head.len()).min(bytes.len());
        self.head.extend_from_slice(&bytes[..take]);
        let record = self.layout.record_bytes();
        if self.carried > 0 {
            let fill = (record - self.carried).min(bytes.len());
            self.carry[self.carried..self.carried + fill].copy_from_slice(&bytes[..fill]);
            self.carried += fill;
            bytes = &bytes[fill..];
            if self.carried < record {
                return;
            }
            let carry = self.carry;
            self.carried = 0;
            self.parse(&carry[..record]);
        }
        let whole = bytes.len() / record * record;
        self.parse(&bytes[..whole]);
        let rest = &bytes[whole..];
        self.carry[..rest.len()].copy_from_slice(rest);
        self.carried = rest.len();
    }

    /// Whole records, as long as the cloud is within its point limit (past it, it is refused
    /// at the end, and nothing more is stored).
    fn parse(&mut self, records: &[u8]) {
        let n = records.len() / self.layout.record_bytes();
        if self.points.len() + n > self.max_points {
            return;
        }
        match self.layout {
            Layout::Xyzi => {
                kitti_bin::extend_records::<16, 1>(records, &mut self.points, &mut self.intensity)
            }
            Layout::Xyz => {
                let mut none = Vec::new();
                kitti_bin::extend_records::<12, 0>(records, &mut self.points, &mut none);
            }
        }
    }

    /// The cloud, or the refusal `decode_cloud` gives the same bytes, naming `field`.
    pub fn finish(self, field: &str) -> Result<PointCloud, ServeError> {
        if let Some(found) = FileFormat::sniff(&self.head) {
            return Err(found.sent_as_records(field));
        }
        self.layout
            .check_len(self.received, self.max_points, field)?;
        debug_assert_eq!(
            self.points.len() * self.layout.record_bytes(),
            self.received
        );
        Ok(PointCloud {
            points: self.points,
            intensity: (self.layout == Layout::Xyzi)
                .then(|| self.intensity.into_iter().map(|[v]| v).collect()),
        })
    }
}

/// `decode_cloud` through a [`RecordReader`] fed `bytes` in pieces of `piece` bytes (the
/// equivalence the tests hold the reader to).
#[cfg(test)]
fn read_in_pieces(
    bytes: &[u8],
    piece: usize,
    layout: Layout,
    max_points: usize,
) -> Result<PointCloud, ServeError> {
    let mut reader = RecordReader::new(layout, max_points, Some(bytes.len()));
    for chunk in bytes.chunks(piece.max(1)) {
        reader.push(chunk);
    }
    reader.finish("body")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::serve::wire::decode_cloud;
    use rand::{Rng, SeedableRng};

    /// A cloud's bits, so NaN payloads among random bytes compare too.
    type Bits = (Vec<[u32; 3]>, Option<Vec<u32>>);
    fn bits(c: Result<PointCloud, ServeError>) -> Result<Bits, ServeError> {
        c.map(|c| {
            let points = c.points.iter().map(|p| p.map(f32::to_bits)).collect();
            let intensity = c.intensity.map(|v| v.iter().map(|x| x.to_bits()).collect());
            (points, intensity)
        })
    }

    fn random_records(n: usize, layout: Layout, seed: u64) -> Vec<u8> {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        (0..n * layout.record_bytes())
            .map(|_| rng.random::<u8>())
            .collect()
    }

    #[test]
    fn any_cut_into_pieces_reads_as_the_whole() {
        for layout in [Layout::Xyzi, Layout::Xyz] {
            let bytes = random_records(37, layout, 5);
            let whole = bits(decode_cloud(&bytes, layout, 100, "body"));
            assert_eq!(whole.as_ref().unwrap().0.len(), 37);
            // every piece size up to past two records, so every split of a record occurs
            for piece in 1..=2 * layout.record_bytes() + 3 {
                assert_eq!(
                    bits(read_in_pieces(&bytes, piece, layout, 100)),
                    whole,
                    "{layout:?} in pieces of {piece}"
                );
            }
            // pieces of uneven sizes, as a socket delivers them
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
            let mut reader = RecordReader::new(layout, 100, None);
            let mut at = 0;
            while at < bytes.len() {
                let end = (at + rng.random_range(0..40)).min(bytes.len());
                reader.push(&bytes[at..end]);
                at = end;
            }
            assert_eq!(bits(reader.finish("body")), whole);
        }
    }

    #[test]
    fn refusals_are_those_of_the_whole_body() {
        let ok = random_records(10, Layout::Xyzi, 3);
        let pcd = b"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n".repeat(3);
        let cases: Vec<(Vec<u8>, usize)> = vec![
            // not a whole number of records
            (ok[..ok.len() - 5].to_vec(), 100),
            // more points than the limit
            (ok.clone(), 9),
            // a file sent as records, whatever its length
            (pcd.clone(), 100),
            (pcd[..48].to_vec(), 1),
            (b"ply\nformat ascii 1.0\n".to_vec(), 100),
            (Vec::new(), 100),
        ];
        let mut refused = 0;
        for (bytes, max) in cases {
            let whole = bits(decode_cloud(&bytes, Layout::Xyzi, max, "body"));
            refused += usize::from(whole.is_err());
            for piece in [1, 3, 7, 16, 1000] {
                assert_eq!(
                    bits(read_in_pieces(&bytes, piece, Layout::Xyzi, max)),
                    whole,
                    "{} bytes, max {max}, pieces of {piece}",
                    bytes.len()
                );
            }
        }
        assert_eq!(refused, 5, "all but the empty body are refused");
    }

    #[test]
    fn a_cloud_past_its_limit_stores_nothing_more() {
        let bytes = random_records(50, Layout::Xyz, 8);
        let mut reader = RecordReader::new(Layout::Xyz, 20, None);
        for chunk in bytes.chunks(100) {
            reader.push(chunk);
        }
        assert!(reader.points.len() <= 20, "{}", reader.points.len());
        assert_eq!(
            reader.finish("body").unwrap_err().reason(),
            "too_many_points"
        );
        // room is taken from a declared length only up to the limit
        let reader = RecordReader::new(Layout::Xyzi, 20, Some(16 << 30));
        assert!(reader.points.capacity() < 1000);
    }
}
