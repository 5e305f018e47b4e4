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


def main():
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
