// One job: state and progress (polled every 2 s until it ends), the tail of its log (also
// refreshed while it runs), its spec, result fields, files (PNG inline, HDF5/XDMF to
// download), hole profiles and, for a diagnosis, its residual map and gap-closure bars.
import { FINAL, api, apiText, blobUrl, clear, downloadLink, duration, el, errorBanner, fileSize, jobIdFromPath,
         kvTable, num, poll, progressBar, start, stateBadge, valueNode, when } from "./common.js";
import { COLOURS, barsChart, byDepth, cellMap, observationCharts, profileChart } from "./charts.js";

const POLL_MS = 2000;
const PROFILE_KINDS = ["press", "press-grid", "diagnosis"];
const LOG_TAILS = [200, 1000, 10000];

start("", async (main) => {
  const id = jobIdFromPath();
  if (!id) {
    clear(main, errorBanner("not a job id: " + location.pathname.split("/")[2]));
    return;
  }
  const head = el("div", { class: "card", id: "job-head" });
  const logBox = el("pre", { class: "log", id: "job-log" }, "");
  const logTail = el("select", { id: "log-tail", "aria-label": "lines of the log" },
                     LOG_TAILS.map((n) => el("option", { value: n }, `last ${n} lines`)));
  const logNote = el("span", { class: "muted small", id: "log-note" });
  const specBox = el("div", { id: "job-spec" });
  const resultBox = el("div", { id: "job-result" }, el("p", { class: "muted" }, "no result yet"));
  const profilesBox = el("div", { id: "job-profiles" });
  const diagnosisBox = el("div", { id: "job-diagnosis" });
  const filesBox = el("div", { id: "job-files" }, el("p", { class: "muted" }, "no files yet"));
  const message = el("div");
  clear(main, message, head,
        el("div", { class: "grid2" },
           el("div", { class: "card" }, el("h2", {}, "Spec"), specBox),
           el("div", { class: "card", id: "log-card" },
              el("div", { class: "row" }, el("h2", { style: "margin:0" }, "Log"), logTail, logNote),
              el("p", { class: "muted small" }, "The job's log (GET /jobs/{id}/log): when it was queued and claimed, its " +
                "progress messages (about one a second), retries, and how it ended. Times are this browser's."), logBox)),
        el("div", { class: "card" }, el("h2", {}, "Result"), resultBox),
        el("div", { class: "card hidden", id: "profiles-card" }, el("h2", {}, "Profiles: simulated vs measured"), profilesBox),
        el("div", { class: "card hidden", id: "diagnosis-card" }, el("h2", {}, "Diagnosis: where the gap is, and what closes it"),
           diagnosisBox),
        el("div", { class: "card" }, el("h2", {}, "Files"), filesBox));

  // the log's tail: its UTC stamps shown in local time, the view kept at the end when it was there
  const STAMP = /^(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(?:\.\d+)?Z) (.*)$/;
  async function loadLog() {
    const n = Number(logTail.value);
    const text = await apiText(`/jobs/${id}/log?tail=${n}`);
    const lines = text.split("\n").filter((l) => l);
    const atEnd = logBox.scrollTop + logBox.clientHeight >= logBox.scrollHeight - 4;
    logBox.replaceChildren(...lines.map((line) => {
      const m = STAMP.exec(line);
      return el("div", { class: "log-line" }, m ? [el("span", { class: "muted" }, when(m[1]).slice(11)), " ", m[2]] : line);
    }));
    if (!lines.length) logBox.append(el("span", { class: "muted" }, "no log lines"));
    logNote.textContent = lines.length >= n ? `the last ${n} lines` : `${lines.length} lines`;
    if (atEnd) logBox.scrollTop = logBox.scrollHeight;
    logBox.dataset.lines = String(lines.length);
  }
  logTail.addEventListener("change", () => loadLog().catch((e) => clear(logBox, errorBanner(e.message))));

  let shownSpec = false, finished = false;
  function renderHead(job) {
    const t = job.timings;
    const active = !FINAL.includes(job.state);
    const cancel = active ? el("button", { type: "button", class: "danger", id: "cancel-job", disabled: job.cancel_requested },
                               job.cancel_requested ? "cancelling…" : "Cancel") : null;
    if (cancel) cancel.addEventListener("click", async () => {
      cancel.disabled = true;
      try { await api(`/jobs/${id}/cancel`, { method: "POST" }); } catch (e) { clear(message, errorBanner(e.message)); }
    });
    const again = el("a", { href: "/submit?" + new URLSearchParams({ spec: JSON.stringify(job.spec) }) }, "submit again…");
    const extra = [];
    if (job.kind === "calibration") extra.push(el("a", { href: `/campaign/${id}`, id: "campaign-link" }, "campaign stage by stage"));
    if (["press", "press-grid", "aor"].includes(job.kind)) extra.push(el("a", { href: `/compare?ids=${id}` }, "compare with others…"));
    clear(head,
          el("div", { class: "row" }, el("h1", { style: "margin:0" }, `${job.kind} `, el("span", { class: "mono" }, id)),
             el("span", { id: "job-state" }, stateBadge(job.state)), el("span", { style: "flex:1" }), ...extra, again, cancel),
          el("div", { style: "margin:10px 0", id: "job-progress" }, progressBar(job)),
          job.error ? errorBanner(job.error) : null,
          el("table", { class: "data kv small" }, el("tbody", {},
            [["created", when(t.created_at)], ["started", when(t.started_at)], ["finished", when(t.finished_at)],
             ["queue wait", duration(t.queue_wait_s)], ["wall time", duration(t.run_time_s)],
             ["attempts", String(job.attempts)], ["worker", job.worker || ""]]
              .map(([k, v]) => el("tr", {}, el("th", {}, k), el("td", {}, v))))));
  }

  async function loadFiles() {
    const data = await api(`/jobs/${id}/files`);
    if (!data.files.length) { clear(filesBox, el("p", { class: "muted" }, "no files")); return; }
    const pngs = data.files.filter((f) => f.media_type === "image/png");
    const table = el("table", { class: "data", id: "file-list" },
      el("thead", {}, el("tr", {}, el("th", {}, "file"), el("th", { class: "num" }, "size"), el("th", {}, "type"))),
      el("tbody", {}, data.files.map((f) => el("tr", {}, el("td", {}, downloadLink(f.url, f.name)),
        el("td", { class: "num" }, fileSize(f.size)), el("td", { class: "muted" }, f.media_type)))));
    const figures = pngs.map((f) => {
      const img = el("img", { alt: f.name, dataset: { name: f.name } });
      img.addEventListener("load", () => { img.dataset.loaded = "1"; });
      blobUrl(f.url).then((u) => { img.src = u; }).catch((e) => img.replaceWith(errorBanner(`${f.name}: ${e.message}`)));
      return el("figure", { class: "png" }, img, el("figcaption", {}, f.name));
    });
    clear(filesBox, table, figures.length ? el("h3", {}, "Plots") : null, el("div", { class: "grid2" }, figures));
  }

  async function loadResult(result) {
    clear(resultBox, kvTable(await result));
    resultBox.dataset.ready = "1";
  }

  async function loadProfiles(job, result) {
    if (!PROFILE_KINDS.includes(job.kind)) return;
    const p = await api(`/jobs/${id}/profiles`);
    if (job.kind === "diagnosis" && result) await loadDiagnosis(p, await result);
    const card = document.getElementById("profiles-card");
    card.classList.remove("hidden"); // shown before drawing: the charts take its width
    profilesBox.replaceChildren();
    if (p.holes.length) {
      for (const [depth, items] of byDepth(p.holes.map((hole) => ({ hole, name: p.holes.length > 1 ? hole.label : "" })))) {
        profileChart(profilesBox, depth, items);
      }
      profilesBox.append(el("table", { class: "data small", id: "hole-table" },
        el("thead", {}, el("tr", {}, ["file", "depth [mm]", "speed [mm/s]", "Z_S [mm]", "Z_E measured [mm]", "Z_S − Z_E [mm]", "centre [mm]"]
          .map((h, i) => el("th", { class: i ? "num" : null }, h)))),
        el("tbody", {}, p.holes.map((h) => el("tr", {}, el("td", {}, h.file + (h.complete ? "" : " (incomplete)")),
          ...[h.pressing_depth_mm, h.speed_mm_s, h.mean_depth_mm, h.measured_mean_depth_mm, h.deviation_mm, h.centre_depth_mm]
            .map((v) => el("td", { class: "num" }, num(v, 4))))))));
    }
    if (p.observations.length) {
      observationCharts(profilesBox, p.observations, p.best_effect);
      profilesBox.append(el("details", {}, el("summary", {}, `${p.observations.length} observations`),
        el("table", { class: "data small" },
          el("thead", {}, el("tr", {}, ["kind", "phase", "depth", "speed", "x", "measured", "simulated", p.best_effect || "best"]
            .map((h) => el("th", {}, h)))),
          el("tbody", {}, p.observations.map((o) => el("tr", {}, [o.kind, o.phase, o.depth_mm, o.speed_mm_s, o.x_mm,
            o.measured_mm, o.simulated_mm, o.best_mm].map((v) => el("td", {}, valueNode(v)))))))));
    }
    for (const u of p.unreadable) profilesBox.append(errorBanner(u));
    card.classList.toggle("hidden", !profilesBox.childElementCount);
  }

  // a diagnosis: the baseline's residual map (and the best candidate's), and each candidate's gap closure
  async function loadDiagnosis(p, result) {
    const card = document.getElementById("diagnosis-card");
    card.classList.remove("hidden"); // shown before drawing: the charts take its width
    diagnosisBox.replaceChildren();
    const maps = residualMaps(p.observations, p.best_effect);
    if (maps.length) {
      const box = el("div", { id: "residual-map" },
        el("p", { class: "muted small" }, "dZ = simulated − measured depth [mm] per observation: the rows are the pressing depths " +
          "(and speeds, for profile points), the columns where in the hole it was measured (mean depth Z_E at each speed, centre, end) " +
          "or x from the axis. Red: the simulated hole is deeper than the measured one; blue: shallower."));
      diagnosisBox.append(box);
      const scale = Math.max(1e-9, ...maps.flatMap((m) => m.values.flat().filter((v) => v !== null).map(Math.abs)));
      const grid = el("div", { class: "grid2" });
      box.append(grid);
      for (const m of maps) cellMap(grid, { title: m.title, rows: m.rows, cols: m.cols, value: (i, j) => m.values[i][j], scale,
        unit: "mm", legend: ["simulated shallower than measured", "simulated deeper"] });
    }
    const ranking = (result.ranking || []).filter((r) => r.effect !== "none");
    if (ranking.length) {
      const items = ranking.map((r) => {
        const ev = r.evidence || {};
        const notes = [];
        if (ev.delta_aicc_vs_none !== undefined && ev.delta_aicc_vs_none !== null) notes.push(`ΔAICc ${num(ev.delta_aicc_vs_none, 2)}`);
        if (ev.null_test) notes.push(ev.null_test.passes ? "beats bed relief" : "within bed relief");
        if (ev.explains) notes.push("explains the gap");
        return { label: r.effect, value: r.gap_closed_fraction, colour: ev.explains ? COLOURS[2] : "#9aa3ab",
                 note: r.gap_closed_fraction === null || r.gap_closed_fraction === undefined ? "not run" : notes.join(", ") };
      });
      const box = el("div", { id: "gap-closure" },
        el("p", { class: "muted small" }, "How far each candidate effect shrinks the held-out gap: 1 − RMSE after / RMSE before " +
          `(0: no better than the baseline, 1: closes it). Green: the candidate explains the gap. Best: ${result.best_effect}.`));
      diagnosisBox.append(box);
      barsChart(box, { title: "gap closed by each candidate", items, xLabel: "fraction of the held-out gap closed",
                       ticks: [0, 0.25, 0.5, 0.75, 1], format: (v) => `${Math.round(v * 100)} %` });
      box.append(el("table", { class: "data small", id: "gap-table" },
        el("thead", {}, el("tr", {}, ["effect", "gap closed", "held-out RMSE before [mm]", "after [mm]", "ΔAICc vs none", "explains"]
          .map((h, i) => el("th", { class: i && i < 5 ? "num" : null }, h)))),
        el("tbody", {}, ranking.map((r) => el("tr", { dataset: { effect: r.effect } }, el("td", { class: "mono" }, r.effect),
          ...[r.gap_closed_fraction, r.heldout_rmse_before_mm, r.heldout_rmse_after_mm, (r.evidence || {}).delta_aicc_vs_none]
            .map((v) => el("td", { class: "num" }, num(v, 3))),
          el("td", {}, (r.evidence || {}).explains ? el("span", { class: "yes" }, "yes") : el("span", { class: "no" }, "no")))))));
    }
    card.classList.toggle("hidden", !diagnosisBox.childElementCount);
  }

  await loadFiles().catch(() => {});
  await loadLog().catch(() => {});
  poll(async () => {
    let job;
    try { job = await api(`/jobs/${id}`); } catch (e) {
      clear(message, errorBanner(e.message));
      return e.status !== 404 && e.status !== 401;
    }
    message.replaceChildren();
    renderHead(job);
    if (!FINAL.includes(job.state)) await loadLog().catch((e) => clear(logBox, errorBanner(e.message)));
    if (!shownSpec) { clear(specBox, kvTable(job.spec)); shownSpec = true; }
    if (FINAL.includes(job.state) && !finished) {
      finished = true;
      const result = job.state === "done" ? api(`/jobs/${id}/result`) : null;
      if (result) result.catch(() => {}); // reported by loadResult
      const tasks = [loadFiles(), loadProfiles(job, result), loadLog()];
      if (result) tasks.push(loadResult(result));
      else clear(resultBox, el("p", { class: "muted" }, `the job is ${job.state}; it has no result`));
      const outcomes = await Promise.allSettled(tasks);
      for (const o of outcomes) if (o.status === "rejected") message.append(errorBanner(o.reason.message));
      document.body.dataset.loaded = "1";
      return false;
    }
  }, POLL_MS);
});

/** The residual maps of a diagnosis' observations: the baseline's (simulated − measured) and, where a
 *  candidate explains the gap, its held-out prediction's. Profile points and summary values (mean,
 *  centre, end) make separate maps. [{title, rows, cols, values[row][col]}] */
function residualMaps(observations, best) {
  const final = observations.filter((o) => (o.phase === "final" || !o.phase) && o.measured_mm !== null);
  const speed = (s) => (s === null || s === undefined ? "" : ` ${num(s, 3)} mm/s`);
  const KIND_ORDER = { mean: 0, centre: 1, end: 2 };
  const layouts = [
    { obs: final.filter((o) => o.kind === "point" && o.x_mm !== null), title: "profile points",
      row: (o) => [o.depth_mm, o.speed_mm_s ?? -1, `${num(o.depth_mm, 3)} mm${speed(o.speed_mm_s)}`],
      col: (o) => [o.x_mm, 0, `x ${num(o.x_mm, 3)}`] },
    { obs: final.filter((o) => o.kind !== "point"), title: "mean, centre and end depths",
      row: (o) => [o.depth_mm, 0, `${num(o.depth_mm, 3)} mm`],
      col: (o) => [KIND_ORDER[o.kind] ?? 3, o.speed_mm_s ?? -1, `${o.kind}${speed(o.speed_mm_s)}`] },
  ];
  const maps = [];
  for (const lay of layouts) {
    if (!lay.obs.length) continue;
    const keys = (f) => [...new Map(lay.obs.map((o) => { const k = f(o); return [k[2], k]; })).values()]
      .sort((a, b) => a[0] - b[0] || a[1] - b[1]).map((k) => k[2]);
    const rows = keys(lay.row), cols = keys(lay.col);
    const grid = (pick) => {
      const sums = rows.map(() => cols.map(() => [0, 0]));
      for (const o of lay.obs) {
        const v = pick(o);
        if (v === null || v === undefined) continue;
        const cell = sums[rows.indexOf(lay.row(o)[2])][cols.indexOf(lay.col(o)[2])];
        cell[0] += v - o.measured_mm;
        cell[1] += 1;
      }
      return sums.map((r) => r.map(([s, n]) => (n ? s / n : null)));
    };
    maps.push({ title: `baseline: ${lay.title}`, rows, cols, values: grid((o) => o.simulated_mm) });
    if (best && best !== "none" && lay.obs.some((o) => o.best_mm !== null))
      maps.push({ title: `${best} (held-out prediction): ${lay.title}`, rows, cols, values: grid((o) => o.best_mm) });
  }
  return maps;
}
