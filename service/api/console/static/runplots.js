// A run's plots: the efficiency map with iso-lines, speed and torque, temperature rise, and a
// point's steady-state evidence.

import { h, num, svg } from "./dom.js";
import * as P from "./plot.js";

export function grid(points, key) {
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

export const ISO_LEVELS = [70, 75, 80, 84, 86, 88, 90, 91, 92, 93, 94, 95, 96];

export function drawMap(el, points, ratings, selected, onPick) {
  const measured = points.filter((p) => p.speed_target_rpm != null && p.torque_target_nm != null);
  const speeds = measured.map((p) => p.stats?.speed_rpm?.mean ?? p.speed_target_rpm);
  const torques = measured.map((p) => p.stats?.torque_nm?.mean ?? p.torque_target_nm);
  const f = P.frame(el, {
    width: 640,
    height: 380,
    right: 70,
    x: P.extent(
      speeds.concat([0]),
      0,
      ratings?.max_speed_rpm ? ratings.max_speed_rpm * 1.05 : null,
    ),
    y: P.extent(
      torques.concat([0]),
      null,
      ratings?.max_torque_nm ? ratings.max_torque_nm * 1.08 : null,
    ),
    xlabel: "speed (rpm)",
    ylabel: "torque (N m)",
  });
  const effs = measured.map((p) => p.efficiency).filter((v) => v != null);
  const lo = effs.length ? Math.min(...effs) : 0.6;
  const hi = effs.length ? Math.max(...effs) : 1;
  const c = (e) => P.colour((e - lo) / Math.max(1e-6, hi - lo));
  // iso-efficiency lines once cells of four measured corners exist
  const g = grid(
    measured.filter((p) => p.kind === "map"),
    (p) => (p.efficiency == null ? null : 100 * p.efficiency),
  );
  const lines = P.isolines(g.xs, g.ys, g.z, ISO_LEVELS);
  let drawn = 0;
  lines.forEach((segs, k) => {
    if (!segs.length) return;
    drawn += segs.length;
    const d = segs
      .map(
        ([a, b]) =>
          `M${f.sx(a[0]).toFixed(1)},${f.sy(a[1]).toFixed(1)}L${f.sx(b[0]).toFixed(1)},${f.sy(b[1]).toFixed(1)}`,
      )
      .join("");
    P.el(
      "path",
      {
        d,
        stroke: "#555",
        "stroke-width": 1,
        fill: "none",
        class: "iso",
        "data-level": ISO_LEVELS[k],
      },
      f.g,
    );
    const [a] = segs[Math.floor(segs.length / 2)];
    P.label(f, a[0], a[1], `${ISO_LEVELS[k]} %`, { "font-size": 10, fill: "#333" });
  });
  el.dataset.isolines = String(drawn);
  measured.forEach((p, i) => {
    const dotEl = P.dot(
      f,
      speeds[i],
      torques[i],
      p.efficiency == null ? "#bbb" : c(p.efficiency),
      6,
      { class: `pt${p.index === selected ? " sel" : ""}`, "data-index": p.index },
    );
    P.el("title", {}, dotEl).textContent =
      `${p.label}: ${p.efficiency == null ? "no efficiency" : `${num(100 * p.efficiency, 1)} %`}`;
    dotEl.addEventListener("click", () => onPick(p.index));
  });
  // colour bar
  const x0 = f.W - 52;
  for (let k = 0; k < 40; k++) {
    P.el(
      "rect",
      { x: x0, y: 20 + (39 - k) * 7, width: 14, height: 7.5, fill: P.colour(k / 39) },
      f.svg,
    );
  }
  P.el("text", { x: x0 + 18, y: 26 }, f.svg).textContent = `${num(100 * hi, 1)}`;
  P.el("text", { x: x0 + 18, y: 20 + 40 * 7 }, f.svg).textContent = `${num(100 * lo, 1)}`;
  P.el("text", { x: x0 - 4, y: 14 }, f.svg).textContent = "η (%)";
  el.dataset.points = String(measured.length);
}

export function drawTraces(el, samples, points, xlabel = "bench time (s)") {
  const xs = samples.map((s) => s.t).concat(points.map((p) => p.t_end_s));
  const f = P.frame(el, {
    width: 640,
    height: 300,
    right: 56,
    x: P.extent(xs, null, null, 0.01),
    y: P.extent(
      samples
        .map((s) => s.speed)
        .concat(
          points.map((p) => p.stats?.speed_rpm?.mean),
          [0],
        ),
    ),
    xlabel,
    ylabel: "speed (rpm)",
  });
  // torque on its own scale, drawn against the right-hand axis
  const [t0, t1] = P.extent(
    samples
      .map((s) => s.torque)
      .concat(
        points.map((p) => p.stats?.torque_nm?.mean),
        [0],
      ),
  );
  const [y0, y1] = P.extent(
    samples
      .map((s) => s.speed)
      .concat(
        points.map((p) => p.stats?.speed_rpm?.mean),
        [0],
      ),
  );
  const ty = (v) => y0 + ((v - t0) / (t1 - t0)) * (y1 - y0);
  for (const t of P.ticks(t0, t1, 6)) {
    P.el("text", { x: f.W - f.m.r + 6, y: f.sy(ty(t)) + 4 }, f.svg).textContent = String(
      Number(t.toPrecision(3)),
    );
  }
  const r = P.el("text", { x: f.W - 8, y: f.H / 2, "text-anchor": "middle" }, f.svg);
  r.setAttribute("transform", `rotate(90 ${f.W - 8} ${f.H / 2})`);
  r.textContent = "torque (N m)";
  P.line(
    f,
    samples.map((s) => [s.t, s.speed]),
    "#1f5fbf",
    1.8,
  );
  P.line(
    f,
    samples.map((s) => [s.t, ty(s.torque)]),
    "#c2410c",
    1.8,
  );
  for (const p of points) {
    if (p.stats?.speed_rpm) P.dot(f, p.t_end_s, p.stats.speed_rpm.mean, "#1f5fbf", 3);
    if (p.stats?.torque_nm) P.dot(f, p.t_end_s, ty(p.stats.torque_nm.mean), "#c2410c", 3);
  }
}

export function drawThermal(el, samples, points, trace, prediction, ratings) {
  const series = [];
  const xs = [];
  const ys = [];
  const add = (pts, color, width, dash) => {
    series.push([pts, color, width, dash]);
    for (const [x, y] of pts) {
      xs.push(x);
      ys.push(y);
    }
  };
  if (trace) add(trace, "#b3261e", 2);
  add(
    samples.map((s) => [s.t, s.winding]),
    "#e05a47",
    1.6,
  );
  add(
    samples.map((s) => [s.t, s.housing]),
    "#7b5ea7",
    1.6,
  );
  add(
    points.map((p) => [p.t_end_s, p.stats?.winding_temp_c?.mean]),
    "#e05a47",
    0,
  );
  if (prediction?.final_c != null) ys.push(prediction.final_c);
  const f = P.frame(el, {
    width: 640,
    height: 300,
    x: P.extent(xs, null, null, 0.01),
    y: P.extent(ys, null, null, 0.1),
    xlabel: "bench time (s)",
    ylabel: "temperature (°C)",
  });
  const [xa, xb] = P.extent(xs, null, null, 0.01);
  if (prediction?.final_c != null) {
    const u = Math.max(prediction.uncertainty_k ?? 0, 0.05);
    P.band(f, xa, xb, prediction.final_c - u, prediction.final_c + u, "#b3261e", 0.15);
    P.line(
      f,
      [
        [xa, prediction.final_c],
        [xb, prediction.final_c],
      ],
      "#b3261e",
      1.2,
      "6 4",
    );
    P.label(
      f,
      xa,
      prediction.final_c,
      ` predicted final ${num(prediction.final_c, 2)} ± ${num(u, 2)} °C`,
      { dy: -6, "font-size": 11 },
    );
  }
  for (const [pts, color, width, dash] of series) {
    if (width) P.line(f, pts, color, width, dash);
    else for (const [x, y] of pts) if (Number.isFinite(y)) P.dot(f, x, y, color, 3.5);
  }
  if (ratings?.max_winding_temp_c && ratings.max_winding_temp_c < f.sy.length) {
    /* rating off-scale */
  }
}

// a point's steady-state evidence: for each channel, the moving window that passed, the fitted
// line, the residual spread against the band and the slope against its limit; then the window
// the point was measured over (its min..max and mean)
export function evidenceView(p) {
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
    const spread =
      Math.max(c.band, (Math.abs(c.max_slope_per_s) * w) / 2, c.residual_std * 3) * 1.6;
    const ylo = Math.min(c.mean - spread, m ? m.min : Infinity);
    const yhi = Math.max(c.mean + spread, m ? m.max : -Infinity);
    const f = P.frame(el, {
      width: 560,
      height: 240,
      x: [t0 - w * 0.05, Math.max(tEnd, mEnd) + w * 0.05],
      y: [ylo, yhi],
      xlabel: "bench time (s)",
      ylabel: name,
      xticks: 6,
    });
    const fit = (t) => c.mean + c.slope_per_s * (t - tc);
    // the criterion: residual std about the fitted line at most `band`; |slope| at most max
    const band = [
      [t0, fit(t0) + c.band],
      [tEnd, fit(tEnd) + c.band],
      [tEnd, fit(tEnd) - c.band],
      [t0, fit(t0) - c.band],
    ];
    P.el(
      "path",
      {
        d: `M${band.map(([x, y]) => `${f.sx(x)},${f.sy(y)}`).join("L")}Z`,
        fill: "#1b7f3b",
        opacity: 0.12,
      },
      f.g,
    );
    const sd = [
      [t0, fit(t0) + c.residual_std],
      [tEnd, fit(tEnd) + c.residual_std],
      [tEnd, fit(tEnd) - c.residual_std],
      [t0, fit(t0) - c.residual_std],
    ];
    P.el(
      "path",
      {
        d: `M${sd.map(([x, y]) => `${f.sx(x)},${f.sy(y)}`).join("L")}Z`,
        fill: "#1f5fbf",
        opacity: 0.25,
      },
      f.g,
    );
    P.line(
      f,
      [
        [t0, c.mean - c.max_slope_per_s * (t0 - tc)],
        [tEnd, c.mean - c.max_slope_per_s * (tEnd - tc)],
      ],
      "#b26a00",
      1,
      "5 4",
    );
    P.line(
      f,
      [
        [t0, c.mean + c.max_slope_per_s * (t0 - tc)],
        [tEnd, c.mean + c.max_slope_per_s * (tEnd - tc)],
      ],
      "#b26a00",
      1,
      "5 4",
    );
    P.line(
      f,
      [
        [t0, fit(t0)],
        [tEnd, fit(tEnd)],
      ],
      "#1f5fbf",
      2.2,
    );
    if (m) {
      P.band(f, mStart, mEnd, m.min, m.max, "#7b5ea7", 0.18);
      P.line(
        f,
        [
          [mStart, m.mean],
          [mEnd, m.mean],
        ],
        "#7b5ea7",
        2,
      );
    }
    const ok = (b) => h("span", { class: b ? "pass" : "fail" }, b ? "passed" : "failed");
    return h(
      "div",
      { class: "card evidence-channel" },
      h("h3", {}, name, " ", ok(c.passed)),
      el,
      h(
        "div",
        { class: "legend" },
        h("span", {}, h("i", { style: "background:#1f5fbf" }), "fitted line ± residual std"),
        h("span", {}, h("i", { style: "background:#1b7f3b;opacity:.4" }), "band (criterion)"),
        h("span", {}, h("i", { style: "background:#b26a00" }), "slope limit"),
        h("span", {}, h("i", { style: "background:#7b5ea7" }), "measuring window min..max, mean"),
      ),
      h(
        "table",
        {},
        h(
          "tr",
          {},
          h("th", {}, "test"),
          h("th", { class: "num" }, "value"),
          h("th", { class: "num" }, "limit"),
          h("th", {}, ""),
        ),
        h(
          "tr",
          {},
          h("td", {}, "|slope| (/s)"),
          h("td", { class: "num" }, num(Math.abs(c.slope_per_s), 4)),
          h("td", { class: "num" }, num(c.max_slope_per_s, 4)),
          h("td", {}, ok(c.passed_slope)),
        ),
        h(
          "tr",
          {},
          h("td", {}, "residual std"),
          h("td", { class: "num" }, num(c.residual_std, 4)),
          h("td", { class: "num" }, num(c.band, 4)),
          h("td", {}, ok(c.passed_band)),
        ),
        h(
          "tr",
          {},
          h("td", {}, "R statistic"),
          h("td", { class: "num" }, num(c.r_value, 3)),
          h("td", { class: "num" }, num(st.r_critical, 2)),
          h("td", {}, ok(c.passed_r)),
        ),
      ),
    );
  });
  return h(
    "section",
    { class: "card", id: "evidence", "data-point": p.index },
    h("h2", {}, `Steady-state evidence: point ${p.index}, ${p.label}`),
    h(
      "dl",
      { class: "kv" },
      h("dt", {}, "steady"),
      h("dd", {}, p.steady ? "yes" : "no (measured at the longest dwell)"),
      h("dt", {}, "method"),
      h(
        "dd",
        {},
        `${st.method ?? "–"} over a ${num(w, 2)} s window${st.r_critical != null ? `, R < ${st.r_critical}` : ""}`,
      ),
      h("dt", {}, "decided at"),
      h(
        "dd",
        {},
        `${num(tEnd, 2)} s bench time, ${num(ev.time_to_steady_s ?? p.settle_s, 2)} s after the point started (max dwell ${num(ev.max_dwell_s, 0)} s, ${num(ev.time_saved_s, 1)} s saved)`,
      ),
      h("dt", {}, "measured"),
      h(
        "dd",
        {},
        `${num(p.measure_s, 2)} s window ending at ${num(p.t_end_s, 2)} s: η = ${p.efficiency == null ? "–" : `${num(100 * p.efficiency, 2)} %`}, P mech ${num(p.p_mech_w, 0)} W, P elec ${num(p.p_elec_w, 0)} W`,
      ),
    ),
    plots.length
      ? h("div", { class: "plots" }, plots)
      : h(
          "p",
          { class: "muted" },
          "this point has no steady-state window (it was not a wait-for-steady point)",
        ),
  );
}

// a trace's CSV (header of column names with units, time first) as {column: [values]}
export function parseCsv(text) {
  const [head, ...rows] = text.trim().split("\n");
  const names = head.split(",").map((n) => n.replace(/^"|"$/g, ""));
  const cols = Object.fromEntries(names.map((n) => [n, []]));
  for (const row of rows) {
    row.split(",").forEach((v, k) => cols[names[k]]?.push(v === "" ? NaN : Number(v)));
  }
  return cols;
}
