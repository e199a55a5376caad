// A calibration job stage by stage, from GET /jobs/{id}/campaign (the campaign file: the
// live checkpoint while it runs). Every stage present is shown: its runs (responses against
// the target), its per-factor outputs, scalars, and charts where the stage has them.
import { FINAL, api, clear, duration, el, errorBanner, jobIdFromPath, kvTable, num, poll, progressBar, start,
         stateBadge, valueNode, when } from "./common.js";
import { COLOURS, xyChart } from "./charts.js";

const POLL_MS = 5000;
const pm = (v, sd) => (sd === null || sd === undefined ? num(v) : `${num(v)} ± ${num(sd)}`);
const isScalar = (v) => v === null || ["number", "string", "boolean"].includes(typeof v);

start("", async (main) => {
  const id = jobIdFromPath();
  if (!id) { clear(main, errorBanner("not a job id")); return; }
  const head = el("div", { class: "card", id: "campaign-head" });
  const body = el("div", { id: "campaign-stages" });
  const message = el("div");
  clear(main, message, head, body);
  let lastKey = null;

  function factorTable(campaign) {
    const final = campaign.final || {};
    const optimum = final.factors || {};
    const rows = (campaign.config.factors || []).map((f) => el("tr", {},
      el("td", { class: "mono" }, f.name), el("td", {}, f.description || ""), el("td", { class: "num" }, num(f.low)),
      el("td", { class: "num" }, num(f.high)), el("td", {}, f.unit || ""),
      el("td", { class: "num" }, f.name in optimum ? num(optimum[f.name]) : ""),
      el("td", {}, (final.selected_factors || []).includes(f.name) ? "selected" : "")));
    return el("table", { class: "data small", id: "factor-table" },
      el("thead", {}, el("tr", {}, ["factor", "meaning", "low", "high", "unit", "optimum", ""].map((h) => el("th", {}, h)))),
      el("tbody", {}, rows));
  }

  function perFactor(outputs, factorNames) {
    // outputs whose value is {factor: scalar}: one table, a row per factor
    const cols = Object.entries(outputs || {}).filter(([, v]) => v && typeof v === "object" && !Array.isArray(v)
      && Object.keys(v).length && Object.keys(v).every((k) => factorNames.includes(k)) && Object.values(v).every(isScalar));
    if (!cols.length) return [null, new Set()];
    const names = factorNames.filter((f) => cols.some(([, v]) => f in v));
    const table = el("table", { class: "data small" },
      el("thead", {}, el("tr", {}, el("th", {}, "factor"), cols.map(([k]) => el("th", { class: "num" }, k)))),
      el("tbody", {}, names.map((f) => el("tr", {}, el("td", { class: "mono" }, f),
        cols.map(([, v]) => el("td", { class: "num" }, f in v ? valueNode(v[f]) : ""))))));
    return [table, new Set(cols.map(([k]) => k))];
  }

  function stageCard(stage, campaign) {
    const factorNames = (campaign.config.factors || []).map((f) => f.name);
    const target = campaign.config.target;
    const card = el("div", { class: "card stage-card", id: `stage-${stage.name}`, dataset: { stage: stage.name } });
    const runs = stage.runs || [];
    const counts = stage.runs_total ? ` · runs ${stage.runs_done}/${stage.runs_total}` +
      (stage.runs_failed ? `, ${stage.runs_failed} failed` : "") : "";
    card.append(el("div", { class: "row" }, el("h2", { style: "margin:0" }, stage.name),
                   el("span", { class: "muted" }, stage.kind), stateBadge(stage.complete ? "done" : "running"),
                   el("span", { class: "muted small" }, (stage.complete ? "complete" : "in progress") + counts)));
    const charts = el("div", { class: "grid2" });
    card.append(charts);
    // the runs' responses against the target
    const valued = runs.map((r, i) => [i, r.value]).filter(([, v]) => typeof v === "number");
    if (valued.length) {
      xyChart(charts, { title: "responses of the runs", xLabel: "run", yLabel: "response",
        lines: [{ label: "run response", x: valued.map((p) => p[0]), y: valued.map((p) => p[1]), colour: COLOURS[0], line: false, points: true },
                { label: `target ${num(target)}`, x: [0, Math.max(1, runs.length - 1)], y: [target, target], colour: COLOURS[1], dash: [6, 4] }],
        height: 240 });
    }
    const out = stage.outputs || {};
    const arrays = stage.arrays || {};
    if (Array.isArray(out.level_means) && out.level_means.every((v) => typeof v === "number" || v === null)) {
      const x = out.level_means.map((_, i) => i);
      xyChart(charts, { title: "steepest ascent: mean response per level", xLabel: "level", yLabel: "mean response",
        lines: [{ label: "level mean", x, y: out.level_means, colour: COLOURS[0], points: true },
                { label: "target", x: [0, Math.max(1, x.length - 1)], y: [target, target], colour: COLOURS[1], dash: [6, 4] }],
        height: 240 });
    }
    if (Array.isArray(arrays.y) && Array.isArray(arrays.predicted_train) && Array.isArray(arrays.train_index)) {
      const lines = [];
      const pairs = (idx, pred) => idx.map((k, i) => [arrays.y[k], pred[i]]).filter(([a, b]) => typeof a === "number" && typeof b === "number");
      const train = pairs(arrays.train_index, arrays.predicted_train);
      const test = Array.isArray(arrays.test_index) && Array.isArray(arrays.predicted_test) ? pairs(arrays.test_index, arrays.predicted_test) : [];
      const all = train.concat(test).flat();
      lines.push({ label: "train", x: train.map((p) => p[0]), y: train.map((p) => p[1]), colour: COLOURS[0], line: false, points: true });
      if (test.length) lines.push({ label: "test", x: test.map((p) => p[0]), y: test.map((p) => p[1]), colour: COLOURS[3], line: false, points: true, fill: COLOURS[3] });
      if (all.length) lines.push({ label: "predicted = simulated", x: [Math.min(...all), Math.max(...all)], y: [Math.min(...all), Math.max(...all)], colour: "#9aa3ab", width: 1 });
      xyChart(charts, { title: "surrogate: predicted vs simulated", xLabel: "simulated response", yLabel: "surrogate prediction", lines, height: 240 });
    }
    if (Array.isArray(arrays.best_per_generation) && Array.isArray(arrays.best_per_generation[0])) {
      const gens = arrays.best_per_generation[0].map((_, i) => i);
      xyChart(charts, { title: "genetic algorithm: best objective per generation", xLabel: "generation", yLabel: "best objective",
        lines: arrays.best_per_generation.map((row, r) => ({ label: `restart ${r + 1}`, x: gens, y: row, colour: COLOURS[r % COLOURS.length] })),
        height: 240 });
    }
    if (!charts.childElementCount) charts.remove();
    // outputs: per-factor table, scalars, the rest as JSON
    const [table, used] = perFactor(out, factorNames);
    if (table) card.append(el("h3", {}, "per factor"), table);
    const scalars = Object.fromEntries(Object.entries(out).filter(([k, v]) => !used.has(k) && isScalar(v)));
    if (Object.keys(scalars).length) card.append(el("h3", {}, "outputs"), kvTable(scalars));
    const rest = Object.fromEntries(Object.entries(out).filter(([k, v]) => !used.has(k) && !isScalar(v)));
    if (Object.keys(rest).length) card.append(el("h3", {}, "more outputs"), kvTable(rest));
    if (runs.length) {
      const keys = factorNames.filter((f) => runs.some((r) => r.factors && f in r.factors));
      card.append(el("details", {}, el("summary", {}, `${runs.length} runs`),
        el("table", { class: "data small" },
          el("thead", {}, el("tr", {}, ["run", "status", "replicate", ...keys, "response", "time", "attempts", "error"]
            .map((h) => el("th", {}, h)))),
          el("tbody", {}, runs.map((r) => el("tr", {}, el("td", { class: "mono" }, r.run_id), el("td", {}, r.status),
            el("td", { class: "num" }, num(r.replicate)), keys.map((f) => el("td", { class: "num" }, num((r.factors || {})[f]))),
            el("td", { class: "num" }, num(r.value)), el("td", { class: "num" }, duration(r.elapsed_s)),
            el("td", { class: "num" }, num(r.attempts)), el("td", { class: "small" }, r.error || "")))))));
    }
    return card;
  }

  function render(job, campaign) {
    const final = campaign.final;
    const pipeline = el("div", { class: "row small", id: "stage-pipeline" }, campaign.stages.map((s, i) => [
      i ? el("span", { class: "muted" }, "→") : null,
      el("a", { href: `#stage-${s.name}` }, stateBadge(s.complete ? "done" : "running"), " ", s.name)]));
    clear(head,
      el("div", { class: "row" }, el("h1", { style: "margin:0" }, "calibration ", el("span", { class: "mono" }, id)),
         stateBadge(job.state), el("span", { style: "flex:1" }), el("a", { href: `/job/${id}` }, "job page")),
      el("div", { style: "margin:10px 0" }, progressBar(job)),
      el("p", { class: "muted small" }, `read from the campaign's ${campaign.source === "result" ? "result file" : "live checkpoint"}; ` +
        `campaign ${campaign.status || "?"}, created ${when(campaign.created_utc)}`),
      kvTable({ target: campaign.config.target, response: campaign.config.response_name, fidelity: campaign.config.fidelity,
                seed: campaign.config.seed, runs: `${campaign.runs_done} of ${campaign.runs_total}`,
                "campaign wall time": duration(campaign.wall_time_s),
                ...(final ? { "verified response": pm(final.measured_mean, final.measured_sd),
                              "predicted": pm(final.predicted, final.prediction_spread),
                              "abs error": final.abs_error, "within tolerance": final.within_tolerance } : {}) }),
      el("h3", {}, "factors"), factorTable(campaign), el("h3", {}, "stages"), pipeline);
    clear(body, campaign.stages.map((s) => stageCard(s, campaign)));
    body.dataset.ready = "1";
  }

  poll(async () => {
    let job;
    try { job = await api(`/jobs/${id}`); } catch (e) { clear(message, errorBanner(e.message)); return false; }
    let campaign;
    try {
      campaign = await api(`/jobs/${id}/campaign`);
    } catch (e) {
      clear(head, el("div", { class: "row" }, el("h1", { style: "margin:0" }, `${job.kind} `, el("span", { class: "mono" }, id)),
                     stateBadge(job.state)), el("div", { style: "margin:10px 0" }, progressBar(job)));
      clear(message, el("div", { class: "banner info", id: "no-campaign" }, e.message));
      return e.status === 409 && !FINAL.includes(job.state);
    }
    message.replaceChildren();
    const key = JSON.stringify([job.state, job.progress, campaign.runs_done, campaign.stages.map((s) => [s.name, s.complete, s.runs_done])]);
    if (key !== lastKey) { render(job, campaign); lastKey = key; }
    return !FINAL.includes(job.state);
  }, POLL_MS);
});
