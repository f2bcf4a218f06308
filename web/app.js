/* NF-ATC operator console (static, no build step).
 *
 * One picture at a time: the live view (status bar, traffic table, counts) is drawn from one
 * snapshot frame of the websocket /api/stream?detail=true&events=true&format=auto (time, rows,
 * counts, LoS, arrivals and "complete" of the same instant), so its numbers always agree.  Snapshot
 * frames are JSON text in small sectors and binary messages in big ones (layout in
 * server/stream_codec.py); decodeBinaryFrame turns a binary one into the object a JSON one parses
 * to, so the rest of the console never sees the difference.  The same socket
 * pushes every event as it is logged, so the events feed keeps up at any speed.  When the socket is
 * not open (a read-only console whose server requires the token for it, or the server is away) the
 * console polls /api/simulation + /api/aircraft together and /api/events?since= instead.
 * GET /api/simulation is polled (1 Hz) in any case for the run settings (speed, scenario, errors).
 *
 * Formats, everywhere in the console: times in seconds ("106.0 s", "3539 s"; the To-bound column
 * says [s] in its header), speeds and lengths in the scenario's units (named in the headers), counts
 * of aircraft = rows in the sector (active or holding, obstacles included), "flying" = of them
 * those flying to a fix.
 *
 * Events feed: starts at the present (the newest events of the run loaded now, "Load older" pages
 * back to the run's start); cleared when a scenario is loaded or reset (a marker row says so);
 * type filters (LoS, class changes and emergencies, arrivals, errors, limits, other); limit_binding
 * events are hidden by default and, when shown, aggregated to one row per aircraft.
 *
 * Commands carry X-NFATC-Source: console (logged as "by console") and, when the console has one,
 * the operator token (X-NFATC-Token).  Every API error is shown in #error-banner as what failed,
 * the server's field and message and the status code; never swallowed, never raw HTTP text.
 * Keys: Space start/pause, S step, + / - speed, Esc deselect.
 *
 * Access: every command is JSON (content-type: application/json, which a cross-site form cannot
 * send) and carries the operator token in X-NFATC-Token when the console has one.  The token comes
 * from the page (<meta name="nfatc-token">, rendered by a server bound to loopback only) or from the
 * operator, who types it into the "Operator token" box; it is kept in sessionStorage (this tab only).
 * Reads never need it.  A 401 says so in the banner and opens the token box.
 *
 * The 3D viewer (viser, its own port from GET /api/viewer) is embedded as an iframe; a row click
 * selects the aircraft there too (window.nfatcViewerLink, web/viewer_link.js, when present) and a
 * pick in the viewer selects its row here.
 *
 * Recorded runs ("Runs" button): the list of GET /api/runs; opening one shows its summary, its
 * audit trail (/commands: who changed what, when), its events, export links (CSV / Parquet) and a
 * 2D playback on a <canvas>, fed from /trajectories in windows of sim time (a window is fetched
 * ahead of the playhead, frames well behind it are dropped) and interpolated between the 1 Hz
 * samples.  The live view keeps going underneath.
 */
"use strict";

const SIM_MS = 1000;             // GET /api/simulation (settings; the numbers come with the frames)
const POLL_MS = 700;             // the polling fallback, while the stream is not open
const STREAM_HZ = 5;
const STREAM_RETRY_MS = 2000;
const MAX_ROWS = 500;            // rows drawn at once (filter to narrow bigger worlds)
const MAX_EVENTS_SHOWN = 300;    // rows of the events list
const MAX_EVENTS_KEPT = 50000;   // events of the current run kept in memory (the filters look through them)
const EVENT_PAGE = 500;          // "Load older" page
const EVENT_SEQ_MAX = 2 ** 53 - 1;
const MAX_STEP_COUNT = 10000;
const CLASS_CHOICES = [0, 1, 2, 3, 4, 5];
const SPEED_CHOICES = ["0.1", "0.25", "0.5", "1", "2", "5", "10", "50", "max"];
const TOKEN_KEY = "nfatc-token";              // sessionStorage key of the token the operator typed
const SOURCE_HEADER = "X-NFATC-Source";
const RUN_MARKERS = new Set(["scenario_loaded", "reset", "resumed"]);
const EVENT_GROUPS = [          // [key, label, types (null: everything not in another group), shown by default]
  ["los", "LoS", ["loss_of_separation"], true],
  ["class", "class / emergency", ["priority_change"], true],
  ["arrivals", "arrivals", ["arrival", "exit", "left_sector"], true],
  ["errors", "errors", ["error", "boundary_violation", "past_bound", "stall"], true],
  ["limits", "limits", ["limit_binding"], false],
  ["other", "other", null, true],
];
const GROUP_OF_TYPE = new Map(EVENT_GROUPS.flatMap(([key, , types]) => (types || []).map((t) => [t, key])));

const $ = (id) => document.getElementById(id);

const state = {
  aircraft: [],
  frame: null,               // the picture on screen: {time, running, rows..., counts, metrics, complete}
  sortKey: "callsign",
  sortDir: 1,
  filter: "",
  rows: new Map(),           // callsign -> <tr>
  pending: new Set(),        // callsigns with a PATCH in flight
  selected: null,
  speedUnit: "",
  lengthUnit: "",
  errorTimer: null,
  serverSpeed: null,
  serverScenario: null,
  sim: null,                 // the last GET /api/simulation
  link: "connecting",        // connecting | stream | polling | offline
  socket: null,
  streamFormat: "auto",      // format= of the stream: "json" once a binary frame could not be read
  renderQueued: false,
};

const feed = {
  events: [],                // the current run's events held here, oldest first
  limits: new Map(),         // callsign -> {count, last}: limit_binding aggregated per aircraft
  since: null,               // polling: the next ?since=
  runStart: null,            // seq of the run's marker (scenario_loaded / reset / resumed)
  older: false,              // there are events of this run before feed.events[0]
  shown: new Set(EVENT_GROUPS.filter((g) => g[3]).map((g) => g[0])),
  counts: new Map(),         // group -> events of this run held
  skipped: 0,
  renderQueued: false,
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
  if (access.typedToken) {
    hideError();
    if (state.link !== "stream") openStream();      // the stream may need the token
  }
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

const STATUS_WORDS = {
  400: "bad request", 401: "operator token needed", 403: "not allowed", 404: "not found", 405: "method not allowed",
  409: "conflict", 413: "too large", 415: "not JSON", 422: "invalid value", 500: "server error",
  502: "bad gateway", 503: "busy", 504: "gateway timeout",
};

/** The server's "field: message" list of an error body ({detail: [{field, message}]} and relatives);
 *  null when the body says nothing readable (an HTML error page, empty): raw text is never shown. */
function describeError(body) {
  if (body == null || body === "" || typeof body === "string") return null;
  const one = (item) => {
    if (item == null) return "";
    if (typeof item === "string") return item;
    const field = item.field ?? fieldOf(item.loc);
    const msg = item.message ?? item.msg ?? item.detail ?? item.error ?? "";
    return field ? `${field}: ${msg}` : String(msg || "");
  };
  const list = body.problems ?? body.errors;
  if (Array.isArray(list) && list.length) return list.map(one).join("; ");
  if (Array.isArray(body.detail)) return body.detail.map(one).join("; ");
  if (body.detail && typeof body.detail === "object") {
    const inner = body.detail.problems ?? body.detail.errors;
    if (Array.isArray(inner) && inner.length) return inner.map(one).join("; ");
    return one(body.detail) || null;
  }
  if (typeof body.detail === "string") return body.field ? `${body.field}: ${body.detail}` : body.detail;
  if (body.field || body.message || body.error) return one(body) || null;
  return null;
}

/** What a request does, in words, for the error banner when the caller gives no label. */
function requestLabel(method, path) {
  const what = path.replace(/^\/api\//, "").replace(/\?.*$/, "").replace(/\//g, " ");
  const verb = { GET: "Reading", POST: "Sending", PATCH: "Changing", DELETE: "Removing" }[method] || method;
  return `${verb} ${what}`;
}

/** One API call; an error becomes an ApiError whose message is "<label> refused (<status> <words>):
 *  <field>: <message>" with the server's own field and message. */
async function api(method, path, body, label) {
  const init = { method, headers: {} };
  const command = method !== "GET" && method !== "HEAD";
  if (command || body !== undefined) init.headers["Content-Type"] = "application/json";
  if (command) init.headers[SOURCE_HEADER] = "console";
  if (command && access.token) init.headers["X-NFATC-Token"] = access.token;
  if (body !== undefined) init.body = JSON.stringify(body);
  const what = label || requestLabel(method, path);
  let response;
  try {
    response = await fetch(path, init);
  } catch (err) {
    noteLink(false);
    throw new ApiError(0, `${what} failed: the server does not answer (stopped, or the network is down)`, null);
  }
  noteLink(true);
  const text = await response.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (_) { data = null; /* not JSON: never shown raw */ }
  if (response.ok) return data;
  const words = STATUS_WORDS[response.status] || (response.status >= 500 ? "server error" : "refused");
  const said = describeError(data) || `the server gave no reason${response.statusText ? ` (${response.statusText})` : ""}`;
  const verb = response.status >= 500 && response.status !== 503 ? "failed" : "refused";
  let message = `${what} ${verb} (${response.status} ${words}): ${said}`;
  if (response.status === 401) {
    tokenRefused();
    message += ". Enter the operator token (top right) to change the simulation; reading works without it.";
  }
  throw new ApiError(response.status, message, data);
}

function showError(message, kind = "error") {
  $("error-text").textContent = message;
  $("error-banner").classList.toggle("info", kind === "info");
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
    return await fn();
  } catch (err) {
    showError(err instanceof ApiError ? err.message : String(err && err.message ? err.message : err));
    return undefined;
  }
}

/** The server answered (true) or did not (false): the status pill says "offline" while it does not. */
function noteLink(up) {
  if (!up) {
    if (state.link !== "offline") {
      state.link = "offline";
      renderStatus();
    }
  } else if (state.link === "offline") {
    state.link = state.socket && state.socket.readyState === WebSocket.OPEN ? "stream" : "polling";
    renderStatus();
  }
}

// ------------------------------------------------------------------ formatting (one format each, everywhere)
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

/** Seconds as a number: one decimal under 100 s, whole seconds above ("42.5", "3539"). */
function fmtSeconds(seconds) {
  if (seconds === null || seconds === undefined || seconds === "") return "–";
  const v = Number(seconds);
  if (!Number.isFinite(v)) return "–";
  return Math.abs(v) < 100 ? v.toFixed(1) : v.toFixed(0);
}

/** A time with its unit: "42.5 s", "3539 s" (sim time, time left, event times, run times). */
function fmtTime(seconds) {
  const text = fmtSeconds(seconds);
  return text === "–" ? text : `${text} s`;
}

function withUnit(text, unit) {
  return text === "–" || !unit ? text : `${text} ${unit}`;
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
    patchAircraft(a.callsign, { priority: raw !== "" && Number.isFinite(n) ? n : raw }, `Set class of ${a.callsign}`);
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
  button.addEventListener("click", () => patchAircraft(a.callsign, { priority: 0, mode: "emergency" },
                                                        `Emergency for ${a.callsign}`));
  tdBtn.appendChild(button);
  tr.appendChild(tdBtn);
  tr.addEventListener("click", (ev) => {
    if (ev.target.closest("select, button")) return;
    selectAircraft(a.callsign, { fromViewer: false });
  });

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
    tr._cells.mode.textContent = mode.replace(/_/g, " ");
    tr._cells.mode.title = mode;
    tr._cells.mode.className = `mode mode-${mode}`;
  }
  const button = tr.querySelector("button.emergency");
  const cannot = mode === "emergency" || mode === "obstacle" || mode === "moving_obstacle";
  if (button.disabled !== cannot) button.disabled = cannot;
  setText(tr, "status", String(a.status ?? ""));
  setText(tr, "speed", fmtSpeed(a.speed));
  setText(tr, "phi", fmt(a.phi, 3));
  const left = a.time_left;
  setText(tr, "left", fmtSeconds(left));
  tr._cells.left.classList.toggle("late", left !== null && left !== undefined && Number(left) < 0);
  tr.classList.toggle("los", Boolean(a.in_los));
  tr.classList.toggle("unable", Boolean(a.unable));
  tr.title = a.unable ? `${a.callsign}: unable (no conflict-free manoeuvre found at the last step; traffic with right of way now avoids it too)` : "";
  tr.classList.toggle("holding", a.status === "holding");
  tr.classList.toggle("selected", state.selected === a.callsign);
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
  $("row-count").textContent = shown.length === total ? `${total} in sector` : `${shown.length} of ${total} in sector`;
  $("table-note").textContent = shown.length > MAX_ROWS
    ? `showing the first ${MAX_ROWS} of ${shown.length}: type in the filter to narrow` : "";
  renderCommandBar();
}

async function patchAircraft(callsign, body, label) {
  state.pending.add(callsign);
  renderTable();
  try {
    await api("PATCH", `/api/aircraft/${encodeURIComponent(callsign)}`, body, label || `Change of ${callsign}`);
  } catch (err) {
    showError(err.message);
  } finally {
    state.pending.delete(callsign);
  }
  if (state.link !== "stream") await pollOnce();
  else renderTable();
}

// ------------------------------------------------------------------ the picture: one frame, all numbers
/** Rows of a stream snapshot frame (detail=true) as the table's aircraft objects. */
function rowsOfFrame(f) {
  const rows = new Array(f.callsign.length);
  for (let i = 0; i < rows.length; i += 1) {
    rows[i] = { callsign: f.callsign[i], priority: f.priority[i], mode: f.mode[i], status: f.status[i],
                speed: f.speed[i], phi: f.phi ? f.phi[i] : null, time_left: f.time_left ? f.time_left[i] : null,
                in_los: f.in_los[i], unable: f.unable ? f.unable[i] : false };
  }
  return rows;
}

function flyingCount(rows) {
  let n = 0;
  for (const a of rows) if (a.status === "active" && (a.mode === "normal" || a.mode === "emergency")) n += 1;
  return n;
}

/** Show one picture: the table, the status bar's time, counts and metrics, all of one instant. */
function showFrame(frame) {
  state.frame = frame;
  state.aircraft = frame.rows;
  if (!state.renderQueued) {
    state.renderQueued = true;
    requestAnimationFrame(() => {
      state.renderQueued = false;
      renderTable();
      renderStatus();
    });
  }
}

function renderStatus() {
  const f = state.frame;
  const sim = state.sim || {};
  const metrics = (f && f.metrics) || sim.metrics || {};
  $("m-time").textContent = f ? fmtTime(f.time) : "–";
  $("m-time").title = f ? `step ${f.step}` : "";
  const st = $("m-state");
  let pill = "–";
  let title = "";
  if (state.link === "offline") {
    pill = "offline";
    title = "the server does not answer: what is shown is the last picture received";
  } else if (f) {
    if (sim.error) pill = "error";
    else if (f.complete) pill = "complete";
    else pill = f.running ? "running" : "paused";
    if (pill === "complete") {
      title = `every aircraft has arrived, exited or left the sector; the clock ${f.running ? "still runs (Pause stops it)" : "is paused"}`;
    } else if (pill === "error") title = String(sim.error);
    else if (pill === "running" && sim.lagging) title = "running behind the requested speed";
  }
  st.textContent = pill;
  st.className = `state ${pill}`;
  st.title = title;
  if (f) {
    $("m-count").textContent = String(f.rows.length);
    $("m-flying").textContent = String(flyingCount(f.rows));
  }
  const los = metrics.los_controlled;
  $("m-los").textContent = los === undefined ? "–" : String(los);
  $("m-los").className = Number(los) > 0 ? "bad" : "";
  $("m-clearance").textContent = metrics.min_clearance == null ? "–" : withUnit(fmt(metrics.min_clearance, 3), state.lengthUnit);
  $("m-arrivals").textContent = metrics.arrivals === undefined ? "–" : String(metrics.arrivals);
}

// ---- binary snapshot frames (format=auto above 2000 aircraft; layout in server/stream_codec.py)
const FRAME_MAGIC = "NFAT";
const FRAME_FORMAT_VERSION = 1;
const FRAME_PREFIX_BYTES = 12;   // magic, format version (uint16), flags (uint16), header length (uint32)
const LITTLE_ENDIAN_HOST = new Uint8Array(new Uint16Array([1]).buffer)[0] === 1;
const FRAME_DTYPES = {           // numpy dtype of a column -> [typed array, bytes per element, DataView getter]
  "<f4": [Float32Array, 4, "getFloat32"], "<i2": [Int16Array, 2, "getInt16"],
  "|u1": [Uint8Array, 1, "getUint8"], "<u4": [Uint32Array, 4, "getUint32"],
};
const UTF8 = new TextDecoder("utf-8");

function frameError(message, unsupported = false) {
  const error = new Error(`binary frame: ${message}`);
  error.unsupported = unsupported;       // a format this console cannot read (ask for JSON instead)
  return error;
}

/** One column of a binary frame as a typed array: a view in place on a little-endian host. */
function frameColumn(buffer, base, column) {
  const type = FRAME_DTYPES[column.dtype];
  if (!type) throw frameError(`column ${column.name} has dtype ${column.dtype}`, true);
  const [Typed, size, getter] = type;
  const start = base + column.offset;
  if (start % size || start + column.length * size > buffer.byteLength) {
    throw frameError(`column ${column.name} is misaligned or runs past the end`);
  }
  if (LITTLE_ENDIAN_HOST || size === 1) return new Typed(buffer, start, column.length);
  const view = new DataView(buffer, start, column.length * size);
  const out = new Typed(column.length);
  for (let i = 0; i < out.length; i += 1) out[i] = view[getter](i * size, true);
  return out;
}

/** Numbers rounded as the JSON frame rounds them; NaN -> null where the JSON frame says null. */
function roundedList(values, digits) {
  const scale = 10 ** digits;
  const out = new Array(values.length);
  for (let i = 0; i < values.length; i += 1) {
    const v = values[i];
    out[i] = Number.isFinite(v) ? Math.round(v * scale) / scale : null;
  }
  return out;
}

function namesOfCodes(codes, table) {
  const out = new Array(codes.length);
  for (let i = 0; i < codes.length; i += 1) out[i] = table[codes[i]];
  return out;
}

/** A binary snapshot message (ArrayBuffer) as the object its JSON frame parses to.  `names` is this
 * connection's callsign list, {id, list}: replaced when the message carries one, used when it only
 * names it (callsigns_id).  Throws (frameError) when the message cannot be read. */
function decodeBinaryFrame(buffer, names) {
  if (buffer.byteLength < FRAME_PREFIX_BYTES) throw frameError("shorter than its prefix");
  const view = new DataView(buffer);
  const magic = String.fromCharCode(view.getUint8(0), view.getUint8(1), view.getUint8(2), view.getUint8(3));
  if (magic !== FRAME_MAGIC) throw frameError(`magic ${JSON.stringify(magic)}`, true);
  const formatVersion = view.getUint16(4, true);
  if (formatVersion !== FRAME_FORMAT_VERSION) throw frameError(`format ${formatVersion}`, true);
  const headerBytes = view.getUint32(8, true);
  const base = FRAME_PREFIX_BYTES + headerBytes;
  if (base > buffer.byteLength) throw frameError("header runs past the end");
  const header = JSON.parse(UTF8.decode(new Uint8Array(buffer, FRAME_PREFIX_BYTES, headerBytes)));
  const n = header.n;
  const col = {};
  for (const column of header.columns) col[column.name] = frameColumn(buffer, base, column);
  for (const name of ["x", "y", "heading", "speed", "priority", "mode", "status", "in_los"]) {
    if (!col[name] || col[name].length !== n) throw frameError(`no ${n}-element ${name} column`);
  }
  let callsign;
  if (header.callsigns_included) {
    const offsets = col.callsign_offsets;
    const blob = col.callsign_blob;
    if (!offsets || !blob || offsets.length !== n + 1 || offsets[n] !== blob.length) {
      throw frameError("callsign offsets do not match the blob");
    }
    const text = UTF8.decode(blob);
    callsign = new Array(n);
    if (text.length === blob.length) {             // ASCII: byte offsets are character offsets
      for (let i = 0; i < n; i += 1) callsign[i] = text.slice(offsets[i], offsets[i + 1]);
    } else {
      for (let i = 0; i < n; i += 1) callsign[i] = UTF8.decode(blob.subarray(offsets[i], offsets[i + 1]));
    }
    names.id = header.callsigns_id;
    names.list = callsign;
  } else if (names.id === header.callsigns_id && names.list.length === n) {
    callsign = names.list;
  } else {
    throw frameError(`callsign list ${header.callsigns_id} is not this connection's`);
  }
  const frame = {
    type: header.type, version: header.version, step: header.step, time: header.time,
    running: header.running, scenario: header.scenario, callsign,
    x: roundedList(col.x, 4), y: roundedList(col.y, 4),
    heading: roundedList(col.heading, 1), speed: roundedList(col.speed, 1),
    priority: Array.from(col.priority), mode: namesOfCodes(col.mode, header.codes.mode),
    status: namesOfCodes(col.status, header.codes.status), in_los: Array.from(col.in_los, Boolean),
    unable: col.unable ? Array.from(col.unable, Boolean) : new Array(n).fill(false),
  };
  if (col.phi) frame.phi = roundedList(col.phi, 4);
  if (col.time_left) frame.time_left = roundedList(col.time_left, 1);
  for (const key of ["counts", "complete", "dt", "metrics"]) if (key in header) frame[key] = header[key];
  return frame;
}

// ---- the stream
function streamUrl() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const token = access.token ? `&token=${encodeURIComponent(access.token)}` : "";
  // no since=: a (re)connected stream starts with the present run's newest events (its backlog)
  return `${scheme}://${location.host}/api/stream?hz=${STREAM_HZ}&detail=true&events=true` +
    `&format=${state.streamFormat}${token}`;
}

function openStream() {
  if (state.socket && state.socket.readyState <= WebSocket.OPEN) {
    if (state.socket.readyState === WebSocket.OPEN) return;
    state.socket.onclose = null;
    state.socket.close();
  }
  let socket;
  try {
    socket = new WebSocket(streamUrl());
  } catch (_) {
    setTimeout(openStream, STREAM_RETRY_MS);
    return;
  }
  state.socket = socket;
  socket.binaryType = "arraybuffer";
  const names = { id: null, list: [] };      // the callsign list of this connection's binary frames
  let opened = false;
  socket.onopen = () => {
    opened = true;
    state.link = "stream";
    renderStatus();
  };
  socket.onmessage = (message) => {
    let frame;
    if (typeof message.data === "string") {
      try { frame = JSON.parse(message.data); } catch (_) { return; }
    } else {
      try {
        frame = decodeBinaryFrame(message.data, names);
      } catch (error) {
        // out of step: a new connection starts with the callsigns; a format this console cannot read: JSON
        console.warn(`stream: ${error.message}; reconnecting`);
        if (error.unsupported) state.streamFormat = "json";
        socket.close();
        return;
      }
    }
    if (frame.type === "snapshot") {
      showFrame({ time: frame.time, step: frame.step, running: frame.running, rows: rowsOfFrame(frame),
                  counts: frame.counts, metrics: frame.metrics, complete: frame.complete });
    } else if (frame.type === "events") {
      takeEvents(frame);
    }
  };
  socket.onclose = () => {
    if (state.socket !== socket) return;
    state.socket = null;
    if (state.link !== "offline") state.link = "polling";
    renderStatus();
    // a read-only console whose server wants the token for the stream polls instead, until a token is given
    const refused = !opened && access.required && !access.token;
    if (!refused) setTimeout(openStream, STREAM_RETRY_MS);
  };
}

// ---- the polling fallback (while the stream is not open)
async function pollOnce() {
  let sim;
  let aircraft;
  try {
    [aircraft, sim] = await Promise.all([api("GET", "/api/aircraft"), api("GET", "/api/simulation")]);
  } catch (err) {
    if (err.status !== 0) showError(err.message);
    return;
  }
  takeSimulation(sim);
  showFrame({ time: sim.time, step: sim.step, running: sim.running, rows: asList(aircraft, "aircraft"),
              counts: sim.counts, metrics: sim.metrics, complete: Boolean(sim.complete) });
  await pollEvents();
}

async function pollEvents() {
  try {
    if (feed.since === null) {                 // a new console starts at the present
      const [marker, recent] = await Promise.all([
        api("GET", `/api/events?before=${EVENT_SEQ_MAX}&limit=1&type=${[...RUN_MARKERS].join(",")}`),
        api("GET", `/api/events?before=${EVENT_SEQ_MAX}&limit=200`)]);
      const first = marker.events.length ? marker.events[0].seq : 0;
      const events = recent.events.filter((e) => e.seq >= first);
      takeEvents({ events, backlog: true, run_start: first || null, older: events.length > 0 && events[0].seq > first,
                   next_since: recent.events.length ? recent.events[recent.events.length - 1].seq : 0 });
      return;
    }
    for (let page = 0; page < 20; page += 1) {  // catch up: up to 20 pages a tick
      const data = await api("GET", `/api/events?since=${feed.since}&limit=1000`);
      takeEvents(data);
      if (data.events.length < 1000) break;
    }
  } catch (err) {
    if (err.status !== 0) showError(err.message);
  }
}

// ------------------------------------------------------------------ simulation settings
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

function takeSimulation(sim) {
  if (!sim) return;
  state.sim = sim;
  state.lengthUnit = sim.length_unit || state.lengthUnit;
  state.speedUnit = sim.speed_unit || state.speedUnit;
  $("unit-speed").textContent = `[${state.speedUnit || "–"}]`;
  $("cmd-speed-unit").textContent = state.speedUnit;
  $("cmd-length-unit").textContent = state.lengthUnit;
  for (const el of document.querySelectorAll(".u-length")) el.textContent = `[${state.lengthUnit}]`;
  for (const el of document.querySelectorAll(".u-speed")) el.textContent = `[${state.speedUnit}]`;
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
  if (sim.error && sim.error !== state.shownSimError) showError(`The simulation paused after a failing step: ${sim.error}`);
  state.shownSimError = sim.error;
  renderStatus();
}

async function refreshSimulation() {
  try {
    takeSimulation(await api("GET", "/api/simulation"));
  } catch (err) {
    if (err.status !== 0) showError(err.message);
  }
}

async function loadScenarios(select) {
  try {
    const data = await api("GET", "/api/scenarios");
    const entries = asList(data, "scenarios").map((s) => (typeof s === "string" ? { name: s } : s));
    const menu = $("scenario-select");
    const current = select || menu.value || state.serverScenario;
    menu.replaceChildren(...entries.map((s) => {
      const opt = document.createElement("option");
      opt.value = s.name;
      opt.textContent = s.name;
      if (s.description) opt.title = s.description;
      return opt;
    }));
    if (current && entries.some((s) => s.name === current)) menu.value = current;
  } catch (err) {
    showError(err.message);
  }
}

function afterCommand() {
  refreshSimulation();
  if (state.link !== "stream") pollOnce();
}

/** The step box: a whole number 1..10000, else nothing is sent and the banner says why. */
function stepCount() {
  const box = $("step-count");
  const raw = box.value.trim();
  const n = Number(raw);
  const ok = raw !== "" && Number.isInteger(n) && n >= 1 && n <= MAX_STEP_COUNT;
  box.classList.toggle("invalid", !ok);
  if (!ok) {
    showError(`Step not sent: steps per Step must be a whole number 1..${MAX_STEP_COUNT} (the box says "${raw}")`);
    return null;
  }
  return n;
}

function step() {
  const count = stepCount();
  if (count === null) return;
  act(() => api("POST", "/api/simulation/step", { count }, `Step ${count}`)).then(afterCommand);
}

function playPause() {
  const f = state.frame;
  const running = f ? f.running : Boolean(state.sim && state.sim.running);
  const path = running ? "/api/simulation/pause" : "/api/simulation/start";
  act(() => api("POST", path, undefined, running ? "Pause" : "Start")).then(afterCommand);
}

function setSpeed(value) {
  act(() => api("PATCH", "/api/simulation", { speed: value === "max" ? "max" : Number(value) }, `Speed ${value}`))
    .then(afterCommand);
}

function nudgeSpeed(direction) {
  const current = $("speed-select").value;
  const index = SPEED_CHOICES.indexOf(current);
  const next = SPEED_CHOICES[Math.min(Math.max((index < 0 ? 3 : index) + direction, 0), SPEED_CHOICES.length - 1)];
  if (next !== current) {
    $("speed-select").value = next;
    setSpeed(next);
  }
}

async function uploadScenario(file) {
  let body;
  try {
    body = JSON.parse(await file.text());
  } catch (err) {
    showError(`Upload of ${file.name} not sent: the file is not JSON (${err.message}); `
      + "a scenario as GET /api/scenarios/{name} returns it");
    return;
  }
  const info = await act(() => api("POST", "/api/scenarios", body, `Upload of ${file.name}`));
  if (info && info.name) {
    await loadScenarios(info.name);
    showError(`Uploaded scenario ${info.name}: it is in the list; press Load to run it`, "info");
  }
}

// ------------------------------------------------------------------ selected aircraft: speed, target, remove
function selectAircraft(callsign, { fromViewer = false, scroll = false } = {}) {
  state.selected = callsign;
  for (const [cs, tr] of state.rows) tr.classList.toggle("selected", cs === callsign);
  const tr = callsign ? state.rows.get(callsign) : null;
  if (tr && scroll) tr.scrollIntoView({ block: "nearest" });
  if (!fromViewer && callsign) window.nfatcViewerLink?.select(callsign);
  $("cmd-remove").classList.remove("confirm");
  $("cmd-remove").textContent = "Remove";
  const a = state.aircraft.find((x) => x.callsign === callsign);
  if (a) {                                   // prefill with the aircraft's present values
    $("cmd-speed").value = a.speed === null || a.speed === undefined ? "" : fmtSpeed(a.speed);
    $("cmd-tx").value = "";
    $("cmd-ty").value = "";
    api("GET", `/api/aircraft/${encodeURIComponent(callsign)}`).then((detail) => {
      if (state.selected !== callsign || !detail) return;
      if (detail.desired_speed !== null && detail.desired_speed !== undefined) $("cmd-speed").value = fmtSpeed(detail.desired_speed);
      if (detail.target) {
        $("cmd-tx").value = fmt(detail.target.x, 4);
        $("cmd-ty").value = fmt(detail.target.y, 4);
      }
    }).catch(() => {});
  }
  renderCommandBar();
}

function renderCommandBar() {
  const bar = $("command-bar");
  const cs = state.selected;
  const present = cs !== null && state.rows.has(cs);
  bar.hidden = !present;
  if (present) $("cmd-callsign").textContent = cs;
}

function numberOf(id, name) {
  const raw = $(id).value.trim();
  const n = Number(raw);
  if (raw === "" || !Number.isFinite(n)) {
    showError(`Not sent: ${name} must be a number (the box says "${raw}")`);
    return null;
  }
  return n;
}

function wireCommandBar() {
  $("command-bar").addEventListener("submit", (ev) => ev.preventDefault());
  $("cmd-speed-set").addEventListener("click", () => {
    const cs = state.selected;
    const speed = numberOf("cmd-speed", "speed");
    if (cs && speed !== null) patchAircraft(cs, { speed }, `Speed of ${cs}`);
  });
  $("cmd-target-set").addEventListener("click", () => {
    const cs = state.selected;
    const x = numberOf("cmd-tx", "target x");
    const y = x === null ? null : numberOf("cmd-ty", "target y");
    if (cs && x !== null && y !== null) patchAircraft(cs, { target: { x, y } }, `New target of ${cs}`);
  });
  const remove = $("cmd-remove");
  remove.addEventListener("click", () => {
    const cs = state.selected;
    if (!cs) return;
    if (!remove.classList.contains("confirm")) {
      remove.classList.add("confirm");
      remove.textContent = `Remove ${cs}?`;
      setTimeout(() => { remove.classList.remove("confirm"); remove.textContent = "Remove"; }, 4000);
      return;
    }
    remove.classList.remove("confirm");
    remove.textContent = "Remove";
    act(() => api("DELETE", `/api/aircraft/${encodeURIComponent(cs)}`, undefined, `Removal of ${cs}`)).then(afterCommand);
  });
  $("cmd-close").addEventListener("click", () => selectAircraft(null));
  // the spawn dialog
  const dialog = $("spawn-dialog");
  $("btn-spawn").addEventListener("click", () => {
    const form = $("spawn-form");
    if (!form.elements.callsign.value) form.elements.callsign.value = `OP${String(Date.now() % 1000).padStart(3, "0")}`;
    dialog.showModal();
  });
  $("spawn-form").addEventListener("submit", (ev) => {
    if (ev.submitter && ev.submitter.value === "cancel") return;
    ev.preventDefault();
    const form = ev.target.elements;
    const num = (name) => Number(form[name].value);
    const body = {
      callsign: form.callsign.value.trim(), x: num("x"), y: num("y"), heading: num("heading"), speed: num("speed"),
      radius: num("radius"), priority: num("priority"), target: { x: num("tx"), y: num("ty") },
      on_arrival: form.on_arrival.value,
    };
    act(() => api("POST", "/api/aircraft", body, `New aircraft ${body.callsign}`)).then((made) => {
      if (!made) return;
      dialog.close();
      form.callsign.value = "";
      afterCommand();
    });
  });
}

// ------------------------------------------------------------------ events feed
function groupOf(type) {
  return GROUP_OF_TYPE.get(type) || "other";
}

function eventText(e) {
  const who = e.pair ? e.pair.join(" ↔ ") : (e.callsign ?? "");
  const extra = [];
  switch (e.type) {
    case "priority_change":
      extra.push(`class ${e.from_priority}→${e.to_priority}`);
      if (e.to_mode && e.to_mode !== e.from_mode) extra.push(e.to_mode);
      break;
    case "loss_of_separation":
      if (e.distance !== undefined) extra.push(`d ${withUnit(fmt(e.distance), state.lengthUnit)} < ${withUnit(fmt(e.separation), state.lengthUnit)}`);
      if (e.controlled === false) extra.push("uncontrolled");
      break;
    case "arrival":
      if (e.arrival_time !== undefined) extra.push(`after ${fmtTime(e.arrival_time)}`);
      if (e.ratio !== undefined) extra.push(`${fmt(100 * e.ratio, 3)}% of its bound`);
      break;
    case "limit_binding":
      if (e.count > 1) extra.push(`${e.count} times this run`);
      if (e.speed_demand !== undefined) extra.push(`speed demand ${e.speed_demand === "inf" ? "unbounded" : `${fmt(e.speed_demand)} × u_d`}`);
      break;
    case "aircraft_change":
      if (e.target) extra.push(`target (${fmt(e.target.x)}, ${fmt(e.target.y)}) ${state.lengthUnit}`.trim());
      if (e.desired_speed !== undefined) extra.push("new desired speed");
      break;
    default:
      for (const k of ["message", "reason", "mode", "scenario"]) if (e[k] !== undefined) extra.push(String(e[k]));
  }
  if (e.source && e.source !== "engine") extra.push(`by ${e.source}`);
  return [who, extra.join(" · ")].filter(Boolean).join("  ");
}

function clearFeed() {
  feed.events = [];
  feed.limits = new Map();
  feed.counts = new Map();
  feed.skipped = 0;
  feed.older = false;
}

function holdEvent(e) {
  if (e.type === "limit_binding") {
    const entry = feed.limits.get(e.callsign) || { count: 0, last: null };
    entry.count += 1;
    entry.last = e;
    feed.limits.set(e.callsign, entry);
  }
  const group = RUN_MARKERS.has(e.type) ? "marker" : groupOf(e.type);
  feed.counts.set(group, (feed.counts.get(group) || 0) + 1);
}

/** Events in, from the stream or a poll: oldest first; a run marker clears the feed. */
function takeEvents(frame) {
  const events = frame.events || [];
  if (frame.backlog) {
    clearFeed();
    feed.runStart = frame.run_start ?? null;
    feed.older = Boolean(frame.older);
  }
  if (frame.skipped) feed.skipped += frame.skipped;
  for (const e of events) {
    const last = feed.events.length ? feed.events[feed.events.length - 1].seq : -1;
    if (!frame.backlog && e.seq <= last) continue;       // already held (a poll and the stream overlapped)
    if (RUN_MARKERS.has(e.type)) {
      clearFeed();
      feed.runStart = e.seq;
    }
    feed.events.push(e);
    holdEvent(e);
  }
  if (feed.events.length > MAX_EVENTS_KEPT) {
    feed.events.splice(0, feed.events.length - MAX_EVENTS_KEPT);
    feed.older = true;
  }
  if (frame.next_since !== undefined && frame.next_since !== null) feed.since = Number(frame.next_since);
  queueFeedRender();
}

async function loadOlderEvents() {
  if (!feed.events.length) return;
  const oldest = feed.events[0].seq;
  let data;
  try {
    data = await api("GET", `/api/events?before=${oldest}&limit=${EVENT_PAGE}`, undefined, "Loading older events");
  } catch (err) {
    showError(err.message);
    return;
  }
  let older = data.events;
  const markerAt = older.map((e) => RUN_MARKERS.has(e.type)).lastIndexOf(true);
  if (markerAt >= 0) older = older.slice(markerAt);     // this run starts at its marker
  feed.older = markerAt < 0 && data.events.length >= EVENT_PAGE;
  if (feed.runStart !== null) older = older.filter((e) => e.seq >= feed.runStart);
  for (const e of older) holdEvent(e);
  feed.events = older.concat(feed.events);
  // the aggregated limits keep the newest of each aircraft: recount from what is held
  feed.limits = new Map();
  for (const e of feed.events) {
    if (e.type !== "limit_binding") continue;
    const entry = feed.limits.get(e.callsign) || { count: 0, last: null };
    entry.count += 1;
    entry.last = e;
    feed.limits.set(e.callsign, entry);
  }
  queueFeedRender();
}

function queueFeedRender() {
  if (feed.renderQueued) return;
  feed.renderQueued = true;
  requestAnimationFrame(() => {
    feed.renderQueued = false;
    renderFeed();
  });
}

function eventRow(e) {
  const li = document.createElement("li");
  const type = String(e.type ?? "event");
  const classes = [type === "loss_of_separation" ? "los" : type];
  if (RUN_MARKERS.has(type)) classes.push("marker");
  if (type === "priority_change" && Number(e.to_priority) === 0) classes.push("emergency");
  li.className = classes.join(" ");
  li.dataset.type = type;
  li.dataset.seq = String(e.seq ?? "");
  if (e.callsign) li.dataset.callsign = e.callsign;
  const t = document.createElement("span");
  t.className = "t";
  t.textContent = fmtTime(e.t);
  const ty = document.createElement("span");
  ty.className = "type";
  ty.textContent = RUN_MARKERS.has(type) ? `── ${type.replace(/_/g, " ")}` : type.replace(/_/g, " ");
  const tx = document.createElement("span");
  tx.className = "text";
  tx.textContent = eventText(e);
  li.append(t, ty, tx);
  return li;
}

/** The list, newest on top: the events of the groups shown (limit_binding: one row per aircraft). */
function renderFeed() {
  const list = $("events");
  const rows = [];
  const showLimits = feed.shown.has("limits");
  const limitRows = showLimits
    ? [...feed.limits.values()].map((entry) => ({ ...entry.last, count: entry.count })).sort((a, b) => b.seq - a.seq)
    : [];
  let li = 0;
  for (let i = feed.events.length - 1; i >= 0 && rows.length < MAX_EVENTS_SHOWN; i -= 1) {
    const e = feed.events[i];
    if (e.type === "limit_binding") continue;            // aggregated below
    while (li < limitRows.length && limitRows[li].seq > e.seq && rows.length < MAX_EVENTS_SHOWN) rows.push(limitRows[li++]);
    if (RUN_MARKERS.has(e.type) || feed.shown.has(groupOf(e.type))) rows.push(e);
  }
  while (li < limitRows.length && rows.length < MAX_EVENTS_SHOWN) rows.push(limitRows[li++]);
  const key = rows.map((e) => `${e.seq}:${e.count || 0}`).join(",");
  if (list.dataset.key !== key) {
    list.dataset.key = key;
    list.replaceChildren(...rows.map(eventRow));
  }
  if (feed.skipped) {
    const note = document.createElement("li");
    note.className = "skipped";
    note.textContent = `${feed.skipped} events skipped to keep up (the full log: Runs, or GET /api/events)`;
    list.prepend(note);
    list.dataset.key = "";
  }
  for (const [key] of EVENT_GROUPS) {
    const n = feed.counts.get(key) || 0;
    const label = document.querySelector(`#event-filters label[data-group="${key}"]`);
    if (label) {
      const count = key === "limits" ? `${n} (${feed.limits.size} aircraft)` : String(n);
      label.querySelector(".n").textContent = count;
      label.classList.toggle("on", feed.shown.has(key));
    }
  }
  const held = feed.events.length;
  $("events-count").textContent = held ? `${held} this run${feed.older ? " (more before)" : ""}` : "";
  $("events-older").hidden = !feed.older;
}

function wireEventFilters() {
  const box = $("event-filters");
  for (const [key, name, types] of EVENT_GROUPS) {
    const label = document.createElement("label");
    label.dataset.group = key;
    label.title = types ? types.join(", ").replace(/_/g, " ") : "spawn, removed, aircraft change, config change, boost end, …";
    const input = document.createElement("input");
    input.type = "checkbox";
    input.checked = feed.shown.has(key);
    input.setAttribute("data-testid", `event-filter-${key}`);
    input.addEventListener("change", () => {
      if (input.checked) feed.shown.add(key); else feed.shown.delete(key);
      renderFeed();
    });
    const n = document.createElement("span");
    n.className = "n";
    label.append(input, document.createTextNode(name), n);
    box.appendChild(label);
  }
  $("events-older").addEventListener("click", loadOlderEvents);
}

// ------------------------------------------------------------------ viewer
async function setupViewer() {
  const note = $("viewer-note");
  let info;
  try {
    info = await api("GET", "/api/viewer");
  } catch (err) {
    note.textContent = `3D viewer unavailable: ${err.message}`;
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
  // this tab's console <-> viewer link (web/viewer_link.js) rides on the embedded viewer's URL
  frame.src = window.nfatcViewerLink?.frameUrl ? window.nfatcViewerLink.frameUrl(url) : url;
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

/** Keys (not while typing in a box or a menu): Space start/pause, S step, + / - speed, Esc deselect. */
function onKey(ev) {
  if (ev.ctrlKey || ev.metaKey || ev.altKey || runs.open) return;
  const target = ev.target;
  if (target && (target.closest("input, select, textarea, dialog") || target.isContentEditable)) {
    if (ev.key === "Escape" && target.blur) target.blur();
    return;
  }
  if (ev.key === " " || ev.code === "Space") {
    if (target && target.closest("button")) return;     // Space on a focused button presses that button
    ev.preventDefault();
    playPause();
  } else if (ev.key === "s" || ev.key === "S") {
    ev.preventDefault();
    step();
  } else if (ev.key === "+" || ev.key === "=") {
    nudgeSpeed(1);
  } else if (ev.key === "-" || ev.key === "_") {
    nudgeSpeed(-1);
  } else if (ev.key === "Escape") {
    selectAircraft(null);
  }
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
  wireCommandBar();
  wireEventFilters();
  $("btn-start").addEventListener("click", () => act(() => api("POST", "/api/simulation/start", undefined, "Start")).then(afterCommand));
  $("btn-pause").addEventListener("click", () => act(() => api("POST", "/api/simulation/pause", undefined, "Pause")).then(afterCommand));
  $("btn-reset").addEventListener("click", () => act(() => api("POST", "/api/simulation/reset", undefined, "Reset")).then(afterCommand));
  $("btn-step").addEventListener("click", step);
  $("step-count").addEventListener("input", () => $("step-count").classList.remove("invalid"));
  $("btn-load").addEventListener("click", () => {
    const name = $("scenario-select").value;
    act(() => api("POST", "/api/simulation/load", { scenario: name }, `Load of ${name}`)).then((done) => {
      if (!done) return;
      state.rows.forEach((tr) => tr.remove());
      state.rows.clear();
      selectAircraft(null);
      afterCommand();
    });
  });
  $("btn-upload").addEventListener("click", () => $("upload-file").click());
  $("upload-file").addEventListener("change", (ev) => {
    const file = ev.target.files && ev.target.files[0];
    ev.target.value = "";
    if (file) uploadScenario(file);
  });
  $("speed-select").addEventListener("change", (ev) => setSpeed(ev.target.value));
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
  document.addEventListener("keydown", onKey);
  // a pick in the 3D viewer selects (and shows) the row here
  window.nfatcViewerLink?.onSelect((callsign) => selectAircraft(callsign || null, { fromViewer: true, scroll: true }));
}

async function main() {
  wire();
  renderFeed();
  await loadScenarios();
  loop(refreshSimulation, SIM_MS);
  loop(async () => { if (state.link === "polling" || state.link === "offline") await pollOnce(); }, POLL_MS);
  openStream();
  setupViewer();
}

window.nfatc = { state, feed, runs, describeError };   // for debugging in the browser console
document.addEventListener("DOMContentLoaded", main);
