//! `--shard i/n`: which part of the input this process handles (a Kubernetes Indexed Job pod).

use std::str::FromStr;

use super::ClientError;

/// Shard `index` of `count`: the items whose position modulo `count` is `index`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Default for Shard {
    fn default() -> Self {
        Self { index: 0, count: 1 }
    }
}

impl Shard {
    pub fn new(index: usize, count: usize) -> Result<Self, ClientError> {
        let bad = |reason: String| ClientError::BadShard {
            spec: format!("{index}/{count}"),
            reason,
        };
        if count == 0 {
            return Err(bad("the shard count must be at least 1".into()));
        }
        if index >= count {
            return Err(bad(format!("the index must be below the count {count}")));
        }
        Ok(Self { index, count })
    }

    /// Keeps every `count`-th item starting at `index`, so shards interleave along a sequence
    /// and each gets a similar mix of scans.
    pub fn select<T>(&self, items: Vec<T>) -> Vec<T> {
        items
            .into_iter()
            .enumerate()
            .filter(|(k, _)| k % self.count == self.index)
            .map(|(_, t)| t)
            .collect()
    }
}

impl FromStr for Shard {
    type Err = ClientError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |reason: &str| ClientError::BadShard {
            spec: s.to_string(),
            reason: reason.to_string(),
        };
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| bad("expected INDEX/COUNT"))?;
        let index = i
            .trim()
            .parse()
            .map_err(|_| bad("the index is not a number"))?;
        let count = n
            .trim()
            .parse()
            .map_err(|_| bad("the count is not a number"))?;
        Self::new(index, count)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_input() {
        let items: Vec<usize> = (0..10).collect();
        let mut all: Vec<usize> = (0..3)
            .flat_map(|i| Shard::new(i, 3).unwrap().select(items.clone()))
            .collect();
        assert_eq!(
            Shard::new(1, 3).unwrap().select(items.clone()),
            vec![1, 4, 7]
        );
        all.sort();
        assert_eq!(all, items);
    }

    #[test]
    fn parses_and_rejects() {
        assert_eq!(
            "2/5".parse::<Shard>().unwrap(),
            Shard { index: 2, count: 5 }
        );
        assert!("5/5".parse::<Shard>().is_err());
        assert!("0/0".parse::<Shard>().is_err());
        assert!("1".parse::<Shard>().is_err());
        assert!("a/2".parse::<Shard>().is_err());
    }
}
