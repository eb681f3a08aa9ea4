//! A global allocator that asks Linux for transparent huge pages on image-sized buffers.
//!
//! Every stage here allocates whole images: a 2048×1536 f32 plane is 12.6 MB, an RGBN
//! image about 100 MB, and a stack is hundreds of MB. With 4 KiB pages the first write
//! to each page is a page fault in which the kernel also zeroes the page; in the toon
//! styles that was 15% of the CPU time (perf, `exc_page_fault` and `clear_page_erms`).
//! A 2 MiB page takes one fault where 4 KiB pages take 512, and its TLB entry covers the
//! whole page.
//!
//! Most kernels (and this machine: `/sys/kernel/mm/transparent_hugepage/enabled` is
//! `madvise`) give huge pages only where the program asks for them with
//! `madvise(MADV_HUGEPAGE)`, so this allocator asks, after the system allocator has
//! returned a block of at least [`MIN_BYTES`] and before anyone writes to it. The
//! advice changes how the kernel backs the range, never its contents or validity. Small
//! blocks, and every other operating system, go to the system allocator unchanged.
//!
//! The binary and the benchmarks install it (`#[global_allocator]`); a program that
//! links the library picks its own allocator.

use std::alloc::{GlobalAlloc, Layout, System};

/// The system allocator, with huge-page advice for blocks of at least [`MIN_BYTES`].
#[derive(Debug, Clone, Copy, Default)]
pub struct HugePages;

/// Blocks smaller than this are left alone: they span at most one aligned huge page.
pub const MIN_BYTES: usize = 4 << 20;

/// The huge-page size on x86-64 and on aarch64 with 4 KiB base pages.
const HUGE_PAGE: usize = 2 << 20;

/// Advise huge pages for the aligned huge pages inside `len` bytes at `p`. Returns
/// whether any advice was given (and accepted).
pub fn advise(p: *mut u8, len: usize) -> bool {
    if p.is_null() || len < MIN_BYTES {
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

// SAFETY: every method forwards to `System` with the same arguments and returns its
// result unchanged; `advise` only gives paging advice on the block just returned.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for HugePages {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded with the caller's guarantees (non-zero size).
        let p = unsafe { System.alloc(layout) };
        advise(p, layout.size());
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: as for `alloc`. A large zeroed block is fresh, untouched pages from the
        // kernel, so the advice comes before its first fault.
        let p = unsafe { System.alloc_zeroed(layout) };
        advise(p, layout.size());
        p
    }

    unsafe fn dealloc(&self, p: *mut u8, layout: Layout) {
        // SAFETY: `p` came from `System` (through this allocator) with `layout`.
        unsafe { System.dealloc(p, layout) }
    }

    unsafe fn realloc(&self, p: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: `p` came from `System` with `layout`; the caller guarantees `new_size`.
        let q = unsafe { System.realloc(p, layout, new_size) };
        advise(q, new_size);
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Blocks of every size class come back usable: written, read back, grown (keeping
    /// their contents) and zeroed where asked.
    #[test]
    #[allow(unsafe_code)]
    fn blocks_are_usable_and_zeroed_where_asked() {
        let a = HugePages;
        for size in [16, 4096, MIN_BYTES - 1, MIN_BYTES, 3 * MIN_BYTES + 12345] {
            let layout = Layout::from_size_align(size, 64).unwrap();
            // SAFETY: non-zero sizes; every block is freed with its own layout.
            unsafe {
                let z = a.alloc_zeroed(layout);
                assert!(!z.is_null());
                assert!(std::slice::from_raw_parts(z, size).iter().all(|&b| b == 0));
                a.dealloc(z, layout);

                let p = a.alloc(layout);
                assert!(!p.is_null() && (p as usize).is_multiple_of(64));
                for i in (0..size).step_by(4093) {
                    *p.add(i) = (i % 251) as u8;
                }
                let q = a.realloc(p, layout, size * 2);
                assert!(!q.is_null());
                for i in (0..size).step_by(4093) {
                    assert_eq!(*q.add(i), (i % 251) as u8);
                }
                a.dealloc(q, Layout::from_size_align(size * 2, 64).unwrap());
            }
        }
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
