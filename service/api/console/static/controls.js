// Run control and progress, shared by the runs list and the run page.

import { ApiError, ENDED, TERMINAL, api, canAct, detailText, me } from "./api.js";
import { dur, h, notice, num } from "./dom.js";

export async function act(run, action) {
  const reason = `${action} from the console by ${me.name}`;
  try {
    const row = await api(`/runs/${run.id}/${action}`, { method: "POST", body: { reason } });
    const text =
      action === "abort" && ENDED.has(row.state)
        ? `run ${run.id} had already ended (${row.state}): nothing to abort`
        : `run ${run.id}: ${action} requested`;
    notice(text, "good");
    return row;
  } catch (e) {
    notice(
      e instanceof ApiError
        ? `${action} refused (${e.status}): ${detailText(e.detail)}`
        : e.message,
      "bad",
    );
    return null;
  }
}

export function runButtons(run, after = () => {}) {
  if (!canAct()) return h("span", { class: "muted small" }, "read only");
  const s = run.state;
  const b = (action, text, cls = "secondary") =>
    h(
      "button",
      {
        class: cls,
        "data-action": action,
        onclick: async (ev) => {
          ev.stopPropagation();
          await act(run, action);
          after();
        },
      },
      text,
    );
  return h(
    "span",
    { class: "row" },
    s === "running" && b("pause", "Pause"),
    (s === "paused" || s === "interrupted") && b("resume", "Resume"),
    (s === "running" || s === "paused") && b("stop", "Stop after point"),
    !TERMINAL.has(s) && b("abort", "Abort", "danger"),
  );
}

// bench time per wall second, from what the console has seen of a run: for a wall-clock ETA
export const paceSeen = new Map();
export function wallEta(run) {
  const p = run.progress;
  const now = Date.now() / 1000;
  const seen = paceSeen.get(run.id);
  if (!seen || p.bench_time_s < seen.bench) {
    paceSeen.set(run.id, { wall: now, bench: p.bench_time_s });
    return null;
  }
  const rate = (p.bench_time_s - seen.bench) / Math.max(1e-3, now - seen.wall);
  if (run.state !== "running" || p.eta_bench_s == null || !(rate > 0) || now - seen.wall < 2)
    return null;
  return p.eta_bench_s / rate;
}

export function progressBar(p) {
  const pct = p.points_total ? (100 * p.points_done) / p.points_total : 0;
  return h(
    "div",
    { class: "progress", title: `${p.points_done} / ${p.points_total}` },
    h("div", { style: `width:${pct.toFixed(1)}%` }),
  );
}

// a thermal hold in progress (`progress.thermal`): the temperature, the current gradient against
// its limit (the IEC fit over the last interval once one has passed, before that the fitted
// model's slope), the predicted final temperature and the ETA to equilibrium in bench time; null
// outside a hold and once the run has ended (an aborted run keeps its last progress)
export function thermalProgress(run) {
  const t = run.progress.thermal;
  if (!t || ENDED.has(run.state)) return null;
  const valid = t.prediction_valid && t.predicted_final_c != null;
  const iec = t.gradient_k_per_h != null;
  const gradient = iec ? t.gradient_k_per_h : t.model_gradient_k_per_h;
  const parts = [
    `thermal hold (${t.channel}): ${num(t.temp_c, 1)} °C after ${dur(t.elapsed_s)}`,
    gradient == null
      ? `gradient – (limit ${t.max_gradient_k_per_h} K/h)`
      : `gradient ${num(gradient, 2)} K/h ${iec ? "over the last interval" : "from the model"} (limit ${t.max_gradient_k_per_h} K/h)`,
    valid
      ? `predicted final ${num(t.predicted_final_c, 1)} ± ${num(t.prediction_uncertainty_k, 1)} °C`
      : "predicted final: not yet",
    t.equilibrium
      ? "equilibrium reached"
      : `equilibrium in ${t.eta_equilibrium_s == null ? "–" : dur(t.eta_equilibrium_s)} bench`,
  ];
  return h(
    "div",
    {
      class: "small thermal",
      "data-thermal": t.channel,
      "data-temp": t.temp_c ?? "",
      "data-gradient": gradient ?? "",
      "data-predicted": valid ? t.predicted_final_c : "",
      "data-eta": t.eta_equilibrium_s ?? "",
    },
    parts.join(" · "),
  );
}
