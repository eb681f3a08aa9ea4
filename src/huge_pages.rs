//! A global allocator that backs image-sized buffers with transparent huge pages.
//!
//! Every stage here allocates whole images: a 2048×1536 f32 plane is 12.6 MB, an RGBN
//! image about 100 MB, and a stack is hundreds of MB. With 4 KiB pages the first write
//! to each page is a page fault in which the kernel also zeroes the page; in the toon
//! styles that was 15% of the CPU time (perf, `exc_page_fault` and `clear_page_erms`).
//! A 2 MiB page takes one fault where 4 KiB pages take 512, and its TLB entry covers the
//! whole page. On this machine a first touch runs at 8.5–9 GB/s with huge pages and at
//! 1.1 GB/s without (memset of the same memory afterwards: 18 GB/s).
//!
//! Most kernels (and this machine: `/sys/kernel/mm/transparent_hugepage/enabled` is
//! `madvise`) give huge pages only where the program asks for them with
//! `madvise(MADV_HUGEPAGE)`, and only for whole aligned 2 MiB pages inside the mapping.
//! Advising the blocks the system allocator returns is not enough: their unaligned head
//! and tail (up to 2 MiB each) and every block under 4 MiB stay in small pages. At
//! 1024×768 that is a fifth of the RGBN output (mask, inliers, confidence), and
//! faulting it costs a fifth of `ls`'s CPU time.
//!
//! So on Linux a block of at least [`MAP_BYTES`] is mapped here, on its own, in whole
//! huge pages advised before anyone writes to it. The block starts a few KiB into its
//! first page, staggered from block to block so that frames read side by side do not
//! share cache sets. A fresh anonymous mapping is zero, so a zeroed block costs nothing
//! more; a freed mapping is kept for the next block of its length ([`KEEP_BYTES`]).
//! Smaller blocks, larger alignments, and every other operating system go to the system
//! allocator unchanged.
//!
//! The binary and the benchmarks install it (`#[global_allocator]`); a program that
//! links the library picks its own allocator.

use std::alloc::{GlobalAlloc, Layout, System};

/// The system allocator, with blocks of at least [`MAP_BYTES`] mapped in huge pages.
#[derive(Debug, Clone, Copy, Default)]
pub struct HugePages;

/// Blocks from this size up are mapped in whole huge pages. Rounding up wastes less
/// than the block itself, and one huge-page fault (about 230 µs here) costs what 63
/// small-page faults do, so a block that is touched past its first quarter MiB gains.
pub const MAP_BYTES: usize = 1 << 20;

/// The huge-page size on x86-64 and on aarch64 with 4 KiB base pages.
pub const HUGE_PAGE: usize = 2 << 20;

/// Whether a block of `size` bytes aligned to `align` is mapped here (decided by the
/// layout alone, so that `dealloc` and `realloc` find the same answer as `alloc` did).
fn mapped(size: usize, align: usize) -> bool {
    cfg!(target_os = "linux") && size >= MAP_BYTES && align <= HUGE_PAGE
}

/// A block's mapped length: whole huge pages.
fn map_len(size: usize) -> usize {
    size.div_ceil(HUGE_PAGE) * HUGE_PAGE
}

/// Advise huge pages for the aligned huge pages inside `len` bytes at `p`. Returns
/// whether any advice was given (and accepted).
pub fn advise(p: *mut u8, len: usize) -> bool {
    if p.is_null() {
        return false;
    }
    let start = (p as usize).div_ceil(HUGE_PAGE) * HUGE_PAGE;
    let end = (p as usize + len) / HUGE_PAGE * HUGE_PAGE;
    if end <= start {
        return false;
    }
    #[cfg(target_os = "linux")]
    {
        // SAFETY: [start, end) lies inside the block of `len` bytes at `p`, which the
        // caller owns. MADV_HUGEPAGE only sets the kernel's paging policy for the range:
        // it does not change, move or free the memory, and it fails harmlessly (EINVAL)
        // where huge pages are not supported.
        #[allow(unsafe_code)]
        let rc = unsafe { libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_HUGEPAGE) };
        rc == 0
    }
    #[cfg(not(target_os = "linux"))]
    {
        false
    }
}

/// Block starts are staggered by this many bytes from one block to the next, over
/// [`COLOURS`] positions: blocks that start on a huge page all map to the same cache sets,
/// and a solver reads 8 to 48 frames at the same pixel offset. 4096 + 64 puts the
/// staggered starts in different sets of an L1 (4 KiB per way), of an L2 (64 KiB per
/// way) and of an L3 (2 MiB per way) alike.
const COLOUR_BYTES: usize = 4096 + 64;
const COLOURS: usize = 16;

/// The next block's stagger: a multiple of [`COLOUR_BYTES`], or 0 for blocks aligned
/// to more than 64 bytes (which are rare and keep their huge-page start).
fn colour(align: usize) -> usize {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    if align > 64 {
        return 0;
    }
    NEXT.fetch_add(1, Ordering::Relaxed) % COLOURS * COLOUR_BYTES
}

/// A block's offset from the start of its mapping, which is the huge page below it.
fn offset(p: *mut u8) -> usize {
    p as usize % HUGE_PAGE
}

/// A fresh zeroed block of `size` bytes, `off` bytes into a mapping of
/// `len = map_len(off + size)` bytes that starts on a huge page, advised; null when the
/// kernel refuses.
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
fn map(size: usize, off: usize, len: usize) -> *mut u8 {
    // Map one huge page more than needed, then give back the head and tail around the
    // aligned range.
    let Some(over) = len.checked_add(HUGE_PAGE) else {
        return std::ptr::null_mut();
    };
    // SAFETY: an anonymous private mapping at an address of the kernel's choosing
    // touches no existing memory.
    let raw = unsafe {
        libc::mmap(
            std::ptr::null_mut(),
            over,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
            -1,
            0,
        )
    };
    if raw == libc::MAP_FAILED {
        return std::ptr::null_mut();
    }
    let base = raw as usize;
    let start = base.div_ceil(HUGE_PAGE) * HUGE_PAGE;
    let head = start - base;
    let tail = over - head - len;
    // SAFETY: the head [base, start) and the tail [start + len, base + over) are parts
    // of the mapping just made, which nothing else has seen; the block keeps the rest.
    unsafe {
        if head > 0 {
            libc::munmap(raw, head);
        }
        if tail > 0 {
            libc::munmap((start + len) as *mut libc::c_void, tail);
        }
    }
    // A last page the block covers less than half of stays in small pages: a frame of
    // exactly nine huge pages, staggered, would otherwise hold a tenth whole (96 MB of
    // resident memory over a 48-light stack).
    let end = off + size;
    let partial = end % HUGE_PAGE;
    let huge = if partial == 0 || partial >= HUGE_PAGE / 2 {
        len
    } else {
        end - partial
    };
    advise(start as *mut u8, huge);
    (start + off) as *mut u8
}

#[cfg(not(target_os = "linux"))]
fn map(_size: usize, _off: usize, _len: usize) -> *mut u8 {
    std::ptr::null_mut()
}

/// Give back a block of `size` bytes from [`map`].
#[allow(unsafe_code)]
fn unmap(p: *mut u8, size: usize) {
    let off = offset(p);
    #[cfg(target_os = "linux")]
    // SAFETY: `p` lies `off` bytes into a live mapping of `map_len(off + size)` bytes
    // from `map`, which its owner gives up here.
    unsafe {
        libc::munmap(p.wrapping_sub(off).cast(), map_len(off + size));
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (off, size);
}

/// Freed mappings are kept for the next block of the same length, up to this many bytes
/// in all: a fresh mapping faults and is zeroed page by page (at 8.5–9 GB/s here), a
/// kept one is cleared with a memset (18 GB/s) only where the caller asks for zeroes.
/// The styles allocate and free planes of the same few sizes all the time; before
/// mappings were kept, `rgbn render --style all` at 1024×768 spent twice the system time
/// (1.0 s against 0.5 s) of the system allocator, which reuses its heap below 32 MiB.
pub const KEEP_BYTES: usize = 128 << 20;
const KEEP_SLOTS: usize = 16;

/// The kept mappings: start (on a huge page) and length, `(0, 0)` for an empty slot.
struct Kept {
    slots: [(usize, usize); KEEP_SLOTS],
    bytes: usize,
}

static KEPT: std::sync::Mutex<Kept> = std::sync::Mutex::new(Kept {
    slots: [(0, 0); KEEP_SLOTS],
    bytes: 0,
});

fn kept() -> std::sync::MutexGuard<'static, Kept> {
    KEPT.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// A kept mapping of exactly `len` bytes, taken out of the cache.
fn take_kept(len: usize) -> Option<usize> {
    let mut k = kept();
    let i = k.slots.iter().position(|&(base, l)| base != 0 && l == len)?;
    let (base, _) = k.slots[i];
    k.slots[i] = (0, 0);
    k.bytes -= len;
    Some(base)
}

/// Keep a freed mapping for reuse if there is room; whether it was kept.
fn keep(base: usize, len: usize) -> bool {
    let mut k = kept();
    if k.bytes + len > KEEP_BYTES {
        return false;
    }
    let Some(i) = k.slots.iter().position(|&(b, _)| b == 0) else {
        return false;
    };
    k.slots[i] = (base, len);
    k.bytes += len;
    true
}

/// A block of `size` bytes for [`GlobalAlloc`], zeroed if `zero`: a kept mapping of the
/// right length if there is one, else a fresh one.
#[allow(unsafe_code)]
fn block(size: usize, align: usize, zero: bool) -> *mut u8 {
    let off = colour(align);
    let Some(len) = off.checked_add(size).map(map_len) else {
        return std::ptr::null_mut();
    };
    if let Some(base) = take_kept(len) {
        let p = (base + off) as *mut u8;
        if zero {
            // SAFETY: [p, p + size) lies inside the kept mapping of `len` bytes at
            // `base` (off + size <= len), which this allocation now owns alone.
            unsafe { std::ptr::write_bytes(p, 0, size) };
        }
        return p;
    }
    map(size, off, len)
}

// SAFETY: a small block is the system allocator's, with its layout. A large one lies
// `off` bytes (less than a huge page, and a multiple of its alignment) into a private
// mapping of `map_len(off + size)` bytes that starts on a huge page, is zero when fresh
// (and cleared when reused from the kept ones, if asked), and is kept or unmapped
// exactly once by `dealloc` or by a `realloc` that moves it; a kept mapping belongs to
// no block until `block` takes it out of the cache. `mapped` decides from the layout
// alone which kind a block is.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for HugePages {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if mapped(layout.size(), layout.align()) {
            return block(layout.size(), layout.align(), false);
        }
        // SAFETY: forwarded with the caller's guarantees (non-zero size).
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if mapped(layout.size(), layout.align()) {
            return block(layout.size(), layout.align(), true);
        }
        // SAFETY: as for `alloc`.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, p: *mut u8, layout: Layout) {
        if mapped(layout.size(), layout.align()) {
            let off = offset(p);
            if !keep(p as usize - off, map_len(off + layout.size())) {
                unmap(p, layout.size());
            }
            return;
        }
        // SAFETY: `p` came from `System` (through this allocator) with `layout`.
        unsafe { System.dealloc(p, layout) }
    }

    unsafe fn realloc(&self, p: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let align = layout.align();
        let (was, will) = (mapped(layout.size(), align), mapped(new_size, align));
        if !was && !will {
            // SAFETY: `p` came from `System` with `layout`; the caller guarantees `new_size`.
            return unsafe { System.realloc(p, layout, new_size) };
        }
        if was && will && map_len(offset(p) + layout.size()) == map_len(offset(p) + new_size) {
            return p;
        }
        // SAFETY: the caller guarantees `new_size` is non-zero and fits `align`.
        let new_layout = unsafe { Layout::from_size_align_unchecked(new_size, align) };
        // SAFETY: as for `alloc`.
        let q = unsafe { self.alloc(new_layout) };
        if !q.is_null() {
            // SAFETY: both blocks are live, distinct, and at least this long.
            unsafe {
                std::ptr::copy_nonoverlapping(p, q, layout.size().min(new_size));
                self.dealloc(p, layout);
            }
        }
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Blocks of every size class come back usable: written, read back, grown and
    /// shrunk across the classes (keeping their contents) and zeroed where asked.
    #[test]
    #[allow(unsafe_code)]
    fn blocks_are_usable_and_zeroed_where_asked() {
        let a = HugePages;
        let sizes = [16, 4096, MAP_BYTES - 1, MAP_BYTES, HUGE_PAGE, 3 * MAP_BYTES + 12345];
        for size in sizes {
            for new_size in [size * 2, size / 2 + 1, size + 1] {
                let layout = Layout::from_size_align(size, 64).unwrap();
                // SAFETY: non-zero sizes; every block is freed with its own layout.
                unsafe {
                    let z = a.alloc_zeroed(layout);
                    assert!(!z.is_null());
                    assert!(std::slice::from_raw_parts(z, size).iter().all(|&b| b == 0));
                    a.dealloc(z, layout);

                    let p = a.alloc(layout);
                    assert!(!p.is_null() && (p as usize).is_multiple_of(64));
                    if cfg!(target_os = "linux") && size >= MAP_BYTES {
                        assert!(
                            offset(p) < COLOURS * COLOUR_BYTES,
                            "{size} bytes start {} into their page",
                            offset(p)
                        );
                    }
                    for i in (0..size).step_by(4093).chain([size - 1]) {
                        *p.add(i) = (i % 251) as u8;
                    }
                    let q = a.realloc(p, layout, new_size);
                    assert!(!q.is_null() && (q as usize).is_multiple_of(64));
                    for i in (0..size.min(new_size)).step_by(4093) {
                        assert_eq!(*q.add(i), (i % 251) as u8, "{size} → {new_size} at {i}");
                    }
                    *q.add(new_size - 1) = 7;
                    a.dealloc(q, Layout::from_size_align(new_size, 64).unwrap());
                }
            }
        }
    }

    /// Large blocks allocated one after another start in different cache sets, and a
    /// block aligned to more than 64 bytes starts on its huge page.
    #[test]
    #[allow(unsafe_code)]
    fn large_blocks_are_staggered() {
        if !cfg!(target_os = "linux") {
            return;
        }
        let a = HugePages;
        let layout = Layout::from_size_align(MAP_BYTES, 8).unwrap();
        // SAFETY: non-zero sizes; every block is freed with its own layout.
        let starts: Vec<*mut u8> = (0..COLOURS).map(|_| unsafe { a.alloc(layout) }).collect();
        let mut sets: Vec<usize> = starts.iter().map(|&p| p as usize % (64 << 10) / 64).collect();
        sets.sort_unstable();
        sets.dedup();
        // Other tests' blocks may take colours in between: most must still differ.
        assert!(
            sets.len() >= COLOURS / 2,
            "{} distinct L2 sets of {COLOURS}",
            sets.len()
        );
        for p in starts {
            // SAFETY: allocated above with `layout`.
            unsafe { a.dealloc(p, layout) };
        }
        let big = Layout::from_size_align(MAP_BYTES, 4096).unwrap();
        // SAFETY: as above.
        unsafe {
            let p = a.alloc(big);
            assert_eq!(offset(p), 0);
            a.dealloc(p, big);
        }
    }

    /// A freed large block is kept and comes back (to an allocation of the same
    /// length) cleared where zeroes are asked for.
    #[test]
    #[allow(unsafe_code)]
    fn kept_blocks_come_back_zeroed_where_asked() {
        if !cfg!(target_os = "linux") {
            return;
        }
        let a = HugePages;
        let layout = Layout::from_size_align(3 * MAP_BYTES + 100, 8).unwrap();
        let mut reused = 0;
        for _ in 0..KEEP_SLOTS + 2 {
            // SAFETY: non-zero sizes; every block is freed with its own layout.
            unsafe {
                let p = a.alloc(layout);
                assert!(!p.is_null());
                std::ptr::write_bytes(p, 0xa5, layout.size());
                a.dealloc(p, layout);
                // A kept mapping comes back as it was left (a fresh one is zero), unless
                // another test's block of that length took it in between. The byte read
                // is mapped memory this allocator hands out, written or zero either way.
                let q = a.alloc(layout);
                reused += usize::from(*q.add(layout.size() / 2) == 0xa5);
                a.dealloc(q, layout);
                let z = a.alloc_zeroed(layout);
                assert!(std::slice::from_raw_parts(z, layout.size()).iter().all(|&b| b == 0));
                a.dealloc(z, layout);
            }
        }
        assert!(reused > 0, "no freed mapping was reused");
        assert!(kept().bytes <= KEEP_BYTES);
    }

    #[test]
    fn small_or_unaligned_ranges_get_no_advice() {
        assert!(!advise(std::ptr::null_mut(), 64 << 20));
        let mut v = vec![0u8; 1 << 20];
        assert!(!advise(v.as_mut_ptr(), v.len()));
    }

    /// Where the kernel says it has transparent huge pages, a large block is advised
    /// (elsewhere the advice may or may not be taken, and nothing depends on it).
    #[test]
    fn large_blocks_are_advised_where_the_kernel_has_huge_pages() {
        let thp = std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled")
            .map(|s| !s.contains("[never]"))
            .unwrap_or(false);
        let mut v = vec![0u8; 16 << 20];
        let advised = advise(v.as_mut_ptr(), v.len());
        if cfg!(target_os = "linux") && thp {
            assert!(advised, "madvise(MADV_HUGEPAGE) refused on a 16 MiB block");
        }
        if !cfg!(target_os = "linux") {
            assert!(!advised);
        }
    }
}
