// Overlay layer "ground truth": every annotated pose and its keypoints, dashed. A ground truth matched to an
// estimate takes the estimate's colour and a dotted line joins the two poses' origins; one without an
// estimate is white. "outline only" draws the mesh outline alone.

import { segment } from "./canvas.js";
import { gtColour, instColour } from "./colours.js";
import { drawPose } from "./pose.js";
import { drawSkeleton } from "./skeleton.js";
import { S, checked } from "./state.js";

export function drawGroundTruth(ctx) {
  if (!checked("layer-gt")) return;
  const outline = checked("gt-outline");
  const s = S.scale;
  for (const g of S.prediction.ground_truth) {
    const inst = g.matched === null ? null : S.prediction.instances[g.matched];
    const colour = inst ? instColour(inst.index) : gtColour();
    drawPose(ctx, g.pose, colour, true, outline);
    const obj = S.objects[g.obj_id];
    if (!outline && g.keypoints.length && obj) drawSkeleton(ctx, g.keypoints, obj.edges, colour, { dashed: true });
    if (inst && inst.pose && inst.pose.in_front && g.pose.in_front) {
      // The link: estimate origin to ground-truth origin.
      ctx.strokeStyle = colour;
      ctx.lineWidth = 2 / s;
      ctx.setLineDash([2 / s, 3 / s]);
      segment(ctx, inst.pose.axes[0], g.pose.axes[0]);
      ctx.setLineDash([]);
    }
  }
}
