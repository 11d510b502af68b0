// kppaf inspection page: the API sends data (points in image pixels, projected with each frame's exact K;
// network maps as small PNGs with their affine); the ES modules of js/ draw it on a canvas. No build step,
// no CDN. This entry module only starts them:
//   state.js (state, DOM helpers), api.js (fetches), colours.js (the server's palette), canvas.js, maps.js,
//   one module per overlay layer (heatmap.js, paf.js, peaks.js, skeleton.js, pose.js, ground_truth.js,
//   kp_errors.js, metrics.js, timings.js), legend.js (what the colours mean), view.js (draws the layers in
//   order), frames.js (the browser), decoder.js (the decode debugger), summary.js (eval's table and the curves,
//   plotly loaded when the summary is opened), main.js (start-up).
import "./js/main.js";
