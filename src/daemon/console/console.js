// The rgbn operator console: plain JS, no build step, served from the binary.
//
// Query parameters: ?session=NAME selects a session; ?autostart=NAME starts a capture
// named NAME on load (optional lights=, exposure_us=, styles=a,b) and keeps the page
// loading until it has finished, so a headless browser's screenshot shows the results.
"use strict";

const params = new URLSearchParams(location.search);
let token = sessionStorage.getItem("rgbn-token") || params.get("token") || "";
let selected = params.get("session") || params.get("autostart") || null;
let styles = [];
const sessions = new Map();

function withToken(path) {
  if (!token) return path;
  return path + (path.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(token);
}

async function api(path, opts = {}) {
  const headers = Object.assign({ "Content-Type": "application/json" }, opts.headers || {});
  if (token) headers["Authorization"] = "Bearer " + token;
  const res = await fetch(path, Object.assign({}, opts, { headers }));
  if (res.status === 401) {
    const t = prompt("This station needs its API token:");
    if (t) { token = t; sessionStorage.setItem("rgbn-token", t); return api(path, opts); }
  }
  let body = null;
  try { body = await res.json(); } catch (_) { body = null; }
  if (!res.ok) throw new Error((body && body.error) || res.statusText);
  return body;
}

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k === "style") e.style.cssText = v; // CSSOM, allowed by the page's CSP

    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
}

function fmtEta(s) {
  if (s === null || s === undefined) return "–";
  if (s < 1) return "<1 s";
  if (s < 90) return Math.round(s) + " s";
  return Math.round(s / 60) + " min";
}

// "all" or "0-11,14" -> list of channels (null = every channel).
function parseLights(text) {
  const t = text.trim();
  if (t === "" || t === "all") return null;
  const out = [];
  for (const part of t.split(",")) {
    const m = part.trim().match(/^(\d+)(?:-(\d+))?$/);
    if (!m) throw new Error("lights: " + part + " is not N or N-M");
    const a = +m[1], b = m[2] === undefined ? a : +m[2];
    for (let i = a; i <= b; i++) out.push(i);
  }
  return out;
}

function newName() {
  const d = new Date(), p = (n) => String(n).padStart(2, "0");
  return `s-${d.getFullYear()}${p(d.getMonth() + 1)}${p(d.getDate())}-${p(d.getHours())}${p(d.getMinutes())}${p(d.getSeconds())}`;
}

// Show a failure in the header pill, coloured as one.
function showError(text) {
  const pill = document.getElementById("health");
  pill.textContent = text;
  pill.className = "pill error";
}

// A script error is a failure the operator must see, not a line in a hidden console.
window.addEventListener("error", (ev) => showError("script error: " + ev.message));
window.addEventListener("unhandledrejection", (ev) => showError("error: " + ((ev.reason && ev.reason.message) || ev.reason)));

async function refreshHealth() {
  try {
    const h = await api("/api/health");
    const pill = document.getElementById("health");
    pill.textContent = h.status;
    pill.className = "pill " + h.status;
    const d = await api("/api/devices");
    document.getElementById("devices").textContent =
      `camera ${d.camera_backend} (${d.camera.width}×${d.camera.height}) · dome ${d.dome_backend} (${d.dome.channels} channels)`;
  } catch (e) {
    showError("unreachable: " + e.message);
  }
}

function renderList() {
  const tbody = document.querySelector("#sessions tbody");
  tbody.replaceChildren();
  const all = [...sessions.values()].sort((a, b) => b.created_unix_ms - a.created_unix_ms);
  for (const s of all) {
    const pct = Math.round(100 * (s.progress.fraction || 0));
    const actions = el("td");
    if (["queued", "capturing", "calibrating", "solving", "rendering"].includes(s.state)) {
      actions.append(el("button", { class: "small", onclick: (ev) => { ev.stopPropagation(); act(s.name, "cancel"); } }, "Cancel"));
    } else if (["failed", "cancelled", "interrupted"].includes(s.state)) {
      actions.append(el("button", { class: "small", onclick: (ev) => { ev.stopPropagation(); act(s.name, "resume"); } }, "Resume"));
    }
    const row = el("tr", { class: s.name === selected ? "selected" : "", onclick: () => select(s.name) },
      el("td", {}, s.name),
      el("td", {}, s.kind),
      el("td", { class: "state-" + s.state }, s.state + (s.progress.cancel_requested ? " (cancelling)" : "")),
      el("td", {}, el("div", { class: "bar", title: pct + "%" }, el("span", { style: `width:${pct}%` })),
        ` ${s.progress.frames_done}/${s.progress.frames_total}`),
      el("td", {}, s.state === "done" ? "done" : fmtEta(s.progress.eta_s)),
      el("td", { class: s.frames_with_warnings ? "warn" : "muted" }, s.frames_with_warnings),
      actions);
    tbody.append(row);
  }
}

async function act(name, what) {
  try { upsert(await api(`/api/sessions/${encodeURIComponent(name)}/${what}`, { method: "POST" })); }
  catch (e) { alert(`${what} ${name}: ${e.message}`); }
}

function upsert(s) {
  sessions.set(s.name, Object.assign(sessions.get(s.name) || {}, s));
  renderList();
  if (s.name === selected) renderDetail(sessions.get(s.name));
}

async function select(name) {
  selected = name;
  const u = new URL(location.href);
  u.searchParams.set("session", name);
  history.replaceState(null, "", u);
  renderList();
  try { upsert(await api(`/api/sessions/${encodeURIComponent(name)}`)); } catch (_) { /* not there yet */ }
}

function fileUrl(name, path) {
  return withToken(`/api/sessions/${encodeURIComponent(name)}/files/${path}`);
}

let shownResults = null;
function renderResults(s) {
  const box = document.getElementById("results");
  // A list entry carries no files or styles: the results wait for the session's full view.
  if (s.state === "done" && !(Array.isArray(s.files) && Array.isArray(s.styles))) return;
  const key = s.name + ":" + s.state + ":" + (s.files || []).length;
  if (shownResults === key) return;
  shownResults = key;
  const waiter = document.getElementById("waiter");
  box.replaceChildren();
  if (waiter && waiter.dataset.session === s.name) box.append(waiter.closest("figure"));
  if (s.state !== "done") {
    if (!box.children.length) box.append(el("p", { class: "muted" }, "Results appear when the session is done."));
    return;
  }
  const pics = (s.files || []).filter((f) => f.endsWith(".png"));
  const order = ["normals.png", "albedo.png"].concat(s.styles.map((st) => st + ".png"))
    .concat(pics.filter((f) => !["normals.png", "albedo.png"].includes(f) && !s.styles.includes(f.replace(/\.png$/, ""))));
  for (const f of order) {
    if (!pics.includes(f)) continue;
    if (waiter && waiter.dataset.session === s.name && f === "normals.png") continue;
    box.append(el("figure", {}, el("img", { src: fileUrl(s.name, "results/" + f), alt: f }), el("figcaption", {}, f.replace(/\.png$/, ""))));
  }
  api(`/api/sessions/${encodeURIComponent(s.name)}/files`).then((files) => {
    const ul = document.getElementById("files");
    ul.replaceChildren(...files.map((f) => el("li", {}, el("a", { href: fileUrl(s.name, f.path) }, f.path), ` (${f.bytes} bytes)`)));
  }).catch(() => {});
}

let liveStamp = 0;
function refreshLive(s, force) {
  const now = Date.now();
  if (!force && now - liveStamp < 250) return;
  liveStamp = now;
  const base = `/api/sessions/${encodeURIComponent(s.name)}`;
  if (s.has_frame) document.getElementById("live-frame").src = withToken(`${base}/frame.png?t=${now}`);
  if (s.has_preview) document.getElementById("live-preview").src = withToken(`${base}/preview.png?t=${now}`);
}

function renderDetail(s) {
  document.getElementById("detail").hidden = false;
  document.getElementById("detail-title").textContent = s.name;
  const p = s.progress || {};
  document.getElementById("detail-state").textContent =
    `${s.kind} · ${s.state} · ${p.frames_done}/${p.frames_total} frames · ${Math.round(100 * (p.fraction || 0))}% · ETA ${s.state === "done" ? "done" : fmtEta(p.eta_s)}`;
  document.getElementById("detail-error").textContent = s.error || "";
  const note = s.preview && s.preview.note;
  document.getElementById("preview-caption").textContent =
    "Live normal preview" + (s.preview ? ` (${s.preview.frames} lights)` : "") + (note ? ` — ${note}` : "");
  const tbody = document.querySelector("#checks tbody");
  tbody.replaceChildren(...(s.checks || []).map((c) => el("tr", { class: c.warnings.length ? "warn" : "" },
    el("td", {}, c.slot), el("td", {}, c.file), el("td", {}, c.light_id ?? "dark"),
    el("td", {}, (100 * c.clipped_fraction).toFixed(2) + "%"), el("td", {}, (100 * c.p99_fraction).toFixed(1) + "%"),
    el("td", {}, c.warnings.join("; ") || "ok"))));
  refreshLive(s, true);
  renderResults(s);
}

function onEvent(kind, ev) {
  const msg = JSON.parse(ev.data);
  if (kind === "session") {
    // A session event carries the summary; fetch the full view when it is selected.
    upsert(msg.data);
    if (msg.session === selected) api(`/api/sessions/${encodeURIComponent(selected)}`).then(upsert).catch(() => {});
  } else if (kind === "frame") {
    const s = sessions.get(msg.session);
    if (!s) return;
    s.progress = msg.data.progress;
    s.has_frame = true;
    s.checks = (s.checks || []).filter((c) => c.slot !== msg.data.slot).concat([{
      slot: msg.data.slot, file: msg.data.file, light_id: msg.data.light_id, warnings: msg.data.warnings,
      clipped_fraction: msg.data.clipped_fraction, p99_fraction: msg.data.p99_fraction,
    }]).sort((a, b) => a.slot - b.slot);
    s.frames_with_warnings = s.checks.filter((c) => c.warnings.length).length;
    renderList();
    if (msg.session === selected) renderDetail(s);
  } else if (kind === "preview") {
    const s = sessions.get(msg.session);
    if (!s) return;
    s.preview = msg.data;
    s.has_preview = s.has_preview || msg.data.frames > 0;
    if (msg.session === selected) renderDetail(s);
  } else if (kind === "lagged") {
    loadSessions();
  }
}

function connectEvents() {
  const es = new EventSource(withToken("/api/events"));
  for (const k of ["session", "frame", "preview", "lagged"]) es.addEventListener(k, (ev) => onEvent(k, ev));
  es.onopen = () => loadSessions();
}

async function loadSessions() {
  try {
    const list = await api("/api/sessions");
    for (const s of list) upsert(s);
    if (selected && sessions.has(selected)) select(selected);
  } catch (e) {
    showError("error: " + e.message);
  }
}

async function startSession(body) {
  const s = await api("/api/sessions", { method: "POST", body: JSON.stringify(body) });
  upsert(s);
  select(s.name);
  return s;
}

function formSetup() {
  const f = document.getElementById("new-session");
  f.elements.name.value = newName();
  f.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const err = document.getElementById("new-error");
    err.textContent = "";
    try {
      const body = { name: f.elements.name.value.trim(), dark_frame: f.elements.dark_frame.checked,
        styles: [...document.querySelectorAll("#style-boxes input:checked")].map((i) => i.value) };
      const lights = parseLights(f.elements.lights.value);
      if (lights) body.lights = lights;
      if (f.elements.exposure_us.value) body.exposure_us = +f.elements.exposure_us.value;
      await startSession(body);
      f.elements.name.value = newName();
    } catch (e) { err.textContent = e.message; }
  });
  const r = document.getElementById("new-replay");
  r.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const err = document.getElementById("replay-error");
    err.textContent = "";
    try {
      const s = await api("/api/replays", { method: "POST",
        body: JSON.stringify({ name: r.elements.name.value.trim(), source: r.elements.source.value.trim() }) });
      upsert(s);
      select(s.name);
    } catch (e) { err.textContent = e.message; }
  });
}

async function loadStyles() {
  const st = await api("/api/styles");
  styles = st.styles;
  const box = document.getElementById("style-boxes");
  for (const s of styles) {
    box.append(el("label", {}, Object.assign(el("input", { type: "checkbox", value: s }), { checked: st.default.includes(s) }), " " + s));
  }
}

// Autostart: a waiter image that loads only once the session is done keeps the page's
// load event (and so a headless screenshot) until the normals are on screen.
function autostart(name) {
  const img = el("img", { id: "waiter", alt: "normals", "data-session": name,
    src: withToken(`/api/sessions/${encodeURIComponent(name)}/wait?timeout_s=300&file=results/normals.png`) });
  document.getElementById("results").append(el("figure", {}, img, el("figcaption", {}, "normals")));
  document.getElementById("detail").hidden = false;
  const body = { name };
  if (params.get("lights")) body.lights = parseLights(params.get("lights"));
  if (params.get("exposure_us")) body.exposure_us = +params.get("exposure_us");
  if (params.get("styles")) body.styles = params.get("styles").split(",");
  startSession(body).catch((e) => { document.getElementById("new-error").textContent = e.message; });
}

formSetup();
if (params.get("autostart")) autostart(params.get("autostart"));
loadStyles().catch(() => {});
refreshHealth();
setInterval(refreshHealth, 10000);
connectEvents();
