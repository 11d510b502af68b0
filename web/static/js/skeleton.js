// Overlay layer "skeleton": each predicted instance's keypoints and PAF edges in its colour (PnP outliers
// filled black once posed).

import { instColour } from "./colours.js";
import { segment } from "./canvas.js";
import { S, checked } from "./state.js";

/** Keypoints (null = missing) and edges; opts.dashed: the ground truth's outline style. */
export function drawSkeleton(ctx, kps, edges, colour, opts) {
  const s = S.scale;
  ctx.strokeStyle = colour;
  ctx.lineWidth = (opts.dashed ? 1.5 : 2.5) / s;
  ctx.setLineDash(opts.dashed ? [5 / s, 4 / s] : []);
  for (const [a, b] of edges) segment(ctx, kps[a], kps[b]);
  ctx.setLineDash([]);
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
  drawSkeleton(ctx, inst.keypoints, obj.edges, instColour(inst.index), { inliers: inst.inliers, posed: !!inst.pose });
}
