//! The simulated network between the cell's processes: every message is a packet with a
//! delivery time drawn from the run's seed. Delay (a base and an exponential tail, so packets
//! reorder), loss, duplication, and partitions that cut a process off for a while and heal.
//! A partition longer than the lease also ends the liveliness each side sees of the other.

use std::collections::BinaryHeap;
use std::time::Duration;

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// A process of the cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
pub enum Proc {
    Orch,
    Hand(usize),
    Arm(usize),
    /// Someone on the network who is not the run's owner.
    Rogue,
}

/// What a packet carries (the bytes are the wire's own encoding).
#[derive(Debug, Clone)]
pub enum Payload {
    /// A query on an agent's `cmd`; the reply comes back with the same `qid`.
    Cmd {
        qid: u64,
        bytes: Vec<u8>,
    },
    Reply {
        qid: u64,
        bytes: Vec<u8>,
    },
    Heartbeat(Vec<u8>),
    EStop(Vec<u8>),
    Event(Vec<u8>),
    State(Vec<u8>),
    /// A query on an agent's event log.
    Events {
        qid: u64,
        since: u64,
    },
    EventsReply {
        qid: u64,
        bytes: Vec<u8>,
    },
    /// A run-control request, on its key.
    Control {
        key: String,
        bytes: Vec<u8>,
    },
    /// The orchestrator run's liveliness went away (seen by an agent).
    RunGone(String),
    /// An agent's liveliness went away (seen by the orchestrator).
    AgentGone(Proc),
}

#[derive(Debug, Clone)]
pub struct Packet {
    pub at: Duration,
    pub from: Proc,
    pub to: Proc,
    pub payload: Payload,
}

/// The network's character for one run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct NetSpec {
    pub base: Duration,
    /// Mean of the exponential tail.
    pub jitter: Duration,
    pub loss: f64,
    pub dup: f64,
}

impl NetSpec {
    /// A clean loopback.
    pub fn clean() -> NetSpec {
        NetSpec {
            base: Duration::from_micros(300),
            jitter: Duration::from_micros(100),
            loss: 0.0,
            dup: 0.0,
        }
    }
}

/// A process cut off from everyone from `from` for `len`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Partition {
    pub who: Proc,
    pub from: Duration,
    pub len: Duration,
}

pub struct Net {
    spec: NetSpec,
    rng: ChaCha8Rng,
    queue: BinaryHeap<std::cmp::Reverse<(Duration, u64)>>,
    packets: std::collections::HashMap<u64, Packet>,
    next: u64,
    pub partitions: Vec<Partition>,
    /// Counts, for the campaign's figures.
    pub sent: u64,
    pub lost: u64,
    pub duplicated: u64,
    pub cut: u64,
}

impl Net {
    pub fn new(spec: NetSpec, rng: ChaCha8Rng) -> Net {
        Net {
            spec,
            rng,
            queue: BinaryHeap::new(),
            packets: Default::default(),
            next: 0,
            partitions: vec![],
            sent: 0,
            lost: 0,
            duplicated: 0,
            cut: 0,
        }
    }

    /// Whether `p` is cut off at `t`.
    pub fn cut_off(&self, p: Proc, t: Duration) -> bool {
        self.partitions
            .iter()
            .any(|c| c.who == p && t >= c.from && t < c.from + c.len)
    }

    fn delay(&mut self) -> Duration {
        let u: f64 = self.rng.random_range(1e-9..1.0);
        self.spec.base + self.spec.jitter.mul_f64(-u.ln())
    }

    fn push(&mut self, p: Packet) {
        let k = self.next;
        self.next += 1;
        self.queue.push(std::cmp::Reverse((p.at, k)));
        self.packets.insert(k, p);
    }

    /// Sends `payload` at `now`. Liveliness news is never lost (it is the transport's own).
    pub fn send(&mut self, now: Duration, from: Proc, to: Proc, payload: Payload) {
        self.sent += 1;
        let news = matches!(payload, Payload::RunGone(_) | Payload::AgentGone(_));
        if !news && (self.cut_off(from, now) || self.cut_off(to, now)) {
            self.cut += 1;
            return;
        }
        if !news && self.spec.loss > 0.0 && self.rng.random_bool(self.spec.loss) {
            self.lost += 1;
            return;
        }
        let at = now + self.delay();
        if !news && self.spec.dup > 0.0 && self.rng.random_bool(self.spec.dup) {
            self.duplicated += 1;
            let again = now + self.delay();
            self.push(Packet {
                at: again,
                from,
                to,
                payload: payload.clone(),
            });
        }
        self.push(Packet {
            at,
            from,
            to,
            payload,
        });
    }

    /// Puts a packet back in flight, due at `at` (a frozen process reads it when it wakes; a
    /// partition's liveliness news is due when the lease ends).
    pub fn send_at(&mut self, at: Duration, mut p: Packet) {
        p.at = at;
        self.push(p);
    }

    /// When the next packet is due.
    pub fn next_at(&self) -> Option<Duration> {
        self.queue.peek().map(|r| r.0 .0)
    }

    /// The next delivery due for `to`, if any is in flight (a bound for its thread to run
    /// ahead to).
    pub fn next_for(&self, to: Proc) -> Option<Duration> {
        self.packets
            .values()
            .filter(|p| p.to == to)
            .map(|p| p.at)
            .min()
    }

    /// The packet due first, if it is due by `now`. A packet whose receiver is cut off when it
    /// arrives is lost.
    pub fn pop_due(&mut self, now: Duration) -> Option<Packet> {
        loop {
            let std::cmp::Reverse((at, k)) = *self.queue.peek()?;
            if at > now {
                return None;
            }
            self.queue.pop();
            let p = self.packets.remove(&k)?;
            let news = matches!(p.payload, Payload::RunGone(_) | Payload::AgentGone(_));
            if !news && (self.cut_off(p.to, at) || self.cut_off(p.from, at)) {
                self.cut += 1;
                continue;
            }
            return Some(p);
        }
    }
}
