//! A stable counting sort of `(value, index)` pairs into buckets, the first step of
//! sorting the segmentation's 12 M graph edges.
//!
//! One histogram and one scatter split the pairs into buckets in O(n) and in parallel;
//! the buckets are then small enough to sort each on its own, in parallel and in cache,
//! which together is several times faster than one comparison sort of the whole list.

use rayon::prelude::*;

/// Pairs `value << 32 | index` grouped by bucket: `items[starts[k]..starts[k + 1]]`
/// are the pairs in bucket k, in increasing index order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Buckets {
    pub items: Vec<u64>,
    pub starts: Vec<usize>,
}

impl Buckets {
    /// The pairs in bucket `k`.
    pub fn bucket(&self, k: usize) -> &[u64] {
        &self.items[self.starts[k]..self.starts[k + 1]]
    }

    /// Every bucket as its own mutable slice, to be sorted independently.
    pub fn split_mut(&mut self) -> Vec<&mut [u64]> {
        let mut out = Vec::with_capacity(self.levels());
        let mut rest: &mut [u64] = &mut self.items;
        for k in 0..self.starts.len() - 1 {
            let (head, tail) = rest.split_at_mut(self.starts[k + 1] - self.starts[k]);
            out.push(head);
            rest = tail;
        }
        out
    }

    pub fn levels(&self) -> usize {
        self.starts.len() - 1
    }
}

/// The pairs `(values[i], i)` in the buckets `bucket(values[i])` (`0..levels`), stable;
/// values whose bucket is `None` are left out.
pub fn bucket_by(values: &[u32], levels: usize, bucket: impl Fn(u32) -> Option<usize> + Sync) -> Buckets {
    let key = |v: u32| bucket(v).filter(|&k| k < levels);
    let counts = values
        .par_chunks(1 << 16)
        .fold(
            || vec![0usize; levels],
            |mut c, chunk| {
                for &v in chunk {
                    if let Some(k) = key(v) {
                        c[k] += 1;
                    }
                }
                c
            },
        )
        .reduce(
            || vec![0usize; levels],
            |mut a, b| {
                a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
                a
            },
        );
    let mut starts = Vec::with_capacity(levels + 1);
    let mut acc = 0usize;
    starts.push(0);
    for c in &counts {
        acc += c;
        starts.push(acc);
    }
    let mut items = vec![0u64; acc];
    // One task per contiguous range of keys, each owning its part of `items`: every task
    // reads all keys but writes only its own slice, so the scatter runs in parallel
    // without sharing.
    let tasks = rayon::current_num_threads().max(1);
    let mut bounds = vec![0usize];
    for t in 1..tasks {
        let target = acc * t / tasks;
        let k = starts.partition_point(|&s| s < target).min(levels);
        if k > *bounds.last().unwrap_or(&0) {
            bounds.push(k);
        }
    }
    bounds.push(levels);
    let mut parts: Vec<(usize, usize, &mut [u64])> = Vec::with_capacity(bounds.len());
    let mut rest: &mut [u64] = &mut items;
    for w in bounds.windows(2) {
        let (k0, k1) = (w[0], w[1]);
        let (head, tail) = rest.split_at_mut(starts[k1] - starts[k0]);
        parts.push((k0, k1, head));
        rest = tail;
    }
    parts.par_iter_mut().for_each(|(k0, k1, out)| {
        let (k0, k1) = (*k0, *k1);
        let base = starts[k0];
        let mut next: Vec<usize> = starts[k0..k1].iter().map(|s| s - base).collect();
        for (i, &v) in values.iter().enumerate() {
            if let Some(k) = key(v).filter(|k| (k0..k1).contains(k)) {
                out[next[k - k0]] = (u64::from(v) << 32) | i as u64;
                next[k - k0] += 1;
            }
        }
    });
    Buckets { items, starts }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_a_stable_comparison_sort_and_drops_unbucketed_values() {
        let values: Vec<u32> = (0..100_000u64)
            .map(|i| (i.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) as u32 % 7000)
            .collect();
        let levels = 650;
        let bucket = |v: u32| (v != 13).then_some(v as usize / 10);
        let b = bucket_by(&values, levels, bucket);
        let mut expect: Vec<u64> = (0..values.len())
            .filter(|&i| bucket(values[i]).is_some_and(|k| k < levels))
            .map(|i| (u64::from(values[i]) << 32) | i as u64)
            .collect();
        expect.sort_by_key(|&e| ((e >> 32) / 10, e as u32));
        assert_eq!(b.items, expect);
        assert_eq!(b.levels(), levels);
        for k in [0, 1, 17, 649] {
            assert!(b.bucket(k).iter().all(|&e| (e >> 32) as usize / 10 == k));
        }
        assert!(b.bucket(1).iter().all(|&e| e >> 32 != 13));
        assert!(b.items.len() < values.len());
        let mut b = b;
        let total: usize = b.split_mut().iter().map(|s| s.len()).sum();
        assert_eq!(total, b.items.len());
    }
}
