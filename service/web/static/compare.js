// Press results side by side: /compare?ids=a,b,... overlays the holes of those jobs per
// pressing depth and tabulates them; without two ids it offers the finished press jobs.
import { JOB_ID, api, clear, el, errorBanner, num, start, when } from "./common.js";
import { byDepth, profileChart } from "./charts.js";

start("/compare", async (main) => {
  const ids = (new URLSearchParams(location.search).get("ids") || "").split(",").map((s) => s.trim()).filter((s) => JOB_ID.test(s));
  const picker = el("div", { class: "card", id: "compare-picker" });
  const out = el("div", { id: "compare-out" });
  clear(main, el("h1", {}, "Compare press results"), picker, out);

  // the picker: finished press and press-grid jobs
  const lists = await Promise.all(["press", "press-grid"].map((kind) => api(`/jobs?state=done&kind=${kind}&limit=200`)));
  const done = lists.flatMap((l) => l.jobs).sort((a, b) => (a.timings.created_at < b.timings.created_at ? 1 : -1));
  const chosen = new Set(ids);
  const boxes = done.map((j) => {
    const box = el("input", { type: "checkbox", value: j.id, id: "pick-" + j.id, checked: chosen.has(j.id) });
    const s = j.spec;
    const what = j.kind === "press" ? `${s.depth_mm} mm at ${s.speed_mm_s} mm/s` : `grid ${s.depths_mm.join(", ")} mm × ${s.speeds_mm_s.join(", ")} mm/s`;
    return el("tr", {}, el("td", {}, box), el("td", {}, el("label", { for: box.id, class: "mono" }, j.id)), el("td", {}, j.kind),
              el("td", {}, what), el("td", {}, String(typeof s.params === "string" ? s.params : "custom")), el("td", {}, s.fidelity),
              el("td", { class: "num" }, String(s.seed)), el("td", {}, when(j.timings.finished_at)));
  });
  const go = el("button", { type: "button", class: "primary", id: "compare-go" }, "Compare the chosen jobs");
  go.addEventListener("click", () => {
    const pick = [...picker.querySelectorAll("input[type=checkbox]:checked")].map((b) => b.value);
    location.search = "?ids=" + pick.join(",");
  });
  clear(picker, el("h2", {}, "Finished press jobs"),
        done.length ? el("table", { class: "data small" },
          el("thead", {}, el("tr", {}, ["", "job", "kind", "condition", "params", "fidelity", "seed", "finished"].map((h) => el("th", {}, h)))),
          el("tbody", {}, boxes)) : el("p", { class: "muted" }, "no finished press or press-grid jobs yet"),
        el("div", { class: "row", style: "margin-top:10px" }, go, el("span", { class: "muted small" }, "choose two or more")));
  if (ids.length < 2) {
    out.append(el("div", { class: "banner info" }, "Choose two or more jobs to compare."));
    return;
  }

  const loaded = await Promise.all(ids.map(async (id) => {
    try {
      const [job, profiles] = await Promise.all([api(`/jobs/${id}`), api(`/jobs/${id}/profiles`)]);
      const result = job.state === "done" ? await api(`/jobs/${id}/result`) : null;
      return { id, job, profiles, result };
    } catch (e) {
      out.append(errorBanner(`${id}: ${e.message}`));
      return null;
    }
  }));
  const jobs = loaded.filter(Boolean);
  const columns = jobs.flatMap((j) => j.profiles.holes.map((hole) => ({ j, hole,
    name: `${j.id}` + (j.profiles.holes.length > 1 ? ` ${num(hole.pressing_depth_mm)} mm ${num(hole.speed_mm_s)} mm/s` : "") })));
  if (!columns.length) { out.append(errorBanner("none of these jobs has a hole profile")); return; }

  const params = (s) => (typeof s.params === "string" ? s.params : "custom");
  const rows = [
    ["job", (c) => el("a", { href: `/job/${c.j.id}`, class: "mono" }, c.j.id)],
    ["kind", (c) => c.j.job.kind],
    ["parameter set", (c) => params(c.j.job.spec)],
    ["fidelity", (c) => c.j.job.spec.fidelity],
    ["seed", (c) => String(c.j.job.spec.seed)],
    ["pressing depth [mm]", (c) => num(c.hole.pressing_depth_mm)],
    ["speed [mm/s]", (c) => num(c.hole.speed_mm_s)],
    ["Z_S simulated [mm]", (c) => num(c.hole.mean_depth_mm)],
    ["Z_E measured [mm]", (c) => num(c.hole.measured_mean_depth_mm)],
    ["Z_S − Z_E [mm]", (c) => num(c.hole.deviation_mm)],
    ["centre depth [mm]", (c) => num(c.hole.centre_depth_mm)],
    ["measured centre range [mm]", (c) => (c.hole.measured_centre_range_mm || []).map((v) => num(v)).join(" – ")],
    ["max force [N]", (c) => (c.j.job.kind === "press" && c.j.result ? num(c.j.result.max_force_N) : "")],
    ["wall time [s]", (c) => (c.j.job.kind === "press" && c.j.result ? num(c.j.result.wall_time_s) : "")],
  ];
  out.append(el("div", { class: "card" }, el("h2", {}, "Side by side"),
    el("div", { style: "overflow:auto" }, el("table", { class: "data small", id: "compare-table" },
      el("tbody", {}, rows.map(([label, cell]) => el("tr", {}, el("th", {}, label),
        columns.map((c) => el("td", { class: "num" }, cell(c))))))))));
  const charts = el("div", { class: "card", id: "compare-charts" }, el("h2", {}, "Profiles per pressing depth"));
  out.append(charts);
  for (const [depth, items] of byDepth(columns)) profileChart(charts, depth, items, { detail: items.length <= 3 });
  out.dataset.ready = "1";
});
