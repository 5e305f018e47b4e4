//! Reproduce every golden metric file in `tests/data/golden/metrics`:
//! TrackEval's HOTA / CLEAR / Identity blocks of `*.metrics.json` (1e-9,
//! counts exact, CLEAR matches), the greedy AP of `*.map_greedy.json` and
//! the VOC-rule AP of `*.map_voc.json` (a comparison variant).
//! The directory is iterated, so new cases are picked up.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use radlab_core::metrics::{
    ApMatching, ApResult, EvalKind, Evaluation, TrackingResult, average_precision,
    evaluate_detailed, parse_fixture,
};
use serde_json::Value;

use crate::paths;

fn golden_dir() -> PathBuf {
    paths::fixtures().join("data/golden/metrics")
}

/// Every fixture input (not an expected-output file), recursively.
fn inputs(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("read {}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            inputs(&p, out);
        } else {
            let name = p.file_name().unwrap().to_string_lossy().to_string();
            if name.ends_with(".json")
                && !name.ends_with(".metrics.json")
                && !name.contains(".map_")
            {
                out.push(p);
            }
        }
    }
}

fn sibling(input: &Path, suffix: &str) -> PathBuf {
    let stem = input.file_stem().unwrap().to_string_lossy();
    input.with_file_name(format!("{stem}{suffix}"))
}

fn read_json(p: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(p).unwrap())
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

struct Checker {
    case: String,
    failures: Vec<String>,
    checked: usize,
}

impl Checker {
    fn num(&mut self, what: &str, got: f64, want: &Value) {
        self.checked += 1;
        let Some(w) = want.as_f64() else {
            self.failures.push(format!(
                "{}: {what}: expected value {want} is not a number",
                self.case
            ));
            return;
        };
        let ok = (got - w).abs() <= 1e-9 * (1.0 + w.abs());
        if !ok {
            self.failures.push(format!(
                "{}: {what}: got {got:.17}, want {w:.17}",
                self.case
            ));
        }
    }

    fn opt(&mut self, what: &str, got: Option<f64>, want: &Value) {
        match (got, want) {
            (None, Value::Null) => self.checked += 1,
            (Some(g), w) if !w.is_null() => self.num(what, g, w),
            _ => self
                .failures
                .push(format!("{}: {what}: got {got:?}, want {want}", self.case)),
        }
    }

    /// Compare every key of `want` (an object) with the same key of `got`.
    fn object(&mut self, what: &str, got: &Value, want: &Value) {
        let Some(want) = want.as_object() else { return };
        for (k, w) in want {
            let g = &got[k];
            let path = format!("{what}.{k}");
            match w {
                Value::Number(_) => match g.as_f64() {
                    Some(gv) => self.num(&path, gv, w),
                    None => self
                        .failures
                        .push(format!("{}: {path}: missing (want {w})", self.case)),
                },
                Value::Array(ws) => {
                    let gs = g.as_array().cloned().unwrap_or_default();
                    if gs.len() != ws.len() {
                        self.failures.push(format!(
                            "{}: {path}: {} values, want {}",
                            self.case,
                            gs.len(),
                            ws.len()
                        ));
                        continue;
                    }
                    for (i, (gv, wv)) in gs.iter().zip(ws).enumerate() {
                        match gv.as_f64() {
                            Some(x) => self.num(&format!("{path}[{i}]"), x, wv),
                            None => self
                                .failures
                                .push(format!("{}: {path}[{i}]: not a number", self.case)),
                        }
                    }
                }
                Value::Object(_) => self.object(&path, g, w),
                Value::Null if !g.is_null() => {
                    self.failures
                        .push(format!("{}: {path}: got {g}, want null", self.case));
                }
                _ => {}
            }
        }
    }
}

/// Original ids of one side per frame, from the raw fixture.
fn raw_ids(input: &Value, side: &str) -> Vec<Vec<Value>> {
    input["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| {
            f[side]
                .as_array()
                .map(|bs| bs.iter().map(|b| b["id"].clone()).collect())
                .unwrap_or_default()
        })
        .collect()
}

fn check_tracking(c: &mut Checker, ev: &Evaluation, want: &Value, raw: &Value) {
    let t = ev.tracking.as_ref().expect("tracking evaluated");
    let te = &want["trackeval"];
    // HOTA: per_alpha "alpha" in the fixture is rounded; compare to our alphas loosely.
    let mut hota = serde_json::to_value(&t.hota).unwrap();
    let want_alpha = te["HOTA"]["per_alpha"]["alpha"].clone();
    for (i, (g, w)) in t
        .hota
        .per_alpha
        .alpha
        .iter()
        .zip(want_alpha.as_array().unwrap())
        .enumerate()
    {
        if (g - w.as_f64().unwrap()).abs() > 1e-12 {
            c.failures
                .push(format!("{}: alpha[{i}] {g} vs {w}", c.case));
        }
    }
    hota["per_alpha"]["alpha"] = want_alpha;
    c.object("HOTA", &hota, &te["HOTA"]);
    c.object(
        "CLEAR",
        &serde_json::to_value(&t.clear).unwrap(),
        &te["CLEAR"],
    );
    c.object(
        "Identity",
        &serde_json::to_value(&t.identity).unwrap(),
        &te["Identity"],
    );
    c.object(
        "counts",
        &serde_json::to_value(ev.counts).unwrap(),
        &want["counts"],
    );

    // Velocity block (when the golden has one).
    let v = &want["velocity"];
    if v.is_null() {
        return check_matches(c, t, want, raw);
    }
    c.num(
        "velocity.num_pairs_total",
        t.velocity.num_pairs_total as f64,
        &v["num_pairs_total"],
    );
    c.num(
        "velocity.num_pairs_with_velocity",
        t.velocity.num_pairs_with_velocity as f64,
        &v["num_pairs_with_velocity"],
    );
    c.opt(
        "velocity.mean_planar_velocity_error",
        t.velocity.mae_v,
        &v["mean_planar_velocity_error"],
    );

    check_matches(c, t, want, raw);
}

/// CLEAR matches, frame by frame, by original ids.
fn check_matches(c: &mut Checker, t: &TrackingResult, want: &Value, raw: &Value) {
    if let Some(want_matches) = want["clear_matches"].as_array() {
        let gt_ids = raw_ids(raw, "gt");
        let pred_ids = raw_ids(raw, "pred");
        let mut got: HashMap<usize, Vec<(String, String, bool)>> = HashMap::new();
        for m in &t.clear_matches {
            got.entry(m.frame).or_default().push((
                gt_ids[m.frame][m.gt].to_string(),
                pred_ids[m.frame][m.pred].to_string(),
                m.idsw,
            ));
        }
        for (fi, wm) in want_matches.iter().enumerate() {
            let mut w: Vec<(String, String, bool)> = wm
                .as_array()
                .unwrap()
                .iter()
                .map(|m| {
                    (
                        m["gt_id"].to_string(),
                        m["pred_id"].to_string(),
                        m["idsw"].as_bool().unwrap(),
                    )
                })
                .collect();
            let mut g = got.remove(&fi).unwrap_or_default();
            w.sort();
            g.sort();
            c.checked += 1;
            if w != g {
                c.failures.push(format!(
                    "{}: clear_matches[{fi}]: got {g:?}, want {w:?}",
                    c.case
                ));
            }
        }
        if !got.is_empty() {
            c.failures.push(format!(
                "{}: extra CLEAR matches in frames {:?}",
                c.case,
                got.keys()
            ));
        }
    }
}

fn check_ap(c: &mut Checker, aps: &[ApResult], want: &Value) {
    let results = want["results"].as_object().unwrap();
    for ap in aps {
        let key = format!("{:.2}", ap.iou_threshold);
        let Some(w) = results.get(&key) else {
            c.failures
                .push(format!("{}: no expected AP at {key}", c.case));
            continue;
        };
        let what = format!("AP@{key}");
        c.opt(&format!("{what}.AP"), ap.AP, &w["AP"]);
        c.opt(&format!("{what}.AP_11pt"), ap.AP_11pt, &w["AP_11pt"]);
        c.opt(&format!("{what}.AP_R40"), ap.AP_R40, &w["AP_R40"]);
        c.opt(
            &format!("{what}.AP_coco101"),
            ap.AP_coco101,
            &w["AP_coco101"],
        );
        for (name, got) in [
            ("num_gt", ap.num_gt),
            ("num_pred", ap.num_pred),
            ("tp", ap.tp),
            ("fp", ap.fp),
        ] {
            c.num(&format!("{what}.{name}"), got as f64, &w[name]);
        }
        c.num(
            &format!("{what}.max_recall"),
            ap.max_recall,
            &w["max_recall"],
        );
        c.num(
            &format!("{what}.precision_at_max_recall"),
            ap.precision_at_max_recall,
            &w["precision_at_max_recall"],
        );
        // Curves and event IoUs are stored rounded to 6 digits.
        for (name, got) in [
            ("recall_curve", &ap.recall_curve),
            ("precision_curve", &ap.precision_curve),
        ] {
            let ws = w[name].as_array().unwrap();
            c.checked += 1;
            if ws.len() != got.len()
                || got
                    .iter()
                    .zip(ws)
                    .any(|(g, w)| (g - w.as_f64().unwrap()).abs() > 1e-6)
            {
                c.failures.push(format!(
                    "{}: {what}.{name}: got {got:?}, want {ws:?}",
                    c.case
                ));
            }
        }
        if let Some(events) = w["events"].as_array() {
            for (i, (g, e)) in ap.events.iter().zip(events).enumerate() {
                c.checked += 1;
                let same = g.frame as u64 == e["frame"].as_u64().unwrap()
                    && g.tp == e["tp"].as_bool().unwrap()
                    && (g.score - e["score"].as_f64().unwrap()).abs() < 1e-12
                    && (g.iou - e["iou"].as_f64().unwrap()).abs() < 1e-6;
                if !same {
                    c.failures.push(format!(
                        "{}: {what}.events[{i}]: got {g:?}, want {e}",
                        c.case
                    ));
                }
            }
        }
    }
}

#[test]
fn golden_metrics_reproduce_trackeval_and_ap() {
    let dir = golden_dir();
    let mut files = Vec::new();
    inputs(&dir, &mut files);
    assert!(!files.is_empty(), "no fixtures under {}", dir.display());
    let mut failures = Vec::new();
    let mut n_tracking = 0;
    let mut n_ap = 0;
    let mut checked = 0;
    for input in &files {
        let bytes = std::fs::read(input).unwrap();
        let name = input
            .strip_prefix(&dir)
            .unwrap_or(input)
            .display()
            .to_string();
        let frames = parse_fixture(&bytes, &name).unwrap_or_else(|e| panic!("{e}"));
        let raw: Value = serde_json::from_slice(&bytes).unwrap();
        let ev = evaluate_detailed(&frames, EvalKind::Both);
        let mut c = Checker {
            case: name.clone(),
            failures: Vec::new(),
            checked: 0,
        };
        let metrics = sibling(input, ".metrics.json");
        if metrics.exists() {
            check_tracking(&mut c, &ev, &read_json(&metrics), &raw);
            n_tracking += 1;
        }
        let map = sibling(input, ".map_greedy.json");
        if map.exists() {
            let aps = ev.detection.as_ref().expect("detection evaluated");
            check_ap(&mut c, aps, &read_json(&map));
            n_ap += 1;
        }
        // The VOC rule (a comparison variant).
        let voc = sibling(input, ".map_voc.json");
        if voc.exists() {
            check_ap(
                &mut c,
                &average_precision(&frames, ApMatching::Voc),
                &read_json(&voc),
            );
            n_ap += 1;
        }
        eprintln!(
            "{name}: {} values checked, {} failures",
            c.checked,
            c.failures.len()
        );
        checked += c.checked;
        failures.extend(c.failures);
    }
    eprintln!("{n_tracking} tracking goldens, {n_ap} AP goldens, {checked} values");
    assert!(
        n_tracking >= 7 && n_ap >= 1,
        "expected goldens missing under {}",
        dir.display()
    );
    assert!(
        n_tracking + n_ap > 0,
        "no expected-output files under {}",
        dir.display()
    );
    assert!(
        failures.is_empty(),
        "{} mismatches:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
