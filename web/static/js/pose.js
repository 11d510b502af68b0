// Overlay layer "PnP pose": each posed instance's mesh outline, 3D box and axes, projected on the server.

import { axisColour, instColour } from "./colours.js";
import { polyline, segment } from "./canvas.js";
import { S, checked } from "./state.js";

/** One pose's contour, box and axes (each with its checkbox); dashed: the ground truth's style, which
 * draws contour and box always and, with outlineOnly, the contour alone. */
export function drawPose(ctx, pose, colour, dashed, outlineOnly) {
  if (!pose || !pose.in_front) return;
  const s = S.scale;
  ctx.setLineDash(dashed ? [6 / s, 4 / s] : []);
  ctx.strokeStyle = colour;
  if (checked("pose-contour") || dashed) {
    ctx.lineWidth = (dashed ? 1.5 : 2) / s;
    for (const c of pose.contour) polyline(ctx, c, true);
  }
  if ((checked("pose-box") || dashed) && !outlineOnly) {
    ctx.lineWidth = (dashed ? 1 : 1.5) / s;
    for (const [a, b] of S.info.box_edges) segment(ctx, pose.box[a], pose.box[b]);
  }
  if (checked("pose-axes") && !outlineOnly) {
    ctx.lineWidth = (dashed ? 1.5 : 3) / s;
    for (let i = 0; i < 3; i++) {
      ctx.strokeStyle = axisColour(i);
      segment(ctx, pose.axes[0], pose.axes[i + 1]);
    }
  }
  ctx.setLineDash([]);
}

export function drawInstancePose(ctx, inst) {
  if (checked("layer-pose") && inst.pose) drawPose(ctx, inst.pose, instColour(inst.index), false, false);
}
