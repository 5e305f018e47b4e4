#!/usr/bin/env python3
"""Time TrackEval's HOTA + CLEAR + Identity on the benchmark sequence that
`cargo bench -p radlab-core --bench metrics` writes, and compare its values
with radlab's.

    python3 -m venv /tmp/te && /tmp/te/bin/pip install trackeval scipy
    cargo bench -p radlab-core --bench metrics      # writes /tmp/radlab_metrics_bench.json
    /tmp/te/bin/python core/benches/trackeval_compare.py [/tmp/radlab_metrics_bench.json]

The similarity matrices are the rotated BEV IoUs radlab computed (sparse in
the file, made dense here), so TrackEval is timed on its metric code only;
radlab's time includes computing the IoUs.

    /tmp/te/bin/python core/benches/trackeval_compare.py cases SEED COUNT ROOT/data/golden/metrics
    RADLAB_SHARED_DIR=ROOT cargo test -p radlab-core --test integration -- golden_metrics::

writes small tie-heavy random sequences with TrackEval's expected values in
the golden layout, to check radlab against TrackEval beyond the shipped
goldens.
"""

import json
import sys
import time

import numpy as np
from trackeval.metrics import CLEAR, HOTA, Identity


def load(path):
    with open(path) as f:
        doc = json.load(f)
    frames = doc["frames"]
    gt_map, tr_map = {}, {}
    gt_ids, tr_ids, sims = [], [], []
    for fr in frames:
        g = np.array([gt_map.setdefault(b["id"], len(gt_map)) for b in fr["gt"]], dtype=int)
        k = np.array([tr_map.setdefault(b["id"], len(tr_map)) for b in fr["pred"]], dtype=int)
        s = np.zeros((len(g), len(k)))
        for r, c, v in fr["iou"]:
            s[r, c] = v
        gt_ids.append(g)
        tr_ids.append(k)
        sims.append(s)
    data = {
        "num_timesteps": len(frames),
        "num_gt_ids": len(gt_map),
        "num_tracker_ids": len(tr_map),
        "num_gt_dets": sum(len(g) for g in gt_ids),
        "num_tracker_dets": sum(len(k) for k in tr_ids),
        "gt_ids": gt_ids,
        "tracker_ids": tr_ids,
        "similarity_scores": sims,
    }
    return doc, data


def axis_aligned_iou(a, b):
    """Exact IoU of two yaw-0 boxes (the random cases use yaw 0 only)."""
    ax0, ax1 = a["x"] - a["l"] / 2, a["x"] + a["l"] / 2
    ay0, ay1 = a["y"] - a["w"] / 2, a["y"] + a["w"] / 2
    bx0, bx1 = b["x"] - b["l"] / 2, b["x"] + b["l"] / 2
    by0, by1 = b["y"] - b["w"] / 2, b["y"] + b["w"] / 2
    iw = max(0.0, min(ax1, bx1) - max(ax0, bx0))
    ih = max(0.0, min(ay1, by1) - max(ay0, by0))
    inter = iw * ih
    if inter <= 0:
        return 0.0
    return inter / (a["l"] * a["w"] + b["l"] * b["w"] - inter)


def gen_cases(seed, count, out):
    """Write `count` small tie-heavy random sequences (boxes on a 0.5 m grid)
    with TrackEval's expected HOTA / CLEAR / Identity, in the golden fixture
    layout, to `out`. Check radlab against them with
    `RADLAB_SHARED_DIR=<root> cargo test -p radlab-core --test integration -- golden_metrics::`
    where `out` = `<root>/data/golden/metrics`."""
    import os

    os.makedirs(out, exist_ok=True)
    rng = np.random.default_rng(seed)
    for case in range(count):
        T = int(rng.integers(3, 12))
        frames = []

        def boxes(n, ids, pred):
            bs = []
            for i in rng.choice(ids, size=min(n, len(ids)), replace=False):
                b = {"id": int(i), "x": float(rng.integers(0, 12)) * 0.5, "y": float(rng.integers(0, 4)) * 0.5,
                     "l": float(rng.choice([2.0, 4.0])), "w": 2.0, "yaw": 0.0}
                if pred:
                    b["score"] = 0.5
                bs.append(b)
            return bs

        for _ in range(T):
            frames.append({"gt": boxes(int(rng.integers(0, 5)), np.arange(1, 6), False),
                           "pred": boxes(int(rng.integers(0, 6)), np.arange(10, 17), True)})
        gmap, tmap = {}, {}
        for f in frames:
            for b in f["gt"]:
                gmap.setdefault(b["id"], len(gmap))
            for b in f["pred"]:
                tmap.setdefault(b["id"], len(tmap))
        data = {
            "num_timesteps": T, "num_gt_ids": len(gmap), "num_tracker_ids": len(tmap),
            "num_gt_dets": sum(len(f["gt"]) for f in frames),
            "num_tracker_dets": sum(len(f["pred"]) for f in frames),
            "gt_ids": [np.array([gmap[b["id"]] for b in f["gt"]], dtype=int) for f in frames],
            "tracker_ids": [np.array([tmap[b["id"]] for b in f["pred"]], dtype=int) for f in frames],
            "similarity_scores": [
                np.array([[axis_aligned_iou(g, p) for p in f["pred"]] for g in f["gt"]]).reshape(
                    len(f["gt"]), len(f["pred"]))
                for f in frames],
        }
        h = HOTA({"PRINT_CONFIG": False}).eval_sequence(data)
        c = CLEAR({"THRESHOLD": 0.5, "PRINT_CONFIG": False}).eval_sequence(data)
        i = Identity({"THRESHOLD": 0.5, "PRINT_CONFIG": False}).eval_sequence(data)
        arr = ["HOTA", "DetA", "AssA", "DetRe", "DetPr", "AssRe", "AssPr", "LocA", "OWTA",
               "HOTA_TP", "HOTA_FN", "HOTA_FP"]
        hota = {k: float(np.mean(h[k])) for k in arr[:9]}
        hota["per_alpha"] = {"alpha": [0.05 * (j + 1) for j in range(19)],
                             **{k: [float(v) for v in h[k]] for k in arr}}
        exp = {"trackeval": {"HOTA": hota,
                             "CLEAR": {k: float(v) for k, v in c.items()},
                             "Identity": {k: float(v) for k, v in i.items()}}}
        name = f"random_s{seed}_{case:04d}"
        with open(f"{out}/{name}.json", "w") as fh:
            json.dump({"frames": frames}, fh)
        with open(f"{out}/{name}.metrics.json", "w") as fh:
            json.dump(exp, fh)
    print(f"wrote {count} cases to {out}")


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "cases":
        # trackeval_compare.py cases SEED COUNT OUTDIR
        gen_cases(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])
        return
    path = sys.argv[1] if len(sys.argv) > 1 else "/tmp/radlab_metrics_bench.json"
    doc, data = load(path)
    print(f"{data['num_timesteps']} frames, {data['num_gt_dets']} gt, {data['num_tracker_dets']} pred, "
          f"{data['num_gt_ids']} gt ids, {data['num_tracker_ids']} pred ids")
    g, k = data["num_gt_ids"], data["num_tracker_ids"]
    need_gb = (g * k * 8 * 21 + (g + k) ** 2 * 8 * 4) / 1e9
    if need_gb > 6:
        sys.exit(f"TrackEval would need ~{need_gb:.0f} GB of dense arrays; use a shorter prefix "
                 "(RADLAB_BENCH_DUMP_FRAMES)")
    cfg = {"THRESHOLD": 0.5, "PRINT_CONFIG": False}
    res, secs = {}, {}
    for name, metric in [("HOTA", HOTA({"PRINT_CONFIG": False})), ("CLEAR", CLEAR(cfg)), ("Identity", Identity(cfg))]:
        t = time.perf_counter()
        res[name] = metric.eval_sequence(data)
        secs[name] = time.perf_counter() - t
        print(f"TrackEval {name:<9} {secs[name]:8.3f} s")
    total = sum(secs.values())
    rl = doc["radlab_seconds"]
    print(f"TrackEval HOTA+CLEAR+Identity: {total:.3f} s (similarities given)")
    print(f"radlab evaluate(Tracking) incl. IoU: {rl['tracking']:.3f} s; evaluate(Both): {rl['both']:.3f} s")
    print(f"ratio TrackEval / radlab(Tracking): {total / rl['tracking']:.1f}x")

    ours = doc["radlab"]
    worst = 0.0
    bad = []
    for fam, keys in [
        ("HOTA", ["HOTA", "DetA", "AssA", "DetRe", "DetPr", "AssRe", "AssPr", "LocA", "OWTA"]),
        ("CLEAR", ["MOTA", "MOTP", "MODA", "CLR_TP", "CLR_FN", "CLR_FP", "IDSW", "MT", "PT", "ML", "Frag", "sMOTA"]),
        ("Identity", ["IDF1", "IDR", "IDP", "IDTP", "IDFN", "IDFP"]),
    ]:
        for k in keys:
            te = float(np.mean(res[fam][k])) if fam == "HOTA" else float(res[fam][k])
            rv = float(ours[fam][k])
            d = abs(te - rv)
            worst = max(worst, d / (1 + abs(te)))
            if d > 1e-9 * (1 + abs(te)):
                bad.append(f"{fam}.{k}: trackeval {te!r} radlab {rv!r}")
    print(f"values compared: max relative difference {worst:.3g}")
    for b in bad:
        print("MISMATCH", b)
    if not bad:
        print("all compared values agree to 1e-9")


if __name__ == "__main__":
    main()
