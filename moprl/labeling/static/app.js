// moprl labeling page: shows the pending query pair, animated, and posts the person's answer.
// No framework, no build step, no CDN. Keys: ← left better, → right better, ↓ equally good, space skip.
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token") || "";
const SVGNS = "http://www.w3.org/2000/svg";
const STEP_MS = 140;        // one imagined step of the animation
const PAUSE_STEPS = 6;      // the animation rests on the last step this long before it starts again
const LONG_POLL_S = 10;     // the status request returns at the next change, or after this long
const RETRY_MS = 500;       // after an error, try again this soon
const NAME_KEY = "moprl.labeler";

const $ = (id) => document.getElementById(id);
const state = { current: null, shownAt: 0, busy: false, views: new Map(), status: null, outbox: null, anim: [],
                version: null };
// what happened, for people reading the console and for tests: [{id, choice, clicked_at, stored}]
window.moprlLog = [];

function headers(extra) { return Object.assign({ "Authorization": "Bearer " + TOKEN }, extra || {}); }

async function api(path, options) {
  const res = await fetch(path, Object.assign({ headers: headers(), cache: "no-store" }, options || {}));
  if (res.status === 401) { throw Object.assign(new Error("the token is missing or wrong: open the URL the recipe printed"), { fatal: true }); }
  if (!res.ok) { throw Object.assign(new Error(path + ": HTTP " + res.status), { status: res.status }); }
  return res.json();
}

function labelerName() { return localStorage.getItem(NAME_KEY) || ""; }

function message(text) { $("message").textContent = text || ""; }

// ------------------------------------------------------------------------------------------ drawing
function el(tag, attrs, parent) {
  const node = document.createElementNS(SVGNS, tag);
  for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, String(v));
  if (parent) parent.appendChild(node);
  return node;
}

// the numbers are written with JavaScript's shortest round-trip form: the drawing holds the float32 states exactly
function pointsOf(xy) { return xy.map((p) => p[0] + "," + p[1]).join(" "); }

function drawMaze(box, v) {
  const [x0, x1, y0, y1] = v.arena, w = x1 - x0, h = y1 - y0, pad = 0.02 * w;
  const svg = el("svg", { viewBox: `${x0 - pad} ${-y1 - pad} ${w + 2 * pad} ${h + 2 * pad}`, class: "maze",
                          "data-view": "maze", "data-start-included": v.startIncluded ? "1" : "0" }, box);
  const g = el("g", { transform: "scale(1,-1)" }, svg);  // world y up
  el("rect", { class: "arena", x: x0, y: y0, width: w, height: h, "stroke-width": 0.004 }, g);
  const [sx0, sx1, sy0, sy1] = v.start_region;
  el("rect", { class: "start-region", x: sx0, y: sy0, width: sx1 - sx0, height: sy1 - sy0, "stroke-width": 0.002 }, g);
  for (const wall of v.walls) {
    const t = wall.half_thickness, [lo, hi] = wall.opening;
    el("rect", { class: "wall", x: wall.x - t, y: y0, width: 2 * t, height: lo - y0 }, g);
    el("rect", { class: "wall", x: wall.x - t, y: hi, width: 2 * t, height: y1 - hi }, g);
  }
  el("circle", { class: "goal", cx: v.goal[0], cy: v.goal[1], r: 0.012, "stroke-width": 0.002 }, g);
  const path = v.path;
  el("polyline", { class: "traj", points: pointsOf(path), "stroke-width": 0.005 }, g);
  if (v.startIncluded) el("rect", { class: "start", x: path[0][0] - 0.008, y: path[0][1] - 0.008, width: 0.016, height: 0.016,
                                    "data-x": path[0][0], "data-y": path[0][1] }, g);
  const agent = el("circle", { class: "agent", r: Math.min(0.012, Math.max(0.006, v.agent_radius || 0)), cx: path[0][0], cy: path[0][1] }, g);
  caption(box, `${v.steps - (v.startIncluded ? 1 : 0)} imagined steps; the gold disc is the goal`);
  return (t) => { const p = path[Math.min(t, path.length - 1)]; agent.setAttribute("cx", p[0]); agent.setAttribute("cy", p[1]); };
}

function caption(box, text) { const p = document.createElement("p"); p.className = "caption"; p.textContent = text; box.appendChild(p); }

// a small line plot of several series over the steps; returns a cursor setter
function linePlot(box, series, opts) {
  const W = 300, H = 110, L = 34, B = 16, n = series[0].values.length;
  const all = series.flatMap((s) => s.values).concat(opts.extra || []);
  let lo = Math.min(...all), hi = Math.max(...all);
  if (hi - lo < 1e-9) { lo -= 1; hi += 1; }
  const sx = (i) => L + (W - L - 4) * (n > 1 ? i / (n - 1) : 0), sy = (y) => 4 + (H - B - 8) * (1 - (y - lo) / (hi - lo));
  const svg = el("svg", { viewBox: `0 0 ${W} ${H}`, class: "plot", "data-plot": opts.name }, box);
  el("path", { class: "axis", d: `M${L},4 V${H - B} H${W - 4}` }, svg);
  el("text", { x: 2, y: 12 }, svg).textContent = hi.toPrecision(3);
  el("text", { x: 2, y: H - B }, svg).textContent = lo.toPrecision(3);
  el("text", { x: L, y: H - 3 }, svg).textContent = opts.xlabel || "step";
  el("text", { x: W - 4, y: H - 3, "text-anchor": "end" }, svg).textContent = opts.title;
  for (const line of opts.lines || []) el("line", { class: "limit", x1: L, x2: W - 4, y1: sy(line), y2: sy(line) }, svg);
  for (const s of series) {
    el("polyline", { class: "series " + (s.cls || ""), points: s.values.map((y, i) => sx(i) + "," + sy(y)).join(" "),
                     "data-values": s.values.join(" ") }, svg);
  }
  if (opts.start) el("circle", { class: "start", cx: sx(0), cy: sy(series[0].values[0]), r: 3 }, svg);
  const cursor = el("line", { class: "cursor", x1: L, x2: L, y1: 4, y2: H - B }, svg);
  return (t) => { const x = sx(Math.min(t, n - 1)); cursor.setAttribute("x1", x); cursor.setAttribute("x2", x); };
}

function drawItch(box, v) {
  // the tip's path relative to the itch seen from above (x, y) and from the side (x, z), the itch zone as a circle,
  // and the contact force over time against the force limit
  const tip = v.tip_offset, r = v.itch_radius;
  const ext = Math.max(r * 2, ...tip.flatMap((p) => [Math.abs(p[0]), Math.abs(p[1]), Math.abs(p[2])])) * 1.1;
  const views = [[0, 1, "from above (x, y)"], [0, 2, "from the side (x, z)"]];
  const row = document.createElement("div"); row.style.display = "flex"; row.style.gap = "6px"; box.appendChild(row);
  const agents = [];
  for (const [a, b, name] of views) {
    const cell = document.createElement("div"); cell.style.flex = "1"; row.appendChild(cell);
    const svg = el("svg", { viewBox: `${-ext} ${-ext} ${2 * ext} ${2 * ext}`, "data-view": "itch-" + name }, cell);
    const g = el("g", { transform: "scale(1,-1)" }, svg);
    el("circle", { class: "zone", cx: 0, cy: 0, r: r, "stroke-width": ext * 0.01 }, g);
    const pts = tip.map((p) => [p[a], p[b]]);
    el("polyline", { class: "traj", points: pointsOf(pts), "stroke-width": ext * 0.015 }, g);
    if (v.startIncluded) el("circle", { class: "start", cx: pts[0][0], cy: pts[0][1], r: ext * 0.03 }, g);
    agents.push([el("circle", { class: "agent", cx: pts[0][0], cy: pts[0][1], r: ext * 0.03 }, g), pts]);
    caption(cell, name);
  }
  const force = linePlot(box, [{ values: v.force }], { name: "force", title: "contact force at the itch (N)",
                         lines: [v.force_limit], extra: [0, v.force_limit], start: v.startIncluded });
  caption(box, "green: the itch zone; dashed: the force limit");
  return (t) => {
    for (const [agent, pts] of agents) { const p = pts[Math.min(t, pts.length - 1)]; agent.setAttribute("cx", p[0]); agent.setAttribute("cy", p[1]); }
    force(t);
  };
}

function drawStrip(box, v, query, side) {
  // the domain's frames of a trajectory, one PNG strip per trajectory, played as an animation
  const canvas = document.createElement("canvas"); box.appendChild(canvas);
  const ctx = canvas.getContext("2d"), img = new Image(), n = v.steps;
  img.onload = () => { canvas.width = img.width / n; canvas.height = img.height; canvas.dataset.loaded = "1"; frame(0); };
  img.src = `api/queries/${encodeURIComponent(query.id)}/frames/${side}?token=${encodeURIComponent(TOKEN)}`;
  const frame = (t) => {
    if (!img.complete || !img.width) return;
    const k = Math.min(t, n - 1), w = img.width / n;
    ctx.imageSmoothingEnabled = false;  // frames scaled up by the server keep their pixels
    ctx.drawImage(img, k * w, 0, w, img.height, 0, 0, w, img.height);
    if (k === 0 && v.startIncluded) { ctx.fillStyle = "#2ca02c"; ctx.fillRect(4, 4, 60, 18); ctx.fillStyle = "#fff"; ctx.fillText("start", 10, 17); }
  };
  return frame;
}

function drawFrames(box, v, query, side) {
  // image domains (Maze-Image): the frames are the trajectory, nothing is drawn over them
  const frame = drawStrip(box, v, query, side);
  caption(box, `${v.steps - (v.startIncluded ? 1 : 0)} imagined frames; ${v.caption || ""}`);
  return frame;
}

function drawMujoco(box, v, query, side) {
  // MuJoCo frames of the predicted states, played as an animation, with the torso's angle and height
  const frame = drawStrip(box, v, query, side);
  const plot = linePlot(box, [{ values: v.torso_angle }, { values: v.height, cls: "b" }],
                        { name: "torso", title: "torso angle (black, rad), height (blue, m)", start: v.startIncluded });
  return (t) => { frame(t); plot(t); };
}

function drawStates(box, v) {
  const dims = v.states[0].length, series = [];
  for (let d = 0; d < dims; d++) series.push({ values: v.states.map((s) => s[d]) });
  caption(box, `${dims} state dimensions over time`);
  return linePlot(box, series, { name: "states", title: "state", start: v.startIncluded });
}

function drawSide(query, side) {
  const box = document.querySelector(`#${side} .view`);
  box.replaceChildren();
  const v = Object.assign({ startIncluded: query.start_included }, query[side]);
  if (v.view === "maze") return drawMaze(box, v);
  if (v.view === "itch") return drawItch(box, v);
  if (v.view === "frames" && query.frames) return drawFrames(box, v, query, side);
  if (v.view === "mujoco" && query.frames) return drawMujoco(box, v, query, side);
  if (v.view === "mujoco") return linePlot(box, [{ values: v.torso_angle }, { values: v.height, cls: "b" }], { name: "torso", title: "torso angle, height" });
  return drawStates(box, v);
}

// one clock for both sides: they step together
let animStart = performance.now();
function animate(now) {
  const q = state.current;
  if (q) {
    const n = q.left.steps || 1, k = Math.floor(Math.max(0, now - animStart) / STEP_MS) % (n + PAUSE_STEPS);
    for (const f of state.anim) f(Math.min(k, n - 1));
  }
  requestAnimationFrame(animate);
}

// ------------------------------------------------------------------------------------------ flow
async function view(id) {
  if (!state.views.has(id)) state.views.set(id, api(`api/queries/${encodeURIComponent(id)}`));
  try { return await state.views.get(id); } catch (err) { state.views.delete(id); throw err; }
}

function show(query) {
  state.current = query;
  state.anim = ["left", "right"].map((side) => drawSide(query, side));
  animStart = performance.now();
  $("qid").textContent = query.id;
  $("stage").dataset.queryId = query.id;
  $("stage").hidden = false;
  $("idle").hidden = true;
  for (const b of document.querySelectorAll("button.choose")) b.disabled = false;
  state.shownAt = Date.now() / 1000;
  $("stage").dataset.shownAt = String(state.shownAt);
}

function idle() {
  state.current = null;
  state.anim = [];
  delete $("stage").dataset.queryId;
  $("stage").hidden = true;
  $("idle").hidden = false;
}

function updateStatus(st) {
  state.status = st;
  $("st-episode").textContent = st.episode === null ? "–" : String(st.episode);
  $("st-pending").textContent = String(st.pending);
  $("st-answered").textContent = String(st.answered);
  $("st-loop").textContent = st.loop;
  $("st-name").textContent = labelerName() || "–";
  document.title = (st.pending ? `(${st.pending}) ` : "") + "moprl labeling";
}

async function refresh(longPoll) {
  // a long poll once the page shows what the server holds: it returns at the next change (a new query, an answer)
  const wait = longPoll && state.version !== null && labelerName() ? `?since=${state.version}&wait_s=${LONG_POLL_S}` : "";
  const st = await api("api/status" + wait);
  state.version = st.version;
  message("");
  updateStatus(st);
  if (!labelerName() || state.outbox) return;
  const ids = st.queries.map((q) => q.id);
  if (state.current && ids.includes(state.current.id)) return;  // still waiting for this one
  if (!ids.length) { idle(); return; }
  const q = await view(ids[0]);
  if (q.answer) { state.views.delete(ids[0]); return; }  // answered in another tab meanwhile
  show(q);
  if (ids.length > 1) view(ids[1]).catch(() => {});  // prefetch the next one
}

async function send() {
  // posts the outbox until the server has it (a restart in between: the answer is posted again, and a query
  // answered before returns its stored answer, so nothing is doubled)
  const item = state.outbox;
  const stored = await api(`api/queries/${encodeURIComponent(item.id)}/answer`, {
    method: "POST", headers: headers({ "Content-Type": "application/json" }), body: JSON.stringify(item.body) });
  state.outbox = null;
  state.views.delete(item.id);
  window.moprlLog.push({ id: item.id, choice: item.body.choice, clicked_at: item.body.answered_at, stored });
  $("last").textContent = `${item.id}: ${stored.choice}${stored.new ? "" : " (answered before)"} — stored`;
}

function answer(choice) {
  const q = state.current;
  if (!q || state.busy || state.outbox || !labelerName()) return;
  state.busy = true;
  if (document.activeElement && document.activeElement.blur) document.activeElement.blur();  // space must not click it
  for (const b of document.querySelectorAll("button.choose")) b.disabled = true;
  const now = Date.now() / 1000;
  state.outbox = { id: q.id, body: { choice, labeler: labelerName(), shown_at: Math.min(state.shownAt, now), answered_at: now } };
  state.current = null;
  send().catch(onError).finally(() => { state.busy = false; tick(0); });
}

function onError(err) {
  message(err.fatal ? err.message : "connection lost (" + err.message + "); retrying…");
}

let timer = null, generation = 0;
function tick(delay, longPoll) {
  // one refresh chain at a time: a newer tick makes an older chain stop when its request returns
  clearTimeout(timer);
  const mine = ++generation;
  timer = setTimeout(async () => {
    let next = labelerName() ? 0 : RETRY_MS;  // no name yet: the form waits, the counts refresh slowly
    try {
      if (state.outbox && !state.busy) { state.busy = true; try { await send(); } finally { state.busy = false; } }
      await refresh(longPoll);
    } catch (err) { onError(err); if (err.fatal) return; next = RETRY_MS; state.version = null; }
    if (mine === generation) tick(next, next === 0 && !state.outbox);
  }, delay);
}

function askName() {
  $("name-form").hidden = false;
  $("name-input").value = labelerName();
  $("name-input").focus();
}

$("name-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const name = $("name-input").value.trim();
  if (!name) return;
  localStorage.setItem(NAME_KEY, name);
  $("name-form").hidden = true;
  $("st-name").textContent = name;
  tick(0);
});
$("rename").addEventListener("click", askName);
for (const b of document.querySelectorAll("button.choose")) b.addEventListener("click", () => answer(b.dataset.choice));
document.addEventListener("keydown", (ev) => {
  if (ev.target && ev.target.tagName === "INPUT") return;
  const choice = { ArrowLeft: "left", ArrowRight: "right", ArrowDown: "tie", " ": "skip" }[ev.key];
  if (!choice) return;
  ev.preventDefault();
  answer(choice);
});
document.addEventListener("keyup", (ev) => { if (ev.key === " " && !(ev.target && ev.target.tagName === "INPUT")) ev.preventDefault(); });

if (!labelerName()) askName();
requestAnimationFrame(animate);
tick(0);
