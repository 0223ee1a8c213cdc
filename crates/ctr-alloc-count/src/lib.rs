//! # ctr-alloc-count: counting allocations per thread
//!
//! A global allocator, [`CountingAllocator`], that forwards every call to [`System`] unchanged
//! and counts the allocation calls (`alloc`, `alloc_zeroed` and `realloc`; `dealloc` is not
//! counted) made by the current thread while that thread has counting turned on. Other threads
//! (the test harness's, a simulator's, other tests') are never counted unless they opt in
//! themselves, so a count is exactly the allocations of the code under test on its thread.
//!
//! A test binary (or a `#[cfg(test)]` module) installs it with
//!
//! ```ignore
//! #[global_allocator]
//! static A: ctr_alloc_count::CountingAllocator = ctr_alloc_count::CountingAllocator;
//! ```
//!
//! and counts with one of two safe APIs:
//! - [`allocations`]: the allocations of this thread inside a closure;
//! - [`start`] / [`so_far`] / [`stop`]: a region opened and closed at separate places (probe
//!   hooks called at the start and the end of a control cycle, or a count read in between).
//!
//! Without the allocator installed, nothing is counted: every count is 0.
//!
//! ## Example
//! ```
//! #[global_allocator]
//! static A: ctr_alloc_count::CountingAllocator = ctr_alloc_count::CountingAllocator;
//!
//! fn main() {
//!     let mut buffer = Vec::with_capacity(16);
//!     let ((), n) = ctr_alloc_count::allocations(|| buffer.extend_from_slice(&[1.0_f64; 16]));
//!     assert_eq!(n, 0, "within capacity: no allocation");
//!     let (v, n) = ctr_alloc_count::allocations(|| vec![0u8; 1024]);
//!     assert_eq!((v.len(), n), (1024, 1));
//! }
//! ```
//!
//! ## Nesting
//! Each thread has one counter that only grows while counting is on.
//! - [`allocations`] nests: an inner call returns the inner allocations only, the outer call
//!   counts the inner ones too, and on return (or unwind) the thread's counting is back to what
//!   it was before the call (still on inside an outer region).
//! - [`start`] does not nest with itself: a second [`start`] restarts the region (the count
//!   starts again from 0). [`allocations`] may be used inside a [`start`]/[`stop`] region (the
//!   region includes its allocations), but [`start`] or [`stop`] must not be called inside
//!   [`allocations`] (they would move the region's mark or turn counting off early).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    // Const-initialised and without destructors: reading them from the allocator never
    // allocates, never registers a destructor, and works during thread teardown.
    /// Whether this thread's allocations are counted now.
    static ON: Cell<bool> = const { Cell::new(false) };
    /// This thread's allocations while counting was on, since the thread began (wrapping).
    static COUNT: Cell<usize> = const { Cell::new(0) };
    /// [`COUNT`] at the last [`start`].
    static MARK: Cell<usize> = const { Cell::new(0) };
}

/// Counts one allocation call if this thread is counting. Never panics (no allocator may):
/// `try_with` during thread teardown, wrapping arithmetic.
fn note() {
    let _ = ON.try_with(|on| {
        if on.get() {
            let _ = COUNT.try_with(|c| c.set(c.get().wrapping_add(1)));
        }
    });
}

/// This thread's counter.
fn total() -> usize {
    COUNT.with(Cell::get)
}

/// Turns this thread's counting on or off; returns the previous state.
fn set_on(on: bool) -> bool {
    ON.with(|o| o.replace(on))
}

/// The global allocator: [`System`]'s, counting the allocation calls of the threads that are
/// counting (see the [crate] documentation).
#[derive(Debug, Default, Clone, Copy)]
pub struct CountingAllocator;

// SAFETY: forwards every call to the system allocator unchanged (same arguments, same
// results); it only counts calls, in per-thread cells that never allocate.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: the caller's contract is `System.alloc`'s.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: the caller's contract is `System.alloc_zeroed`'s.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller's contract is `System.dealloc`'s (`ptr` came from `System`).
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: the caller's contract is `System.realloc`'s (`ptr` came from `System`).
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Restores this thread's counting state when dropped (also on unwind).
struct Restore(bool);

impl Drop for Restore {
    fn drop(&mut self) {
        set_on(self.0);
    }
}

/// Runs `f` with this thread's counting on; returns its result and the number of allocation
/// calls this thread made in it (other threads' allocations are not counted). Nests (see the
/// [crate] documentation): afterwards counting is as it was before the call.
pub fn allocations<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let before = total();
    let restore = Restore(set_on(true));
    let r = f();
    let n = total().wrapping_sub(before);
    drop(restore);
    (r, n)
}

/// Opens a counting region on this thread: turns counting on and restarts the region's count
/// from 0 (a region already open is restarted). Read it with [`so_far`], close it with
/// [`stop`].
pub fn start() {
    MARK.with(|m| m.set(total()));
    set_on(true);
}

/// The allocation calls of this thread since the last [`start`] (while counting was on).
/// Does not change the region: counting stays as it is.
pub fn so_far() -> usize {
    total().wrapping_sub(MARK.with(Cell::get))
}

/// Closes this thread's counting region: turns counting off and returns the allocation calls
/// since the last [`start`].
pub fn stop() -> usize {
    set_on(false);
    so_far()
}

/// Whether this thread's allocations are being counted now.
pub fn is_counting() -> bool {
    ON.with(Cell::get)
}

#[cfg(test)]
mod counting_tests {
    use super::*;
    use std::hint::black_box;
    use std::sync::{Arc, Barrier};

    #[global_allocator]
    static A: CountingAllocator = CountingAllocator;

    #[test]
    fn a_vec_with_capacity_is_counted() {
        let (v, n) = allocations(|| black_box(Vec::<u64>::with_capacity(10)));
        assert!(v.capacity() >= 10);
        assert!(n >= 1, "{n}");
        assert!(!is_counting());
    }

    #[test]
    fn realloc_is_counted() {
        let mut v = Vec::<u64>::with_capacity(1);
        v.push(1);
        let ((), n) = allocations(|| {
            v.reserve_exact(1000);
            black_box(&mut v);
        });
        assert_eq!(n, 1);
    }

    #[test]
    fn an_empty_region_counts_nothing() {
        let ((), n) = allocations(|| {});
        assert_eq!(n, 0);
        let (x, n) = allocations(|| black_box(3) + 4);
        assert_eq!((x, n), (7, 0));
        // deallocations are not counted
        let v = black_box(vec![1u8; 100]);
        let ((), n) = allocations(|| drop(v));
        assert_eq!(n, 0);
    }

    #[test]
    fn allocations_outside_a_region_are_not_counted() {
        let before = total();
        black_box(vec![1u8; 100]);
        assert_eq!(total(), before);
    }

    #[test]
    fn other_threads_are_not_counted() {
        // The spawn allocates on this thread: before the region. The barrier, too.
        let go = Arc::new(Barrier::new(2));
        let go2 = Arc::clone(&go);
        let other = std::thread::spawn(move || {
            go2.wait();
            // the other thread counts its own allocations, if it opts in
            let (sum, own) = allocations(|| {
                (0..100u64)
                    .map(|k| black_box(Box::new(k)))
                    .map(|b| *b)
                    .sum::<u64>()
            });
            let extra: Vec<Vec<u8>> = (0..100).map(|_| vec![0u8; 64]).collect();
            (sum, own, extra.len())
        });
        let ((sum, own, extra), n) = allocations(|| {
            go.wait();
            other.join().unwrap()
        });
        assert_eq!((sum, extra), (4950, 100));
        assert!(own >= 100, "the other thread's own count: {own}");
        assert_eq!(n, 0, "another thread's allocations counted on this one");
    }

    #[test]
    fn allocations_nest() {
        let ((inner, after), outer) = allocations(|| {
            let (v, inner) = allocations(|| black_box(vec![1u8; 10]));
            assert!(is_counting(), "the inner region turned the outer one off");
            let (w, after) = allocations(|| black_box(vec![2u8; 10]));
            black_box((v, w));
            black_box(Box::new(1));
            (inner, after)
        });
        assert_eq!((inner, after), (1, 1));
        assert_eq!(outer, 3, "the outer region counts the inner ones");
        assert!(!is_counting());
    }

    #[test]
    fn a_panic_ends_the_region() {
        let r = std::panic::catch_unwind(|| allocations::<()>(|| panic!("in the region")));
        assert!(r.is_err());
        assert!(!is_counting());
    }

    #[test]
    fn start_so_far_stop() {
        start();
        assert!(is_counting());
        assert_eq!(so_far(), 0);
        black_box(Box::new(1));
        assert_eq!(so_far(), 1);
        let (_, inner) = allocations(|| black_box(Box::new(2)));
        assert_eq!(inner, 1);
        assert!(is_counting(), "allocations inside a region keeps it open");
        assert_eq!(so_far(), 2, "the region includes the inner allocations");
        assert_eq!(stop(), 2);
        assert!(!is_counting());
        black_box(Box::new(3));
        assert_eq!(so_far(), 2, "nothing counted after stop");
        // a second start restarts the region
        start();
        black_box(Box::new(4));
        start();
        assert_eq!(so_far(), 0);
        black_box(Box::new(5));
        assert_eq!(stop(), 1);
    }
}
