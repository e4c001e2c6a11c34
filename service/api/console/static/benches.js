// The benches page: state, owner, ratings, last sample and trend, alarms, STOP.

import { ApiError, api, canAct, detailText, every, me } from "./api.js";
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

// STOP: the bench-level stop (every service that serves this console has it). The answer comes
// before the bench has moved; the card then shows the request pending and, once the bench's
// worker has recorded it, the last safe stop with the sample read after it.
export async function stopBench(bench) {
  const reason = `STOP pressed in the console by ${me.name}`;
  try {
    const answer = await api(`/benches/${encodeURIComponent(bench.id)}/stop`, {
      method: "POST",
      body: { reason },
    });
    notice(answer.outcome, "good");
    return answer;
  } catch (e) {
    notice(
      e instanceof ApiError
        ? `STOP of ${bench.id} refused (${e.status}): ${detailText(e.detail)}`
        : `STOP of ${bench.id} failed: ${e.message}`,
      "bad",
    );
    return null;
  }
}

// what the last STOP answered, the request while it is pending, then the bench's last safe stop
export function stopStatus(b, answer) {
  const req = b.stop_request;
  const last = b.last_stop;
  const s = last?.sample || {};
  return [
    answer
      ? h(
          "div",
          {
            "data-stop-outcome": answer.request.number,
            "data-aborted": answer.aborted_run_ids.join(","),
          },
          answer.aborted_run_ids.length
            ? `STOP #${answer.request.number} aborted run(s) ${answer.aborted_run_ids.join(", ")}`
            : `STOP #${answer.request.number}: no run to abort`,
        )
      : null,
    req?.pending
      ? h(
          "div",
          { class: "alarm", "data-stop-pending": req.number },
          `STOP #${req.number} by ${req.by ?? "–"} at ${when(req.at)}: pending, the bench's worker has not yet brought it to rest`,
        )
      : null,
    last
      ? h(
          "div",
          {
            "data-last-stop": last.at,
            "data-speed": s.speed_rpm ?? "",
            "data-torque": s.torque_nm ?? "",
          },
          `last safe stop ${when(last.at)}${last.reason ? ` (${last.reason})` : ""}`,
          last.sample
            ? `: after it ${num(s.speed_rpm, 1)} rpm, ${num(s.torque_nm, 2)} N m` +
                ` (commands ${num(s.speed_cmd_rpm, 0)} rpm, ${num(s.drive_torque_cmd_nm, 2)} N m)` +
                (last.sample_t_s != null ? ` at bench time ${num(last.sample_t_s, 1)} s` : "")
            : "",
        )
      : h("div", { class: "muted" }, "no safe stop recorded yet"),
  ];
}

export function benchCard(id) {
  const state = h("span");
  const stop = h("button", { class: "stop", "data-stop": id, hidden: !canAct() || null }, "STOP");
  const owner = h("div", { class: "muted small" });
  const values = h("div", { class: "values" });
  const run = h("div", { class: "small" });
  const alarms = h("div", { class: "small" });
  const stopped = h("div", { class: "small", "data-stop-status": id });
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
    stopped,
    alarms,
    ratings,
  );
  const history = [];
  let current = null;
  let lastRun = null;
  let alarmRows = [];
  let afterEvent = 0;
  let answer = null; // the answer to this page's last STOP of the bench
  stop.addEventListener("click", async () => {
    answer = (await stopBench(current)) ?? answer;
    if (current) put(stopped, ...stopStatus(current, answer));
  });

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
    put(stopped, ...stopStatus(b, answer));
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
            ` ${latest.progress.points_done}/${latest.progress.points_total} points`,
          )
        : h("span", { class: "muted" }, "no runs yet"),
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
