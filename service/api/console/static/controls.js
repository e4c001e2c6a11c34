// Run control and progress, shared by the runs list and the run page.

import { ApiError, ENDED, TERMINAL, api, canAct, detailText, me } from "./api.js";
import { h, notice } from "./dom.js";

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
