//! The cell in Foxglove's terms (pure): a run's frames as `foxglove.FrameTransforms` and its
//! bodies as `foxglove.SceneUpdate`, coloured by what the hands and the bench say ([`Look`]:
//! contact, holding, fault, e-stop, objects in hands, liquid volumes as labels). The live page
//! draws exactly these messages; `run.mcap` carries them for Foxglove's 3D panel.
//!
//! The JSON Schemas are Foxglove's own (the `@foxglove/schemas` npm package, pinned in
//! `orchestrator/web/package-lock.json`, read at build time).

use std::collections::BTreeMap;

use protocol::cell::{ArmSource, Body, BodyKind, CellGeometry, CellPose, Frame, Shape};
use protocol::{Activity, AgentState};
use serde_json::{json, Value};

/// Foxglove's JSON Schema of `foxglove.FrameTransforms`.
pub const FRAME_TRANSFORMS_SCHEMA: &str =
    include_str!(concat!(env!("OUT_DIR"), "/foxglove/FrameTransforms.json"));
/// Foxglove's JSON Schema of `foxglove.SceneUpdate`.
pub const SCENE_UPDATE_SCHEMA: &str =
    include_str!(concat!(env!("OUT_DIR"), "/foxglove/SceneUpdate.json"));
pub const FRAME_TRANSFORMS: &str = "foxglove.FrameTransforms";
pub const SCENE_UPDATE: &str = "foxglove.SceneUpdate";

/// What a hand shows.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HandLook {
    pub contact: [bool; tasks::JOINT_COUNT],
    pub holding: Option<String>,
    pub fault: bool,
    pub estop: bool,
    /// Its agent went away (its liveliness token, or its states stopped).
    pub lost: bool,
}

impl HandLook {
    pub fn of(s: &AgentState) -> HandLook {
        HandLook {
            contact: s.contact,
            holding: s.holding.clone(),
            fault: s.fault.is_some() || s.activity == Activity::Fault,
            estop: s.activity == Activity::Estop,
            lost: false,
        }
    }
}

/// Everything that colours or labels the scene.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Look {
    pub hands: BTreeMap<String, HandLook>,
    /// Object → the arm holding it.
    pub held: BTreeMap<String, String>,
    /// Volumes (µL) rounded to 0.1 µL, so a label changes only when it would read differently.
    pub vessels_ul: BTreeMap<String, i64>,
    pub pipettes_ul: BTreeMap<String, i64>,
    /// Bodies drawn red (ids, or id prefixes ending in `/`): a refusal's colliding bodies.
    pub marked: Vec<String>,
    /// Labels of their own: (frame, position in it, text).
    pub notes: Vec<(String, [f64; 3], String)>,
}

/// Whether `id` is one of `marked` (itself, or under a prefix ending in `/`).
fn is_marked(marked: &[String], id: &str) -> bool {
    marked
        .iter()
        .any(|m| m == id || (m.ends_with('/') && id.starts_with(m.as_str())))
}

/// The body ids (as [`Look::marked`] prefixes) of a collision model's body.
pub fn marks_of(geom: &CellGeometry, b: &arm_adapters::collision::Body) -> String {
    use arm_adapters::collision::Body as B;
    match b {
        B::Link { arm, link } => format!("arm/{arm}/link{link}/"),
        B::Hand { arm } => format!(
            "hand/{}/",
            geom.hands.get(arm).map_or(arm.as_str(), String::as_str)
        ),
        B::Held { object, .. } => format!("object/{object}/"),
        B::Fixed(n) => format!("fixed/{n}/"),
        B::Bench => "bench".into(),
    }
}

impl Look {
    /// Takes the bench's part of the look from a cell pose.
    pub fn bench(&mut self, p: &CellPose) {
        let r = |m: &BTreeMap<String, f64>| {
            m.iter()
                .map(|(k, v)| (k.clone(), (v * 10.0).round() as i64))
                .collect()
        };
        self.held = p.held.clone();
        self.vessels_ul = r(&p.vessels_ul);
        self.pipettes_ul = r(&p.pipettes_ul);
    }
}

/// A Foxglove time from nanoseconds.
pub fn time(t_ns: u64) -> Value {
    json!({"sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000})
}

fn pose(xyz: &[f64; 3], q: &[f64; 4]) -> Value {
    json!({
        "position": {"x": xyz[0], "y": xyz[1], "z": xyz[2]},
        "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]},
    })
}

/// `frames` as a `foxglove.FrameTransforms` message.
pub fn transforms(t_ns: u64, frames: &[Frame]) -> Value {
    let ts = time(t_ns);
    let list: Vec<Value> = frames
        .iter()
        .map(|f| {
            json!({
                "timestamp": ts,
                "parent_frame_id": f.parent,
                "child_frame_id": f.child,
                "translation": {"x": f.xyz_m[0], "y": f.xyz_m[1], "z": f.xyz_m[2]},
                "rotation": {"x": f.quat_xyzw[0], "y": f.quat_xyzw[1], "z": f.quat_xyzw[2], "w": f.quat_xyzw[3]},
            })
        })
        .collect();
    json!({ "transforms": list })
}

/// Colours (r, g, b, a).
pub mod colour {
    pub const BENCH: [f64; 4] = [0.84, 0.78, 0.63, 1.0];
    pub const HOLDER: [f64; 4] = [0.55, 0.55, 0.6, 0.8];
    pub const FIXED: [f64; 4] = [0.75, 0.75, 0.8, 0.6];
    pub const LINK: [f64; 4] = [0.58, 0.64, 0.72, 1.0];
    pub const GRIPPER: [f64; 4] = [0.28, 0.33, 0.41, 1.0];
    pub const PART: [f64; 4] = [0.38, 0.65, 0.98, 0.9];
    pub const MOUTH: [f64; 4] = [0.05, 0.65, 0.91, 1.0];
    pub const TIP: [f64; 4] = [0.97, 0.98, 0.99, 1.0];
    pub const CONTACT: [f64; 4] = [0.96, 0.62, 0.04, 1.0];
    pub const HOLDING: [f64; 4] = [0.13, 0.77, 0.37, 1.0];
    pub const FAULT: [f64; 4] = [0.94, 0.27, 0.27, 1.0];
    pub const ESTOP: [f64; 4] = [0.85, 0.27, 0.94, 1.0];
    pub const LOST: [f64; 4] = [0.6, 0.6, 0.6, 0.35];
    pub const TEXT: [f64; 4] = [0.07, 0.09, 0.15, 1.0];
}

/// A body's colour under `look`: e-stop, then fault, then holding, then contact.
pub fn colour_of(b: &Body, geom: &CellGeometry, look: &Look) -> [f64; 4] {
    if is_marked(&look.marked, &b.id) {
        return colour::FAULT;
    }
    let hand_of_arm = |arm: &str| geom.hands.get(arm).and_then(|h| look.hands.get(h));
    let state = |h: Option<&HandLook>, base: [f64; 4], touch: bool| match h {
        Some(h) if h.lost => colour::LOST,
        Some(h) if h.estop => colour::ESTOP,
        Some(h) if h.fault => colour::FAULT,
        Some(h) if touch && h.holding.is_some() && b.joints.iter().any(|j| h.contact[*j]) => {
            colour::HOLDING
        }
        Some(h) if touch && b.joints.iter().any(|j| h.contact[*j]) => colour::CONTACT,
        _ => base,
    };
    match b.kind {
        BodyKind::Bench => colour::BENCH,
        BodyKind::Holder => colour::HOLDER,
        BodyKind::Fixed => colour::FIXED,
        BodyKind::Link => {
            let h = hand_of_arm(&b.owner);
            match h {
                Some(h) if h.estop || h.fault || h.lost => state(Some(h), colour::LINK, false),
                _ => colour::LINK,
            }
        }
        BodyKind::Gripper | BodyKind::Fingertip => {
            state(look.hands.get(&b.owner), colour::GRIPPER, true)
        }
        BodyKind::Part => {
            if look.held.contains_key(&b.owner) {
                colour::HOLDING
            } else {
                colour::PART
            }
        }
        BodyKind::Tip => colour::TIP,
        BodyKind::Mouth => colour::MOUTH,
    }
}

fn rgba(c: [f64; 4]) -> Value {
    json!({"r": c[0], "g": c[1], "b": c[2], "a": c[3]})
}

fn entity(t: &Value, frame: &str, id: &str, kind: &str, owner: &str) -> Value {
    json!({
        "timestamp": t, "frame_id": frame, "id": id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": true,
        "metadata": [{"key": "kind", "value": kind}, {"key": "owner", "value": owner}],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [], "triangles": [],
        "texts": [], "models": [],
    })
}

fn text(xyz: [f64; 3], s: String) -> Value {
    json!({
        "pose": pose(&xyz, &[0.0, 0.0, 0.0, 1.0]), "billboard": true, "font_size": 14.0,
        "scale_invariant": true, "color": rgba(colour::TEXT), "text": s,
    })
}

fn kind_name(k: BodyKind) -> &'static str {
    match k {
        BodyKind::Bench => "bench",
        BodyKind::Holder => "holder",
        BodyKind::Fixed => "fixed",
        BodyKind::Link => "link",
        BodyKind::Gripper => "gripper",
        BodyKind::Fingertip => "fingertip",
        BodyKind::Part => "part",
        BodyKind::Tip => "tip",
        BodyKind::Mouth => "mouth",
    }
}

/// Every body of `geom` as a `foxglove.SceneUpdate` entity (one per body, named by its id),
/// coloured by `look`, with a label per hand, per vessel mouth and per pipette tip.
pub fn scene_update(t_ns: u64, geom: &CellGeometry, look: &Look) -> Value {
    let t = time(t_ns);
    let mut entities = Vec::with_capacity(geom.bodies.len() + 8);
    for b in &geom.bodies {
        let mut e = entity(&t, &b.frame, &b.id, kind_name(b.kind), &b.owner);
        let c = rgba(colour_of(b, geom, look));
        let p = pose(&b.xyz_m, &b.quat_xyzw);
        let (list, prim) = match b.shape {
            Shape::Box { size_m } => (
                "cubes",
                json!({"pose": p, "size": {"x": size_m[0], "y": size_m[1], "z": size_m[2]}, "color": c}),
            ),
            Shape::Cylinder {
                diameter_m,
                height_m,
            } => (
                "cylinders",
                json!({"pose": p, "size": {"x": diameter_m, "y": diameter_m, "z": height_m},
                       "bottom_scale": 1.0, "top_scale": 1.0, "color": c}),
            ),
            Shape::Sphere { diameter_m } => (
                "spheres",
                json!({"pose": p, "size": {"x": diameter_m, "y": diameter_m, "z": diameter_m}, "color": c}),
            ),
        };
        if let Some(a) = e[list].as_array_mut() {
            a.push(prim);
        }
        if b.kind == BodyKind::Mouth {
            if let Some(v) = look.vessels_ul.get(&b.owner) {
                let up = [b.xyz_m[0], b.xyz_m[1], b.xyz_m[2] + 0.03];
                if let Some(a) = e["texts"].as_array_mut() {
                    a.push(text(up, format!("{}: {:.1} µL", b.owner, *v as f64 / 10.0)));
                }
            }
        }
        if b.kind == BodyKind::Tip && b.id.ends_with("/tip_end") {
            if let Some(v) = look.pipettes_ul.get(&b.owner) {
                let below = [b.xyz_m[0] + 0.02, b.xyz_m[1], b.xyz_m[2]];
                if let Some(a) = e["texts"].as_array_mut() {
                    a.push(text(below, format!("tip: {:.1} µL", *v as f64 / 10.0)));
                }
            }
        }
        entities.push(e);
    }
    for (arm, hand) in &geom.hands {
        let frame = cell_world::scene::hand_frame(hand);
        let mut e = entity(&t, &frame, &format!("{frame}/label"), "label", hand);
        let planned = look.held.iter().find(|(_, a)| *a == arm).map(|(o, _)| o);
        let what = match (look.hands.get(hand), planned) {
            (None, Some(o)) => format!("no state; the plan has it holding {o}"),
            (None, None) => "no state".to_string(),
            (Some(h), _) => match h {
                h if h.lost => "LOST".into(),
                h if h.estop => "E-STOP".into(),
                h if h.fault => "FAULT".into(),
                HandLook {
                    holding: Some(o), ..
                } => format!("holding {o}"),
                _ => "free".into(),
            },
        };
        if let Some(a) = e["texts"].as_array_mut() {
            a.push(text([0.0, 0.0, 0.09], format!("{hand} on {arm}: {what}")));
        }
        entities.push(e);
    }
    for (i, (frame, xyz, note)) in look.notes.iter().enumerate() {
        let mut e = entity(&t, frame, &format!("note/{i}"), "label", "");
        if let Some(a) = e["texts"].as_array_mut() {
            a.push(text(*xyz, note.clone()));
        }
        entities.push(e);
    }
    json!({ "deletions": [], "entities": entities })
}

/// What [`Scene3d`] says to draw.
#[derive(Debug, Clone, PartialEq)]
pub enum Out3d {
    /// A `foxglove.SceneUpdate`.
    Scene(Value),
    /// A `foxglove.FrameTransforms`, and where the arms' joints came from when it carries them.
    Tf {
        msg: Value,
        arms: Option<BTreeMap<String, ArmSource>>,
    },
}

/// The 3D scene of one run, from its geometry, its cell poses and its hands' states (pure):
/// the live view and `run.mcap` both turn what they hear into Foxglove messages with it. A
/// scene update goes out when the geometry comes or the look changes; transforms with every
/// pose and every hand state it is given (the caller throttles).
#[derive(Debug, Default)]
pub struct Scene3d {
    geometry: Option<CellGeometry>,
    pose: Option<CellPose>,
    hands: BTreeMap<String, [f64; tasks::JOINT_COUNT]>,
    look: Look,
    drawn: Option<Look>,
    /// Each entity as last sent (its timestamp aside).
    sent: BTreeMap<String, Value>,
}

impl Scene3d {
    /// A scene update of the entities that changed since the last one (all of them after a
    /// new geometry): Foxglove replaces entities by id, so the rest stay as they were.
    fn scene_if_changed(&mut self, t_ns: u64, out: &mut Vec<Out3d>) {
        let Some(g) = &self.geometry else { return };
        if self.drawn.as_ref() == Some(&self.look) {
            return;
        }
        let mut full = scene_update(t_ns, g, &self.look);
        let changed: Vec<Value> = full["entities"]
            .as_array_mut()
            .map(std::mem::take)
            .unwrap_or_default()
            .into_iter()
            .filter(|e| {
                let id = e["id"].as_str().unwrap_or("").to_string();
                let mut bare = e.clone();
                bare["timestamp"] = Value::Null;
                let same = self.sent.get(&id) == Some(&bare);
                self.sent.insert(id, bare);
                !same
            })
            .collect();
        self.drawn = Some(self.look.clone());
        if !changed.is_empty() {
            out.push(Out3d::Scene(
                json!({ "deletions": [], "entities": changed }),
            ));
        }
    }

    fn pose_tf(&self, t_ns: u64) -> Option<Out3d> {
        let p = self.pose.as_ref()?;
        let mut frames = self
            .geometry
            .as_ref()
            .map(|g| g.fixed.clone())
            .unwrap_or_default();
        frames.extend(p.frames.iter().cloned());
        Some(Out3d::Tf {
            msg: transforms(t_ns, &frames),
            arms: Some(p.arms.iter().map(|(a, p)| (a.clone(), p.from)).collect()),
        })
    }

    /// A run's geometry (again, every few seconds: only a different one redraws).
    pub fn geometry(&mut self, g: CellGeometry, t_ns: u64) -> Vec<Out3d> {
        if self.geometry.as_ref() == Some(&g) {
            return vec![];
        }
        let fixed = transforms(t_ns, &g.fixed);
        self.geometry = Some(g);
        self.drawn = None;
        self.sent.clear();
        let mut out = vec![Out3d::Tf {
            msg: fixed,
            arms: None,
        }];
        self.scene_if_changed(t_ns, &mut out);
        out
    }

    /// The cell's moving frames.
    pub fn pose(&mut self, p: CellPose, t_ns: u64) -> Vec<Out3d> {
        self.look.bench(&p);
        self.pose = Some(p);
        let mut out = vec![];
        self.scene_if_changed(t_ns, &mut out);
        out.extend(self.pose_tf(t_ns));
        out
    }

    /// A hand's state: its fingertip frames, and its look.
    pub fn state(&mut self, s: &AgentState, t_ns: u64) -> Vec<Out3d> {
        self.hands.insert(s.hand.clone(), s.q_mm);
        self.look.hands.insert(s.hand.clone(), HandLook::of(s));
        let mut out = vec![];
        self.scene_if_changed(t_ns, &mut out);
        out.push(Out3d::Tf {
            msg: transforms(t_ns, &cell_world::scene::hand_frames(&s.hand, &s.q_mm)),
            arms: None,
        });
        out
    }

    /// Bodies to draw red and labels of their own (a refusal shown).
    pub fn mark(
        &mut self,
        marked: Vec<String>,
        notes: Vec<(String, [f64; 3], String)>,
        t_ns: u64,
    ) -> Vec<Out3d> {
        self.look.marked = marked;
        self.look.notes = notes;
        let mut out = vec![];
        self.scene_if_changed(t_ns, &mut out);
        out
    }

    /// A hand's agent went away: the hand is drawn as lost until a state comes again.
    pub fn lost(&mut self, hand: &str, t_ns: u64) -> Vec<Out3d> {
        self.look.hands.entry(hand.to_string()).or_default().lost = true;
        let mut out = vec![];
        self.scene_if_changed(t_ns, &mut out);
        out
    }

    /// Everything, for a page that connects now: the scene and every frame.
    pub fn snapshot(&self, t_ns: u64) -> Vec<Out3d> {
        let Some(g) = &self.geometry else {
            return vec![];
        };
        let mut out = vec![Out3d::Scene(scene_update(t_ns, g, &self.look))];
        out.push(Out3d::Tf {
            msg: transforms(t_ns, &g.fixed),
            arms: None,
        });
        out.extend(self.pose_tf(t_ns));
        for (h, q) in &self.hands {
            out.push(Out3d::Tf {
                msg: transforms(t_ns, &cell_world::scene::hand_frames(h, q)),
                arms: None,
            });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geom() -> CellGeometry {
        serde_json::from_value(json!({
            "version": 1, "run": "r", "embodiment": "e", "workstation": "w",
            "hands": {"left_arm": "left"}, "fixed": [],
            "bodies": [
                {"id": "hand/left/tip1", "frame": "hand/left/tip1", "kind": "fingertip",
                 "owner": "left", "joints": [0, 1], "shape": "box", "size_m": [0.02, 0.004, 0.01],
                 "xyz_m": [0.01, 0.0, 0.005], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]},
                {"id": "arm/left_arm/link1/shaft", "frame": "arm/left_arm/j1", "kind": "link",
                 "owner": "left_arm", "shape": "cylinder", "diameter_m": 0.1, "height_m": 0.3,
                 "xyz_m": [0.0, 0.0, 0.15], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]},
                {"id": "object/tube/mouth", "frame": "object/tube", "kind": "mouth",
                 "owner": "tube", "shape": "cylinder", "diameter_m": 0.02, "height_m": 0.001,
                 "xyz_m": [0.0, 0.0, 0.1], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]}
            ]
        }))
        .unwrap()
    }

    fn colours(v: &Value) -> Vec<Value> {
        v["entities"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|e| {
                ["cubes", "cylinders", "spheres"]
                    .into_iter()
                    .flat_map(move |k| e[k].as_array().unwrap().iter().map(|p| p["color"].clone()))
            })
            .collect()
    }

    #[test]
    fn contact_holding_fault_and_estop_colour_the_hand_in_that_order() {
        let g = geom();
        let mut look = Look::default();
        let base = colours(&scene_update(0, &g, &look));
        assert_eq!(base[0], rgba(colour::GRIPPER));
        let mut h = HandLook::default();
        h.contact[1] = true;
        look.hands.insert("left".into(), h.clone());
        assert_eq!(
            colours(&scene_update(0, &g, &look))[0],
            rgba(colour::CONTACT)
        );
        h.holding = Some("tube".into());
        look.hands.insert("left".into(), h.clone());
        assert_eq!(
            colours(&scene_update(0, &g, &look))[0],
            rgba(colour::HOLDING)
        );
        // Contact on another joint than the tip's does not colour it.
        h.contact = [false; 7];
        h.contact[5] = true;
        look.hands.insert("left".into(), h.clone());
        assert_eq!(
            colours(&scene_update(0, &g, &look))[0],
            rgba(colour::GRIPPER)
        );
        h.fault = true;
        look.hands.insert("left".into(), h.clone());
        let c = colours(&scene_update(0, &g, &look));
        assert_eq!(
            (c[0].clone(), c[1].clone()),
            (rgba(colour::FAULT), rgba(colour::FAULT))
        );
        h.estop = true;
        look.hands.insert("left".into(), h);
        assert_eq!(colours(&scene_update(0, &g, &look))[1], rgba(colour::ESTOP));
    }

    #[test]
    fn labels_are_text_primitives_with_the_volume_and_the_hands_state() {
        let g = geom();
        let mut look = Look::default();
        look.vessels_ul.insert("tube".into(), 12345);
        let v = scene_update(5_000_000_001, &g, &look);
        let texts: Vec<String> = v["entities"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|e| {
                e["texts"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|t| t["text"].as_str().unwrap().to_string())
            })
            .collect();
        assert!(texts.contains(&"tube: 1234.5 µL".to_string()), "{texts:?}");
        assert!(
            texts.contains(&"left on left_arm: no state".to_string()),
            "{texts:?}"
        );
        assert_eq!(v["entities"][0]["timestamp"], json!({"sec": 5, "nsec": 1}));
    }

    #[test]
    fn a_change_of_look_sends_only_the_entities_it_changed() {
        let mut sc = Scene3d::default();
        let out = sc.geometry(geom(), 1);
        let n = |o: &[Out3d]| -> Vec<String> {
            o.iter()
                .filter_map(|x| match x {
                    Out3d::Scene(v) => Some(v),
                    _ => None,
                })
                .flat_map(|v| v["entities"].as_array().unwrap().iter())
                .map(|e| e["id"].as_str().unwrap().to_string())
                .collect()
        };
        assert_eq!(n(&out).len(), 4, "every body and the hand's label");
        let (z, e, c) = ([0.0f64; 7], [0u16; 7], [false; 7]);
        let mut st: AgentState = serde_json::from_value(json!({
            "version": 1, "hand": "left", "t_s": 0.0, "homed": true,
            "q_mm": z, "speed_mm_s": z, "effort": e, "contact": c, "activity": "idle"
        }))
        .unwrap();
        // The first state: only the label changes ("no state" → "free").
        assert_eq!(n(&sc.state(&st, 2)), vec!["hand/left/label".to_string()]);
        // The same again: nothing.
        assert!(n(&sc.state(&st, 3)).is_empty());
        st.contact[0] = true;
        assert_eq!(n(&sc.state(&st, 4)), vec!["hand/left/tip1".to_string()]);
        // A page that connects now gets everything.
        assert_eq!(n(&sc.snapshot(5)).len(), 4);
    }

    #[test]
    fn the_schemas_are_foxgloves() {
        let f: Value = serde_json::from_str(FRAME_TRANSFORMS_SCHEMA).unwrap();
        assert_eq!(f["title"], FRAME_TRANSFORMS);
        let s: Value = serde_json::from_str(SCENE_UPDATE_SCHEMA).unwrap();
        assert_eq!(s["title"], SCENE_UPDATE);
    }
}
