"use strict";
const $ = (id) => document.getElementById(id);
const COLOURS = {"not-run":"#e5e7eb",running:"#93c5fd",succeeded:"#86efac",unverified:"#fde68a",
  failed:"#fca5a5",aborted:"#fdba74",cancelled:"#d1d5db"};
let cfg = {travel:{}, joints:[], control:false};
const hands = {};
const lastSeen = {};
// Every element built from what the network says is made here: text goes in as textContent and
// attributes through setAttribute, never as markup.
function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  for (const c of children) e.append(c);
  return e;
}
// The control token comes in the address's #fragment (a fragment is never sent to a server), and
// is taken out of the address bar at once; it lives in this tab's session storage.
let token = null;
{
  const frag = new URLSearchParams(location.hash.slice(1)).get("token");
  if (frag) {
    token = frag;
    try { sessionStorage.setItem("view-token", frag); } catch (e) {}
    history.replaceState(null, "", location.pathname + location.search);
  } else {
    try { token = sessionStorage.getItem("view-token"); } catch (e) {}
  }
}
// The run this page shows (every control request names it).
let shownRun = null;
let refused = 0;
let dagKey = "";

function log(text, bad) {
  const d = document.createElement("div");
  if (bad) d.className = "bad";
  d.textContent = new Date().toLocaleTimeString() + "  " + text;
  const l = $("log"); l.prepend(d);
  while (l.childNodes.length > 200) l.removeChild(l.lastChild);
}

function layers(nodes) {
  const depth = {}; const byId = {};
  nodes.forEach(n => byId[n.id] = n);
  const d = (id, seen) => {
    if (depth[id] !== undefined) return depth[id];
    if (seen.has(id)) return 0; seen.add(id);
    const n = byId[id]; if (!n) return 0;
    return depth[id] = n.after.length ? 1 + Math.max(...n.after.map(a => d(a, seen))) : 0;
  };
  nodes.forEach(n => d(n.id, new Set()));
  return depth;
}

function drawDag(s) {
  const key = s.run + "|" + s.nodes.map(n => n.id).join(",");
  const NS = "http://www.w3.org/2000/svg";
  if (key !== dagKey) {
    dagKey = key;
    const depth = layers(s.nodes);
    const rows = {}; const pos = {};
    s.nodes.forEach(n => { const c = depth[n.id]; rows[c] = (rows[c] || 0); pos[n.id] = [c, rows[c]++]; });
    const W = 190, H = 62, bw = 165, bh = 48;
    const cols = Math.max(...Object.values(depth)) + 1, maxRows = Math.max(...Object.values(rows));
    const svg = document.createElementNS(NS, "svg");
    svg.setAttribute("viewBox", `0 0 ${cols * W + 10} ${maxRows * H + 10}`);
    svg.setAttribute("id", "dag-graph");
    s.nodes.forEach(n => n.after.forEach(a => {
      if (!pos[a]) return;
      const l = document.createElementNS(NS, "line");
      l.setAttribute("x1", pos[a][0] * W + 5 + bw); l.setAttribute("y1", pos[a][1] * H + 5 + bh / 2);
      l.setAttribute("x2", pos[n.id][0] * W + 5); l.setAttribute("y2", pos[n.id][1] * H + 5 + bh / 2);
      l.setAttribute("stroke", "#9ca3af"); l.setAttribute("stroke-width", "1.5");
      svg.appendChild(l);
    }));
    s.nodes.forEach(n => {
      const g = document.createElementNS(NS, "g");
      g.setAttribute("id", "node-" + n.id); g.setAttribute("class", "node");
      const [c, r] = pos[n.id];
      const rect = document.createElementNS(NS, "rect");
      rect.setAttribute("x", c * W + 5); rect.setAttribute("y", r * H + 5);
      rect.setAttribute("width", bw); rect.setAttribute("height", bh); rect.setAttribute("rx", 5);
      rect.setAttribute("stroke", n.critical ? "#111827" : "#9ca3af");
      rect.setAttribute("stroke-width", n.critical ? 2 : 1);
      const t1 = document.createElementNS(NS, "text");
      t1.setAttribute("x", c * W + 12); t1.setAttribute("y", r * H + 22);
      t1.setAttribute("font-size", "12"); t1.setAttribute("font-weight", "bold");
      t1.textContent = (n.critical ? "★ " : "") + n.id;
      const t2 = document.createElementNS(NS, "text");
      t2.setAttribute("x", c * W + 12); t2.setAttribute("y", r * H + 40);
      t2.setAttribute("font-size", "11"); t2.setAttribute("class", "status");
      const title = document.createElementNS(NS, "title");
      g.append(rect, t1, t2, title);
      svg.appendChild(g);
    });
    $("dag-svg").replaceChildren(svg);
  }
  s.nodes.forEach(n => {
    const g = $("node-" + n.id); if (!g) return;
    g.dataset.status = n.status;
    g.querySelector("rect").setAttribute("fill", COLOURS[n.status] || "#fff");
    const extra = n.attempt > 1 ? ` (attempt ${n.attempt})` : "";
    g.querySelector(".status").textContent = n.status + extra;
    g.querySelector("title").textContent = n.what + (n.reason ? "\n" + n.reason : "");
  });
}

function onStatus(s) {
  shownRun = s.run;
  $("run").textContent = s.run; $("protocol").textContent = s.protocol;
  $("embodiment").textContent = s.embodiment;
  $("stage").textContent = s.stage; $("stage").className = s.stage;
  $("reason").textContent = s.reason || "";
  $("clock").textContent = s.t_s.toFixed(1);
  drawDag(s);
  s.hands.forEach(h => hand(h));
  const arms = $("arms");
  s.arms.forEach(a => {
    let row = $("arm-" + a.name);
    if (!row) {
      row = el("div", {class: "arm", id: "arm-" + a.name},
        el("span", {}, "arm ", el("b", {}, a.name)),
        el("div", {class: "track"}, el("div", {class: "fill"})),
        el("span", {class: "what"}));
      arms.appendChild(row);
    }
    row.querySelector(".fill").style.transform = `scaleX(${a.fraction.toFixed(3)})`;
    row.classList.toggle("idle", !a.node);
    row.querySelector(".what").textContent = a.node ? a.node + " " + Math.round(100 * a.fraction) + " %" : "idle";
  });
}

function hand(h) {
  if (hands[h]) return hands[h];
  const js = el("div", {class: "joints"});
  const box = el("div", {class: "hand", id: "hand-" + h},
    el("h3", {}, "hand ", el("span", {class: "name"}, h), " ",
      el("span", {class: "act", id: "activity-" + h}, "unknown"),
      el("span", {class: "lostnote", id: "lost-" + h})),
    js, el("div", {class: "meta"}));
  for (let j = 0; j < 7; j++) {
    js.appendChild(el("div", {class: "joint", id: `joint-${h}-${j}`},
      el("span", {}, String(cfg.joints[j] || "q" + j)),
      el("div", {class: "track"}, el("div", {class: "fill"}), el("div", {class: "mark"})),
      el("span", {class: "val"}, "-")));
  }
  $("hands").appendChild(box);
  return hands[h] = box;
}

function onState(st) {
  const box = hand(st.hand);
  lastSeen[st.hand] = Date.now();
  $("lost-" + st.hand).textContent = "";
  const act = $("activity-" + st.hand);
  act.textContent = st.activity; act.className = "act " + st.activity;
  const tr = cfg.travel[st.hand] || [];
  for (let j = 0; j < 7; j++) {
    const [lo, hi] = tr[j] || [0, 65];
    const f = Math.max(0, Math.min(1, (st.q_mm[j] - lo) / Math.max(1e-9, hi - lo)));
    const row = $(`joint-${st.hand}-${j}`);
    row.classList.toggle("contact", !!st.contact[j]);
    row.classList.toggle("disabled", !!(st.disabled && st.disabled[j]));
    // A transform, not a width: the bar moves without laying the page out again.
    row.querySelector(".fill").style.transform = `scaleX(${f.toFixed(3)})`;
    row.querySelector(".mark").style.left = (100 * f).toFixed(1) + "%";
    row.querySelector(".val").textContent = st.q_mm[j].toFixed(1) + " mm" + (st.contact[j] ? " ●" : "");
  }
  const grip = st.grip ? ` · grip ${st.grip.capacity_n.toFixed(1)} N vs ${st.grip.weight_n.toFixed(2)} N${st.grip.dropped ? " DROPPED" : ""}` : "";
  box.querySelector(".meta").textContent =
    `holding: ${st.holding || "nothing"}${grip} · step: ${st.step ? st.step.split("/").pop() : "-"}` +
    (st.fault ? ` · FAULT: ${st.fault}` : "") + (st.reason ? ` · ${st.reason}` : "") +
    (st.run ? ` · run ${st.run}` : "");
}

function lost(h, why) {
  hand(h);
  $("lost-" + h).textContent = "LOST: " + why;
  const act = $("activity-" + h); act.className = "act lost";
}

// The 3D panel (scene.js, a module that loads after this script) takes the scene and tf
// messages; until it is there they wait here (the latest 500).
window.sceneSink = {handler: null, queue: []};
function toScene(m) {
  const s = window.sceneSink;
  if (s.handler) s.handler(m);
  else { s.queue.push(m); if (s.queue.length > 500) s.queue.shift(); }
}

function onMsg(m) {
  switch (m.kind) {
    case "scene": case "tf": toScene(m); break;
    case "status": onStatus(m); break;
    case "state": onState(m); break;
    case "event": {
      const e = m.event; let text = `${m.hand} ${e.kind}`;
      if (e.kind === "measurement") text += ` ${e.name} = ${e.value.toFixed(2)} mm`;
      if (e.reason) text += `: ${e.reason}`;
      if (e.kind === "finished") text += e.success === true ? ": success" : e.success === false ? ": FAILURE " + e.reasons.join("; ") : ": completed, NOT VERIFIED";
      log(text, ["fault", "failed", "stopped"].includes(e.kind) || e.success === false);
      break;
    }
    case "alive": $("lost-" + m.hand) && ($("lost-" + m.hand).textContent = ""); log(`agent ${m.hand} is up`); break;
    case "lost": lost(m.hand, "its agent went away"); log(`agent ${m.hand} LOST`, true); break;
    case "malformed": log(`dropped a malformed message on ${m.key}: ${m.error}`, true); break;
    case "refused":
      refused = m.count; $("refused").textContent = `refused ${refused}`;
      log(`refused a message on ${m.key}: ${m.why}`, true); break;
    case "control": log(`${m.action}: ${m.ok ? "" : "REFUSED: "}${m.detail}`, !m.ok); break;
    case "replay_ended": log(`replay of ${m.run} ended`); break;
  }
}

// A hand whose states stop coming is shown as lost (the agent may be frozen or cut off).
setInterval(() => {
  const now = Date.now();
  for (const h in lastSeen) {
    if (now - lastSeen[h] > 2000 && $("lost-" + h).textContent === "") lost(h, "no state for 2 s");
  }
}, 500);

async function press(action) {
  const headers = {"Content-Type": "application/json"};
  if (token) headers["Authorization"] = "Bearer " + token;
  try {
    const r = await fetch("/api/control/" + action,
      {method: "POST", headers, body: JSON.stringify({run: shownRun})});
    const j = await r.json();
    if (!j.ok) log(`${action} refused: ${j.error}`, true);
  } catch (e) { log(`${action} not sent: ${e}`, true); }
}

async function start() {
  try { cfg = await (await fetch("/api/config")).json(); } catch (e) { log("no config: " + e, true); }
  if (cfg.title) { $("title").textContent = cfg.title; document.title = cfg.title; }
  for (const a of ["pause", "resume", "abort", "estop"]) {
    const b = $("btn-" + a);
    b.disabled = !cfg.control;
    b.title = cfg.control ? "" : cfg.control_off_reason;
    b.addEventListener("click", () => press(a));
  }
  $("control-note").textContent = !cfg.control ? "Buttons disabled: " + cfg.control_off_reason
    : token ? "" : "No control token: open the address the view printed when it started (it ends in #token=…)";
  const es = new EventSource("/events");
  es.onopen = () => { $("conn").textContent = "live"; $("conn").className = ""; };
  es.onerror = () => { $("conn").textContent = "connection lost, retrying… (last state shown)"; $("conn").className = "down"; };
  es.onmessage = (ev) => {
    let m; try { m = JSON.parse(ev.data); } catch (e) { log("a message that is not JSON: " + e, true); return; }
    try { onMsg(m); } catch (e) { log(`could not show a ${m.kind} message: ${e}`, true); }
  };
}
start();
