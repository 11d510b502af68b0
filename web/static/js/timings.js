// Layer "timings": the per-stage timings in their table beside the image (never over it).

import { $, S, checked, el, fmt } from "./state.js";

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
