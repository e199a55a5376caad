// Shared by every page: the API client (bearer token from sessionStorage), the page frame,
// DOM helpers that never parse HTML from data, and number/time formats.

export const TOKEN_KEY = "dibble.token";
export const FINAL = ["done", "failed", "cancelled"];

export function token() {
  return sessionStorage.getItem(TOKEN_KEY) || "";
}

export class ApiError extends Error {
  constructor(status, body, message) {
    super(message);
    this.status = status;
    this.body = body;
  }
}

function messageOf(body) {
  if (body && typeof body === "object") {
    if (typeof body.message === "string") return body.message;
    if (typeof body.detail === "string") return body.detail;
    if (body.detail !== undefined) return JSON.stringify(body.detail);
  }
  return typeof body === "string" ? body : "";
}

function authHeaders() {
  const t = token();
  return t ? { Authorization: "Bearer " + t } : {};
}

/** Call the JSON API; throws ApiError with the server's message on a 4xx/5xx. */
export async function api(path, { method = "GET", body } = {}) {
  const headers = { Accept: "application/json", ...authHeaders() };
  const init = { method, headers };
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const r = await fetch(path, init);
  const text = await r.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch { data = text; }
  if (r.status === 401) showTokenBar(token() ? "The token was not accepted." : "This service needs a token.");
  if (!r.ok) throw new ApiError(r.status, data, messageOf(data) || `${r.status} ${r.statusText}`);
  return data;
}

/** A text answer of the API (a job's log), with the token; throws ApiError with the server's message. */
export async function apiText(path) {
  const r = await fetch(path, { headers: { Accept: "text/plain", ...authHeaders() } });
  const text = await r.text();
  if (r.status === 401) showTokenBar(token() ? "The token was not accepted." : "This service needs a token.");
  if (!r.ok) {
    let data = text;
    try { data = JSON.parse(text); } catch { /* not JSON: the text itself */ }
    throw new ApiError(r.status, data, messageOf(data) || `${r.status} ${r.statusText}`);
  }
  return text;
}

/** A file of a job as a blob URL (PNG shown inline, downloads), with the token if one is set. */
export async function blobUrl(path) {
  const r = await fetch(path, { headers: authHeaders() });
  if (r.status === 401) showTokenBar("The token was not accepted.");
  if (!r.ok) throw new ApiError(r.status, null, `${path}: ${r.status} ${r.statusText}`);
  return URL.createObjectURL(await r.blob());
}

/** A link that downloads a job's file; with a token it is fetched with the Authorization header. */
export function downloadLink(url, name, text) {
  const a = el("a", { href: url, download: name }, text || name);
  a.addEventListener("click", async (ev) => {
    if (!token()) return; // the browser's own download works without a token
    ev.preventDefault();
    try {
      const href = await blobUrl(url);
      const tmp = el("a", { href, download: name });
      document.body.append(tmp);
      tmp.click();
      tmp.remove();
      setTimeout(() => URL.revokeObjectURL(href), 60000);
    } catch (e) { alert(e.message); }
  });
  return a;
}

// -- DOM ------------------------------------------------------------------------------
/** el("td", {class: "num", title: "..."}, child, "text", ...): text is always textContent. */
export function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") node.className = v;
    else if (k === "dataset") Object.assign(node.dataset, v);
    else if (k.startsWith("on") && typeof v === "function") node.addEventListener(k.slice(2), v);
    else if (k === "style") node.style.cssText = v;
    else node.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children.flat(Infinity)) {
    if (c === undefined || c === null || c === false) continue;
    node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return node;
}

export function clear(node, ...children) {
  node.replaceChildren(...children.flat(Infinity).filter((c) => c !== null && c !== undefined && c !== false));
  return node;
}

export function $(selector) {
  return document.querySelector(selector);
}

export function stateBadge(state) {
  return el("span", { class: "state " + state }, state);
}

export function progressBar(job) {
  const pct = Math.round((job.progress || 0) * 100);
  const bar = el("div", { class: "progress " + job.state, role: "progressbar", "aria-valuenow": pct,
                          "aria-valuemin": 0, "aria-valuemax": 100 },
                 el("div", { class: "fill", style: `width:${pct}%` }), el("span", { class: "pct" }, pct + " %"));
  const eta = job.state === "running" && job.eta_s != null ? " · ETA " + duration(job.eta_s) : "";
  return [bar, el("div", { class: "stage", title: job.stage + eta }, (job.stage || "") + eta)];
}

export function errorBanner(message) {
  return el("div", { class: "banner error", role: "alert" }, message);
}

// -- formats ----------------------------------------------------------------------------
export function duration(s) {
  if (s === null || s === undefined || !isFinite(s)) return "";
  s = Math.max(0, s);
  if (s < 1) return s.toFixed(2) + " s";
  if (s < 60) return s.toFixed(s < 10 ? 1 : 0) + " s";
  const m = Math.floor(s / 60), sec = Math.round(s % 60);
  if (m < 60) return `${m} min ${String(sec).padStart(2, "0")} s`;
  const h = Math.floor(m / 60);
  return `${h} h ${String(m % 60).padStart(2, "0")} min`;
}

export function when(iso) {
  if (!iso) return "";
  const d = new Date(iso);
  if (isNaN(d)) return iso;
  const p = (n) => String(n).padStart(2, "0");
  return `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())} ${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}`;
}

export function num(v, digits = 4) {
  if (v === null || v === undefined) return "";
  if (typeof v !== "number") return String(v);
  if (Number.isInteger(v)) return String(v);
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e7)) return v.toExponential(digits - 1);
  return String(parseFloat(v.toPrecision(digits)));
}

export function fileSize(n) {
  if (n < 1024) return n + " B";
  if (n < 1024 ** 2) return (n / 1024).toFixed(1) + " KiB";
  if (n < 1024 ** 3) return (n / 1024 ** 2).toFixed(1) + " MiB";
  return (n / 1024 ** 3).toFixed(2) + " GiB";
}

/** A value of a result or spec: scalars as text, short arrays inline, the rest as JSON. */
export function valueNode(v) {
  if (v === null || v === undefined) return el("span", { class: "muted" }, "null");
  if (typeof v === "number") return document.createTextNode(num(v, 4));
  if (typeof v === "boolean") return el("span", { class: "mono" }, String(v));
  if (typeof v === "string") return document.createTextNode(v);
  if (Array.isArray(v) && v.length <= 12 && v.every((x) => x === null || typeof x !== "object"))
    return el("span", { class: "mono" }, "[" + v.map((x) => (typeof x === "number" ? num(x, 4) : String(x))).join(", ") + "]");
  const text = JSON.stringify(v, null, 1);
  const label = Array.isArray(v) ? `${v.length} items` : `${Object.keys(v).length} fields`;
  return el("details", {}, el("summary", {}, label), el("pre", {}, text));
}

export function kvTable(obj, keys) {
  const rows = (keys || Object.keys(obj)).filter((k) => k in obj)
    .map((k) => el("tr", {}, el("th", {}, k), el("td", {}, valueNode(obj[k]))));
  return el("table", { class: "data kv" }, el("tbody", {}, rows));
}

// -- the page frame -------------------------------------------------------------------
const NAV = [["/", "Jobs"], ["/submit", "Submit"], ["/compare", "Compare"], ["/docs", "API docs"]];
let health = null;

export function showTokenBar(why) {
  const bar = document.getElementById("token-bar");
  if (!bar) return;
  bar.querySelector(".why").textContent = why;
  bar.classList.add("shown");
  bar.querySelector("input").focus();
}

function frame(here) {
  const nav = el("nav", {}, NAV.map(([href, text]) => el("a", { href, class: href === here ? "here" : null }, text)));
  const auth = el("span", { class: "auth", id: "auth-state" });
  const header = el("header", { class: "top" }, el("a", { class: "brand", href: "/" }, "Dibble"), nav,
                    el("span", { class: "spacer" }), auth,
                    el("button", { type: "button", id: "token-button", onclick: () => showTokenBar("") }, "Token"));
  const input = el("input", { type: "password", id: "token-input", name: "token", autocomplete: "off",
                              placeholder: "the service's DIBBLE_TOKEN", "aria-label": "token" });
  const form = el("form", { id: "token-form" }, el("span", { class: "why" }), el("label", { for: "token-input" }, "Token:"),
                  input, el("button", { type: "submit", class: "primary" }, "Use token"),
                  el("button", { type: "button", id: "token-forget", onclick: () => {
                    sessionStorage.removeItem(TOKEN_KEY); location.reload(); } }, "Forget"),
                  el("span", { class: "muted small" }, "kept for this browser tab only (sessionStorage)"));
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    sessionStorage.setItem(TOKEN_KEY, input.value.trim());
    location.reload();
  });
  document.body.prepend(header, el("div", { id: "token-bar" }, form));
}

/** Build the frame, ask /health whether a token is needed, then run the page. */
export async function start(here, run) {
  frame(here);
  const main = document.querySelector("main");
  try {
    const r = await fetch("/health", { headers: { Accept: "application/json" } });
    health = await r.json();
  } catch (e) {
    main.prepend(errorBanner("The service does not answer: " + e.message));
    return;
  }
  const state = document.getElementById("auth-state");
  if (health.auth_required) {
    state.textContent = token() ? "token set" : "token required";
    if (!token()) {
      showTokenBar("This service needs a token.");
      main.prepend(el("div", { class: "banner info", id: "needs-token" },
                      "Enter the service's token above to see its jobs."));
      return;
    }
  } else {
    state.textContent = "open service (no token)";
    document.getElementById("token-button").classList.add("hidden");
  }
  try {
    await run(main, health);
  } catch (e) {
    main.prepend(errorBanner(e.message));
    throw e;
  }
}

/** setTimeout-chained polling (no overlap); the callback returns false to stop. */
export function poll(fn, ms) {
  let stopped = false;
  const tick = async () => {
    if (stopped) return;
    let again = true;
    try { again = (await fn()) !== false; } catch (e) { console.warn(e); }
    if (again && !stopped) setTimeout(tick, document.hidden ? ms * 3 : ms);
  };
  tick();
  return () => { stopped = true; };
}

export const JOB_ID = /^[0-9a-f]{12}$/;

export function jobIdFromPath() {
  const id = decodeURIComponent(location.pathname.split("/")[2] || "");
  return JOB_ID.test(id) ? id : null;
}
