//! The process's allocator: the system's, except that in the offline solvers (`solve`,
//! `render`, `stimuli`) image-sized blocks (2 MiB and up) are mapped on their own and
//! offered to the kernel for transparent huge pages.
//!
//! Why: a command that solves one 1920×1080 RGB image touches about 200 MB of fresh
//! memory once; in 4 KiB pages that is ~50,000 page faults, a third of `accom solve`'s
//! CPU time. In 2 MiB pages it is ~100 (docs/benchmarks.md has the side-by-side figures).
//! The advice takes effect only where the kernel's THP mode is `madvise` or `always`.
//! Every other command keeps the system allocator for every block: a session's frame
//! loop reuses its large buffers through glibc's heap, and a huge-page fault may compact
//! memory first, a pause a frame loop should not meet.
//!
//! Which allocator owns a large block is decided once per process, before the first
//! large block: [`enable`] switches to mappings only while no large block has come from
//! the system; the first large block allocated before that settles on the system for
//! good. So `dealloc` always knows, from the layout and that one setting, who made a
//! block.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU8, Ordering};

/// Blocks at least this large (a quarter of a 1080p f32 plane) are the large ones.
const LARGE_BYTES: usize = 2 << 20;
/// The huge-page size on x86-64 (and aarch64 with 4 KiB base pages).
const HUGE_PAGE_BYTES: usize = 2 << 20;

/// Who makes large blocks: not decided yet, the system (for good), or mappings (for good).
const UNDECIDED: u8 = 0;
const SYSTEM: u8 = 1;
const MAPPED: u8 = 2;
static LARGE_BLOCKS: AtomicU8 = AtomicU8::new(UNDECIDED);

/// Maps large blocks on huge pages from now on, if no large block has been allocated
/// yet (call it first thing in a command; later it changes nothing).
pub(super) fn enable() {
    let _ = LARGE_BLOCKS.compare_exchange(UNDECIDED, MAPPED, Ordering::AcqRel, Ordering::Acquire);
}

/// Whether a large block allocated now is mapped; settles on the system if undecided.
fn large_blocks_mapped() -> bool {
    match LARGE_BLOCKS.compare_exchange(UNDECIDED, SYSTEM, Ordering::AcqRel, Ordering::Acquire) {
        Ok(_) => false,
        Err(state) => state == MAPPED,
    }
}

pub(super) struct LargeBlocksMapped;

#[global_allocator]
static ALLOCATOR: LargeBlocksMapped = LargeBlocksMapped;

/// The mapping length of a large block, if `layout` is one: its size rounded up to whole
/// huge pages.
fn mapped_len(layout: Layout) -> Option<usize> {
    if layout.size() < LARGE_BYTES || layout.align() > HUGE_PAGE_BYTES {
        return None;
    }
    layout.size().checked_next_multiple_of(HUGE_PAGE_BYTES)
}

/// A fresh (zeroed) mapping of `len` bytes aligned to a huge page, or null.
fn map(len: usize) -> *mut u8 {
    let Some(reserved) = len.checked_add(HUGE_PAGE_BYTES) else {
        return std::ptr::null_mut();
    };
    // SAFETY: an anonymous private mapping at an address of the kernel's choosing; no
    // existing memory is touched. The unaligned head and the tail of the reservation
    // are unmapped at once, leaving exactly `len` bytes at an aligned address.
    unsafe {
        let start = libc::mmap(
            std::ptr::null_mut(),
            reserved,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
            -1,
            0,
        );
        if start == libc::MAP_FAILED {
            return std::ptr::null_mut();
        }
        let start = start as usize;
        let aligned = start.next_multiple_of(HUGE_PAGE_BYTES);
        if aligned > start {
            libc::munmap(start as *mut libc::c_void, aligned - start);
        }
        let tail = start + reserved - (aligned + len);
        if tail > 0 {
            libc::munmap((aligned + len) as *mut libc::c_void, tail);
        }
        // Advice only: refused (THP off, an old kernel), it changes nothing.
        libc::madvise(aligned as *mut libc::c_void, len, libc::MADV_HUGEPAGE);
        aligned as *mut u8
    }
}

// SAFETY: a block is a mapping exactly when `mapped_len(layout)` is Some and large
// blocks are mapped (`LARGE_BLOCKS` is MAPPED, which it became before any large block was
// allocated and never leaves); every other block is the system's, every call for it
// forwarded to `System` unchanged. A mapping of `mapped_len(layout)` bytes is made by
// `map`, aligned to 2 MiB (at least the layout's alignment, which `mapped_len` checks)
// and zeroed by the kernel; `dealloc`, given the same layout, unmaps the same length
// once. The default `realloc` goes through these.
unsafe impl GlobalAlloc for LargeBlocksMapped {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        match mapped_len(layout).filter(|_| large_blocks_mapped()) {
            Some(len) => map(len),
            // SAFETY: forwarded with the caller's own guarantees.
            None => unsafe { System.alloc(layout) },
        }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        match mapped_len(layout).filter(|_| large_blocks_mapped()) {
            // A fresh anonymous mapping is zero already: no pass over its pages.
            Some(len) => map(len),
            // SAFETY: forwarded with the caller's own guarantees.
            None => unsafe { System.alloc_zeroed(layout) },
        }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        let mapped = LARGE_BLOCKS.load(Ordering::Acquire) == MAPPED;
        match mapped_len(layout).filter(|_| mapped) {
            // SAFETY: `ptr` is a mapping of `len` bytes that `map` made for this layout;
            // the caller gives it back once and never touches it again.
            Some(len) => unsafe {
                libc::munmap(ptr as *mut libc::c_void, len);
            },
            // SAFETY: `ptr` came from `System` with this layout.
            None => unsafe { System.dealloc(ptr, layout) },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn large_blocks_are_mapped_aligned_zeroed_and_freed_once_enabled_before_the_first() {
        assert_eq!(mapped_len(Layout::from_size_align(4096, 8).unwrap()), None);
        let layout = Layout::from_size_align(LARGE_BYTES + 1, 64).unwrap();
        assert_eq!(mapped_len(layout), Some(2 * HUGE_PAGE_BYTES));
        assert_eq!(
            mapped_len(Layout::from_size_align(LARGE_BYTES, 4 * HUGE_PAGE_BYTES).unwrap()),
            None
        );
        // This test binary's other tests may have settled the choice already (a large
        // block from the system first); either way every block is freed by its maker.
        enable();
        let mapped = LARGE_BLOCKS.load(Ordering::Acquire) == MAPPED;
        let mut v = vec![0u32; (LARGE_BYTES + 12345) / 4];
        if mapped {
            assert_eq!(v.as_ptr() as usize % HUGE_PAGE_BYTES, 0);
        }
        assert!(v.iter().all(|&x| x == 0));
        v.iter_mut().enumerate().for_each(|(i, x)| *x = i as u32);
        v.resize(v.len() * 3, 7);
        assert_eq!((v[1000], v[v.len() - 1]), (1000, 7));
        v.truncate(10);
        v.shrink_to_fit();
        assert_eq!(v[9], 9);
        // Once settled, the choice stays.
        enable();
        assert_eq!(LARGE_BLOCKS.load(Ordering::Acquire) == MAPPED, mapped);
    }
}
