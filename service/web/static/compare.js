// Results and parameter sets side by side. /compare?ids=a,b,... compares jobs: press and
// press-grid holes overlaid per pressing depth, repose (aor) piles by angle, views, height and
// base; &sets=x,y,... compares named parameter sets factor by factor (A–G, differences
// highlighted). Without a choice it offers the finished jobs and the named sets.
import { JOB_ID, api, clear, el, errorBanner, num, start, when } from "./common.js";
import { COLOURS, byDepth, profileChart, xyChart } from "./charts.js";

const SET_NAME = /^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$/;
const PRESS_KINDS = ["press", "press-grid"];
const params = (s) => (typeof s.params === "string" ? s.params : "custom");

/** The factors' meanings and allowed ranges, from the parameter-set object of the job schema. */
async function factorInfo() {
  try {
    const r = await fetch("/openapi.json", { headers: { Accept: "application/json" } });
    const schemas = (await r.json()).components.schemas;
    for (const schema of Object.values(schemas)) {
      for (const alt of ((schema.properties || {}).params || {}).anyOf || []) {
        const f = ((alt.properties || {}).factors || {}).properties;
        if (f) return f;
      }
    }
  } catch { /* the table then names the letters only */ }
  return {};
}

function range(f) {
  if (!f || f.maximum === undefined) return "";
  const lo = f.exclusiveMinimum !== undefined ? `(${num(f.exclusiveMinimum)}` : `[${num(f.minimum)}`;
  return `${lo}, ${num(f.maximum)}]`;
}

/** A table with a column per item; rows [label, cell(item) -> node|text, {differ}] where differ
 *  marks the cells whose value(item) differs from the first column's. */
function sideBySide(id, items, rows) {
  return el("div", { style: "overflow:auto" }, el("table", { class: "data small", id },
    el("tbody", {}, rows.map(([label, cell, opts = {}]) => {
      const values = opts.value ? items.map(opts.value) : null;
      const same = (a, b) => (typeof a === "number" && typeof b === "number" ? Math.abs(a - b) <= 1e-12 * Math.max(1, Math.abs(a)) : a === b);
      const differs = values && values.some((v) => !same(v, values[0]));
      return el("tr", { class: differs ? "differs" : null, dataset: opts.data || {} },
        el("th", { title: opts.title }, label),
        items.map((it, i) => el("td", { class: (opts.text ? "" : "num") + (differs && !same(values[i], values[0]) ? " differs" : "") || null },
                                cell(it))));
    }))));
}

start("/compare", async (main) => {
  const query = new URLSearchParams(location.search);
  const listed = (key, re) => [...new Set((query.get(key) || "").split(",").map((s) => s.trim()).filter((s) => re.test(s)))];
  const ids = listed("ids", JOB_ID), sets = listed("sets", SET_NAME);
  const picker = el("div", { class: "card", id: "compare-picker" });
  const out = el("div", { id: "compare-out" });
  clear(main, el("h1", {}, "Compare results and parameter sets"), picker, out);

  // the picker: finished press, press-grid and aor jobs, and the named parameter sets
  const [lists, named] = await Promise.all([
    Promise.all([...PRESS_KINDS, "aor"].map((kind) => api(`/jobs?state=done&kind=${kind}&limit=200`))),
    api("/parameter-sets").catch((e) => { out.append(errorBanner(`parameter sets: ${e.message}`)); return []; }),
  ]);
  const newest = (a, b) => (a.timings.created_at < b.timings.created_at ? 1 : -1);
  const done = lists.flatMap((l) => l.jobs).sort(newest);
  const chosen = new Set(ids), chosenSets = new Set(sets);
  const jobRow = (j) => {
    const box = el("input", { type: "checkbox", value: j.id, id: "pick-" + j.id, checked: chosen.has(j.id), dataset: { pick: "job" } });
    const s = j.spec;
    const what = j.kind === "press" ? `${s.depth_mm} mm at ${s.speed_mm_s} mm/s`
      : j.kind === "press-grid" ? `grid ${s.depths_mm.join(", ")} mm × ${s.speeds_mm_s.join(", ")} mm/s`
      : "funnel test";
    return el("tr", {}, el("td", {}, box), el("td", {}, el("label", { for: box.id, class: "mono" }, j.id)), el("td", {}, j.kind),
              el("td", {}, what), el("td", {}, params(s)), el("td", {}, s.fidelity),
              el("td", { class: "num" }, String(s.seed)), el("td", {}, when(j.timings.finished_at)));
  };
  const jobTable = (jobs, none) => (jobs.length ? el("table", { class: "data small" },
    el("thead", {}, el("tr", {}, ["", "job", "kind", "condition", "params", "fidelity", "seed", "finished"].map((h) => el("th", {}, h)))),
    el("tbody", {}, jobs.map(jobRow))) : el("p", { class: "muted" }, none));
  const setTable = named.length ? el("table", { class: "data small", id: "set-picker" },
    el("thead", {}, el("tr", {}, ["", "set", "contact model", "source"].map((h) => el("th", {}, h)))),
    el("tbody", {}, named.map((p) => {
      const box = el("input", { type: "checkbox", value: p.name, id: "pick-set-" + p.name, checked: chosenSets.has(p.name), dataset: { pick: "set" } });
      return el("tr", {}, el("td", {}, box), el("td", {}, el("label", { for: box.id, class: "mono" }, p.name)),
                el("td", {}, p.contact_model + (p.supported === false ? " (not implemented)" : "")), el("td", { class: "muted" }, p.source || ""));
    }))) : el("p", { class: "muted" }, "no named parameter sets");
  const go = el("button", { type: "button", class: "primary", id: "compare-go" }, "Compare the chosen");
  go.addEventListener("click", () => {
    const pick = (kind) => [...picker.querySelectorAll(`input[data-pick=${kind}]:checked`)].map((b) => b.value);
    const [j, p] = [pick("job"), pick("set")];
    location.search = (j.length ? "?ids=" + j.join(",") : "") + (p.length ? (j.length ? "&" : "?") + "sets=" + p.join(",") : "");
  });
  clear(picker,
        el("h2", {}, "Finished press jobs"), jobTable(done.filter((j) => PRESS_KINDS.includes(j.kind)), "no finished press or press-grid jobs yet"),
        el("h2", { style: "margin-top:14px" }, "Finished repose (aor) jobs"), jobTable(done.filter((j) => j.kind === "aor"), "no finished aor jobs yet"),
        el("h2", { style: "margin-top:14px" }, "Parameter sets"), setTable,
        el("div", { class: "row", style: "margin-top:10px" }, go,
           el("span", { class: "muted small" }, "choose two or more jobs of a kind (press, repose), two or more parameter sets, or both")));
  if (ids.length + sets.length < 2) {
    out.append(el("div", { class: "banner info" }, "Choose two or more jobs or parameter sets to compare."));
    return;
  }

  const loaded = (await Promise.all(ids.map(async (id) => {
    try {
      const job = await api(`/jobs/${id}`);
      const aor = job.kind === "aor";
      const [detail, result] = await Promise.all([api(`/jobs/${id}/${aor ? "repose" : "profiles"}`),
                                                  job.state === "done" ? api(`/jobs/${id}/result`) : null]);
      return { id, job, result, profiles: aor ? null : detail, repose: aor ? detail : null };
    } catch (e) {
      out.append(errorBanner(`${id}: ${e.message}`));
      return null;
    }
  }))).filter(Boolean);
  const press = loaded.filter((j) => PRESS_KINDS.includes(j.job.kind));
  const repose = loaded.filter((j) => j.job.kind === "aor");
  const other = loaded.filter((j) => !PRESS_KINDS.includes(j.job.kind) && j.job.kind !== "aor");
  for (const j of other) out.append(errorBanner(`${j.id} is a ${j.job.kind} job: compare takes press, press-grid and aor jobs`));
  if (press.length) pressSection(out, press);
  if (repose.length) reposeSection(out, repose, named);
  if (sets.length) await setsSection(out, sets, named);
  out.dataset.ready = "1";
});

function pressSection(out, jobs) {
  const columns = jobs.flatMap((j) => j.profiles.holes.map((hole) => ({ j, hole,
    name: `${j.id}` + (j.profiles.holes.length > 1 ? ` ${num(hole.pressing_depth_mm)} mm ${num(hole.speed_mm_s)} mm/s` : "") })));
  if (!columns.length) { out.append(errorBanner("none of the chosen press jobs has a hole profile")); return; }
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
  out.append(el("div", { class: "card", id: "press-compare" }, el("h2", {}, "Press results side by side"),
    el("div", { style: "overflow:auto" }, el("table", { class: "data small", id: "compare-table" },
      el("tbody", {}, rows.map(([label, cell]) => el("tr", {}, el("th", {}, label),
        columns.map((c) => el("td", { class: "num" }, cell(c))))))))));
  const charts = el("div", { class: "card", id: "compare-charts" }, el("h2", {}, "Profiles per pressing depth"));
  out.append(charts);
  for (const [depth, items] of byDepth(columns)) profileChart(charts, depth, items, { detail: items.length <= 3 });
}

function reposeSection(out, jobs, named) {
  const columns = jobs.flatMap((j) => j.repose.piles.map((pile) => ({ j, pile,
    name: j.id + (j.repose.piles.length > 1 ? ` ${pile.file}` : "") })));
  for (const j of jobs) for (const u of j.repose.unreadable) out.append(errorBanner(`${j.id}: ${u}`));
  if (!columns.length) { out.append(errorBanner("none of the chosen aor jobs has a measured pile")); return; }
  const p = (c) => c.pile;
  const deg = (v) => num(v, 4);
  const rows = [
    ["job", (c) => el("a", { href: `/job/${c.j.id}`, class: "mono" }, c.j.id), { text: true }],
    ["parameter set", (c) => params(c.j.job.spec), { text: true, value: (c) => params(c.j.job.spec) }],
    ["fidelity", (c) => c.j.job.spec.fidelity, { text: true, value: (c) => c.j.job.spec.fidelity }],
    ["seed", (c) => String(c.j.job.spec.seed), { value: (c) => c.j.job.spec.seed }],
    ["angle of repose [deg]", (c) => deg(p(c).angle_of_repose_deg), { title: "the simulated angle: the mean over the views" }],
    ["measured [deg]", (c) => deg(p(c).measured_deg)],
    ["angle − measured [deg]", (c) => (p(c).angle_of_repose_deg === null || p(c).measured_deg === null ? ""
      : num(p(c).angle_of_repose_deg - p(c).measured_deg, 3))],
    ["front view [deg]", (c) => deg(p(c).front_view_deg)],
    ["front view left / right [deg]", (c) => (p(c).left_deg === null ? "" : `${deg(p(c).left_deg)} / ${deg(p(c).right_deg)}`)],
    ["spread over the views (sd) [deg]", (c) => num(p(c).views_sd_deg, 3)],
    ["pile height [mm]", (c) => num(p(c).pile_height_mm)],
    ["base width [mm]", (c) => num(p(c).base_width_mm), { title: "between the fitted flanks' feet" }],
    ["footprint width [mm]", (c) => num(p(c).footprint_width_mm)],
    ["height / half base", (c) => (p(c).pile_height_mm && p(c).base_width_mm ? num(2 * p(c).pile_height_mm / p(c).base_width_mm, 3) : "")],
    ["particles in the pile", (c) => num(p(c).pile_particles)],
    ["held in the funnel", (c) => (p(c).held_in_funnel_fraction === null ? "" : `${num(100 * p(c).held_in_funnel_fraction, 3)} %`)],
    ["at rest", (c) => (p(c).at_rest === null ? "" : p(c).at_rest ? "yes" : "no"), { text: true }],
    ["no pile", (c) => p(c).no_pile || "", { text: true }],
    ["simulated time [s]", (c) => num(p(c).sim_time_s)],
    ["wall time [s]", (c) => num(p(c).wall_time_s)],
  ];
  const card = el("div", { class: "card", id: "repose-compare" }, el("h2", {}, "Repose results side by side"),
                  sideBySide("repose-table", columns, rows));
  const usedSets = [...new Set(jobs.map((j) => j.job.spec.params).filter((s) => typeof s === "string"))];
  if (usedSets.length > 1 && usedSets.every((s) => named.some((n) => n.name === s))) {
    const q = new URLSearchParams(location.search);
    card.append(el("p", { class: "small" }, el("a", { href: `/compare?ids=${q.get("ids")}&sets=${usedSets.join(",")}`, id: "compare-their-sets" },
                                                `compare their parameter sets (${usedSets.join(", ")})`)));
  }
  out.append(card);
  const charts = el("div", { class: "card", id: "repose-charts" }, el("h2", {}, "The piles"));
  const grid = el("div", { class: "grid2" });
  charts.append(grid);
  out.append(charts);
  const piles = columns.filter((c) => c.pile.left_fit && c.pile.right_fit && c.pile.pile_height_mm);
  // the front view: each pile's fitted flanks from the table up to its height
  const outline = (c) => {
    const { left_fit: l, right_fit: r, pile_height_mm: h } = c.pile;
    const at = (f, z) => f.u_at_table_mm + f.du_dh * z;
    return { x: [at(l, 0), at(l, h), at(r, h), at(r, 0)], y: [0, h, h, 0] };
  };
  if (piles.length) xyChart(grid, { title: "front view: the fitted flanks", xLabel: "u from the pile axis [mm]",
    yLabel: "height above the table [mm]", height: 300, id: "repose-front",
    lines: piles.map((c, i) => ({ label: `${c.name}: ${num(c.pile.front_view_deg, 4)} deg, height ${num(c.pile.pile_height_mm)} mm, base ${num(c.pile.base_width_mm)} mm`,
                                  ...outline(c), colour: COLOURS[i % COLOURS.length], points: true })) });
  const viewed = columns.filter((c) => c.pile.view_angles_deg.length);
  if (viewed.length) {
    const measured = viewed.map((c) => c.pile.measured_deg).find((v) => v !== null && v !== undefined);
    const lines = viewed.map((c, i) => ({ label: `${c.name}: mean ${num(c.pile.angle_of_repose_deg, 4)} deg`, x: c.pile.view_azimuths_deg,
                                          y: c.pile.view_angles_deg, colour: COLOURS[i % COLOURS.length], points: true }));
    if (measured !== undefined) lines.push({ label: `measured ${num(measured, 4)} deg`, x: [0, 180], y: [measured, measured], colour: "#111", dash: [6, 4], width: 1 });
    xyChart(grid, { title: "angle of each view", xLabel: "view azimuth [deg]", yLabel: "angle of repose [deg]", height: 300, lines, id: "repose-views" });
  }
}

async function setsSection(out, sets, named) {
  const byName = new Map(named.map((p) => [p.name, p]));
  const unknown = sets.filter((s) => !byName.has(s));
  if (unknown.length) out.append(errorBanner(`no parameter set named ${unknown.join(", ")}; known: ${[...byName.keys()].join(", ")}`));
  const items = sets.filter((s) => byName.has(s)).map((s) => byName.get(s));
  if (!items.length) return;
  const info = await factorInfo();
  const letters = [...new Set(items.flatMap((p) => Object.keys(p.factors || {})))].sort();
  const given = (p, k) => !(p.defaulted_factors || []).includes(k);
  const rows = [
    ["set", (p) => el("span", { class: "mono" }, p.name), { text: true }],
    ["contact model", (p) => p.contact_model, { text: true, value: (p) => p.contact_model }],
    ["implemented by the engine", (p) => (p.supported === false ? "no" : "yes"), { text: true, value: (p) => p.supported }],
    ...letters.map((k) => [
      `${k}${info[k] ? ` · ${info[k].description} ${range(info[k])}` : ""}`,
      (p) => (p.factors[k] === undefined ? "" : given(p, k) ? num(p.factors[k], 4)
        : el("span", { title: "not given by this set: it takes the xia2025 value" }, num(p.factors[k], 4), el("span", { class: "muted" }, " *"))),
      { value: (p) => p.factors[k], data: { factor: k } }]),
    ["factors it does not give *", (p) => (p.defaulted_factors || []).join(", "), { text: true }],
    ["source", (p) => el("span", { class: "small" }, p.source || ""), { text: true }],
  ];
  const card = el("div", { class: "card", id: "sets-compare" }, el("h2", {}, "Parameter sets side by side"),
    el("p", { class: "muted small" }, "Highlighted: the rows where the sets differ, and in them each value that differs from the first " +
      "set's. * a factor the set does not give: it takes the xia2025 value."),
    sideBySide("sets-table", items, rows));
  out.append(card);
}
