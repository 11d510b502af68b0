// The canvas: the frame's image and the overlay layers drawn on it in order; the legend and panels beside it.

import { imageTransform } from "./canvas.js";
import { drawGroundTruth } from "./ground_truth.js";
import { drawHeatmap, loadHeatmap } from "./heatmap.js";
import { renderLegend } from "./legend.js";
import { drawMetricLabels, renderMetricsTable } from "./metrics.js";
import { drawPaf, loadPaf } from "./paf.js";
import { drawPeaks } from "./peaks.js";
import { drawKeypointErrors } from "./kp_errors.js";
import { drawInstancePose } from "./pose.js";
import { drawSkeletons } from "./skeleton.js";
import { $, S, hooks, setStatus } from "./state.js";
import { renderTimingsTable } from "./timings.js";

// The layers from the bottom up: the maps, the peaks, the ground truth, the skeletons, the poses, the keypoint
// error vectors (in image space), then the labels (in screen space) on top. The timings and the legend are
// beside the image, never over it.
const LAYERS = [
  ["heatmap", drawHeatmap], ["PAF", drawPaf], ["peaks", drawPeaks], ["ground truth", drawGroundTruth],
  ["skeleton", (ctx) => { for (const inst of S.prediction.instances) drawSkeletons(ctx, inst); }],
  ["pose", (ctx) => { for (const inst of S.prediction.instances) drawInstancePose(ctx, inst); }],
  ["keypoint errors", drawKeypointErrors], ["labels", drawMetricLabels, true],
];

export function render() {
  const cv = $("view");
  const ctx = cv.getContext("2d");
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, cv.width, cv.height);
  if (!S.overlay || !S.image) return;
  imageTransform(ctx);
  ctx.imageSmoothingEnabled = S.scale < 2;
  ctx.drawImage(S.image, -0.5, -0.5, S.overlay.width, S.overlay.height);
  const drawn = [];
  for (const [name, draw, screen] of LAYERS) {
    if (screen) ctx.setTransform(1, 0, 0, 1, 0, 0); else imageTransform(ctx);
    draw(ctx);
    drawn.push(name);
  }
  hooks.layerOrder = drawn;
  renderLegend();
  hooks.renders += 1;
  hooks.renderedAt = performance.now();
}

export function renderPanels() {
  renderMetricsTable();
  renderTimingsTable();
}

hooks.rerender = () => { render(); renderPanels(); };

/** Load the network maps the map layers need for the current frame, then redraw. */
export async function refreshMaps() {
  if (!S.overlay) return;
  const id = S.overlay.frame.id;
  try {
    await loadHeatmap(id);
    if (!S.overlay || S.overlay.frame.id !== id) return;
    await loadPaf(id);
    if (!S.overlay || S.overlay.frame.id !== id) return;
  } catch (e) { setStatus(e.message, true); }
  render();
}
