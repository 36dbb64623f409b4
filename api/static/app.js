// The review page: queue, frame views, track timeline, corrections and new tracks.
// Plain Canvas 2D (no library, nothing fetched from elsewhere). Every call goes to the ordinary
// API routes with the key typed in once; the key lives in sessionStorage (this tab only).
"use strict";

const KEY_SLOT = "autolabel.apiKey";
const SELECTED = "#ff00ff"; // the box being reviewed; no height colour is magenta
const OTHER = "#ffffff";
const LOW_CONFIDENCE = 0.5;
const $ = (id) => document.getElementById(id);

const page = {
  sequenceId: null, frame: 0, numFrames: 0, trackId: null, track: null,
  points: null, boxes: [], box: null, edits: new Map(), endAt: null, newTrack: false,
  timing: null, followed: null, camera: null,
};
window.reviewPage = page;

function say(text) { $("message").textContent = text; }

async function api(path, options = {}) {
  const key = sessionStorage.getItem(KEY_SLOT);
  const headers = { ...(options.headers || {}) };
  if (key) headers.Authorization = `Bearer ${key}`;
  if (options.body !== undefined) headers["Content-Type"] = "application/json";
  const response = await fetch(path, { ...options, headers, credentials: "omit" });
  if (response.status === 401) say("The server does not know this API key: enter a valid one.");
  return response;
}

async function detail(response) {
  try {
    const body = await response.json();
    return typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail);
  } catch { return response.statusText; }
}

// ---- queue ----
async function loadQueue() {
  const query = new URLSearchParams({ limit: "200" });
  for (const [id, name] of [["f-dataset", "dataset"], ["f-sequence", "sequence_id"], ["f-category", "category"], ["f-run", "run_id"]]) {
    const value = $(id).value.trim();
    if (value) query.set(name, value);
  }
  const response = await api(`/review-queue?${query}`);
  if (!response.ok) { if (response.status !== 401) say(`queue: ${await detail(response)}`); return; }
  const rows = (await response.json()).items;
  const body = $("queue").tBodies[0];
  body.replaceChildren(...rows.map((item) => {
    const row = document.createElement("tr");
    row.dataset.sequence = item.sequence_id; row.dataset.frame = item.frame; row.dataset.track = item.lowest_track;
    for (const text of [item.min_confidence.toFixed(3), item.sequence_id, item.frame, item.num_boxes, item.lowest_track]) {
      const cell = document.createElement("td"); cell.textContent = text; row.append(cell);
    }
    row.addEventListener("click", () => openFrame(item.sequence_id, item.frame, item.lowest_track));
    return row;
  }));
  body.dataset.loaded = String(rows.length);
}

// ---- frame ----
async function openFrame(sequenceId, frame, trackId) {
  if (sequenceId !== page.sequenceId) {
    const response = await api(`/sequences/${sequenceId}`);
    if (!response.ok) { say(`sequence: ${await detail(response)}`); return; }
    page.numFrames = (await response.json()).frames.length;
  }
  if (trackId !== page.trackId || sequenceId !== page.sequenceId) {
    page.track = null; page.edits = new Map(); page.endAt = null;
    if (trackId) {
      const response = await api(`/tracks/${trackId}`);
      if (!response.ok) { say(`track: ${await detail(response)}`); return; }
      page.track = await response.json();
    }
  }
  Object.assign(page, { sequenceId, frame, trackId, newTrack: false });
  await loadFrame();
}

async function loadFrame() {
  const started = performance.now();
  const base = `/sequences/${page.sequenceId}/frames/${page.frame}`;
  const [pointsResponse, boxesResponse] = await Promise.all([api(`${base}/points`), api(`${base}/boxes`)]);
  if (!pointsResponse.ok || !boxesResponse.ok) { say(`frame: ${await detail(pointsResponse.ok ? boxesResponse : pointsResponse)}`); return; }
  page.points = new Float32Array(await pointsResponse.arrayBuffer()); // x y z, little-endian float32
  page.boxes = (await boxesResponse.json()).boxes;
  const loaded = performance.now();
  page.box = currentBox();
  draw();
  const drawn = performance.now();
  page.timing = { points: page.points.length / 3, loadMs: loaded - started, drawMs: drawn - loaded, totalMs: drawn - started };
  $("frame-panel").hidden = false;
  $("frame-title").textContent = `${page.sequenceId} frame ${page.frame}` + (page.trackId ? ` - track ${page.trackId}` : "");
  document.body.dataset.drawn = `${page.sequenceId}/${page.frame}`;
}

function currentBox() {
  if (page.edits.has(page.frame)) return page.edits.get(page.frame) && { ...page.edits.get(page.frame) };
  if (!page.track || (page.endAt !== null && page.frame > page.endAt)) return null;
  const stored = page.track.boxes.find((b) => b.frame === page.frame);
  return stored ? { x: stored.x, y: stored.y, z: stored.z, w: stored.w, l: stored.l, h: stored.h, yaw: stored.yaw } : null;
}

function isSelected(b) { return page.track && b.track === page.track.id; }

// ---- drawing (the views themselves are views.js and perspective.js) ----
function draw() {
  const overview = overviewView($("overview"));
  drawPoints(overview);
  for (const b of page.boxes) if (!isSelected(b)) strokeBox(overview, b, OTHER);
  if (page.box) strokeBox(overview, page.box, SELECTED);
  for (const kind of ["bev", "side", "rear"]) {
    const canvas = $(kind);
    if (!page.box) { const ctx = canvas.getContext("2d"); ctx.fillStyle = "#000"; ctx.fillRect(0, 0, canvas.width, canvas.height); continue; }
    const view = boxView(canvas, page.box, kind);
    drawPoints(view);
    if (kind === "bev") for (const b of page.boxes) if (!isSelected(b)) strokeBox(view, b, OTHER);
    strokeBox(view, page.box, SELECTED);
  }
  drawPerspectiveView();
  drawTimeline();
  const b = page.box;
  $("box-fields").textContent = b ? `x ${b.x.toFixed(2)}  y ${b.y.toFixed(2)}  z ${b.z.toFixed(2)}  w ${b.w.toFixed(2)}  l ${b.l.toFixed(2)}  h ${b.h.toFixed(2)}  yaw ${(b.yaw * 180 / Math.PI).toFixed(1)} deg` : "no box selected";
}

function drawPerspectiveView() {
  const boxes = page.boxes.filter((b) => !isSelected(b)).map((box) => ({ box, colour: OTHER }));
  if (page.box) boxes.push({ box: page.box, colour: SELECTED });
  drawPerspective($("perspective"), page.camera, page.points, boxes, PALETTE);
}

function drawTimeline() {
  const canvas = $("timeline"), ctx = canvas.getContext("2d"), w = canvas.width, h = canvas.height;
  ctx.fillStyle = "#111"; ctx.fillRect(0, 0, w, h);
  const n = Math.max(page.numFrames, 1), x = (f) => 10 + (f + 0.5) * (w - 20) / n;
  ctx.strokeStyle = "#444"; ctx.beginPath(); ctx.moveTo(10, h - 10 - (h - 20) * LOW_CONFIDENCE); ctx.lineTo(w - 10, h - 10 - (h - 20) * LOW_CONFIDENCE); ctx.stroke();
  if (page.track) {
    ctx.fillStyle = "#7fd4ff";
    for (const b of page.track.boxes) {
      const score = b.score === null ? 1 : b.score;
      ctx.fillRect(x(b.frame) - 2, h - 10 - (h - 20) * score, 4, 4);
    }
  }
  ctx.strokeStyle = SELECTED; ctx.lineWidth = 2; ctx.beginPath(); ctx.moveTo(x(page.frame), 2); ctx.lineTo(x(page.frame), h - 2); ctx.stroke();
}

// ---- editing ----
function edited() { if (page.box) { page.edits.set(page.frame, { ...page.box }); draw(); } }
function nudge(field, delta) {
  if (!page.box) return;
  page.box[field] += delta;
  if (["w", "l", "h"].includes(field)) page.box[field] = Math.max(0.1, page.box[field]);
  edited();
}

// Per view: which box size lies along the screen's u (right) and v (up) axes, and how a move of
// (du, dv) screen metres moves the box in its own frame (along its heading, to its left, up).
const VIEW_AXES = {
  bev: { u: "w", v: "l", move: (du, dv) => [dv, -du, 0] },
  side: { u: "l", v: "h", move: (du, dv) => [du, 0, dv] },
  rear: { u: "w", v: "h", move: (du, dv) => [0, -du, dv] },
};
const EDGE_GRAB_PX = 8; // how near an edge a press grabs it

function movedBy(box, [along, left, up]) {
  const c = Math.cos(box.yaw), s = Math.sin(box.yaw);
  return { ...box, x: box.x + along * c - left * s, y: box.y + along * s + left * c, z: box.z + up };
}

function screenMetres(canvas, view, event) {
  const rect = canvas.getBoundingClientRect();
  return [(event.clientX - rect.left - canvas.width / 2) / view.scale, -(event.clientY - rect.top - canvas.height / 2) / view.scale];
}

// Which edges a press at (u, v) grabs: -1 / +1 for the edge on that side of the centre, 0 for none.
function grabbedEdges(view, axes, u, v) {
  const hu = page.box[axes.u] / 2, hv = page.box[axes.v] / 2, near = EDGE_GRAB_PX / view.scale;
  const onU = Math.abs(Math.abs(u) - hu) < near && Math.abs(v) < hv + near;
  const onV = Math.abs(Math.abs(v) - hv) < near && Math.abs(u) < hu + near;
  return { u: onU ? Math.sign(u) : 0, v: onV ? Math.sign(v) : 0 };
}

// Drag inside a box to move it, an edge (or a corner) to move only that edge, as in SUSTechPOINTS:
// the opposite edge stays where it was. Shift-drag in the top view rotates about the centre.
function attachDrag(canvasId, kind) {
  const canvas = $(canvasId), axes = VIEW_AXES[kind];
  let grab = null;
  canvas.addEventListener("mousedown", (event) => {
    if (!page.box) return;
    const view = boxView(canvas, page.box, kind), [u, v] = screenMetres(canvas, view, event);
    grab = { u, v, edges: grabbedEdges(view, axes, u, v), rotate: event.shiftKey && kind === "bev", start: { ...page.box }, view };
  });
  window.addEventListener("mouseup", () => { if (grab) { grab = null; edited(); } });
  canvas.addEventListener("mousemove", (event) => {
    if (!grab) {
      if (!page.box) return;
      const view = boxView(canvas, page.box, kind), edges = grabbedEdges(view, axes, ...screenMetres(canvas, view, event));
      canvas.style.cursor = edges.u && edges.v ? "nwse-resize" : edges.u ? "ew-resize" : edges.v ? "ns-resize" : "move";
      return;
    }
    const [u, v] = screenMetres(canvas, grab.view, event), b = grab.start;
    const du = u - grab.u, dv = v - grab.v;
    let box;
    if (grab.rotate) box = { ...b, yaw: b.yaw + Math.atan2(grab.u, grab.v) - Math.atan2(u, v) };
    else if (grab.edges.u || grab.edges.v) {
      const sizeU = grab.edges.u ? Math.max(0.1, b[axes.u] + grab.edges.u * du) : b[axes.u];
      const sizeV = grab.edges.v ? Math.max(0.1, b[axes.v] + grab.edges.v * dv) : b[axes.v];
      const shift = axes.move((grab.edges.u * (sizeU - b[axes.u])) / 2, (grab.edges.v * (sizeV - b[axes.v])) / 2);
      box = { ...movedBy(b, shift), [axes.u]: sizeU, [axes.v]: sizeV };
    } else box = movedBy(b, axes.move(du, dv));
    page.box = box; draw();
  });
}

async function fitAt(event) {
  if (!page.newTrack || !page.points) return;
  const canvas = $("overview"), rect = canvas.getBoundingClientRect(), view = overviewView(canvas);
  const right = (event.clientX - rect.left - canvas.width / 2) / view.scale, up = -(event.clientY - rect.top - canvas.height / 2) / view.scale;
  const response = await api(`/sequences/${page.sequenceId}/frames/${page.frame}/fit-box`, { method: "POST", body: JSON.stringify({ x: up, y: -right }) });
  if (!response.ok) { say(`no box fitted: ${await detail(response)}`); return; }
  const fitted = await response.json();
  page.box = { x: fitted.x, y: fitted.y, z: fitted.z, w: fitted.w, l: fitted.l, h: fitted.h, yaw: fitted.yaw };
  page.edits = new Map([[page.frame, { ...page.box }]]);
  say(`fitted a box to ${fitted.num_points} points: adjust it, pick a category and save`);
  draw();
}

// The track's boxes with this session's edits. withReviewed: each box says whether a person reviewed it
// (edited or accepted now, or unscored: reviewed before), so SEMIM trusts the untouched ones only as far as their score.
function correctedBoxes(withReviewed) {
  const frames = new Map();
  for (const b of (page.track ? page.track.boxes : [])) frames.set(b.frame, { x: b.x, y: b.y, z: b.z, w: b.w, l: b.l, h: b.h, yaw: b.yaw, reviewed: b.score === null });
  for (const [frame, box] of page.edits) { if (box) frames.set(frame, { ...box, reviewed: true }); else frames.delete(frame); }
  return [...frames].filter(([f]) => page.endAt === null || f <= page.endAt).sort((a, b) => a[0] - b[0])
    .map(([frame, { reviewed, ...b }]) => (withReviewed ? { frame, ...b, reviewed } : { frame, ...b }));
}

async function save() {
  if (!page.sequenceId) return;
  const isNew = page.newTrack || !page.track;
  const boxes = correctedBoxes(!isNew);
  const path = isNew ? `/sequences/${page.sequenceId}/tracks` : `/tracks/${page.track.id}/corrections`;
  const body = isNew ? { category: $("category").value, boxes } : { boxes, comment: "reviewed in /app" };
  const response = await api(path, { method: "POST", body: JSON.stringify(body) });
  if (response.status === 403) { say("This key is read-only: it cannot save. Enter a write key to save corrections."); return; }
  if (!response.ok) { say(`not saved: ${await detail(response)}`); return; }
  const saved = await response.json();
  say(`saved ${saved.num_boxes} boxes as human-reviewed track ${saved.id}`);
  page.track = saved; page.trackId = saved.id; page.edits = new Map(); page.endAt = null; page.newTrack = false;
  await loadQueue();
  await loadFrame();
}

async function follow() {
  const body = { flow: "auto_label", parameters: { sequence_id: page.sequenceId, init_run_id: "first-boxes", to_end: true } };
  const response = await api("/runs", { method: "POST", body: JSON.stringify(body) });
  if (response.status === 403) { say("This key is read-only: it cannot start runs."); return; }
  if (!response.ok) { say(`auto-label not started: ${await detail(response)}`); return; }
  const started = await response.json();
  const status = await api(`/runs/${started.run_id}`); // what the Prefect server now says of it
  const state = status.ok ? (await status.json()).state_name : started.state;
  page.followed = { runId: started.run_id, state };
  say(`auto-label started: run ${started.run_id} (${state}); its boxes join the queue when it finishes`);
}

function step(delta) {
  const frame = Math.min(page.numFrames - 1, Math.max(0, page.frame + delta));
  if (frame !== page.frame && page.sequenceId) { page.frame = frame; loadFrame(); }
}

function jumpLow() {
  if (!page.track) return;
  const low = page.track.boxes.filter((b) => b.score !== null && b.score < LOW_CONFIDENCE && b.frame > page.frame);
  if (low.length) { page.frame = low[0].frame; loadFrame(); } else say("no lower-confidence frame after this one");
}

const KEYS = {
  ArrowUp: () => nudge("x", 0.1), ArrowDown: () => nudge("x", -0.1), ArrowLeft: () => nudge("y", 0.1), ArrowRight: () => nudge("y", -0.1),
  PageUp: () => nudge("z", 0.1), PageDown: () => nudge("z", -0.1), q: () => nudge("yaw", Math.PI / 180), e: () => nudge("yaw", -Math.PI / 180),
  "]": () => nudge("l", 0.1), "[": () => nudge("l", -0.1), "'": () => nudge("w", 0.1), ";": () => nudge("w", -0.1),
  r: () => nudge("yaw", Math.PI), "=": () => nudge("h", 0.1), "-": () => nudge("h", -0.1), ",": () => step(-1), ".": () => step(1), j: jumpLow,
  a: () => $("accept").click(), x: () => $("delete").click(), t: () => $("end-here").click(), n: () => $("new-track").click(), s: save,
};

function start() {
  $("key-form").addEventListener("submit", (event) => {
    event.preventDefault();
    sessionStorage.setItem(KEY_SLOT, $("key").value.trim());
    $("key").value = ""; $("key-state").textContent = "key set for this tab";
    loadQueue();
  });
  $("filters").addEventListener("submit", (event) => { event.preventDefault(); loadQueue(); });
  $("prev").addEventListener("click", () => step(-1));
  $("next").addEventListener("click", () => step(1));
  $("jump-low").addEventListener("click", jumpLow);
  $("accept").addEventListener("click", () => { edited(); say(`frame ${page.frame} accepted (save to store it)`); });
  $("delete").addEventListener("click", () => { page.edits.set(page.frame, null); page.box = null; draw(); say(`box of frame ${page.frame} deleted (save to store it)`); });
  $("end-here").addEventListener("click", () => { page.endAt = page.frame; say(`track ends at frame ${page.frame} (save to store it)`); });
  $("new-track").addEventListener("click", () => { page.newTrack = true; page.track = null; page.trackId = null; page.box = null; page.edits = new Map(); draw(); say("click an object in the bird's-eye view"); });
  $("save").addEventListener("click", save);
  $("follow").addEventListener("click", follow);
  $("overview").addEventListener("click", fitAt);
  attachDrag("bev", "bev"); attachDrag("side", "side"); attachDrag("rear", "rear");
  page.camera = defaultCamera();
  attachOrbit($("perspective"), page.camera, () => { if (page.points) drawPerspectiveView(); });
  document.addEventListener("keydown", (event) => {
    if (event.target instanceof HTMLInputElement || event.target instanceof HTMLSelectElement) return;
    const action = KEYS[event.key];
    if (action) { event.preventDefault(); action(); }
  });
  if (sessionStorage.getItem(KEY_SLOT)) { $("key-state").textContent = "key set for this tab"; loadQueue(); }
}

start();
