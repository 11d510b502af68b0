// Overlay layer "heatmap": the /heatmap PNGs (value x 255) of one keypoint or the maximum, jet-coloured.

import { loadBitmap, tracked } from "./api.js";
import { mapObjects, mapTransform } from "./maps.js";
import { $, S, checked } from "./state.js";

function jet(v) {
  const c = (x) => Math.max(0, Math.min(1, x));
  return [c(1.5 - Math.abs(4 * v - 3)) * 255, c(1.5 - Math.abs(4 * v - 2)) * 255, c(1.5 - Math.abs(4 * v - 1)) * 255];
}

function colourHeat(maps, bitmaps) {
  // The maximum over the maps ('lighten' compositing), then a jet colour map with alpha growing with the value.
  const cv = $("view");
  const off = document.createElement("canvas");
  off.width = cv.width;
  off.height = cv.height;
  const ctx = off.getContext("2d", { willReadFrequently: true });
  ctx.fillStyle = "#000";
  ctx.fillRect(0, 0, off.width, off.height);
  ctx.globalCompositeOperation = "lighten";
  ctx.imageSmoothingEnabled = true;
  maps.forEach((m, n) => {
    ctx.setTransform(...mapTransform(m, S.scale));
    ctx.drawImage(bitmaps[n], 0, 0);
  });
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.globalCompositeOperation = "source-over";
  const img = ctx.getImageData(0, 0, off.width, off.height);
  const px = img.data;
  for (let i = 0; i < px.length; i += 4) {
    const v = px[i] / 255;
    const [r, g, b] = jet(v);
    px[i] = r; px[i + 1] = g; px[i + 2] = b; px[i + 3] = v > 0.02 ? 0.85 * (60 + 195 * v) : 0;
  }
  ctx.putImageData(img, 0, 0);
  return off;
}

/** Load and colour the chosen heatmap of frame `id` when the layer is on (once per frame, channel, scale). */
export async function loadHeatmap(id) {
  if (!checked("layer-heatmap") || !S.overlay.maps.length) return;
  const sel = $("heatmap-channel").value;
  const key = `${id}|${sel}|${S.scale}|${$("obj-filter").value}`;
  if (S.heat.key === key) return;
  const parts = mapObjects(sel);
  const bitmaps = await tracked(Promise.all(parts.map(([m, k]) =>
    loadBitmap(`/api/frames/${id}/heatmap?obj_id=${m.obj_id}` + (k === null ? "" : `&keypoint=${k}`)))));
  if (!S.overlay || S.overlay.frame.id !== id) return;
  S.heat = { key, canvas: colourHeat(parts.map((p) => p[0]), bitmaps) };
}

export function drawHeatmap(ctx) {
  if (!checked("layer-heatmap") || !S.heat.canvas) return;
  ctx.save();
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.drawImage(S.heat.canvas, 0, 0);
  ctx.restore();
}
