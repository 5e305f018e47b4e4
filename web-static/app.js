// radlab review UI: plain JS, no build step. Routes:
//   #/                         sequence list
//   #/sequences/{id}/scans/{i} radar scan i of a sequence, with the boxes of
//                              a chosen label version (?version=V)
//   #/sequences/{id}/edit/{v}/{i}  the editor (and ?mode=review the review
//                              mode) of label version v at scan i (editor.js)
"use strict";

const API = "/api/v1";
const app = document.getElementById("app");
const crumbs = document.getElementById("crumbs");

// Sign-in: the API token lives in sessionStorage (this tab only, gone when
// it closes) and travels as "Authorization: Bearer ..." on every request,
// never in a URL the server sees. "#token=..." in the address (the demo's
// one-click link; browsers never send the fragment) signs in and is removed
// from the address bar and the history at once.
const TOKEN_KEY = "radlab-token";
const session = document.getElementById("session");

function token() { return sessionStorage.getItem(TOKEN_KEY); }

function takeTokenFromFragment() {
  const m = (location.hash || "").match(/^#token=([^&]+)(?:&then=(.*))?$/);
  if (!m) return;
  sessionStorage.setItem(TOKEN_KEY, decodeURIComponent(m[1]));
  const then = m[2] ? decodeURIComponent(m[2]) : "/";
  history.replaceState(null, "", location.pathname + location.search + "#" + then);
}

class Unauthenticated extends Error {}

async function apiFetch(path, init = {}) {
  const t = token();
  if (!t) throw new Unauthenticated("not signed in");
  const r = await fetch(API + path, { ...init, headers: { ...(init.headers || {}), Authorization: `Bearer ${t}` } });
  if (r.status === 401) {
    const body = await r.json().catch(() => ({}));
    sessionStorage.removeItem(TOKEN_KEY);
    throw new Unauthenticated((body.error && body.error.message) || "the token was refused");
  }
  return r;
}

async function getJson(path) {
  const r = await apiFetch(path);
  const body = await r.json().catch(() => ({}));
  if (!r.ok) throw new Error((body.error && body.error.message) || `${r.status} on ${path}`);
  return body;
}

// An API image: fetched with the token, shown through a blob URL.
async function loadImage(img, path, errorEl) {
  try {
    const r = await apiFetch(path);
    if (!r.ok) {
      const body = await r.json().catch(() => ({}));
      errorEl.textContent = body.error ? body.error.message : `HTTP ${r.status}`;
      return;
    }
    const url = URL.createObjectURL(await r.blob());
    // Free the blob once shown: stepping through a drive makes one per scan.
    img.addEventListener("load", () => URL.revokeObjectURL(url), { once: true });
    img.src = url;
  } catch (e) {
    errorEl.textContent = e.message;
  }
}

let me = null;

function showSession() {
  if (!me) { session.replaceChildren(); return; }
  const out = el("button", { id: "sign-out", text: "sign out" });
  out.addEventListener("click", () => {
    sessionStorage.removeItem(TOKEN_KEY);
    me = null;
    route();
  });
  session.replaceChildren(el("span", { id: "whoami", "data-user": me.name, "data-role": me.role,
    text: `signed in as ${me.name} (${me.role}${me.read_only ? ", read-only token" : ""})` }), " ", out);
}

function showSignIn(message) {
  me = null;
  showSession();
  crumbs.textContent = "sign in";
  const input = el("input", { id: "token-input", type: "password", autocomplete: "off", placeholder: "rl_…", size: "60" });
  const form = el("form", { id: "sign-in" },
    el("h2", { text: "Sign in" }),
    el("p", { class: "muted" }, "Paste an API token (an admin makes one with ",
      el("code", { text: "radlab token create --user NAME" }), " or ",
      el("code", { text: "radlab user add NAME --role ROLE" }), ")."),
    input, " ", el("button", { id: "sign-in-button", type: "submit", text: "sign in" }),
    el("p", { id: "sign-in-error", class: "error", text: message || "" }));
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    sessionStorage.setItem(TOKEN_KEY, input.value.trim());
    route();
  });
  app.replaceChildren(form);
  input.focus();
}

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "text") e.textContent = v; else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
}

function fmtTime(us) {
  if (us == null) return "–";
  const d = new Date(Math.floor(us / 1000));
  return d.toISOString().replace("T", " ").replace("Z", "") + ` UTC (${us} µs)`;
}

// Pixel geometry of the Cartesian image (pyboreas): x forward is up the
// image, y right; pixel (row i, column j) centre is at x = c - i*res,
// y = -c + j*res with c = (W/2 - 0.5)*res for even W, floor(W/2)*res for odd.
function metricToSvg(x, y, res, width) {
  const c = width % 2 === 0 ? (width / 2 - 0.5) * res : Math.floor(width / 2) * res;
  return [(y + c) / res + 0.5, (c - x) / res + 0.5];
}

async function showSequences() {
  crumbs.textContent = "sequences";
  const list = await getJson("/sequences?limit=1000");
  if (list.items.length === 0) {
    app.replaceChildren(el("p", { class: "muted", text: "No sequences yet. Ingest one with `radlab ingest PATH` or POST /api/v1/sequences." }));
    return;
  }
  const rows = list.items.map((s) => el("tr", { "data-sequence-id": s.id },
    el("td", {}, el("a", { href: `#/sequences/${s.id}/scans/0`, class: "seq-link", text: s.name })),
    el("td", { text: s.counts.radar_scans }), el("td", { text: s.counts.lidar_frames }),
    el("td", { text: s.counts.label_versions }),
    el("td", { text: s.duration_s == null ? "–" : s.duration_s.toFixed(1) + " s" })));
  app.replaceChildren(el("h2", { text: `Sequences (${list.total})` }),
    el("table", { id: "sequences" }, el("thead", {}, el("tr", {}, ...["name", "radar scans", "lidar frames", "label versions", "duration"].map((h) => el("th", { text: h })))),
      el("tbody", {}, ...rows)));
}

const state = { seq: null, versions: [], scanTotal: 0, undistort: "none" };
const UNDISTORT = [["none", "raw"], ["estimated", "undistorted: Doppler ego velocity"], ["groundtruth", "undistorted: GNSS-INS velocity"]];

async function showScan(seqId, idx, versionParam) {
  if (!state.seq || state.seq.id !== seqId) {
    state.seq = await getJson(`/sequences/${seqId}`);
    state.versions = (await getJson(`/sequences/${seqId}/label-versions`)).items;
  }
  const list = await getJson(`/sequences/${seqId}/radar-scans?offset=${idx}&limit=1`);
  state.scanTotal = list.total;
  crumbs.replaceChildren(el("a", { href: "#/", text: "sequences" }), " / ", state.seq.name);
  if (list.items.length === 0) {
    app.replaceChildren(el("p", { class: "muted", text: list.total === 0 ? "This sequence has no radar scans." : `No scan ${idx}.` }));
    return;
  }
  const scan = list.items[0];
  const version = versionParam != null ? Number(versionParam) : (state.versions.length ? state.versions[state.versions.length - 1].id : null);
  const res = 0.2384, width = 640;

  const imgPath = `/radar-scans/${scan.id}/cartesian.png?resolution_m=${res}&width_px=${width}&undistort=${state.undistort}`;
  const img = el("img", { id: "radar-image", alt: `radar scan ${idx}`, "data-undistort": state.undistort, "data-src": API + imgPath });
  const imageError = el("p", { id: "image-error", class: "error" });
  loadImage(img, imgPath, imageError);
  const undistort = el("select", { id: "undistort-select" }, ...UNDISTORT.map(([v, t]) => el("option", { value: v, text: t })));
  undistort.value = state.undistort;
  undistort.addEventListener("change", () => { state.undistort = undistort.value; go(seqId, idx, select.value || null); });
  const svg = document.createElementNS("http://www.w3.org/2000/svg", "svg");
  svg.setAttribute("id", "boxes");
  svg.setAttribute("viewBox", `0 0 ${width} ${width}`);
  const select = el("select", { id: "version-select" }, el("option", { value: "", text: "(no boxes)" }),
    ...state.versions.map((v) => el("option", { value: v.id, text: `#${v.id} ${v.kind} (${v.stats.num_boxes} boxes)` })));
  select.value = version == null ? "" : String(version);
  select.addEventListener("change", () => go(seqId, idx, select.value || null));
  const prev = el("button", { id: "prev", text: "◀ prev" });
  const next = el("button", { id: "next", text: "next ▶" });
  prev.disabled = idx <= 0;
  next.disabled = idx >= state.scanTotal - 1;
  prev.addEventListener("click", () => go(seqId, idx - 1, select.value || null));
  next.addEventListener("click", () => go(seqId, idx + 1, select.value || null));
  const boxCount = el("dd", { id: "box-count", text: "–" });
  const side = el("div", { class: "side" },
    el("dl", {},
      el("dt", { text: "scan" }), el("dd", { id: "scan-index", text: `${idx + 1} of ${state.scanTotal}` }),
      el("dt", { text: "scan time (row 199)" }), el("dd", { id: "scan-time", "data-timestamp-us": scan.timestamp_us, text: fmtTime(scan.timestamp_us) }),
      el("dt", { text: "azimuth rows span" }), el("dd", { text: `${((scan.last_row_us - scan.first_row_us) / 1000).toFixed(1)} ms, ${scan.num_azimuths} × ${scan.num_bins} bins @ ${scan.resolution_m} m` }),
      el("dt", { text: "image" }), el("dd", {}, undistort),
      el("dt", { text: "label version" }), el("dd", {}, select),
      el("dt", { text: "boxes drawn" }), boxCount),
    version == null ? "" : el("p", {}, el("a", { id: "open-editor", href: `#/sequences/${seqId}/edit/${version}/${idx}`, text: "edit this version ▸" }),
      " · ", el("a", { id: "open-review", href: `#/sequences/${seqId}/edit/${version}/${idx}?mode=review`, text: "review ▸" })),
    el("p", {}, prev, " ", next), imageError, el("p", { class: "muted" }, "Keys: ", el("kbd", { text: "←" }), " / ", el("kbd", { text: "→" }), " previous / next scan"));
  app.replaceChildren(el("div", { class: "scan-view" }, el("div", { class: "stage" }, img, svg), side));

  if (version != null) {
    getJson(`/label-versions/${version}/evaluations`).then((evs) => {
      if (!evs.items.length) return;
      side.append(el("h4", { text: "Evaluations" }), el("ul", { id: "evaluations" }, ...evs.items.map((e) =>
        el("li", {}, el("a", { href: `#/evaluations/${e.id}`, text: `#${e.id}: v${e.predictions_version} vs v${e.reference_version}` })))));
    }).catch(() => {});
    try {
      const b = await getJson(`/radar-scans/${scan.id}/boxes?version=${version}`);
      for (const box of b.boxes) drawBox(svg, box, res, width);
      boxCount.textContent = String(b.boxes.length);
      boxCount.setAttribute("data-count", String(b.boxes.length));
    } catch (e) {
      boxCount.replaceChildren(el("span", { class: "error", text: e.message }));
    }
  } else {
    boxCount.textContent = "0";
    boxCount.setAttribute("data-count", "0");
  }
}

function drawBox(svg, b, res, width) {
  const c = Math.cos(b.yaw), s = Math.sin(b.yaw);
  const hl = b.l / 2, hw = b.w / 2;
  // Radar frame: yaw from +x toward +y; width axis is (-sin, cos).
  const corners = [[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]].map(([a, d]) =>
    metricToSvg(b.x + a * c - d * s, b.y + a * s + d * c, res, width));
  const poly = document.createElementNS("http://www.w3.org/2000/svg", "polygon");
  poly.setAttribute("class", "box");
  poly.setAttribute("points", corners.map((p) => p.map((v) => v.toFixed(2)).join(",")).join(" "));
  if (b.track_id) poly.setAttribute("data-track-id", b.track_id);
  const title = document.createElementNS("http://www.w3.org/2000/svg", "title");
  const dop = b.doppler ? (b.doppler.v_long != null ? ` Doppler v_long ${b.doppler.v_long.toFixed(1)} m/s (${b.doppler.pairs_used}/${b.doppler.pairs_total} pairs)` : " Doppler rejected") : "";
  title.textContent = `${b.class}${b.track_id ? " " + b.track_id : ""}${b.score != null ? " score " + b.score.toFixed(2) : ""}${dop}`;
  if (b.doppler) poly.setAttribute("data-v-long", b.doppler.v_long == null ? "" : String(b.doppler.v_long));
  poly.append(title);
  const [hx, hy] = metricToSvg(b.x, b.y, res, width);
  const [fx, fy] = metricToSvg(b.x + hl * c, b.y + hl * s, res, width);
  const line = document.createElementNS("http://www.w3.org/2000/svg", "line");
  line.setAttribute("class", "heading");
  line.setAttribute("x1", hx); line.setAttribute("y1", hy); line.setAttribute("x2", fx); line.setAttribute("y2", fy);
  svg.append(poly, line);
}

function go(seqId, idx, version) {
  const q = new URLSearchParams();
  if (version != null) q.set("version", version);
  if (state.undistort !== "none") q.set("undistort", state.undistort);
  const qs = q.toString();
  location.hash = `#/sequences/${seqId}/scans/${idx}` + (qs ? `?${qs}` : "");
}

async function route() {
  const h = location.hash || "#/";
  const [path, query] = h.slice(1).split("?");
  const params = new URLSearchParams(query || "");
  const m = path.match(/^\/sequences\/(\d+)\/scans\/(\d+)$/);
  const ev = path.match(/^\/evaluations\/(\d+)$/);
  const ed = path.match(/^\/sequences\/(\d+)\/edit\/(\d+)\/(\d+)$/);
  try {
    if (!token()) { showSignIn(); document.body.setAttribute("data-ready", "sign-in"); return; }
    if (!me) { me = await getJson("/me"); showSession(); }
    if (m) {
      const u = params.get("undistort");
      state.undistort = UNDISTORT.some(([v]) => v === u) ? u : "none";
      await showScan(Number(m[1]), Number(m[2]), params.get("version"));
    }
    else if (ed) {
      const editor = await import("/ui/editor.js");
      await editor.showEditor({ app, crumbs, getJson, apiFetch, el, me }, Number(ed[1]), Number(ed[2]), Number(ed[3]), params.get("mode"));
    }
    else if (ev) { crumbs.replaceChildren(el("a", { href: "#/", text: "sequences" }), " / evaluation"); await window.showEvaluation(app, getJson, Number(ev[1])); }
    else await showSequences();
    document.body.setAttribute("data-ready", h);
  } catch (e) {
    if (e instanceof Unauthenticated) {
      showSignIn(e.message);
      document.body.setAttribute("data-ready", "sign-in");
      return;
    }
    app.replaceChildren(el("p", { class: "error", text: e.message }));
    document.body.setAttribute("data-ready", h);
  }
}

document.addEventListener("keydown", (e) => {
  const m = (location.hash || "").match(/^#\/sequences\/(\d+)\/scans\/(\d+)(?:\?(.*))?$/);
  if (!m || e.target.tagName === "SELECT") return;
  const idx = Number(m[2]);
  const version = new URLSearchParams(m[3] || "").get("version");
  if (e.key === "ArrowRight" && idx < state.scanTotal - 1) go(Number(m[1]), idx + 1, version);
  if (e.key === "ArrowLeft" && idx > 0) go(Number(m[1]), idx - 1, version);
});
window.addEventListener("hashchange", () => { document.body.removeAttribute("data-ready"); takeTokenFromFragment(); route(); });
takeTokenFromFragment();
route();
