// The page's state and small DOM helpers, shared by every module.

export const S = {
  info: null, objects: {}, frames: [], current: -1, overlay: null, prediction: null, image: null,
  heat: { key: null, canvas: null }, paf: { key: null, fields: null }, params: null, scale: 1,
  decoding: false, decodeDirty: false, decodeSeq: 0, summaryDone: false,
  total: 0, listSeq: 0, loadingMore: false, // the list: frames in the current order, loads begun, a page loading
  isolated: null, // the instance shown alone (others dimmed): { obj_id, inst: index or null, gt: gt_id or null }
};
// For tests and the console: renders counts finished redraws, busy counts loads in flight.
export const hooks = { state: S, renders: 0, busy: 0, renderedAt: 0 };
window.kppaf = hooks;

export const $ = (id) => document.getElementById(id);

export function el(tag, attrs, text) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

export function fmt(v, d) { return v === null || v === undefined ? "-" : Number(v).toFixed(d === undefined ? 1 : d); }

export function setStatus(msg, isError) {
  const e = $("status");
  e.textContent = msg;
  e.className = isError ? "error" : "";
}

export const checked = (id) => $(id).checked;

/** The object filter of the frame browser lets obj_id through (no filter: every object). */
export function objectShown(objId) {
  const v = $("obj-filter").value;
  return !v || parseInt(v, 10) === objId;
}

/** How opaque a predicted instance (its index) or ground truth (its gt_id) is drawn: dimmed when another
 * instance is isolated; 0 when the object filter leaves its object out. */
export function alphaOf(objId, instIndex, gtId) {
  if (!objectShown(objId)) return 0;
  const iso = S.isolated;
  if (!iso) return 1;
  const hit = (instIndex !== null && iso.inst === instIndex) ||
    (gtId !== null && iso.gt === gtId && iso.obj_id === objId);
  return hit ? 1 : 0.18;
}

/** The overlay checkboxes (the presets set them; the legend depends on them), bottom layer first. */
export const LAYER_IDS = ["layer-heatmap", "layer-paf", "layer-peaks", "layer-skeleton", "layer-pose", "pose-contour",
  "pose-box", "pose-axes", "layer-gt", "layer-untrained", "layer-kperr", "layer-metrics"];
