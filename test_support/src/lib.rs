//! Helpers the test suites share: allocator-call counting
//! (`assert_no_alloc`'s allocator in warn mode) and heap allocation of large
//! zeroed messages.

use std::alloc::Layout;

use assert_no_alloc::{AllocDisabler, assert_no_alloc, violation_count};

#[global_allocator]
static GLOBAL: AllocDisabler = AllocDisabler;

/// Allocator calls (allocations and frees) `f` makes on this thread: other
/// threads (the test harness, parallel tests) are not counted.
pub fn allocations_during<R>(f: impl FnOnce() -> R) -> (u32, R) {
    let before = violation_count();
    let result = assert_no_alloc(f);
    (violation_count() - before, result)
}

/// A heap `T` whose bytes are all `byte`, never touching the stack (the
/// message types are up to ~1 MB).
///
/// # Safety
/// All bytes equal to `byte` must be a valid `T` (e.g. `0` for the message
/// types, which are plain integers and floats, or any byte for
/// `MaybeUninit<T>`).
pub unsafe fn boxed_filled<T>(byte: u8) -> Box<T> {
    let layout = Layout::new::<T>();
    assert!(layout.size() > 0);
    // SAFETY: the layout is not zero-sized; the memory comes from the global
    // allocator with T's layout, as Box::from_raw requires, and the caller
    // vouches for the bit pattern.
    unsafe {
        let ptr = std::alloc::alloc(layout);
        if ptr.is_null() {
            std::alloc::handle_alloc_error(layout);
        }
        ptr.write_bytes(byte, layout.size());
        Box::from_raw(ptr.cast::<T>())
    }
}
