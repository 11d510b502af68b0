// The network maps of the frame (overlay.maps): which to load for a channel choice, and how to place them.

import { S, objectShown } from "./state.js";

/** "max"/"all" -> every object with maps (that the object filter shows); "OBJ:x" -> that object:
 * [[mapInfo, channel or null], ...]. */
export function mapObjects(sel) {
  const infos = (S.overlay ? S.overlay.maps : []).filter((m) => objectShown(m.obj_id));
  if (sel === "max" || sel === "all") return infos.map((m) => [m, null]);
  const [oid, which] = sel.split(":");
  const m = infos.find((x) => String(x.obj_id) === oid);
  return m ? [[m, which === "max" || which === "all" ? null : parseInt(which, 10)]] : [];
}

/** Canvas transform for drawing a map image: texel (j + 0.5, i + 0.5) -> display pixel of A_img_map (j, i). */
export function mapTransform(m, s) {
  const A = m.A_img_map;
  const a = A[0][0] * s, b = A[1][0] * s, c = A[0][1] * s, d = A[1][1] * s;
  const e = (A[0][2] + 0.5) * s - 0.5 * (a + c);
  const f = (A[1][2] + 0.5) * s - 0.5 * (b + d);
  return [a, b, c, d, e, f];
}
