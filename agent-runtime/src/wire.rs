//! What differs between a hand's and an arm's messages, for the runtime: the key expressions'
//! segment, the command and state types, and how a reply, an event and an event log are
//! written. [`HandWire`] and [`ArmWire`] are the two bodies' wires. Pure.

use std::collections::BTreeMap;

use serde::de::DeserializeOwned;
use serde::Serialize;
use tasks::protocol::arm::{self, ArmCommand, ArmEvent, ArmEventLog, ArmState, FromArm};
use tasks::protocol::{
    self, Activity, AgentEvent, AgentInfo, AgentState, Command, Event, EventLog, FromAgent, VERSION,
};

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

    // Its key expressions (built in `tasks::protocol`, the one place that knows them).
    fn alive(name: &str) -> String;
    fn cmd(name: &str) -> String;
    fn ping(name: &str) -> String;
    fn state(name: &str) -> String;
    fn event_key(name: &str) -> String;
    fn events(name: &str) -> String;
}

/// A hand's messages (`cartesian/v1/hand/<name>/…`).
pub struct HandWire;

impl Wire for HandWire {
    const KIND: &'static str = "hand";
    type Command = Command;
    type State = AgentState;
    type Reply = FromAgent;
    type Event = AgentEvent;
    type Log = EventLog;

    fn reply(name: &str, id: &str, r: Result<(), String>, state: Option<AgentState>) -> FromAgent {
        FromAgent {
            version: VERSION,
            id: id.into(),
            hand: name.into(),
            ok: r.is_ok(),
            error: r.err(),
            state,
            clock_s: None,
            fingerprint: None,
            agent: None,
        }
    }
    fn stamp(
        r: &mut FromAgent,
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
    ) -> AgentEvent {
        AgentEvent {
            version: VERSION,
            hand: name.into(),
            t_s,
            seq,
            id,
            event,
            clock_s: Some(clock_s),
        }
    }
    fn log(name: &str, s: Since<AgentEvent>) -> EventLog {
        EventLog {
            version: VERSION,
            hand: name.into(),
            oldest: s.oldest,
            last: s.last,
            events: s.events,
        }
    }
    fn view(s: &AgentState) -> (f64, Activity, bool) {
        (s.t_s, s.activity, s.ready)
    }
    fn set_event_seq(s: &mut AgentState, seq: u64) {
        s.event_seq = seq;
    }
    fn alive(name: &str) -> String {
        protocol::hand_alive(name)
    }
    fn cmd(name: &str) -> String {
        protocol::hand_cmd(name)
    }
    fn ping(name: &str) -> String {
        protocol::hand_ping(name)
    }
    fn state(name: &str) -> String {
        protocol::hand_state(name)
    }
    fn event_key(name: &str) -> String {
        protocol::hand_event(name)
    }
    fn events(name: &str) -> String {
        protocol::hand_events(name)
    }
}

/// An arm's messages (`cartesian/v1/arm/<name>/…`).
pub struct ArmWire;

impl Wire for ArmWire {
    const KIND: &'static str = "arm";
    type Command = ArmCommand;
    type State = ArmState;
    type Reply = FromArm;
    type Event = ArmEvent;
    type Log = ArmEventLog;

    fn reply(name: &str, id: &str, r: Result<(), String>, state: Option<ArmState>) -> FromArm {
        FromArm {
            version: VERSION,
            id: id.into(),
            arm: name.into(),
            ok: r.is_ok(),
            error: r.err(),
            state,
            clock_s: None,
            fingerprint: None,
            agent: None,
        }
    }
    fn stamp(
        r: &mut FromArm,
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
    ) -> ArmEvent {
        ArmEvent {
            version: VERSION,
            arm: name.into(),
            t_s,
            seq,
            id,
            event,
            clock_s: Some(clock_s),
        }
    }
    fn log(name: &str, s: Since<ArmEvent>) -> ArmEventLog {
        ArmEventLog {
            version: VERSION,
            arm: name.into(),
            oldest: s.oldest,
            last: s.last,
            events: s.events,
        }
    }
    fn view(s: &ArmState) -> (f64, Activity, bool) {
        (s.t_s, s.activity, s.ready)
    }
    fn set_event_seq(s: &mut ArmState, seq: u64) {
        s.event_seq = seq;
    }
    fn alive(name: &str) -> String {
        arm::arm_alive(name)
    }
    fn cmd(name: &str) -> String {
        arm::arm_cmd(name)
    }
    fn ping(name: &str) -> String {
        arm::arm_ping(name)
    }
    fn state(name: &str) -> String {
        arm::arm_state(name)
    }
    fn event_key(name: &str) -> String {
        arm::arm_event(name)
    }
    fn events(name: &str) -> String {
        arm::arm_events(name)
    }
}
