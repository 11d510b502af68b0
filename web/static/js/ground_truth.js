// Overlay layer "ground truth": every annotated pose and its keypoints, dashed in the ground-truth colour.

import { gtColour } from "./colours.js";
import { drawPose } from "./pose.js";
import { drawSkeleton } from "./skeleton.js";
import { S, checked } from "./state.js";

export function drawGroundTruth(ctx) {
  if (!checked("layer-gt")) return;
  const colour = gtColour();
  for (const g of S.prediction.ground_truth) {
    drawPose(ctx, g.pose, colour, true);
    const obj = S.objects[g.obj_id];
    if (g.keypoints.length && obj) drawSkeleton(ctx, g.keypoints, obj.edges, colour, { dashed: true });
  }
}
