// Overlay layer "PAF": the /paf PNGs (R, G = 128 + 127 v, B = the edge's index) as arrows per cell, in one
// colour (the edge choice picks an edge), or as angle colours (the legend shows their colour wheel).

import { loadBitmap, tracked } from "./api.js";
import { segment } from "./canvas.js";
import { pafColour } from "./colours.js";
import { mapObjects, mapTransform } from "./maps.js";
import { $, S, checked, objectShown } from "./state.js";

function hsvToRgb(h, s, v) {
  const i = Math.floor(h * 6), f = h * 6 - i, p = v * (1 - s), q = v * (1 - f * s), t = v * (1 - (1 - f) * s);
  const [r, g, b] = [[v, t, p], [q, v, p], [p, v, t], [p, q, v], [t, p, v], [v, p, q]][i % 6];
  return [r * 255, g * 255, b * 255];
}

function pafField(m, bitmap) {
  const [h, w] = m.map_hw;
  const off = document.createElement("canvas");
  off.width = w;
  off.height = h;
  const ctx = off.getContext("2d", { willReadFrequently: true });
  ctx.drawImage(bitmap, 0, 0);
  const px = ctx.getImageData(0, 0, w, h).data;
  const vx = new Float32Array(w * h), vy = new Float32Array(w * h), mag = new Float32Array(w * h);
  const edge = new Uint8Array(w * h);
  const hsv = ctx.createImageData(w, h);
  for (let i = 0; i < w * h; i++) {
    vx[i] = (px[4 * i] - 128) / 127;
    vy[i] = (px[4 * i + 1] - 128) / 127;
    mag[i] = Math.min(1, Math.hypot(vx[i], vy[i]));
    edge[i] = px[4 * i + 2];
    const hue = (Math.atan2(vy[i], vx[i]) / (2 * Math.PI) + 1) % 1;
    const [r, g, b] = hsvToRgb(hue, 1, 1);
    hsv.data[4 * i] = r; hsv.data[4 * i + 1] = g; hsv.data[4 * i + 2] = b;
    hsv.data[4 * i + 3] = Math.min(1, mag[i] * 1.5) * 200;
  }
  const angle = document.createElement("canvas");
  angle.width = w;
  angle.height = h;
  angle.getContext("2d").putImageData(hsv, 0, 0);
  return { m, w, h, vx, vy, mag, edge, angle };
}

/** Load the chosen PAF of frame `id` when the layer is on (once per frame and edge choice). */
export async function loadPaf(id) {
  if (!checked("layer-paf") || !S.overlay.maps.length) return;
  const sel = $("paf-edge").value;
  const key = `${id}|${sel}|${$("obj-filter").value}`;
  if (S.paf.key === key) return;
  const parts = mapObjects(sel);
  const bitmaps = await tracked(Promise.all(parts.map(([m, e]) =>
    loadBitmap(`/api/frames/${id}/paf?obj_id=${m.obj_id}` + (e === null ? "" : `&edge=${e}`)))));
  if (!S.overlay || S.overlay.frame.id !== id) return;
  S.paf = { key, fields: parts.map(([m], n) => pafField(m, bitmaps[n])) };
}

export function drawPaf(ctx) {
  if (!checked("layer-paf") || !S.paf.fields) return;
  const s = S.scale;
  const style = $("paf-style").value;
  for (const f of S.paf.fields) {
    if (!objectShown(f.m.obj_id)) continue;
    if (style === "angle") {
      ctx.save();
      ctx.setTransform(...mapTransform(f.m, s));
      ctx.imageSmoothingEnabled = true;
      ctx.drawImage(f.angle, 0, 0);
      ctx.restore();
      continue;
    }
    const A = f.m.A_img_map;
    const cell = Math.hypot(A[0][0], A[1][0]);
    ctx.lineWidth = 1.2 / s;
    ctx.strokeStyle = pafColour();
    ctx.globalAlpha = 0.75;
    for (let i = 0; i < f.h; i++) {
      for (let j = 0; j < f.w; j++) {
        const n = i * f.w + j;
        if (f.mag[n] < 0.15) continue;
        const x = A[0][0] * j + A[0][1] * i + A[0][2], y = A[1][0] * j + A[1][1] * i + A[1][2];
        const len = 0.9 * cell * f.mag[n];
        const dx = (f.vx[n] / f.mag[n]) * len, dy = (f.vy[n] / f.mag[n]) * len;
        const x0 = x - dx / 2, y0 = y - dy / 2, x1 = x + dx / 2, y1 = y + dy / 2;
        segment(ctx, [x0, y0], [x1, y1]);
        const hl = 0.35 * len;
        const ang = Math.atan2(dy, dx);
        segment(ctx, [x1, y1], [x1 - hl * Math.cos(ang - 0.5), y1 - hl * Math.sin(ang - 0.5)]);
        segment(ctx, [x1, y1], [x1 - hl * Math.cos(ang + 0.5), y1 - hl * Math.sin(ang + 0.5)]);
      }
    }
    ctx.globalAlpha = 1;
  }
}
