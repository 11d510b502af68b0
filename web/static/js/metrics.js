// Overlay layer "metrics": a label per estimate (its matched ground truth and first metric, pass or fail) and
// per missed target, placed so that none covers another, each joined to its instance by a leader line in the
// instance's colour; and the per-instance table, with why a pose is off (depth ratio, lateral and rotation
// error, score, inliers, each keypoint's 2D error). A click on a row isolates its instance.
// The metric columns are the server's list (info.thresholds, the registry's).

import { drawPlacedLabel, layoutLabels, toScreen } from "./canvas.js";
import { failColour, gtColour, instColour, noPoseColour, passColour } from "./colours.js";
import { untrained } from "./ground_truth.js";
import { $, S, alphaOf, checked, el, fmt, hooks, objectShown } from "./state.js";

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
    if (alphaOf(inst.obj_id, inst.index, inst.matched_gt_id) < 1) continue;
    const tl = topLeft(inst.pose && inst.pose.in_front ? inst.pose.box : inst.keypoints);
    if (!tl) continue;
    const obj = S.objects[inst.obj_id];
    const name = obj ? obj.name : `obj ${inst.obj_id}`;
    let text, colour;
    if (inst.matched_gt_id === null) {
      text = `#${inst.index} ${name}: ${inst.pose ? "no ground truth (false positive)" : "no pose"}`;
      colour = inst.pose ? failColour() : noPoseColour();
    } else {
      const m = inst.metrics[0];
      const g = pred.ground_truth.find((x) => x.gt_id === inst.matched_gt_id);
      const d = g && g.diagnostics;
      text = `#${inst.index} ${name} -> gt ${inst.matched_gt_id}: ${m ? metricText(m) : "not scored"}` +
        (d ? `, depth x${fmt(d.depth_ratio, 2)}` : "");
      colour = m && m.passed ? passColour() : failColour();
    }
    items.push({ text, anchor: toScreen(tl), colour, swatch: instColour(inst.index) });
  }
  for (const g of pred.ground_truth) {
    if (!g.metrics.length || g.matched !== null) continue; // matched ones are named by their estimate's label
    if (alphaOf(g.obj_id, null, g.gt_id) < 1) continue;
    const tl = topLeft(g.pose && g.pose.in_front ? g.pose.box : g.keypoints);
    if (!tl) continue;
    items.push({ text: `gt ${g.gt_id}: missed (no estimate)`, anchor: toScreen(tl), colour: failColour(), swatch: gtColour() });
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
    S.info.thresholds.map((t) => `${t.name} ${t.threshold}`).join(", ") + ". Depth ratio: estimated / true " +
    "distance from the camera (1 is right). Lateral: error across the viewing ray. Keypoints: 2D error of each " +
    "(true projection to prediction), the worst first.";
}

/** Isolate an instance (others dimmed), or show all again when it is isolated already. */
export function isolate(target) {
  const same = S.isolated && target && S.isolated.obj_id === target.obj_id && S.isolated.inst === target.inst &&
    S.isolated.gt === target.gt;
  S.isolated = same ? null : target;
  const obj = target && S.objects[target.obj_id];
  $("isolated").textContent = S.isolated ? `showing ${target.inst !== null ? `#${target.inst} ` : ""}` +
    `${target.gt !== null ? `gt ${target.gt} ` : ""}(${obj ? obj.name : target.obj_id}) alone: click it again or ` +
    "press Esc to show all" : "";
}

function keypointText(d) {
  const errs = d.keypoint_err_px.map((e, k) => [k, e]).filter(([, e]) => e !== null).sort((a, b) => b[1] - a[1]);
  const missing = d.keypoint_err_px.filter((e) => e === null).length;
  if (!d.keypoint_err_px.length) return "-";
  return errs.slice(0, 3).map(([k, e]) => `${k}: ${fmt(e)}`).join(", ") + (errs.length > 3 ? ", ..." : "") +
    (missing ? ` (${missing} not found)` : "");
}

const DIAG_HEADS = ["score", "inliers", "depth ratio", "lateral mm", "rotation deg", "keypoint px (worst)"];

function diagCells(tr, d) {
  if (!d) { for (const _ of DIAG_HEADS) tr.append(el("td", {}, "-")); return; }
  const kp = el("td", { class: "kp-errors", title: d.keypoint_err_px.map((e, k) => `${k}: ${fmt(e)}`).join("  ") },
    keypointText(d));
  tr.append(el("td", {}, fmt(d.score, 2)), el("td", {}, d.inliers === null ? "-" : String(d.inliers)),
    el("td", { class: "depth-ratio" }, fmt(d.depth_ratio, 2)), el("td", {}, fmt(d.lateral_mm)),
    el("td", {}, fmt(d.rotation_deg)), kp);
}

function rowFor(target, cells) {
  const tr = el("tr", { class: "instance-row" });
  const iso = S.isolated;
  if (iso && iso.obj_id === target.obj_id && iso.inst === target.inst && iso.gt === target.gt) tr.classList.add("isolated");
  tr.addEventListener("click", () => { isolate(target); hooks.rerender(); });
  tr.append(...cells);
  return tr;
}

export function renderMetricsTable() {
  const pred = S.prediction;
  $("metrics-panel").hidden = !checked("layer-metrics");
  if (!pred) return;
  const names = S.info.thresholds.map((t) => t.name);
  const mt = $("metrics-table");
  mt.replaceChildren();
  const head = el("tr");
  for (const h of ["instance", "object", "keypoints", "reprojection px", ...names, ...DIAG_HEADS]) head.append(el("th", {}, h));
  mt.append(head);
  for (const g of pred.ground_truth) {
    if (!objectShown(g.obj_id) || (untrained(g) && !checked("layer-untrained"))) continue;
    const inst = g.matched === null ? null : pred.instances[g.matched];
    const obj = S.objects[g.obj_id];
    const who = untrained(g) ? `gt ${g.gt_id}: not a trained object` : inst ? `gt ${g.gt_id} <- #${inst.index}`
      : `gt ${g.gt_id}: missed`;
    const tr = rowFor({ obj_id: g.obj_id, inst: inst ? inst.index : null, gt: g.gt_id }, [
      el("td", { style: inst ? `color:${instColour(inst.index)}` : "" }, who),
      el("td", {}, obj ? obj.name : String(g.obj_id)),
      el("td", {}, inst ? String(inst.num_keypoints) : "-"),
      el("td", {}, inst ? fmt(inst.reproj_error_px, 2) : "-")]);
    if (untrained(g)) tr.classList.add("untrained");
    for (const n of names) {
      const m = g.metrics.find((x) => x.name === n);
      if (!m) { tr.append(el("td", {}, "-")); continue; }
      const text = m.value === null ? "missed" : `${fmt(m.value)} ${m.unit} ${m.passed ? "pass" : "fail"}`;
      tr.append(el("td", { class: m.passed ? "pass" : "fail", title: `threshold ${fmt(m.threshold, 2)} ${m.unit}` }, text));
    }
    diagCells(tr, g.diagnostics);
    mt.append(tr);
  }
  for (const inst of pred.instances.filter((i) => i.matched_gt_id === null && objectShown(i.obj_id))) {
    const obj = S.objects[inst.obj_id];
    const tr = rowFor({ obj_id: inst.obj_id, inst: inst.index, gt: null }, [
      el("td", { style: `color:${instColour(inst.index)}` }, `#${inst.index} (no ground truth)`),
      el("td", {}, obj ? obj.name : String(inst.obj_id)), el("td", {}, String(inst.num_keypoints)),
      el("td", {}, fmt(inst.reproj_error_px, 2))]);
    for (let n = 0; n < names.length; n++) tr.append(el("td", {}, inst.pose ? "false positive" : "no pose"));
    diagCells(tr, { score: inst.score, inliers: inst.inliers.filter((v) => v).length, depth_ratio: null,
      lateral_mm: null, rotation_deg: null, keypoint_err_px: [] });
    mt.append(tr);
  }
}

/** The instance under a click on the canvas (screen pixels): the nearest keypoint, box corner or contour
 * point of a shown estimate or ground truth within 24 px; null elsewhere. */
export function instanceAt(x, y) {
  const pred = S.prediction;
  if (!pred) return null;
  let best = null, bestD = 24;
  const consider = (pts, target) => {
    for (const p of pts) {
      if (!p) continue;
      const [sx, sy] = toScreen(p);
      const d = Math.hypot(sx - x, sy - y);
      if (d < bestD) { bestD = d; best = target; }
    }
  };
  for (const inst of pred.instances) {
    if (!objectShown(inst.obj_id)) continue;
    const target = { obj_id: inst.obj_id, inst: inst.index, gt: inst.matched_gt_id };
    consider(inst.keypoints, target);
    if (!inst.pose || !inst.pose.in_front) continue;
    consider(inst.pose.box, target);
    for (const c of inst.pose.contour) consider(c, target);
  }
  for (const g of pred.ground_truth) {
    if (!objectShown(g.obj_id) || g.matched !== null || !g.pose.in_front) continue;
    const target = { obj_id: g.obj_id, inst: null, gt: g.gt_id };
    consider(g.pose.box, target);
    for (const c of g.pose.contour) consider(c, target);
  }
  return best;
}
