// The frame browser: the list (thumbnails, pass/fail badges, filter, sort), keyboard navigation, and
// loading a frame's overlay and image.

import { getJSON, loadBitmap, tracked } from "./api.js";
import { resize } from "./canvas.js";
import { followObjects, paramsAreDefault, requestDecode } from "./decoder.js";
import { $, S, el, setStatus } from "./state.js";
import { refreshMaps, renderPanels } from "./view.js";

/** Load the frame list (filter and sort of the controls); opts.first: select its first frame (a new order
 * starts at its top), else keep the selected frame wherever it moved. */
export async function loadFrames(opts) {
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
  const first = opts && opts.first;
  let idx = currentId && !first ? S.frames.findIndex((f) => f.id === currentId) : first ? 0 : -1;
  const hash = new URLSearchParams(location.hash.slice(1)).get("frame");
  if (idx < 0 && hash) idx = S.frames.findIndex((f) => f.id === hash);
  if (idx < 0) idx = 0;
  if (S.overlay && S.overlay.frame.id === S.frames[idx].id) S.current = idx; // same frame, maybe moved
  else await selectFrame(idx);
  highlight(first);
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
    const text = el("span", { class: "frame-label" }, `${f.split} scene ${f.scene_id}\nimage ${f.im_id}`);
    li.append(img, text, badge(f));
    li.addEventListener("click", () => selectFrame(i));
    ol.append(li);
  });
  highlight();
}

/** Mark the selected frame in the list and scroll it into view (toTop: the list scrolled to its top). */
function highlight(toTop) {
  const ol = $("frame-list");
  const items = ol.children;
  for (let i = 0; i < items.length; i++) items[i].classList.toggle("current", i === S.current);
  if (toTop) ol.scrollTop = 0;
  const cur = items[S.current];
  if (cur) cur.scrollIntoView({ block: "nearest" });
}

export function onKey(ev) {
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
    if (!$("obj-filter").value) followObjects(overlay.frame.obj_ids);
    S.overlay = overlay;
    S.image = image;
    S.prediction = overlay.prediction;
    S.heat.key = null;
    S.paf.key = null;
    history.replaceState(null, "", `#frame=${encodeURIComponent(f.id)}`);
    const st = overlay.frame;
    $("frame-title").textContent = `${f.id}: split '${st.split}', scene ${st.scene_id}, image ${st.im_id}, ` +
      `${overlay.width}x${overlay.height}, ${st.num_gt} ground-truth instance(s)`;
    setStatus("");
    resize();
    if (seq === S.decodeSeq && !paramsAreDefault()) requestDecode();
    await refreshMaps();
    renderPanels();
  } catch (e) { setStatus(e.message, true); }
}
