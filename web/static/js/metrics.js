// Overlay layer "metrics": a label per scored ground truth on the canvas (its first metric, pass or fail),
// and the per-instance table. The metric columns are the server's list (info.thresholds, the registry's).

import { label, toScreen } from "./canvas.js";
import { instColour } from "./colours.js";
import { $, S, checked, el, fmt } from "./state.js";

function topLeft(pose) {
  const pts = (pose && pose.box ? pose.box : []).filter((p) => p);
  if (!pts.length) return null;
  return [Math.min(...pts.map((p) => p[0])), Math.min(...pts.map((p) => p[1]))];
}

export function drawMetricLabels(ctx) {
  if (!checked("layer-metrics")) return;
  for (const g of S.prediction.ground_truth) {
    if (!g.metrics.length) continue;
    const tl = topLeft(g.pose);
    if (!tl) continue;
    const m = g.metrics[0];
    const text = m.value === null ? `gt ${g.gt_id}: no estimate` :
      `gt ${g.gt_id}: ${m.name} ${fmt(m.value)} ${m.unit} ${m.passed ? "pass" : "fail"}`;
    const p = toScreen(tl);
    label(ctx, text, [Math.max(2, p[0]), Math.max(14, p[1] - 4)], m.passed ? "#7CFC00" : "#ff6b6b");
  }
}

export function showThresholds() {
  $("thresholds").textContent = "Pass when below: " +
    S.info.thresholds.map((t) => `${t.name} ${t.threshold}`).join(", ") + ".";
}

export function renderMetricsTable() {
  const pred = S.prediction;
  $("metrics-panel").hidden = !checked("layer-metrics");
  if (!pred) return;
  const names = S.info.thresholds.map((t) => t.name);
  const mt = $("metrics-table");
  mt.replaceChildren();
  const head = el("tr");
  for (const h of ["instance", "object", "keypoints", "reprojection px", ...names]) head.append(el("th", {}, h));
  mt.append(head);
  for (const g of pred.ground_truth) {
    const tr = el("tr");
    const inst = g.matched === null ? null : pred.instances[g.matched];
    const obj = S.objects[g.obj_id];
    const swatch = inst ? `#${inst.index}` : "none";
    tr.append(el("td", { style: inst ? `color:${instColour(inst.index)}` : "" }, `gt ${g.gt_id} <- ${swatch}`),
      el("td", {}, obj ? obj.name : String(g.obj_id)),
      el("td", {}, inst ? String(inst.num_keypoints) : "-"),
      el("td", {}, inst ? fmt(inst.reproj_error_px, 2) : "-"));
    for (const n of names) {
      const m = g.metrics.find((x) => x.name === n);
      if (!m) { tr.append(el("td", {}, "-")); continue; }
      const text = m.value === null ? "missed" : `${fmt(m.value)} ${m.unit} ${m.passed ? "pass" : "fail"}`;
      tr.append(el("td", { class: m.passed ? "pass" : "fail", title: `threshold ${fmt(m.threshold, 2)} ${m.unit}` }, text));
    }
    mt.append(tr);
  }
  for (const inst of pred.instances.filter((i) => i.matched_gt_id === null)) {
    const tr = el("tr");
    const obj = S.objects[inst.obj_id];
    tr.append(el("td", { style: `color:${instColour(inst.index)}` }, `#${inst.index} (no ground truth)`),
      el("td", {}, obj ? obj.name : String(inst.obj_id)), el("td", {}, String(inst.num_keypoints)),
      el("td", {}, fmt(inst.reproj_error_px, 2)));
    for (let n = 0; n < names.length; n++) tr.append(el("td", {}, inst.pose ? "false positive" : "no pose"));
    mt.append(tr);
  }
}
