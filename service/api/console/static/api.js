// The API as the console uses it: fetch with the session's bearer token, the run stream read
// with fetch (EventSource cannot send an Authorization header), downloads, polling, the signed-in
// caller.

import { h } from "./dom.js";

const TOKEN_KEY = "drivebench-token";
export const TERMINAL = new Set(["completed", "failed", "aborted"]);
export const ENDED = new Set(["completed", "failed", "aborted", "interrupted"]);

// what the console did, for people debugging it (and for the browser test)
export const trail = { requests: [], points: [] };
window.drivebench = trail;

// who is signed in; `unauthorized` is called on a 401 (the sign-in dialog)
export const me = { name: null, role: null };
export const canAct = () => me.role === "operator";
export const hooks = { unauthorized: (_message) => {}, failed: (_message) => {} };

export const token = () => sessionStorage.getItem(TOKEN_KEY) || "";
export const setToken = (value) => sessionStorage.setItem(TOKEN_KEY, value);
export const forgetToken = () => sessionStorage.removeItem(TOKEN_KEY);

export class ApiError extends Error {
  constructor(status, detail, method, path) {
    super(`${method} ${path}: ${status} ${detailText(detail)}`);
    this.status = status;
    this.detail = detail;
  }
}

export function detailText(detail) {
  if (Array.isArray(detail)) {
    return detail.map((d) => `${(d.loc || []).join(".")}: ${d.msg}`).join("; ");
  }
  return typeof detail === "string" ? detail : JSON.stringify(detail);
}

export async function api(path, { method = "GET", body, raw = false, signal } = {}) {
  const headers = { Authorization: `Bearer ${token()}` };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const entry = { method, path, status: null, at: Date.now() };
  trail.requests.push(entry);
  if (trail.requests.length > 2000) trail.requests.splice(0, 1000);
  const r = await fetch(path, {
    method,
    headers,
    signal,
    cache: "no-store",
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  entry.status = r.status;
  if (!r.ok) {
    let detail = r.statusText;
    try {
      detail = (await r.json()).detail ?? detail;
    } catch {
      /* not JSON */
    }
    if (r.status === 401) hooks.unauthorized(detailText(detail));
    throw new ApiError(r.status, detail, method, path);
  }
  if (raw) return r;
  return r.status === 204 ? null : r.json();
}

// Server-sent events over fetch: the same framing EventSource reads (event:, data:, blank line).
export async function readStream(path, onMessage, signal) {
  const r = await fetch(path, {
    headers: { Authorization: `Bearer ${token()}`, Accept: "text/event-stream" },
    cache: "no-store",
    signal,
  });
  trail.requests.push({ method: "GET", path, status: r.status, at: Date.now() });
  if (!r.ok) {
    let detail = r.statusText;
    try {
      detail = (await r.json()).detail ?? detail;
    } catch {
      /* not JSON */
    }
    if (r.status === 401) hooks.unauthorized(detailText(detail));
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
export async function download(path, filename) {
  try {
    const r = await api(path, { raw: true });
    const url = URL.createObjectURL(await r.blob());
    const a = h("a", { href: url, download: filename });
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 60000);
  } catch (e) {
    hooks.failed(`download failed: ${e.message}`);
  }
}

// repeat fn every ms, never overlapping; returns a stop function
export function every(ms, fn) {
  let stopped = false;
  let timer = null;
  const tick = async () => {
    try {
      await fn();
    } catch (e) {
      if (!(e instanceof ApiError && e.status === 401)) console.warn(e);
    }
    if (!stopped) timer = setTimeout(tick, ms);
  };
  tick();
  return () => {
    stopped = true;
    clearTimeout(timer);
  };
}
