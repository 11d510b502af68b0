// Overlay layer "peaks": every heatmap peak (keypoint candidate) as a cross, coloured by keypoint.

import { segment } from "./canvas.js";
import { keypointColour } from "./colours.js";
import { S, checked, objectShown } from "./state.js";

export function drawPeaks(ctx) {
  if (!checked("layer-peaks")) return;
  const s = S.scale;
  for (const pl of S.prediction.peaks) {
    if (!objectShown(pl.obj_id)) continue;
    const K = (S.objects[pl.obj_id] || {}).num_keypoints || 8;
    pl.xy.forEach((p, n) => {
      ctx.strokeStyle = keypointColour(pl.keypoint[n], K);
      ctx.lineWidth = 2 / s;
      const r = 5 / s;
      segment(ctx, [p[0] - r, p[1] - r], [p[0] + r, p[1] + r]);
      segment(ctx, [p[0] - r, p[1] + r], [p[0] + r, p[1] - r]);
    });
  }
}
