/// A map from a voxel cell's three indices to a slot number, by open addressing with linear
/// probing: one 16-byte entry a cell, so a probe is one cache line. With hashbrown and aHash in
/// its place the whole voxel grid of a raw KITTI scan took 2.18-2.58 ms against 1.71-2.10 ms.
/// The hash is seeded per table, so a cloud cannot be built in advance to make every cell collide.
pub(super) struct CellTable {
    entries: Vec<Entry>,
    len: usize,
    seed: u64,
}

#[derive(Clone, Copy)]
struct Entry {
    key: [i32; 3],
    /// `EMPTY` where no cell is stored.
    slot: u32,
}

const EMPTY: u32 = u32::MAX;

impl CellTable {
    /// A table that holds `expected` cells before it first grows.
    pub(super) fn with_capacity(expected: usize) -> Self {
        Self {
            entries: empty_entries(capacity_for(expected)),
            len: 0,
            seed: rand::random::<u64>(),
        }
    }

    /// The slot of `key`, or `new_slot()` stored as its slot when `key` is new.
    #[inline]
    pub(super) fn slot_or_insert(&mut self, key: [i32; 3], new_slot: impl FnOnce() -> u32) -> u32 {
        let mask = self.entries.len() - 1;
        let mut i = self.hash(key) as usize & mask;
        loop {
            let e = self.entries[i];
            if e.slot == EMPTY {
                break;
            }
            if e.key == key {
                return e.slot;
            }
            i = (i + 1) & mask;
        }
        let slot = new_slot();
        debug_assert_ne!(slot, EMPTY);
        self.entries[i] = Entry { key, slot };
        self.len += 1;
        // Kept at most half full, so a probe stays short.
        if 2 * self.len > self.entries.len() {
            self.grow();
        }
        slot
    }

    #[inline]
    fn hash(&self, key: [i32; 3]) -> u64 {
        // One folded 64x64->128 multiply (as wyhash and ahash do) mixes all 96 bits.
        let a = (key[0] as u32 as u64 | (key[1] as u32 as u64) << 32) ^ self.seed;
        let b = (key[2] as u32 as u64) ^ self.seed.rotate_left(32) ^ 0x9e37_79b9_7f4a_7c15;
        let m = u128::from(a) * u128::from(b);
        (m as u64) ^ (m >> 64) as u64
    }

    fn grow(&mut self) {
        let grown = empty_entries(2 * self.entries.len());
        let old = std::mem::replace(&mut self.entries, grown);
        let mask = self.entries.len() - 1;
        for e in old.into_iter().filter(|e| e.slot != EMPTY) {
            let mut i = self.hash(e.key) as usize & mask;
            while self.entries[i].slot != EMPTY {
                i = (i + 1) & mask;
            }
            self.entries[i] = e;
        }
    }
}

fn capacity_for(expected: usize) -> usize {
    (2 * expected).max(16).next_power_of_two()
}

fn empty_entries(n: usize) -> Vec<Entry> {
    vec![
        Entry {
            key: [0; 3],
            slot: EMPTY,
        };
        n
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;
    use std::collections::HashMap;

    #[test]
    fn agrees_with_a_hash_map_through_growth_and_extreme_keys() {
        let mut rng = rand_pcg::Pcg64Mcg::new(3);
        let mut table = CellTable::with_capacity(4);
        let mut reference: HashMap<[i32; 3], u32> = HashMap::new();
        let extremes = [i32::MIN, i32::MAX, 0, -1, 1];
        for n in 0..50_000u32 {
            let key = if n % 7 == 0 {
                [0, 1, 2].map(|_| extremes[rng.random_range(0..extremes.len())])
            } else {
                // a small range, so most keys come back many times
                [0, 1, 2].map(|_| rng.random_range(-40..40))
            };
            let next = reference.len() as u32;
            let want = *reference.entry(key).or_insert(next);
            let got = table.slot_or_insert(key, || next);
            assert_eq!(got, want, "{key:?}");
        }
        assert_eq!(table.len, reference.len());
        assert!(table.entries.len() >= 2 * table.len);
    }

    #[test]
    fn keys_differing_in_one_index_stay_apart() {
        let mut table = CellTable::with_capacity(1);
        for (n, key) in [[0, 0, 0], [0, 0, 1], [0, 1, 0], [1, 0, 0], [-1, -1, -1]]
            .into_iter()
            .enumerate()
        {
            assert_eq!(table.slot_or_insert(key, || n as u32), n as u32);
        }
        assert_eq!(table.slot_or_insert([0, 1, 0], || 99), 2);
    }
}
