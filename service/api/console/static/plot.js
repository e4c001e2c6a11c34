// Small SVG plots for the console: axes with round ticks, lines, dots, bands and iso-lines.
// No dependency; a plot is redrawn whole from its data (a few thousand marks at most).

const NS = "http://www.w3.org/2000/svg";

export function el(tag, attrs = {}, parent = null) {
  const node = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (parent) parent.appendChild(node);
  return node;
}

function niceStep(span, count) {
  const raw = span / Math.max(1, count);
  const mag = 10 ** Math.floor(Math.log10(raw));
  const norm = raw / mag;
  return (norm < 1.5 ? 1 : norm < 3 ? 2 : norm < 7 ? 5 : 10) * mag;
}

export function ticks(min, max, count = 6) {
  if (!(max > min)) return [min];
  const step = niceStep(max - min, count);
  const out = [];
  for (let v = Math.ceil(min / step) * step; v <= max + step * 1e-9; v += step) {
    out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  }
  return out;
}

function fmt(v) {
  const a = Math.abs(v);
  if (a >= 1000) return v.toFixed(0);
  if (a >= 10) return v.toFixed(a % 1 ? 1 : 0);
  return String(Number(v.toPrecision(3)));
}

// extent of finite numbers, padded a little; fixed bounds win
export function extent(values, lo = null, hi = null, pad = 0.05) {
  let min = Infinity;
  let max = -Infinity;
  for (const v of values) {
    if (Number.isFinite(v)) {
      if (v < min) min = v;
      if (v > max) max = v;
    }
  }
  if (!Number.isFinite(min)) {
    min = 0;
    max = 1;
  }
  if (min === max) {
    min -= 1;
    max += 1;
  }
  const p = (max - min) * pad;
  return [lo ?? min - p, hi ?? max + p];
}

// A plot: frame(svg, {x: [min, max], y: [min, max], xlabel, ylabel}) draws axes and returns
// {sx, sy, g}: scales from data to pixels and the group to draw marks into (clipped).
export function frame(svg, opts) {
  const W = opts.width ?? 640;
  const H = opts.height ?? 340;
  const m = { l: 62, r: opts.right ?? 16, t: 14, b: 44 };
  svg.replaceChildren();
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  svg.classList.add("plot");
  const [x0, x1] = opts.x;
  const [y0, y1] = opts.y;
  const sx = (v) => m.l + ((v - x0) / (x1 - x0)) * (W - m.l - m.r);
  const sy = (v) => H - m.b - ((v - y0) / (y1 - y0)) * (H - m.t - m.b);
  const grid = el("g", { class: "grid" }, svg);
  const axis = el("g", { class: "axis" }, svg);
  for (const t of ticks(x0, x1, opts.xticks ?? 8)) {
    el("line", { x1: sx(t), x2: sx(t), y1: m.t, y2: H - m.b }, grid);
    el("text", { x: sx(t), y: H - m.b + 16, "text-anchor": "middle" }, axis).textContent = fmt(t);
  }
  for (const t of ticks(y0, y1, 6)) {
    el("line", { x1: m.l, x2: W - m.r, y1: sy(t), y2: sy(t) }, grid);
    el("text", { x: m.l - 6, y: sy(t) + 4, "text-anchor": "end" }, axis).textContent = fmt(t);
  }
  el("path", { d: `M${m.l},${m.t}V${H - m.b}H${W - m.r}`, fill: "none" }, axis);
  el("text", { x: (m.l + W - m.r) / 2, y: H - 8, "text-anchor": "middle" }, axis).textContent =
    opts.xlabel ?? "";
  const yl = el("text", { x: 14, y: (m.t + H - m.b) / 2, "text-anchor": "middle" }, axis);
  yl.setAttribute("transform", `rotate(-90 14 ${(m.t + H - m.b) / 2})`);
  yl.textContent = opts.ylabel ?? "";
  const id = `clip${Math.random().toString(36).slice(2)}`;
  const clip = el("clipPath", { id }, svg);
  el("rect", { x: m.l, y: m.t, width: W - m.l - m.r, height: H - m.t - m.b }, clip);
  const g = el("g", { "clip-path": `url(#${id})` }, svg);
  return { sx, sy, g, W, H, m, svg };
}

export function line(f, pts, color, width = 1.8, dash = null) {
  const d = [];
  let pen = false;
  for (const [x, y] of pts) {
    if (!Number.isFinite(x) || !Number.isFinite(y)) {
      pen = false;
      continue;
    }
    d.push(`${pen ? "L" : "M"}${f.sx(x).toFixed(1)},${f.sy(y).toFixed(1)}`);
    pen = true;
  }
  const attrs = { d: d.join(""), fill: "none", stroke: color, "stroke-width": width };
  if (dash) attrs["stroke-dasharray"] = dash;
  return el("path", attrs, f.g);
}

export function band(f, x0, x1, y0, y1, color, opacity = 0.15) {
  return el(
    "rect",
    {
      x: f.sx(x0),
      y: f.sy(Math.max(y0, y1)),
      width: Math.max(0, f.sx(x1) - f.sx(x0)),
      height: Math.max(0, f.sy(Math.min(y0, y1)) - f.sy(Math.max(y0, y1))),
      fill: color,
      opacity,
    },
    f.g,
  );
}

export function dot(f, x, y, color, r = 4, attrs = {}) {
  return el("circle", { cx: f.sx(x), cy: f.sy(y), r, fill: color, ...attrs }, f.g);
}

export function label(f, x, y, text, attrs = {}) {
  const t = el("text", { x: f.sx(x), y: f.sy(y), ...attrs }, f.g);
  t.textContent = text;
  return t;
}

// viridis, sampled: efficiency colour scale
const STOPS = ["#440154", "#414487", "#2a788e", "#22a884", "#7ad151", "#fde725"];
export function colour(t) {
  const u = Math.min(1, Math.max(0, t)) * (STOPS.length - 1);
  const i = Math.min(STOPS.length - 2, Math.floor(u));
  const a = STOPS[i];
  const b = STOPS[i + 1];
  const mix = (k) =>
    Math.round(
      parseInt(a.slice(k, k + 2), 16) * (1 - (u - i)) + parseInt(b.slice(k, k + 2), 16) * (u - i),
    );
  return `rgb(${mix(1)},${mix(3)},${mix(5)})`;
}

// Iso-lines of z over a grid (marching squares): xs, ys ascending, z[i][j] at (xs[i], ys[j]),
// null where not measured. Returns, per level, segments [[x, y], [x, y]] in data units.
export function isolines(xs, ys, z, levels) {
  const out = levels.map(() => []);
  for (let i = 0; i + 1 < xs.length; i++) {
    for (let j = 0; j + 1 < ys.length; j++) {
      const c = [
        [xs[i], ys[j], z[i][j]],
        [xs[i + 1], ys[j], z[i + 1][j]],
        [xs[i + 1], ys[j + 1], z[i + 1][j + 1]],
        [xs[i], ys[j + 1], z[i][j + 1]],
      ];
      if (c.some((p) => p[2] == null || !Number.isFinite(p[2]))) continue;
      levels.forEach((lv, k) => {
        const cross = [];
        for (let e = 0; e < 4; e++) {
          const a = c[e];
          const b = c[(e + 1) % 4];
          if ((a[2] - lv) * (b[2] - lv) < 0) {
            const t = (lv - a[2]) / (b[2] - a[2]);
            cross.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
          }
        }
        if (cross.length >= 2) out[k].push([cross[0], cross[1]]);
        if (cross.length === 4) out[k].push([cross[2], cross[3]]);
      });
    }
  }
  return out;
}
