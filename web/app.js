/* NF-ATC operator console (static, no build step).
 *
 * Polls the REST API: /api/aircraft (~2 Hz), /api/simulation (~1 Hz), /api/events?since= (~1 Hz);
 * sends operator commands (PATCH /api/aircraft/{cs}, simulation controls).  Every API error is
 * shown in #error-banner with the server's message (and the offending field of a 422), never
 * swallowed.  The 3D viewer (viser, its own port from GET /api/viewer) is embedded as an iframe.
 *
 * Access: every command is JSON (content-type: application/json, which a cross-site form cannot
 * send) and carries the operator token in X-NFATC-Token when the console has one.  The token comes
 * from the page (<meta name="nfatc-token">, rendered by a server bound to loopback only) or from the
 * operator, who types it into the "Operator token" box; it is kept in sessionStorage (this tab only).
 * Reads never need it.  A 401 says so in the banner and opens the token box.
 *
 * Recorded runs ("Runs" button): the list of GET /api/runs; opening one shows its summary, its
 * audit trail (/commands: who changed what, when), its events, export links (CSV / Parquet) and a
 * 2D playback on a <canvas>, fed from /trajectories in windows of sim time (a window is fetched
 * ahead of the playhead, frames well behind it are dropped) and interpolated between the 1 Hz
 * samples.  The live view keeps polling underneath.
 */
"use strict";

const AIRCRAFT_MS = 500;
const SIM_MS = 1000;
const EVENTS_MS = 1000;
const MAX_ROWS = 500;        // rows drawn at once (filter to narrow bigger worlds)
const MAX_EVENTS = 300;
const CLASS_CHOICES = [0, 1, 2, 3, 4, 5];
const TOKEN_KEY = "nfatc-token";              // sessionStorage key of the token the operator typed

const $ = (id) => document.getElementById(id);

const state = {
  aircraft: [],
  sortKey: "callsign",
  sortDir: 1,
  filter: "",
  rows: new Map(),           // callsign -> <tr>
  pending: new Set(),        // callsigns with a PATCH in flight
  eventsSince: 0,
  eventCount: 0,
  speedUnit: "",
  lengthUnit: "",
  errorTimer: null,
  serverSpeed: null,
  serverScenario: null,
};

// ------------------------------------------------------------------ operator access
function metaContent(name) {
  const meta = document.querySelector(`meta[name="${name}"]`);
  return meta ? meta.getAttribute("content") : null;
}

function storedToken() {
  try { return sessionStorage.getItem(TOKEN_KEY) || ""; } catch (_) { return ""; }
}

function storeToken(token) {
  try {
    if (token) sessionStorage.setItem(TOKEN_KEY, token);
    else sessionStorage.removeItem(TOKEN_KEY);
  } catch (_) { /* storage unavailable: the token lives until the page is left */ }
}

const access = {
  required: metaContent("nfatc-access") === "token",
  pageToken: metaContent("nfatc-token") || "",
  typedToken: storedToken(),
  get token() { return this.typedToken || this.pageToken; },
};

function renderAccess() {
  const badge = $("access-state");
  const operator = !access.required || Boolean(access.token);
  badge.textContent = !access.required && !access.token ? "open" : operator ? "operator" : "read-only";
  badge.className = `access-state ${operator ? "operator" : "read-only"}`;
  $("token-form").hidden = operator;
}

function askForToken() {
  $("token-form").hidden = false;
  $("token-input").focus();
}

function useToken(token) {
  access.typedToken = token.trim();
  storeToken(access.typedToken);
  $("token-input").value = "";
  renderAccess();
  if (access.typedToken) hideError();
}

/** A 401: the token is missing or wrong; forget a typed one and ask for it. */
function tokenRefused() {
  if (access.typedToken) useToken("");
  access.required = true;
  renderAccess();
  askForToken();
}

// ------------------------------------------------------------------ API + errors
class ApiError extends Error {
  constructor(status, message, body) {
    super(message);
    this.status = status;
    this.body = body;
  }
}

function fieldOf(loc) {
  if (!Array.isArray(loc)) return loc == null ? "" : String(loc);
  const parts = loc.filter((p) => p !== "body" && p !== "query" && p !== "path");
  return parts.map((p, i) => (typeof p === "number" ? `[${p}]` : (i ? "." : "") + p)).join("");
}

/** The human message of an error body: FastAPI validation lists, {field, message}, {detail: str} ... */
function describeError(body, status) {
  if (body == null || body === "") return `HTTP ${status}`;
  if (typeof body === "string") return body;
  const one = (item) => {
    if (item == null) return "";
    if (typeof item === "string") return item;
    const field = item.field ?? fieldOf(item.loc);
    const msg = item.message ?? item.msg ?? item.detail ?? item.error ?? "";
    return field ? `${field}: ${msg}` : String(msg || JSON.stringify(item));
  };
  const list = body.problems ?? body.errors;
  if (Array.isArray(list) && list.length) return list.map(one).join("; ");
  if (Array.isArray(body.detail)) return body.detail.map(one).join("; ");
  if (body.detail && typeof body.detail === "object") {
    const inner = body.detail.problems ?? body.detail.errors;
    if (Array.isArray(inner) && inner.length) return inner.map(one).join("; ");
    return one(body.detail);
  }
  if (typeof body.detail === "string") return body.field ? `${body.field}: ${body.detail}` : body.detail;
  if (body.field || body.message || body.error) return one(body);
  return JSON.stringify(body);
}

async function api(method, path, body) {
  const init = { method, headers: {} };
  const command = method !== "GET" && method !== "HEAD";
  if (command || body !== undefined) init.headers["Content-Type"] = "application/json";
  if (command && access.token) init.headers["X-NFATC-Token"] = access.token;
  if (body !== undefined) init.body = JSON.stringify(body);
  let response;
  try {
    response = await fetch(path, init);
  } catch (err) {
    throw new ApiError(0, `${method} ${path}: server unreachable (${err.message || err})`, null);
  }
  const text = await response.text();
  let data = text;
  try { data = text ? JSON.parse(text) : null; } catch (_) { /* plain text */ }
  if (response.status === 401) {
    tokenRefused();
    throw new ApiError(401, `${method} ${path} → 401: ${describeError(data, 401)}. Enter the operator token `
      + "(top right) to change the simulation; reading works without it.", data);
  }
  if (!response.ok) {
    throw new ApiError(response.status, `${method} ${path} → ${response.status}: ${describeError(data, response.status)}`, data);
  }
  return data;
}

function showError(message) {
  $("error-text").textContent = message;
  $("error-banner").hidden = false;
  clearTimeout(state.errorTimer);
  state.errorTimer = setTimeout(hideError, 12000);
}

function hideError() {
  $("error-banner").hidden = true;
}

/** Run an operator action; its error goes to the banner. */
async function act(fn) {
  try {
    const out = await fn();
    return out;
  } catch (err) {
    showError(err instanceof ApiError ? err.message : String(err && err.message ? err.message : err));
    return undefined;
  }
}

// ------------------------------------------------------------------ formatting
function fmt(value, digits = 3) {
  if (value === null || value === undefined || value === "") return "–";
  const v = Number(value);
  if (!Number.isFinite(v)) return typeof value === "string" ? value : "–";
  if (Math.abs(v) >= 1000) return v.toFixed(0);
  return Number(v.toPrecision(digits)).toString();
}

function fmtSpeed(value) {
  if (value === null || value === undefined) return "–";
  const v = Number(value);
  if (!Number.isFinite(v)) return "–";
  return Math.abs(v) >= 100 ? v.toFixed(0) : v.toFixed(2);
}

function fmtTime(seconds) {
  if (seconds === null || seconds === undefined) return "–";
  const v = Number(seconds);
  if (!Number.isFinite(v)) return "–";
  const sign = v < 0 ? "-" : "";
  const a = Math.abs(v);
  if (a < 60) return `${sign}${a.toFixed(1)} s`;
  const m = Math.floor(a / 60);
  const s = Math.floor(a % 60).toString().padStart(2, "0");
  return `${sign}${m}:${s}`;
}

function classChip(priority) {
  const p = Number(priority);
  const span = document.createElement("span");
  span.className = `chip c${Math.min(Math.max(p, 0), 5)}`;
  span.textContent = String(priority);
  return span;
}

// ------------------------------------------------------------------ aircraft table
function asList(data, key) {
  if (Array.isArray(data)) return data;
  if (data && Array.isArray(data[key])) return data[key];
  if (data && Array.isArray(data.items)) return data.items;
  return [];
}

function valueFor(a, key) {
  const v = a[key];
  if (key === "callsign" || key === "mode" || key === "status") return v == null ? "" : String(v);
  const n = Number(v);
  return v === null || v === undefined || !Number.isFinite(n) ? null : n;
}

function compare(a, b) {
  const key = state.sortKey;
  const x = valueFor(a, key);
  const y = valueFor(b, key);
  if (x === y) return String(a.callsign).localeCompare(String(b.callsign), undefined, { numeric: true });
  if (x === null) return 1;         // missing values last, whatever the direction
  if (y === null) return -1;
  if (typeof x === "string") return state.sortDir * x.localeCompare(y, undefined, { numeric: true });
  return state.sortDir * (x - y);
}

function matches(a, filter) {
  if (!filter) return true;
  const f = filter.toLowerCase();
  const m = /^(?:class|c)\s*[:=]?\s*(\d+)$/.exec(f);
  if (m) return Number(a.priority) === Number(m[1]);
  return [a.callsign, a.mode, a.status, String(a.priority)].some((s) => String(s ?? "").toLowerCase().includes(f));
}

function makeRow(a) {
  const tr = document.createElement("tr");
  tr.dataset.callsign = a.callsign;
  tr.dataset.testid = "aircraft-row";
  tr.setAttribute("data-testid", "aircraft-row");
  const cells = {};
  for (const [name, cls] of [["cs", "cs"], ["cls", "cls"], ["mode", "mode"], ["status", "status"],
                             ["speed", "num speed"], ["phi", "num phi"], ["left", "num time-left"]]) {
    const td = document.createElement("td");
    td.className = cls;
    tr.appendChild(td);
    cells[name] = td;
  }
  cells.cs.textContent = a.callsign;

  const tdSel = document.createElement("td");
  const select = document.createElement("select");
  select.className = "priority";
  select.setAttribute("data-testid", "priority-select");
  select.title = `priority class of ${a.callsign} (0 = emergency)`;
  for (const c of CLASS_CHOICES) {
    const opt = document.createElement("option");
    opt.value = String(c);
    opt.textContent = String(c);
    if (c === 0) opt.title = "class 0: emergency (everyone avoids it)";
    select.appendChild(opt);
  }
  select.addEventListener("change", () => {
    const raw = select.value;
    const n = Number(raw);
    patchAircraft(a.callsign, { priority: raw !== "" && Number.isFinite(n) ? n : raw });
  });
  tdSel.appendChild(select);
  tr.appendChild(tdSel);

  const tdBtn = document.createElement("td");
  const button = document.createElement("button");
  button.type = "button";
  button.className = "emergency";
  button.setAttribute("data-testid", "emergency");
  button.textContent = "Emergency";
  button.title = `declare an emergency for ${a.callsign} (class 0, flies direct)`;
  button.addEventListener("click", () => patchAircraft(a.callsign, { priority: 0, mode: "emergency" }));
  tdBtn.appendChild(button);
  tr.appendChild(tdBtn);

  tr._cells = cells;
  tr._select = select;
  tr._last = {};
  return tr;
}

function setText(tr, name, text) {
  if (tr._last[name] !== text) {
    tr._last[name] = text;
    tr._cells[name].textContent = text;
  }
}

function updateRow(tr, a) {
  const p = Number(a.priority);
  if (tr._last.priority !== p) {
    tr._last.priority = p;
    tr._cells.cls.replaceChildren(classChip(a.priority));
    if (!CLASS_CHOICES.includes(p) && ![...tr._select.options].some((o) => o.value === String(p))) {
      const opt = document.createElement("option");
      opt.value = String(p);
      opt.textContent = String(p);
      tr._select.appendChild(opt);
    }
  }
  const busy = state.pending.has(a.callsign) || document.activeElement === tr._select;
  if (!busy && tr._select.value !== String(p)) tr._select.value = String(p);
  tr.classList.toggle("pending", state.pending.has(a.callsign));

  const mode = String(a.mode ?? "");
  if (tr._last.mode !== mode) {
    tr._last.mode = mode;
    tr._cells.mode.textContent = mode;
    tr._cells.mode.className = `mode mode-${mode}`;
  }
  const button = tr.querySelector("button.emergency");
  const cannot = mode === "emergency" || mode === "obstacle" || mode === "moving_obstacle";
  if (button.disabled !== cannot) button.disabled = cannot;
  setText(tr, "status", String(a.status ?? ""));
  setText(tr, "speed", fmtSpeed(a.speed));
  setText(tr, "phi", fmt(a.phi, 3));
  const left = a.time_left;
  setText(tr, "left", fmtTime(left));
  tr._cells.left.classList.toggle("late", Number.isFinite(Number(left)) && left !== null && Number(left) < 0);
  tr.classList.toggle("los", Boolean(a.in_los));
  tr.classList.toggle("holding", a.status === "holding");
  tr.dataset.priority = String(p);
  tr.dataset.mode = mode;
}

function renderTable() {
  const body = $("aircraft-body");
  const shown = state.aircraft.filter((a) => matches(a, state.filter)).sort(compare);
  const visible = shown.slice(0, MAX_ROWS);
  const keep = new Set(visible.map((a) => a.callsign));
  for (const [cs, tr] of state.rows) {
    if (!keep.has(cs)) {
      tr.remove();
      state.rows.delete(cs);
    }
  }
  let previous = null;
  for (const a of visible) {
    let tr = state.rows.get(a.callsign);
    if (!tr) {
      tr = makeRow(a);
      state.rows.set(a.callsign, tr);
    }
    updateRow(tr, a);
    const expected = previous ? previous.nextSibling : body.firstChild;
    if (expected !== tr) body.insertBefore(tr, expected);
    previous = tr;
  }
  const total = state.aircraft.length;
  $("row-count").textContent = shown.length === total ? `${total} aircraft` : `${shown.length} of ${total}`;
  $("table-note").textContent = shown.length > MAX_ROWS
    ? `showing the first ${MAX_ROWS} of ${shown.length}: type in the filter to narrow` : "";
}

async function patchAircraft(callsign, body) {
  state.pending.add(callsign);
  renderTable();
  try {
    await api("PATCH", `/api/aircraft/${encodeURIComponent(callsign)}`, body);
  } catch (err) {
    showError(err.message);
  } finally {
    state.pending.delete(callsign);
  }
  await Promise.all([refreshAircraft(), refreshSimulation()]);
}

async function refreshAircraft() {
  try {
    state.aircraft = asList(await api("GET", "/api/aircraft"), "aircraft");
    renderTable();
  } catch (err) {
    showError(err.message);
  }
}

// ------------------------------------------------------------------ simulation
function setSelectValue(select, value) {
  if (document.activeElement === select) return;
  if (![...select.options].some((o) => o.value === value)) {
    const opt = document.createElement("option");
    opt.value = value;
    opt.textContent = value === "max" ? "max" : `${value}×`;
    select.appendChild(opt);
  }
  select.value = value;
}

async function refreshSimulation() {
  let sim;
  try {
    sim = await api("GET", "/api/simulation");
  } catch (err) {
    showError(err.message);
    return;
  }
  if (!sim) return;
  const metrics = sim.metrics || {};
  state.lengthUnit = sim.length_unit || state.lengthUnit;
  state.speedUnit = sim.speed_unit || state.speedUnit;
  $("m-time").textContent = fmtTime(sim.time);
  const st = $("m-state");
  st.textContent = sim.running ? "running" : "paused";
  st.className = `state ${sim.running ? "running" : "paused"}`;
  const count = sim.aircraft ?? sim.size ?? sim.entities ?? state.aircraft.length;
  $("m-count").textContent = typeof count === "object" ? state.aircraft.length : String(count);
  const los = metrics.los_controlled;
  $("m-los").textContent = los === undefined ? "–" : String(los);
  $("m-los").className = Number(los) > 0 ? "bad" : "";
  $("m-clearance").textContent = metrics.min_clearance == null ? "–"
    : `${fmt(metrics.min_clearance, 3)} ${state.lengthUnit}`.trim();
  $("m-arrivals").textContent = metrics.arrivals === undefined ? "–" : String(metrics.arrivals);
  // follow the server's speed and scenario when they change, without undoing an operator's pick
  const speed = sim.speed !== undefined ? sim.speed : sim.sim_speed;
  const speedValue = speed === null || speed === "max" || speed === Infinity ? "max" : String(Number(speed));
  if (speedValue !== state.serverSpeed) {
    state.serverSpeed = speedValue;
    setSelectValue($("speed-select"), speedValue);
  }
  const scenario = sim.scenario ?? sim.scenario_name;
  if (scenario && scenario !== state.serverScenario) {
    state.serverScenario = scenario;
    setSelectValue($("scenario-select"), String(scenario));
  }
  if (sim.error) showError(`simulation: ${sim.error}`);
}

async function loadScenarios() {
  try {
    const data = await api("GET", "/api/scenarios");
    const names = asList(data, "scenarios").map((s) => (typeof s === "string" ? s : s.name));
    const select = $("scenario-select");
    const current = select.value;
    select.replaceChildren(...names.map((n) => {
      const opt = document.createElement("option");
      opt.value = n;
      opt.textContent = n;
      return opt;
    }));
    if (current && names.includes(current)) select.value = current;
  } catch (err) {
    showError(err.message);
  }
}

function afterCommand() {
  refreshSimulation();
  refreshAircraft();
}

// ------------------------------------------------------------------ events
function eventText(e) {
  const who = e.pair ? e.pair.join(" ↔ ") : (e.callsign ?? "");
  const extra = [];
  switch (e.type) {
    case "priority_change":
      extra.push(`class ${e.from_priority}→${e.to_priority}`);
      if (e.to_mode && e.to_mode !== e.from_mode) extra.push(e.to_mode);
      if (e.source) extra.push(`by ${e.source}`);
      break;
    case "loss_of_separation":
      if (e.distance !== undefined) extra.push(`d ${fmt(e.distance)} < ${fmt(e.separation)}`);
      if (e.controlled === false) extra.push("uncontrolled");
      break;
    case "arrival":
      if (e.arrival_time !== undefined) extra.push(`after ${fmtTime(e.arrival_time)}`);
      if (e.ratio !== undefined) extra.push(`${fmt(100 * e.ratio, 3)}% of bound`);
      break;
    default:
      for (const k of ["message", "reason", "mode", "scenario"]) if (e[k] !== undefined) extra.push(String(e[k]));
  }
  return [who, extra.join(" · ")].filter(Boolean).join("  ");
}

function addEvents(events) {
  const list = $("events");
  for (const e of events) {
    const li = document.createElement("li");
    const type = String(e.type ?? "event");
    li.className = type === "loss_of_separation" ? "los" : type;
    li.dataset.type = type;
    li.dataset.seq = String(e.seq ?? "");
    const t = document.createElement("span");
    t.className = "t";
    t.textContent = fmtTime(e.t);
    const ty = document.createElement("span");
    ty.className = "type";
    ty.textContent = type.replace(/_/g, " ");
    const tx = document.createElement("span");
    tx.className = "text";
    tx.textContent = eventText(e);
    li.append(t, ty, tx);
    list.insertBefore(li, list.firstChild);   // newest on top
    state.eventCount += 1;
  }
  while (list.children.length > MAX_EVENTS) list.removeChild(list.lastChild);
  $("events-count").textContent = state.eventCount ? `${state.eventCount} received` : "";
}

async function refreshEvents() {
  let data;
  try {
    data = await api("GET", `/api/events?since=${state.eventsSince}&limit=200`);
  } catch (err) {
    showError(err.message);
    return;
  }
  const events = asList(data, "events");
  let next = data && !Array.isArray(data) ? (data.next_since ?? data.next ?? data.since) : undefined;
  if (next === undefined || next === null) {
    next = events.reduce((m, e) => Math.max(m, Number(e.seq) || 0), state.eventsSince);
  }
  if (Number(next) < state.eventsSince) {      // the log restarted (a new scenario)
    $("events").replaceChildren();
    state.eventCount = 0;
  }
  state.eventsSince = Number(next);
  if (events.length) addEvents([...events].sort((a, b) => (a.seq ?? 0) - (b.seq ?? 0)));
}

// ------------------------------------------------------------------ viewer
async function setupViewer() {
  const note = $("viewer-note");
  let info;
  try {
    info = await api("GET", "/api/viewer");
  } catch (err) {
    note.textContent = `3D viewer unavailable (${err.message})`;
    return;
  }
  const port = info && info.port;
  if (!port) {
    note.textContent = "No 3D viewer is running (start the service with a --viewer-port).";
    return;
  }
  const url = `${location.protocol}//${location.hostname}:${port}/`;
  const frame = document.createElement("iframe");
  frame.id = "viewer-frame";
  frame.setAttribute("data-testid", "viewer-frame");
  frame.title = "3D viewer";
  frame.src = url;
  $("viewer-box").replaceChildren(frame);
  const link = $("viewer-link");
  link.href = url;
  link.hidden = false;
}

// ------------------------------------------------------------------ recorded runs
const RUN_WINDOW_S = 30;          // sim seconds of samples per /trajectories request
const RUN_ROWS_PER_FETCH = 50000; // rows per request at most (whole samples; fewer seconds for big runs)
const RUN_PREFETCH_S = 12;        // fetch the next window when the playhead is this close to the loaded end
const RUN_KEEP_BEHIND_S = 10;     // frames kept behind the playhead
const RUN_PAGE = 500;             // events / commands per request
const MAX_COMMANDS = 5000;        // audit-trail rows shown
const SAME_T = 1e-6;

const runs = { open: false, list: [], current: null, playback: null, events: [], eventsSince: 0, token: 0 };

function classColors() {
  const style = getComputedStyle(document.documentElement);
  return [0, 1, 2, 3, 4, 5].map((c) => style.getPropertyValue(`--c${c}`).trim() || "#999");
}

/** A wall-clock time (s since the epoch): in full, or short (date and minutes / time of day only). */
function fmtWall(seconds, style = "full") {
  if (seconds === null || seconds === undefined) return "–";
  const d = new Date(Number(seconds) * 1000);
  if (Number.isNaN(d.getTime())) return "–";
  if (style === "short") return d.toLocaleString(undefined, { dateStyle: "short", timeStyle: "short" });
  if (style === "time") return d.toLocaleTimeString();
  return d.toLocaleString();
}

function showRunsView(open) {
  runs.open = open;
  $("live-view").hidden = open;
  $("runs-view").hidden = !open;
  const button = $("btn-runs");
  button.setAttribute("aria-pressed", String(open));
  button.textContent = open ? "Live" : "Runs";
  button.title = open ? "back to the live simulation" : "recorded runs: summary, audit trail, events, exports and a 2D playback";
  if (open) loadRuns();
  else stopPlayback();
}

async function loadRuns() {
  let data;
  try {
    data = await api("GET", "/api/runs");
  } catch (err) {
    showError(err.message);
    return;
  }
  runs.list = asList(data, "runs").slice().sort((a, b) => b.id - a.id);
  const body = $("runs-body");
  body.replaceChildren(...runs.list.map((r) => {
    const tr = document.createElement("tr");
    tr.dataset.runId = String(r.id);
    tr.setAttribute("data-testid", "run-row");
    for (const [text, cls] of [[String(r.id), "num"], [r.name, "name"], [r.status, `status-${r.status}`],
                               [fmtWall(r.started, "short"), ""], [fmtTime(r.last_t), "num"]]) {
      const td = document.createElement("td");
      td.textContent = text;
      if (cls) td.className = cls;
      tr.appendChild(td);
    }
    tr.classList.toggle("open", runs.current !== null && runs.current.id === r.id);
    tr.addEventListener("click", () => openRun(r.id));
    return tr;
  }));
  $("runs-count").textContent = `${runs.list.length} run${runs.list.length === 1 ? "" : "s"}`;
  $("runs-note").textContent = runs.list.length ? ""
    : "No recorded runs (the service records unless started with --no-record).";
}

async function openRun(id) {
  stopPlayback();
  const token = ++runs.token;                  // a later click wins over a slow earlier one
  let summary, scenario;
  try {
    [summary, scenario] = await Promise.all([api("GET", `/api/runs/${id}`), api("GET", `/api/runs/${id}/scenario`)]);
  } catch (err) {
    showError(err.message);
    return;
  }
  if (token !== runs.token) return;
  runs.current = summary;
  for (const tr of $("runs-body").children) tr.classList.toggle("open", tr.dataset.runId === String(id));
  $("run-detail").hidden = false;
  $("run-title").textContent = `Run ${summary.id} · ${summary.name}`;
  const status = $("run-status");
  status.textContent = summary.status;
  status.className = `state ${summary.status === "live" ? "running" : "paused"}`;
  renderRunSummary(summary);
  renderDownloads(summary.id);
  startPlayback(summary, scenario || {});
  runs.events = [];
  runs.eventsSince = 0;
  $("run-events").replaceChildren();
  await Promise.all([loadRunCommands(summary.id, token), loadRunEvents(summary.id, token)]);
}

function renderRunSummary(s) {
  const counts = Object.entries(s.event_counts || {}).sort((a, b) => b[1] - a[1])
    .map(([type, n]) => `${type.replace(/_/g, " ")} ${n}`).join(", ");
  const rows = [
    ["run", `${s.id} (${s.source})`], ["scenario", s.name], ["status", s.status],
    ["started", fmtWall(s.started)], ["finished", fmtWall(s.finished)],
    ["sim time", `${fmtTime(s.first_sample_t)} – ${fmtTime(s.last_sample_t)} (last record ${fmtTime(s.last_t)})`],
    ["samples", String(s.samples)], ["events", `${s.events}${counts ? ` (${counts})` : ""}`],
    ["commands", String(s.commands)], ["checkpoints", String(s.checkpoints)],
  ];
  $("run-summary").replaceChildren(...rows.flatMap(([k, v]) => {
    const dt = document.createElement("dt");
    dt.textContent = k;
    const dd = document.createElement("dd");
    dd.textContent = v;
    dd.dataset.field = k;
    return [dt, dd];
  }));
}

function renderDownloads(id) {
  const box = $("run-downloads");
  const parts = [];
  for (const what of ["trajectories", "events", "commands"]) {
    const span = document.createElement("span");
    const label = document.createElement("span");
    label.className = "k";
    label.textContent = `${what}: `;
    span.appendChild(label);
    for (const format of ["csv", "parquet"]) {
      const a = document.createElement("a");
      a.href = `/api/runs/${id}/export?what=${what}&format=${format}`;
      a.setAttribute("download", `run-${id}-${what}.${format}`);
      a.dataset.what = what;
      a.dataset.format = format;
      a.textContent = format.toUpperCase();
      span.append(a, document.createTextNode(" "));
    }
    parts.push(span);
  }
  box.replaceChildren(...parts);
}

function commandChange(c) {
  const p = c.params || {};
  if (c.name === "patch_aircraft") {
    const parts = [];
    if (p.priority !== undefined) parts.push(`class → ${p.priority}`);
    if (p.mode !== undefined) parts.push(`mode → ${p.mode}`);
    if (p.target) parts.push(`target → (${fmt(p.target.x)}, ${fmt(p.target.y)})`);
    if (p.speed !== undefined) parts.push(`speed → ${fmt(p.speed)}`);
    return `${p.callsign ?? "?"}: ${parts.join(", ") || "no change"}`;
  }
  const keys = Object.keys(p);
  return keys.length ? keys.map((k) => `${k}=${typeof p[k] === "object" ? JSON.stringify(p[k]) : p[k]}`).join(" ") : "";
}

async function loadRunCommands(id, token) {
  const body = $("run-commands-body");
  body.replaceChildren();
  let since = 0;
  let shown = 0;
  for (;;) {
    let page;
    try {
      page = await api("GET", `/api/runs/${id}/commands?since=${since}&limit=${RUN_PAGE}`);
    } catch (err) {
      showError(err.message);
      return;
    }
    if (token !== runs.token) return;
    const commands = asList(page, "commands");
    for (const c of commands) {
      const tr = document.createElement("tr");
      tr.dataset.name = c.name;
      tr.setAttribute("data-testid", "run-command");
      if (c.params && c.params.callsign) tr.dataset.callsign = c.params.callsign;
      if (!c.ok) tr.classList.add("refused");
      if (c.name === "patch_aircraft" && c.params && c.params.priority !== undefined) tr.classList.add("priority");
      const who = c.client ? `${c.source} (${c.client})` : c.source;
      const result = c.ok ? "ok" : `refused: ${c.message ?? ""}`;
      for (const [text, cls] of [[fmtTime(c.t), "num"], [fmtWall(c.wall_time, "time"), "wall"], [who, "who"],
                                 [c.name.replace(/_/g, " "), "name"], [commandChange(c), "change"], [result, "result"]]) {
        const td = document.createElement("td");
        td.textContent = text;
        if (cls) td.className = cls;
        if (cls === "wall") td.title = fmtWall(c.wall_time);
        tr.appendChild(td);
      }
      body.appendChild(tr);
    }
    shown += commands.length;
    since = Number(page.next_since ?? since);
    if (commands.length < RUN_PAGE || shown >= MAX_COMMANDS) break;
  }
  $("run-commands-count").textContent = shown ? `${shown} command${shown === 1 ? "" : "s"}` : "no commands";
}

async function loadRunEvents(id, token = runs.token) {
  let page;
  try {
    page = await api("GET", `/api/runs/${id}/events?since=${runs.eventsSince}&limit=${RUN_PAGE}`);
  } catch (err) {
    showError(err.message);
    return;
  }
  if (token !== runs.token) return;
  const events = asList(page, "events");
  runs.eventsSince = Number(page.next_since ?? runs.eventsSince);
  runs.events.push(...events);
  runs.events.sort((a, b) => (a.t ?? -Infinity) - (b.t ?? -Infinity) || a.seq - b.seq);
  const list = $("run-events");
  for (const e of events) list.appendChild(eventItem(e));
  const total = runs.current ? runs.current.events : runs.events.length;
  $("run-events-count").textContent = `${runs.events.length} of ${total}`;
  $("run-events-more").hidden = events.length < RUN_PAGE;
  if (runs.playback) drawPlayback(runs.playback);
}

function eventItem(e) {
  const li = document.createElement("li");
  const type = String(e.type ?? "event");
  li.className = type === "loss_of_separation" ? "los" : type;
  li.dataset.type = type;
  li.dataset.seq = String(e.seq ?? "");
  const t = document.createElement("span");
  t.className = "t";
  t.textContent = fmtTime(e.t);
  const ty = document.createElement("span");
  ty.className = "type";
  ty.textContent = type.replace(/_/g, " ");
  const tx = document.createElement("span");
  tx.className = "text";
  tx.textContent = eventText(e);
  li.append(t, ty, tx);
  return li;
}

// ---- 2D playback: frames (one per sample time) fetched in windows, drawn interpolated
function framesOf(data) {
  const frames = [];
  const n = data.t.length;
  let i = 0;
  while (i < n) {
    const t = data.t[i];
    let j = i;
    while (j < n && data.t[j] === t) j += 1;
    const index = new Map();
    const callsign = data.callsign.slice(i, j);
    callsign.forEach((c, k) => index.set(c, k));
    frames.push({
      t, n: j - i, callsign, index, x: Float64Array.from(data.x.slice(i, j)), y: Float64Array.from(data.y.slice(i, j)),
      heading: Float64Array.from(data.heading_rad.slice(i, j), (v) => (v === null ? 0 : v)),
      priority: Int32Array.from(data.priority.slice(i, j)), mode: data.mode.slice(i, j), status: data.status.slice(i, j),
    });
    i = j;
  }
  return frames;
}

function startPlayback(summary, scenario) {
  const radius = new Map();
  for (const a of scenario.aircraft || []) radius.set(String(a.callsign), Number(a.radius));
  const known = [...radius.values()].filter(Number.isFinite).sort((a, b) => a - b);
  const start = Number(summary.first_sample_t);
  const end = Number(summary.last_sample_t);
  const pb = {
    runId: summary.id, start, end, hasSamples: summary.samples > 0 && Number.isFinite(start),
    sectorRadius: Number(scenario.sector_radius) || 1, radius,
    defaultRadius: known.length ? known[Math.floor(known.length / 2)] : 0.01 * (Number(scenario.sector_radius) || 1),
    lengthUnit: scenario.units === "atc" ? "nm" : "units",
    frames: [], loadedTo: -Infinity, nextFrom: start, fetching: false, generation: 0,
    playing: false, speed: Number($("run-speed").value) || 1, anchorT: start, anchorWall: performance.now(),
    raf: 0, colors: classColors(), dragging: false,
  };
  runs.playback = pb;
  const seek = $("run-seek");
  seek.min = String(pb.hasSamples ? start : 0);
  seek.max = String(pb.hasSamples ? end : 0);
  seek.step = end - start > 1000 ? "1" : "0.1";
  seek.value = String(pb.hasSamples ? start : 0);
  seek.disabled = !pb.hasSamples;
  $("run-play").disabled = !pb.hasSamples;
  renderPlayButton(pb);
  if (pb.hasSamples) ensureFrames(pb, start);
  drawPlayback(pb);
}

function stopPlayback() {
  const pb = runs.playback;
  if (!pb) return;
  pb.playing = false;
  pb.generation += 1;
  cancelAnimationFrame(pb.raf);
  runs.playback = null;
}

function playhead(pb) {
  if (!pb.playing) return pb.anchorT;
  const now = performance.now();
  if (!pb.frames.length) {                           // a window is on its way (after a seek): hold
    pb.anchorWall = now;
    return pb.anchorT;
  }
  let t = pb.anchorT + ((now - pb.anchorWall) / 1000) * pb.speed;
  const last = pb.frames.length ? pb.frames[pb.frames.length - 1].t : pb.start;
  if (t > last && pb.loadedTo < pb.end - SAME_T) {   // the next window is not here yet: wait for it
    t = last;
    pb.anchorT = t;
    pb.anchorWall = now;
  }
  if (t >= pb.end) {
    t = pb.end;
    pb.playing = false;
    pb.anchorT = t;
    renderPlayButton(pb);
  }
  return t;
}

function setPlayhead(pb, t) {
  pb.anchorT = Math.min(Math.max(t, pb.start), pb.end);
  pb.anchorWall = performance.now();
}

function renderPlayButton(pb) {
  $("run-play").innerHTML = pb.playing ? "&#10073;&#10073; Pause" : "&#9654; Play";
}

async function fetchWindow(pb, from) {
  pb.fetching = true;
  const generation = pb.generation;
  const to = Math.min(pb.end, from + RUN_WINDOW_S);
  let data;
  try {
    data = await api("GET", `/api/runs/${pb.runId}/trajectories?from=${from}&to=${to}&limit=${RUN_ROWS_PER_FETCH}`);
  } catch (err) {
    showError(err.message);
    if (generation === pb.generation) pb.playing = false;
    renderPlayButton(pb);
    return;
  } finally {
    if (generation === pb.generation) pb.fetching = false;
  }
  if (generation !== pb.generation || runs.playback !== pb) return;
  const last = pb.frames.length ? pb.frames[pb.frames.length - 1].t : -Infinity;
  pb.frames.push(...framesOf(data).filter((f) => f.t > last + SAME_T));
  const truncated = data.truncated && data.next_from !== null && data.next_from !== undefined;
  pb.nextFrom = truncated ? Number(data.next_from) : to;
  pb.loadedTo = truncated ? Number(data.next_from) - SAME_T : to;
  if (!pb.frames.length && to < pb.end - SAME_T) {   // a stretch without samples: read on past it
    fetchWindow(pb, to);
    return;
  }
  if (!pb.playing) drawPlayback(pb);
  ensureFrames(pb, playhead(pb));
}

/** Frames around t: a new window after a seek outside the loaded ones, the next one ahead. */
function ensureFrames(pb, t) {
  const frames = pb.frames;
  if (!frames.length && pb.fetching) return;       // the window for t is on its way
  const first = frames.length ? frames[0].t : Infinity;
  const outside = !frames.length || (t < first - SAME_T && first > pb.start + SAME_T) || t > pb.loadedTo + SAME_T;
  if (outside) {
    pb.generation += 1;
    pb.frames = [];
    pb.fetching = false;
    pb.loadedTo = -Infinity;
    fetchWindow(pb, Math.max(pb.start, t - 1.5));
    return;
  }
  let keep = 0;                                   // drop frames well behind the playhead
  while (keep + 1 < frames.length && frames[keep + 1].t < t - RUN_KEEP_BEHIND_S) keep += 1;
  if (keep) pb.frames = frames.slice(keep);
  if (!pb.fetching && pb.loadedTo < pb.end - SAME_T && t + RUN_PREFETCH_S * Math.max(1, pb.speed / 4) > pb.loadedTo) {
    fetchWindow(pb, pb.nextFrom);
  }
}

/** (frame at or before t, the next frame or null, fraction between them). */
function framesAround(pb, t) {
  const frames = pb.frames;
  let lo = 0;
  let hi = frames.length - 1;
  if (hi < 0) return [null, null, 0];
  if (t <= frames[0].t) return [frames[0], null, 0];
  while (lo < hi) {                                // the last frame with frame.t <= t
    const mid = (lo + hi + 1) >> 1;
    if (frames[mid].t <= t + SAME_T) lo = mid; else hi = mid - 1;
  }
  const a = frames[lo];
  const b = lo + 1 < frames.length ? frames[lo + 1] : null;
  if (!b || t <= a.t + SAME_T) return [a, null, 0];
  return [a, b, (t - a.t) / (b.t - a.t)];
}

function drawPlayback(pb) {
  const canvas = $("run-canvas");
  const ratio = window.devicePixelRatio || 1;
  const cssSize = Math.max(120, Math.round(canvas.clientWidth || 520));
  const size = Math.round(cssSize * ratio);
  if (canvas.width !== size || canvas.height !== size) {
    canvas.width = size;
    canvas.height = size;
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.fillStyle = "#0d1218";
  ctx.fillRect(0, 0, size, size);
  const t = pb.hasSamples ? playhead(pb) : 0;
  const R = pb.sectorRadius;
  const scale = (size / 2 - 8 * ratio) / R;
  const cx = size / 2;
  const cy = size / 2;
  ctx.lineWidth = 1 * ratio;
  ctx.strokeStyle = "#223243";
  ctx.beginPath();
  ctx.arc(cx, cy, (R / 2) * scale, 0, 2 * Math.PI);
  ctx.moveTo(cx - R * scale, cy);
  ctx.lineTo(cx + R * scale, cy);
  ctx.moveTo(cx, cy - R * scale);
  ctx.lineTo(cx, cy + R * scale);
  ctx.stroke();
  ctx.strokeStyle = "rgb(120, 170, 200)";
  ctx.lineWidth = 1.5 * ratio;
  ctx.beginPath();
  ctx.arc(cx, cy, R * scale, 0, 2 * Math.PI);
  ctx.stroke();

  const [a, b, frac] = framesAround(pb, t);
  let drawn = 0;
  if (a) {
    const paths = new Map();                       // one path per colour (class, holding): few fills
    const pathOf = (cls, holding) => {
      const key = cls * 2 + (holding ? 1 : 0);
      let path = paths.get(key);
      if (!path) {
        path = new Path2D();
        paths.set(key, path);
      }
      return path;
    };
    for (let i = 0; i < a.n; i += 1) {
      let x = a.x[i];
      let y = a.y[i];
      let h = a.heading[i];
      if (b) {
        const k = b.index.get(a.callsign[i]);
        if (k !== undefined) {
          x += frac * (b.x[k] - x);
          y += frac * (b.y[k] - y);
          let turn = b.heading[k] - h;
          turn = ((turn + Math.PI) % (2 * Math.PI) + 2 * Math.PI) % (2 * Math.PI) - Math.PI;   // shortest
          h += frac * turn;
        }
      }
      const px = cx + x * scale;
      const py = cy - y * scale;
      const path = pathOf(Math.min(Math.max(a.priority[i], 0), 5), a.status[i] === "holding");
      const mode = a.mode[i];
      const radius = (pb.radius.get(a.callsign[i]) ?? pb.defaultRadius) * scale;
      if (mode === "obstacle" || mode === "moving_obstacle") {
        const r = Math.max(radius, 3 * ratio);
        path.moveTo(px + r, py);
        path.arc(px, py, r, 0, 2 * Math.PI);
      } else {                                     // a delta-wing arrow along the heading
        const symbol = Math.min(Math.max(1.25 * radius, 6 * ratio), 16 * ratio);   // as the 3D viewer's size
        const dx = symbol * Math.cos(h);
        const dy = -symbol * Math.sin(h);          // canvas y grows downwards
        path.moveTo(px + dx, py + dy);
        path.lineTo(px - 0.7 * dx + 0.6 * dy, py - 0.7 * dy - 0.6 * dx);
        path.lineTo(px - 0.35 * dx, py - 0.35 * dy);
        path.lineTo(px - 0.7 * dx - 0.6 * dy, py - 0.7 * dy + 0.6 * dx);
        path.closePath();
      }
      drawn += 1;
    }
    for (const [key, path] of paths) {
      ctx.globalAlpha = key % 2 ? 0.55 : 1;        // arrived / holding: dimmer, as in the 3D viewer
      ctx.fillStyle = pb.colors[key >> 1];
      ctx.fill(path);
    }
    ctx.globalAlpha = 1;
  }
  ctx.fillStyle = "#7f93a6";
  ctx.font = `${11 * ratio}px ui-monospace, monospace`;
  ctx.fillText(pb.hasSamples ? `t ${fmtTime(t)}  ·  ${drawn} aircraft` : "no trajectory samples in this run",
               8 * ratio, 16 * ratio);
  ctx.fillText(`R ${fmt(R)} ${pb.lengthUnit}`, 8 * ratio, size - 8 * ratio);
  canvas.dataset.t = pb.hasSamples ? t.toFixed(3) : "";
  canvas.dataset.aircraft = String(drawn);
  canvas.dataset.frames = String(pb.frames.length);

  $("run-time").textContent = pb.hasSamples ? `${fmtTime(t)} / ${fmtTime(pb.end)}` : "–";
  const seek = $("run-seek");
  if (!pb.dragging && document.activeElement !== seek) seek.value = String(t);
  renderNearEvents(t);
  if (pb.hasSamples) ensureFrames(pb, t);
}

function renderNearEvents(t) {
  const shown = [];
  for (let i = runs.events.length - 1; i >= 0 && shown.length < 3; i -= 1) {
    if ((runs.events[i].t ?? -Infinity) <= t + SAME_T) shown.push(runs.events[i]);
  }
  const list = $("run-near");
  const key = shown.map((e) => e.seq).join(",");
  if (list.dataset.key === key) return;
  list.dataset.key = key;
  list.replaceChildren(...shown.map(eventItem));
}

function animate(pb) {
  if (runs.playback !== pb) return;
  drawPlayback(pb);
  if (pb.playing) pb.raf = requestAnimationFrame(() => animate(pb));
}

function wireRuns() {
  $("btn-runs").addEventListener("click", () => showRunsView(!runs.open));
  $("runs-refresh").addEventListener("click", () => {
    loadRuns();
    if (runs.current) openRun(runs.current.id);
  });
  $("run-events-more").addEventListener("click", () => runs.current && loadRunEvents(runs.current.id));
  $("run-play").addEventListener("click", () => {
    const pb = runs.playback;
    if (!pb || !pb.hasSamples) return;
    const t = playhead(pb);
    pb.playing = !pb.playing;
    setPlayhead(pb, pb.playing && t >= pb.end ? pb.start : t);
    renderPlayButton(pb);
    cancelAnimationFrame(pb.raf);
    animate(pb);
  });
  $("run-speed").addEventListener("change", (ev) => {
    const pb = runs.playback;
    if (!pb) return;
    setPlayhead(pb, playhead(pb));
    pb.speed = Number(ev.target.value) || 1;
  });
  const seek = $("run-seek");
  seek.addEventListener("pointerdown", () => { if (runs.playback) runs.playback.dragging = true; });
  seek.addEventListener("pointerup", () => { if (runs.playback) runs.playback.dragging = false; });
  seek.addEventListener("input", () => {
    const pb = runs.playback;
    if (!pb) return;
    setPlayhead(pb, Number(seek.value));
    drawPlayback(pb);
  });
  window.addEventListener("resize", () => runs.playback && drawPlayback(runs.playback));
}

// ------------------------------------------------------------------ wiring
function loop(fn, ms) {
  const tick = async () => {
    try { await fn(); } finally { setTimeout(tick, ms); }
  };
  tick();
}

function wire() {
  $("error-close").addEventListener("click", hideError);
  $("token-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    useToken($("token-input").value);
  });
  $("access-state").addEventListener("click", askForToken);
  renderAccess();
  wireRuns();
  $("btn-start").addEventListener("click", () => act(() => api("POST", "/api/simulation/start")).then(afterCommand));
  $("btn-pause").addEventListener("click", () => act(() => api("POST", "/api/simulation/pause")).then(afterCommand));
  $("btn-reset").addEventListener("click", () => act(() => api("POST", "/api/simulation/reset")).then(afterCommand));
  $("btn-step").addEventListener("click", () => {
    const count = Number($("step-count").value);
    act(() => api("POST", "/api/simulation/step", { count: Number.isFinite(count) ? count : $("step-count").value }))
      .then(afterCommand);
  });
  $("btn-load").addEventListener("click", () => {
    const name = $("scenario-select").value;
    act(() => api("POST", "/api/simulation/load", { scenario: name })).then(() => {
      state.rows.forEach((tr) => tr.remove());
      state.rows.clear();
      afterCommand();
    });
  });
  $("speed-select").addEventListener("change", (ev) => {
    const v = ev.target.value;
    act(() => api("PATCH", "/api/simulation", { speed: v === "max" ? "max" : Number(v) })).then(afterCommand);
  });
  $("filter").addEventListener("input", (ev) => {
    state.filter = ev.target.value.trim();
    renderTable();
  });
  for (const th of document.querySelectorAll("th[data-sort]")) {
    th.addEventListener("click", () => {
      const key = th.dataset.sort;
      state.sortDir = state.sortKey === key ? -state.sortDir : 1;
      state.sortKey = key;
      for (const other of document.querySelectorAll("th[data-sort]")) other.classList.remove("sorted", "asc", "desc");
      th.classList.add("sorted", state.sortDir > 0 ? "asc" : "desc");
      renderTable();
    });
  }
}

async function main() {
  wire();
  await loadScenarios();
  loop(refreshSimulation, SIM_MS);
  loop(refreshAircraft, AIRCRAFT_MS);
  loop(refreshEvents, EVENTS_MS);
  setupViewer();
}

window.nfatc = { state, runs, describeError };   // for debugging in the browser console
document.addEventListener("DOMContentLoaded", main);
