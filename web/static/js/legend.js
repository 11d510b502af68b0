// The legend beneath the canvas: what the colours of every layer that is on mean (heatmap scale, the PAF's
// edge colours or colour wheel, keypoint colours, instances and their ground truths, axes, pass and fail).

import { axisColour, failColour, gtColour, instColour, keypointColour, noPoseColour, pafColour, passColour,
  untrainedColour } from "./colours.js";
import { untrained } from "./ground_truth.js";
import { $, LAYER_IDS, S, checked, el, objectShown } from "./state.js";

function swatch(colour, text, cls) {
  const key = el("span", { class: "key" });
  const s = el("span", { class: `swatch ${cls || ""}`.trim() });
  s.style.setProperty("--c", colour);
  key.append(s, text);
  return key;
}

function row(name, ...parts) {
  const r = el("div", { class: "legend-row", "data-layer": name });
  r.append(el("b", {}, `${name}: `), ...parts);
  return r;
}

let shownKey = null;

/** What the legend depends on: the layers that are on, the PAF choices, the estimates and what they matched. */
function legendKey() {
  const p = S.prediction;
  return JSON.stringify([LAYER_IDS.map(checked), $("paf-style").value, $("paf-edge").value,
    $("obj-filter").value, p.instances.map((i) => [i.index, i.obj_id, i.matched_gt_id]), p.peaks.map((pl) => pl.obj_id),
    p.ground_truth.map((g) => [g.gt_id, g.covered, g.matched])]);
}

/** Rebuild the legend when what it shows changed (render() calls it on every redraw, slider drags included). */
export function renderLegend() {
  const box = $("legend");
  if (!S.prediction) { box.replaceChildren(); shownKey = null; return; }
  const key = legendKey();
  if (key === shownKey) return;
  shownKey = key;
  box.replaceChildren();
  if (checked("layer-heatmap") && S.info.has_maps) {
    const bar = el("span", { class: "jet-bar", title: "heatmap value 0 to 1" });
    box.append(row("heatmap", el("span", {}, "0 "), bar, el("span", {}, " 1 (keypoint probability; transparent below 0.02)")));
  }
  if (checked("layer-paf") && S.info.has_maps) {
    if ($("paf-style").value === "angle") {
      box.append(row("PAF", el("span", { class: "wheel", title: "direction of the field" }),
        el("span", {}, " hue = direction in the image (red: right, yellow: down-right, cyan: left, blue: up-left); "
          + "opacity = strength")));
    } else {
      box.append(row("PAF arrows", swatch(pafColour(), "the field's direction, length = strength (the edge " +
        "choice shows one edge)")));
    }
  }
  if (checked("layer-peaks") && S.info.has_maps) {
    const parts = [];
    const seen = new Set(S.prediction.peaks.map((p) => p.obj_id).filter(objectShown));
    for (const oid of seen) {
      const o = S.objects[oid];
      if (!o) continue;
      parts.push(el("span", {}, `${o.name}: `), ...o.keypoint_names.map((n, k) =>
        swatch(keypointColour(k, o.num_keypoints), `${k} ${n}`, "cross")));
    }
    box.append(row("peaks, by keypoint", ...parts));
  }
  const insts = S.prediction.instances.filter((i) => objectShown(i.obj_id));
  const gts = S.prediction.ground_truth.filter((g) => objectShown(g.obj_id));
  if ((checked("layer-pose") || checked("layer-skeleton")) && insts.length) {
    const parts = insts.map((i) => {
      const o = S.objects[i.obj_id];
      const gt = i.matched_gt_id === null ? "no ground truth" : `gt ${i.matched_gt_id}`;
      return swatch(instColour(i.index), `#${i.index} ${o ? o.name : i.obj_id} (${gt})`);
    });
    box.append(row("estimates", ...parts));
  }
  if ((checked("layer-pose") || checked("layer-skeleton")) && insts.length) {
    const parts = [];
    if (checked("layer-pose")) {
      if (checked("pose-contour")) parts.push(swatch("#ddd", "contour (thick)", "solid"));
      if (checked("pose-box")) parts.push(swatch("#ddd", "3D box", "dotted"));
    }
    if (checked("layer-skeleton") && S.info.has_maps) parts.push(swatch("#ddd", "skeleton (thin, dots)", "thin"),
      swatch("#000", "PnP outlier keypoint"));
    if (checked("layer-gt")) parts.push(swatch("#ddd", "ground truth", "dashed"));
    box.append(row("line styles (each in its instance's colour)", ...parts));
  }
  if (checked("layer-kperr") && gts.some((g) => g.diagnostics && g.diagnostics.keypoint_truth.length)) {
    box.append(row("keypoint errors", el("span", {}, "ring: true projection, arrow to the estimate's keypoint")));
  }
  if (checked("layer-pose") && checked("pose-axes") && insts.length) {
    box.append(row("axes", swatch(axisColour(0), "x"), swatch(axisColour(1), "y"), swatch(axisColour(2), "z")));
  }
  if (checked("layer-gt") && gts.some((g) => !untrained(g))) {
    box.append(row("ground truth (dashed)", el("span", {}, "in its estimate's colour, joined to it by a dotted line; "),
      swatch(gtColour(), "missed target (no estimate)", "dashed")));
  }
  if (checked("layer-gt") && checked("layer-untrained") && gts.some(untrained)) {
    box.append(row("not a trained object", swatch(untrainedColour(), "ground truth no model predicts (never a miss)",
      "dotted")));
  }
  if (checked("layer-metrics") && (gts.length || insts.length)) {
    box.append(row("labels", swatch(passColour(), "pass"), swatch(failColour(), "fail, miss or false positive"),
      swatch(noPoseColour(), "no pose")));
  }
}
