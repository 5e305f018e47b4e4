// radlab's one UI for a scan, an ES module imported by app.js, in three
// modes over one image pipeline:
//   view    #/sequences/{sid}/scans/{idx}[?version=V&undistort=U]: read-only,
//           any label version (lidar versions through the nearest frame),
//           the raw or undistorted image (showViewer)
//   edit    #/sequences/{sid}/edit/{version}/{idx}: the editor (showEditor)
//   review  the same with ?mode=review
//
// The radar image is tone-mapped on a canvas (gain, gamma, colour map) and
// panned / zoomed with the mouse, the neighbouring scans prefetched; boxes,
// range rings, trajectories and comments are SVG over it, in image units
// under one view transform. Every edit is a PATCH of the scan with If-Match
// (autosave); a 409 edit_conflict shows the other edit next to this one and
// lets the user keep either.
import * as G from "/ui/geometry.js";

const RES_M = G.IMAGE.resolution_m;
const WIDTH_PX = G.IMAGE.width_px;
const STAGE_PX = 720;
const CLASSES = ["Car", "Pedestrian", "Cyclist", "Misc"];
const SVG_NS = "http://www.w3.org/2000/svg";
const KEEP_AROUND = 3; // cached scans either side of the shown one

// Shortcuts, shown by the "?" overlay (and the README).
export const SHORTCUTS = [
  ["← / →, PageUp / PageDown", "previous / next scan (← → move the box while one is selected)"],
  ["wheel, drag on the background", "zoom, pan"],
  ["D", "draw a box: drag along the vehicle (length, heading), move for the width, click"],
  ["click, drag a box", "select, move"],
  ["drag a corner / the front handle", "resize / rotate"],
  ["arrows (Shift: ×10)", "move the selected box 0.1 m"],
  ["Q / E (Shift: ×10)", "rotate the selected box 1°"],
  ["[ / ] and - / = (Shift: ×10)", "length and width −/+ 0.1 m"],
  ["Delete / Backspace", "delete the selected box"],
  ["T / G", "start a new track with the box / assign it to a track"],
  ["C", "copy the box to the next scan, predicted with its velocity"],
  ["K / I", "toggle keyframe / interpolate the box's track between keyframes"],
  ["S / M", "split the track at this scan / merge it into another track"],
  ["Ctrl+Z / Ctrl+Shift+Z", "undo / redo (server-side)"],
  ["L / V", "lidar points overlay / motion view"],
  ["Tab", "switch between edit and review mode"],
  ["A / R / F (review)", "accept / reject / needs-fix this scan"],
  ["Shift+A / R / F (review)", "the same for the selected box's track"],
  ["N (review)", "next unreviewed scan"],
  ["click (review)", "comment on a point"],
  ["Esc", "cancel drawing, deselect, close dialogs"],
  ["?", "this list"],
];

let E = null; // the editor of the version shown

function svg(tag, attrs = {}) {
  const e = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  return e;
}

function fmtTime(us) {
  if (us == null) return "–";
  const d = new Date(Math.floor(us / 1000));
  return d.toISOString().replace("T", " ").replace("Z", "") + ` UTC (${us} µs)`;
}

function newId() {
  if (window.crypto && crypto.randomUUID) return crypto.randomUUID();
  return "b" + Date.now().toString(16) + Math.random().toString(16).slice(2, 10);
}

function newTrackId() {
  return newId().replace(/-/g, "").slice(0, 8);
}

const ROLE_RANK = { viewer: 0, annotator: 1, reviewer: 2, admin: 3 };

// The image choices of the viewer: raw, or undistorted with an ego velocity.
export const UNDISTORT = [["none", "raw"], ["estimated", "undistorted: Doppler ego velocity"], ["groundtruth", "undistorted: GNSS-INS velocity"]];

// The editor (mode "edit") or review mode ("review") of label version
// versionId at scan idx.
export async function showEditor(ctx, seqId, versionId, idx, mode) {
  if (!E || E.family !== "edit" || E.seqId !== seqId || E.versionId !== versionId || !E.root.isConnected) {
    E = await createScanUi(ctx, seqId, versionId);
  }
  E.mode = mode === "review" ? "review" : "edit";
  await E.show(idx);
}

// The read-only viewer of a sequence at scan idx: the boxes of label
// version versionParam (the newest version when null, none when ""), the
// image raw or undistorted (one of UNDISTORT).
export async function showViewer(ctx, seqId, versionParam, idx, undistort) {
  if (!E || E.family !== "view" || E.seqId !== seqId || !E.root.isConnected) {
    E = await createScanUi(ctx, seqId, null);
  }
  await E.showView(idx, versionParam, undistort);
}

// Every scan of the sequence, a page of 10000 at a time.
async function allScans(getJson, seqId) {
  const items = [];
  for (;;) {
    const r = await getJson(`/sequences/${seqId}/radar-scans?offset=${items.length}&limit=10000`);
    items.push(...r.items);
    if (!r.items.length || items.length >= r.total) return items;
  }
}

// versionId null: the viewer (its version chosen per scan shown).
async function createScanUi(ctx, seqId, versionId) {
  const { getJson, apiFetch, el, me } = ctx;
  const family = versionId == null ? "view" : "edit";
  const seq = await getJson(`/sequences/${seqId}`);
  const versions = family === "view" ? (await getJson(`/sequences/${seqId}/label-versions`)).items : null;
  const version = family === "edit" ? await getJson(`/label-versions/${versionId}`) : null;
  const scans = await allScans(getJson, seqId);
  const ego = new Map();
  if (family === "edit") {
    getJson(`/sequences/${seqId}/ego-velocities?limit=10000`).then((r) => {
      for (const it of r.items || []) ego.set(it.timestamp_us, it);
    }).catch(() => {});
  }
  const rank = ROLE_RANK[me.role] ?? 0;
  const editable = family === "edit";
  const ed = {
    family, versionId, seqId, seq, version, scans, ego, mode: family === "view" ? "view" : "edit", idx: 0,
    undistort: "none",
    cache: new Map(),
    view: { scale: STAGE_PX / WIDTH_PX, tx: 0, ty: 0 },
    tone: { gain: 4, gamma: 0.8, map: "grey" },
    overlays: { lidar: false, motion: false },
    selected: null,
    undo: [], redo: [],
    reviewStates: new Map(),
    tracks: new Map(),
    draw: null,
    queue: Promise.resolve(),
    queueItems: new Map(),
    accepted: new Set(),
    pendingSet: null,
    canEdit: editable && rank >= 1 && !me.read_only && version.state === "draft",
    canReview: editable && rank >= 2 && !me.read_only,
    canDraft: editable && rank >= 1 && !me.read_only,
  };

  // ---------- DOM ----------
  const canvas = el("canvas", { id: "radar-canvas", width: STAGE_PX, height: STAGE_PX });
  const overlay = svg("svg", { id: "editor-svg", width: STAGE_PX, height: STAGE_PX, viewBox: `0 0 ${STAGE_PX} ${STAGE_PX}` });
  const viewG = svg("g", { id: "view-g" });
  const ringsG = svg("g", { class: "rings" });
  const trajG = svg("g", { class: "trajectory" });
  const boxesG = svg("g", { id: "boxes-g" });
  const commentsG = svg("g", { class: "comments" });
  const draftG = svg("g", { class: "draft" });
  // The review queue's items of the scan on the image: proposed boxes
  // (radar-only vehicles, confident predictions with no box) dashed, risks
  // on a box as a ring; a click on a proposal accepts it into the draft.
  const queueG = svg("g", { id: "queue-g" });
  const scaleBar = svg("g", { id: "scale-bar" });
  viewG.append(ringsG, trajG, queueG, boxesG, commentsG, draftG);
  overlay.append(viewG, scaleBar);
  const stage = el("div", { class: "editor-stage", style: `width:${STAGE_PX}px;height:${STAGE_PX}px` }, canvas, overlay);

  const scanLabel = el("span", { id: "editor-scan-index" });
  const prev = el("button", { id: "editor-prev", text: "◀" });
  const next = el("button", { id: "editor-next", text: "▶" });
  const modeBtn = el("button", { id: "mode-toggle" });
  const saveState = el("span", { id: "save-state", "data-state": "idle", text: "" });
  const gain = el("input", { id: "tone-gain", type: "range", min: "1", max: "20", step: "0.5", value: String(ed.tone.gain) });
  const gamma = el("input", { id: "tone-gamma", type: "range", min: "0.2", max: "2", step: "0.05", value: String(ed.tone.gamma) });
  const cmap = el("select", { id: "tone-map" }, ...Object.keys(G.COLOUR_MAPS).map((m) => el("option", { value: m, text: m })));
  const lidarBox = el("input", { id: "toggle-lidar", type: "checkbox" });
  const motionBox = el("input", { id: "toggle-motion", type: "checkbox" });
  const toolbar = el("div", { class: "editor-toolbar" }, prev, " ", scanLabel, " ", next, " ", editable ? modeBtn : "",
    el("label", {}, " contrast ", gain), el("label", {}, " gamma ", gamma), el("label", {}, " colours ", cmap),
    el("label", {}, lidarBox, " lidar (L)"), el("label", {}, motionBox, " motion (V)"), " ", saveState,
    " ", el("button", { id: "help-button", text: "?" }));

  const progress = el("div", { id: "review-progress", class: "progress" });
  const progressText = el("div", { id: "review-progress-text", class: "muted" });
  const classSel = el("select", { id: "box-class" }, ...CLASSES.map((c) => el("option", { value: c, text: c })));
  const boxInfo = el("dl", { id: "box-info" });
  const readOnlyNote = el("p", { id: "read-only-note", class: "muted" });
  const boxPanel = el("div", { class: "panel" }, el("h4", { text: "Selected box" }), el("label", {}, "class ", classSel), boxInfo);
  const reviewButtons = el("p", { id: "review-buttons" },
    ...[["accepted", "accept (A)"], ["rejected", "reject (R)"], ["needs_fix", "needs fix (F)"]].map(([s, t]) =>
      el("button", { "data-review": s, text: t })), " ", el("button", { id: "next-unreviewed", text: "next unreviewed (N)" }));
  const scanState = el("dd", { id: "scan-review-state", text: "–" });
  const commentForm = el("form", { id: "comment-form", class: "hidden" },
    el("input", { id: "comment-text", type: "text", placeholder: "comment on the marked point", size: "30" }), " ",
    el("button", { id: "comment-save", type: "submit", text: "save" }));
  const commentList = el("ul", { id: "comment-list" });
  const queueArea = el("div", { id: "review-queue" });
  const reviewPanel = el("div", { class: "panel review-only" }, el("h4", { text: "Review" }),
    el("dl", {}, el("dt", { text: "this scan" }), scanState), reviewButtons, commentForm, commentList, queueArea);
  const versionInfo = el("p", { id: "version-info", class: "muted" });
  // The scan shown, in every mode.
  const scanIndex = el("dd", { id: "scan-index" });
  const scanTime = el("dd", { id: "scan-time" });
  const scanSpan = el("dd", { id: "scan-span" });
  const scanPanel = el("dl", { id: "scan-info" }, el("dt", { text: "scan" }), scanIndex,
    el("dt", { text: "scan time (row 199)" }), scanTime, el("dt", { text: "azimuth rows span" }), scanSpan);
  // The viewer's choices: the image, the label version drawn, the links to
  // its editor, review mode and evaluations.
  const undistortSel = el("select", { id: "undistort-select" }, ...UNDISTORT.map(([v, t]) => el("option", { value: v, text: t })));
  const versionSel = el("select", { id: "version-select" }, el("option", { value: "", text: "(no boxes)" }),
    ...(versions || []).map((v) => el("option", { value: v.id, text: `#${v.id} ${v.kind} (${v.stats.num_boxes} boxes)` })));
  const boxCount = el("dd", { id: "box-count", text: "–" });
  const versionLinks = el("p", { id: "version-links" });
  const evaluations = el("div", { id: "evaluations-area" });
  const viewPanel = el("div", { class: "panel" },
    el("dl", {}, el("dt", { text: "image" }), el("dd", {}, undistortSel),
      el("dt", { text: "label version" }), el("dd", {}, versionSel), el("dt", { text: "boxes drawn" }), boxCount),
    versionLinks, evaluations,
    el("p", { class: "muted" }, "Keys: ", el("kbd", { text: "←" }), " / ", el("kbd", { text: "→" }), " previous / next scan, ", el("kbd", { text: "?" }), " all keys"));
  const side = editable
    ? el("div", { class: "editor-side" }, versionInfo, readOnlyNote, progress, progressText, scanPanel, boxPanel, reviewPanel,
      el("p", { id: "editor-error", class: "error" }))
    : el("div", { class: "editor-side" }, scanPanel, viewPanel, boxPanel, el("p", { id: "editor-error", class: "error" }));
  const help = el("div", { id: "shortcuts", class: "overlay hidden" }, el("h3", { text: "Keys and mouse" }),
    el("table", {}, el("tbody", {}, ...SHORTCUTS.map(([k, t]) => el("tr", {}, el("td", {}, el("kbd", { text: k })), el("td", { text: t }))))),
    el("p", { class: "muted", text: "Esc or ? closes" }));
  const conflict = el("div", { id: "conflict-dialog", class: "overlay hidden" });
  const root = el("div", { id: "editor", "data-version": String(versionId ?? "") }, toolbar, el("div", { class: "editor-body" }, stage, side), help, conflict);
  ed.root = root;
  ctx.app.replaceChildren(root);
  if (editable) {
    ctx.crumbs.replaceChildren(el("a", { href: "#/", text: "sequences" }), " / ",
      el("a", { href: `#/sequences/${seqId}/scans/0?version=${versionId}`, text: seq.name }), ` / version #${versionId}`);
  } else {
    ctx.crumbs.replaceChildren(el("a", { href: "#/", text: "sequences" }), " / ", seq.name);
  }

  const errorEl = side.querySelector("#editor-error");
  function showError(msg) { errorEl.textContent = msg || ""; }
  // data-saves counts the server writes that succeeded (tests wait on it).
  let saves = 0;
  function setSave(state, text) {
    if (state === "saved") {
      root.setAttribute("data-saves", String(++saves));
      if (ed.pendingSet) { state = "pending"; text = "editing…"; } // more to send
    }
    saveState.setAttribute("data-state", state);
    saveState.textContent = text;
  }

  // ---------- version & permissions ----------
  function describeVersion() {
    versionInfo.replaceChildren(`#${version.id} ${version.kind} · ${version.state}` + (version.parents && version.parents.length ? ` · parent #${version.parents.join(", #")}` : ""));
    if (version.state !== "draft" && ed.canDraft) {
      const b = el("button", { id: "new-draft", text: "new draft of this version" });
      b.addEventListener("click", async () => {
        const r = await apiFetch(`/label-versions/${version.id}/drafts`, { method: "POST", headers: { "Content-Type": "application/json" }, body: "{}" });
        const body = await r.json().catch(() => ({}));
        if (!r.ok) { showError(body.error ? body.error.message : `HTTP ${r.status}`); return; }
        location.hash = `#/sequences/${seqId}/edit/${body.id}/${ed.idx}`;
      });
      versionInfo.append(" ", b);
    }
    const why = !ed.canEdit ? (me.read_only ? "read-only token" : rank < 1 ? `${me.role}: read-only` : version.state !== "draft" ? "a published version is read-only" : "") : "";
    readOnlyNote.textContent = why ? `Read-only (${why}).` : "";
    root.setAttribute("data-can-edit", ed.canEdit ? "true" : "false");
    classSel.disabled = !ed.canEdit;
    for (const b of reviewButtons.querySelectorAll("button[data-review]")) b.disabled = !ed.canReview;
  }
  if (editable) describeVersion();
  else { root.setAttribute("data-can-edit", "false"); classSel.disabled = true; }

  // ---------- data of a scan ----------
  async function fetchGrey(path) {
    const r = await apiFetch(path);
    if (!r.ok) {
      const body = await r.json().catch(() => ({}));
      throw new Error(body.error ? body.error.message : `HTTP ${r.status} on ${path}`);
    }
    const bmp = await createImageBitmap(await r.blob());
    const c = document.createElement("canvas");
    c.width = bmp.width; c.height = bmp.height;
    const g = c.getContext("2d");
    g.drawImage(bmp, 0, 0);
    const d = g.getImageData(0, 0, bmp.width, bmp.height).data;
    const grey = new Uint8Array(bmp.width * bmp.height);
    for (let i = 0; i < grey.length; i++) grey[i] = d[4 * i];
    return { grey, width: bmp.width, height: bmp.height };
  }

  function entry(i) {
    let e = ed.cache.get(i);
    if (!e) {
      const scan = scans[i];
      e = { scan, image: null, motion: null, lidar: null, state: null, statePromise: null, comments: null };
      ed.cache.set(i, e);
    }
    const q = `resolution_m=${RES_M}&width_px=${WIDTH_PX}`;
    if (!e.image) {
      const path = `/radar-scans/${e.scan.id}/cartesian.png?${q}&undistort=${ed.undistort}`;
      e.image = fetchGrey(path).then((img) => ({ ...img, path }), (err) => ({ error: err.message, path }));
    }
    if (ed.overlays.motion && !e.motion) e.motion = fetchGrey(`/radar-scans/${e.scan.id}/motion.png?${q}`).catch((err) => ({ error: err.message }));
    if (ed.overlays.lidar && !e.lidar) {
      e.lidar = apiFetch(`/radar-scans/${e.scan.id}/lidar-points?max_points=20000`).then(async (r) => {
        if (!r.ok) { const b = await r.json().catch(() => ({})); return { error: b.error ? b.error.message : `HTTP ${r.status}` }; }
        return { xy: new Float32Array(await r.arrayBuffer()) };
      }).catch((err) => ({ error: err.message }));
    }
    if (!e.state && !e.statePromise) {
      // (A promise forgotten meanwhile, e.g. for another version, stores nothing.)
      const p = scanBoxes(e.scan).then((s) => { if (e.statePromise === p) { e.state = s; e.statePromise = null; } return s; },
        (err) => { if (e.statePromise === p) e.statePromise = null; throw err; });
      e.statePromise = p;
    }
    return e;
  }
  // The boxes of a scan: the editor reads the version's scan (with its
  // revision); the viewer any version's boxes in the scan's radar frame
  // (lidar versions from the nearest labelled frame), or none.
  async function scanBoxes(scan) {
    if (editable) return getJson(`/label-versions/${versionId}/scans/${scan.timestamp_us}`);
    const v = ed.versionId;
    if (v == null) return { boxes: [] };
    const b = await getJson(`/radar-scans/${scan.id}/boxes?version=${v}`);
    // Boxes of versions that are not drafts' may carry no id: one per box
    // for the selection.
    return { boxes: b.boxes.map((x, k) => (x.box_id ? x : { ...x, box_id: `#${k + 1}` })) };
  }
  async function stateOf(e) { return e.state || (e.statePromise || entry(scans.indexOf(e.scan)).statePromise); }
  function forgetBoxes(exceptIdx) {
    for (const [i, e] of ed.cache) if (i !== exceptIdx) { e.state = null; e.statePromise = null; }
    ed.tracks.clear();
  }
  function trimCache() {
    for (const i of [...ed.cache.keys()]) if (Math.abs(i - ed.idx) > KEEP_AROUND) ed.cache.delete(i);
  }
  const cur = () => ed.cache.get(ed.idx);
  const boxes = () => (cur() && cur().state ? cur().state.boxes : []);
  const selectedBox = () => boxes().find((b) => b.box_id === ed.selected) || null;

  // ---------- review data ----------
  async function loadReviewSummary() {
    try {
      const r = await getJson(`/label-versions/${versionId}/reviews`);
      const s = r.summary || {};
      const total = (s.accepted || 0) + (s.rejected || 0) + (s.needs_fix || 0) + (s.unreviewed || 0);
      progress.replaceChildren(...["accepted", "needs_fix", "rejected", "unreviewed"].map((k) =>
        el("span", { class: `seg seg-${k}`, "data-count": String(s[k] || 0), style: `width:${total ? (100 * (s[k] || 0)) / total : 0}%`, title: `${k}: ${s[k] || 0}` })));
      progressText.textContent = `${s.accepted || 0} accepted · ${s.needs_fix || 0} needs fix · ${s.rejected || 0} rejected · ${s.unreviewed || 0} unreviewed of ${total} scans`;
      progress.setAttribute("data-summary", JSON.stringify(s));
    } catch (e) {
      progressText.textContent = `review summary: ${e.message}`;
    }
  }
  async function loadVersionScans() {
    try {
      const r = await getJson(`/label-versions/${versionId}/scans?limit=10000`);
      ed.reviewStates.clear();
      for (const it of r.items) ed.reviewStates.set(it.timestamp_us, it.review_state);
    } catch (e) { /* an older server: no per-scan states */ }
  }
  async function loadQueue() {
    // The review queue of this version; a draft shows its parent's (the
    // queue is computed on a published version, the pipeline's output),
    // asked for directly: no failed request for the draft's own.
    try {
      const from = version.state === "draft" && version.parents && version.parents.length ? version.parents[0] : versionId;
      const r = await apiFetch(`/label-versions/${from}/review-queue?limit=1000`);
      if (!r.ok) return;
      const q = await r.json();
      if (!q.items || !q.items.length) return;
      const byTs = new Map(scans.map((s, i) => [s.timestamp_us, i]));
      ed.queueItems.clear();
      q.items.forEach((it, rank) => {
        const list = ed.queueItems.get(it.timestamp_us) || [];
        list.push({ ...it, rank });
        ed.queueItems.set(it.timestamp_us, list);
      });
      drawQueue();
      const title = `Review queue (${q.total})` + (from !== versionId ? ` of #${from}` : "");
      queueArea.replaceChildren(el("h4", { text: title }), el("ol", {}, ...q.items.slice(0, 50).map((it, rank) => {
        const idx = byTs.get(it.timestamp_us) ?? 0;
        // Which scan and why, readable without hovering: items of one kind
        // and score are otherwise indistinguishable.
        const a = el("a", { href: `#/sequences/${seqId}/edit/${versionId}/${idx}?mode=review`, text: `scan ${idx + 1} · ${it.kind.replace("_", "-")} · ${it.score.toFixed(2)}` });
        const li = el("li", { "data-kind": it.kind, "data-scan": String(idx) }, a,
          el("div", { class: "queue-reason", text: it.reason || "" }));
        if (isProposal(it) && ed.canEdit) {
          // Accepting a proposal adds its box to this draft.
          const b = el("button", { class: "accept-proposal", "data-ts": String(it.timestamp_us), "data-rank": String(rank), text: "accept" });
          b.addEventListener("click", () => acceptProposal({ ...it, rank }, idx, b));
          a.after(" ", b);
        }
        return li;
      })));
    } catch (e) { /* no queue */ }
  }
  // A queue item that proposes a box no label has (radar-only vehicles,
  // confident predictions with no box).
  function isProposal(it) { return !!it.box && !it.box_id; }
  async function acceptProposal(it, idx, button) {
    if (ed.accepted.has(it.rank)) return;
    if (button) button.disabled = true;
    ed.accepted.add(it.rank);
    const body = await patchScan(idx, [{ op: "add", box: { ...it.box, source: "proposal" } }]);
    if (body) {
      for (const b of root.querySelectorAll(`button.accept-proposal[data-rank="${it.rank}"]`)) { b.textContent = "accepted"; b.disabled = true; }
      go(idx);
      drawQueue();
    } else {
      ed.accepted.delete(it.rank);
      if (button) button.disabled = false;
    }
  }
  function drawQueue() {
    const { scale } = ed.view;
    const ts = scans[ed.idx] && scans[ed.idx].timestamp_us;
    const items = (ed.queueItems.get(ts) || []).filter((it) => !ed.accepted.has(it.rank));
    queueG.replaceChildren(...items.map((it) => {
      const g = svg("g", { class: "queue-item", "data-kind": it.kind, "data-rank": String(it.rank) });
      const title = svg("title");
      title.textContent = `${it.kind.replace("_", "-")} · ${it.score.toFixed(2)}: ${it.reason || ""}` + (isProposal(it) && ed.canEdit ? " (click to accept)" : "");
      const [u, v] = toImg(it.x, it.y);
      if (isProposal(it)) {
        const poly = svg("polygon", { class: "queue-proposal", points: polyPoints(it.box) });
        g.append(poly);
        if (ed.canEdit) {
          poly.addEventListener("mousedown", (ev) => { ev.stopPropagation(); ev.preventDefault(); });
          poly.addEventListener("click", (ev) => { ev.stopPropagation(); acceptProposal(it, ed.idx, null); });
        }
      } else {
        g.append(svg("circle", { class: "queue-marker", cx: u, cy: v, r: 14 / scale }));
      }
      const label = svg("text", { x: u + 8 / scale, y: v + 16 / scale, class: "queue-label", "font-size": 10 / scale });
      label.textContent = `${it.kind.replace("_", "-")} ${it.score.toFixed(2)}`;
      g.append(title, label);
      return g;
    }));
  }
  if (editable) {
    loadReviewSummary();
    loadVersionScans().then(() => showScanState());
    loadQueue();
  }

  function showScanState() {
    const ts = scans[ed.idx] && scans[ed.idx].timestamp_us;
    const s = ed.reviewStates.get(ts) || "unreviewed";
    scanState.textContent = s.replace("_", " ");
    scanState.setAttribute("data-state", s);
  }

  // ---------- rendering ----------
  const g2 = canvas.getContext("2d");
  const toned = document.createElement("canvas");
  toned.width = WIDTH_PX; toned.height = WIDTH_PX;
  let tonedFor = null;
  function applyTone(img) {
    const key = [img, ed.tone.gain, ed.tone.gamma, ed.tone.map].join();
    if (tonedFor && tonedFor.img === img && tonedFor.key === key) return;
    const lut = G.toneLut(ed.tone.gain, ed.tone.gamma, ed.tone.map);
    const tc = toned.getContext("2d");
    const out = tc.createImageData(img.width, img.height);
    for (let i = 0; i < img.grey.length; i++) {
      const v = img.grey[i];
      out.data[4 * i] = lut[3 * v]; out.data[4 * i + 1] = lut[3 * v + 1]; out.data[4 * i + 2] = lut[3 * v + 2]; out.data[4 * i + 3] = 255;
    }
    tc.putImageData(out, 0, 0);
    tonedFor = { img, key };
  }

  // First image: the gain that maps the 99.5th percentile of the non-zero
  // pixels to white (a linear RAS6 scan is dark; a simulated one is not).
  function autoTone(img) {
    const hist = new Uint32Array(256);
    let n = 0;
    for (const v of img.grey) if (v > 0) { hist[v]++; n++; }
    let k = 255, acc = 0;
    while (k > 1 && acc + hist[k] < 0.005 * n) acc += hist[k--];
    ed.tone.gain = Math.min(20, Math.max(1, Math.round((2 * 255) / k) / 2));
    gain.value = String(ed.tone.gain);
    ed.toneSet = true;
  }

  function drawCanvas() {
    const e = cur();
    g2.setTransform(1, 0, 0, 1, 0, 0);
    g2.fillStyle = "#000";
    g2.fillRect(0, 0, STAGE_PX, STAGE_PX);
    if (!e || !e.shown) return;
    const { scale, tx, ty } = ed.view;
    g2.setTransform(scale, 0, 0, scale, tx, ty);
    g2.imageSmoothingEnabled = scale < 3;
    if (e.shown.img && !e.shown.img.error) {
      applyTone(e.shown.img);
      g2.drawImage(toned, 0, 0);
    }
    canvas.setAttribute("data-lidar-points", ed.overlays.lidar && e.shown.lidar && e.shown.lidar.xy ? String(e.shown.lidar.xy.length / 2) : "0");
    if (ed.overlays.lidar && e.shown.lidar && e.shown.lidar.xy) {
      const xy = e.shown.lidar.xy;
      g2.fillStyle = "rgba(255, 64, 160, 0.9)";
      const s = 1.6 / scale;
      for (let k = 0; k + 1 < xy.length; k += 2) {
        const [u, v] = G.metricToImage(xy[k], xy[k + 1], RES_M, WIDTH_PX);
        g2.fillRect(u - s / 2, v - s / 2, s, s);
      }
    }
  }

  function applyView() {
    const { scale, tx, ty } = ed.view;
    viewG.setAttribute("transform", `matrix(${scale} 0 0 ${scale} ${tx} ${ty})`);
    drawCanvas();
    drawRings();
    drawScaleBar();
    drawBoxes();
  }

  function drawRings() {
    const { scale } = ed.view;
    const visible_m = (STAGE_PX / scale) * RES_M;
    const step = G.niceLength(visible_m / 6);
    const [cu, cv] = G.metricToImage(0, 0, RES_M, WIDTH_PX);
    const maxR = WIDTH_PX * RES_M * 0.75;
    const parts = [];
    for (let r = step; r <= maxR; r += step) {
      parts.push(svg("circle", { cx: cu, cy: cv, r: r / RES_M, class: "ring" }));
      const t = svg("text", { x: cu + 3 / scale, y: cv - r / RES_M - 3 / scale, class: "ring-label", "font-size": 11 / scale });
      t.textContent = `${r} m`;
      parts.push(t);
    }
    ringsG.replaceChildren(...parts);
  }

  function drawScaleBar() {
    const m_per_px = RES_M / ed.view.scale;
    const L = G.niceLength(120 * m_per_px);
    const px = L / m_per_px;
    const x0 = 16, y0 = STAGE_PX - 18;
    const t = svg("text", { x: x0, y: y0 - 6, class: "scale-label" });
    t.textContent = L >= 1 ? `${L} m` : `${(L * 100).toFixed(0)} cm`;
    scaleBar.replaceChildren(svg("rect", { x: x0 - 6, y: y0 - 22, width: px + 12, height: 30, class: "scale-bg" }),
      svg("line", { x1: x0, y1: y0, x2: x0 + px, y2: y0, class: "scale-line" }), t);
    scaleBar.setAttribute("data-length-m", String(L));
    scaleBar.setAttribute("data-length-px", px.toFixed(2));
  }

  const toImg = (x, y) => G.metricToImage(x, y, RES_M, WIDTH_PX);
  function polyPoints(b) { return G.boxCorners(b).map(([x, y]) => toImg(x, y).map((v) => v.toFixed(2)).join(",")).join(" "); }

  function drawBoxes() {
    const { scale } = ed.view;
    const parts = [];
    for (const b of boxes()) {
      const g = svg("g", { class: "box-g" + (b.box_id === ed.selected ? " selected" : "") });
      const src = b.source || "auto";
      const poly = svg("polygon", { class: `box source-${src}` + (b.keyframe ? " keyframe" : ""), points: polyPoints(b), "data-box-id": b.box_id, "data-source": src });
      if (b.track_id) poly.setAttribute("data-track-id", b.track_id);
      if (b.doppler) poly.setAttribute("data-v-long", b.doppler.v_long == null ? "" : String(b.doppler.v_long));
      const title = svg("title");
      const dop = b.doppler ? (b.doppler.v_long != null ? ` Doppler v_long ${b.doppler.v_long.toFixed(1)} m/s (${b.doppler.pairs_used}/${b.doppler.pairs_total} pairs)` : " Doppler rejected") : "";
      title.textContent = `${b.class}${b.track_id ? " " + b.track_id : ""}${b.score != null ? " score " + b.score.toFixed(2) : ""}${dop}`;
      poly.append(title);
      const [hx, hy] = toImg(b.x, b.y);
      const [fx, fy] = toImg(...G.boxFront(b));
      const line = svg("line", { class: "heading", x1: hx, y1: hy, x2: fx, y2: fy });
      const vl = b.doppler && b.doppler.v_long != null ? `${b.doppler.v_long.toFixed(1)} m/s` : "";
      const label = svg("text", { x: hx + 6 / scale, y: hy - 6 / scale, class: "box-label", "font-size": 11 / scale });
      // Track ids are often UUIDs: the first 8 characters label the box (the side panel has all).
      label.textContent = [b.keyframe ? "◆" : "", b.track_id ? b.track_id.slice(0, 8) : "–", vl, src].filter(Boolean).join(" ");
      g.append(poly, line, label);
      if (b.box_id === ed.selected && ed.canEdit) {
        const r = 5 / scale;
        G.boxCorners(b).forEach(([x, y], k) => {
          const [u, v] = toImg(x, y);
          g.append(svg("circle", { class: "handle corner", cx: u, cy: v, r, "data-handle": "corner", "data-corner": String(k) }));
        });
        const [ru, rv] = toImg(b.x + (b.l / 2 + 1.5) * Math.cos(b.yaw), b.y + (b.l / 2 + 1.5) * Math.sin(b.yaw));
        g.append(svg("line", { class: "rot-stem", x1: fx, y1: fy, x2: ru, y2: rv }), svg("circle", { class: "handle rotate", cx: ru, cy: rv, r, "data-handle": "rotate" }));
      }
      parts.push(g);
    }
    boxesG.replaceChildren(...parts);
    drawQueue();
    drawDraft();
    drawTrajectory();
    drawComments();
    showBoxInfo();
  }

  function drawDraft() {
    const d = ed.draw;
    if (!d || !d.p0 || !d.p1) { draftG.replaceChildren(); return; }
    const b = G.boxFromDrag(d.p0, d.p1, d.p2);
    draftG.replaceChildren(svg("polygon", { class: "draft-box", points: polyPoints({ ...b, w: Math.max(b.w, 0.05) }) }));
  }

  async function drawTrajectory() {
    const b = selectedBox();
    if (!editable || !b || !b.track_id) { trajG.replaceChildren(); return; }
    let t = ed.tracks.get(b.track_id);
    if (!t) {
      t = getJson(`/label-versions/${versionId}/tracks/${encodeURIComponent(b.track_id)}`).catch(() => null);
      ed.tracks.set(b.track_id, t);
    }
    const track = await t;
    if (!track || selectedBox() !== b) return;
    // Each box is in its own scan's radar frame: carried into this scan's
    // frame by the radar's displacement, integrated from the scans' ego
    // velocities when known (translation only).
    const tsNow = scans[ed.idx].timestamp_us;
    const idxOf = new Map(scans.map((s, i) => [s.timestamp_us, i]));
    const pts = [];
    for (const tb of track.boxes) {
      const j = idxOf.get(tb.timestamp_us);
      if (j == null || Math.abs(j - ed.idx) > 10) continue;
      let dx = 0, dy = 0;
      const [a, z] = j < ed.idx ? [j, ed.idx] : [ed.idx, j];
      for (let k = a; k < z; k++) {
        const e = ego.get(scans[k].timestamp_us);
        const dt = (scans[k + 1].timestamp_us - scans[k].timestamp_us) * 1e-6;
        if (e && e.vx != null) { dx += e.vx * dt; dy += e.vy * dt; }
      }
      const sgn = j < ed.idx ? -1 : 1;
      pts.push([tb.x + sgn * dx, tb.y + sgn * dy, tb.timestamp_us === tsNow, tb.keyframe]);
    }
    trajG.replaceChildren(svg("polyline", { class: "traj", points: pts.map(([x, y]) => toImg(x, y).join(",")).join(" ") }),
      ...pts.map(([x, y, now, kf]) => { const [u, v] = toImg(x, y); return svg("circle", { class: "traj-pt" + (kf ? " kf" : ""), cx: u, cy: v, r: (now ? 3 : 2) / ed.view.scale }); }));
    trajG.setAttribute("data-points", String(pts.length));
  }

  function drawComments() {
    const e = cur();
    const items = (e && e.comments) || [];
    commentsG.replaceChildren(...items.map((c) => {
      const [u, v] = toImg(c.x, c.y);
      const m = svg("circle", { class: "comment-pin", cx: u, cy: v, r: 4 / ed.view.scale });
      const t = svg("title"); t.textContent = `${c.user}: ${c.text}`; m.append(t);
      return m;
    }));
    if (ed.commentAt) {
      const [u, v] = toImg(ed.commentAt[0], ed.commentAt[1]);
      commentsG.append(svg("circle", { class: "comment-pin pending", cx: u, cy: v, r: 5 / ed.view.scale }));
    }
    commentList.replaceChildren(...items.map((c) => el("li", { text: `${c.user}: ${c.text} (${c.x.toFixed(1)}, ${c.y.toFixed(1)} m)` })));
  }

  function showBoxInfo() {
    const b = selectedBox();
    boxPanel.classList.toggle("empty", !b);
    if (!b) { boxInfo.replaceChildren(el("dd", { class: "muted", text: ed.canEdit ? "none (click a box, or D to draw one)" : "none (click a box)" })); return; }
    if (classSel.value !== b.class) classSel.value = b.class;
    const v = G.boxVelocity(b);
    const rows = [
      ["box", b.box_id], ["track", b.track_id || "–"], ["source", b.source || "auto"], ["keyframe", b.keyframe ? "yes" : "no"],
      ["x, y", `${b.x.toFixed(2)}, ${b.y.toFixed(2)} m`], ["yaw", `${((b.yaw * 180) / Math.PI).toFixed(1)}°`],
      ["l × w", `${b.l.toFixed(2)} × ${b.w.toFixed(2)} m`],
      ["v_long", b.doppler && b.doppler.v_long != null ? `${b.doppler.v_long.toFixed(2)} m/s (${b.doppler.pairs_used}/${b.doppler.pairs_total} pairs)` : "–"],
      ["velocity", v ? `${v[0].toFixed(1)}, ${v[1].toFixed(1)} m/s` : "–"],
      ["t_us", b.t_us != null ? String(b.t_us) : "–"],
    ];
    if (ed.hint && ed.hint.box_id === b.box_id) rows.push(["Doppler hint", ed.hint.text]);
    boxInfo.replaceChildren(...rows.flatMap(([k, t]) => [el("dt", { text: k }), el("dd", { "data-field": k, text: t })]));
  }

  // ---------- showing a scan ----------
  ed.show = async (idx) => {
    idx = Math.max(0, Math.min(scans.length - 1, idx));
    if (ed.idx !== idx) { await flushPending(); ed.selected = null; ed.draw = null; ed.commentAt = null; commentForm.classList.add("hidden"); }
    ed.idx = idx;
    const e = entry(idx);
    for (const j of [idx - 1, idx + 1, idx + 2]) if (j >= 0 && j < scans.length) entry(j); // prefetch
    trimCache();
    root.setAttribute("data-mode", ed.mode);
    root.classList.toggle("review", ed.mode === "review");
    root.classList.toggle("viewer", ed.mode === "view");
    modeBtn.textContent = ed.mode === "review" ? "review mode (Tab: edit)" : "edit mode (Tab: review)";
    scanLabel.textContent = `scan ${idx + 1} of ${scans.length}`;
    scanLabel.setAttribute("data-idx", String(idx));
    prev.disabled = idx <= 0;
    next.disabled = idx >= scans.length - 1;
    root.setAttribute("data-timestamp-us", String(e.scan.timestamp_us));
    showScanInfo(idx, e.scan);
    showScanState();
    showError("");
    try {
      await stateOf(e);
      const n = e.state ? e.state.boxes.length : 0;
      boxCount.textContent = String(n);
      boxCount.setAttribute("data-count", String(n));
    } catch (err) {
      showError(err.message);
      boxCount.replaceChildren(el("span", { class: "error", text: err.message }));
      boxCount.removeAttribute("data-count");
    }
    const [img, lidar] = await Promise.all([ed.overlays.motion ? e.motion : e.image, ed.overlays.lidar ? e.lidar : null]);
    if (ed.idx !== idx) return;
    e.shown = { img, lidar };
    if (!ed.toneSet && img && !img.error) autoTone(img);
    if (img && img.error) showError(img.error);
    if (lidar && lidar.error) showError(`lidar: ${lidar.error}`);
    canvas.setAttribute("data-loaded", img && !img.error ? "1" : "0");
    canvas.setAttribute("data-image", ed.overlays.motion ? "motion" : "cartesian");
    canvas.setAttribute("data-width-px", img && !img.error ? String(img.width) : "0");
    canvas.setAttribute("data-undistort", ed.undistort);
    canvas.setAttribute("data-src", (img && img.path) || "");
    root.setAttribute("data-etag", e.state ? e.state.etag : "");
    applyView();
    if (ed.mode === "review" && !e.comments) {
      getJson(`/label-versions/${versionId}/comments?timestamp_us=${e.scan.timestamp_us}`).then((c) => { e.comments = c.items; if (cur() === e) drawComments(); }).catch(() => {});
    }
  };

  function showScanInfo(idx, scan) {
    scanIndex.textContent = `${idx + 1} of ${scans.length}`;
    scanTime.setAttribute("data-timestamp-us", String(scan.timestamp_us));
    scanTime.textContent = fmtTime(scan.timestamp_us);
    scanSpan.textContent = `${((scan.last_row_us - scan.first_row_us) / 1000).toFixed(1)} ms, ${scan.num_azimuths} × ${scan.num_bins} bins @ ${scan.resolution_m} m`;
    if (ed.mode !== "view") return;
    const v = ed.versionId;
    versionLinks.replaceChildren(...(v == null ? [] : [
      el("a", { id: "open-editor", href: `#/sequences/${seqId}/edit/${v}/${idx}`, text: "edit this version ▸" }), " · ",
      el("a", { id: "open-review", href: `#/sequences/${seqId}/edit/${v}/${idx}?mode=review`, text: "review ▸" })]));
  }

  // The viewer's address: the label version as asked for (null: none in
  // the address, the newest shown), the image's undistortion unless raw.
  function viewHash(idx, v, undistort) {
    const q = new URLSearchParams();
    if (v != null) q.set("version", v);
    if (undistort !== "none") q.set("undistort", undistort);
    const qs = q.toString();
    return `#/sequences/${seqId}/scans/${idx}` + (qs ? `?${qs}` : "");
  }

  // To scan idx; in the viewer, the buttons keep the version chosen, the
  // keys the version of the address.
  function go(idx, button) {
    if (idx < 0 || idx >= scans.length) return;
    if (ed.mode === "view") location.hash = viewHash(idx, button ? versionSel.value || null : ed.versionParam, ed.undistort);
    else location.hash = `#/sequences/${seqId}/edit/${versionId}/${idx}` + (ed.mode === "review" ? "?mode=review" : "");
  }
  prev.addEventListener("click", () => go(ed.idx - 1, true));
  next.addEventListener("click", () => go(ed.idx + 1, true));
  versionSel.addEventListener("change", () => { location.hash = viewHash(ed.idx, versionSel.value || null, ed.undistort); });
  undistortSel.addEventListener("change", () => { location.hash = viewHash(ed.idx, versionSel.value || null, undistortSel.value); });

  // The viewer at scan idx with version versionParam (as in the address)
  // and the image undistorted by `undistort`.
  ed.showView = async (idx, versionParam, undistort) => {
    ed.versionParam = versionParam;
    const v = versionParam != null ? Number(versionParam) : versions.length ? versions[versions.length - 1].id : null;
    if (v !== ed.versionId) {
      ed.versionId = v;
      ed.version = versions.find((x) => x.id === v) || null;
      ed.selected = null;
      forgetBoxes(-1);
      showEvaluations(v);
    }
    if (undistort !== ed.undistort) {
      ed.undistort = undistort;
      for (const e of ed.cache.values()) e.image = null;
    }
    versionSel.value = v == null ? "" : String(v);
    undistortSel.value = undistort;
    root.setAttribute("data-version", v == null ? "" : String(v));
    if (!scans.length || idx >= scans.length) {
      ctx.app.replaceChildren(el("p", { class: "muted", text: scans.length ? `No scan ${idx}.` : "This sequence has no radar scans." }));
      return;
    }
    await ed.show(idx);
  };

  // The evaluations of version v, linked to their pages.
  function showEvaluations(v) {
    evaluations.replaceChildren();
    if (v == null) return;
    getJson(`/label-versions/${v}/evaluations`).then((evs) => {
      if (!evs.items.length || ed.versionId !== v) return;
      evaluations.replaceChildren(el("h4", { text: "Evaluations" }), el("ul", { id: "evaluations" }, ...evs.items.map((x) =>
        el("li", {}, el("a", { href: `#/evaluations/${x.id}`, text: `#${x.id}: v${x.predictions_version} vs v${x.reference_version}` })))));
    }).catch(() => {});
  }
  modeBtn.addEventListener("click", () => { ed.mode = ed.mode === "review" ? "edit" : "review"; go(ed.idx); });
  gain.addEventListener("input", () => { ed.tone.gain = Number(gain.value); ed.toneSet = true; drawCanvas(); });
  gamma.addEventListener("input", () => { ed.tone.gamma = Number(gamma.value); drawCanvas(); });
  cmap.addEventListener("change", () => { ed.tone.map = cmap.value; drawCanvas(); });
  lidarBox.addEventListener("change", () => { ed.overlays.lidar = lidarBox.checked; ed.show(ed.idx); });
  motionBox.addEventListener("change", () => { ed.overlays.motion = motionBox.checked; ed.show(ed.idx); });
  toolbar.querySelector("#help-button").addEventListener("click", () => help.classList.toggle("hidden"));

  // ---------- saving ----------
  // Edits of one version run one after another (each needs the etag the
  // previous one answered).
  function enqueue(fn) {
    const p = ed.queue.then(fn, fn);
    ed.queue = p.catch(() => {});
    return p;
  }

  async function patchScan(i, ops) {
    if (!ed.canEdit) return null; // viewers never send a PATCH
    return enqueue(async () => {
      const e = entry(i);
      const st = await stateOf(e);
      setSave("saving", "saving…");
      const r = await apiFetch(`/label-versions/${versionId}/scans/${e.scan.timestamp_us}`, {
        method: "PATCH", headers: { "Content-Type": "application/json", "If-Match": st.etag }, body: JSON.stringify({ ops }),
      });
      const body = await r.json().catch(() => ({}));
      if (r.ok) {
        e.state = { timestamp_us: body.timestamp_us, boxes: body.boxes, etag: body.etag };
        ed.undo.push(body.edit_id);
        ed.redo = [];
        ed.tracks.clear();
        if (i === ed.idx) { root.setAttribute("data-etag", body.etag); drawBoxes(); }
        setSave("saved", "saved");
        return body;
      }
      if (r.status === 409 && body.error && body.error.code === "edit_conflict" && body.current) {
        setSave("conflict", "conflict");
        showConflict(i, ops, body.current);
        return null;
      }
      setSave("error", "not saved");
      showError(body.error ? body.error.message : `HTTP ${r.status}`);
      // Back to the server's state.
      e.state = null; e.statePromise = null;
      await stateOf(entry(i)).catch(() => {});
      if (i === ed.idx) drawBoxes();
      return null;
    });
  }

  // Key edits of one box are merged into one update (sent 300 ms after the
  // last key, or before anything else is sent).
  function queueSet(box_id, set) {
    if (ed.pendingSet && ed.pendingSet.box_id !== box_id) flushPending();
    if (!ed.pendingSet) ed.pendingSet = { box_id, set: {}, idx: ed.idx };
    Object.assign(ed.pendingSet.set, set);
    clearTimeout(ed.pendingTimer);
    setSave("pending", "editing…");
    ed.pendingTimer = setTimeout(flushPending, 300);
  }
  function flushPending() {
    clearTimeout(ed.pendingTimer);
    const p = ed.pendingSet;
    ed.pendingSet = null;
    if (!p) return ed.queue;
    return patchScan(p.idx, [{ op: "update", box_id: p.box_id, set: p.set }]);
  }
  const geomSet = (b) => ({ x: b.x, y: b.y, yaw: b.yaw, l: b.l, w: b.w });

  function showConflict(i, ops, current) {
    const ids = new Set(ops.map((o) => o.box_id || (o.box && o.box.box_id)));
    const theirs = current.boxes.filter((b) => ids.has(b.box_id));
    const fmt = (v) => JSON.stringify(v, null, 1);
    const keepTheirs = el("button", { id: "keep-theirs", text: "keep theirs" });
    const keepMine = el("button", { id: "keep-mine", text: "keep mine (re-send)" });
    conflict.replaceChildren(el("h3", { text: "Someone else edited this scan" }),
      el("p", { class: "muted", text: "Nothing was overwritten. Choose which edit stays." }),
      el("div", { class: "conflict-cols" },
        el("div", {}, el("h4", { text: "theirs (on the server now)" }), el("pre", { id: "conflict-theirs", text: theirs.length ? fmt(theirs) : "(the box is not on the server)" })),
        el("div", {}, el("h4", { text: "yours (not saved)" }), el("pre", { id: "conflict-yours", text: fmt(ops) }))),
      el("p", {}, keepTheirs, " ", keepMine));
    conflict.classList.remove("hidden");
    const e = entry(i);
    keepTheirs.addEventListener("click", () => {
      e.state = current;
      conflict.classList.add("hidden");
      setSave("idle", "kept theirs");
      if (i === ed.idx) drawBoxes();
    });
    keepMine.addEventListener("click", () => {
      e.state = current;
      conflict.classList.add("hidden");
      patchScan(i, ops);
    });
  }

  // ---------- undo / redo ----------
  async function undoEdit(stackFrom, stackTo) {
    if (!ed.canEdit) return;
    await flushPending();
    await enqueue(async () => {
      const id = stackFrom.pop();
      if (id == null) { setSave("idle", "nothing to undo"); return; }
      setSave("saving", "undoing…");
      const r = await apiFetch(`/label-versions/${versionId}/edits/${encodeURIComponent(id)}/undo`, { method: "POST", headers: { "Content-Type": "application/json" }, body: "{}" });
      const body = await r.json().catch(() => ({}));
      if (!r.ok) { stackFrom.push(id); setSave("error", "not undone"); showError(body.error ? body.error.message : `HTTP ${r.status}`); return; }
      stackTo.push(body.edit_id);
      forgetBoxes(-1);
      const i = scans.findIndex((s) => s.timestamp_us === body.timestamp_us);
      if (i >= 0) { const e = entry(i); e.state = { timestamp_us: body.timestamp_us, boxes: body.boxes, etag: body.etag }; e.statePromise = null; }
      if (i >= 0 && i !== ed.idx) go(i); else drawBoxes();
      setSave("saved", "saved");
    });
  }

  // ---------- box operations ----------
  function modifySelected(fn) {
    const b = selectedBox();
    if (!b || !ed.canEdit) return;
    fn(b);
    b.yaw = G.wrapAngle(b.yaw);
    b.l = Math.max(0.1, b.l); b.w = Math.max(0.1, b.w);
    drawBoxes();
    queueSet(b.box_id, geomSet(b));
  }

  async function addBox(b) {
    const box = { box_id: newId(), track_id: newTrackId(), class: classSel.value || "Car", x: b.x, y: b.y, yaw: b.yaw, l: b.l, w: b.w };
    await flushPending();
    const r = await patchScan(ed.idx, [{ op: "add", box }]);
    if (r) { ed.selected = box.box_id; drawBoxes(); dopplerHint(box); }
  }

  async function dopplerHint(box) {
    try {
      const r = await apiFetch(`/label-versions/${versionId}/scans/${scans[ed.idx].timestamp_us}/doppler-hint`, {
        method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ x: box.x, y: box.y, yaw: box.yaw, l: box.l, w: box.w }) });
      if (!r.ok) return;
      const h = await r.json();
      ed.hint = { box_id: box.box_id, text: h.v_long == null ? `no estimate (${h.pairs_used}/${h.pairs_total} pairs)` : `v_long ${h.v_long.toFixed(2)} m/s (${h.pairs_used}/${h.pairs_total} pairs)` };
      showBoxInfo();
    } catch (e) { /* hint is optional */ }
  }

  async function copyToNext() {
    const b = selectedBox();
    if (!b || !ed.canEdit || ed.idx >= scans.length - 1) return;
    await flushPending();
    let track = b.track_id;
    if (!track) {
      track = newTrackId();
      await patchScan(ed.idx, [{ op: "update", box_id: b.box_id, set: { track_id: track } }]);
    }
    const dt = (scans[ed.idx + 1].timestamp_us - scans[ed.idx].timestamp_us) * 1e-6;
    const p = G.predictBox(b, dt, ego.get(scans[ed.idx].timestamp_us));
    const box = { box_id: newId(), track_id: track, class: b.class, x: p.x, y: p.y, yaw: b.yaw, l: b.l, w: b.w };
    if (b.vx != null && b.vy != null) { box.vx = b.vx; box.vy = b.vy; }
    const r = await patchScan(ed.idx + 1, [{ op: "add", box }]);
    if (r) { go(ed.idx + 1); ed.selectAfterGo = box.box_id; }
  }

  async function trackPost(path, body, what) {
    if (!ed.canEdit) return null;
    await flushPending();
    return enqueue(async () => {
      setSave("saving", `${what}…`);
      const r = await apiFetch(`/label-versions/${versionId}/tracks/${path}`, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
      const out = await r.json().catch(() => ({}));
      if (!r.ok) { setSave("error", `${what} failed`); showError(out.error ? out.error.message : `HTTP ${r.status}`); return null; }
      forgetBoxes(-1);
      await ed.show(ed.idx);
      setSave("saved", `${what} done`);
      return out;
    });
  }

  // ---------- review ----------
  async function putReview(kind, key, state) {
    if (!ed.canReview) return;
    const r = await apiFetch(`/label-versions/${versionId}/${kind}/${encodeURIComponent(key)}`, {
      method: "PUT", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ state }) });
    const body = await r.json().catch(() => ({}));
    if (!r.ok) { showError(body.error ? body.error.message : `HTTP ${r.status}`); return; }
    if (kind === "reviews") ed.reviewStates.set(key, state);
    showScanState();
    await loadReviewSummary();
    setSave("saved", kind === "reviews" ? `scan: ${state.replace("_", " ")}` : `track ${key}: ${state.replace("_", " ")}`);
  }
  const reviewScan = (state) => putReview("reviews", scans[ed.idx].timestamp_us, state);
  function reviewTrack(state) { const b = selectedBox(); if (b && b.track_id) putReview("track-reviews", b.track_id, state); }
  function nextUnreviewed() {
    for (let k = 1; k <= scans.length; k++) {
      const i = (ed.idx + k) % scans.length;
      if ((ed.reviewStates.get(scans[i].timestamp_us) || "unreviewed") === "unreviewed") { go(i); return; }
    }
    setSave("idle", "every scan is reviewed");
  }
  for (const b of reviewButtons.querySelectorAll("button[data-review]")) b.addEventListener("click", () => reviewScan(b.getAttribute("data-review")));
  reviewPanel.querySelector("#next-unreviewed").addEventListener("click", nextUnreviewed);
  commentForm.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const text = commentForm.querySelector("#comment-text").value.trim();
    if (!text || !ed.commentAt) return;
    const e = cur();
    const [x, y] = ed.commentAt;
    const body = { timestamp_us: e.scan.timestamp_us, x, y, text };
    const hit = boxes().find((b) => G.insideBox(b, x, y));
    if (hit) body.box_id = hit.box_id;
    const r = await apiFetch(`/label-versions/${versionId}/comments`, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
    const out = await r.json().catch(() => ({}));
    if (!r.ok) { showError(out.error ? out.error.message : `HTTP ${r.status}`); return; }
    e.comments = [...(e.comments || []), out];
    ed.commentAt = null;
    commentForm.classList.add("hidden");
    commentForm.querySelector("#comment-text").value = "";
    drawComments();
    document.activeElement.blur();
  });
  classSel.addEventListener("change", () => {
    const b = selectedBox();
    if (!b || !ed.canEdit) return;
    b.class = classSel.value;
    queueSet(b.box_id, { class: b.class });
  });

  // ---------- mouse ----------
  function eventImage(ev) {
    const rect = overlay.getBoundingClientRect();
    const sx = ev.clientX - rect.left, sy = ev.clientY - rect.top;
    const u = (sx - ed.view.tx) / ed.view.scale, v = (sy - ed.view.ty) / ed.view.scale;
    return { sx, sy, m: G.imageToMetric(u, v, RES_M, WIDTH_PX) };
  }
  let drag = null;
  overlay.addEventListener("mousedown", (ev) => {
    if (ev.button !== 0) return;
    ev.preventDefault();
    const p = eventImage(ev);
    if (ed.draw) {
      if (!ed.draw.p0) { ed.draw.p0 = p.m; ed.draw.p1 = p.m; ed.draw.phase = "length"; drag = { kind: "draw" }; }
      else if (ed.draw.phase === "width") {
        const b = G.boxFromDrag(ed.draw.p0, ed.draw.p1, p.m);
        ed.draw = null;
        drawDraft();
        root.removeAttribute("data-drawing");
        if (b.l >= 0.2 && b.w >= 0.1) addBox(b);
      }
      return;
    }
    const t = ev.target;
    const sel = selectedBox();
    if (t.getAttribute && t.getAttribute("data-handle") && sel && ed.canEdit) {
      drag = { kind: t.getAttribute("data-handle"), start: p, orig: { ...sel }, moved: false, corner: Number(t.getAttribute("data-corner") || 0) };
      return;
    }
    const id = t.getAttribute && t.getAttribute("data-box-id");
    if (id) {
      ed.selected = id;
      const b = selectedBox();
      drag = { kind: "move", start: p, orig: { ...b }, moved: false };
      drawBoxes();
      return;
    }
    drag = { kind: "pan", start: p, view: { ...ed.view }, moved: false };
  });
  window.addEventListener("mousemove", (ev) => {
    if (!drag || !document.getElementById("editor")) return;
    const p = eventImage(ev);
    if (drag.kind === "draw") { ed.draw.p1 = p.m; drawDraft(); return; }
    if (drag.start && Math.hypot(p.sx - drag.start.sx, p.sy - drag.start.sy) > 2) drag.moved = true;
    if (drag.kind === "pan") {
      ed.view.tx = drag.view.tx + (p.sx - drag.start.sx);
      ed.view.ty = drag.view.ty + (p.sy - drag.start.sy);
      applyView();
      return;
    }
    const b = selectedBox();
    if (!b || !ed.canEdit || !drag.moved) return;
    const o = drag.orig;
    if (drag.kind === "move") {
      b.x = o.x + (p.m[0] - drag.start.m[0]);
      b.y = o.y + (p.m[1] - drag.start.m[1]);
    } else if (drag.kind === "rotate") {
      b.yaw = Math.atan2(p.m[1] - o.y, p.m[0] - o.x);
    } else if (drag.kind === "corner") {
      // The opposite corner stays; the dragged one follows the mouse in the box's axes.
      const c = Math.cos(o.yaw), s = Math.sin(o.yaw);
      const dx = p.m[0] - o.x, dy = p.m[1] - o.y;
      const a = dx * c + dy * s, d = -dx * s + dy * c;
      const sa = [1, 1, -1, -1][drag.corner], sd = [1, -1, -1, 1][drag.corner];
      const fa = -sa * o.l / 2, fd = -sd * o.w / 2; // fixed corner, box axes
      const l = Math.max(0.1, Math.abs(a - fa)), w = Math.max(0.1, Math.abs(d - fd));
      const ma = (a + fa) / 2, md = (d + fd) / 2;
      b.l = l; b.w = w;
      b.x = o.x + ma * c - md * s;
      b.y = o.y + ma * s + md * c;
    }
    drawBoxes();
  });
  window.addEventListener("mouseup", (ev) => {
    if (!drag) return;
    const d = drag;
    drag = null;
    if (d.kind === "draw") {
      const p = eventImage(ev);
      ed.draw.p1 = p.m;
      if (Math.hypot(ed.draw.p1[0] - ed.draw.p0[0], ed.draw.p1[1] - ed.draw.p0[1]) < 0.2) { ed.draw = { p0: null }; drawDraft(); return; }
      ed.draw.phase = "width";
      return;
    }
    if (d.kind === "pan") {
      if (!d.moved) {
        if (ed.mode === "review" && (ed.canReview || ed.canDraft)) {
          ed.commentAt = d.start.m;
          commentForm.classList.remove("hidden");
          commentForm.querySelector("#comment-text").focus();
          drawComments();
        } else if (ed.selected) { ed.selected = null; drawBoxes(); }
      }
      return;
    }
    const b = selectedBox();
    if (b && d.moved && ed.canEdit) queueSet(b.box_id, geomSet(b));
  });
  overlay.addEventListener("mousemove", (ev) => {
    if (ed.draw && ed.draw.phase === "width") { ed.draw.p2 = eventImage(ev).m; drawDraft(); }
  });
  overlay.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const p = eventImage(ev);
    const f = Math.exp(-ev.deltaY * 0.0015);
    const scale = Math.min(40, Math.max(0.5, ed.view.scale * f));
    const k = scale / ed.view.scale;
    ed.view.tx = p.sx - (p.sx - ed.view.tx) * k;
    ed.view.ty = p.sy - (p.sy - ed.view.ty) * k;
    ed.view.scale = scale;
    applyView();
  }, { passive: false });

  // ---------- keys ----------
  ed.onKey = (ev) => {
    const tag = ev.target && ev.target.tagName;
    if (tag === "INPUT" || tag === "SELECT" || tag === "TEXTAREA") {
      if (ev.key === "Escape") ev.target.blur();
      return;
    }
    const k = ev.key, shift = ev.shiftKey, step = shift ? 10 : 1;
    const ctrl = ev.ctrlKey || ev.metaKey;
    const b = selectedBox();
    const done = () => ev.preventDefault();
    if (k === "?") { help.classList.toggle("hidden"); return done(); }
    if (k === "Escape") {
      help.classList.add("hidden");
      if (ed.draw) { ed.draw = null; root.removeAttribute("data-drawing"); drawDraft(); }
      else if (ed.commentAt) { ed.commentAt = null; commentForm.classList.add("hidden"); drawComments(); }
      else { ed.selected = null; drawBoxes(); }
      return done();
    }
    if (ctrl && (k === "z" || k === "Z")) { shift ? undoEdit(ed.redo, ed.undo) : undoEdit(ed.undo, ed.redo); return done(); }
    if (ctrl) return;
    if (k === "Tab" && editable) { ed.mode = ed.mode === "review" ? "edit" : "review"; go(ed.idx); return done(); }
    if (k === "PageUp") { go(ed.idx - 1); return done(); }
    if (k === "PageDown") { go(ed.idx + 1); return done(); }
    const moves = { ArrowUp: [0.1, 0], ArrowDown: [-0.1, 0], ArrowRight: [0, 0.1], ArrowLeft: [0, -0.1] };
    if (moves[k]) {
      if (b && ed.canEdit) { const [dx, dy] = moves[k]; modifySelected((x) => { x.x += dx * step; x.y += dy * step; }); }
      else if (k === "ArrowRight") go(ed.idx + 1);
      else if (k === "ArrowLeft") go(ed.idx - 1);
      return done();
    }
    const lower = k.toLowerCase();
    if (lower === "l") { lidarBox.checked = !lidarBox.checked; lidarBox.dispatchEvent(new Event("change")); return done(); }
    if (lower === "v") { motionBox.checked = !motionBox.checked; motionBox.dispatchEvent(new Event("change")); return done(); }
    if (ed.mode === "review") {
      const states = { a: "accepted", r: "rejected", f: "needs_fix" };
      if (states[lower]) { shift ? reviewTrack(states[lower]) : reviewScan(states[lower]); return done(); }
      if (lower === "n") { nextUnreviewed(); return done(); }
    }
    if (!ed.canEdit) return;
    const deg = Math.PI / 180;
    switch (lower) {
      case "d": ed.draw = { p0: null }; ed.selected = null; root.setAttribute("data-drawing", "1"); drawBoxes(); return done();
      case "q": modifySelected((x) => { x.yaw += deg * step; }); return done();
      case "e": modifySelected((x) => { x.yaw -= deg * step; }); return done();
      case "[": case "{": modifySelected((x) => { x.l -= 0.1 * step; }); return done();
      case "]": case "}": modifySelected((x) => { x.l += 0.1 * step; }); return done();
      case "-": case "_": modifySelected((x) => { x.w -= 0.1 * step; }); return done();
      case "=": case "+": modifySelected((x) => { x.w += 0.1 * step; }); return done();
      case "delete": case "backspace":
        if (b) { flushPending(); patchScan(ed.idx, [{ op: "delete", box_id: b.box_id }]); ed.selected = null; }
        return done();
      case "t": if (b) { b.track_id = newTrackId(); queueSet(b.box_id, { track_id: b.track_id }); drawBoxes(); } return done();
      case "g": if (b) {
        const t = window.prompt("assign to track id", b.track_id || "");
        if (t != null) { b.track_id = t.trim() || newTrackId(); queueSet(b.box_id, { track_id: b.track_id }); drawBoxes(); }
      } return done();
      case "k": if (b) { b.keyframe = !b.keyframe; queueSet(b.box_id, { keyframe: b.keyframe }); drawBoxes(); } return done();
      case "i": if (b && b.track_id) trackPost(`${encodeURIComponent(b.track_id)}/interpolate`, {}, "interpolate"); return done();
      case "c": copyToNext(); return done();
      case "s": if (b && b.track_id) trackPost(`${encodeURIComponent(b.track_id)}/split`, { from_timestamp_us: scans[ed.idx].timestamp_us }, "split"); return done();
      case "m": if (b && b.track_id) {
        const into = window.prompt(`merge track ${b.track_id} into track id`, "");
        if (into) trackPost(`${encodeURIComponent(b.track_id)}/merge`, { into: into.trim() }, "merge");
      } return done();
      default:
    }
  };
  document.addEventListener("keydown", (ev) => { if (E === ed && document.getElementById("editor") === root) ed.onKey(ev); });

  // After stepping with C, select the copied box once the scan is shown.
  const show0 = ed.show;
  ed.show = async (idx) => {
    await show0(idx);
    if (ed.selectAfterGo) { ed.selected = ed.selectAfterGo; ed.selectAfterGo = null; drawBoxes(); }
  };
  ed.view.tx = (STAGE_PX - WIDTH_PX * ed.view.scale) / 2;
  ed.view.ty = (STAGE_PX - WIDTH_PX * ed.view.scale) / 2;
  return ed;
}
