// Overlay layer "keypoint errors": for each estimate matched to a ground truth, a short vector per keypoint
// from its true projection (a ring) to where the estimate put it, in the estimate's colour: which keypoints
// are off, and by how much (the per-instance table lists the lengths).

import { segment } from "./canvas.js";
import { instColour } from "./colours.js";
import { S, alphaOf, checked } from "./state.js";

export function drawKeypointErrors(ctx) {
  if (!checked("layer-kperr")) return;
  const s = S.scale;
  for (const g of S.prediction.ground_truth) {
    const d = g.diagnostics;
    if (!d || !d.keypoint_truth.length || g.matched === null) continue;
    const inst = S.prediction.instances[g.matched];
    const a = alphaOf(g.obj_id, inst.index, g.gt_id);
    if (!a) continue;
    ctx.globalAlpha = a;
    ctx.strokeStyle = instColour(inst.index);
    ctx.setLineDash([]);
    d.keypoint_truth.forEach((t, k) => {
      const p = inst.keypoints[k];
      if (!t) return;
      ctx.lineWidth = 1.5 / s;
      ctx.beginPath();
      ctx.arc(t[0], t[1], 3 / s, 0, 2 * Math.PI);
      ctx.stroke();
      if (!p) return;
      segment(ctx, t, p);
      const ang = Math.atan2(p[1] - t[1], p[0] - t[0]);
      const hl = Math.min(6 / s, 0.4 * Math.hypot(p[0] - t[0], p[1] - t[1]));
      segment(ctx, p, [p[0] - hl * Math.cos(ang - 0.5), p[1] - hl * Math.sin(ang - 0.5)]);
      segment(ctx, p, [p[0] - hl * Math.cos(ang + 0.5), p[1] - hl * Math.sin(ang + 0.5)]);
    });
    ctx.globalAlpha = 1;
  }
}
