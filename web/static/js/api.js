// Talking to the server: JSON endpoints and PNG bitmaps; every load counts in hooks.busy while in flight.

import { hooks } from "./state.js";

export async function api(path, opts) {
  const r = await fetch(path, opts);
  if (!r.ok) {
    let msg = r.statusText;
    try { msg = (await r.json()).message; } catch (e) { /* not JSON */ }
    throw new Error(`${path}: ${msg}`);
  }
  return r;
}

export const getJSON = async (path, opts) => (await api(path, opts)).json();

export const postJSON = (path, body) =>
  getJSON(path, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });

export async function tracked(promise) {
  hooks.busy += 1;
  try { return await promise; } finally { hooks.busy -= 1; }
}

export async function loadBitmap(url) {
  const blob = await (await api(url)).blob();
  return createImageBitmap(blob);
}
