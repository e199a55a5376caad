// One job: state and progress (polled every 2 s until it ends), the stages this page saw,
// its spec, result fields, files (PNG inline, HDF5/XDMF to download) and hole profiles.
import { FINAL, api, blobUrl, clear, downloadLink, duration, el, errorBanner, fileSize, jobIdFromPath, kvTable,
         num, poll, progressBar, start, stateBadge, valueNode, when } from "./common.js";
import { byDepth, observationCharts, profileChart } from "./charts.js";

const POLL_MS = 2000;
const PROFILE_KINDS = ["press", "press-grid", "diagnosis"];

start("", async (main) => {
  const id = jobIdFromPath();
  if (!id) {
    clear(main, errorBanner("not a job id: " + location.pathname.split("/")[2]));
    return;
  }
  const head = el("div", { class: "card", id: "job-head" });
  const stagesBox = el("ol", { class: "stages", id: "stage-history" });
  const specBox = el("div", { id: "job-spec" });
  const resultBox = el("div", { id: "job-result" }, el("p", { class: "muted" }, "no result yet"));
  const profilesBox = el("div", { id: "job-profiles" });
  const filesBox = el("div", { id: "job-files" }, el("p", { class: "muted" }, "no files yet"));
  const message = el("div");
  clear(main, message, head,
        el("div", { class: "grid2" },
           el("div", { class: "card" }, el("h2", {}, "Spec"), specBox),
           el("div", { class: "card" }, el("h2", {}, "Progress stages"),
              el("p", { class: "muted small" }, "The API reports a job's current stage; this list holds the stages this " +
                "browser tab saw while it watched (the service keeps no log of them)."), stagesBox)),
        el("div", { class: "card" }, el("h2", {}, "Result"), resultBox),
        el("div", { class: "card hidden", id: "profiles-card" }, el("h2", {}, "Profiles: simulated vs measured"), profilesBox),
        el("div", { class: "card" }, el("h2", {}, "Files"), filesBox));

  const historyKey = "dibble.stages." + id;
  let history = [];
  try { history = JSON.parse(sessionStorage.getItem(historyKey) || "[]"); } catch { history = []; }
  function record(job) {
    const last = history[history.length - 1];
    if (!last || last.stage !== job.stage || last.state !== job.state) {
      history.push({ t: new Date().toISOString(), state: job.state, stage: job.stage, progress: job.progress });
      history = history.slice(-500);
      sessionStorage.setItem(historyKey, JSON.stringify(history));
    }
    stagesBox.replaceChildren(...history.map((h) => el("li", {}, el("span", { class: "mono" }, when(h.t).slice(11)), " ",
      `${Math.round(h.progress * 100)} % · ${h.state}${h.stage && h.stage !== h.state ? " · " + h.stage : ""}`)));
  }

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
    if (job.kind === "press" || job.kind === "press-grid") extra.push(el("a", { href: `/compare?ids=${id}` }, "compare with others…"));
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

  async function loadResult(job) {
    const result = await api(`/jobs/${id}/result`);
    clear(resultBox, kvTable(result));
    resultBox.dataset.ready = "1";
    void job;
  }

  async function loadProfiles(job) {
    if (!PROFILE_KINDS.includes(job.kind)) return;
    const p = await api(`/jobs/${id}/profiles`);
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

  await loadFiles().catch(() => {});
  poll(async () => {
    let job;
    try { job = await api(`/jobs/${id}`); } catch (e) {
      clear(message, errorBanner(e.message));
      return e.status !== 404 && e.status !== 401;
    }
    message.replaceChildren();
    renderHead(job);
    record(job);
    if (!shownSpec) { clear(specBox, kvTable(job.spec)); shownSpec = true; }
    if (FINAL.includes(job.state) && !finished) {
      finished = true;
      const tasks = [loadFiles(), loadProfiles(job)];
      if (job.state === "done") tasks.push(loadResult(job));
      else clear(resultBox, el("p", { class: "muted" }, `the job is ${job.state}; it has no result`));
      const outcomes = await Promise.allSettled(tasks);
      for (const o of outcomes) if (o.status === "rejected") message.append(errorBanner(o.reason.message));
      document.body.dataset.loaded = "1";
      return false;
    }
  }, POLL_MS);
});
