// Start-up: read /api/info, build the controls, wire the events, load the frame list and the summary.

import { getJSON, tracked } from "./api.js";
import { setColours } from "./colours.js";
import { buildSliders, followObjects } from "./decoder.js";
import { loadFrames, loadMore, onKey, onListScroll, prefetchFirstPage } from "./frames.js";
import { instanceAt, isolate, showThresholds } from "./metrics.js";
import { $, LAYER_IDS, S, el, setStatus } from "./state.js";
import { loadSummary, watchSummary } from "./summary.js";
import { refreshMaps, render, renderPanels } from "./view.js";

function buildChannelSelects() {
  const heat = $("heatmap-channel");
  const paf = $("paf-edge");
  heat.append(el("option", { value: "max" }, "maximum over all keypoints"));
  paf.append(el("option", { value: "all" }, "all edges"));
  for (const o of S.info.objects) {
    if (!o.has_maps) continue;
    heat.append(el("option", { value: `${o.obj_id}:max` }, `${o.name}: maximum`));
    o.keypoint_names.forEach((name, k) => heat.append(el("option", { value: `${o.obj_id}:${k}` }, `${o.name}: ${k} ${name}`)));
    paf.append(el("option", { value: `${o.obj_id}:all` }, `${o.name}: all edges`));
    o.edges.forEach(([a, b], e) => paf.append(el("option", { value: `${o.obj_id}:${e}` }, `${o.name}: edge ${e} (${a}-${b})`)));
  }
}

// Layer presets: the checkboxes each sets (the others off).
export const PRESETS = {
  maps: ["layer-heatmap", "layer-paf", "layer-peaks", "layer-skeleton"],
  poses: ["layer-pose", "pose-contour", "pose-box", "pose-axes", "layer-gt", "layer-untrained", "layer-metrics"],
  errors: ["layer-skeleton", "layer-pose", "pose-contour", "layer-gt", "layer-kperr", "layer-metrics"],
  everything: LAYER_IDS,
};

function applyPreset(name) {
  const on = new Set(PRESETS[name] || []);
  if (!PRESETS[name]) return;
  for (const id of LAYER_IDS) $(id).checked = on.has(id);
  refreshMaps();
  renderPanels();
}

async function poll() {
  if (!S.info || S.info.source === "ground_truth") return;
  if (S.scored === S.numFrames && S.summaryDone) return;
  await loadFrames();
  await loadSummary();
}

async function init() {
  prefetchFirstPage(); // the list's first page and /api/info at once: the first frame comes sooner
  try {
    S.info = await tracked(getJSON("/api/info"));
  } catch (e) {
    setStatus(String(e.message), true);
    return;
  }
  const info = S.info;
  setColours(info.colours);
  for (const o of info.objects) S.objects[o.obj_id] = o;
  $("dataset").textContent = `${info.dataset}: ${info.num_frames} frames (splits ${info.splits.join(", ")}), ` +
    (info.source === "checkpoints" ? `predictions of ${info.models.map((m) => m.name).join(", ")}` :
      info.source === "results" ? "poses from a results CSV" : "ground truth only");
  $("dataset-note").textContent = info.note ? `What these frames are: ${info.note}.` : "";
  if (!info.has_maps) document.body.classList.add("no-maps");
  const filter = $("obj-filter");
  for (const o of info.objects) filter.append(el("option", { value: String(o.obj_id) }, `${o.name} (${o.obj_id})`));
  buildChannelSelects();
  buildSliders();
  showThresholds();
  for (const id of ["layer-heatmap", "heatmap-channel", "layer-paf", "paf-style", "paf-edge"]) {
    $(id).addEventListener("change", () => { $("preset").value = ""; refreshMaps(); });
  }
  for (const id of ["layer-peaks", "layer-skeleton", "layer-pose", "pose-contour", "pose-box", "pose-axes",
    "layer-gt", "gt-outline", "layer-untrained", "layer-kperr", "layer-metrics", "layer-timings"]) {
    $(id).addEventListener("change", () => { $("preset").value = ""; render(); renderPanels(); });
  }
  $("preset").addEventListener("change", () => applyPreset($("preset").value));
  // The object filter filters the list, its badges (the server counts that object's instances alone) and
  // what is drawn of the frame.
  filter.addEventListener("change", () => {
    if (filter.value) followObjects([parseInt(filter.value, 10)]);
    S.isolated = null;
    $("isolated").textContent = "";
    loadFrames({ reset: true });
    refreshMaps();
    renderPanels();
  });
  // A click on an instance isolates it (others dimmed); a click on it again, elsewhere or Esc shows all.
  $("view").addEventListener("click", (ev) => {
    const r = $("view").getBoundingClientRect();
    const hit = instanceAt(ev.clientX - r.left, ev.clientY - r.top);
    isolate(hit);
    render();
    renderPanels();
  });
  document.addEventListener("keydown", (ev) => {
    if (ev.key === "Escape" && S.isolated) { isolate(null); render(); renderPanels(); }
  });
  watchSummary();
  $("frame-list").addEventListener("scroll", onListScroll, { passive: true });
  $("more-frames").addEventListener("click", () => loadMore());
  // A new order starts at its top: sorted by error, the first failure is selected and in view.
  $("sort").addEventListener("change", () => loadFrames({ first: true }));
  document.addEventListener("keydown", onKey);
  window.addEventListener("resize", () => { S.heat.key = null; refreshMaps(); });
  await loadFrames();
  await loadSummary();
  setInterval(poll, 2000);
}

window.addEventListener("DOMContentLoaded", init);
