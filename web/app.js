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

window.nfatc = { state, describeError };   // for debugging in the browser console
document.addEventListener("DOMContentLoaded", main);
