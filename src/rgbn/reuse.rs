//! Image-sized scratch buffers kept from one filter call to the next.
//!
//! Fresh memory costs a page fault and the kernel's zeroing for every 4 KiB page: on the
//! station that was a fifth of a filter's time, and the daemon and every style sheet
//! filter images of one size again and again. A pool keeps released buffers up to a
//! byte cap (the oldest go first) and hands one back only for the exact same length, so
//! a caller always gets either a buffer of the size it asked for or an empty one.

use std::sync::{Mutex, PoisonError};

/// Image-sized f32 buffers shared by the filters (guides, neighbour distances, padded
/// planes). A buffer is handed back only for its exact length, so users cannot mix up.
pub static FLOATS: Pool<f32> = Pool::new(512 << 20);

/// A kept f32 buffer of `len` elements (stale contents), or a zeroed new one.
pub fn floats(len: usize) -> Vec<f32> {
    FLOATS.take_or(len, 0.0)
}

/// Released buffers of `T`, at most `cap_bytes` of them.
#[derive(Debug)]
pub struct Pool<T> {
    kept: Mutex<Vec<Vec<T>>>,
    cap_bytes: usize,
}

impl<T> Pool<T> {
    pub const fn new(cap_bytes: usize) -> Self {
        Self {
            kept: Mutex::new(Vec::new()),
            cap_bytes,
        }
    }

    /// A kept buffer of exactly `len` elements (stale contents), or an empty one.
    pub fn take(&self, len: usize) -> Vec<T> {
        let mut kept = self.kept.lock().unwrap_or_else(PoisonError::into_inner);
        kept.iter()
            .position(|v| v.len() == len)
            .map_or_else(Vec::new, |i| kept.swap_remove(i))
    }

    /// [`Pool::take`], or a new buffer of `len` copies of `fill` when none is kept.
    pub fn take_or(&self, len: usize, fill: T) -> Vec<T>
    where
        T: Clone,
    {
        let v = self.take(len);
        if v.len() == len {
            v
        } else {
            vec![fill; len]
        }
    }

    /// Keep `v` for a later [`Pool::take`].
    pub fn keep(&self, v: Vec<T>) {
        if v.is_empty() {
            return;
        }
        let mut kept = self.kept.lock().unwrap_or_else(PoisonError::into_inner);
        kept.push(v);
        while kept.iter().map(|k| k.len() * std::mem::size_of::<T>()).sum::<usize>() > self.cap_bytes {
            kept.remove(0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hands_back_only_exact_lengths_within_the_cap() {
        let pool: Pool<u32> = Pool::new(100 * 4);
        pool.keep(vec![7; 60]);
        assert!(pool.take(50).is_empty());
        let v = pool.take(60);
        assert_eq!(v.len(), 60);
        assert!(pool.take(60).is_empty());
        pool.keep(v);
        // Over the cap: the oldest goes.
        pool.keep(vec![1; 50]);
        assert!(pool.take(60).is_empty());
        assert_eq!(pool.take(50), vec![1; 50]);
        assert_eq!(pool.take_or(3, 9), vec![9; 3]);
    }
}
