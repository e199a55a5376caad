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

// -- charts drawn on a plain canvas (a map of cells, horizontal bars) ----------------------
const painters = new Set();
addEventListener("resize", () => {
  for (const p of painters) if (Math.abs(p.box.clientWidth - p.width) > 8) p.paint();
});

/** A canvas as wide as its box, in device pixels; draw(ctx, width, height) in CSS pixels,
 *  again whenever the box changes width. */
function canvasIn(box, height, draw, label) {
  const canvas = el("canvas", { role: "img", "aria-label": label });
  box.append(canvas);
  const p = { box, width: 0 };
  p.paint = () => {
    const w = Math.max(320, box.clientWidth || 640), dpr = window.devicePixelRatio || 1;
    p.width = w;
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(height * dpr);
    canvas.style.width = w + "px";
    canvas.style.height = height + "px";
    const ctx = canvas.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, height);
    ctx.font = "12px system-ui, -apple-system, 'Segoe UI', Roboto, sans-serif";
    ctx.textBaseline = "middle";
    draw(ctx, w, height);
  };
  p.paint();
  painters.add(p);
  return canvas;
}

/** Blue (t = -1) through white (0) to red (+1). */
export function diverging(t) {
  const lo = [33, 102, 172], mid = [247, 247, 247], hi = [178, 24, 43];
  const s = Math.max(-1, Math.min(1, t || 0)), end = s < 0 ? lo : hi, a = Math.abs(s);
  const c = mid.map((m, i) => Math.round(m + (end[i] - m) * a));
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}

/**
 * A map of cells: rows × cols, each coloured by its value on a diverging scale [-scale, scale]
 * and labelled with it; null cells stay grey. value(r, c) -> number | null.
 * legend: [negative meaning, positive meaning] shown under the map with the colour scale.
 */
export function cellMap(container, { title, rows, cols, value, scale, unit = "", legend, id }) {
  const box = el("div", { class: "chart cellmap", id, dataset: { rows: rows.length, cols: cols.length } },
                 title ? el("h3", {}, title) : null);
  container.append(box);
  const cellH = 30, headH = 26;
  canvasIn(box, headH + rows.length * cellH + 4, (ctx, w) => {
    const labelW = Math.min(w * 0.4, 16 + Math.max(0, ...rows.map((r) => ctx.measureText(r).width)));
    const cellW = (w - labelW) / Math.max(1, cols.length);
    const every = Math.max(1, Math.ceil((Math.max(0, ...cols.map((c) => ctx.measureText(c).width)) + 8) / cellW));
    ctx.fillStyle = "#44515c";
    ctx.textAlign = "center";
    cols.forEach((c, j) => { if (j % every === 0) ctx.fillText(c, labelW + (j + 0.5) * cellW, headH / 2); });
    rows.forEach((r, i) => {
      const y = headH + i * cellH;
      ctx.textAlign = "right";
      ctx.fillStyle = "#44515c";
      ctx.fillText(r, labelW - 8, y + cellH / 2);
      cols.forEach((c, j) => {
        const v = value(i, j), x = labelW + j * cellW;
        ctx.fillStyle = v === null || v === undefined ? "#eceff1" : diverging(v / (scale || 1));
        ctx.fillRect(x + 1, y + 1, cellW - 2, cellH - 2);
        if (v === null || v === undefined) return;
        ctx.fillStyle = Math.abs(v / (scale || 1)) > 0.6 ? "#fff" : "#1d2329";
        ctx.textAlign = "center";
        if (ctx.measureText(num(v, 2)).width < cellW - 4) ctx.fillText(num(v, 2), x + cellW / 2, y + cellH / 2);
      });
    });
  }, title || "map");
  const bar = el("span", { class: "scale-bar", style: `background:linear-gradient(90deg, ${diverging(-1)}, ${diverging(0)}, ${diverging(1)})` });
  box.append(el("div", { class: "map-legend small" }, el("span", {}, `−${num(scale, 2)} ${unit}`), bar,
                el("span", {}, `+${num(scale, 2)} ${unit}`),
                legend ? el("span", { class: "muted" }, `blue: ${legend[0]}; red: ${legend[1]}`) : null));
  return box;
}

/**
 * Horizontal bars from zero: items [{label, value, colour, note}] (value null: no bar, "not run").
 * ticks: the value axis' grid values; format(v) the text at a bar's end.
 */
export function barsChart(container, { title, items, xLabel, ticks = [], format = (v) => num(v, 3), id }) {
  const box = el("div", { class: "chart bars", id, dataset: { bars: items.length } }, title ? el("h3", {}, title) : null);
  container.append(box);
  const rowH = 28, axisH = 34;
  const values = items.map((it) => it.value).filter((v) => v !== null && isFinite(v));
  const lo = Math.min(0, ...values, ...ticks), hi = Math.max(0, ...values, ...ticks);
  canvasIn(box, items.length * rowH + axisH + 6, (ctx, w) => {
    const labelW = Math.min(w * 0.35, 16 + Math.max(0, ...items.map((it) => ctx.measureText(it.label).width)));
    const noteW = Math.min(w * 0.3, 16 + Math.max(0, ...items.map((it) => ctx.measureText(`${format(it.value ?? 0)}  ${it.note || ""}`).width)));
    const x0 = labelW, x1 = w - noteW, span = hi - lo || 1;
    const X = (v) => x0 + ((v - lo) / span) * (x1 - x0);
    const bottom = items.length * rowH;
    ctx.strokeStyle = "#eceff1";
    ctx.fillStyle = "#44515c";
    ctx.textAlign = "center";
    for (const t of ticks) {
      ctx.beginPath(); ctx.moveTo(X(t), 0); ctx.lineTo(X(t), bottom); ctx.stroke();
      ctx.fillText(format(t), X(t), bottom + 10);
    }
    if (xLabel) ctx.fillText(xLabel, (x0 + x1) / 2, bottom + 26);
    items.forEach((it, i) => {
      const y = i * rowH;
      ctx.textAlign = "right";
      ctx.fillStyle = "#1d2329";
      ctx.fillText(it.label, labelW - 8, y + rowH / 2);
      ctx.textAlign = "left";
      if (it.value === null || it.value === undefined || !isFinite(it.value)) {
        ctx.fillStyle = "#5f6b76";
        ctx.fillText(it.note || "no value", X(0) + 6, y + rowH / 2);
        return;
      }
      const a = X(Math.min(0, it.value)), b = X(Math.max(0, it.value));
      ctx.fillStyle = it.colour || COLOURS[0];
      ctx.fillRect(a, y + 5, Math.max(1, b - a), rowH - 10);
      ctx.fillStyle = "#1d2329";
      ctx.fillText(`${format(it.value)}  ${it.note || ""}`, Math.max(b, X(0)) + 6, y + rowH / 2);
    });
    ctx.strokeStyle = "#1d2329";
    ctx.beginPath(); ctx.moveTo(X(0), 0); ctx.lineTo(X(0), bottom); ctx.stroke();
  }, title || "bars");
  box.append(el("ul", { class: "bar-legend small" }, items.map((it) => el("li", { dataset: { label: it.label } },
    el("span", { class: "swatch", style: `background:${it.colour || COLOURS[0]}` }), it.label, ": ",
    it.value === null || it.value === undefined ? "—" : format(it.value), it.note ? el("span", { class: "muted" }, " · " + it.note) : null))));
  return box;
}
