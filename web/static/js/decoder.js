// The decode debugger: a slider per decoder knob (the server's list, info.sliders), mode and keep;
// every change re-runs grouping and PnP on the server's cached network output and redraws.

import { postJSON, tracked } from "./api.js";
import { $, S, el, fmt, setStatus } from "./state.js";
import { render, renderPanels } from "./view.js";

export function buildSliders() {
  const box = $("sliders");
  const d = S.info.decode;
  if (!d) return;
  S.params = { ...d };
  for (const s of S.info.sliders) {
    const input = el("input", { type: "range", id: `slider-${s.name}`, min: s.min, max: s.max, step: s.step });
    input.value = String(s.value);
    const out = el("output", { id: `value-${s.name}` }, String(s.value));
    input.addEventListener("input", () => {
      // Integer knobs have integer steps: parse them as such, so that the API gets an int.
      S.params[s.name] = Number.isInteger(s.step) && Number.isInteger(s.min) ? parseInt(input.value, 10)
        : parseFloat(input.value);
      out.textContent = input.value;
      requestDecode();
    });
    box.append(el("label", { for: input.id }, s.label), input, out);
  }
  $("decode-mode").value = d.mode || "paf";
  $("decode-keep").value = d.keep || "best";
  $("decode-mode").addEventListener("change", () => { S.params.mode = $("decode-mode").value; requestDecode(); });
  $("decode-keep").addEventListener("change", () => { S.params.keep = $("decode-keep").value; requestDecode(); });
  $("decode-reset").addEventListener("click", () => {
    S.params = { ...S.info.decode };
    for (const s of S.info.sliders) {
      $(`slider-${s.name}`).value = String(s.value);
      $(`value-${s.name}`).textContent = String(s.value);
    }
    $("decode-mode").value = S.params.mode || "paf";
    $("decode-keep").value = S.params.keep || "best";
    if (S.overlay) { S.prediction = S.overlay.prediction; render(); renderPanels(); }
    $("decode-status").textContent = "checkpoint settings";
  });
}

export function paramsAreDefault() {
  const d = S.info.decode;
  return !d || Object.keys(d).every((k) => S.params[k] === d[k]);
}

/** Decode the current frame with S.params; while one decode runs, the latest change waits for it. */
export function requestDecode() {
  if (!S.overlay || !S.info.has_maps) return;
  if (S.decoding) { S.decodeDirty = true; return; }
  S.decoding = true;
  S.decodeDirty = false;
  const id = S.overlay.frame.id;
  const t0 = performance.now();
  tracked(postJSON(`/api/frames/${id}/decode`, S.params))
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
