// The decode debugger: the settings of one model at a time (each checkpoint keeps its own; the model of the
// selected object is chosen for you, the select shows which), a slider per decoder knob (that model's
// info.models[i].sliders), mode and keep; every change re-runs grouping and PnP on the server's cached
// network output, the other models with the settings they have here, and redraws.

import { postJSON, tracked } from "./api.js";
import { $, S, el, fmt, setStatus } from "./state.js";
import { render, renderPanels } from "./view.js";

const models = () => S.info.models;

function modelLabel(m) {
  return `${m.name}: ${m.obj_ids.map((o) => (S.objects[o] ? S.objects[o].name : `obj ${o}`)).join(", ")}`;
}

function isStored(i) {
  const d = models()[i].decode;
  return Object.keys(d).every((k) => S.modelParams[i][k] === d[k]);
}

export function paramsAreDefault() {
  return !models().length || models().every((_, i) => isStored(i));
}

/** Show model i's settings in the sliders, mode and keep. */
function showModel(i) {
  S.decodeModel = i;
  $("decode-model").value = String(i);
  const m = models()[i];
  const p = S.modelParams[i];
  const box = $("sliders");
  box.replaceChildren();
  for (const s of m.sliders) {
    const input = el("input", { type: "range", id: `slider-${s.name}`, min: s.min, max: s.max, step: s.step });
    input.value = String(p[s.name]);
    const out = el("output", { id: `value-${s.name}` }, String(p[s.name]));
    input.addEventListener("input", () => {
      // Integer knobs have integer steps: parse them as such, so that the API gets an int.
      S.modelParams[i][s.name] = Number.isInteger(s.step) && Number.isInteger(s.min) ? parseInt(input.value, 10)
        : parseFloat(input.value);
      out.textContent = input.value;
      requestDecode();
    });
    box.append(el("label", { for: input.id }, s.label), input, out);
  }
  $("decode-mode").value = p.mode || "paf";
  $("decode-keep").value = p.keep || "best";
  $("decode-which").textContent = `editing ${m.name} (${isStored(i) ? "its stored settings" : "changed"})`;
}

/** Switch the debugger to the model that predicts one of `objIds` (the current one if it does). */
export function followObjects(objIds) {
  if (!models().length) return;
  const cur = models()[S.decodeModel];
  if (objIds.some((o) => cur.obj_ids.includes(o))) return;
  const other = models().find((m) => objIds.some((o) => m.obj_ids.includes(o)));
  if (other) showModel(other.index);
}

export function buildSliders() {
  if (!models().length) return;
  S.modelParams = models().map((m) => ({ ...m.decode }));
  const sel = $("decode-model");
  for (const m of models()) sel.append(el("option", { value: String(m.index) }, modelLabel(m)));
  sel.addEventListener("change", () => showModel(parseInt(sel.value, 10)));
  $("decode-mode").addEventListener("change", () => {
    S.modelParams[S.decodeModel].mode = $("decode-mode").value;
    requestDecode();
  });
  $("decode-keep").addEventListener("change", () => {
    S.modelParams[S.decodeModel].keep = $("decode-keep").value;
    requestDecode();
  });
  $("decode-reset").addEventListener("click", () => {
    const i = S.decodeModel;
    S.modelParams[i] = { ...models()[i].decode };
    showModel(i);
    if (paramsAreDefault()) {
      if (S.overlay) { S.prediction = S.overlay.prediction; render(); renderPanels(); }
    } else requestDecode();
    $("decode-status").textContent = `${models()[i].name}: its stored settings`;
  });
  showModel(0);
}

/** Decode the current frame with every model's settings here; while one decode runs, the latest change
 * waits for it. */
export function requestDecode() {
  if (!S.overlay || !S.info.has_maps) return;
  if (S.decoding) { S.decodeDirty = true; return; }
  S.decoding = true;
  S.decodeDirty = false;
  const id = S.overlay.frame.id;
  const t0 = performance.now();
  const body = { models: models().map((_, i) => (isStored(i) ? null : S.modelParams[i])) };
  $("decode-which").textContent = `editing ${models()[S.decodeModel].name} ` +
    `(${isStored(S.decodeModel) ? "its stored settings" : "changed"})`;
  tracked(postJSON(`/api/frames/${id}/decode`, body))
    .then((pred) => {
      if (S.overlay && S.overlay.frame.id === id) {
        S.prediction = pred;
        render();
        renderPanels();
        const t = pred.timings_ms;
        $("decode-status").textContent = `decoded in ${fmt(t.peaks_grouping + t.pnp, 1)} ms on the server, ` +
          `${fmt(performance.now() - t0, 0)} ms until redrawn; ${pred.instances.length} instance(s)`;
      }
    })
    .catch((e) => setStatus(e.message, true))
    .finally(() => {
      S.decoding = false;
      if (S.decodeDirty) requestDecode();
    });
}
