// The legend beneath the canvas: what the colours of every layer that is on mean (heatmap scale, the PAF's
// edge colours or colour wheel, keypoint colours, instances and their ground truths, axes, pass and fail).

import { axisColour, edgeColour, failColour, gtColour, instColour, keypointColour, passColour } from "./colours.js";
import { mapObjects } from "./maps.js";
import { $, S, checked, el } from "./state.js";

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

/** Objects whose maps the channel choice `sel` shows, on the current frame. */
function objectsOf(sel) {
  return mapObjects(sel).map(([m, ch]) => [S.objects[m.obj_id], ch]).filter(([o]) => o);
}

const LAYER_INPUTS = ["layer-heatmap", "layer-paf", "layer-peaks", "layer-skeleton", "layer-pose", "pose-axes",
  "layer-gt", "layer-metrics"];
let shownKey = null;

/** What the legend depends on: the layers that are on, the PAF choices, the estimates and what they matched. */
function legendKey() {
  const p = S.prediction;
  return JSON.stringify([LAYER_INPUTS.map(checked), $("paf-style").value, $("paf-edge").value,
    p.instances.map((i) => [i.index, i.obj_id, i.matched_gt_id]), p.peaks.map((pl) => pl.obj_id),
    p.ground_truth.length]);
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
      const parts = [];
      for (const [o, e] of objectsOf($("paf-edge").value)) {
        const edges = e === null ? o.edges.map((_, k) => k) : [e];
        parts.push(el("span", {}, `${o.name}: `),
          ...edges.map((k) => swatch(edgeColour(o.obj_id, k), `${k} (${o.edges[k][0]}-${o.edges[k][1]})`)));
      }
      box.append(row("PAF arrows, by edge (as the skeleton's edges)", ...parts));
    }
  }
  if (checked("layer-peaks") && S.info.has_maps) {
    const parts = [];
    const seen = new Set(S.prediction.peaks.map((p) => p.obj_id));
    for (const oid of seen) {
      const o = S.objects[oid];
      if (!o) continue;
      parts.push(el("span", {}, `${o.name}: `), ...o.keypoint_names.map((n, k) =>
        swatch(keypointColour(k, o.num_keypoints), `${k} ${n}`, "cross")));
    }
    box.append(row("peaks, by keypoint", ...parts));
  }
  const insts = S.prediction.instances;
  if ((checked("layer-pose") || checked("layer-skeleton")) && insts.length) {
    const parts = insts.map((i) => {
      const o = S.objects[i.obj_id];
      const gt = i.matched_gt_id === null ? "no ground truth" : `gt ${i.matched_gt_id}`;
      return swatch(instColour(i.index), `#${i.index} ${o ? o.name : i.obj_id} (${gt})`);
    });
    box.append(row("estimates", ...parts));
  }
  if (checked("layer-skeleton") && S.info.has_maps && insts.length) {
    box.append(row("skeleton", el("span", {}, "dots: keypoints in the estimate's colour, "),
      swatch("#000", "PnP outlier"), el("span", {}, "; lines: edge colours as the PAF arrows")));
  }
  if (checked("layer-pose") && checked("pose-axes") && insts.length) {
    box.append(row("axes", swatch(axisColour(0), "x"), swatch(axisColour(1), "y"), swatch(axisColour(2), "z")));
  }
  if (checked("layer-gt") && S.prediction.ground_truth.length) {
    box.append(row("ground truth (dashed)", el("span", {}, "in its estimate's colour, joined to it by a dotted line; "),
      swatch(gtColour(), "no estimate", "dashed")));
  }
  if (checked("layer-metrics") && S.prediction.ground_truth.length) {
    box.append(row("labels", swatch(passColour(), "pass"), swatch(failColour(), "fail or no estimate")));
  }
}
