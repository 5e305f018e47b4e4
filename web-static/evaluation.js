// Evaluation page: #/evaluations/{id}. Metrics tables and an SVG chart of
// MOTA, IDF1 and IDSW per 1000 reference boxes by speed bin (the paper's
// Fig. 5 and 6), drawn without any library. An ES module imported by app.js.

const SVG_NS = "http://www.w3.org/2000/svg";

function svgEl(tag, attrs = {}, text) {
  const e = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text != null) e.textContent = text;
  return e;
}

function binLabel(b) {
  return b.max_mps == null ? `≥ ${b.min_mps}` : `${b.min_mps}–${b.max_mps}`;
}

// Grouped bar chart: one group per speed bin, one bar per series.
function speedBinChart(bins, series, opts) {
  const W = 560, H = 260, left = 48, bottom = 40, top = 24, right = 12;
  const plotW = W - left - right, plotH = H - top - bottom;
  const dataMax = Math.max(0, ...bins.flatMap((b) => series.map((s) => b[s.key] ?? 0)));
  const max = opts.max != null ? opts.max : dataMax > 0 ? dataMax * 1.1 : 1;
  const svg = svgEl("svg", { viewBox: `0 0 ${W} ${H}`, width: W, height: H, class: "chart", "data-chart": opts.id });
  svg.append(svgEl("text", { x: left, y: 14, class: "chart-title" }, opts.title));
  for (let i = 0; i <= 4; i++) {
    const v = (max * i) / 4, y = top + plotH - (plotH * i) / 4;
    svg.append(svgEl("line", { x1: left, x2: left + plotW, y1: y, y2: y, class: "grid" }));
    svg.append(svgEl("text", { x: left - 6, y: y + 4, class: "tick", "text-anchor": "end" }, opts.percent ? `${Math.round(v * 100)}%` : v.toFixed(v >= 10 ? 0 : 2)));
  }
  const groupW = plotW / bins.length, barW = (groupW * 0.7) / series.length;
  bins.forEach((b, gi) => {
    const x0 = left + gi * groupW + groupW * 0.15;
    series.forEach((s, si) => {
      const v = b[s.key];
      if (v == null) return;
      const h = (plotH * Math.max(0, v)) / max;
      const rect = svgEl("rect", { x: x0 + si * barW, y: top + plotH - h, width: barW - 2, height: h, fill: s.color, class: "bar", "data-bin": gi, "data-series": s.key, "data-value": v });
      rect.append(svgEl("title", {}, `${s.label} ${binLabel(b)} m/s: ${opts.percent ? (v * 100).toFixed(1) + "%" : v.toFixed(3)} (${b.frames} frames)`));
      svg.append(rect);
    });
    svg.append(svgEl("text", { x: x0 + (groupW * 0.7) / 2, y: H - bottom + 16, class: "tick", "text-anchor": "middle" }, binLabel(b)));
  });
  svg.append(svgEl("text", { x: left + plotW / 2, y: H - 6, class: "tick", "text-anchor": "middle" }, "mean reference speed of the frame, m/s"));
  series.forEach((s, si) => {
    svg.append(svgEl("rect", { x: left + plotW - 110, y: top + si * 16, width: 10, height: 10, fill: s.color }));
    svg.append(svgEl("text", { x: left + plotW - 95, y: top + 9 + si * 16, class: "tick" }, s.label));
  });
  return svg;
}

function metricTable(obj, keys, percentKeys) {
  const t = document.createElement("table");
  t.className = "metrics";
  for (const k of keys) {
    if (!(k in obj)) continue;
    const v = obj[k];
    const tr = document.createElement("tr");
    const th = document.createElement("th"); th.textContent = k;
    const td = document.createElement("td"); td.setAttribute("data-metric", k);
    td.textContent = v == null ? "–" : percentKeys.includes(k) ? (v * 100).toFixed(2) + "%" : Number.isInteger(v) ? String(v) : v.toFixed(3);
    tr.append(th, td); t.append(tr);
  }
  return t;
}

export async function showEvaluation(app, getJson, id) {
  const ev = await getJson(`/evaluations/${id}`);
  const h = document.createElement("h2");
  h.textContent = `Evaluation ${id}: predictions v${ev.predictions_version} against reference v${ev.reference_version} (${ev.kind})`;
  const status = document.createElement("p");
  status.id = "evaluation-status";
  status.textContent = `status: ${ev.status}` + (ev.job.error ? ` — ${ev.job.error}` : "");
  const parts = [h, status];
  const m = ev.metrics;
  if (m) {
    if (m.detection) {
      const d = document.createElement("h3"); d.textContent = "Detection (AP, all-point, single class)";
      const ap = Object.fromEntries(Object.entries(m.detection.ap).map(([k, v]) => [`AP@${k}`, v]));
      parts.push(d, metricTable({ ...ap, num_reference: m.detection.num_reference, num_predictions: m.detection.num_predictions },
        ["AP@0.3", "AP@0.5", "AP@0.7", "num_reference", "num_predictions"], ["AP@0.3", "AP@0.5", "AP@0.7"]));
    }
    if (m.tracking) {
      const t = document.createElement("h3"); t.textContent = "Tracking";
      const pct = ["HOTA", "DetA", "AssA", "LocA", "MOTA", "MOTP", "IDF1", "IDP", "IDR"];
      parts.push(t, metricTable(m.tracking, [...pct, "IDSW", "Frag", "FP", "FN", "TP", "MT", "PT", "ML", "MAE_V"], pct));
    }
    if (m.speed_bins && m.speed_bins.length) {
      const c = document.createElement("h3"); c.textContent = "By speed bin";
      parts.push(c,
        speedBinChart(m.speed_bins, [{ key: "MOTA", label: "MOTA", color: "#4fc3f7" }, { key: "IDF1", label: "IDF1", color: "#aed581" }], { id: "mota-idf1", title: "MOTA and IDF1 by speed", max: 1, percent: true }),
        speedBinChart(m.speed_bins, [{ key: "IDSW_per_1000", label: "IDSW / 1000", color: "#ffb74d" }, { key: "MAE_V", label: "MAE_V m/s", color: "#e57373" }], { id: "idsw-maev", title: "ID switches per 1000 reference boxes and velocity error by speed" }));
    }
  }
  app.replaceChildren(...parts);
}
