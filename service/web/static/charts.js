// Charts drawn in the browser with the vendored uPlot (window.uPlot, uPlot.iife.min.js).
import { el, num } from "./common.js";

export const COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2",
                        "#17becf", "#bcbd22", "#7f7f7f"];

const charts = new Set();
addEventListener("resize", () => {
  for (const c of charts) {
    const w = c.root.parentElement ? c.root.parentElement.clientWidth : 0;
    if (w && Math.abs(w - c.width) > 8) c.setSize({ width: w, height: c.height });
  }
});

/**
 * A line/point chart of several (x, y) tables on one x axis.
 * lines: [{label, x: [...], y: [...], colour, points: bool, line: bool, dash: [..], width}]
 * bars: [{x, lo, hi, colour}] vertical range bars drawn on top.
 */
export function xyChart(container, { title, xLabel, yLabel, lines, bars = [], height = 320, id }) {
  const box = el("div", { class: "chart", id, dataset: { series: lines.length } }, title ? el("h3", {}, title) : null);
  container.append(box);
  if (typeof window.uPlot !== "function") {
    box.append(el("p", { class: "muted" }, "(the charting script did not load)"));
    return null;
  }
  const tables = lines.map((l) => {
    const pairs = l.x.map((x, i) => [x, l.y[i]]).filter(([x]) => x !== null && x !== undefined && isFinite(x));
    pairs.sort((a, b) => a[0] - b[0]);
    return [pairs.map((p) => p[0]), pairs.map((p) => (p[1] === undefined ? null : p[1]))];
  });
  const data = tables.length ? window.uPlot.join(tables) : [[]];
  const series = [{ label: xLabel || "x", value: (u, v) => (v == null ? "" : num(v, 3)) }].concat(lines.map((l) => ({
    label: l.label,
    stroke: l.colour,
    width: l.line === false ? 0 : l.width ?? 1.5,
    dash: l.dash,
    spanGaps: l.spanGaps ?? false,
    paths: l.line === false ? () => null : undefined,
    points: l.points ? { show: true, size: 6, stroke: l.colour, fill: l.fill ?? "#fff", width: 1.5 } : { show: false },
    value: (u, v) => (v == null ? "" : num(v, 3)),
  })));
  const draw = (u) => {
    const ctx = u.ctx;
    ctx.save();
    for (const b of bars) {
      const x = u.valToPos(b.x, "x", true), y0 = u.valToPos(b.lo, "y", true), y1 = u.valToPos(b.hi, "y", true);
      ctx.strokeStyle = b.colour || "rgba(0,0,0,0.45)";
      ctx.lineWidth = 6 * devicePixelRatio;
      ctx.beginPath();
      ctx.moveTo(x, y0);
      ctx.lineTo(x, y1);
      ctx.stroke();
    }
    ctx.restore();
  };
  const yValues = lines.flatMap((l) => l.y).concat(bars.flatMap((b) => [b.lo, b.hi])).filter((v) => v !== null && isFinite(v));
  const opts = {
    width: Math.max(320, box.clientWidth || container.clientWidth || 640),
    height,
    scales: { x: { time: false }, y: yValues.length ? { range: (u, lo, hi) => {
      const a = Math.min(lo, ...yValues), b = Math.max(hi, ...yValues), pad = (b - a) * 0.06 || 1;
      return [a - pad, b + pad];
    } } : {} },
    axes: [{ label: xLabel, stroke: "#44515c", grid: { stroke: "#eceff1" } },
           { label: yLabel, stroke: "#44515c", grid: { stroke: "#eceff1" }, size: 60 }],
    series,
    legend: { live: true },
    cursor: { points: { size: 6 } },
    hooks: { draw: [draw] },
  };
  const u = new window.uPlot(opts, data, box);
  charts.add(u);
  return u;
}

/** Hole profiles at one pressing depth: each hole's contour, samples, Z_S and measured Z_E,
 *  the measured centre/end ranges as bars and the nominal head cone. holes: [{hole, name}] */
export function profileChart(container, depth, holes, { detail = true, id } = {}) {
  const lines = [];
  const h0 = holes[0].hole;
  const half = ((h0.head_angle_deg ?? 60) * Math.PI) / 360;
  const xr = depth * Math.tan(half);
  const limit = xr + 6;
  lines.push({ label: "head cone (nominal)", x: [-xr, 0, xr], y: [0, -depth, 0], colour: "#9aa3ab", width: 1 });
  holes.forEach(({ hole, name }, i) => {
    const c = COLOURS[i % COLOURS.length];
    const px = [], py = [];
    hole.profile_x_mm.forEach((x, k) => {
      if (Math.abs(x) <= limit) { px.push(x); py.push(hole.profile_depth_mm[k] === null ? null : -hole.profile_depth_mm[k]); }
    });
    const tag = name ? name + ": " : "";
    lines.push({ label: `${tag}simulated contour`, x: px, y: py, colour: c });
    const sx = hole.sample_x_mm, lo = Math.min(...sx), hi = Math.max(...sx);
    if (detail) {
      lines.push({ label: `${tag}sampled depths`, x: sx, y: hole.sample_depth_mm.map((d) => (d === null ? null : -d)),
                   colour: c, line: false, points: true });
      if (hole.mean_depth_mm !== null)
        lines.push({ label: `${tag}Z_S ${num(hole.mean_depth_mm, 4)} mm`, x: [lo, hi], y: [-hole.mean_depth_mm, -hole.mean_depth_mm],
                     colour: c, dash: [2, 3], width: 1 });
    }
    if (hole.measured_mean_depth_mm !== null && hole.measured_mean_depth_mm !== undefined)
      lines.push({ label: `${tag}measured Z_E ${num(hole.measured_mean_depth_mm, 4)} mm`, x: [lo, hi],
                   y: [-hole.measured_mean_depth_mm, -hole.measured_mean_depth_mm], colour: c, dash: [8, 4], width: 1.5 });
  });
  const bars = [];
  const xend = Math.max(...h0.sample_x_mm);
  if (h0.measured_centre_range_mm) bars.push({ x: 0, lo: -h0.measured_centre_range_mm[0], hi: -h0.measured_centre_range_mm[1] });
  if (h0.measured_end_range_mm) for (const x of [-xend, xend])
    bars.push({ x, lo: -h0.measured_end_range_mm[0], hi: -h0.measured_end_range_mm[1] });
  const note = bars.length ? " (grey bars: measured centre and end depth ranges)" : "";
  return xyChart(container, { title: `pressing depth ${num(depth, 3)} mm${note}`, id,
                              xLabel: "x from the axis [mm]", yLabel: "height relative to the surface [mm]", lines, bars });
}

/** Group holes by pressing depth: [[depth, [{hole, name}]], ...] in depth order. */
export function byDepth(items) {
  const groups = new Map();
  for (const it of items) {
    const d = it.hole.pressing_depth_mm;
    if (!groups.has(d)) groups.set(d, []);
    groups.get(d).push(it);
  }
  return [...groups.entries()].sort((a, b) => a[0] - b[0]);
}

/** A diagnosis' observations: per depth, measured vs the baseline and the best candidate. */
export function observationCharts(parent, observations, best) {
  const container = el("div", { class: "grid2" });
  parent.append(container);
  const final = observations.filter((o) => o.phase === "final" || !o.phase);
  const depths = [...new Set(final.map((o) => o.depth_mm))].sort((a, b) => a - b);
  for (const d of depths) {
    const here = final.filter((o) => o.depth_mm === d);
    const points = here.filter((o) => o.kind === "point" && o.x_mm !== null);
    const means = here.filter((o) => o.kind === "mean" && o.speed_mm_s !== null);
    const [rows, xKey, xLabel] = points.length ? [points, "x_mm", "x from the axis [mm]"]
      : [means, "speed_mm_s", "press speed [mm/s]"];
    if (!rows.length) continue;
    const x = rows.map((o) => o[xKey]);
    const lines = [
      { label: "measured", x, y: rows.map((o) => o.measured_mm), colour: "#111", line: false, points: true, fill: "#111" },
      { label: "simulated (baseline)", x, y: rows.map((o) => o.simulated_mm), colour: COLOURS[1], points: true },
    ];
    if (rows.some((o) => o.best_mm !== null))
      lines.push({ label: `${best} (held-out prediction)`, x, y: rows.map((o) => o.best_mm), colour: COLOURS[2], points: true, dash: [6, 3] });
    xyChart(container, { title: `pressing depth ${num(d, 3)} mm: ${points.length ? "profile" : "mean hole depth Z_E"}`,
                         xLabel, yLabel: "depth [mm]", lines, height: 280 });
  }
}
