//! Allocator-call counting and heap-filled messages.

use std::alloc::Layout;
use std::sync::Once;

use assert_no_alloc::{assert_no_alloc, violation_count};

/// Allocator calls (allocations and frees) `f` makes on this thread: other
/// threads (the test harness, parallel tests) are not counted.
///
/// # Panics
/// If the test binary did not install the counting allocator
/// ([`crate::count_allocations!`]): every count would then be 0, and a test
/// that asserts "no allocation" would pass without checking anything.
pub fn allocations_during<R>(f: impl FnOnce() -> R) -> (u32, R) {
    static INSTALLED: Once = Once::new();
    INSTALLED.call_once(|| {
        let before = violation_count();
        assert_no_alloc(|| drop(std::hint::black_box(Box::new(0u64))));
        assert!(
            violation_count() > before,
            "the counting allocator is not installed: add `test_support::count_allocations!();` to this test binary"
        );
    });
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
