// Colours of instances, ground truth, pass/fail, axes and PAF edges: the server's
// (kppaf_core.evaluation.overlay, sent in /api/info), so that the page and the overlay images agree. None
// are written here.

import { S } from "./state.js";

let C = null; // info.colours: { palette, ground_truth, passed, failed, axes: [x, y, z colours] }

export function setColours(colours) { C = colours; }

export function rgb(c, a) { return a === undefined ? `rgb(${c[0]},${c[1]},${c[2]})` : `rgba(${c[0]},${c[1]},${c[2]},${a})`; }

/** CSS colour of predicted instance i (the palette, cycling; never the pass or fail colour). */
export function instColour(i) { return rgb(C.palette[i % C.palette.length]); }

/** CSS colour of a ground truth without an estimate. */
export function gtColour() { return rgb(C.ground_truth); }

/** CSS colour of the ground truth of an object no model of the session predicts ("not a trained object"). */
export function untrainedColour() { return "rgb(140,140,140)"; }

/** CSS colour of an estimate's label when PnP gave it no pose. */
export function noPoseColour() { return "rgb(190,190,190)"; }

/** CSS colour of the PAF arrows (all edges: the edge choice picks one; the skeleton is the instance's colour). */
export function pafColour() { return "rgb(150,230,255)"; }

export function passColour() { return rgb(C.passed); }

export function failColour() { return rgb(C.failed); }

/** CSS colour of axis i (0 x, 1 y, 2 z). */
export function axisColour(i) { return rgb(C.axes[i]); }

/** CSS colour of PAF edge e of object objId: the skeleton's edge and the PAF arrows alike. */
export function edgeColour(objId, e) {
  const cs = (S.objects[objId] || {}).edge_colours || [];
  return cs.length ? rgb(cs[e % cs.length]) : "#ffffff";
}

/** CSS colour of keypoint k of K (the peaks layer and its legend). */
export function keypointColour(k, K) { return `hsl(${(360 * k) / Math.max(1, K)}, 100%, 60%)`; }
