// The dataset summary: the paper's AuC table and the accuracy-threshold curves (plotly, served locally).

import { getJSON, tracked } from "./api.js";
import { rgb } from "./colours.js";
import { $, S, el, fmt, setStatus } from "./state.js";

export async function loadSummary() {
  let sm;
  try { sm = await tracked(getJSON("/api/summary")); } catch (e) { setStatus(e.message, true); return; }
  S.summaryDone = sm.complete;
  $("summary-status").textContent = sm.complete ? `${sm.scored} frames scored.` :
    `scoring: ${sm.scored}/${sm.num_frames} frames so far (updates by itself).`;
  const t = $("auc-table");
  t.replaceChildren();
  if (!sm.table.length) {
    t.append(el("caption", {}, S.info.source === "ground_truth" ? "no predictions to score" : "nothing scored yet"));
    return;
  }
  t.append(el("caption", {}, "All figures in %: AuC of ADD(-S) and ADD-S (thresholds to 10 cm) and of the 2D " +
    "projection error (to 40 px); BOP recalls of MSSD and MSPD. n: ground-truth instances."));
  const head = el("tr");
  for (const h of ["object", "ADD(-S) %", "ADD-S %", "2D %", "MSSD %", "MSPD %", "n"]) head.append(el("th", {}, h));
  t.append(head);
  for (const r of sm.table) {
    const tr = el("tr");
    tr.append(el("td", {}, r.key === "mean" ? "mean" : r.name), el("td", {}, fmt(r.add)), el("td", {}, fmt(r.adds)),
      el("td", {}, fmt(r.proj2d)), el("td", {}, fmt(r.mssd)), el("td", {}, fmt(r.mspd)), el("td", {}, String(r.n)));
    if (r.key === "mean") tr.style.fontWeight = "bold";
    t.append(tr);
  }
  if (typeof Plotly === "undefined") { setStatus("plotly.min.js did not load: no curves", true); return; }
  const palette = S.info.colours.palette;
  sm.curves.forEach((panel, n) => {
    const traces = panel.curves.map((c, i) => ({
      x: c.threshold, y: c.accuracy, type: "scatter", mode: "lines", name: c.name,
      line: { color: rgb(palette[i % palette.length]) },
    }));
    const layout = {
      title: { text: `${panel.metric} accuracy-threshold curve` }, margin: { l: 50, r: 10, t: 40, b: 95 },
      xaxis: { title: { text: `threshold (${panel.unit})` }, range: [0, panel.max_threshold] },
      yaxis: { title: { text: "accuracy" }, range: [0, 1] }, showlegend: true,
      // Beneath the plot, never over the curves.
      legend: { orientation: "h", x: 0, xanchor: "left", y: -0.3, yanchor: "top" },
    };
    Plotly.react($(`curve-${n}`), traces, layout, { displayModeBar: false, responsive: true });
  });
}
