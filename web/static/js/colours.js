// Colours of instances, ground truth and axes: the server's (kppaf_core.evaluation.overlay, sent in
// /api/info as info.colours), so that the page and the overlay images agree. None are written here.

let C = null; // info.colours: { palette: [[r, g, b], ...], ground_truth: [r, g, b], axes: [x, y, z colours] }

export function setColours(colours) { C = colours; }

export function rgb(c, a) { return a === undefined ? `rgb(${c[0]},${c[1]},${c[2]})` : `rgba(${c[0]},${c[1]},${c[2]},${a})`; }

/** CSS colour of predicted instance i (the palette, cycling). */
export function instColour(i) { return rgb(C.palette[i % C.palette.length]); }

export function gtColour() { return rgb(C.ground_truth); }

/** CSS colour of axis i (0 x, 1 y, 2 z). */
export function axisColour(i) { return rgb(C.axes[i]); }
