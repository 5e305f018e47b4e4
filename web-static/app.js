// radlab review UI: plain JS ES modules, no build step. Routes:
//   #/                         sequence list
//   #/sequences/{id}/scans/{i} radar scan i of a sequence, read-only, with
//                              the boxes of a chosen label version
//                              (?version=V) and the image raw or undistorted
//                              (?undistort=estimated|groundtruth)
//   #/sequences/{id}/edit/{v}/{i}  the editor (and ?mode=review the review
//                              mode) of label version v at scan i
//   #/evaluations/{id}         an evaluation's metrics (evaluation.js)
// The scan routes are one UI in three modes (editor.js).
import { showEvaluation } from "/evaluation.js";
import { showEditor, showViewer, UNDISTORT } from "/ui/editor.js";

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
    const ctx = { app, crumbs, getJson, apiFetch, el, me };
    if (m) {
      const u = params.get("undistort");
      await showViewer(ctx, Number(m[1]), params.get("version"), Number(m[2]), UNDISTORT.some(([v]) => v === u) ? u : "none");
    }
    else if (ed) await showEditor(ctx, Number(ed[1]), Number(ed[2]), Number(ed[3]), params.get("mode"));
    else if (ev) { crumbs.replaceChildren(el("a", { href: "#/", text: "sequences" }), " / evaluation"); await showEvaluation(app, getJson, Number(ev[1])); }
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

window.addEventListener("hashchange", () => { document.body.removeAttribute("data-ready"); takeTokenFromFragment(); route(); });
takeTokenFromFragment();
route();
