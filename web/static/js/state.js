// The page's state and small DOM helpers, shared by every module.

export const S = {
  info: null, objects: {}, frames: [], current: -1, overlay: null, prediction: null, image: null,
  heat: { key: null, canvas: null }, paf: { key: null, fields: null }, params: null, scale: 1,
  decoding: false, decodeDirty: false, decodeSeq: 0, summaryDone: false,
  total: 0, listSeq: 0, loadingMore: false, // the list: frames in the current order, loads begun, a page loading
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
