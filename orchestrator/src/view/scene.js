// The 3D panel: the cell drawn with three.js (embedded in the binary at build time, served from
// this origin) from the view's `scene` (foxglove.SceneUpdate) and `tf` (foxglove.FrameTransforms)
// messages, the same ones run.mcap carries for Foxglove. Frames are a tree of Object3D; each
// entity is a group in its frame. Labels are canvas text sprites: nothing from the network
// becomes markup. Drag orbits, right- or shift-drag pans, the wheel zooms, a double-click centres
// the view on the body clicked.
import * as THREE from "/three/three.module.js";

const canvas = document.getElementById("cell-3d");
const note = document.getElementById("cell-note");
const renderer = new THREE.WebGLRenderer({canvas, antialias: false, alpha: false, depth: true, stencil: false, powerPreference: "high-performance"});
renderer.setPixelRatio(1);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xf3f4f6);
const camera = new THREE.PerspectiveCamera(45, 2, 0.01, 50);
camera.up.set(0, 0, 1);
scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8a8a, 2.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.6);
sun.position.set(1.5, -1.0, 3.0);
scene.add(sun);
THREE.ColorManagement.enabled = false;

// Frames by name (a Map: a name from the network is never an object key).
const frames = new Map();
const world = new THREE.Object3D();
scene.add(world);
frames.set("world", world);
function frame(name) {
  let f = frames.get(name);
  if (!f) { f = new THREE.Object3D(); frames.set(name, f); world.add(f); }
  return f;
}
const entities = new Map();
// frames: requestAnimationFrame callbacks; renders: those that drew (something had changed).
const stats = {frames: 0, renders: 0, scenes: 0, tfs: 0, dropped: 0, entities: 0, arms: "", ratio: 1};

function finite(...xs) { return xs.every(x => typeof x === "number" && Number.isFinite(x)); }
function drop(why) { stats.dropped++; showNote(); console.warn("3D: dropped a message: " + why); }

function showNote() {
  const arms = stats.arms ? "arms " + stats.arms : "no arm poses yet";
  note.textContent = `${arms} · ${stats.entities} bodies` + (stats.dropped ? ` · dropped ${stats.dropped} malformed` : "");
}

function isAncestor(a, b) { for (let o = b; o; o = o.parent) if (o === a) return true; return false; }

function onTf(m) {
  if (!Array.isArray(m.transforms)) return drop("tf without transforms");
  for (const t of m.transforms) {
    const p = t && t.translation, q = t && t.rotation;
    if (!t || typeof t.parent_frame_id !== "string" || typeof t.child_frame_id !== "string" ||
        !p || !q || !finite(p.x, p.y, p.z, q.x, q.y, q.z, q.w) || t.child_frame_id === "world") {
      drop("a transform that does not validate"); continue;
    }
    const child = frame(t.child_frame_id), parent = frame(t.parent_frame_id);
    if (isAncestor(child, parent)) { drop("a transform that makes a loop"); continue; }
    if (child.parent !== parent) parent.add(child);
    child.position.set(p.x, p.y, p.z);
    child.quaternion.set(q.x, q.y, q.z, q.w).normalize();
  }
  if (m.arms && typeof m.arms === "object") {
    const from = new Set(Object.values(m.arms));
    stats.arms = from.size === 1 && from.has("agent") ? "from their agents"
      : from.has("agent") ? "partly from their agents, partly from the plan" : "from the orchestrator's plan";
    showNote();
  }
  stats.tfs++;
  dirty = true;
  if (!aimed && entities.size) aim();
}

// Every primitive is an instance of one of six instanced meshes (box, cylinder, sphere; opaque
// or see-through), its matrix its anchor's world matrix each frame: a handful of draw calls
// however many bodies the cell has (a CPU rasteriser pays for every call).
const geo = {
  box: new THREE.BoxGeometry(1, 1, 1),
  // Foxglove's cylinder axis is z; three's is y.
  cylinder: new THREE.CylinderGeometry(0.5, 0.5, 1, 10).rotateX(Math.PI / 2),
  sphere: new THREE.SphereGeometry(0.5, 10, 6),
};
const CAPACITY = 4096;
// Lit per vertex (a key light and a sky term), flat colour per fragment: what a CPU rasteriser
// can fill at 30 frames/s. Instance colours are sRGB and written out as they are.
function shaded(clear) {
  return new THREE.ShaderMaterial({
    transparent: clear, depthWrite: !clear,
    uniforms: {opacity: {value: clear ? 0.45 : 1.0}},
    vertexShader: `
      varying vec3 vColour;
      void main() {
        mat4 m = modelMatrix * instanceMatrix;
        vec3 n = normalize(mat3(m) * (normal / vec3(length(m[0].xyz), length(m[1].xyz), length(m[2].xyz))));
        float key = max(dot(n, normalize(vec3(0.45, -0.3, 0.85))), 0.0);
        float sky = 0.5 + 0.5 * n.z;
        vColour = instanceColor * (0.42 + 0.48 * key + 0.22 * sky);
        gl_Position = projectionMatrix * viewMatrix * m * vec4(position, 1.0);
      }`,
    fragmentShader: `
      uniform float opacity;
      varying vec3 vColour;
      void main() { gl_FragColor = vec4(min(vColour, vec3(1.0)), opacity); }`,
  });
}
const pools = new Map();
for (const shape of Object.keys(geo)) {
  for (const clear of [false, true]) {
    const mat = shaded(clear);
    const mesh = new THREE.InstancedMesh(geo[shape], mat, CAPACITY);
    mesh.count = 0;
    mesh.frustumCulled = false;
    mesh.instanceMatrix.setUsage(THREE.DynamicDrawUsage);
    mesh.setColorAt(0, new THREE.Color());
    scene.add(mesh);
    pools.set(shape + (clear ? "/clear" : ""), {mesh, slots: []});
  }
}
// An instance: its anchor (an Object3D in its frame), the entity it belongs to.
function addInstance(pool, anchor, colour, id) {
  if (pool.slots.length >= CAPACITY) return null;
  const i = pool.slots.length;
  pool.slots.push({anchor, id, colour, d: 0});
  pool.mesh.count = pool.slots.length;
  pool.mesh.setColorAt(i, colour);
  return i;
}
// Rebuilds every pool from the entities (a scene update changes colours or bodies).
function rebuild() {
  for (const pool of pools.values()) { pool.slots = []; pool.mesh.count = 0; }
  for (const [id, e] of entities) {
    for (const p of e.prims) {
      const pool = pools.get(p.shape + (p.colour.a < 0.85 ? "/clear" : ""));
      addInstance(pool, p.anchor, p.rgb, id);
    }
  }
  for (const pool of pools.values()) pool.mesh.instanceColor.needsUpdate = true;
}
// Each frame: every instance's matrix from its anchor, nearest first (a CPU rasteriser skips the
// pixels of what is hidden behind what it already drew).
const at = new THREE.Vector3();
function sync() {
  world.updateMatrixWorld();
  for (const pool of pools.values()) {
    const n = pool.slots.length;
    if (!n) continue;
    for (const s of pool.slots) s.d = at.setFromMatrixPosition(s.anchor.matrixWorld).distanceToSquared(camera.position);
    if (!pool.mesh.material.transparent) pool.slots.sort((a, b) => a.d - b.d);
    else pool.slots.sort((a, b) => b.d - a.d);
    for (let i = 0; i < n; i++) {
      pool.mesh.setMatrixAt(i, pool.slots[i].anchor.matrixWorld);
      pool.mesh.setColorAt(i, pool.slots[i].colour);
    }
    const a = pool.mesh.instanceMatrix;
    a.clearUpdateRanges(); a.addUpdateRange(0, 16 * n); a.needsUpdate = true;
    const c = pool.mesh.instanceColor;
    c.clearUpdateRanges(); c.addUpdateRange(0, 3 * n); c.needsUpdate = true;
  }
}
function placed(obj, pose) {
  const p = pose && pose.position, q = pose && pose.orientation;
  if (!p || !q || !finite(p.x, p.y, p.z, q.x, q.y, q.z, q.w)) return false;
  obj.position.set(p.x, p.y, p.z);
  obj.quaternion.set(q.x, q.y, q.z, q.w).normalize();
  return true;
}
// A label: the text drawn on a canvas (fillText), shown as a sprite of constant screen size.
const labels = new Map();
function label(text) {
  text = String(text).slice(0, 80);
  let t = labels.get(text);
  if (!t) {
    const c = document.createElement("canvas");
    const g = c.getContext("2d");
    g.font = "bold 28px sans-serif";
    c.width = Math.ceil(g.measureText(text).width) + 16; c.height = 40;
    g.font = "bold 28px sans-serif";
    g.fillStyle = "rgba(255,255,255,0.85)"; g.fillRect(0, 0, c.width, c.height);
    g.fillStyle = "#111827"; g.textBaseline = "middle"; g.fillText(text, 8, 21);
    t = {material: new THREE.SpriteMaterial({map: new THREE.CanvasTexture(c), depthTest: false, sizeAttenuation: false}),
      aspect: c.width / c.height};
    labels.set(text, t);
  }
  const s = new THREE.Sprite(t.material);
  s.userData.text = text;
  s.scale.set(0.045 * t.aspect, 0.045, 1);
  s.renderOrder = 10;
  return s;
}

function onScene(m) {
  if (!Array.isArray(m.entities) || !Array.isArray(m.deletions)) return drop("scene without entities");
  for (const e of m.entities) {
    if (!e || typeof e.id !== "string" || typeof e.frame_id !== "string") { drop("an entity that does not validate"); continue; }
    const old = entities.get(e.id);
    if (old) old.group.removeFromParent();
    const group = new THREE.Group();
    const prims = [];
    for (const [list, shape] of [["cubes", "box"], ["cylinders", "cylinder"], ["spheres", "sphere"]]) {
      for (const p of (Array.isArray(e[list]) ? e[list] : [])) {
        const c = p && p.color, s = p && p.size;
        if (!c || !finite(c.r, c.g, c.b, c.a) || !s || !finite(s.x, s.y, s.z)) { drop("a primitive that does not validate"); continue; }
        const anchor = new THREE.Object3D();
        if (!placed(anchor, p.pose)) { drop("a primitive without a pose"); continue; }
        anchor.scale.set(Math.max(s.x, 1e-4), Math.max(s.y, 1e-4), Math.max(s.z, 1e-4));
        group.add(anchor);
        prims.push({shape, anchor, colour: c, rgb: new THREE.Color(c.r, c.g, c.b)});
      }
    }
    for (const t of (Array.isArray(e.texts) ? e.texts : [])) {
      if (!t || typeof t.text !== "string") { drop("a text that does not validate"); continue; }
      const s = label(t.text);
      if (!placed(s, t.pose)) { drop("a text without a pose"); continue; }
      group.add(s);
    }
    frame(e.frame_id).add(group);
    entities.set(e.id, {group, prims});
  }
  rebuild();
  dirty = true;
  stats.entities = entities.size; stats.scenes++;
  showNote();
  if (!aimed && entities.size) aim();
}

// The camera: orbit about a target.
const view = {target: new THREE.Vector3(0.3, 0, 0.9), dist: 2.2, az: -2.2, el: 0.45};
let aimed = false;
function place() {
  const c = Math.cos(view.el);
  camera.position.set(view.target.x + view.dist * c * Math.cos(view.az),
    view.target.y + view.dist * c * Math.sin(view.az), view.target.z + view.dist * Math.sin(view.el));
  camera.lookAt(view.target);
}
// The first view: on the hands (what an operator looks at), from the front and above.
function aim() {
  world.updateMatrixWorld();
  // Only hands already on their arms (a hand's own frames may come before its arm's).
  const hands = [...frames.entries()].filter(([n, f]) => /^hand\/[^/]+$/.test(n) && f.parent !== world)
    .map(([, f]) => f.getWorldPosition(new THREE.Vector3()));
  if (!hands.length) return;
  view.target.set(0, 0, 0);
  hands.forEach(h => view.target.add(h));
  view.target.divideScalar(hands.length);
  const spread = Math.max(...hands.map(h => h.distanceTo(view.target)));
  view.dist = Math.max(1.1, 3 * spread);
  view.az = -0.5; view.el = 0.55;
  aimed = true;
}
let drag = null;
canvas.addEventListener("pointerdown", (e) => {
  drag = {x: e.clientX, y: e.clientY, pan: e.button === 2 || e.shiftKey};
  canvas.setPointerCapture(e.pointerId);
});
canvas.addEventListener("pointermove", (e) => {
  if (!drag) return;
  dirty = true;
  const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
  drag.x = e.clientX; drag.y = e.clientY;
  if (drag.pan) {
    const right = new THREE.Vector3().setFromMatrixColumn(camera.matrix, 0);
    const up = new THREE.Vector3().setFromMatrixColumn(camera.matrix, 1);
    const k = view.dist * 0.0015;
    view.target.addScaledVector(right, -dx * k).addScaledVector(up, dy * k);
  } else {
    view.az -= dx * 0.008;
    view.el = Math.max(-1.4, Math.min(1.5, view.el + dy * 0.008));
  }
});
canvas.addEventListener("pointerup", () => { drag = null; });
canvas.addEventListener("contextmenu", (e) => e.preventDefault());
canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  view.dist = Math.max(0.05, Math.min(20, view.dist * Math.exp(e.deltaY * 0.001)));
  dirty = true;
}, {passive: false});
const ray = new THREE.Raycaster();
canvas.addEventListener("dblclick", (e) => {
  const r = canvas.getBoundingClientRect();
  const at = new THREE.Vector2(((e.clientX - r.left) / r.width) * 2 - 1, -((e.clientY - r.top) / r.height) * 2 + 1);
  ray.setFromCamera(at, camera);
  sync();
  const meshes = [...pools.values()].map(p => p.mesh);
  const hit = ray.intersectObjects(meshes, false).find(h => h.instanceId !== undefined);
  if (!hit) return;
  const pool = [...pools.values()].find(p => p.mesh === hit.object);
  const slot = pool && pool.slots[hit.instanceId];
  if (!slot) return;
  slot.anchor.getWorldPosition(view.target);
  view.dist = Math.max(0.15, view.dist * 0.6);
  stats.centred = slot.id;
  dirty = true;
});

let size = "";
function resize() {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (size === `${w}x${h}`) return false;
  size = `${w}x${h}`;
  renderer.setSize(w, h, false);
  camera.aspect = w / Math.max(1, h);
  camera.updateProjectionMatrix();
  return true;
}
// Drawn on demand, as Foxglove's 3D panel is: a frame is rendered when a transform, the scene,
// the camera or the size changed since the last one. The resolution adapts to the frame rate:
// while most frames render and the page makes fewer than 33 frames a second, the canvas
// renders at a lower pixel ratio (down to half); above 50 a second, back up.
let dirty = true;
let ratio = 1;
const window_ = {t0: 0, frames: 0, renders: 0};
function adapt(now) {
  if (!window_.t0) window_.t0 = now;
  window_.frames++;
  const dt = now - window_.t0;
  if (dt < 500) return;
  const fps = 1000 * window_.frames / dt, busy = window_.renders / window_.frames;
  let r = ratio;
  if (fps < 33 && busy > 0.5) r = Math.max(0.5, ratio - 0.125);
  else if (fps > 50 && busy > 0.5) r = Math.min(1, ratio + 0.125);
  if (r !== ratio) { ratio = r; renderer.setPixelRatio(r); dirty = true; stats.ratio = r; }
  window_.t0 = now; window_.frames = 0; window_.renders = 0;
}
function loop(now) {
  stats.frames++;
  adapt(now);
  if (resize() || dirty || window.cell3d.continuous) {
    dirty = false;
    place(); sync();
    renderer.render(scene, camera);
    stats.renders++;
    window_.renders++;
  }
  requestAnimationFrame(loop);
}
requestAnimationFrame(loop);

// What the browser test reads: frames drawn (requestAnimationFrame callbacks), messages taken.
window.cell3d = {
  // Set to render every frame whether or not anything moved (to measure the panel's cost).
  continuous: false,
  setRatio(r) { ratio = r; renderer.setPixelRatio(r); dirty = true; stats.ratio = r; },
  stats,
  // Where a frame is in the world (for tests): [x, y, z] or null.
  where(name) {
    const f = frames.get(name);
    if (!f) return null;
    const v = new THREE.Vector3(); f.getWorldPosition(v); return [v.x, v.y, v.z];
  },
  // Where a frame's origin is on the page (client pixels), or null.
  screen(name) {
    const f = frames.get(name);
    if (!f) return null;
    const v = new THREE.Vector3(); f.getWorldPosition(v); v.project(camera);
    const r = canvas.getBoundingClientRect();
    return [r.left + (v.x + 1) / 2 * r.width, r.top + (1 - v.y) / 2 * r.height];
  },
  // Every label's text, as drawn.
  labels() {
    const out = [];
    for (const e of entities.values()) e.group.traverse(o => { if (o.isSprite) out.push(o.userData.text); });
    return out;
  },
  // The colour of an entity's first mesh as #rrggbb, or null.
  colour(id) {
    const e = entities.get(id);
    return e && e.prims.length ? "#" + e.prims[0].rgb.getHexString() : null;
  },
};

const sink = window.sceneSink;
sink.handler = (m) => {
  try { m.kind === "scene" ? onScene(m) : onTf(m); } catch (e) { drop(String(e)); }
};
for (const m of sink.queue.splice(0)) sink.handler(m);
showNote();
