//! The live view's data: what the page is told ([`ViewMsg`], one closed enum), the latest of
//! everything for a page that connects late ([`Hub::snapshot`]), and the throttle that keeps a
//! browser at about 20 state updates a second per hand while no change of activity, object held
//! or fault is ever dropped. Pure except for the broadcast channel the server reads.

use std::collections::{BTreeMap, VecDeque};
use std::sync::Mutex;
use std::time::Duration;

use protocol::cell::{ArmSource, CellGeometry, CellPose};
use protocol::{AgentEvent, AgentState, RunStatus};
use serde::Serialize;

use crate::foxglove::{Out3d, Scene3d};
use tokio::sync::broadcast;

/// What the page is sent (one JSON object per Server-Sent Event).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ViewMsg {
    Status(RunStatus),
    State(Box<AgentState>),
    Event(AgentEvent),
    /// A hand's liveliness token appeared.
    Alive {
        hand: String,
    },
    /// A hand's liveliness token went away (process gone, or cut off).
    Lost {
        hand: String,
    },
    /// A message that did not parse: shown, and dropped.
    Malformed {
        key: String,
        error: String,
    },
    /// A message that parsed but was not believed (its body names another hand or run than
    /// its key, a name breaks the name rule, a status of another run): shown, counted, dropped.
    Refused {
        key: String,
        why: String,
        /// Refused so far by this view.
        count: u64,
    },
    /// What an operator did from a page (or was refused).
    Control {
        action: String,
        ok: bool,
        detail: String,
    },
    /// A replay reached the end of its record.
    ReplayEnded {
        run: String,
    },
    /// The 3D scene's bodies (a `foxglove.SceneUpdate`), when they or their colours change.
    Scene(serde_json::Value),
    /// Frames that moved (`foxglove.FrameTransforms`' list), and where the arms' joints came
    /// from when it carries them.
    Tf {
        transforms: serde_json::Value,
        #[serde(skip_serializing_if = "Option::is_none")]
        arms: Option<BTreeMap<String, ArmSource>>,
    },
    /// A run's cell geometry, heard (made into [`ViewMsg::Scene`]; never sent to pages).
    Geometry(Box<CellGeometry>),
    /// A run's cell pose, heard (made into [`ViewMsg::Tf`]; never sent to pages).
    Cell(Box<CellPose>),
    /// Bodies to draw red and labels (a refusal shown by `check --show`; never sent to pages).
    Mark {
        marked: Vec<String>,
        notes: Vec<(String, [f64; 3], String)>,
    },
}

/// Events kept for a page that connects late.
const EVENTS_KEPT: usize = 200;
/// At most one state per hand this often, unless something that matters changed.
pub const STATE_PERIOD: Duration = Duration::from_millis(50);

#[derive(Default)]
struct Latest {
    status: Option<RunStatus>,
    states: BTreeMap<String, AgentState>,
    /// When each hand's last state was forwarded, and what mattered in it.
    sent: BTreeMap<String, (Duration, String)>,
    alive: BTreeMap<String, bool>,
    events: VecDeque<ViewMsg>,
    notes: VecDeque<ViewMsg>,
    /// The run this view shows: the one it was started for, or the first it heard of.
    run: Option<String>,
    refused: u64,
    /// The 3D scene, and when the cell's frames last went out.
    scene: Scene3d,
    cell_sent: Option<Duration>,
    cell_seq: Option<u64>,
}

/// What a state carries that must never be throttled away.
fn key_of(s: &AgentState) -> String {
    format!(
        "{}|{:?}|{:?}|{:?}|{:?}|{:?}",
        s.activity, s.holding, s.fault, s.reason, s.contact, s.disabled
    )
}

/// Now as UNIX nanoseconds (the 3D messages' stamps).
fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The hub between the feeds (zenoh, a replay) and the pages.
pub struct Hub {
    latest: Mutex<Latest>,
    tx: broadcast::Sender<ViewMsg>,
}

impl Default for Hub {
    fn default() -> Self {
        Hub {
            latest: Mutex::default(),
            tx: broadcast::channel(1024).0,
        }
    }
}

impl Hub {
    /// A hub that shows only run `run`.
    pub fn for_run(run: &str) -> Hub {
        let h = Hub::default();
        h.latest.lock().unwrap_or_else(|e| e.into_inner()).run = Some(run.to_string());
        h
    }

    /// Counts a refused message and tells the pages why.
    pub fn refuse(&self, key: &str, why: String, now: Duration) {
        let count = {
            let mut l = self.latest.lock().unwrap_or_else(|e| e.into_inner());
            l.refused += 1;
            l.refused
        };
        let key: String = key.chars().take(120).collect();
        self.publish(ViewMsg::Refused { key, why, count }, now);
    }

    /// Messages refused so far.
    pub fn refused(&self) -> u64 {
        self.latest
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .refused
    }

    /// Takes a message in at `now` (any monotonic clock); returns whether it went to the pages.
    pub fn publish(&self, msg: ViewMsg, now: Duration) -> bool {
        let mut l = self.latest.lock().unwrap_or_else(|e| e.into_inner());
        let t_ns = unix_ns();
        // What the 3D scene makes of it (scene updates always go out; frames when due).
        let mut drawn: Vec<ViewMsg> = vec![];
        let keep = |outs: Vec<Out3d>, due: bool, drawn: &mut Vec<ViewMsg>| {
            for o in outs {
                match o {
                    Out3d::Scene(v) => drawn.push(ViewMsg::Scene(v)),
                    Out3d::Tf { msg, arms } if due => drawn.push(ViewMsg::Tf {
                        transforms: msg["transforms"].clone(),
                        arms,
                    }),
                    Out3d::Tf { .. } => {}
                }
            }
        };
        let mine = |l: &mut Latest, run: &str| match &l.run {
            Some(r) => r == run,
            None => {
                l.run = Some(run.to_string());
                true
            }
        };
        let forward = match &msg {
            ViewMsg::Status(s) => {
                // A view stays on its run (the one it was started for, or the first it heard
                // of); an older snapshot of it is ignored.
                if !mine(&mut l, &s.run) {
                    return false;
                }
                if let Some(old) = &l.status {
                    if s.seq < old.seq {
                        return false;
                    }
                }
                l.status = Some(s.clone());
                true
            }
            ViewMsg::Geometry(g) => {
                if !mine(&mut l, &g.run) {
                    return false;
                }
                let outs = l.scene.geometry((**g).clone(), t_ns);
                keep(outs, true, &mut drawn);
                false
            }
            ViewMsg::Cell(p) => {
                if !mine(&mut l, &p.run) {
                    return false;
                }
                // An older pose (a replayed or late message) moves nothing back.
                if l.cell_seq.is_some_and(|s| p.seq < s) {
                    return false;
                }
                l.cell_seq = Some(p.seq);
                let due = l
                    .cell_sent
                    .is_none_or(|t| now.saturating_sub(t) >= STATE_PERIOD);
                if due {
                    l.cell_sent = Some(now);
                }
                let outs = l.scene.pose((**p).clone(), t_ns);
                keep(outs, due, &mut drawn);
                false
            }
            ViewMsg::Mark { marked, notes } => {
                let outs = l.scene.mark(marked.clone(), notes.clone(), t_ns);
                keep(outs, true, &mut drawn);
                false
            }
            ViewMsg::State(s) => {
                let k = key_of(s);
                let due = match l.sent.get(&s.hand) {
                    None => true,
                    Some((t, old)) => *old != k || now.saturating_sub(*t) >= STATE_PERIOD,
                };
                l.states.insert(s.hand.clone(), (**s).clone());
                l.alive.insert(s.hand.clone(), true);
                let outs = l.scene.state(s, t_ns);
                keep(outs, due, &mut drawn);
                if due {
                    l.sent.insert(s.hand.clone(), (now, k));
                }
                due
            }
            ViewMsg::Event(_) => {
                l.events.push_back(msg.clone());
                if l.events.len() > EVENTS_KEPT {
                    l.events.pop_front();
                }
                true
            }
            ViewMsg::Alive { hand } => {
                l.alive.insert(hand.clone(), true);
                true
            }
            ViewMsg::Lost { hand } => {
                l.alive.insert(hand.clone(), false);
                let outs = l.scene.lost(hand, t_ns);
                keep(outs, true, &mut drawn);
                true
            }
            ViewMsg::Malformed { .. }
            | ViewMsg::Refused { .. }
            | ViewMsg::Control { .. }
            | ViewMsg::ReplayEnded { .. } => {
                l.notes.push_back(msg.clone());
                if l.notes.len() > 50 {
                    l.notes.pop_front();
                }
                true
            }
            // Made here, never taken in.
            ViewMsg::Scene(_) | ViewMsg::Tf { .. } => false,
        };
        drop(l);
        if forward {
            let _ = self.tx.send(msg);
        }
        for d in drawn {
            let _ = self.tx.send(d);
        }
        forward
    }

    /// Everything a page needs to draw the present: the run, each hand's last state and
    /// liveness, recent events and notes.
    pub fn snapshot(&self) -> Vec<ViewMsg> {
        let l = self.latest.lock().unwrap_or_else(|e| e.into_inner());
        let mut out: Vec<ViewMsg> = l.status.iter().cloned().map(ViewMsg::Status).collect();
        out.extend(
            l.states
                .values()
                .cloned()
                .map(|s| ViewMsg::State(Box::new(s))),
        );
        for (hand, alive) in &l.alive {
            if !alive {
                out.push(ViewMsg::Lost { hand: hand.clone() });
            }
        }
        out.extend(l.events.iter().cloned());
        out.extend(l.notes.iter().cloned());
        for o in l.scene.snapshot(unix_ns()) {
            out.push(match o {
                Out3d::Scene(v) => ViewMsg::Scene(v),
                Out3d::Tf { msg, arms } => ViewMsg::Tf {
                    transforms: msg["transforms"].clone(),
                    arms,
                },
            });
        }
        out
    }

    /// The run the view shows, if any yet.
    pub fn run(&self) -> Option<String> {
        let l = self.latest.lock().unwrap_or_else(|e| e.into_inner());
        l.run.clone()
    }

    pub fn subscribe(&self) -> broadcast::Receiver<ViewMsg> {
        self.tx.subscribe()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn state(hand: &str, t: f64) -> AgentState {
        let mut s = blank(hand);
        s.t_s = t;
        s
    }

    pub(crate) fn blank(hand: &str) -> AgentState {
        let (z, e, c) = ([0.0f64; 7], [0u16; 7], [false; 7]);
        serde_json::from_value(serde_json::json!({
            "version": 1, "hand": hand, "t_s": 0.0, "homed": true,
            "q_mm": z, "speed_mm_s": z, "effort": e, "contact": c,
            "activity": "idle"
        }))
        .unwrap()
    }

    #[test]
    fn states_are_throttled_but_a_change_of_activity_always_goes_out() {
        let hub = Hub::default();
        let ms = Duration::from_millis;
        assert!(hub.publish(ViewMsg::State(Box::new(state("left", 0.0))), ms(0)));
        assert!(!hub.publish(ViewMsg::State(Box::new(state("left", 0.02))), ms(10)));
        let mut e = state("left", 0.04);
        e.activity = protocol::Activity::Estop;
        assert!(
            hub.publish(ViewMsg::State(Box::new(e)), ms(20)),
            "a latch is never throttled"
        );
        assert!(!hub.publish(ViewMsg::State(Box::new(state_like_estop("left"))), ms(30)));
        assert!(hub.publish(ViewMsg::State(Box::new(state_like_estop("left"))), ms(80)));
        // The snapshot has the newest state even when it was not forwarded.
        assert!(hub.publish(
            ViewMsg::Lost {
                hand: "left".into()
            },
            ms(90)
        ));
        let snap = hub.snapshot();
        assert!(matches!(&snap[0], ViewMsg::State(s) if s.activity == protocol::Activity::Estop));
        assert!(matches!(&snap[1], ViewMsg::Lost { hand } if hand == "left"));
    }

    #[test]
    fn a_view_stays_on_its_run_and_counts_what_it_refuses() {
        let status = |run: &str, seq: u64| {
            let mut s: RunStatus = serde_json::from_value(serde_json::json!({
                "version": 1, "run": run, "protocol": "p", "embodiment": "e", "t_s": 0.0,
                "time_scale": 1.0, "stage": "running", "hands": [], "nodes": [], "arms": [],
                "seq": seq
            }))
            .unwrap();
            s.seq = seq;
            s
        };
        let ms = Duration::from_millis;
        // Pinned to its run: another run's status is not shown.
        let hub = Hub::for_run("r1");
        assert!(!hub.publish(ViewMsg::Status(status("r2", 1)), ms(0)));
        assert!(hub.publish(ViewMsg::Status(status("r1", 1)), ms(1)));
        assert_eq!(hub.run().as_deref(), Some("r1"));
        // Unpinned: the first run it hears of, and only that one.
        let hub = Hub::default();
        assert!(hub.publish(ViewMsg::Status(status("r2", 5)), ms(0)));
        assert!(!hub.publish(ViewMsg::Status(status("r3", 9)), ms(1)));
        assert!(
            !hub.publish(ViewMsg::Status(status("r2", 4)), ms(2)),
            "older"
        );
        assert_eq!(hub.run().as_deref(), Some("r2"));
        hub.refuse("k", "why".into(), ms(3));
        hub.refuse("k", "why".into(), ms(4));
        assert_eq!(hub.refused(), 2);
        assert!(hub
            .snapshot()
            .iter()
            .any(|m| matches!(m, ViewMsg::Refused { count: 2, .. })));
    }

    #[test]
    fn the_cell_becomes_scene_and_frame_messages_throttled_as_states_are() {
        let geometry: CellGeometry = serde_json::from_value(serde_json::json!({
            "version": 1, "run": "r1", "embodiment": "e", "workstation": "w",
            "hands": {"left": "left"}, "fixed": [],
            "bodies": [{"id": "hand/left/tip1", "frame": "hand/left/tip1", "kind": "fingertip",
                "owner": "left", "joints": [0, 1], "shape": "sphere", "diameter_m": 0.01,
                "xyz_m": [0.0, 0.0, 0.0], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]}]
        }))
        .unwrap();
        let pose = |seq: u64| -> CellPose {
            serde_json::from_value(serde_json::json!({
                "version": 1, "run": "r1", "seq": seq, "t_s": 0.0,
                "arms": {"left": {"q": [0.0], "from": "agent"}},
                "frames": [{"parent": "world", "child": "arm/left/base", "xyz_m": [0.0, 0.0, seq as f64 / 100.0],
                    "quat_xyzw": [0.0, 0.0, 0.0, 1.0]}]
            }))
            .unwrap()
        };
        let hub = Hub::for_run("r1");
        let mut rx = hub.subscribe();
        let ms = Duration::from_millis;
        let drain = |rx: &mut broadcast::Receiver<ViewMsg>| {
            let mut v = vec![];
            while let Ok(m) = rx.try_recv() {
                v.push(m);
            }
            v
        };
        assert!(!hub.publish(ViewMsg::Geometry(Box::new(geometry.clone())), ms(0)));
        let got = drain(&mut rx);
        assert!(
            got.iter().any(|m| matches!(m, ViewMsg::Scene(_))),
            "{got:?}"
        );
        assert!(
            !got.iter().any(|m| matches!(m, ViewMsg::Geometry(_))),
            "never to pages"
        );
        // The same geometry again (every 2 s) redraws nothing.
        hub.publish(ViewMsg::Geometry(Box::new(geometry)), ms(1));
        assert!(drain(&mut rx).is_empty());
        hub.publish(ViewMsg::Cell(Box::new(pose(1))), ms(10));
        let got = drain(&mut rx);
        assert!(
            got.iter().any(
                |m| matches!(m, ViewMsg::Tf { arms: Some(a), .. } if a["left"] == ArmSource::Agent)
            ),
            "{got:?}"
        );
        // Within the period: no frames; after it, frames again.
        hub.publish(ViewMsg::Cell(Box::new(pose(2))), ms(30));
        assert!(drain(&mut rx).is_empty());
        hub.publish(ViewMsg::Cell(Box::new(pose(3))), ms(70));
        assert_eq!(drain(&mut rx).len(), 1);
        // A contact on the tip's joint recolours the scene at once.
        let mut st = state("left", 0.0);
        st.contact[1] = true;
        hub.publish(ViewMsg::State(Box::new(st)), ms(71));
        let got = drain(&mut rx);
        assert!(
            got.iter().any(|m| matches!(m, ViewMsg::Scene(_))),
            "{got:?}"
        );
        // An older pose (replayed) is ignored.
        hub.publish(ViewMsg::Cell(Box::new(pose(2))), ms(300));
        assert!(drain(&mut rx).is_empty(), "an older pose moves nothing");
        // Another run's cell is not shown; a page that connects late gets the scene and frames.
        let mut other = pose(9);
        other.run = "r2".into();
        assert!(!hub.publish(ViewMsg::Cell(Box::new(other)), ms(200)));
        let snap = hub.snapshot();
        assert!(snap.iter().any(|m| matches!(m, ViewMsg::Scene(_))));
        assert!(snap
            .iter()
            .any(|m| matches!(m, ViewMsg::Tf { arms: Some(_), .. })));
    }

    fn state_like_estop(hand: &str) -> AgentState {
        let mut s = state(hand, 0.1);
        s.activity = protocol::Activity::Estop;
        s
    }
}
