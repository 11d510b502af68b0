// Overlay layer "skeleton": each predicted instance's keypoints and PAF edges in its colour, thin solid lines
// (PnP outliers filled black once posed).

import { instColour } from "./colours.js";
import { segment } from "./canvas.js";
import { S, alphaOf, checked } from "./state.js";

/** Keypoints (null = missing) and edges in `colour`; opts.dashed: the ground truth's style. */
export function drawSkeleton(ctx, kps, edges, colour, opts) {
  const s = S.scale;
  ctx.lineWidth = (opts.dashed ? 1.2 : 1.5) / s;
  ctx.setLineDash(opts.dashed ? [5 / s, 4 / s] : []);
  ctx.strokeStyle = colour;
  edges.forEach(([a, b]) => segment(ctx, kps[a], kps[b]));
  ctx.setLineDash([]);
  ctx.strokeStyle = colour;
  kps.forEach((p, k) => {
    if (!p) return;
    ctx.beginPath();
    ctx.arc(p[0], p[1], (opts.dashed ? 5 : 4) / s, 0, 2 * Math.PI);
    if (opts.dashed) { ctx.lineWidth = 1.5 / s; ctx.stroke(); } else {
      ctx.fillStyle = opts.inliers && opts.inliers[k] === false && opts.posed ? "#000" : colour;
      ctx.fill();
      ctx.lineWidth = 1 / s;
      ctx.strokeStyle = "#000";
      ctx.stroke();
      ctx.strokeStyle = colour;
    }
  });
}

export function drawSkeletons(ctx, inst) {
  const obj = S.objects[inst.obj_id];
  if (!checked("layer-skeleton") || !obj || !inst.keypoints.length) return;
  const a = alphaOf(inst.obj_id, inst.index, inst.matched_gt_id);
  if (!a) return;
  ctx.globalAlpha = a;
  drawSkeleton(ctx, inst.keypoints, obj.edges, instColour(inst.index),
    { inliers: inst.inliers, posed: !!inst.pose, objId: inst.obj_id });
  ctx.globalAlpha = 1;
}
