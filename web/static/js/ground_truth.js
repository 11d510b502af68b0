// Overlay layer "ground truth": every annotated pose and its keypoints, dashed. A ground truth matched to an
// estimate takes the estimate's colour and a dotted line joins the two poses' origins; a missed target (no
// estimate) is in the ground-truth colour. The ground truth of an object no model of the session predicts
// ("not a trained object", never a miss) has a style of its own, grey and dotted, outline only, and a
// toggle. "outline only" draws the mesh outline alone.

import { polyline, segment } from "./canvas.js";
import { gtColour, instColour, untrainedColour } from "./colours.js";
import { drawPose } from "./pose.js";
import { drawSkeleton } from "./skeleton.js";
import { S, alphaOf, checked } from "./state.js";

/** A ground truth of an object no model predicts (always false when the session shows ground truth only). */
export function untrained(g) { return !g.covered && S.info.source !== "ground_truth"; }

export function drawGroundTruth(ctx) {
  if (!checked("layer-gt")) return;
  const outline = checked("gt-outline");
  const s = S.scale;
  for (const g of S.prediction.ground_truth) {
    const inst = g.matched === null ? null : S.prediction.instances[g.matched];
    const a = alphaOf(g.obj_id, inst ? inst.index : null, g.gt_id);
    if (!a) continue;
    ctx.globalAlpha = a;
    if (untrained(g)) {
      if (checked("layer-untrained") && g.pose && g.pose.in_front) {
        ctx.strokeStyle = untrainedColour();
        ctx.lineWidth = 1.2 / s;
        ctx.setLineDash([1.5 / s, 3 / s]);
        for (const c of g.pose.contour) polyline(ctx, c, true);
        ctx.setLineDash([]);
      }
      ctx.globalAlpha = 1;
      continue;
    }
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
    ctx.globalAlpha = 1;
  }
}
