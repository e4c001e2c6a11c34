// DOM building and formatting for the console's pages (no innerHTML: text stays text).

import * as P from "./plot.js";

export const $ = (sel, root = document) => root.querySelector(sel);

export function h(tag, attrs = {}, ...kids) {
  const n = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v == null || v === false) continue;
    if (k.startsWith("on")) n.addEventListener(k.slice(2), v);
    else if (k === "class") n.className = v;
    else if (k === "style")
      n.style.cssText = v; // CSSOM: allowed by the page's CSP
    else n.setAttribute(k, v === true ? "" : v);
  }
  for (const c of kids.flat(Infinity)) {
    if (c != null && c !== false) n.append(c instanceof Node ? c : String(c));
  }
  return n;
}

// replace a node's children, skipping the null/false of conditional parts
export function put(node, ...kids) {
  node.replaceChildren(
    ...kids
      .flat(Infinity)
      .filter((k) => k != null && k !== false)
      .map((k) => (k instanceof Node ? k : String(k))),
  );
}

export function svg(attrs = {}) {
  return P.el("svg", { class: "plot", ...attrs });
}

export function num(v, digits = 1) {
  if (v == null || !Number.isFinite(v)) return "–";
  const text = v.toFixed(digits);
  return /^-0(\.0*)?$/.test(text) ? text.slice(1) : text; // -0.3 rpm at rest: "0", not "-0"
}

export function dur(s) {
  if (s == null || !Number.isFinite(s)) return "–";
  const t = Math.max(0, Math.round(s));
  const hh = Math.floor(t / 3600);
  const mm = Math.floor((t % 3600) / 60);
  const ss = t % 60;
  return `${hh}:${String(mm).padStart(2, "0")}:${String(ss).padStart(2, "0")}`;
}

export function when(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  return d.toLocaleString([], { dateStyle: "short", timeStyle: "medium" });
}

// a progress field the console has no special display for, as text (a thermal hold has one)
export function show(v) {
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toPrecision(4);
  if (v && typeof v === "object") {
    return Object.entries(v)
      .filter(([, x]) => x != null && typeof x !== "object")
      .map(([k, x]) => `${k.replace(/_/g, " ")} ${show(x)}`)
      .join(", ");
  }
  return String(v);
}

export function badge(state) {
  return h("span", { class: `badge s-${state}`, "data-state": state }, state);
}

export function notice(text, kind = "") {
  const box = $("#notice");
  box.textContent = text;
  box.className = `notice ${kind}`;
  box.hidden = false;
  clearTimeout(notice.timer);
  notice.timer = setTimeout(
    () => {
      box.hidden = true;
    },
    kind === "bad" ? 20000 : 8000,
  );
}
