// Submit a job: one form per kind, generated from the POST /jobs body of /openapi.json.
import { ApiError, api, clear, el, errorBanner, start } from "./common.js";
import { resolver, specForm } from "./form.js";

start("/submit", async (main) => {
  const schema = await (await fetch("/openapi.json")).json();
  const components = schema.components.schemas;
  const resolve = resolver(components);
  const body = schema.paths["/jobs"].post.requestBody.content["application/json"].schema;
  const mapping = (body.discriminator && body.discriminator.mapping) || {};
  const kinds = Object.keys(mapping).length ? Object.keys(mapping)
    : (body.oneOf || []).map((r) => resolve(r).properties.kind.const);
  const specOf = (kind) => (mapping[kind] ? resolve({ $ref: mapping[kind] })
    : (body.oneOf || []).map(resolve).find((s) => s.properties.kind.const === kind));

  const query = new URLSearchParams(location.search);
  let prefill = null;
  try { prefill = query.get("spec") ? JSON.parse(query.get("spec")) : null; } catch { prefill = null; }
  let kind = kinds.includes(query.get("kind")) ? query.get("kind")
    : prefill && kinds.includes(prefill.kind) ? prefill.kind : kinds.includes("press") ? "press" : kinds[0];

  const tabs = el("div", { class: "kinds", role: "tablist" });
  const title = el("h2");
  const about = el("p", { class: "muted" });
  const banner = el("div", { id: "form-message" });
  const holder = el("div");
  const submit = el("button", { type: "submit", class: "primary", id: "submit-job" }, "Submit");
  const preview = el("pre", { id: "body-preview", class: "small" });
  const form = el("form", { class: "spec", id: "spec-form", novalidate: true },
                  banner, holder, el("div", { class: "row", style: "margin-top:12px" }, submit,
                  el("details", {}, el("summary", {}, "request body"), preview)));
  clear(main, el("h1", {}, "Submit a job"), el("div", { class: "card" }, tabs, title, about, form));

  let current = null;
  function show(k, values) {
    kind = k;
    for (const b of tabs.children) b.classList.toggle("on", b.dataset.kind === k);
    const spec = specOf(k);
    title.textContent = k;
    about.textContent = spec.description || "";
    current = specForm(k, spec, resolve, values);
    holder.replaceChildren(current.node);
    banner.replaceChildren();
    const url = new URL(location.href);
    url.searchParams.set("kind", k);
    url.searchParams.delete("spec");
    history.replaceState(null, "", url);
    form.dataset.kind = k;
    preview.textContent = JSON.stringify(current.body().body, null, 1);
  }

  tabs.append(...kinds.map((k) => el("button", { type: "button", dataset: { kind: k }, role: "tab",
                                                   onclick: () => show(k) }, k)));
  // a spec to start from (the job page's "submit again"): its values fill the form
  show(kind, prefill && prefill.kind === kind ? prefill : null);

  form.addEventListener("input", () => { preview.textContent = JSON.stringify(current.body().body, null, 1); });
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    current.clearErrors();
    banner.replaceChildren();
    const { body, errors } = current.body();
    preview.textContent = JSON.stringify(body, null, 1);
    if (errors.length) {
      current.showErrors(errors);
      return;
    }
    submit.disabled = true;
    try {
      const job = await api("/jobs", { method: "POST", body });
      location.href = `/job/${job.id}`;
    } catch (e) {
      submit.disabled = false;
      if (e instanceof ApiError && e.status === 422 && e.body && Array.isArray(e.body.detail)) {
        const rest = current.showErrors(e.body.detail);
        banner.replaceChildren(errorBanner("The service refused the spec: " + (e.body.message || e.message)));
        if (rest.length) banner.append(el("ul", { class: "small" }, rest.map((d) => el("li", {}, d.msg))));
        const firstBad = form.querySelector(".field.invalid input, .field.invalid select, .field.invalid textarea");
        if (firstBad) firstBad.focus();
      } else {
        banner.replaceChildren(errorBanner(`${e.status || ""} ${e.message}`));
      }
    }
  });
});
