//! A counting global allocator for "this hot path allocates nothing" tests.
//!
//! A test binary installs it with
//!
//! ```ignore
//! #[global_allocator]
//! static GLOBAL: grdc_envs::alloc_count::Counting = grdc_envs::alloc_count::Counting;
//! ```
//!
//! and compares [`count`] before and after the code under test. Counts are per thread, so
//! tests running in parallel do not disturb each other.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

/// The system allocator, counting the allocations and reallocations of each thread.
pub struct Counting;

// SAFETY: every call is forwarded unchanged to the system allocator. The count is a
// const-initialised thread-local without a destructor, so updating it neither allocates (no
// re-entry into this allocator) nor panics (`try_with`), even while a thread starts or exits.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations made by the current thread so far (0 unless [`Counting`] is installed).
pub fn count() -> u64 {
    COUNT.with(Cell::get)
}
