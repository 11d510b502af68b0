// kppaf inspection page: the API sends data (points in image pixels, projected with each frame's exact K;
// network maps as small PNGs with their affine); this file draws it on a canvas. No build step, no CDN.
"use strict";

const PALETTE = [[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180],
  [70, 240, 240], [240, 50, 230]];
const AXIS_COLOURS = ["#ff3030", "#30ff30", "#3080ff"];
const GT_COLOUR = "#ffffff";

const $ = (id) => document.getElementById(id);
const S = {
  info: null, objects: {}, frames: [], current: -1, overlay: null, prediction: null, image: null,
  heat: { key: null, canvas: null }, paf: { key: null, fields: null }, params: null,
  decoding: false, decodeDirty: false, decodeSeq: 0, listKey: "", summaryDone: false,
};
// For tests and the console: renders counts finished redraws, busy counts loads in flight.
window.kppaf = { state: S, renders: 0, busy: 0 };

function setStatus(msg, isError) {
  const el = $("status");
  el.textContent = msg;
  el.className = isError ? "error" : "";
}

async function api(path, opts) {
  const r = await fetch(path, opts);
  if (!r.ok) {
    let msg = r.statusText;
    try { msg = (await r.json()).message; } catch (e) { /* not JSON */ }
    throw new Error(`${path}: ${msg}`);
  }
  return r;
}
const getJSON = async (path, opts) => (await api(path, opts)).json();

async function tracked(promise) {
  window.kppaf.busy += 1;
  try { return await promise; } finally { window.kppaf.busy -= 1; }
}

async function loadBitmap(url) {
  const blob = await (await api(url)).blob();
  return createImageBitmap(blob);
}

function rgb(c, a) { return a === undefined ? `rgb(${c[0]},${c[1]},${c[2]})` : `rgba(${c[0]},${c[1]},${c[2]},${a})`; }
function instColour(i) { return PALETTE[i % PALETTE.length]; }
function fmt(v, d) { return v === null || v === undefined ? "-" : Number(v).toFixed(d === undefined ? 1 : d); }
function el(tag, attrs, text) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

// ---------------------------------------------------------------------------------------------------------
// Start-up

async function init() {
  try {
    S.info = await tracked(getJSON("/api/info"));
  } catch (e) {
    setStatus(String(e.message), true);
    return;
  }
  const info = S.info;
  for (const o of info.objects) S.objects[o.obj_id] = o;
  $("dataset").textContent = `${info.dataset}: ${info.num_frames} frames (${info.splits.join(", ")}), ` +
    (info.source === "checkpoints" ? "predictions of the checkpoints" :
      info.source === "results" ? "poses from a results CSV" : "ground truth only");
  if (!info.has_maps) document.body.classList.add("no-maps");
  const filter = $("obj-filter");
  for (const o of info.objects) filter.append(el("option", { value: String(o.obj_id) }, `${o.name} (${o.obj_id})`));
  buildChannelSelects();
  buildSliders();
  $("thresholds").textContent = "Pass when below: " +
    info.thresholds.map((t) => `${t.name} ${t.threshold}`).join(", ") + ".";
  for (const id of ["layer-heatmap", "heatmap-channel", "layer-paf", "paf-style", "paf-edge"]) {
    $(id).addEventListener("change", () => refreshMaps());
  }
  for (const id of ["layer-peaks", "layer-skeleton", "layer-pose", "pose-contour", "pose-box", "pose-axes",
    "layer-gt", "layer-metrics", "layer-timings"]) {
    $(id).addEventListener("change", () => { render(); renderPanels(); });
  }
  filter.addEventListener("change", () => loadFrames());
  $("sort").addEventListener("change", () => loadFrames());
  document.addEventListener("keydown", onKey);
  window.addEventListener("resize", () => { S.heat.key = null; refreshMaps(); });
  await loadFrames();
  await loadSummary();
  setInterval(poll, 2000);
}

function buildChannelSelects() {
  const heat = $("heatmap-channel");
  const paf = $("paf-edge");
  heat.append(el("option", { value: "max" }, "maximum over all keypoints"));
  paf.append(el("option", { value: "all" }, "all edges"));
  for (const o of S.info.objects) {
    if (!o.has_maps) continue;
    heat.append(el("option", { value: `${o.obj_id}:max` }, `${o.name}: maximum`));
    o.keypoint_names.forEach((name, k) => heat.append(el("option", { value: `${o.obj_id}:${k}` }, `${o.name}: ${k} ${name}`)));
    paf.append(el("option", { value: `${o.obj_id}:all` }, `${o.name}: all edges`));
    o.edges.forEach(([a, b], e) => paf.append(el("option", { value: `${o.obj_id}:${e}` }, `${o.name}: edge ${e} (${a}-${b})`)));
  }
}

function buildSliders() {
  const box = $("sliders");
  const d = S.info.decode;
  if (!d) return;
  S.params = { ...d };
  for (const s of S.info.sliders) {
    const input = el("input", { type: "range", id: `slider-${s.name}`, min: s.min, max: s.max, step: s.step });
    input.value = String(s.value);
    const out = el("output", { id: `value-${s.name}` }, String(s.value));
    input.addEventListener("input", () => {
      S.params[s.name] = s.name === "min_keypoints" ? parseInt(input.value, 10) : parseFloat(input.value);
      out.textContent = input.value;
      requestDecode();
    });
    box.append(el("label", { for: input.id }, s.label), input, out);
  }
  $("decode-mode").value = d.mode || "paf";
  $("decode-keep").value = d.keep || "best";
  $("decode-mode").addEventListener("change", () => { S.params.mode = $("decode-mode").value; requestDecode(); });
  $("decode-keep").addEventListener("change", () => { S.params.keep = $("decode-keep").value; requestDecode(); });
  $("decode-reset").addEventListener("click", () => {
    S.params = { ...S.info.decode };
    for (const s of S.info.sliders) {
      $(`slider-${s.name}`).value = String(s.value);
      $(`value-${s.name}`).textContent = String(s.value);
    }
    $("decode-mode").value = S.params.mode || "paf";
    $("decode-keep").value = S.params.keep || "best";
    if (S.overlay) { S.prediction = S.overlay.prediction; render(); renderPanels(); }
    $("decode-status").textContent = "checkpoint settings";
  });
}

function paramsAreDefault() {
  const d = S.info.decode;
  return !d || Object.keys(d).every((k) => S.params[k] === d[k]);
}

// ---------------------------------------------------------------------------------------------------------
// Frame browser

async function loadFrames() {
  const q = new URLSearchParams({ sort: $("sort").value, limit: "5000" });
  if ($("obj-filter").value) q.set("obj_id", $("obj-filter").value);
  let list;
  try {
    list = await tracked(getJSON(`/api/frames?${q}`));
  } catch (e) { setStatus(e.message, true); return; }
  const currentId = S.current >= 0 && S.frames[S.current] ? S.frames[S.current].id : null;
  S.frames = list.frames;
  S.scored = list.scored;
  S.numFrames = list.num_frames;
  $("frame-count").textContent = `${list.total} frames` +
    (list.frames.length < list.total ? ` (the first ${list.frames.length} listed)` : "") +
    (S.info.source !== "ground_truth" ? `, ${list.scored}/${list.num_frames} scored` : "");
  renderList();
  if (!S.frames.length) { S.current = -1; return; }
  let idx = currentId ? S.frames.findIndex((f) => f.id === currentId) : -1;
  const hash = new URLSearchParams(location.hash.slice(1)).get("frame");
  if (idx < 0 && hash) idx = S.frames.findIndex((f) => f.id === hash);
  if (idx < 0) idx = 0;
  if (S.overlay && S.overlay.frame.id === S.frames[idx].id) S.current = idx; // same frame, maybe moved
  else await selectFrame(idx);
  highlight();
}

function badge(f) {
  if (S.info.source === "ground_truth") return el("span", { class: "badge wait" }, `${f.num_gt} gt`);
  if (!f.scored) return el("span", { class: "badge wait" }, "...");
  if (f.failed > 0) return el("span", { class: "badge bad", title: "failing instances" }, `${f.failed} fail`);
  return el("span", { class: "badge ok" }, f.num_gt ? "pass" : "no gt");
}

function renderList() {
  const key = JSON.stringify(S.frames.map((f) => [f.id, f.scored, f.failed]));
  if (key === S.listKey) return;
  S.listKey = key;
  const ol = $("frame-list");
  ol.replaceChildren();
  S.frames.forEach((f, i) => {
    const li = el("li", { "data-id": f.id, title: f.id });
    const img = el("img", { src: `/api/frames/${f.id}/thumbnail`, loading: "lazy", alt: "" });
    const label = el("span", { class: "frame-label" }, `${f.split} scene ${f.scene_id}\nimage ${f.im_id}`);
    li.append(img, label, badge(f));
    li.addEventListener("click", () => selectFrame(i));
    ol.append(li);
  });
  highlight();
}

function highlight() {
  const items = $("frame-list").children;
  for (let i = 0; i < items.length; i++) items[i].classList.toggle("current", i === S.current);
  const cur = items[S.current];
  if (cur) cur.scrollIntoView({ block: "nearest" });
}

function onKey(ev) {
  const t = ev.target;
  if (t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA")) return;
  let next = null;
  if (ev.key === "ArrowDown" || ev.key === "j" || ev.key === "ArrowRight") next = S.current + 1;
  else if (ev.key === "ArrowUp" || ev.key === "k" || ev.key === "ArrowLeft") next = S.current - 1;
  else if (ev.key === "Home") next = 0;
  else if (ev.key === "End") next = S.frames.length - 1;
  if (next === null) return;
  ev.preventDefault();
  if (next >= 0 && next < S.frames.length && next !== S.current) selectFrame(next);
}

async function selectFrame(i) {
  S.current = i;
  highlight();
  const f = S.frames[i];
  const seq = ++S.decodeSeq;
  try {
    const [overlay, image] = await tracked(Promise.all([getJSON(`/api/frames/${f.id}/overlay`),
      loadBitmap(`/api/frames/${f.id}/image`)]));
    if (S.frames[S.current] !== f) return; // another frame was chosen meanwhile
    S.overlay = overlay;
    S.image = image;
    S.prediction = overlay.prediction;
    S.heat.key = null;
    S.paf.key = null;
    history.replaceState(null, "", `#frame=${encodeURIComponent(f.id)}`);
    const st = overlay.frame;
    $("frame-title").textContent = `${f.id}: split ${st.split}, scene ${st.scene_id}, image ${st.im_id}, ` +
      `${overlay.width}x${overlay.height}, ${st.num_gt} ground-truth instance(s)`;
    setStatus("");
    resize();
    if (seq === S.decodeSeq && !paramsAreDefault()) requestDecode();
    await refreshMaps();
    renderPanels();
  } catch (e) { setStatus(e.message, true); }
}

async function poll() {
  if (!S.info || S.info.source === "ground_truth") return;
  if (S.scored === S.numFrames && S.summaryDone) return;
  await loadFrames();
  await loadSummary();
}

// ---------------------------------------------------------------------------------------------------------
// Decode debugger

function requestDecode() {
  if (!S.overlay || !S.info.has_maps) return;
  if (S.decoding) { S.decodeDirty = true; return; }
  S.decoding = true;
  S.decodeDirty = false;
  const id = S.overlay.frame.id;
  const t0 = performance.now();
  const body = JSON.stringify(S.params);
  tracked(getJSON(`/api/frames/${id}/decode`, { method: "POST", headers: { "Content-Type": "application/json" }, body }))
    .then((pred) => {
      if (S.overlay && S.overlay.frame.id === id) {
        S.prediction = pred;
        render();
        renderPanels();
        const t = pred.timings_ms;
        $("decode-status").textContent = `decoded in ${fmt(t.peaks_grouping + t.pnp, 1)} ms on the server, ` +
          `${fmt(performance.now() - t0, 0)} ms until redrawn; ${pred.instances.length} instance(s)`;
      }
    })
    .catch((e) => setStatus(e.message, true))
    .finally(() => {
      S.decoding = false;
      if (S.decodeDirty) requestDecode();
    });
}

// ---------------------------------------------------------------------------------------------------------
// Network maps (heatmaps, PAFs): fetched as PNGs, drawn with their exact affine

function mapObjects(sel) {
  // "max"/"all" -> every object with maps; "OBJ:x" -> that object.
  const infos = S.overlay ? S.overlay.maps : [];
  if (sel === "max" || sel === "all") return infos.map((m) => [m, null]);
  const [oid, which] = sel.split(":");
  const m = infos.find((x) => String(x.obj_id) === oid);
  return m ? [[m, which === "max" || which === "all" ? null : parseInt(which, 10)]] : [];
}

function mapTransform(m, s) {
  // Canvas transform for drawing a map image: texel (j + 0.5, i + 0.5) -> display pixel of A_img_map (j, i).
  const A = m.A_img_map;
  const a = A[0][0] * s, b = A[1][0] * s, c = A[0][1] * s, d = A[1][1] * s;
  const e = (A[0][2] + 0.5) * s - 0.5 * (a + c);
  const f = (A[1][2] + 0.5) * s - 0.5 * (b + d);
  return [a, b, c, d, e, f];
}

async function refreshMaps() {
  if (!S.overlay) return;
  const id = S.overlay.frame.id;
  try {
    if ($("layer-heatmap").checked && S.overlay.maps.length) {
      const sel = $("heatmap-channel").value;
      const key = `${id}|${sel}|${S.scale}`;
      if (S.heat.key !== key) {
        const parts = mapObjects(sel);
        const bitmaps = await tracked(Promise.all(parts.map(([m, k]) =>
          loadBitmap(`/api/frames/${id}/heatmap?obj_id=${m.obj_id}` + (k === null ? "" : `&keypoint=${k}`)))));
        if (!S.overlay || S.overlay.frame.id !== id) return;
        S.heat = { key, canvas: colourHeat(parts.map((p) => p[0]), bitmaps) };
      }
    }
    if ($("layer-paf").checked && S.overlay.maps.length) {
      const sel = $("paf-edge").value;
      const key = `${id}|${sel}`;
      if (S.paf.key !== key) {
        const parts = mapObjects(sel);
        const bitmaps = await tracked(Promise.all(parts.map(([m, e]) =>
          loadBitmap(`/api/frames/${id}/paf?obj_id=${m.obj_id}` + (e === null ? "" : `&edge=${e}`)))));
        if (!S.overlay || S.overlay.frame.id !== id) return;
        S.paf = { key, fields: parts.map(([m], n) => pafField(m, bitmaps[n])) };
      }
    }
  } catch (e) { setStatus(e.message, true); }
  render();
}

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

function pafField(m, bitmap) {
  const [h, w] = m.map_hw;
  const off = document.createElement("canvas");
  off.width = w;
  off.height = h;
  const ctx = off.getContext("2d", { willReadFrequently: true });
  ctx.drawImage(bitmap, 0, 0);
  const px = ctx.getImageData(0, 0, w, h).data;
  const vx = new Float32Array(w * h), vy = new Float32Array(w * h), mag = new Float32Array(w * h);
  const hsv = ctx.createImageData(w, h);
  for (let i = 0; i < w * h; i++) {
    vx[i] = (px[4 * i] - 128) / 127;
    vy[i] = (px[4 * i + 1] - 128) / 127;
    mag[i] = px[4 * i + 2] / 255;
    const hue = (Math.atan2(vy[i], vx[i]) / (2 * Math.PI) + 1) % 1;
    const [r, g, b] = hsvToRgb(hue, 1, 1);
    hsv.data[4 * i] = r; hsv.data[4 * i + 1] = g; hsv.data[4 * i + 2] = b;
    hsv.data[4 * i + 3] = Math.min(1, mag[i] * 1.5) * 200;
  }
  const angle = document.createElement("canvas");
  angle.width = w;
  angle.height = h;
  angle.getContext("2d").putImageData(hsv, 0, 0);
  return { m, w, h, vx, vy, mag, angle };
}

function hsvToRgb(h, s, v) {
  const i = Math.floor(h * 6), f = h * 6 - i, p = v * (1 - s), q = v * (1 - f * s), t = v * (1 - (1 - f) * s);
  const [r, g, b] = [[v, t, p], [q, v, p], [p, v, t], [p, q, v], [t, p, v], [v, p, q]][i % 6];
  return [r * 255, g * 255, b * 255];
}

// ---------------------------------------------------------------------------------------------------------
// Drawing. Image coordinates: pixel centres at integers; the canvas shows them scaled by S.scale.

function resize() {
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

function imageTransform(ctx) {
  const s = S.scale;
  ctx.setTransform(s, 0, 0, s, 0.5 * s, 0.5 * s);
}

function toScreen(p) { return [(p[0] + 0.5) * S.scale, (p[1] + 0.5) * S.scale]; }

function polyline(ctx, pts, closed) {
  let started = false;
  ctx.beginPath();
  for (const p of pts) {
    if (!p) { started = false; continue; }
    if (!started) { ctx.moveTo(p[0], p[1]); started = true; } else ctx.lineTo(p[0], p[1]);
  }
  if (closed && pts.length > 2 && pts.every((p) => p)) ctx.closePath();
  ctx.stroke();
}

function segment(ctx, a, b) {
  if (!a || !b) return;
  ctx.beginPath();
  ctx.moveTo(a[0], a[1]);
  ctx.lineTo(b[0], b[1]);
  ctx.stroke();
}

function drawPose(ctx, pose, colour, dashed) {
  if (!pose || !pose.in_front) return;
  const s = S.scale;
  ctx.setLineDash(dashed ? [6 / s, 4 / s] : []);
  ctx.strokeStyle = colour;
  if ($("pose-contour").checked || dashed) {
    ctx.lineWidth = (dashed ? 1.5 : 2) / s;
    for (const c of pose.contour) polyline(ctx, c, true);
  }
  if ($("pose-box").checked || dashed) {
    ctx.lineWidth = (dashed ? 1 : 1.5) / s;
    for (const [a, b] of S.info.box_edges) segment(ctx, pose.box[a], pose.box[b]);
  }
  if ($("pose-axes").checked) {
    ctx.lineWidth = (dashed ? 1.5 : 3) / s;
    for (let i = 0; i < 3; i++) {
      ctx.strokeStyle = AXIS_COLOURS[i];
      segment(ctx, pose.axes[0], pose.axes[i + 1]);
    }
  }
  ctx.setLineDash([]);
}

function drawSkeleton(ctx, kps, edges, colour, opts) {
  const s = S.scale;
  ctx.strokeStyle = colour;
  ctx.lineWidth = (opts.dashed ? 1.5 : 2.5) / s;
  ctx.setLineDash(opts.dashed ? [5 / s, 4 / s] : []);
  for (const [a, b] of edges) segment(ctx, kps[a], kps[b]);
  ctx.setLineDash([]);
  kps.forEach((p, k) => {
    if (!p) return;
    ctx.beginPath();
    ctx.arc(p[0], p[1], (opts.dashed ? 5 : 4) / s, 0, 2 * Math.PI);
    if (opts.dashed) { ctx.lineWidth = 1.5 / s; ctx.stroke(); } else {
      ctx.fillStyle = opts.inliers && opts.inliers[k] === false && opts.posed ? "#000" : colour;
      ctx.fill();
      ctx.lineWidth = 1 / s;
      ctx.strokeStyle = "#000";
      ctx.stroke();
      ctx.strokeStyle = colour;
    }
  });
}

function drawPeaks(ctx) {
  const s = S.scale;
  for (const pl of S.prediction.peaks) {
    const K = Math.max(1, (S.objects[pl.obj_id] || {}).num_keypoints || 8);
    pl.xy.forEach((p, n) => {
      const k = pl.keypoint[n];
      ctx.strokeStyle = `hsl(${(360 * k) / K}, 100%, 60%)`;
      ctx.lineWidth = 2 / s;
      const r = 5 / s;
      segment(ctx, [p[0] - r, p[1] - r], [p[0] + r, p[1] + r]);
      segment(ctx, [p[0] - r, p[1] + r], [p[0] + r, p[1] - r]);
    });
  }
}

function drawPaf(ctx) {
  const s = S.scale;
  const style = $("paf-style").value;
  for (const f of S.paf.fields || []) {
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
    ctx.lineWidth = 1.5 / s;
    ctx.strokeStyle = "rgba(255,255,255,0.9)";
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
  }
}

function label(ctx, text, p, colour) {
  ctx.font = "12px system-ui, sans-serif";
  const w = ctx.measureText(text).width;
  ctx.fillStyle = "rgba(0,0,0,0.65)";
  ctx.fillRect(p[0], p[1] - 12, w + 6, 15);
  ctx.fillStyle = colour;
  ctx.fillText(text, p[0] + 3, p[1]);
}

function topLeft(pose) {
  const pts = (pose && pose.box ? pose.box : []).filter((p) => p);
  if (!pts.length) return null;
  return [Math.min(...pts.map((p) => p[0])), Math.min(...pts.map((p) => p[1]))];
}

function drawMetricLabels(ctx) {
  for (const g of S.prediction.ground_truth) {
    if (!g.metrics.length) continue;
    const tl = topLeft(g.pose);
    if (!tl) continue;
    const m = g.metrics[0];
    const text = m.value === null ? `gt ${g.gt_id}: no estimate` :
      `gt ${g.gt_id}: ${m.name} ${fmt(m.value)} ${m.unit} ${m.passed ? "pass" : "fail"}`;
    const p = toScreen(tl);
    label(ctx, text, [Math.max(2, p[0]), Math.max(14, p[1] - 4)], m.passed ? "#7CFC00" : "#ff6b6b");
  }
}

function drawTimings(ctx) {
  const t = S.prediction.timings_ms;
  const lines = Object.entries(t).map(([k, v]) => `${k}: ${fmt(v, 1)} ms`);
  const cv = $("view");
  lines.forEach((line, n) => label(ctx, line, [cv.width - 170, 16 + 16 * n], "#ffffff"));
}

function render() {
  const cv = $("view");
  const ctx = cv.getContext("2d");
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, cv.width, cv.height);
  if (!S.overlay || !S.image) return;
  imageTransform(ctx);
  ctx.imageSmoothingEnabled = S.scale < 2;
  ctx.drawImage(S.image, -0.5, -0.5, S.overlay.width, S.overlay.height);
  const pred = S.prediction;
  if ($("layer-heatmap").checked && S.heat.canvas) {
    ctx.save();
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.drawImage(S.heat.canvas, 0, 0);
    ctx.restore();
  }
  if ($("layer-paf").checked && S.paf.fields) drawPaf(ctx);
  imageTransform(ctx);
  if ($("layer-gt").checked) {
    for (const g of pred.ground_truth) {
      drawPose(ctx, g.pose, GT_COLOUR, true);
      const obj = S.objects[g.obj_id];
      if (g.keypoints.length && obj) drawSkeleton(ctx, g.keypoints, obj.edges, GT_COLOUR, { dashed: true });
    }
  }
  pred.instances.forEach((inst) => {
    const colour = rgb(instColour(inst.index));
    if ($("layer-pose").checked && inst.pose) drawPose(ctx, inst.pose, colour, false);
    const obj = S.objects[inst.obj_id];
    if ($("layer-skeleton").checked && obj && inst.keypoints.length) {
      drawSkeleton(ctx, inst.keypoints, obj.edges, colour, { inliers: inst.inliers, posed: !!inst.pose });
    }
  });
  if ($("layer-peaks").checked) drawPeaks(ctx);
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  if ($("layer-metrics").checked) drawMetricLabels(ctx);
  if ($("layer-timings").checked) drawTimings(ctx);
  window.kppaf.renders += 1;
  window.kppaf.renderedAt = performance.now();
}

// ---------------------------------------------------------------------------------------------------------
// Panels: per-instance metrics and per-stage timings

function renderPanels() {
  const pred = S.prediction;
  $("metrics-panel").hidden = !$("layer-metrics").checked;
  $("timings-panel").hidden = !$("layer-timings").checked;
  if (!pred) return;
  const mt = $("metrics-table");
  mt.replaceChildren();
  const names = ["ADD(-S)", "ADD-S", "2D", "MSSD", "MSPD"];
  const head = el("tr");
  for (const h of ["instance", "object", "keypoints", "reprojection px", ...names]) head.append(el("th", {}, h));
  mt.append(head);
  for (const g of pred.ground_truth) {
    const tr = el("tr");
    const inst = g.matched === null ? null : pred.instances[g.matched];
    const obj = S.objects[g.obj_id];
    const swatch = inst ? `#${inst.index}` : "none";
    tr.append(el("td", { style: inst ? `color:${rgb(instColour(inst.index))}` : "" }, `gt ${g.gt_id} <- ${swatch}`),
      el("td", {}, obj ? obj.name : String(g.obj_id)),
      el("td", {}, inst ? String(inst.num_keypoints) : "-"),
      el("td", {}, inst ? fmt(inst.reproj_error_px, 2) : "-"));
    for (const n of names) {
      const m = g.metrics.find((x) => x.name === n);
      if (!m) { tr.append(el("td", {}, "-")); continue; }
      const text = m.value === null ? "missed" : `${fmt(m.value)} ${m.unit} ${m.passed ? "pass" : "fail"}`;
      tr.append(el("td", { class: m.passed ? "pass" : "fail", title: `threshold ${fmt(m.threshold, 2)} ${m.unit}` }, text));
    }
    mt.append(tr);
  }
  for (const inst of pred.instances.filter((i) => i.matched_gt_id === null)) {
    const tr = el("tr");
    const obj = S.objects[inst.obj_id];
    tr.append(el("td", { style: `color:${rgb(instColour(inst.index))}` }, `#${inst.index} (no ground truth)`),
      el("td", {}, obj ? obj.name : String(inst.obj_id)), el("td", {}, String(inst.num_keypoints)),
      el("td", {}, fmt(inst.reproj_error_px, 2)));
    for (let n = 0; n < names.length; n++) tr.append(el("td", {}, inst.pose ? "false positive" : "no pose"));
    mt.append(tr);
  }
  const tt = $("timings-table");
  tt.replaceChildren();
  for (const [k, v] of Object.entries(pred.timings_ms)) {
    const tr = el("tr");
    tr.append(el("td", {}, k), el("td", {}, `${fmt(v, 2)} ms`));
    tt.append(tr);
  }
}

// ---------------------------------------------------------------------------------------------------------
// Dataset summary: the paper's table and accuracy-threshold curves (plotly, served by this server)

async function loadSummary() {
  let sm;
  try { sm = await tracked(getJSON("/api/summary")); } catch (e) { setStatus(e.message, true); return; }
  S.summaryDone = sm.complete;
  $("summary-status").textContent = sm.complete ? `${sm.scored} frames scored.` :
    `scoring: ${sm.scored}/${sm.num_frames} frames so far (updates by itself).`;
  const t = $("auc-table");
  t.replaceChildren();
  if (!sm.table.length) {
    t.append(el("caption", {}, S.info.source === "ground_truth" ? "no predictions to score" : "nothing scored yet"));
    return;
  }
  t.append(el("caption", {}, "AuC in % (ADD(-S), ADD-S to 10 cm; 2D projection to 40 px); BOP recalls"));
  const head = el("tr");
  for (const h of ["object", "ADD(-S)", "ADD-S", "2D", "MSSD", "MSPD", "n"]) head.append(el("th", {}, h));
  t.append(head);
  for (const r of sm.table) {
    const tr = el("tr");
    tr.append(el("td", {}, r.key === "mean" ? "mean" : r.name), el("td", {}, fmt(r.add)), el("td", {}, fmt(r.adds)),
      el("td", {}, fmt(r.proj2d)), el("td", {}, fmt(r.mssd, 3)), el("td", {}, fmt(r.mspd, 3)), el("td", {}, String(r.n)));
    if (r.key === "mean") tr.style.fontWeight = "bold";
    t.append(tr);
  }
  if (typeof Plotly === "undefined") { setStatus("plotly.min.js did not load: no curves", true); return; }
  sm.curves.forEach((panel, n) => {
    const traces = panel.curves.map((c, i) => ({
      x: c.threshold, y: c.accuracy, type: "scatter", mode: "lines", name: c.name,
      line: { color: rgb(PALETTE[i % PALETTE.length]) },
    }));
    const layout = {
      title: { text: `${panel.metric} accuracy-threshold curve` }, margin: { l: 50, r: 10, t: 40, b: 45 },
      xaxis: { title: { text: `threshold (${panel.unit})` }, range: [0, panel.max_threshold] },
      yaxis: { title: { text: "accuracy" }, range: [0, 1] }, showlegend: true, legend: { x: 0.02, y: 0.98 },
    };
    Plotly.react($(`curve-${n}`), traces, layout, { displayModeBar: false, responsive: true });
  });
}

window.addEventListener("DOMContentLoaded", init);
