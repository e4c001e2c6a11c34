// The benches page: state, owner, ratings, last sample and trend, alarms, STOP.

import { ApiError, api, canAct, every, me } from "./api.js";
import { badge, h, notice, num, put, svg, when } from "./dom.js";
import * as P from "./plot.js";

export const CHANNELS = [
  ["speed_rpm", "speed", "rpm", 0],
  ["torque_nm", "torque", "N m", 2],
  ["p_mech_w", "shaft power", "W", 0],
  ["p_elec_w", "DC power", "W", 0],
  ["winding_temp_c", "winding", "°C", 1],
  ["housing_temp_c", "housing", "°C", 1],
  ["speed_cmd_rpm", "speed command", "rpm", 0],
  ["drive_torque_cmd_nm", "torque command", "N m", 2],
  ["dc_voltage_v", "DC voltage", "V", 1],
  ["dc_current_a", "DC current", "A", 2],
];

export function derived(sample) {
  const s = { ...(sample || {}) };
  if (s.p_mech_w == null && s.torque_nm != null && s.speed_rpm != null) {
    s.p_mech_w = (s.torque_nm * s.speed_rpm * Math.PI) / 30;
  }
  if (s.p_elec_w == null && s.dc_voltage_v != null && s.dc_current_a != null) {
    s.p_elec_w = s.dc_voltage_v * s.dc_current_a;
  }
  return s;
}

export async function stopBench(bench) {
  const reason = `STOP pressed in the console by ${me.name}`;
  try {
    await api(`/benches/${encodeURIComponent(bench.id)}/stop`, {
      method: "POST",
      body: { reason },
    });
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
      notice(
        `${missing} No run is executing on ${bench.id}, so there was nothing to abort.`,
        "bad",
      );
      return;
    }
    try {
      await api(`/runs/${run}/abort`, { method: "POST", body: { reason } });
      notice(
        `${missing} Run ${run} on ${bench.id} was aborted instead: the bench is brought to a safe stop.`,
        "bad",
      );
    } catch (e2) {
      notice(`${missing} Aborting run ${run} failed too: ${e2.message}`, "bad");
    }
  }
}

export function benchCard(id) {
  const state = h("span");
  const stop = h("button", { class: "stop", "data-stop": id, hidden: !canAct() || null }, "STOP");
  const owner = h("div", { class: "muted small" });
  const values = h("div", { class: "values" });
  const run = h("div", { class: "small" });
  const alarms = h("div", { class: "small" });
  const ratings = h("div", { class: "small muted" });
  const speedPlot = svg();
  const torquePlot = svg();
  const root = h(
    "section",
    { class: "card bench", "data-bench": id },
    h("div", { class: "row spread" }, h("h2", {}, id, " ", state), stop),
    owner,
    values,
    h(
      "div",
      { class: "row" },
      h("div", { style: "flex:1;min-width:240px" }, speedPlot),
      h("div", { style: "flex:1;min-width:240px" }, torquePlot),
    ),
    run,
    alarms,
    ratings,
  );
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
    put(
      values,
      ...CHANNELS.filter(([k]) => k in s).map(([k, name, unit, d]) =>
        h(
          "div",
          { class: "value", "data-channel": k },
          h("b", {}, num(s[k], d)),
          h("span", {}, `${name} (${unit})`),
        ),
      ),
      b.last_sample
        ? null
        : h(
            "span",
            { class: "muted small" },
            "no sample yet (the bench has not run since its owner started)",
          ),
    );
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
    const stopText = b.last_stop
      ? ` · last safe stop ${when(b.last_stop.at)}${b.last_stop.reason ? ` (${b.last_stop.reason})` : ""}`
      : "";
    const latest = (await api(`/runs?bench=${encodeURIComponent(b.id)}&limit=1`)).items[0] || null;
    if (latest?.id !== lastRun?.id) {
      alarmRows = [];
      afterEvent = 0;
    }
    lastRun = latest;
    put(
      run,
      latest
        ? h(
            "span",
            {},
            b.current_run_id ? "executing " : "last run ",
            h(
              "a",
              { href: `#/runs/${latest.id}` },
              `run ${latest.id} ${latest.sequence_name ?? ""}`,
            ),
            " ",
            badge(latest.state),
            ` ${latest.progress.points_done}/${latest.progress.points_total} points${stopText}`,
          )
        : h("span", { class: "muted" }, `no runs yet${stopText}`),
    );
    if (latest) {
      const kinds = "kind=limit_alarm&kind=limit_warning&kind=fault";
      const fresh = await api(`/runs/${latest.id}/events?${kinds}&after_id=${afterEvent}`);
      for (const e of fresh) {
        afterEvent = Math.max(afterEvent, e.id);
        alarmRows.push(e);
      }
    }
    const bad = alarmRows.filter((e) => e.kind !== "limit_warning");
    const warn = alarmRows.filter((e) => e.kind === "limit_warning");
    put(
      alarms,
      bad.length
        ? h(
            "div",
            { class: "alarm", "data-alarms": bad.length },
            `alarm (run ${lastRun.id}): `,
            bad[bad.length - 1].message,
          )
        : h("div", { class: "muted" }, "no active alarm"),
      warn.length
        ? h(
            "div",
            { class: "muted" },
            `${warn.length} warning(s), last: ${warn[warn.length - 1].message}`,
          )
        : null,
    );
  }
  return { root, update };
}

export function drawTrend(el, history, k, kcmd, ylabel, rating) {
  const ys = history.map((r) => r[k]).concat(history.map((r) => r[kcmd]));
  const xs = history.map((r) => r[0]);
  const f = P.frame(el, {
    width: 420,
    height: 200,
    x: P.extent(xs, null, null, 0),
    y: P.extent(ys.concat([0]), null, null, 0.1),
    xlabel: "bench time (s)",
    ylabel,
    xticks: 5,
  });
  P.line(
    f,
    history.map((r) => [r[0], r[kcmd]]),
    "#9aa5b5",
    1.2,
    "4 3",
  );
  P.line(
    f,
    history.map((r) => [r[0], r[k]]),
    k === 1 ? "#1f5fbf" : "#c2410c",
    2,
  );
  if (rating)
    P.line(
      f,
      [
        [xs[0], rating],
        [xs[xs.length - 1], rating],
      ],
      "#b3261e",
      1,
      "2 4",
    );
}

export function benchesPage(main) {
  const grid = h("div", { class: "grid", id: "benches" });
  put(main, h("h1", {}, "Benches"), grid);
  const cards = new Map();
  const stop = every(1000, async () => {
    const benches = await api("/benches");
    for (const b of benches) {
      if (!cards.has(b.id)) {
        const c = benchCard(b.id);
        cards.set(b.id, c);
        grid.append(c.root);
      }
      await cards.get(b.id).update(b);
    }
  });
  return { stop };
}
