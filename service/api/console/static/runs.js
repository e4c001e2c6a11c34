// The runs page: start a run (library or file, preview first, clipped points confirmed), the
// queue and the history.

import { load as parseYaml } from "./vendor/js-yaml.min.mjs";
import { ApiError, ENDED, api, canAct, detailText, every } from "./api.js";
import { progressBar, runButtons, thermalProgress, wallEta } from "./controls.js";
import { badge, dur, h, notice, num, put, when } from "./dom.js";

export function startCard(benches, library) {
  const bench = h(
    "select",
    { id: "start-bench" },
    benches.map((b) => h("option", { value: b.id }, `${b.id} (${b.state})`)),
  );
  const lib = h(
    "select",
    { id: "start-library" },
    library.map((l) => h("option", { value: l.name }, l.name)),
  );
  const file = h("input", {
    id: "start-file",
    type: "file",
    accept: ".yaml,.yml,.json,application/json,application/yaml",
  });
  const when_ = h(
    "select",
    { id: "start-when" },
    h("option", { value: "queue" }, "queue behind other runs"),
    h("option", { value: "now" }, "now (refused if the bench is busy)"),
  );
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
        throw new Error(
          `${f.name} is not valid ${/\.json$/i.test(f.name) ? "JSON" : "YAML"}: ${e.message}`,
        );
      }
      return { what: f.name, body: { sequence: doc } };
    }
    return { what: `library ${lib.value}`, body: { library: lib.value } };
  }

  async function preview() {
    put(out, h("p", { class: "muted" }, "previewing…"));
    try {
      source = await chosen();
      const p = await api("/sequences/preview", {
        method: "POST",
        body: { bench: bench.value, ...source.body },
      });
      showPreview(p.preview);
    } catch (e) {
      source = null;
      put(
        out,
        h("p", { class: "error" }, e instanceof ApiError ? detailText(e.detail) : e.message),
      );
    }
  }

  function showPreview(pv) {
    const clipped = pv.clipped || [];
    const confirm = h("input", { type: "checkbox", id: "accept-clipped" });
    const start = h(
      "button",
      { id: "start-run", disabled: clipped.length > 0 || !canAct() || null },
      "Start run",
    );
    confirm.addEventListener("change", () => {
      start.disabled = !confirm.checked || !canAct();
    });
    start.addEventListener("click", () => startRun(clipped.length > 0 && confirm.checked));
    const rows = (pv.points || [])
      .slice(0, 400)
      .map((p) =>
        h(
          "tr",
          {},
          h("td", { class: "num" }, p.index),
          h("td", {}, p.label),
          h("td", {}, p.kind),
          h("td", { class: "num" }, num(p.speed_rpm, 0)),
          h("td", { class: "num" }, num(p.torque_nm, 1)),
          h("td", { class: "num" }, dur(p.start_s)),
          h("td", { class: "num" }, num(p.estimated_s, 1)),
        ),
      );
    put(
      out,
      h(
        "div",
        { class: "preview", "data-points": pv.n_points, "data-clipped": clipped.length },
        h("h3", {}, `Preview: ${pv.name} on ${bench.value}`),
        h(
          "dl",
          { class: "kv" },
          h("dt", {}, "points"),
          h("dd", { id: "preview-points" }, `${pv.n_points} (${pv.n_measured} measured)`),
          h("dt", {}, "clipped points"),
          h("dd", { id: "preview-clipped" }, String(clipped.length)),
          h("dt", {}, "bench time"),
          h(
            "dd",
            { id: "preview-time" },
            `${dur(pv.estimated_s)} estimated${pv.estimate_is_lower_bound ? " (at least)" : ""}`,
          ),
          h("dt", {}, "worst case"),
          h("dd", {}, `${dur(pv.worst_case_s)} (every point waiting its longest for steady state)`),
        ),
        clipped.length
          ? h(
              "div",
              { class: "clipped" },
              h("h3", {}, `${clipped.length} point(s) outside the bench's ratings will not run`),
              h(
                "table",
                {},
                h("tr", {}, h("th", {}, "speed"), h("th", {}, "torque"), h("th", {}, "why")),
                clipped.map((c) =>
                  h(
                    "tr",
                    {},
                    h("td", {}, `${num(c.speed_rpm, 0)} rpm`),
                    h("td", {}, `${num(c.torque_nm, 1)} N m`),
                    h("td", {}, (c.reasons || []).map((r) => r.msg).join("; ")),
                  ),
                ),
              ),
              h(
                "label",
                { class: "confirm" },
                confirm,
                `Run the other ${pv.n_points} points without these ${clipped.length}`,
              ),
            )
          : null,
        h(
          "div",
          { class: "row" },
          start,
          !canAct() ? h("span", { class: "muted" }, "viewers cannot start runs") : null,
        ),
        h(
          "details",
          {},
          h("summary", {}, "points"),
          h(
            "div",
            { class: "scroll" },
            h(
              "table",
              {},
              h(
                "tr",
                {},
                ["#", "label", "kind", "rpm", "N m", "starts at", "est. s"].map((t) =>
                  h("th", {}, t),
                ),
              ),
              rows,
            ),
          ),
        ),
      ),
    );
  }

  // accept_clipped only after the tick: the API refuses clipped points without it (422)
  async function startRun(acceptClipped) {
    if (!source) return;
    const body = { bench: bench.value, start: when_.value, ...source.body };
    if (acceptClipped) body.accept_clipped = true;
    try {
      const run = await api("/runs", { method: "POST", body });
      notice(`run ${run.id} ${run.state}: ${source.what} on ${run.bench_id}`, "good");
      location.hash = `#/runs/${run.id}`;
    } catch (e) {
      const clipped =
        e instanceof ApiError && e.status === 422 && Array.isArray(e.detail)
          ? e.detail.filter((d) => d.type === "point_clipped")
          : [];
      if (clipped.length) {
        // the sequence clips points the preview did not show (the bench changed since?)
        await preview();
        notice(
          `start refused (422): ${clipped.length} point(s) lie outside ${body.bench}'s ratings ` +
            `and were not confirmed; the preview lists them: tick the confirmation to run the ` +
            `others. ${clipped.map((d) => d.msg).join("; ")}`,
          "bad",
        );
        return;
      }
      notice(
        e instanceof ApiError ? `start refused (${e.status}): ${detailText(e.detail)}` : e.message,
        "bad",
      );
    }
  }

  file.addEventListener("change", () => {
    put(out);
    source = null;
  });
  lib.addEventListener("change", () => {
    file.value = "";
    put(out);
    source = null;
  });
  bench.addEventListener("change", () => {
    put(out);
    source = null;
  });
  return h(
    "section",
    { class: "card", id: "start" },
    h("h2", {}, "Start a run"),
    h(
      "div",
      { class: "row" },
      h("label", {}, "bench ", bench),
      h("label", {}, "library ", lib),
      h("label", {}, "or a file ", file),
      h("label", {}, "start ", when_),
      h("button", { id: "preview-button", class: "secondary", onclick: preview }, "Preview"),
    ),
    out,
  );
}

export function runRow(run, refresh) {
  const eta = wallEta(run);
  return h(
    "tr",
    { "data-run": run.id, "data-state": run.state },
    h("td", {}, h("a", { href: `#/runs/${run.id}` }, `#${run.id}`)),
    h("td", {}, run.bench_id),
    h("td", {}, run.sequence_name ?? `sequence ${run.sequence_id}`),
    h(
      "td",
      {},
      badge(run.state),
      run.requested_action
        ? h("span", { class: "muted small" }, ` (${run.requested_action} pending)`)
        : null,
      run.reason ? h("div", { class: "muted small" }, run.reason) : null,
    ),
    h(
      "td",
      {},
      progressBar(run.progress),
      h("span", { class: "small" }, `${run.progress.points_done}/${run.progress.points_total}`),
      thermalProgress(run),
    ),
    h("td", { class: "num" }, dur(run.progress.bench_time_s)),
    h(
      "td",
      { class: "num" },
      run.state === "running" || run.state === "paused"
        ? `${dur(run.progress.eta_bench_s)} bench${eta != null ? ` · ~${dur(eta)} wall` : ""}`
        : "–",
    ),
    h("td", {}, run.created_by ?? "–"),
    h(
      "td",
      { class: "small hide-narrow" },
      when(run.created_at),
      run.ended_at ? h("div", { class: "muted" }, `ended ${when(run.ended_at)}`) : null,
    ),
    h("td", {}, runButtons(run, refresh)),
  );
}

export function runsTable(id) {
  const body = h("tbody");
  const table = h(
    "table",
    { id },
    h(
      "thead",
      {},
      h(
        "tr",
        {},
        [
          "run",
          "bench",
          "sequence",
          "state",
          "progress",
          "bench time",
          "ETA",
          "started by",
          "created",
          "",
        ].map((t, i) => h("th", { class: i === 8 ? "hide-narrow" : null }, t)),
      ),
    ),
    body,
  );
  return { table, body };
}

export async function runsPage(main) {
  const [benches, library] = await Promise.all([api("/benches"), api("/library")]);
  const queue = runsTable("queue");
  const history = runsTable("history");
  const more = h("p", { class: "muted small" });
  put(
    main,
    h("h1", {}, "Runs"),
    startCard(benches, library),
    h("section", { class: "card" }, h("h2", {}, "Queue"), queue.table),
    h("section", { class: "card" }, h("h2", {}, "History"), history.table, more),
  );
  let refresh = null;
  const stop = every(
    1500,
    (refresh = async () => {
      const page = await api("/runs?limit=100");
      const live = page.items.filter((r) => !ENDED.has(r.state) || r.state === "interrupted");
      const done = page.items.filter((r) => ENDED.has(r.state) && r.state !== "interrupted");
      put(
        queue.body,
        ...(live.length
          ? live.reverse().map((r) => runRow(r, refresh))
          : [h("tr", {}, h("td", { colspan: 10, class: "muted" }, "nothing queued or running"))]),
      );
      put(history.body, ...done.map((r) => runRow(r, refresh)));
      more.textContent =
        page.total > page.items.length ? `newest ${page.items.length} of ${page.total} runs` : "";
    }),
  );
  return { stop };
}
