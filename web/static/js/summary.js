// The dataset summary: the table of kppaf eval (its headers and columns: ADD, ADD-S and 2D AuC, detected %,
// n, then BOP's MSSD and MSPD recalls; and the median depth ratio and each keypoint's median 2D error) and
// the accuracy-threshold curves. plotly (served locally) is loaded only when the summary is opened: the
// page's first frame does not wait for it. A click on a table cell or a curve point lists the instances
// behind it, each opening its frame.

import { getJSON, tracked } from "./api.js";
import { rgb } from "./colours.js";
import { openFrame } from "./frames.js";
import { $, S, el, fmt, hooks, setStatus } from "./state.js";

let plotly = null; // the promise of plotly's script, once the summary was opened
let last = null; // the latest /api/summary

function loadPlotly() {
  if (!plotly) {
    plotly = new Promise((resolve, reject) => {
      const s = el("script", { src: "/vendor/plotly.min.js" });
      s.onload = () => resolve(window.Plotly);
      s.onerror = () => reject(new Error("plotly.min.js did not load: no curves"));
      document.head.append(s);
    });
  }
  return plotly;
}

// The columns: [header (kppaf eval's), value of a row, digits, metric the cell's instances are sorted by].
const COLUMNS = [
  ["ADD", (r) => r.add, 1, "ADD"], ["ADD-S", (r) => r.adds, 1, "ADD-S"], ["2D", (r) => r.proj2d, 1, "2D"],
  ["detected %", (r) => r.detected, 1, "ADD"], ["n", (r) => r.n, 0, "ADD"],
  // BOP's recalls as kppaf eval prints them: fractions, three digits.
  ["MSSD", (r) => (r.mssd === null ? null : r.mssd / 100), 3, "MSSD"],
  ["MSPD", (r) => (r.mspd === null ? null : r.mspd / 100), 3, "MSPD"],
  ["depth ratio", (r) => r.depth_ratio, 2, "ADD"],
];

/** List the instances behind a figure (obj_id, metric; maxError: a curve point's threshold). */
export async function listInstances(objId, metric, maxError) {
  const q = new URLSearchParams({ obj_id: String(objId), metric });
  if (maxError !== undefined && maxError !== null) q.set("max_error", String(maxError));
  let got;
  try { got = await tracked(getJSON(`/api/summary/frames?${q}`)); } catch (e) { setStatus(e.message, true); return; }
  const box = $("summary-frames");
  box.replaceChildren();
  const obj = S.objects[objId];
  const what = maxError === undefined || maxError === null ? "all instances" : `error <= ${fmt(maxError, 2)}`;
  box.append(el("div", {}, `${obj ? obj.name : objId}, ${got.metric} (${what}): ${got.instances.length} ` +
    "instance(s), worst first; click one to open its frame."));
  for (const it of got.instances) {
    const b = el("button", { type: "button", "data-frame": it.frame_id },
      `${it.frame_id} gt ${it.gt_id}: ${it.error === null ? "missed" : fmt(it.error)}`);
    b.addEventListener("click", () => openFrame(it.frame_id));
    box.append(b);
  }
  hooks.listed = got.instances.length;
}

function renderTable(sm) {
  const t = $("auc-table");
  t.replaceChildren();
  if (!sm.table.length) {
    t.append(el("caption", {}, S.info.source === "ground_truth" ? "no predictions to score" : "nothing scored yet"));
    return;
  }
  t.append(el("caption", {}, "As kppaf eval: AuC (%) of ADD(-S) and ADD-S (thresholds to 10 cm) and of the 2D " +
    "projection error (to 40 px); detected %: targets given a pose on at least 4 keypoints; n: ground-truth " +
    "instances; BOP recalls of MSSD and MSPD (0 to 1); depth ratio: median estimated / true distance; " +
    "keypoints: each keypoint's median 2D error in px. Click a cell for its instances."));
  const head = el("tr");
  const nKp = Math.max(0, ...sm.table.map((r) => r.keypoint_err_px.length));
  for (const h of ["object", ...COLUMNS.map((c) => c[0]), ...(nKp ? ["keypoints px"] : [])]) head.append(el("th", {}, h));
  t.append(head);
  for (const r of sm.table) {
    const tr = el("tr", { "data-key": r.key });
    tr.append(el("td", {}, r.key === "mean" ? "mean" : r.name));
    for (const [h, value, digits, metric] of COLUMNS) {
      const v = value(r);
      const td = el("td", { "data-col": h }, digits === 0 ? String(v) : fmt(v, digits));
      if (r.key !== "mean") {
        td.classList.add("link");
        td.addEventListener("click", () => listInstances(parseInt(r.key, 10), metric));
      }
      tr.append(td);
    }
    if (nKp) tr.append(el("td", { class: "kp-medians" }, r.keypoint_err_px.map((e) => fmt(e, 0)).join(" ")));
    if (r.key === "mean") tr.style.fontWeight = "bold";
    t.append(tr);
  }
}

async function drawCurves(sm) {
  let P;
  try { P = await loadPlotly(); } catch (e) { setStatus(e.message, true); return; }
  const palette = S.info.colours.palette;
  sm.curves.forEach((panel, n) => {
    const traces = panel.curves.map((c, i) => ({
      x: c.threshold, y: c.accuracy, type: "scatter", mode: "lines", name: c.name, meta: c.obj_id,
      line: { color: rgb(palette[i % palette.length]) },
    }));
    const layout = {
      title: { text: `${panel.metric} accuracy-threshold curve` }, margin: { l: 50, r: 10, t: 40, b: 95 },
      xaxis: { title: { text: `threshold (${panel.unit})` }, range: [0, panel.max_threshold] },
      yaxis: { title: { text: "accuracy" }, range: [0, 1] }, showlegend: true, hovermode: "closest",
      // Beneath the plot, never over the curves.
      legend: { orientation: "h", x: 0, xanchor: "left", y: -0.3, yanchor: "top" },
    };
    const div = $(`curve-${n}`);
    P.react(div, traces, layout, { displayModeBar: false, responsive: true });
    if (!div.dataset.clicks) {
      div.dataset.clicks = "1";
      div.on("plotly_click", (ev) => {
        const p = ev.points[0];
        listInstances(p.data.meta, div.dataset.metric, p.x);
      });
    }
    div.dataset.metric = panel.metric;
  });
  hooks.curvesDrawn = (hooks.curvesDrawn || 0) + 1;
}

export async function loadSummary() {
  let sm;
  try { sm = await tracked(getJSON("/api/summary")); } catch (e) { setStatus(e.message, true); return; }
  last = sm;
  S.summaryDone = sm.complete;
  $("summary-status").textContent = sm.complete ? `${sm.scored} frames scored.` :
    `scoring: ${sm.scored}/${sm.num_frames} frames so far (updates by itself).`;
  renderTable(sm);
  if ($("summary").open && sm.table.length) await drawCurves(sm);
}

/** Opening the summary loads plotly and draws the curves of the latest summary. */
export function watchSummary() {
  $("summary").addEventListener("toggle", () => {
    if ($("summary").open && last && last.table.length) drawCurves(last);
  });
}
