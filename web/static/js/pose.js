// Overlay layer "PnP pose": each posed instance's mesh outline, 3D box and axes, projected on the server.
// One colour per instance; the layers are told apart by their line: contour solid and thick, box thin and
// dotted, the skeleton thin and solid with dots, the ground truth dashed.

import { axisColour, instColour } from "./colours.js";
import { polyline, segment } from "./canvas.js";
import { S, alphaOf, checked } from "./state.js";

/** One pose's contour, box and axes (each with its checkbox); dashed: the ground truth's style, which
 * draws contour and box always and, with outlineOnly, the contour alone. */
export function drawPose(ctx, pose, colour, dashed, outlineOnly) {
  if (!pose || !pose.in_front) return;
  const s = S.scale;
  ctx.strokeStyle = colour;
  if (checked("pose-contour") || dashed) {
    ctx.setLineDash(dashed ? [6 / s, 4 / s] : []);
    ctx.lineWidth = (dashed ? 1.5 : 2.5) / s;
    for (const c of pose.contour) polyline(ctx, c, true);
  }
  if ((checked("pose-box") || dashed) && !outlineOnly) {
    ctx.setLineDash(dashed ? [6 / s, 4 / s] : [1.5 / s, 3 / s]);
    ctx.lineWidth = 1 / s;
    for (const [a, b] of S.info.box_edges) segment(ctx, pose.box[a], pose.box[b]);
  }
  ctx.setLineDash([]);
  if (checked("pose-axes") && !outlineOnly && !dashed) {
    ctx.lineWidth = 2 / s;
    for (let i = 0; i < 3; i++) {
      ctx.strokeStyle = axisColour(i);
      segment(ctx, pose.axes[0], pose.axes[i + 1]);
    }
  }
}

export function drawInstancePose(ctx, inst) {
  if (!checked("layer-pose") || !inst.pose) return;
  const a = alphaOf(inst.obj_id, inst.index, inst.matched_gt_id);
  if (!a) return;
  ctx.globalAlpha = a;
  drawPose(ctx, inst.pose, instColour(inst.index), false, false);
  ctx.globalAlpha = 1;
}
