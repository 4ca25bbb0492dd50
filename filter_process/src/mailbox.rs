//! Hands validated weight snapshots from the monitor thread to the step
//! thread without a lock and without the step thread ever allocating or
//! freeing.
//!
//! Two single-pointer slots: `incoming` holds the newest snapshot not yet
//! taken (a newer one replaces it; the monitor frees the stale one), and
//! `returned` carries a consumed snapshot back so that the monitor frees it
//! (or reuses its buffers). The step thread only swaps pointers.

use std::ptr;
use std::sync::atomic::{AtomicPtr, Ordering};

pub struct Mailbox<T> {
    incoming: AtomicPtr<T>,
    returned: AtomicPtr<T>,
}

// SAFETY: the slots transfer ownership of `Box<T>`s between threads; `T: Send` suffices.
unsafe impl<T: Send> Send for Mailbox<T> {}
// SAFETY: every access goes through atomic swaps, so no two threads own one box.
unsafe impl<T: Send> Sync for Mailbox<T> {}

impl<T> Default for Mailbox<T> {
    fn default() -> Self {
        Self {
            incoming: AtomicPtr::new(ptr::null_mut()),
            returned: AtomicPtr::new(ptr::null_mut()),
        }
    }
}

fn take<T>(slot: &AtomicPtr<T>) -> Option<Box<T>> {
    let p = slot.swap(ptr::null_mut(), Ordering::AcqRel);
    // SAFETY: non-null pointers in a slot always come from `Box::into_raw`
    // and the swap made this thread their only owner.
    (!p.is_null()).then(|| unsafe { Box::from_raw(p) })
}

impl<T> Mailbox<T> {
    /// Producer: offers `item`; returns the item it replaced, if the
    /// consumer had not taken it yet (drop or reuse it).
    pub fn post(&self, item: Box<T>) -> Option<Box<T>> {
        let old = self.incoming.swap(Box::into_raw(item), Ordering::AcqRel);
        // SAFETY: as in `take`.
        (!old.is_null()).then(|| unsafe { Box::from_raw(old) })
    }

    /// Producer: a box the consumer is done with, if any.
    pub fn reclaim(&self) -> Option<Box<T>> {
        take(&self.returned)
    }

    /// Consumer: the newest posted item, if any. Pointer swap only.
    #[inline]
    pub fn take(&self) -> Option<Box<T>> {
        take(&self.incoming)
    }

    /// Consumer: hands a consumed item back without freeing it here. If the
    /// producer has not reclaimed the previous one yet, that one is handed
    /// back to the caller instead, so nothing is ever freed on this thread
    /// unless the caller chooses to.
    #[inline]
    pub fn give_back(&self, item: Box<T>) -> Option<Box<T>> {
        let old = self.returned.swap(Box::into_raw(item), Ordering::AcqRel);
        // SAFETY: as in `take`.
        (!old.is_null()).then(|| unsafe { Box::from_raw(old) })
    }
}

impl<T> Drop for Mailbox<T> {
    fn drop(&mut self) {
        drop(take(&self.incoming));
        drop(take(&self.returned));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn newest_post_wins_and_stale_ones_come_back() {
        let m = Mailbox::default();
        assert!(m.post(Box::new(1)).is_none());
        assert_eq!(m.post(Box::new(2)).as_deref(), Some(&1));
        assert_eq!(m.take().as_deref(), Some(&2));
        assert!(m.take().is_none());
    }

    #[test]
    fn given_back_items_are_reclaimed_by_the_producer() {
        let m = Mailbox::default();
        m.post(Box::new(5));
        let item = m.take().unwrap();
        assert!(m.give_back(item).is_none());
        assert_eq!(m.reclaim().as_deref(), Some(&5));
        assert!(m.reclaim().is_none());
    }

    #[test]
    fn items_cross_threads_in_order() {
        let m = std::sync::Arc::new(Mailbox::<u64>::default());
        let producer = {
            let m = m.clone();
            std::thread::spawn(move || {
                for v in 1..=10_000u64 {
                    drop(m.post(Box::new(v)));
                    drop(m.reclaim());
                }
            })
        };
        let mut last = 0;
        while last < 10_000 {
            if let Some(v) = m.take() {
                assert!(*v > last, "versions only increase");
                last = *v;
                if let Some(stale) = m.give_back(v) {
                    drop(stale);
                }
            }
        }
        producer.join().unwrap();
    }
}
