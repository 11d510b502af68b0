// Canvas geometry. Image coordinates: pixel centres at integers; the canvas shows them scaled by S.scale.

import { $, S } from "./state.js";

export function resize() {
  if (!S.overlay) return;
  const cv = $("view");
  const wrap = $("canvas-wrap");
  const availW = Math.max(200, wrap.clientWidth);
  const availH = Math.max(200, window.innerHeight * 0.68);
  const s = Math.min(availW / S.overlay.width, availH / S.overlay.height, 12);
  S.scale = s;
  cv.width = Math.round(S.overlay.width * s);
  cv.height = Math.round(S.overlay.height * s);
}

export function imageTransform(ctx) {
  const s = S.scale;
  ctx.setTransform(s, 0, 0, s, 0.5 * s, 0.5 * s);
}

export function toScreen(p) { return [(p[0] + 0.5) * S.scale, (p[1] + 0.5) * S.scale]; }

export function polyline(ctx, pts, closed) {
  let started = false;
  ctx.beginPath();
  for (const p of pts) {
    if (!p) { started = false; continue; }
    if (!started) { ctx.moveTo(p[0], p[1]); started = true; } else ctx.lineTo(p[0], p[1]);
  }
  if (closed && pts.length > 2 && pts.every((p) => p)) ctx.closePath();
  ctx.stroke();
}

export function segment(ctx, a, b) {
  if (!a || !b) return;
  ctx.beginPath();
  ctx.moveTo(a[0], a[1]);
  ctx.lineTo(b[0], b[1]);
  ctx.stroke();
}

const LABEL_H = 18;

function overlaps(a, b) {
  return a[0] < b[0] + b[2] && b[0] < a[0] + a[2] && a[1] < b[1] + b[3] && b[1] < a[1] + a[3];
}

/** Place text labels so that none covers another: each tries its anchor (screen pixels; the label sits
 * just above it), then rows further up and down in turn, inside the canvas. Items: {text, anchor, ...};
 * returns them with rect = [x, y, w, h]. */
export function layoutLabels(ctx, items) {
  ctx.font = "13px system-ui, sans-serif";
  const W = ctx.canvas.width, H = ctx.canvas.height;
  const placed = [];
  for (const it of items) {
    const w = ctx.measureText(it.text).width + 6 + (it.swatch ? 14 : 0);
    const x = Math.min(Math.max(2, it.anchor[0]), Math.max(2, W - w - 2));
    let rect = null;
    for (let n = 0; n < 60 && !rect; n++) {
      const dy = (n % 2 ? 1 : -1) * Math.ceil(n / 2) * (LABEL_H + 2);
      const y = Math.min(Math.max(2, it.anchor[1] - LABEL_H - 2 + dy), Math.max(2, H - LABEL_H - 2));
      const r = [x, y, w, LABEL_H];
      if (!placed.some((p) => overlaps(p.rect, r))) rect = r;
    }
    placed.push({ ...it, rect: rect || [x, 2, w, LABEL_H] });
  }
  return placed;
}

/** Draw a label placed by layoutLabels: dark box, optional colour swatch, text; a leader line in the
 * swatch's colour (its instance's) from the box to a dot at its anchor. */
export function drawPlacedLabel(ctx, it) {
  const [x, y, w, h] = it.rect;
  ctx.strokeStyle = it.swatch || it.colour;
  ctx.fillStyle = it.swatch || it.colour;
  ctx.lineWidth = 1.5;
  ctx.setLineDash([]);
  const fromY = y + (y + h / 2 < it.anchor[1] ? h : 0);
  const fromX = Math.min(Math.max(x + 4, it.anchor[0]), x + w - 4);
  segment(ctx, [fromX, fromY], it.anchor);
  ctx.beginPath();
  ctx.arc(it.anchor[0], it.anchor[1], 2.5, 0, 2 * Math.PI);
  ctx.fill();
  ctx.font = "13px system-ui, sans-serif";
  ctx.fillStyle = "rgba(0,0,0,0.78)";
  ctx.fillRect(x, y, w, h);
  let tx = x + 3;
  if (it.swatch) {
    ctx.fillStyle = it.swatch;
    ctx.fillRect(x + 3, y + 3, 10, h - 6);
    tx += 14;
  }
  ctx.fillStyle = it.colour;
  ctx.fillText(it.text, tx, y + h - 4);
}
