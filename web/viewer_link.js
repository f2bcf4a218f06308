/*
 * NF-ATC console <-> 3D viewer link (the console's side; the server's is server/viewer_api.py).
 *
 * Owns window.nfatcViewerLink, the only thing the console (app.js) calls:
 *
 *   nfatcViewerLink.select(callsign)   select and centre that aircraft (null: clear) in the viewer
 *                                      embedded in THIS console tab; resolves true / false, never
 *                                      throws; a selection asked before that viewer is connected is
 *                                      applied once it is.
 *   nfatcViewerLink.onSelect(callback) callback(callsign or null) whenever the selection changes in
 *                                      that viewer (a click on an aircraft, its panel, a scenario load
 *                                      that removed it); not for the console's own select() calls.
 *                                      Returns a function that removes the callback.
 *   nfatcViewerLink.frameUrl(url)      the viewer URL to embed (adds this tab's link); optional: the
 *                                      link also adopts an iframe#viewer-frame it finds.
 *   nfatcViewerLink.linkId, .state()   this tab's link id; {connected, selected, seq}.
 *
 * Both calls are harmless no-ops when there is no viewer (no iframe, no viewer running, the
 * endpoints missing).  How the link works: this tab draws a random link id and embeds the viewer
 * with ?websocket=ws://<viewer host:port>/nfatc-link/<link id>, so the viewer's connection for this
 * tab is opened on that path and the viewer files that view under the id (several console tabs and
 * plain viewer tabs never mix).  select() POSTs /api/viewer/links/<id>/select (a mutation: JSON, with
 * X-NFATC-Token when the console has a token, like app.js's api()); the viewer's selection is read
 * with a long poll of GET /api/viewer/links/<id>?after=<seq>.
 */
(function () {
  "use strict";

  const LINK_PATH = "/nfatc-link/";
  const FRAME_ID = "viewer-frame";
  const TOKEN_KEY = "nfatc-token";          // where app.js keeps a typed operator token (sessionStorage)
  const POLL_WAIT_S = 20;                   // server-side wait of one long poll
  const RETRY_MS = 3000;                    // after an error
  const ABSENT_MS = 30000;                  // the endpoints are not there (an older server)

  function randomId() {
    const bytes = new Uint8Array(18);
    (window.crypto || window.msCrypto).getRandomValues(bytes);
    return btoa(String.fromCharCode(...bytes)).replace(/\+/g, "-").replace(/\//g, "_").replace(/=+$/, "");
  }

  const linkId = randomId();                  // 24 characters of A-Z a-z 0-9 - _
  const listeners = new Set();
  const state = { connected: false, selected: null, seq: 0 };
  let pending;                                // a selection asked before the viewer was connected
  let polling = false;

  function token() {
    try {
      const typed = sessionStorage.getItem(TOKEN_KEY);
      if (typed) return typed;
    } catch (_) { /* storage unavailable */ }
    const meta = document.querySelector('meta[name="nfatc-token"]');
    return meta ? meta.getAttribute("content") || "" : "";
  }

  function linkPath(suffix) {
    return `/api/viewer/links/${encodeURIComponent(linkId)}${suffix || ""}`;
  }

  function frameUrl(url) {
    try {
      const target = new URL(url, window.location.href);
      const ws = `${target.protocol === "https:" ? "wss:" : "ws:"}//${target.host}${LINK_PATH}${linkId}`;
      target.searchParams.set("websocket", ws);
      return target.toString();
    } catch (_) {
      return url;
    }
  }

  function linked(frame) {
    return (frame.getAttribute("src") || "").includes(encodeURIComponent(LINK_PATH + linkId))
      || (frame.getAttribute("src") || "").includes(LINK_PATH + linkId);
  }

  function adopt(frame) {
    if (!frame || frame.tagName !== "IFRAME") return;
    const src = frame.getAttribute("src");
    if (!src || src === "about:blank") return;
    if (!linked(frame)) frame.setAttribute("src", frameUrl(src));
    startPolling();
  }

  function notify(callsign) {
    for (const callback of [...listeners]) {
      try {
        callback(callsign);
      } catch (err) {
        if (window.console) console.warn("nfatcViewerLink: an onSelect callback failed", err);
      }
    }
  }

  async function select(callsign) {
    const value = callsign === undefined || callsign === "" ? null : callsign;
    if (!document.getElementById(FRAME_ID)) return false;        // no viewer here: nothing to do
    if (!state.connected) {
      pending = value;                                          // applied once the viewer is linked
      return false;
    }
    try {
      const headers = { "Content-Type": "application/json" };
      const key = token();
      if (key) headers["X-NFATC-Token"] = key;
      const response = await fetch(linkPath("/select"), {
        method: "POST", headers, body: JSON.stringify({ callsign: value, centre: true }),
      });
      if (response.status === 404) {
        const body = await response.json().catch(() => null);
        const field = body && body.detail && body.detail[0] && body.detail[0].field;
        if (field === "link") pending = value;                  // the viewer tab is (re)connecting
        return false;
      }
      // the selection itself comes back through the poll (which tells a console pick from a viewer one)
      return response.ok;
    } catch (_) {
      return false;
    }
  }

  function onSelect(callback) {
    if (typeof callback !== "function") return () => {};
    listeners.add(callback);
    return () => listeners.delete(callback);
  }

  function sleep(ms) {
    return new Promise((resolve) => setTimeout(resolve, ms));
  }

  async function poll() {
    while (document.getElementById(FRAME_ID)) {
      let data;
      try {
        const query = state.connected ? `?after=${state.seq}&wait=${POLL_WAIT_S}` : `?after=${state.seq}&wait=2`;
        const response = await fetch(linkPath(query), { headers: { Accept: "application/json" } });
        if (response.status === 404 || response.status === 405) {
          await sleep(ABSENT_MS);
          continue;
        }
        if (!response.ok) throw new Error(`HTTP ${response.status}`);
        data = await response.json();
      } catch (_) {
        await sleep(RETRY_MS);
        continue;
      }
      const wasConnected = state.connected;
      const changed = data.seq !== state.seq || data.selected !== state.selected;
      state.connected = Boolean(data.connected);
      state.seq = data.seq;
      state.selected = data.selected;
      if (state.connected && !wasConnected && pending !== undefined) {
        const wanted = pending;
        pending = undefined;
        select(wanted);
      } else if (changed && data.origin !== "console") {
        notify(data.selected === undefined ? null : data.selected);
      }
      if (!state.connected) await sleep(500);
    }
    polling = false;
  }

  function startPolling() {
    if (polling) return;
    polling = true;
    poll();
  }

  // adopt the console's viewer iframe when it appears (app.js creates it after GET /api/viewer)
  function scan() {
    adopt(document.getElementById(FRAME_ID));
  }
  const observer = new MutationObserver(scan);
  function watch() {
    observer.observe(document.documentElement, { childList: true, subtree: true, attributes: true,
                                                 attributeFilter: ["src"] });
    scan();
  }
  if (document.documentElement) watch();
  else document.addEventListener("DOMContentLoaded", watch);

  window.nfatcViewerLink = Object.freeze({
    select,
    onSelect,
    frameUrl,
    linkId,
    state: () => ({ connected: state.connected, selected: state.selected, seq: state.seq }),
  });
})();
