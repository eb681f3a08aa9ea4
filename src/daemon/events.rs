//! The event log behind `GET /api/events` (server-sent events).
//!
//! Stages publish from plain threads and must never block on a slow browser, so events
//! go into a bounded ring (the oldest fall off) and a `watch` cell carries only the
//! latest sequence number to wake the HTTP side. Every event has a sequence number, so
//! a reconnecting client (`Last-Event-ID`) gets what it missed, or is told that it lagged
//! past the ring and should re-read the session list.

use std::collections::VecDeque;
use std::sync::Mutex;

use serde::Serialize;

/// Events kept for clients that reconnect or read slowly.
pub const RING_CAPACITY: usize = 2048;

/// One event.
#[derive(Debug, Clone, Serialize)]
pub struct Event {
    pub seq: u64,
    /// `session` (state or progress changed), `frame` (a frame landed), `preview` (the
    /// live normal preview changed).
    pub kind: &'static str,
    pub session: String,
    pub data: serde_json::Value,
}

#[derive(Debug)]
struct Ring {
    next: u64,
    buf: VecDeque<Event>,
}

/// A bounded, sequence-numbered broadcast of events.
#[derive(Debug)]
pub struct EventLog {
    ring: Mutex<Ring>,
    tick: tokio::sync::watch::Sender<u64>,
}

impl Default for EventLog {
    fn default() -> Self {
        Self::new()
    }
}

impl EventLog {
    pub fn new() -> Self {
        Self {
            ring: Mutex::new(Ring {
                next: 1,
                buf: VecDeque::with_capacity(RING_CAPACITY),
            }),
            tick: tokio::sync::watch::Sender::new(0),
        }
    }

    /// Publish an event; never blocks beyond a short lock.
    pub fn publish(&self, kind: &'static str, session: &str, data: serde_json::Value) {
        let seq = {
            let mut r = self.ring.lock().unwrap_or_else(|p| p.into_inner());
            let seq = r.next;
            r.next += 1;
            if r.buf.len() == RING_CAPACITY {
                r.buf.pop_front();
            }
            r.buf.push_back(Event {
                seq,
                kind,
                session: session.to_string(),
                data,
            });
            seq
        };
        self.tick.send_replace(seq);
    }

    /// Events after `seq`, and whether some were already dropped from the ring.
    pub fn since(&self, seq: u64) -> (Vec<Event>, bool) {
        let r = self.ring.lock().unwrap_or_else(|p| p.into_inner());
        let oldest = r.buf.front().map_or(r.next, |e| e.seq);
        let lagged = seq + 1 < oldest && seq != 0;
        (r.buf.iter().filter(|e| e.seq > seq).cloned().collect(), lagged)
    }

    /// The sequence number of the newest event (0 before any).
    pub fn latest(&self) -> u64 {
        *self.tick.borrow()
    }

    /// A wake-up handle for the HTTP side.
    pub fn subscribe(&self) -> tokio::sync::watch::Receiver<u64> {
        self.tick.subscribe()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_is_bounded_and_reports_lag() {
        let log = EventLog::new();
        for i in 0..(RING_CAPACITY + 10) {
            log.publish("session", "a", serde_json::json!(i));
        }
        assert_eq!(log.latest(), (RING_CAPACITY + 10) as u64);
        let (all, lagged) = log.since(0);
        assert_eq!(all.len(), RING_CAPACITY);
        assert!(!lagged, "a fresh client has not lagged");
        let (tail, lagged) = log.since(3);
        assert!(lagged);
        assert_eq!(tail.len(), RING_CAPACITY);
        let (last, lagged) = log.since(log.latest() - 1);
        assert!(!lagged);
        assert_eq!(last.len(), 1);
    }
}
