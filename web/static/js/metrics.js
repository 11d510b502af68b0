// Overlay layer "metrics": a label per estimate (its matched ground truth and first metric, pass or fail) and
// per ground truth without an estimate, placed so that none covers another; and the per-instance table.
// The metric columns are the server's list (info.thresholds, the registry's).

import { drawPlacedLabel, layoutLabels, toScreen } from "./canvas.js";
import { failColour, gtColour, instColour, passColour } from "./colours.js";
import { $, S, checked, el, fmt, hooks } from "./state.js";

function topLeft(pts) {
  const ok = (pts || []).filter((p) => p);
  if (!ok.length) return null;
  return [Math.min(...ok.map((p) => p[0])), Math.min(...ok.map((p) => p[1]))];
}

function metricText(m) {
  return m.value === null ? `${m.name} missed` : `${m.name} ${fmt(m.value)} ${m.unit} ${m.passed ? "pass" : "fail"}`;
}

/** The labels of the current prediction: [{text, anchor (screen), colour, swatch}]. */
function labelItems() {
  const pred = S.prediction;
  const items = [];
  for (const inst of pred.instances) {
    const tl = topLeft(inst.pose && inst.pose.in_front ? inst.pose.box : inst.keypoints);
    if (!tl) continue;
    const obj = S.objects[inst.obj_id];
    const name = obj ? obj.name : `obj ${inst.obj_id}`;
    let text, colour;
    if (inst.matched_gt_id === null) {
      text = `#${inst.index} ${name}: ${inst.pose ? "no ground truth (false positive)" : "no pose"}`;
      colour = inst.pose ? failColour() : "#cccccc";
    } else {
      const m = inst.metrics[0];
      text = `#${inst.index} ${name} -> gt ${inst.matched_gt_id}: ${m ? metricText(m) : "not scored"}`;
      colour = m && m.passed ? passColour() : failColour();
    }
    items.push({ text, anchor: toScreen(tl), colour, swatch: instColour(inst.index) });
  }
  for (const g of pred.ground_truth) {
    if (!g.metrics.length || g.matched !== null) continue; // matched ones are named by their estimate's label
    const tl = topLeft(g.pose && g.pose.in_front ? g.pose.box : g.keypoints);
    if (!tl) continue;
    items.push({ text: `gt ${g.gt_id}: no estimate`, anchor: toScreen(tl), colour: failColour(), swatch: gtColour() });
  }
  return items;
}

export function drawMetricLabels(ctx) {
  hooks.labels = [];
  if (!checked("layer-metrics")) return;
  const placed = layoutLabels(ctx, labelItems());
  for (const it of placed) drawPlacedLabel(ctx, it);
  hooks.labels = placed.map((p) => ({ text: p.text, rect: p.rect }));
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
