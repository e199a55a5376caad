// The jobs table: GET /jobs every 2 s, rows updated in place; cancel with POST /jobs/{id}/cancel.
import { FINAL, api, clear, duration, el, errorBanner, poll, progressBar, start, stateBadge, when } from "./common.js";

const STATES = ["queued", "running", "done", "failed", "cancelled"];
const LIMITS = [50, 100, 500, 1000];
const POLL_MS = 2000;

start("/", async (main) => {
  const query = new URLSearchParams(location.search);
  const filter = {
    state: STATES.includes(query.get("state")) ? query.get("state") : "",
    kind: query.get("kind") || "",
    limit: LIMITS.includes(Number(query.get("limit"))) ? Number(query.get("limit")) : 100,
  };

  const stateSel = el("select", { id: "filter-state", "aria-label": "state" },
                      el("option", { value: "" }, "every state"), STATES.map((s) => el("option", { value: s }, s)));
  const kindSel = el("select", { id: "filter-kind", "aria-label": "kind" }, el("option", { value: "" }, "every kind"));
  const limitSel = el("select", { id: "filter-limit", "aria-label": "limit" },
                      LIMITS.map((n) => el("option", { value: n }, `newest ${n}`)));
  stateSel.value = filter.state;
  limitSel.value = String(filter.limit);
  const summary = el("span", { class: "muted small", id: "jobs-summary" }, "loading…");
  const message = el("div");
  const tbody = el("tbody");
  const table = el("table", { class: "data", id: "jobs" },
                   el("thead", {}, el("tr", {}, ["job", "kind", "state", "progress", "started", "wall time", "attempts", ""]
                     .map((h, i) => el("th", { class: i === 5 || i === 6 ? "num" : null }, h)))), tbody);
  clear(main, el("h1", {}, "Jobs"),
        el("div", { class: "card" },
           el("div", { class: "row", style: "margin-bottom:10px" }, stateSel, kindSel, limitSel,
              el("a", { href: "/submit" }, "+ submit a job"), el("span", { style: "flex:1" }), summary),
           message, table));

  // kinds: the ones the API lists as its kind filter (no token needed for the description);
  // asked once the table is drawn (the service builds its description on the first request)
  const loadKinds = () => fetch("/openapi.json").then((r) => r.json()).then((schema) => {
    const param = (schema.paths["/jobs"].get.parameters || []).find((p) => p.name === "kind");
    const kinds = ((param && param.schema.anyOf) || []).flatMap((s) => s.enum || []);
    if (filter.kind && !kinds.includes(filter.kind)) kinds.push(filter.kind);
    kindSel.append(...kinds.map((k) => el("option", { value: k }, k)));
    kindSel.value = filter.kind;
  }).catch(() => {});

  const onFilter = () => {
    const q = new URLSearchParams();
    if (stateSel.value) q.set("state", stateSel.value);
    if (kindSel.value) q.set("kind", kindSel.value);
    if (limitSel.value !== "100") q.set("limit", limitSel.value);
    location.search = q.toString();
  };
  for (const s of [stateSel, kindSel, limitSel]) s.addEventListener("change", onFilter);

  const rows = new Map(); // id -> {tr, key}
  let first = true;

  async function cancel(job, button) {
    button.disabled = true;
    try {
      await api(`/jobs/${job.id}/cancel`, { method: "POST" });
    } catch (e) {
      clear(message, errorBanner(`cancel ${job.id}: ${e.message}`));
    }
    refresh();
  }

  function cells(job) {
    const t = job.timings;
    const active = !FINAL.includes(job.state);
    const button = active ? el("button", { type: "button", class: "danger small", disabled: job.cancel_requested,
                                           title: job.cancel_requested ? "cancel requested" : "cancel this job" },
                               job.cancel_requested ? "cancelling…" : "Cancel") : "";
    if (button) button.addEventListener("click", () => cancel(job, button));
    return [
      el("td", {}, el("a", { href: `/job/${job.id}`, class: "mono" }, job.id)),
      el("td", {}, job.kind),
      el("td", {}, stateBadge(job.state)),
      el("td", {}, progressBar(job)),
      el("td", { title: t.started_at || "" }, when(t.started_at) || el("span", { class: "muted" }, "not yet")),
      el("td", { class: "num" }, duration(t.run_time_s)),
      el("td", { class: "num" }, String(job.attempts)),
      el("td", {}, button),
    ];
  }

  function render(jobs) {
    const placeholder = tbody.querySelector("tr.placeholder");
    if (placeholder) placeholder.remove();
    const seen = new Set();
    let previous = null;
    for (const job of jobs) {
      seen.add(job.id);
      const t = job.timings;
      const key = [job.state, job.progress, job.stage, job.eta_s, job.attempts, job.cancel_requested,
                   t.started_at, t.run_time_s].join("|");
      let row = rows.get(job.id);
      if (!row) {
        row = { tr: el("tr", { dataset: { id: job.id, state: job.state } }), key: null };
        rows.set(job.id, row);
      }
      if (row.key !== key) {
        row.tr.replaceChildren(...cells(job));
        row.tr.dataset.state = job.state;
        row.key = key;
      }
      // keep the server's order (newest first) with as few moves as possible
      const want = previous ? previous.nextSibling : tbody.firstChild;
      if (want !== row.tr) tbody.insertBefore(row.tr, want);
      previous = row.tr;
    }
    for (const [id, row] of rows) if (!seen.has(id)) { row.tr.remove(); rows.delete(id); }
    if (!jobs.length) tbody.append(el("tr", { class: "placeholder" }, el("td", { colspan: 8, class: "muted" }, "no jobs")));
    const counts = {};
    for (const j of jobs) counts[j.state] = (counts[j.state] || 0) + 1;
    summary.textContent = `${jobs.length} shown (${Object.entries(counts).map(([s, n]) => `${n} ${s}`).join(", ") || "none"}) · updated ${new Date().toLocaleTimeString()}`;
  }

  async function refresh() {
    const q = new URLSearchParams({ limit: String(filter.limit) });
    if (filter.state) q.set("state", filter.state);
    if (filter.kind) q.set("kind", filter.kind);
    try {
      const data = await api("/jobs?" + q);
      if (first) performance.mark("jobs-data-received");
      render(data.jobs);
      message.replaceChildren();
      if (first) {
        first = false;
        table.dataset.ready = "1";
        performance.mark("jobs-table-rendered");
        loadKinds();
      }
    } catch (e) {
      clear(message, errorBanner("listing the jobs failed: " + e.message));
      if (e.status === 401) return false;
    }
  }

  poll(refresh, POLL_MS);
});
