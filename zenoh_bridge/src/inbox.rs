//! Where Zenoh's callbacks leave inbound samples for the bridge's main
//! thread, which owns the local publishers (iceoryx2 ports stay on the
//! thread that made them). Each route has a bounded queue
//! ([`crate::routes::inbound_queue`]): when the local side falls behind,
//! the oldest sample is dropped and counted, so memory never grows with a
//! stalled consumer and a Zenoh thread never waits on one.

use std::collections::VecDeque;
use std::sync::atomic::Ordering::Relaxed;
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::time::Duration;

use crate::routes::Route;

/// What the bridge's main thread is woken for.
#[derive(Debug)]
pub enum Event {
    /// A sample for inbound route `route` (its index).
    Sample { route: usize, bytes: Vec<u8> },
    /// A writer token appeared (`alive`) or went away, on `key`.
    Writer { key: String, alive: bool },
}

#[derive(Debug, Default)]
struct Queues {
    samples: Vec<VecDeque<Vec<u8>>>,
    writers: Vec<(String, bool)>,
}

/// The queues and the condition the main thread sleeps on.
#[derive(Debug)]
pub struct Inbox {
    queues: Mutex<Queues>,
    wake: Condvar,
    /// Per inbound route: its queue bound and counters.
    routes: Vec<(usize, Arc<Route>)>,
}

impl Inbox {
    /// One queue per inbound route, in `routes`' order.
    pub fn new(routes: Vec<(usize, Arc<Route>)>) -> Arc<Self> {
        Arc::new(Self {
            queues: Mutex::new(Queues {
                samples: vec![VecDeque::new(); routes.len()],
                writers: Vec::new(),
            }),
            wake: Condvar::new(),
            routes,
        })
    }

    /// Queues `bytes` for inbound route `route`, dropping the oldest when full.
    pub fn push_sample(&self, route: usize, bytes: Vec<u8>) {
        let mut q = self.queues.lock().unwrap_or_else(PoisonError::into_inner);
        let (bound, r) = &self.routes[route];
        let queue = &mut q.samples[route];
        if queue.len() >= *bound {
            queue.pop_front();
            r.counters.dropped.fetch_add(1, Relaxed);
        }
        queue.push_back(bytes);
        drop(q);
        self.wake.notify_one();
    }

    /// Queues a writer token's change.
    pub fn push_writer(&self, key: String, alive: bool) {
        self.queues
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .writers
            .push((key, alive));
        self.wake.notify_one();
    }

    /// Waits at most `timeout` for anything, then takes all of it: writer
    /// changes first, then the samples route by route, oldest first.
    pub fn take(&self, timeout: Duration) -> Vec<Event> {
        let q = self.queues.lock().unwrap_or_else(PoisonError::into_inner);
        let empty = |q: &Queues| q.writers.is_empty() && q.samples.iter().all(VecDeque::is_empty);
        let (mut q, _) = self
            .wake
            .wait_timeout_while(q, timeout, |q| empty(q))
            .unwrap_or_else(PoisonError::into_inner);
        let mut events: Vec<Event> = q
            .writers
            .drain(..)
            .map(|(key, alive)| Event::Writer { key, alive })
            .collect();
        for (route, queue) in q.samples.iter_mut().enumerate() {
            events.extend(queue.drain(..).map(|bytes| Event::Sample { route, bytes }));
        }
        events
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::routes::{Direction, RouteCounters};
    use common::ipc::Topic;

    fn route(topic: Topic) -> Arc<Route> {
        Arc::new(Route {
            robot: 0,
            robot_name: "r".into(),
            topic,
            direction: Direction::In,
            key: format!("deeptrack/r/{}", topic.name()),
            key_robot: "r".into(),
            counters: RouteCounters::default(),
        })
    }

    #[test]
    fn a_full_queue_drops_its_oldest_and_counts_it() {
        let weights = route(Topic::Weights);
        let scan = route(Topic::Scan);
        let inbox = Inbox::new(vec![(1, weights.clone()), (2, scan.clone())]);
        for i in 0..3u8 {
            inbox.push_sample(0, vec![i]);
            inbox.push_sample(1, vec![i]);
        }
        inbox.push_writer("deeptrack-writers/r/scan/01".into(), false);
        let events = inbox.take(Duration::ZERO);
        let samples: Vec<(usize, Vec<u8>)> = events
            .iter()
            .filter_map(|e| match e {
                Event::Sample { route, bytes } => Some((*route, bytes.clone())),
                Event::Writer { .. } => None,
            })
            .collect();
        assert!(matches!(&events[0], Event::Writer { alive: false, .. }));
        // Weights keep the newest one; the scan queue of two its newest two.
        assert_eq!(samples, vec![(0, vec![2]), (1, vec![1]), (1, vec![2])]);
        assert_eq!(weights.counters.dropped.load(Relaxed), 2);
        assert_eq!(scan.counters.dropped.load(Relaxed), 1);
        // Nothing left: the next take times out empty.
        assert!(inbox.take(Duration::from_millis(1)).is_empty());
    }
}
