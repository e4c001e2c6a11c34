// The drivebench operator console: benches, runs, one run's live page. Vanilla JS, no build.
// Talks to the JSON API with the session's bearer token; follows a run with a fetch-based
// reader of GET /runs/{id}/stream (EventSource cannot send an Authorization header).

import { load as parseYaml } from "./vendor/js-yaml.min.mjs";
import * as P from "./plot.js";

const TOKEN_KEY = "drivebench-token";
const TERMINAL = new Set(["completed", "failed", "aborted"]);
const ENDED = new Set(["completed", "failed", "aborted", "interrupted"]);
const $ = (sel, root = document) => root.querySelector(sel);

// what the console did, for people debugging it (and for the browser test)
const trail = { requests: [], points: [] };
window.drivebench = trail;

// --- DOM and formatting --------------------------------------------------------------------

function h(tag, attrs = {}, ...kids) {
  const n = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v == null || v === false) continue;
    if (k.startsWith("on")) n.addEventListener(k.slice(2), v);
    else if (k === "class") n.className = v;
    else if (k === "style") n.style.cssText = v; // CSSOM: allowed by the page's CSP
    else n.setAttribute(k, v === true ? "" : v);
  }
  for (const c of kids.flat(Infinity)) {
    if (c != null && c !== false) n.append(c instanceof Node ? c : String(c));
  }
  return n;
}

// replace a node's children, skipping the null/false of conditional parts
function put(node, ...kids) {
  node.replaceChildren(...kids.flat(Infinity).filter((k) => k != null && k !== false)
    .map((k) => (k instanceof Node ? k : String(k))));
}

function svg(attrs = {}) {
  return P.el("svg", { class: "plot", ...attrs });
}

function num(v, digits = 1) {
  return v == null || !Number.isFinite(v) ? "–" : v.toFixed(digits);
}

function dur(s) {
  if (s == null || !Number.isFinite(s)) return "–";
  const t = Math.max(0, Math.round(s));
  const hh = Math.floor(t / 3600);
  const mm = Math.floor((t % 3600) / 60);
  const ss = t % 60;
  return `${hh}:${String(mm).padStart(2, "0")}:${String(ss).padStart(2, "0")}`;
}

function when(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  return d.toLocaleString([], { dateStyle: "short", timeStyle: "medium" });
}

// a progress field the console has no special display for (e.g. a thermal hold's prediction)
function show(v) {
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toPrecision(4);
  if (v && typeof v === "object") {
    return Object.entries(v).filter(([, x]) => x != null && typeof x !== "object")
      .map(([k, x]) => `${k.replace(/_/g, " ")} ${show(x)}`).join(", ");
  }
  return String(v);
}

function badge(state) {
  return h("span", { class: `badge s-${state}`, "data-state": state }, state);
}

function notice(text, kind = "") {
  const box = $("#notice");
  box.textContent = text;
  box.className = `notice ${kind}`;
  box.hidden = false;
  clearTimeout(notice.timer);
  notice.timer = setTimeout(() => { box.hidden = true; }, kind === "bad" ? 20000 : 8000);
}

// --- the API -------------------------------------------------------------------------------

class ApiError extends Error {
  constructor(status, detail, method, path) {
    super(`${method} ${path}: ${status} ${detailText(detail)}`);
    this.status = status;
    this.detail = detail;
  }
}

function detailText(detail) {
  if (Array.isArray(detail)) {
    return detail.map((d) => `${(d.loc || []).join(".")}: ${d.msg}`).join("; ");
  }
  return typeof detail === "string" ? detail : JSON.stringify(detail);
}

const token = () => sessionStorage.getItem(TOKEN_KEY) || "";

async function api(path, { method = "GET", body, raw = false, signal } = {}) {
  const headers = { Authorization: `Bearer ${token()}` };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const entry = { method, path, status: null, at: Date.now() };
  trail.requests.push(entry);
  if (trail.requests.length > 2000) trail.requests.splice(0, 1000);
  const r = await fetch(path, {
    method, headers, signal, cache: "no-store",
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  entry.status = r.status;
  if (!r.ok) {
    let detail = r.statusText;
    try { detail = (await r.json()).detail ?? detail; } catch { /* not JSON */ }
    if (r.status === 401) signIn(detailText(detail));
    throw new ApiError(r.status, detail, method, path);
  }
  if (raw) return r;
  return r.status === 204 ? null : r.json();
}

// Server-sent events over fetch: the same framing EventSource reads (event:, data:, blank line).
async function readStream(path, onMessage, signal) {
  const r = await fetch(path, {
    headers: { Authorization: `Bearer ${token()}`, Accept: "text/event-stream" },
    cache: "no-store",
    signal,
  });
  trail.requests.push({ method: "GET", path, status: r.status, at: Date.now() });
  if (!r.ok) {
    let detail = r.statusText;
    try { detail = (await r.json()).detail ?? detail; } catch { /* not JSON */ }
    if (r.status === 401) signIn(detailText(detail));
    throw new ApiError(r.status, detail, "GET", path);
  }
  const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
  let buf = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    buf += value.replace(/\r/g, "");
    let cut;
    while ((cut = buf.indexOf("\n\n")) >= 0) {
      const block = buf.slice(0, cut);
      buf = buf.slice(cut + 2);
      let type = "message";
      const data = [];
      for (const ln of block.split("\n")) {
        if (ln.startsWith("event:")) type = ln.slice(6).trim();
        else if (ln.startsWith("data:")) data.push(ln.slice(5).replace(/^ /, ""));
      }
      if (data.length) onMessage(type, JSON.parse(data.join("\n")));
    }
  }
}

// an export fetched with the token, handed to the browser as a file
async function download(path, filename) {
  try {
    const r = await api(path, { raw: true });
    const url = URL.createObjectURL(await r.blob());
    const a = h("a", { href: url, download: filename });
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 60000);
  } catch (e) {
    notice(`download failed: ${e.message}`, "bad");
  }
}

// repeat fn every ms, never overlapping; returns a stop function
function every(ms, fn) {
  let stopped = false;
  let timer = null;
  const tick = async () => {
    try { await fn(); } catch (e) { if (!(e instanceof ApiError && e.status === 401)) console.warn(e); }
    if (!stopped) timer = setTimeout(tick, ms);
  };
  tick();
  return () => { stopped = true; clearTimeout(timer); };
}

// --- who is signed in ----------------------------------------------------------------------

const me = { name: null, role: null };
const canAct = () => me.role === "operator";

function signIn(message = "") {
  const dlg = $("#login");
  $("#login-error").textContent = message && token() ? message : "";
  if (!dlg.open) dlg.showModal();
}

async function checkToken() {
  const who = await api("/whoami");
  me.name = who.name;
  me.role = who.role;
  $("#who").textContent = `${who.name} (${who.role}${who.role === "operator" ? "" : ", read only"})`;
  $("#logout").hidden = false;
}

function setupLogin() {
  $("#login-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    sessionStorage.setItem(TOKEN_KEY, $("#token").value.trim());
    try {
      await checkToken();
      $("#login").close();
      $("#token").value = "";
      route();
    } catch (e) {
      sessionStorage.removeItem(TOKEN_KEY);
      $("#login-error").textContent = e instanceof ApiError ? detailText(e.detail) : e.message;
    }
  });
  $("#login").addEventListener("cancel", (ev) => ev.preventDefault());
  $("#logout").addEventListener("click", () => {
    sessionStorage.removeItem(TOKEN_KEY);
    location.reload();
  });
}

// --- run control, shared by the runs list and the run page ---------------------------------

async function act(run, action) {
  const reason = `${action} from the console by ${me.name}`;
  try {
    const row = await api(`/runs/${run.id}/${action}`, { method: "POST", body: { reason } });
    const text = action === "abort" && ENDED.has(row.state)
      ? `run ${run.id} had already ended (${row.state}): nothing to abort`
      : `run ${run.id}: ${action} requested`;
    notice(text, "good");
    return row;
  } catch (e) {
    notice(e instanceof ApiError ? `${action} refused (${e.status}): ${detailText(e.detail)}` : e.message, "bad");
    return null;
  }
}

function runButtons(run, after = () => {}) {
  if (!canAct()) return h("span", { class: "muted small" }, "read only");
  const s = run.state;
  const b = (action, text, cls = "secondary") => h("button", {
    class: cls, "data-action": action,
    onclick: async (ev) => { ev.stopPropagation(); await act(run, action); after(); },
  }, text);
  return h("span", { class: "row" },
    s === "running" && b("pause", "Pause"),
    (s === "paused" || s === "interrupted") && b("resume", "Resume"),
    (s === "running" || s === "paused") && b("stop", "Stop after point"),
    !TERMINAL.has(s) && b("abort", "Abort", "danger"));
}

// bench time per wall second, from what the console has seen of a run: for a wall-clock ETA
const paceSeen = new Map();
function wallEta(run) {
  const p = run.progress;
  const now = Date.now() / 1000;
  const seen = paceSeen.get(run.id);
  if (!seen || p.bench_time_s < seen.bench) {
    paceSeen.set(run.id, { wall: now, bench: p.bench_time_s });
    return null;
  }
  const rate = (p.bench_time_s - seen.bench) / Math.max(1e-3, now - seen.wall);
  if (run.state !== "running" || p.eta_bench_s == null || !(rate > 0) || now - seen.wall < 2) return null;
  return p.eta_bench_s / rate;
}

function progressBar(p) {
  const pct = p.points_total ? (100 * p.points_done) / p.points_total : 0;
  return h("div", { class: "progress", title: `${p.points_done} / ${p.points_total}` },
    h("div", { style: `width:${pct.toFixed(1)}%` }));
}

// --- benches -------------------------------------------------------------------------------

const CHANNELS = [
  ["speed_rpm", "speed", "rpm", 0], ["torque_nm", "torque", "N m", 2],
  ["p_mech_w", "shaft power", "W", 0], ["p_elec_w", "DC power", "W", 0],
  ["winding_temp_c", "winding", "°C", 1], ["housing_temp_c", "housing", "°C", 1],
  ["speed_cmd_rpm", "speed command", "rpm", 0], ["drive_torque_cmd_nm", "torque command", "N m", 2],
  ["dc_voltage_v", "DC voltage", "V", 1], ["dc_current_a", "DC current", "A", 2],
];

function derived(sample) {
  const s = { ...(sample || {}) };
  if (s.p_mech_w == null && s.torque_nm != null && s.speed_rpm != null) {
    s.p_mech_w = (s.torque_nm * s.speed_rpm * Math.PI) / 30;
  }
  if (s.p_elec_w == null && s.dc_voltage_v != null && s.dc_current_a != null) {
    s.p_elec_w = s.dc_voltage_v * s.dc_current_a;
  }
  return s;
}

async function stopBench(bench) {
  const reason = `STOP pressed in the console by ${me.name}`;
  try {
    await api(`/benches/${encodeURIComponent(bench.id)}/stop`, { method: "POST", body: { reason } });
    notice(`bench ${bench.id}: safe stop requested`, "good");
  } catch (e) {
    if (!(e instanceof ApiError) || (e.status !== 404 && e.status !== 405)) {
      notice(`STOP of ${bench.id} failed: ${e.message}`, "bad");
      return;
    }
    // a service without the bench-level stop: the run on the bench is aborted (safe stop)
    const run = bench.current_run_id;
    const missing = `This service has no bench stop (POST /benches/${bench.id}/stop answered ${e.status}).`;
    if (run == null) {
      notice(`${missing} No run is executing on ${bench.id}, so there was nothing to abort.`, "bad");
      return;
    }
    try {
      await api(`/runs/${run}/abort`, { method: "POST", body: { reason } });
      notice(`${missing} Run ${run} on ${bench.id} was aborted instead: the bench is brought to a safe stop.`, "bad");
    } catch (e2) {
      notice(`${missing} Aborting run ${run} failed too: ${e2.message}`, "bad");
    }
  }
}

function benchCard(id) {
  const state = h("span");
  const stop = h("button", { class: "stop", "data-stop": id, hidden: !canAct() || null }, "STOP");
  const owner = h("div", { class: "muted small" });
  const values = h("div", { class: "values" });
  const run = h("div", { class: "small" });
  const alarms = h("div", { class: "small" });
  const ratings = h("div", { class: "small muted" });
  const speedPlot = svg();
  const torquePlot = svg();
  const root = h("section", { class: "card bench", "data-bench": id },
    h("div", { class: "row spread" }, h("h2", {}, id, " ", state), stop),
    owner, values,
    h("div", { class: "row" }, h("div", { style: "flex:1;min-width:240px" }, speedPlot),
      h("div", { style: "flex:1;min-width:240px" }, torquePlot)),
    run, alarms, ratings);
  const history = [];
  let current = null;
  let lastRun = null;
  let alarmRows = [];
  let afterEvent = 0;
  stop.addEventListener("click", () => stopBench(current));

  async function update(b) {
    current = b;
    put(state, badge(b.state), " ", h("span", { class: "muted small" }, b.kind));
    const o = b.owner;
    owner.textContent = o
      ? `owner ${o.host} pid ${o.pid} since ${when(o.since)} · heartbeat ${num(o.heartbeat_age_s, 1)} s ago${o.released ? " (released)" : ""}`
      : "no owner has registered this bench";
    const s = derived(b.last_sample);
    put(values, ...CHANNELS.filter(([k]) => k in s).map(([k, name, unit, d]) =>
      h("div", { class: "value", "data-channel": k }, h("b", {}, num(s[k], d)), h("span", {}, `${name} (${unit})`))),
      b.last_sample ? null : h("span", { class: "muted small" }, "no sample yet (the bench has not run since its owner started)"));
    const t = b.last_sample_t_s;
    if (t != null && (!history.length || t !== history[history.length - 1][0])) {
      if (history.length && t < history[history.length - 1][0]) history.length = 0;
      history.push([t, s.speed_rpm, s.torque_nm, s.speed_cmd_rpm, s.drive_torque_cmd_nm]);
      if (history.length > 240) history.shift();
    }
    drawTrend(speedPlot, history, 1, 3, "speed (rpm)", b.ratings?.max_speed_rpm);
    drawTrend(torquePlot, history, 2, 4, "torque (N m)", b.ratings?.max_torque_nm);
    const r = b.ratings;
    ratings.textContent = r
      ? `ratings: ${r.max_speed_rpm} rpm, ${r.max_torque_nm} N m, ${r.max_power_w} W, winding ${r.max_winding_temp_c} °C, housing ${r.max_housing_temp_c} °C`
      : "ratings unknown";
    const stopText = b.last_stop ? ` · last safe stop ${when(b.last_stop.at)}${b.last_stop.reason ? ` (${b.last_stop.reason})` : ""}` : "";
    const latest = (await api(`/runs?bench=${encodeURIComponent(b.id)}&limit=1`)).items[0] || null;
    if (latest?.id !== lastRun?.id) { alarmRows = []; afterEvent = 0; }
    lastRun = latest;
    put(run, latest
      ? h("span", {}, b.current_run_id ? "executing " : "last run ",
        h("a", { href: `#/runs/${latest.id}` }, `run ${latest.id} ${latest.sequence_name ?? ""}`), " ",
        badge(latest.state), ` ${latest.progress.points_done}/${latest.progress.points_total} points${stopText}`)
      : h("span", { class: "muted" }, `no runs yet${stopText}`));
    if (latest) {
      const kinds = "kind=limit_alarm&kind=limit_warning&kind=fault";
      const fresh = await api(`/runs/${latest.id}/events?${kinds}&after_id=${afterEvent}`);
      for (const e of fresh) { afterEvent = Math.max(afterEvent, e.id); alarmRows.push(e); }
    }
    const bad = alarmRows.filter((e) => e.kind !== "limit_warning");
    const warn = alarmRows.filter((e) => e.kind === "limit_warning");
    put(alarms,
      bad.length ? h("div", { class: "alarm", "data-alarms": bad.length },
        `alarm (run ${lastRun.id}): `, bad[bad.length - 1].message) : h("div", { class: "muted" }, "no active alarm"),
      warn.length ? h("div", { class: "muted" }, `${warn.length} warning(s), last: ${warn[warn.length - 1].message}`) : null);
  }
  return { root, update };
}

function drawTrend(el, history, k, kcmd, ylabel, rating) {
  const ys = history.map((r) => r[k]).concat(history.map((r) => r[kcmd]));
  const xs = history.map((r) => r[0]);
  const f = P.frame(el, {
    width: 420, height: 200, x: P.extent(xs, null, null, 0), y: P.extent(ys.concat([0]), null, null, 0.1),
    xlabel: "bench time (s)", ylabel, xticks: 5,
  });
  P.line(f, history.map((r) => [r[0], r[kcmd]]), "#9aa5b5", 1.2, "4 3");
  P.line(f, history.map((r) => [r[0], r[k]]), k === 1 ? "#1f5fbf" : "#c2410c", 2);
  if (rating) P.line(f, [[xs[0], rating], [xs[xs.length - 1], rating]], "#b3261e", 1, "2 4");
}

function benchesPage(main) {
  const grid = h("div", { class: "grid", id: "benches" });
  put(main, h("h1", {}, "Benches"), grid);
  const cards = new Map();
  const stop = every(1000, async () => {
    const benches = await api("/benches");
    for (const b of benches) {
      if (!cards.has(b.id)) { const c = benchCard(b.id); cards.set(b.id, c); grid.append(c.root); }
      await cards.get(b.id).update(b);
    }
  });
  return { stop };
}

// --- runs: start (with a preview first), queue and history ---------------------------------

function startCard(benches, library) {
  const bench = h("select", { id: "start-bench" }, benches.map((b) => h("option", { value: b.id }, `${b.id} (${b.state})`)));
  const lib = h("select", { id: "start-library" }, library.map((l) => h("option", { value: l.name }, l.name)));
  const file = h("input", { id: "start-file", type: "file", accept: ".yaml,.yml,.json,application/json,application/yaml" });
  const when_ = h("select", { id: "start-when" }, h("option", { value: "queue" }, "queue behind other runs"),
    h("option", { value: "now" }, "now (refused if the bench is busy)"));
  const out = h("div", { id: "preview" });
  let source = null;

  async function chosen() {
    if (file.files.length) {
      const f = file.files[0];
      const text = await f.text();
      let doc;
      try {
        doc = /\.json$/i.test(f.name) ? JSON.parse(text) : parseYaml(text);
      } catch (e) {
        throw new Error(`${f.name} is not valid ${/\.json$/i.test(f.name) ? "JSON" : "YAML"}: ${e.message}`);
      }
      return { what: f.name, body: { sequence: doc } };
    }
    return { what: `library ${lib.value}`, body: { library: lib.value } };
  }

  async function preview() {
    put(out, h("p", { class: "muted" }, "previewing…"));
    try {
      source = await chosen();
      const p = await api("/sequences/preview", { method: "POST", body: { bench: bench.value, ...source.body } });
      showPreview(p.preview);
    } catch (e) {
      source = null;
      put(out, h("p", { class: "error" }, e instanceof ApiError ? detailText(e.detail) : e.message));
    }
  }

  function showPreview(pv) {
    const clipped = pv.clipped || [];
    const confirm = h("input", { type: "checkbox", id: "accept-clipped" });
    const start = h("button", { id: "start-run", disabled: clipped.length > 0 || !canAct() || null }, "Start run");
    confirm.addEventListener("change", () => { start.disabled = !confirm.checked || !canAct(); });
    start.addEventListener("click", () => startRun(clipped.length > 0 && confirm.checked));
    const rows = (pv.points || []).slice(0, 400).map((p) => h("tr", {},
      h("td", { class: "num" }, p.index), h("td", {}, p.label), h("td", {}, p.kind),
      h("td", { class: "num" }, num(p.speed_rpm, 0)), h("td", { class: "num" }, num(p.torque_nm, 1)),
      h("td", { class: "num" }, dur(p.start_s)), h("td", { class: "num" }, num(p.estimated_s, 1))));
    put(out, h("div", { class: "preview", "data-points": pv.n_points, "data-clipped": clipped.length },
      h("h3", {}, `Preview: ${pv.name} on ${bench.value}`),
      h("dl", { class: "kv" },
        h("dt", {}, "points"), h("dd", { id: "preview-points" }, `${pv.n_points} (${pv.n_measured} measured)`),
        h("dt", {}, "clipped points"), h("dd", { id: "preview-clipped" }, String(clipped.length)),
        h("dt", {}, "bench time"), h("dd", { id: "preview-time" }, `${dur(pv.estimated_s)} estimated${pv.estimate_is_lower_bound ? " (at least)" : ""}`),
        h("dt", {}, "worst case"), h("dd", {}, `${dur(pv.worst_case_s)} (every point waiting its longest for steady state)`)),
      clipped.length ? h("div", { class: "clipped" },
        h("h3", {}, `${clipped.length} point(s) outside the bench's ratings will not run`),
        h("table", {}, h("tr", {}, h("th", {}, "speed"), h("th", {}, "torque"), h("th", {}, "why")),
          clipped.map((c) => h("tr", {}, h("td", {}, `${num(c.speed_rpm, 0)} rpm`), h("td", {}, `${num(c.torque_nm, 1)} N m`),
            h("td", {}, (c.reasons || []).map((r) => r.msg).join("; "))))),
        h("label", { class: "confirm" }, confirm, `Run the other ${pv.n_points} points without these ${clipped.length}`)) : null,
      h("div", { class: "row" }, start, !canAct() ? h("span", { class: "muted" }, "viewers cannot start runs") : null),
      h("details", {}, h("summary", {}, "points"), h("div", { class: "scroll" }, h("table", {},
        h("tr", {}, ["#", "label", "kind", "rpm", "N m", "starts at", "est. s"].map((t) => h("th", {}, t))), rows)))));
  }

  async function startRun(acceptClipped) {
    if (!source) return;
    const body = { bench: bench.value, start: when_.value, ...source.body };
    if (acceptClipped) body.accept_clipped = true;
    try {
      let run;
      try {
        run = await api("/runs", { method: "POST", body });
      } catch (e) {
        // a service that does not know accept_clipped (and runs clipped sequences anyway)
        const extra = e instanceof ApiError && e.status === 422 && Array.isArray(e.detail) &&
          e.detail.some((d) => (d.loc || []).includes("accept_clipped"));
        if (!extra) throw e;
        delete body.accept_clipped;
        run = await api("/runs", { method: "POST", body });
      }
      notice(`run ${run.id} ${run.state}: ${source.what} on ${run.bench_id}`, "good");
      location.hash = `#/runs/${run.id}`;
    } catch (e) {
      notice(e instanceof ApiError ? `start refused (${e.status}): ${detailText(e.detail)}` : e.message, "bad");
    }
  }

  file.addEventListener("change", () => { put(out); source = null; });
  lib.addEventListener("change", () => { file.value = ""; put(out); source = null; });
  bench.addEventListener("change", () => { put(out); source = null; });
  return h("section", { class: "card", id: "start" }, h("h2", {}, "Start a run"),
    h("div", { class: "row" }, h("label", {}, "bench ", bench), h("label", {}, "library ", lib),
      h("label", {}, "or a file ", file), h("label", {}, "start ", when_),
      h("button", { id: "preview-button", class: "secondary", onclick: preview }, "Preview")),
    out);
}

function runRow(run, refresh) {
  const eta = wallEta(run);
  return h("tr", { "data-run": run.id, "data-state": run.state },
    h("td", {}, h("a", { href: `#/runs/${run.id}` }, `#${run.id}`)),
    h("td", {}, run.bench_id), h("td", {}, run.sequence_name ?? `sequence ${run.sequence_id}`),
    h("td", {}, badge(run.state), run.requested_action ? h("span", { class: "muted small" }, ` (${run.requested_action} pending)`) : null,
      run.reason ? h("div", { class: "muted small" }, run.reason) : null),
    h("td", {}, progressBar(run.progress), h("span", { class: "small" }, `${run.progress.points_done}/${run.progress.points_total}`)),
    h("td", { class: "num" }, dur(run.progress.bench_time_s)),
    h("td", { class: "num" }, run.state === "running" || run.state === "paused"
      ? `${dur(run.progress.eta_bench_s)} bench${eta != null ? ` · ~${dur(eta)} wall` : ""}` : "–"),
    h("td", {}, run.created_by ?? "–"),
    h("td", { class: "small hide-narrow" }, when(run.created_at), run.ended_at ? h("div", { class: "muted" }, `ended ${when(run.ended_at)}`) : null),
    h("td", {}, runButtons(run, refresh)));
}

function runsTable(id) {
  const body = h("tbody");
  const table = h("table", { id }, h("thead", {}, h("tr", {}, ["run", "bench", "sequence", "state", "progress", "bench time",
    "ETA", "started by", "created", ""].map((t, i) => h("th", { class: i === 8 ? "hide-narrow" : null }, t)))), body);
  return { table, body };
}

async function runsPage(main) {
  const [benches, library] = await Promise.all([api("/benches"), api("/library")]);
  const queue = runsTable("queue");
  const history = runsTable("history");
  const more = h("p", { class: "muted small" });
  put(main, h("h1", {}, "Runs"), startCard(benches, library),
    h("section", { class: "card" }, h("h2", {}, "Queue"), queue.table),
    h("section", { class: "card" }, h("h2", {}, "History"), history.table, more));
  let refresh = null;
  const stop = every(1500, refresh = async () => {
    const page = await api("/runs?limit=100");
    const live = page.items.filter((r) => !ENDED.has(r.state) || r.state === "interrupted");
    const done = page.items.filter((r) => ENDED.has(r.state) && r.state !== "interrupted");
    put(queue.body, ...(live.length ? live.reverse().map((r) => runRow(r, refresh))
      : [h("tr", {}, h("td", { colspan: 10, class: "muted" }, "nothing queued or running"))]));
    put(history.body, ...done.map((r) => runRow(r, refresh)));
    more.textContent = page.total > page.items.length ? `newest ${page.items.length} of ${page.total} runs` : "";
  });
  return { stop };
}

// --- one run -------------------------------------------------------------------------------

function grid(points, key) {
  // the map's grid: unique speeds x torques, efficiency at each node (mean of repeats)
  const xs = [...new Set(points.map((p) => p.speed_target_rpm))].sort((a, b) => a - b);
  const ys = [...new Set(points.map((p) => p.torque_target_nm))].sort((a, b) => a - b);
  const z = xs.map(() => ys.map(() => null));
  const n = xs.map(() => ys.map(() => 0));
  for (const p of points) {
    const v = key(p);
    if (v == null || !Number.isFinite(v)) continue;
    const i = xs.indexOf(p.speed_target_rpm);
    const j = ys.indexOf(p.torque_target_nm);
    z[i][j] = ((z[i][j] ?? 0) * n[i][j] + v) / (n[i][j] + 1);
    n[i][j] += 1;
  }
  return { xs, ys, z };
}

const ISO_LEVELS = [70, 75, 80, 84, 86, 88, 90, 91, 92, 93, 94, 95, 96];

function drawMap(el, points, ratings, selected, onPick) {
  const measured = points.filter((p) => p.speed_target_rpm != null && p.torque_target_nm != null);
  const speeds = measured.map((p) => p.stats?.speed_rpm?.mean ?? p.speed_target_rpm);
  const torques = measured.map((p) => p.stats?.torque_nm?.mean ?? p.torque_target_nm);
  const f = P.frame(el, {
    width: 640, height: 380, right: 70,
    x: P.extent(speeds.concat([0]), 0, ratings?.max_speed_rpm ? ratings.max_speed_rpm * 1.05 : null),
    y: P.extent(torques.concat([0]), null, ratings?.max_torque_nm ? ratings.max_torque_nm * 1.08 : null),
    xlabel: "speed (rpm)", ylabel: "torque (N m)",
  });
  const effs = measured.map((p) => p.efficiency).filter((v) => v != null);
  const lo = effs.length ? Math.min(...effs) : 0.6;
  const hi = effs.length ? Math.max(...effs) : 1;
  const c = (e) => P.colour((e - lo) / Math.max(1e-6, hi - lo));
  // iso-efficiency lines once cells of four measured corners exist
  const g = grid(measured.filter((p) => p.kind === "map"), (p) => (p.efficiency == null ? null : 100 * p.efficiency));
  const lines = P.isolines(g.xs, g.ys, g.z, ISO_LEVELS);
  let drawn = 0;
  lines.forEach((segs, k) => {
    if (!segs.length) return;
    drawn += segs.length;
    const d = segs.map(([a, b]) => `M${f.sx(a[0]).toFixed(1)},${f.sy(a[1]).toFixed(1)}L${f.sx(b[0]).toFixed(1)},${f.sy(b[1]).toFixed(1)}`).join("");
    P.el("path", { d, stroke: "#555", "stroke-width": 1, fill: "none", class: "iso", "data-level": ISO_LEVELS[k] }, f.g);
    const [a] = segs[Math.floor(segs.length / 2)];
    P.label(f, a[0], a[1], `${ISO_LEVELS[k]} %`, { "font-size": 10, fill: "#333" });
  });
  el.dataset.isolines = String(drawn);
  measured.forEach((p, i) => {
    const dotEl = P.dot(f, speeds[i], torques[i], p.efficiency == null ? "#bbb" : c(p.efficiency), 6,
      { class: `pt${p.index === selected ? " sel" : ""}`, "data-index": p.index });
    P.el("title", {}, dotEl).textContent = `${p.label}: ${p.efficiency == null ? "no efficiency" : `${num(100 * p.efficiency, 1)} %`}`;
    dotEl.addEventListener("click", () => onPick(p.index));
  });
  // colour bar
  const x0 = f.W - 52;
  for (let k = 0; k < 40; k++) {
    P.el("rect", { x: x0, y: 20 + (39 - k) * 7, width: 14, height: 7.5, fill: P.colour(k / 39) }, f.svg);
  }
  P.el("text", { x: x0 + 18, y: 26 }, f.svg).textContent = `${num(100 * hi, 1)}`;
  P.el("text", { x: x0 + 18, y: 20 + 40 * 7 }, f.svg).textContent = `${num(100 * lo, 1)}`;
  P.el("text", { x: x0 - 4, y: 14 }, f.svg).textContent = "η (%)";
  el.dataset.points = String(measured.length);
}

function drawTraces(el, samples, points) {
  const xs = samples.map((s) => s.t).concat(points.map((p) => p.t_end_s));
  const f = P.frame(el, {
    width: 640, height: 300, right: 56, x: P.extent(xs, null, null, 0.01),
    y: P.extent(samples.map((s) => s.speed).concat(points.map((p) => p.stats?.speed_rpm?.mean), [0])),
    xlabel: "bench time (s)", ylabel: "speed (rpm)",
  });
  // torque on its own scale, drawn against the right-hand axis
  const [t0, t1] = P.extent(samples.map((s) => s.torque).concat(points.map((p) => p.stats?.torque_nm?.mean), [0]));
  const [y0, y1] = P.extent(samples.map((s) => s.speed).concat(points.map((p) => p.stats?.speed_rpm?.mean), [0]));
  const ty = (v) => y0 + ((v - t0) / (t1 - t0)) * (y1 - y0);
  for (const t of P.ticks(t0, t1, 6)) {
    P.el("text", { x: f.W - f.m.r + 6, y: f.sy(ty(t)) + 4 }, f.svg).textContent = String(Number(t.toPrecision(3)));
  }
  const r = P.el("text", { x: f.W - 8, y: f.H / 2, "text-anchor": "middle" }, f.svg);
  r.setAttribute("transform", `rotate(90 ${f.W - 8} ${f.H / 2})`);
  r.textContent = "torque (N m)";
  P.line(f, samples.map((s) => [s.t, s.speed]), "#1f5fbf", 1.8);
  P.line(f, samples.map((s) => [s.t, ty(s.torque)]), "#c2410c", 1.8);
  for (const p of points) {
    if (p.stats?.speed_rpm) P.dot(f, p.t_end_s, p.stats.speed_rpm.mean, "#1f5fbf", 3);
    if (p.stats?.torque_nm) P.dot(f, p.t_end_s, ty(p.stats.torque_nm.mean), "#c2410c", 3);
  }
}

function drawThermal(el, samples, points, trace, prediction, ratings) {
  const series = [];
  const xs = [];
  const ys = [];
  const add = (pts, color, width, dash) => { series.push([pts, color, width, dash]); for (const [x, y] of pts) { xs.push(x); ys.push(y); } };
  if (trace) add(trace, "#b3261e", 2);
  add(samples.map((s) => [s.t, s.winding]), "#e05a47", 1.6);
  add(samples.map((s) => [s.t, s.housing]), "#7b5ea7", 1.6);
  add(points.map((p) => [p.t_end_s, p.stats?.winding_temp_c?.mean]), "#e05a47", 0);
  if (prediction?.final_c != null) ys.push(prediction.final_c);
  const f = P.frame(el, {
    width: 640, height: 300, x: P.extent(xs, null, null, 0.01), y: P.extent(ys, null, null, 0.1),
    xlabel: "bench time (s)", ylabel: "temperature (°C)",
  });
  const [xa, xb] = P.extent(xs, null, null, 0.01);
  if (prediction?.final_c != null) {
    const u = Math.max(prediction.uncertainty_k ?? 0, 0.05);
    P.band(f, xa, xb, prediction.final_c - u, prediction.final_c + u, "#b3261e", 0.15);
    P.line(f, [[xa, prediction.final_c], [xb, prediction.final_c]], "#b3261e", 1.2, "6 4");
    P.label(f, xa, prediction.final_c, ` predicted final ${num(prediction.final_c, 2)} ± ${num(u, 2)} °C`, { dy: -6, "font-size": 11 });
  }
  for (const [pts, color, width, dash] of series) {
    if (width) P.line(f, pts, color, width, dash);
    else for (const [x, y] of pts) if (Number.isFinite(y)) P.dot(f, x, y, color, 3.5);
  }
  if (ratings?.max_winding_temp_c && ratings.max_winding_temp_c < f.sy.length) { /* rating off-scale */ }
}

// a point's steady-state evidence: for each channel, the moving window that passed, the fitted
// line, the residual spread against the band and the slope against its limit; then the window
// the point was measured over (its min..max and mean)
function evidenceView(p) {
  const ev = p.evidence || {};
  const st = ev.steady || {};
  const channels = st.channels || {};
  const tEnd = st.t_s ?? st.t_decision_s;
  const w = st.window_s ?? 1;
  const plots = Object.entries(channels).map(([name, c]) => {
    const el = svg({ "data-channel": name });
    const t0 = tEnd - w;
    const tc = tEnd - w / 2;
    const m = p.stats?.[name];
    const mEnd = p.t_end_s;
    const mStart = p.t_end_s - (p.measure_s ?? 0);
    const spread = Math.max(c.band, Math.abs(c.max_slope_per_s) * w / 2, c.residual_std * 3) * 1.6;
    const ylo = Math.min(c.mean - spread, m ? m.min : Infinity);
    const yhi = Math.max(c.mean + spread, m ? m.max : -Infinity);
    const f = P.frame(el, {
      width: 560, height: 240, x: [t0 - w * 0.05, Math.max(tEnd, mEnd) + w * 0.05], y: [ylo, yhi],
      xlabel: "bench time (s)", ylabel: name, xticks: 6,
    });
    const fit = (t) => c.mean + c.slope_per_s * (t - tc);
    // the criterion: residual std about the fitted line at most `band`; |slope| at most max
    const band = [[t0, fit(t0) + c.band], [tEnd, fit(tEnd) + c.band], [tEnd, fit(tEnd) - c.band], [t0, fit(t0) - c.band]];
    P.el("path", { d: `M${band.map(([x, y]) => `${f.sx(x)},${f.sy(y)}`).join("L")}Z`, fill: "#1b7f3b", opacity: 0.12 }, f.g);
    const sd = [[t0, fit(t0) + c.residual_std], [tEnd, fit(tEnd) + c.residual_std], [tEnd, fit(tEnd) - c.residual_std], [t0, fit(t0) - c.residual_std]];
    P.el("path", { d: `M${sd.map(([x, y]) => `${f.sx(x)},${f.sy(y)}`).join("L")}Z`, fill: "#1f5fbf", opacity: 0.25 }, f.g);
    P.line(f, [[t0, c.mean - c.max_slope_per_s * (t0 - tc)], [tEnd, c.mean - c.max_slope_per_s * (tEnd - tc)]], "#b26a00", 1, "5 4");
    P.line(f, [[t0, c.mean + c.max_slope_per_s * (t0 - tc)], [tEnd, c.mean + c.max_slope_per_s * (tEnd - tc)]], "#b26a00", 1, "5 4");
    P.line(f, [[t0, fit(t0)], [tEnd, fit(tEnd)]], "#1f5fbf", 2.2);
    if (m) {
      P.band(f, mStart, mEnd, m.min, m.max, "#7b5ea7", 0.18);
      P.line(f, [[mStart, m.mean], [mEnd, m.mean]], "#7b5ea7", 2);
    }
    const ok = (b) => h("span", { class: b ? "pass" : "fail" }, b ? "passed" : "failed");
    return h("div", { class: "card evidence-channel" }, h("h3", {}, name, " ", ok(c.passed)), el,
      h("div", { class: "legend" }, h("span", {}, h("i", { style: "background:#1f5fbf" }), "fitted line ± residual std"),
        h("span", {}, h("i", { style: "background:#1b7f3b;opacity:.4" }), "band (criterion)"),
        h("span", {}, h("i", { style: "background:#b26a00" }), "slope limit"),
        h("span", {}, h("i", { style: "background:#7b5ea7" }), "measuring window min..max, mean")),
      h("table", {},
        h("tr", {}, h("th", {}, "test"), h("th", { class: "num" }, "value"), h("th", { class: "num" }, "limit"), h("th", {}, "")),
        h("tr", {}, h("td", {}, "|slope| (/s)"), h("td", { class: "num" }, num(Math.abs(c.slope_per_s), 4)), h("td", { class: "num" }, num(c.max_slope_per_s, 4)), h("td", {}, ok(c.passed_slope))),
        h("tr", {}, h("td", {}, "residual std"), h("td", { class: "num" }, num(c.residual_std, 4)), h("td", { class: "num" }, num(c.band, 4)), h("td", {}, ok(c.passed_band))),
        h("tr", {}, h("td", {}, "R statistic"), h("td", { class: "num" }, num(c.r_value, 3)), h("td", { class: "num" }, num(st.r_critical, 2)), h("td", {}, ok(c.passed_r)))));
  });
  return h("section", { class: "card", id: "evidence", "data-point": p.index },
    h("h2", {}, `Steady-state evidence: point ${p.index}, ${p.label}`),
    h("dl", { class: "kv" },
      h("dt", {}, "steady"), h("dd", {}, p.steady ? "yes" : "no (measured at the longest dwell)"),
      h("dt", {}, "method"), h("dd", {}, `${st.method ?? "–"} over a ${num(w, 2)} s window${st.r_critical != null ? `, R < ${st.r_critical}` : ""}`),
      h("dt", {}, "decided at"), h("dd", {}, `${num(tEnd, 2)} s bench time, ${num(ev.time_to_steady_s ?? p.settle_s, 2)} s after the point started (max dwell ${num(ev.max_dwell_s, 0)} s, ${num(ev.time_saved_s, 1)} s saved)`),
      h("dt", {}, "measured"), h("dd", {}, `${num(p.measure_s, 2)} s window ending at ${num(p.t_end_s, 2)} s: η = ${p.efficiency == null ? "–" : `${num(100 * p.efficiency, 2)} %`}, P mech ${num(p.p_mech_w, 0)} W, P elec ${num(p.p_elec_w, 0)} W`)),
    plots.length ? h("div", { class: "plots" }, plots)
      : h("p", { class: "muted" }, "this point has no steady-state window (it was not a wait-for-steady point)"));
}

function runPage(main, runId, pickIndex) {
  const ctl = new AbortController();
  const head = h("div", { class: "card", id: "run-head" });
  const mapSvg = svg({ id: "map-plot" });
  const traceSvg = svg({ id: "trace-plot" });
  const thermSvg = svg({ id: "thermal-plot" });
  const thermText = h("div", { class: "small muted", id: "thermal-text" });
  const eventsBody = h("tbody");
  const pointsBody = h("tbody");
  const downloads = h("div", { class: "row", id: "downloads" });
  const evidenceBox = h("div", { id: "evidence-box" });
  let mapCard = null;
  put(main, head,
    h("div", { class: "plots" },
      mapCard = h("section", { class: "card", id: "map-card" }, h("h2", {}, "Efficiency map"), mapSvg, h("p", { class: "muted small" }, "click a point for its steady-state evidence; iso-efficiency lines appear once four neighbouring grid points are measured")),
      h("section", { class: "card" }, h("h2", {}, "Speed and torque"), traceSvg,
        h("div", { class: "legend" }, h("span", {}, h("i", { style: "background:#1f5fbf" }), "speed"), h("span", {}, h("i", { style: "background:#c2410c" }), "torque"), h("span", {}, "dots: point means"))),
      h("section", { class: "card" }, h("h2", {}, "Temperature rise"), thermSvg, thermText,
        h("div", { class: "legend" }, h("span", {}, h("i", { style: "background:#e05a47" }), "winding"), h("span", {}, h("i", { style: "background:#7b5ea7" }), "housing"))),
      h("section", { class: "card" }, h("h2", {}, "Events and alarms"), h("div", { class: "scroll" }, h("table", { id: "events" },
        h("thead", {}, h("tr", {}, ["bench s", "kind", "message"].map((t) => h("th", {}, t)))), eventsBody)))),
    evidenceBox,
    h("section", { class: "card" }, h("h2", {}, "Points"), h("div", { class: "scroll" }, h("table", { id: "points" },
      h("thead", {}, h("tr", {}, ["#", "label", "speed (rpm)", "torque (N m)", "η (%)", "steady", "settle (s)", "committed"].map((t) => h("th", {}, t)))), pointsBody))),
    h("section", { class: "card" }, h("h2", {}, "Downloads"), downloads));

  let run = null;
  let bench = null;
  const points = new Map();
  const events = [];
  const samples = [];
  let prediction = null;
  let trace = null;
  let selected = pickIndex;
  let dirty = true;

  const pick = (index) => { selected = index; showEvidence(); dirty = true; history.replaceState(null, "", `#/runs/${runId}/point/${index}`); };
  function showEvidence() {
    const p = points.get(selected);
    put(evidenceBox, p ? evidenceView(p) : "");
  }

  function drawHead() {
    if (!run) return;
    const p = run.progress;
    const eta = wallEta(run);
    const extra = Object.entries(p).filter(([k]) => !["points_done", "points_total", "bench_time_s", "eta_bench_s", "current_label"].includes(k) && p[k] != null);
    put(head,
      h("div", { class: "row spread" },
        h("h1", {}, `Run ${run.id}: ${run.sequence_name ?? ""} on `, h("a", { href: "#/benches" }, run.bench_id), " ", badge(run.state)),
        runButtons(run, refreshRun)),
      h("div", { class: "row" }, progressBar(p), h("span", { id: "run-progress" }, `${p.points_done} / ${p.points_total} points`),
        h("span", {}, `bench time ${dur(p.bench_time_s)}`),
        h("span", {}, `ETA ${dur(p.eta_bench_s)} bench${eta != null ? ` (~${dur(eta)} wall)` : ""}`),
        p.current_label ? h("span", { class: "muted" }, `now: ${p.current_label}`) : null),
      extra.length ? h("div", { class: "small", id: "run-extra" }, extra.map(([k, v]) => `${k.replace(/_/g, " ")}: ${show(v)}`).join(" · ")) : null,
      h("div", { class: "muted small" }, `started by ${run.created_by ?? "–"} · created ${when(run.created_at)}`,
        run.started_at ? ` · started ${when(run.started_at)}` : "", run.ended_at ? ` · ended ${when(run.ended_at)}` : "",
        run.reason ? ` · ${run.reason}` : "", run.requested_action ? ` · ${run.requested_action} pending` : ""));
  }

  function addPoint(p) {
    if (points.has(p.index)) return;
    points.set(p.index, p);
    trail.points.push({ run: runId, index: p.index, committed: p.created_at, seen: new Date().toISOString() });
    pointsBody.append(h("tr", { "data-index": p.index, onclick: () => pick(p.index), style: "cursor:pointer" },
      h("td", {}, p.index), h("td", {}, p.label), h("td", { class: "num" }, num(p.stats?.speed_rpm?.mean, 1)),
      h("td", { class: "num" }, num(p.stats?.torque_nm?.mean, 2)), h("td", { class: "num" }, p.efficiency == null ? "–" : num(100 * p.efficiency, 2)),
      h("td", {}, p.steady ? "yes" : "no"), h("td", { class: "num" }, num(p.settle_s, 2)), h("td", { class: "small" }, when(p.created_at))));
    if (p.index === selected) showEvidence();
    dirty = true;
  }

  function addEvent(e) {
    events.push(e);
    const th = e.data?.thermal;
    if (th?.prediction?.valid !== false && th?.prediction) prediction = th.prediction;
    const cls = e.kind === "limit_alarm" || e.kind === "fault" ? "alarm" : "";
    eventsBody.prepend(h("tr", { class: cls, "data-kind": e.kind }, h("td", { class: "num" }, num(e.t_s, 1)), h("td", {}, e.kind), h("td", {}, e.message)));
    if (th) {
      thermText.textContent = `gradients ${num(th.gradient_1_k_per_h, 2)} / ${num(th.gradient_2_k_per_h, 2)} K/h (limit ${th.max_gradient_k_per_h} K/h)` +
        (th.prediction ? ` · predicted final ${num(th.prediction.final_c, 2)} ± ${num(th.prediction.uncertainty_k, 2)} °C (${th.prediction.model})` : "");
    }
    dirty = true;
  }

  function drawDownloads() {
    const items = [
      ["efficiency-map.csv", `run-${runId}-efficiency-map.csv`], ["efficiency-map.png", `run-${runId}-efficiency-map.png`],
      ["points", `run-${runId}-points.json`], ["events", `run-${runId}-events.json`], ["traces", `run-${runId}-traces.json`],
    ];
    const buttons = items.map(([path, name]) => h("button", { class: "secondary", "data-download": path, onclick: () => download(`/runs/${runId}/${path}`, name) }, name));
    if (bench?.kind === "can") buttons.push(h("button", { class: "secondary", "data-download": "can-log", onclick: () => download(`/runs/${runId}/can-log`, `run-${runId}-can.blf`) }, "raw CAN log (BLF)"));
    return buttons;
  }

  async function loadTraces() {
    const traces = await api(`/runs/${runId}/traces`);
    put(downloads, ...drawDownloads(), ...traces.map((t) => h("button", {
      class: "secondary", "data-download": `traces/${t.name}.csv`,
      onclick: () => download(`/runs/${runId}/traces/${encodeURIComponent(t.name)}.csv`, `run-${runId}-${t.name}.csv`),
    }, `trace ${t.name}.csv`)));
    const thermal = traces.find((t) => t.name.startsWith("thermal"));
    if (thermal) {
      const r = await api(`/runs/${runId}/traces/${encodeURIComponent(thermal.name)}.csv`, { raw: true });
      const rows = (await r.text()).trim().split("\n").slice(1).map((l) => l.split(",").map(Number));
      trace = rows.map((c) => [c[0], c[1]]);
      if (thermal.metrics?.prediction) prediction = thermal.metrics.prediction;
      dirty = true;
    }
  }

  async function refreshRun() {
    run = await api(`/runs/${runId}`);
    drawHead();
  }

  function redraw() {
    if (ctl.signal.aborted) return;
    if (dirty) {
      dirty = false;
      const pts = [...points.values()];
      drawMap(mapSvg, pts, bench?.ratings, selected, pick);
      // a run without map points (a temperature rise, a step response) needs no map
      mapCard.hidden = pts.length > 0 && !pts.some((p) => p.kind === "map" || p.kind === "reference");
      drawTraces(traceSvg, samples, pts);
      drawThermal(thermSvg, samples, pts, trace, prediction, bench?.ratings);
    }
    requestAnimationFrame(redraw);
  }

  async function follow() {
    while (!ctl.signal.aborted) {
      try {
        await readStream(`/runs/${runId}/stream`, (type, data) => {
          if (type === "point") addPoint(data);
          else if (type === "event") addEvent(data);
          else if (type === "progress" && run) { run = { ...run, progress: { ...run.progress, ...data } }; drawHead(); }
          else if (type === "state" && run) {
            const was = run.state;
            run = { ...run, state: data.state, reason: data.reason };
            drawHead();
            if (was !== data.state) refreshRun().catch(() => {});
          }
        }, ctl.signal);
      } catch (e) {
        if (ctl.signal.aborted) return;
        if (e instanceof ApiError && e.status === 404) { notice(`run ${runId} not found`, "bad"); return; }
      }
      await refreshRun().catch(() => {});
      if (run && ENDED.has(run.state)) { await loadTraces().catch(() => {}); return; }
      await new Promise((r) => setTimeout(r, 1000));
    }
  }

  const stops = [];
  (async () => {
    await refreshRun();
    bench = await api(`/benches/${encodeURIComponent(run.bench_id)}`);
    put(downloads, ...drawDownloads());
    requestAnimationFrame(redraw);
    follow();
    // the bench's live samples while it executes this run (its owner's heartbeat, 2 per s)
    stops.push(every(500, async () => {
      if (run && ENDED.has(run.state)) return;
      bench = await api(`/benches/${encodeURIComponent(run.bench_id)}`);
      if (bench.current_run_id !== runId || bench.last_sample_t_s == null) return;
      const s = bench.last_sample;
      const t = bench.last_sample_t_s;
      if (samples.length && t <= samples[samples.length - 1].t) return;
      samples.push({ t, speed: s.speed_rpm, torque: s.torque_nm, winding: s.winding_temp_c, housing: s.housing_temp_c });
      if (samples.length > 5000) samples.splice(0, 1000);
      dirty = true;
    }));
  })().catch((e) => notice(e.message, "bad"));
  return { stop: () => { ctl.abort(); stops.forEach((s) => s()); } };
}

// --- routing -------------------------------------------------------------------------------

let page = null;

async function route() {
  page?.stop();
  page = null;
  const main = $("#main");
  if (!token()) { put(main); signIn(); return; }
  if (!me.role) {
    try { await checkToken(); } catch { return; }
  }
  const hash = location.hash || "#/benches";
  const run = hash.match(/^#\/runs\/(\d+)(?:\/point\/(\d+))?/);
  for (const a of document.querySelectorAll("[data-nav]")) {
    a.classList.toggle("active", hash.startsWith(`#/${a.dataset.nav}`));
  }
  try {
    if (run) page = runPage(main, Number(run[1]), run[2] == null ? null : Number(run[2]));
    else if (hash.startsWith("#/runs")) page = await runsPage(main);
    else page = benchesPage(main);
  } catch (e) {
    put(main, h("p", { class: "error" }, e.message));
  }
}

setupLogin();
window.addEventListener("hashchange", route);
route();
