// Overlay layer "timings": the per-stage timings on the canvas and in their table.

import { label } from "./canvas.js";
import { $, S, checked, el, fmt } from "./state.js";

export function drawTimings(ctx) {
  if (!checked("layer-timings")) return;
  const lines = Object.entries(S.prediction.timings_ms).map(([k, v]) => `${k}: ${fmt(v, 1)} ms`);
  const cv = $("view");
  lines.forEach((line, n) => label(ctx, line, [cv.width - 170, 16 + 16 * n], "#ffffff"));
}

export function renderTimingsTable() {
  $("timings-panel").hidden = !checked("layer-timings");
  if (!S.prediction) return;
  const tt = $("timings-table");
  tt.replaceChildren();
  for (const [k, v] of Object.entries(S.prediction.timings_ms)) {
    const tr = el("tr");
    tr.append(el("td", {}, k), el("td", {}, `${fmt(v, 2)} ms`));
    tt.append(tr);
  }
}
