// One run's page: follows its stream, draws its plots, lists its events and points, offers its
// exports.

import { ApiError, ENDED, api, download, every, readStream, trail } from "./api.js";
import { progressBar, runButtons, thermalProgress, wallEta } from "./controls.js";
import { badge, dur, h, notice, num, put, show, svg, when } from "./dom.js";
import { drawMap, drawThermal, drawTraces, evidenceView, parseCsv } from "./runplots.js";

export function runPage(main, runId, pickIndex) {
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
  // the captured traces of step responses (stored with their points), one at a time
  const stepSelect = h("select", { id: "step-select" });
  const stepSvg = svg({ id: "step-plot" });
  const stepCard = h(
    "section",
    { class: "card", id: "step-card", hidden: true },
    h("h2", {}, "Step response"),
    stepSelect,
    stepSvg,
  );
  stepSelect.addEventListener("change", () => showStep(stepSelect.value));
  async function showStep(name) {
    try {
      const r = await api(`/runs/${runId}/traces/${encodeURIComponent(name)}.csv`, { raw: true });
      const c = parseCsv(await r.text());
      const t = c.t_s || Object.values(c)[0] || [];
      const samples = t.map((x, i) => ({
        t: x,
        speed: c.speed_rpm?.[i],
        torque: c.torque_nm?.[i],
      }));
      drawTraces(stepSvg, samples, [], "time from the step (s)");
    } catch (e) {
      notice(`trace ${name}: ${e.message}`, "bad");
    }
  }
  put(
    main,
    head,
    h(
      "div",
      { class: "plots" },
      (mapCard = h(
        "section",
        { class: "card", id: "map-card" },
        h("h2", {}, "Efficiency map"),
        mapSvg,
        h(
          "p",
          { class: "muted small" },
          "click a point for its steady-state evidence; iso-efficiency lines appear once four neighbouring grid points are measured",
        ),
      )),
      h(
        "section",
        { class: "card" },
        h("h2", {}, "Speed and torque"),
        traceSvg,
        h(
          "div",
          { class: "legend" },
          h("span", {}, h("i", { style: "background:#1f5fbf" }), "speed"),
          h("span", {}, h("i", { style: "background:#c2410c" }), "torque"),
          h("span", {}, "dots: point means"),
        ),
      ),
      h(
        "section",
        { class: "card" },
        h("h2", {}, "Temperature rise"),
        thermSvg,
        thermText,
        h(
          "div",
          { class: "legend" },
          h("span", {}, h("i", { style: "background:#e05a47" }), "winding"),
          h("span", {}, h("i", { style: "background:#7b5ea7" }), "housing"),
        ),
      ),
      h(
        "section",
        { class: "card" },
        h("h2", {}, "Events and alarms"),
        h(
          "div",
          { class: "scroll" },
          h(
            "table",
            { id: "events" },
            h(
              "thead",
              {},
              h(
                "tr",
                {},
                ["bench s", "kind", "message"].map((t) => h("th", {}, t)),
              ),
            ),
            eventsBody,
          ),
        ),
      ),
    ),
    stepCard,
    evidenceBox,
    h(
      "section",
      { class: "card" },
      h("h2", {}, "Points"),
      h(
        "div",
        { class: "scroll" },
        h(
          "table",
          { id: "points" },
          h(
            "thead",
            {},
            h(
              "tr",
              {},
              [
                "#",
                "label",
                "speed (rpm)",
                "torque (N m)",
                "η (%)",
                "steady",
                "settle (s)",
                "committed",
              ].map((t) => h("th", {}, t)),
            ),
          ),
          pointsBody,
        ),
      ),
    ),
    h("section", { class: "card" }, h("h2", {}, "Downloads"), downloads),
  );

  let run = null;
  let bench = null;
  const points = new Map();
  const events = new Set(); // ids of the events shown
  const samples = [];
  let prediction = null;
  let trace = null;
  let selected = pickIndex;
  let dirty = true;

  const pick = (index) => {
    selected = index;
    showEvidence();
    dirty = true;
    history.replaceState(null, "", `#/runs/${runId}/point/${index}`);
  };
  function showEvidence() {
    const p = points.get(selected);
    put(evidenceBox, p ? evidenceView(p) : "");
  }

  function drawHead() {
    if (!run) return;
    const p = run.progress;
    const eta = wallEta(run);
    const extra = Object.entries(p).filter(
      ([k]) =>
        ![
          "points_done",
          "points_total",
          "bench_time_s",
          "eta_bench_s",
          "current_label",
          "thermal",
        ].includes(k) && p[k] != null,
    );
    put(
      head,
      h(
        "div",
        { class: "row spread" },
        h(
          "h1",
          {},
          `Run ${run.id}: ${run.sequence_name ?? ""} on `,
          h("a", { href: "#/benches" }, run.bench_id),
          " ",
          badge(run.state),
        ),
        runButtons(run, refreshRun),
      ),
      h(
        "div",
        { class: "row" },
        progressBar(p),
        h("span", { id: "run-progress" }, `${p.points_done} / ${p.points_total} points`),
        h("span", {}, `bench time ${dur(p.bench_time_s)}`),
        h(
          "span",
          {},
          `ETA ${dur(p.eta_bench_s)} bench${eta != null ? ` (~${dur(eta)} wall)` : ""}`,
        ),
        p.current_label ? h("span", { class: "muted" }, `now: ${p.current_label}`) : null,
      ),
      thermalProgress(run),
      extra.length
        ? h(
            "div",
            { class: "small", id: "run-extra" },
            extra.map(([k, v]) => `${k.replace(/_/g, " ")}: ${show(v)}`).join(" · "),
          )
        : null,
      h(
        "div",
        { class: "muted small" },
        `started by ${run.created_by ?? "–"} · created ${when(run.created_at)}`,
        run.started_at ? ` · started ${when(run.started_at)}` : "",
        run.ended_at ? ` · ended ${when(run.ended_at)}` : "",
        run.reason ? ` · ${run.reason}` : "",
        run.requested_action ? ` · ${run.requested_action} pending` : "",
      ),
    );
  }

  function addPoint(p) {
    if (points.has(p.index)) return;
    points.set(p.index, p);
    trail.points.push({
      run: runId,
      index: p.index,
      committed: p.created_at,
      seen: new Date().toISOString(),
    });
    pointsBody.append(
      h(
        "tr",
        { "data-index": p.index, onclick: () => pick(p.index), style: "cursor:pointer" },
        h("td", {}, p.index),
        h("td", {}, p.label),
        h("td", { class: "num" }, num(p.stats?.speed_rpm?.mean, 1)),
        h("td", { class: "num" }, num(p.stats?.torque_nm?.mean, 2)),
        h("td", { class: "num" }, p.efficiency == null ? "–" : num(100 * p.efficiency, 2)),
        h("td", {}, p.steady ? "yes" : "no"),
        h("td", { class: "num" }, num(p.settle_s, 2)),
        h("td", { class: "small" }, when(p.created_at)),
      ),
    );
    if (p.index === selected) showEvidence();
    if (p.kind === "step") loadTraces().catch(() => {}); // its capture is stored with it
    dirty = true;
  }

  function addEvent(e) {
    if (events.has(e.id)) return; // a reopened stream sends the stored events again
    events.add(e.id);
    const th = e.data?.thermal;
    if (th?.prediction?.valid !== false && th?.prediction) prediction = th.prediction;
    const cls = e.kind === "limit_alarm" || e.kind === "fault" ? "alarm" : "";
    eventsBody.prepend(
      h(
        "tr",
        { class: cls, "data-kind": e.kind },
        h("td", { class: "num" }, num(e.t_s, 1)),
        h("td", {}, e.kind),
        h("td", {}, e.message),
      ),
    );
    if (th) {
      thermText.textContent =
        `gradients ${num(th.gradient_1_k_per_h, 2)} / ${num(th.gradient_2_k_per_h, 2)} K/h (limit ${th.max_gradient_k_per_h} K/h)` +
        (th.prediction
          ? ` · predicted final ${num(th.prediction.final_c, 2)} ± ${num(th.prediction.uncertainty_k, 2)} °C (${th.prediction.model})`
          : "");
    }
    dirty = true;
  }

  // a thermal hold in progress: its prediction on the plot, its numbers under it
  function showThermal(t) {
    if (!t) return;
    if (t.prediction_valid && t.predicted_final_c != null && !trace) {
      prediction = { final_c: t.predicted_final_c, uncertainty_k: t.prediction_uncertainty_k };
    }
    dirty = true;
    put(thermText, thermalProgress(run));
  }

  function drawDownloads() {
    const items = [
      ["efficiency-map.csv", `run-${runId}-efficiency-map.csv`],
      ["efficiency-map.png", `run-${runId}-efficiency-map.png`],
      ["points", `run-${runId}-points.json`],
      ["events", `run-${runId}-events.json`],
      ["traces", `run-${runId}-traces.json`],
    ];
    const buttons = items.map(([path, name]) =>
      h(
        "button",
        {
          class: "secondary",
          "data-download": path,
          onclick: () => download(`/runs/${runId}/${path}`, name),
        },
        name,
      ),
    );
    if (bench?.kind === "can")
      buttons.push(
        h(
          "button",
          {
            class: "secondary",
            "data-download": "can-log",
            onclick: () => download(`/runs/${runId}/can-log`, `run-${runId}-can.blf`),
          },
          "raw CAN log (BLF)",
        ),
      );
    return buttons;
  }

  async function loadTraces() {
    const traces = await api(`/runs/${runId}/traces`);
    put(
      downloads,
      ...drawDownloads(),
      ...traces.map((t) =>
        h(
          "button",
          {
            class: "secondary",
            "data-download": `traces/${t.name}.csv`,
            onclick: () =>
              download(
                `/runs/${runId}/traces/${encodeURIComponent(t.name)}.csv`,
                `run-${runId}-${t.name}.csv`,
              ),
          },
          `trace ${t.name}.csv`,
        ),
      ),
    );
    const steps = traces.filter((t) => t.column_names.includes("speed_rpm"));
    if (steps.length && stepSelect.options.length !== steps.length) {
      const keep = stepSelect.value;
      put(stepSelect, ...steps.map((t) => h("option", { value: t.name }, t.name)));
      stepCard.hidden = false;
      if (keep) stepSelect.value = keep;
      showStep(stepSelect.value);
    }
    const thermal = traces.find((t) => t.name.startsWith("thermal"));
    if (thermal) {
      const r = await api(`/runs/${runId}/traces/${encodeURIComponent(thermal.name)}.csv`, {
        raw: true,
      });
      const rows = (await r.text())
        .trim()
        .split("\n")
        .slice(1)
        .map((l) => l.split(",").map(Number));
      trace = rows.map((c) => [c[0], c[1]]);
      if (thermal.metrics?.prediction) prediction = thermal.metrics.prediction;
      dirty = true;
    }
  }

  async function refreshRun() {
    run = await api(`/runs/${runId}`);
    showThermal(run.progress.thermal);
    drawHead();
  }

  function redraw() {
    if (ctl.signal.aborted) return;
    if (dirty) {
      dirty = false;
      const pts = [...points.values()];
      drawMap(mapSvg, pts, bench?.ratings, selected, pick);
      // a run without map points (a temperature rise, a step response) needs no map
      // (nor does a thermal hold before its first point)
      mapCard.hidden = pts.length
        ? !pts.some((p) => p.kind === "map" || p.kind === "reference")
        : run?.progress?.thermal != null;
      drawTraces(traceSvg, samples, pts);
      drawThermal(thermSvg, samples, pts, trace, prediction, bench?.ratings);
    }
    requestAnimationFrame(redraw);
  }

  async function follow() {
    while (!ctl.signal.aborted) {
      try {
        await readStream(
          `/runs/${runId}/stream`,
          (type, data) => {
            if (type === "point") addPoint(data);
            else if (type === "event") addEvent(data);
            else if (type === "progress" && run) {
              run = { ...run, progress: { ...run.progress, ...data } };
              showThermal(run.progress.thermal);
              drawHead();
            } else if (type === "state" && run) {
              const was = run.state;
              run = { ...run, state: data.state, reason: data.reason };
              drawHead();
              if (was !== data.state) refreshRun().catch(() => {});
            }
          },
          ctl.signal,
        );
      } catch (e) {
        if (ctl.signal.aborted) return;
        if (e instanceof ApiError && e.status === 404) {
          notice(`run ${runId} not found`, "bad");
          return;
        }
      }
      await refreshRun().catch(() => {});
      if (run && ENDED.has(run.state)) {
        await loadTraces().catch(() => {});
        return;
      }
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
    stops.push(
      every(500, async () => {
        if (run && ENDED.has(run.state)) return;
        bench = await api(`/benches/${encodeURIComponent(run.bench_id)}`);
        if (bench.current_run_id !== runId || bench.last_sample_t_s == null) return;
        const s = bench.last_sample;
        const t = bench.last_sample_t_s;
        if (samples.length && t <= samples[samples.length - 1].t) return;
        samples.push({
          t,
          speed: s.speed_rpm,
          torque: s.torque_nm,
          winding: s.winding_temp_c,
          housing: s.housing_temp_c,
        });
        if (samples.length > 5000) samples.splice(0, 1000);
        dirty = true;
      }),
    );
  })().catch((e) => notice(e.message, "bad"));
  return {
    stop: () => {
      ctl.abort();
      stops.forEach((s) => s());
    },
  };
}
