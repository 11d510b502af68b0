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

/** A text label with a dark background, at screen position p (its baseline's left end). */
export function label(ctx, text, p, colour) {
  ctx.font = "12px system-ui, sans-serif";
  const w = ctx.measureText(text).width;
  ctx.fillStyle = "rgba(0,0,0,0.65)";
  ctx.fillRect(p[0], p[1] - 12, w + 6, 15);
  ctx.fillStyle = colour;
  ctx.fillText(text, p[0] + 3, p[1]);
}
