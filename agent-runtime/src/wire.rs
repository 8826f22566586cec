//! What differs between a hand's and an arm's messages, for the runtime: the key expressions'
//! segment, the command and state types, and how a reply, an event and an event log are
//! written. [`HandWire`] and [`ArmWire`] are the two bodies' wires. Pure.

use std::collections::BTreeMap;

use protocol::arm::{arm_key, ArmCommand, ArmEvent, ArmEventLog, ArmKey, ArmState, FromArm};
use protocol::{
    self, Activity, AgentEvent, AgentInfo, AgentState, Command, Event, EventLog, FromAgent, VERSION,
};
use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::log::Since;
use crate::supervisor::AgentCommand;

/// One body's messages.
pub trait Wire: Send + Sync + 'static {
    /// "hand" or "arm": the segment of its key expressions (`cartesian/v1/<kind>/<name>/…`).
    const KIND: &'static str;
    type Command: AgentCommand + Serialize + DeserializeOwned + Send + 'static;
    type State: Serialize + Clone + Send + Sync + 'static;
    type Reply: Serialize + DeserializeOwned + Send + 'static;
    type Event: Serialize + DeserializeOwned + Clone + Send + 'static;
    type Log: Serialize + Send;

    /// A reply (no clock, fingerprint or agent info yet).
    fn reply(
        name: &str,
        id: &str,
        r: Result<(), String>,
        state: Option<Self::State>,
    ) -> Self::Reply;
    /// Stamps a reply with this computer's clock and, for a `status`, what the agent is.
    fn stamp(
        r: &mut Self::Reply,
        clock_s: f64,
        status: Option<(&BTreeMap<String, String>, &AgentInfo)>,
    );
    fn event(
        name: &str,
        t_s: f64,
        seq: u64,
        id: Option<String>,
        event: Event,
        clock_s: f64,
    ) -> Self::Event;
    fn log(name: &str, since: Since<Self::Event>) -> Self::Log;
    /// The state's body time, activity and readiness.
    fn view(s: &Self::State) -> (f64, Activity, bool);
    /// Stamps the state with the last event's `seq`.
    fn set_event_seq(s: &mut Self::State, seq: u64);

    // Its key expressions (built in `protocol`, the one place that knows them).
    fn alive(name: &str) -> String;
    fn cmd(name: &str) -> String;
    fn ping(name: &str) -> String;
    fn state(name: &str) -> String;
    fn event_key(name: &str) -> String;
    fn events(name: &str) -> String;
}

/// One body's wire: its types, the field its messages name it by, and its key expressions.
macro_rules! wire {
    ($(#[$doc:meta])* $wire:ident, $kind:literal, $field:ident,
     $cmd:ty, $state:ident, $reply:ident, $event:ident, $log:ident,
     keys: $alive:expr, $cmdk:expr, $ping:expr, $statek:expr, $eventk:expr, $events:expr) => {
        $(#[$doc])*
        pub struct $wire;

        impl Wire for $wire {
            const KIND: &'static str = $kind;
            type Command = $cmd;
            type State = $state;
            type Reply = $reply;
            type Event = $event;
            type Log = $log;

            fn reply(name: &str, id: &str, r: Result<(), String>, state: Option<$state>) -> $reply {
                $reply {
                    version: VERSION,
                    id: id.into(),
                    $field: name.into(),
                    ok: r.is_ok(),
                    error: r.err(),
                    state,
                    clock_s: None,
                    fingerprint: None,
                    agent: None,
                }
            }
            fn stamp(
                r: &mut $reply,
                clock_s: f64,
                status: Option<(&BTreeMap<String, String>, &AgentInfo)>,
            ) {
                r.clock_s = Some(clock_s);
                if let Some((f, a)) = status {
                    r.fingerprint = Some(f.clone());
                    r.agent = Some(a.clone());
                }
            }
            fn event(
                name: &str,
                t_s: f64,
                seq: u64,
                id: Option<String>,
                event: Event,
                clock_s: f64,
            ) -> $event {
                $event {
                    version: VERSION,
                    $field: name.into(),
                    t_s,
                    seq,
                    id,
                    event,
                    clock_s: Some(clock_s),
                }
            }
            fn log(name: &str, s: Since<$event>) -> $log {
                $log {
                    version: VERSION,
                    $field: name.into(),
                    oldest: s.oldest,
                    last: s.last,
                    events: s.events,
                }
            }
            fn view(s: &$state) -> (f64, Activity, bool) {
                (s.t_s, s.activity, s.ready)
            }
            fn set_event_seq(s: &mut $state, seq: u64) {
                s.event_seq = seq;
            }
            fn alive(name: &str) -> String {
                $alive(name)
            }
            fn cmd(name: &str) -> String {
                $cmdk(name)
            }
            fn ping(name: &str) -> String {
                $ping(name)
            }
            fn state(name: &str) -> String {
                $statek(name)
            }
            fn event_key(name: &str) -> String {
                $eventk(name)
            }
            fn events(name: &str) -> String {
                $events(name)
            }
        }
    };
}

wire!(
    /// A hand's messages (`cartesian/v1/hand/<name>/…`).
    HandWire, "hand", hand, Command, AgentState, FromAgent, AgentEvent, EventLog,
    keys: protocol::hand_alive, protocol::hand_cmd, protocol::hand_ping, protocol::hand_state,
    protocol::hand_event, protocol::hand_events
);

wire!(
    /// An arm's messages (`cartesian/v1/arm/<name>/…`).
    ArmWire, "arm", arm, ArmCommand, ArmState, FromArm, ArmEvent, ArmEventLog,
    keys: |n| arm_key(n, ArmKey::Alive), |n| arm_key(n, ArmKey::Cmd),
    |n| arm_key(n, ArmKey::Ping), |n| arm_key(n, ArmKey::State),
    |n| arm_key(n, ArmKey::Event), |n| arm_key(n, ArmKey::Events)
);
