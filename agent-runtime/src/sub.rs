//! One way to take wire messages off a zenoh subscriber: decode each sample's payload, and
//! count and log what is not taken (a payload that does not decode, or one its taker refuses),
//! warning at most [`WARN_FIRST`] times per subscriber so that a flood of bad messages cannot
//! flood the log. A subscriber may also hand each drop to a sink of its own (the run's record,
//! the live page's count of malformed messages).
//!
//! - [`Decoded`]: an async subscriber of `T`s ([`Decoded::recv`]);
//! - [`decode`]: one sample, for callback subscribers (which run on zenoh's own threads);
//! - [`Drops`]: the count, the log and the sink, shared by both.

use std::marker::PhantomData;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use serde::de::DeserializeOwned;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Session;

/// How many drops of one subscriber are logged (all are counted).
pub const WARN_FIRST: u64 = 20;

/// Where a drop goes besides the count and the log: `(key, why)`.
pub type Sink = Box<dyn Fn(&str, &str) + Send + Sync>;

/// What one subscriber did not take.
pub struct Drops {
    what: &'static str,
    n: AtomicU64,
    sink: Option<Sink>,
}

impl std::fmt::Debug for Drops {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Drops")
            .field("what", &self.what)
            .field("n", &self.count())
            .finish()
    }
}

impl Drops {
    /// Drops of `what` (for the log, with its article: "a heartbeat", "an arm state").
    pub fn new(what: &'static str) -> Arc<Drops> {
        Arc::new(Drops {
            what,
            n: AtomicU64::new(0),
            sink: None,
        })
    }

    /// Drops that also go to `sink`.
    pub fn with_sink(what: &'static str, sink: Sink) -> Arc<Drops> {
        Arc::new(Drops {
            what,
            n: AtomicU64::new(0),
            sink: Some(sink),
        })
    }

    /// Counts a message on `key` that was not taken, and why; logs the first [`WARN_FIRST`].
    /// Returns how many this subscriber has dropped.
    pub fn note(&self, key: &str, why: &str) -> u64 {
        let n = self.n.fetch_add(1, Ordering::Relaxed) + 1;
        if n <= WARN_FIRST {
            tracing::warn!(
                "dropped {} on {key}: {why}{}",
                self.what,
                if n == WARN_FIRST {
                    " (further drops are counted, not logged)"
                } else {
                    ""
                }
            );
        }
        if let Some(sink) = &self.sink {
            sink(key, why);
        }
        n
    }

    /// How many were dropped.
    pub fn count(&self) -> u64 {
        self.n.load(Ordering::Relaxed)
    }
}

/// The message in `s`, or `None` after counting it in `drops`.
pub fn decode<T: DeserializeOwned>(s: &Sample, drops: &Drops) -> Option<T> {
    match protocol::decode::<T>(&s.payload().to_bytes()) {
        Ok(m) => Some(m),
        Err(e) => {
            drops.note(s.key_expr().as_str(), &e.to_string());
            None
        }
    }
}

/// A subscriber of `T`s.
pub struct Decoded<T> {
    sub: Subscriber<FifoChannelHandler<Sample>>,
    drops: Arc<Drops>,
    _t: PhantomData<fn() -> T>,
}

impl<T: DeserializeOwned> Decoded<T> {
    /// Subscribes to `key` on `session`.
    pub async fn declare(
        session: &Session,
        key: &str,
        drops: Arc<Drops>,
    ) -> Result<Decoded<T>, zenoh::Error> {
        let sub = session.declare_subscriber(key.to_string()).await?;
        Ok(Decoded {
            sub,
            drops,
            _t: PhantomData,
        })
    }

    /// The next message that decodes, with its key; `None` once the subscriber has ended.
    pub async fn recv(&self) -> Option<(String, T)> {
        loop {
            let s = self.sub.recv_async().await.ok()?;
            if let Some(m) = decode::<T>(&s, &self.drops) {
                return Some((s.key_expr().to_string(), m));
            }
        }
    }

    /// This subscriber's drops (to count a message its taker refuses, too).
    pub fn drops(&self) -> &Arc<Drops> {
        &self.drops
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    #[test]
    fn every_drop_is_counted_and_sunk_and_only_the_first_are_logged() {
        let seen = Arc::new(Mutex::new(vec![]));
        let s = seen.clone();
        let d = Drops::with_sink(
            "a heartbeat",
            Box::new(move |k, why| s.lock().unwrap().push(format!("{k}: {why}"))),
        );
        for i in 0..(WARN_FIRST + 5) {
            assert_eq!(d.note("k", &format!("bad {i}")), i + 1);
        }
        assert_eq!(d.count(), WARN_FIRST + 5);
        let seen = seen.lock().unwrap();
        assert_eq!(seen.len() as u64, WARN_FIRST + 5);
        assert_eq!(seen[0], "k: bad 0");
        assert_eq!(format!("{d:?}"), "Drops { what: \"a heartbeat\", n: 25 }");
    }
}
