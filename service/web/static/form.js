// A job-spec form generated from a JSON schema (the components of /openapi.json).
//
// Every property becomes a field: numbers and integers an <input type=number> (its range
// and unit from the schema), enums a <select>, booleans a checkbox, arrays of numbers or
// strings a comma-separated list, anything else (objects, arrays of objects) JSON text;
// a property with several alternatives (anyOf) gets a <select> of its fixed values plus one
// entry per free-form alternative. The form does not hold back what the schema forbids:
// the server checks the spec and its 422 names each field at fault, shown next to it.

import { el } from "./common.js";

export function resolver(components) {
  return function resolve(schema) {
    let s = schema || {};
    for (let i = 0; i < 8 && s.$ref; i++) s = components[s.$ref.split("/").pop()] || {};
    return s;
  };
}

const UNITS = [["_mm_s", "mm/s"], ["_mm", "mm"], ["_J_m2", "J/m²"], ["_Pa", "Pa"], ["_kg_m3", "kg/m³"],
               ["_deg", "°"], ["_N", "N"], ["_s", "s"]];

export function unitOf(name) {
  const hit = UNITS.find(([suffix]) => name.endsWith(suffix));
  return hit ? hit[1] : "";
}

/** "(0, 40]" from a schema's minimum/maximum and their exclusive forms. */
export function rangeText(s) {
  const lo = s.exclusiveMinimum ?? s.minimum, hi = s.exclusiveMaximum ?? s.maximum;
  if (lo === undefined && hi === undefined) return "";
  const left = s.exclusiveMinimum !== undefined ? "(" : "[";
  const right = s.exclusiveMaximum !== undefined ? ")" : "]";
  return `${left}${lo ?? "-∞"}, ${hi ?? "∞"}${right}`;
}

function simple(s) {
  return s && (s.type === "number" || s.type === "integer" || s.type === "string" || s.type === "boolean");
}

function describeAlt(s, resolve) {
  if (s.type === "array") {
    const items = resolve(s.items || {});
    return simple(items) ? `list of ${items.type}s` : `rows (JSON)`;
  }
  if (s.type === "object" || s.properties) return "object (JSON)";
  return s.type || "value";
}

/** One input for one schema alternative; returns {node, read(), write(value)}. */
function input(id, s, resolve, nullable) {
  if (s.const !== undefined) {
    return { node: el("span", { class: "mono", id }, JSON.stringify(s.const)), read: () => ({ set: true, value: s.const }),
             write: () => {} };
  }
  if (Array.isArray(s.enum)) {
    const sel = el("select", { id }, nullable ? el("option", { value: "" }, "(none)") : null,
                   s.enum.map((v) => el("option", { value: JSON.stringify(v) }, String(v))));
    return { node: sel, read: () => (sel.value === "" ? { set: false } : { set: true, value: JSON.parse(sel.value) }),
             write: (v) => { sel.value = v === null || v === undefined ? "" : JSON.stringify(v); } };
  }
  if (s.type === "boolean") {
    const box = el("input", { type: "checkbox", id });
    return { node: box, read: () => ({ set: true, value: box.checked }), write: (v) => { box.checked = !!v; } };
  }
  if (s.type === "number" || s.type === "integer") {
    const box = el("input", { type: "number", id, step: s.type === "integer" ? "1" : "any", inputmode: "decimal",
                              placeholder: nullable ? "none" : "" });
    return { node: box,
             read: () => {
               const text = box.value.trim();
               if (text === "") return { set: false };
               return { set: true, value: Number(text) };
             },
             write: (v) => { box.value = v === null || v === undefined ? "" : String(v); } };
  }
  if (s.type === "array") {
    const items = resolve(s.items || {});
    if (simple(items)) {
      const numeric = items.type === "number" || items.type === "integer";
      const box = el("input", { type: "text", id, placeholder: "comma-separated" + (nullable ? " (empty: none)" : ""), size: 40 });
      return { node: box,
               read: () => {
                 const text = box.value.trim();
                 if (text === "") return { set: false };
                 const parts = text.split(/[,;\s]+/).filter(Boolean);
                 return { set: true, value: parts.map((p) => (numeric && p !== "" && isFinite(Number(p)) ? Number(p) : p)) };
               },
               write: (v) => { box.value = Array.isArray(v) ? v.join(", ") : ""; } };
    }
  }
  if (s.type === "string") {
    const box = el("input", { type: "text", id, maxlength: s.maxLength, size: 30 });
    return { node: box, read: () => (box.value === "" ? { set: false } : { set: true, value: box.value }),
             write: (v) => { box.value = v ?? ""; } };
  }
  // objects, arrays of objects, anything else: JSON text
  const area = el("textarea", { id, rows: 4, placeholder: "JSON" });
  return { node: area,
           read: () => {
             const text = area.value.trim();
             if (text === "") return { set: false };
             try { return { set: true, value: JSON.parse(text) }; } catch (e) { return { set: false, error: "not valid JSON: " + e.message }; }
           },
           write: (v) => { area.value = v === undefined ? "" : JSON.stringify(v, null, 1); } };
}

/** A field (label, input, unit, help text, error slot) for one property. */
function field(kind, name, prop, required, resolve) {
  const id = `f-${kind}-${name}`;
  const alts = (prop.anyOf || prop.oneOf || [prop]).map(resolve);
  const nonNull = alts.filter((a) => a.type !== "null");
  const nullable = nonNull.length < alts.length;
  let widget;
  if (nonNull.length <= 1) {
    const only = nonNull[0] || {};
    const merged = { ...only, ...(prop.anyOf || prop.oneOf ? {} : prop) };
    widget = input(id, merged, resolve, nullable);
  } else {
    // choices: the fixed values, then one entry per free-form alternative with its own input
    const choices = [], free = [];
    for (const a of nonNull) {
      if (a.const !== undefined) choices.push({ label: String(a.const), value: a.const });
      else if (Array.isArray(a.enum)) for (const v of a.enum) choices.push({ label: String(v), value: v });
      else free.push(a);
    }
    const sel = el("select", { id }, nullable ? el("option", { value: "null" }, "(none)") : null,
                   choices.map((c) => el("option", { value: "v" + JSON.stringify(c.value) }, c.label)),
                   free.map((a, i) => el("option", { value: "f" + i }, describeAlt(a, resolve) + "…")));
    const subs = free.map((a, i) => input(`${id}-alt${i}`, a, resolve, false));
    const holder = el("div", { class: "alt" }, subs.map((sub) => sub.node));
    const show = () => subs.forEach((sub, i) => sub.node.classList.toggle("hidden", sel.value !== "f" + i));
    sel.addEventListener("change", show);
    widget = {
      node: el("div", {}, sel, holder),
      read: () => {
        const v = sel.value;
        if (v === "null") return { set: true, value: null };
        if (v.startsWith("v")) return { set: true, value: JSON.parse(v.slice(1)) };
        return subs[Number(v.slice(1))].read();
      },
      write: (value) => {
        if (value === null || value === undefined) { sel.value = nullable ? "null" : sel.options[0].value; }
        else {
          const fixed = choices.find((c) => JSON.stringify(c.value) === JSON.stringify(value));
          if (fixed) sel.value = "v" + JSON.stringify(value);
          else {
            const i = free.findIndex((a) => (a.type === "array") === Array.isArray(value));
            if (i >= 0) { sel.value = "f" + i; subs[i].write(value); }
          }
        }
        show();
      },
    };
    show();
  }
  const unit = unitOf(name);
  const range = nonNull.length === 1 ? rangeText(nonNull[0]) : "";
  const help = [prop.description, !prop.description && range ? `allowed: ${range}` : "",
                prop.default !== undefined ? `default: ${JSON.stringify(prop.default)}` : "",
                required ? "required" : ""].filter(Boolean).join(" · ");
  const node = el("div", { class: "field", dataset: { field: name } },
                  el("label", { class: "name", for: id }, name, required ? el("span", { class: "required", title: "required" }, "*") : null),
                  el("div", {}, widget.node, unit ? el("span", { class: "unit" }, unit) : null),
                  el("div", { class: "help" }, help),
                  el("div", { class: "field-error", id: `${id}-error`, role: "alert", dataset: { errorFor: name } }));
  if (prop.default !== undefined) widget.write(prop.default);
  return { name, node, read: widget.read, write: widget.write, required };
}

/** The form of one job kind: {node, body() -> {body, errors}, showErrors(detail), clearErrors()}. */
export function specForm(kind, schema, resolve, values = null) {
  const props = schema.properties || {};
  const required = new Set(schema.required || []);
  const fields = Object.entries(props).filter(([name]) => name !== "kind")
    .map(([name, prop]) => {
      const full = prop.$ref ? { ...resolve(prop), ...Object.fromEntries(Object.entries(prop).filter(([k]) => k !== "$ref")) } : prop;
      return field(kind, name, full, required.has(name) && full.default === undefined, resolve);
    });
  for (const f of fields) if (values && f.name in values) f.write(values[f.name]);
  const node = el("div", { class: "fields" }, fields.map((f) => f.node));

  function clearErrors() {
    for (const f of fields) {
      f.node.classList.remove("invalid");
      f.node.querySelector(".field-error").textContent = "";
    }
  }

  function mark(name, message) {
    const f = fields.find((x) => x.name === name);
    if (!f) return false;
    f.node.classList.add("invalid");
    const slot = f.node.querySelector(".field-error");
    slot.textContent = slot.textContent ? slot.textContent + "\n" + message : message;
    return true;
  }

  return {
    node,
    fields,
    clearErrors,
    /** The body to send: kind plus every field that has a value (the rest take the server's default). */
    body() {
      const body = { kind }, errors = [];
      for (const f of fields) {
        const r = f.read();
        if (r.error) errors.push({ field: f.name, msg: `${f.name}: ${r.error}` });
        else if (r.set) body[f.name] = r.value;
      }
      return { body, errors };
    },
    /** Put each problem of a 422 next to its field (the first part of its dotted name);
     *  returns the problems that name no field of the form. */
    showErrors(detail) {
      const rest = [];
      for (const d of detail || []) {
        const top = String(d.field || "").split(".")[0];
        if (!mark(top, d.msg)) rest.push(d);
      }
      return rest;
    },
  };
}
