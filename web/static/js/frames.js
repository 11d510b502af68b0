// The frame browser: the list (thumbnails, pass/fail badges, filter, sort; fetched a page at a time),
// keyboard navigation, and loading a frame's overlay and image.

import { getJSON, loadBitmap, tracked } from "./api.js";
import { resize } from "./canvas.js";
import { followObjects, paramsAreDefault, requestDecode } from "./decoder.js";
import { $, S, el, setStatus } from "./state.js";
import { refreshMaps, renderPanels } from "./view.js";

// The list holds the first pages of the current order (filter and sort), PAGE frames at a time: scrolling
// to its end (or "more") fetches the next page, so that a dataset of 100,000 frames is never sent whole.
export const PAGE = 200;
const MAX_LIMIT = 5000; // the server's largest page

function pageQuery(offset, limit) {
  const q = new URLSearchParams({ sort: $("sort").value });
  if ($("obj-filter").value) q.set("obj_id", $("obj-filter").value);
  q.set("offset", String(offset));
  q.set("limit", String(limit));
  return `/api/frames?${q}`;
}

let prefetched = null; // { url, promise } of the first page, asked for while /api/info loads

/** Ask for the list's first page now (start-up: at the same time as /api/info); the first load takes it. */
export function prefetchFirstPage() {
  const url = pageQuery(0, PAGE);
  prefetched = { url, promise: tracked(getJSON(url)) };
}

/** The frames [offset, offset + count) of the current order, fetched in pages of at most MAX_LIMIT. */
async function fetchRange(offset, count) {
  let frames = [];
  let list;
  do {
    const url = pageQuery(offset + frames.length, Math.min(MAX_LIMIT, count - frames.length));
    const early = prefetched && prefetched.url === url ? prefetched.promise : null;
    prefetched = null;
    list = await (early || tracked(getJSON(url)));
    frames = frames.concat(list.frames);
  } while (frames.length < count && frames.length < list.total - offset && list.frames.length);
  return { list, frames };
}

function showCount() {
  const loaded = S.frames.length;
  $("frame-count").textContent = `${S.total} frames` + (loaded < S.total ? ` (the first ${loaded} listed)` : "") +
    (S.info.source !== "ground_truth" ? `, ${S.scored}/${S.numFrames} scored` : "");
  $("more-frames").hidden = loaded >= S.total;
}

/** Load the frame list (filter and sort of the controls) again: as many frames as are listed now (the poll
 * refreshes their badges and order), or its first page (opts.first: a new order, its first frame selected;
 * opts.reset: a new filter). Else the selected frame is kept wherever it moved. */
export async function loadFrames(opts) {
  const fresh = opts && (opts.first || opts.reset);
  const seq = ++S.listSeq;
  let got;
  try {
    got = await fetchRange(0, fresh ? PAGE : Math.max(PAGE, S.frames.length));
  } catch (e) { setStatus(e.message, true); return; }
  if (seq !== S.listSeq) return; // a newer load replaced this one
  const currentId = S.overlay ? S.overlay.frame.id : null;
  S.frames = got.frames;
  S.total = got.list.total;
  S.scored = got.list.scored;
  S.numFrames = got.list.num_frames;
  showCount();
  renderList();
  if (!S.frames.length) { S.current = -1; return; }
  const first = opts && opts.first;
  let idx = currentId && !first ? S.frames.findIndex((f) => f.id === currentId) : first ? 0 : -1;
  if (idx < 0 && currentId && !fresh) { S.current = -1; highlight(); return; } // moved beyond the listed pages
  const hash = new URLSearchParams(location.hash.slice(1)).get("frame");
  if (idx < 0 && hash && !S.overlay) idx = await findListed(hash); // the page opened on a frame's address
  if (idx < 0) idx = 0;
  if (S.overlay && S.overlay.frame.id === S.frames[idx].id) S.current = idx; // same frame, maybe moved
  else await selectFrame(idx);
  highlight(first);
}

/** The index of frame `id` in the list, fetching further pages for it up to MAX_LIMIT frames; -1 if not. */
async function findListed(id) {
  let idx = S.frames.findIndex((f) => f.id === id);
  while (idx < 0 && S.frames.length < Math.min(S.total, MAX_LIMIT) && await loadMore()) {
    idx = S.frames.findIndex((f) => f.id === id);
  }
  return idx;
}

/** Fetch the next page of the list and append it; false when there is none (or the list was reloaded). */
export async function loadMore() {
  if (S.loadingMore || S.frames.length >= S.total) return false;
  S.loadingMore = true;
  const seq = S.listSeq;
  let got;
  try {
    got = await fetchRange(S.frames.length, PAGE);
  } catch (e) {
    setStatus(e.message, true);
    return false;
  } finally {
    S.loadingMore = false;
  }
  if (seq !== S.listSeq) return false;
  S.frames = S.frames.concat(got.frames);
  S.total = got.list.total;
  S.scored = got.list.scored;
  showCount();
  renderList();
  return got.frames.length > 0;
}

/** Fetch more when the list is scrolled near its end, or does not fill its box. */
export function onListScroll() {
  const ol = $("frame-list");
  if (ol.scrollTop + ol.clientHeight >= ol.scrollHeight - 2 * 56) loadMore();
}

function badge(f) {
  if (S.info.source === "ground_truth") return el("span", { class: "badge wait" }, `${f.num_gt} gt`);
  if (!f.scored) return el("span", { class: "badge wait" }, "...");
  if (f.failed > 0) return el("span", { class: "badge bad", title: "failing instances" }, `${f.failed} fail`);
  return el("span", { class: "badge ok" }, f.num_gt ? "pass" : "no gt");
}

function itemKey(f) { return `${f.id} ${f.scored} ${f.failed}`; }

/** The list's items brought up to S.frames: an item is made anew only where its frame or badge changed. */
function renderList() {
  const ol = $("frame-list");
  const items = ol.children;
  S.frames.forEach((f, i) => {
    const old = items[i];
    if (old && old.dataset.key === itemKey(f)) return;
    const li = el("li", { "data-id": f.id, "data-key": itemKey(f), title: f.id });
    const img = el("img", { src: `/api/frames/${f.id}/thumbnail`, loading: "lazy", alt: "" });
    const text = el("span", { class: "frame-label" }, `${f.split} scene ${f.scene_id}\nimage ${f.im_id}`);
    li.append(img, text, badge(f));
    li.addEventListener("click", () => selectFrame(i));
    if (old) ol.replaceChild(li, old); else ol.append(li);
  });
  while (items.length > S.frames.length) ol.lastElementChild.remove();
  markCurrent(); // not scrolled: a page appended while the list is scrolled down leaves it where it is
  if (ol.scrollHeight <= ol.clientHeight && S.frames.length < S.total) loadMore();
}

/** Mark the selected frame in the list. */
function markCurrent() {
  const items = $("frame-list").children;
  for (let i = 0; i < items.length; i++) items[i].classList.toggle("current", i === S.current);
}

/** Mark the selected frame in the list and scroll it into view (toTop: the list scrolled to its top). */
function highlight(toTop) {
  const ol = $("frame-list");
  markCurrent();
  if (toTop) ol.scrollTop = 0;
  const cur = ol.children[S.current];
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
  if (next === S.frames.length && S.frames.length < S.total) {
    loadMore().then((more) => { if (more) selectFrame(next); });
    return;
  }
  if (next >= 0 && next < S.frames.length && next !== S.current) selectFrame(next);
}

/** Show frame `id`: select it in the list (further pages fetched for it), the object filter cleared when
 * the filter leaves it out. */
export async function openFrame(id) {
  let idx = await findListed(id);
  if (idx < 0 && $("obj-filter").value) {
    $("obj-filter").value = "";
    await loadFrames({ reset: true });
    idx = await findListed(id);
  }
  if (idx >= 0) {
    await selectFrame(idx);
    highlight();
    $("view").scrollIntoView({ block: "nearest" });
  }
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
    S.isolated = null;
    $("isolated").textContent = "";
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
