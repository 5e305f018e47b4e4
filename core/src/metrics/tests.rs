//! Unit tests of the metrics module (goldens are in tests/golden_metrics.rs).

use super::*;

fn b(id: u64, x: f64, score: f64) -> EvalBox {
    EvalBox::new(
        Some(id),
        BevBox {
            x,
            y: 0.0,
            l: 4.0,
            w: 2.0,
            yaw: 0.0,
        },
        score,
    )
}

#[test]
fn perfect_tracking_scores_one() {
    let frames: Vec<EvalFrame> = (0..5)
        .map(|t| EvalFrame {
            time_s: Some(t as f64 * 0.25),
            reference: vec![b(1, t as f64, 1.0), b(2, 10.0 + t as f64, 1.0)],
            predictions: vec![b(7, t as f64, 0.9), b(8, 10.0 + t as f64, 0.8)],
        })
        .collect();
    let r = evaluate(&frames, EvalKind::Both);
    let t = r.tracking.unwrap();
    assert_eq!(
        (t.HOTA, t.MOTA, t.IDF1, t.IDSW, t.TP, t.FP, t.FN),
        (1.0, 1.0, 1.0, 0, 10, 0, 0)
    );
    assert_eq!(t.MAE_V, Some(0.0));
    let d = r.detection.unwrap();
    assert_eq!(d.ap.iou_0_7, Some(1.0));
    assert_eq!(r.speed_bins.len(), 5);
    assert_eq!(r.speed_bins[0].frames, 4);
    assert_eq!(r.speed_bins[0].HOTA, Some(1.0));
    assert_eq!(r.speed_bins[1].HOTA, None);
}

/// HOTA per speed bin is the HOTA of the bin's frames alone: a sequence
/// whose slow half is tracked perfectly and whose fast half swaps ids every
/// frame has bin HOTAs equal to evaluating each half on its own.
#[test]
fn hota_per_speed_bin_is_the_bins_own_hota() {
    // Reference velocities (explicit): 1 m/s in frames 0..6, 20 m/s after.
    let rb = |id: u64, x: f64, v: f64| {
        let mut e = b(id, x, 1.0);
        e.vx = Some(v);
        e.vy = Some(0.0);
        e
    };
    let frames: Vec<EvalFrame> = (0..12)
        .map(|t| {
            let fast = t >= 6;
            let v = if fast { 20.0 } else { 1.0 };
            let x = t as f64;
            let (p1, p2) = if fast && t % 2 == 0 { (8, 7) } else { (7, 8) };
            EvalFrame {
                time_s: Some(t as f64 * 0.25),
                reference: vec![rb(1, x, v), rb(2, 20.0 + x, v)],
                predictions: vec![b(p1, x, 0.9), b(p2, 20.0 + x, 0.9)],
            }
        })
        .collect();
    let r = evaluate(&frames, EvalKind::Tracking);
    let slow = evaluate(&frames[..6], EvalKind::Tracking)
        .tracking
        .unwrap()
        .HOTA;
    let fast = evaluate(&frames[6..], EvalKind::Tracking)
        .tracking
        .unwrap()
        .HOTA;
    assert_eq!(slow, 1.0);
    assert!(fast < 0.8, "{fast}");
    assert_eq!(r.speed_bins[0].frames, 6);
    assert_eq!(r.speed_bins[0].HOTA, Some(slow));
    assert_eq!(r.speed_bins[4].frames, 0);
    let b3 = &r.speed_bins[3]; // [18, 25)
    assert_eq!(b3.frames, 6);
    assert!((b3.HOTA.unwrap() - fast).abs() < 1e-12);
    let overall = r.tracking.unwrap().HOTA;
    assert!(overall > fast && overall < slow);
}

fn bb(x: f64, y: f64, yaw: f64) -> BevBox {
    BevBox {
        x,
        y,
        l: 4.0,
        w: 2.0,
        yaw,
    }
}

fn as_json(r: &MetricsReport) -> serde_json::Value {
    serde_json::to_value(r).unwrap()
}

fn keys(v: &serde_json::Value) -> Vec<String> {
    let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
    k.sort();
    k
}

#[test]
fn report_has_the_contract_shape() {
    let frames = vec![EvalFrame {
        time_s: None,
        reference: vec![b(1, 0.0, 1.0).with_velocity(3.0, 4.0)],
        predictions: vec![b(2, 0.5, 0.9).with_velocity(3.0, 3.0)],
    }];
    let v = as_json(&evaluate(&frames, EvalKind::Both));
    assert_eq!(keys(&v), ["detection", "speed_bins", "tracking"]);
    assert_eq!(
        keys(&v["detection"]),
        ["ap", "num_predictions", "num_reference"]
    );
    assert_eq!(keys(&v["detection"]["ap"]), ["0.3", "0.5", "0.7"]);
    let mut want = [
        "HOTA", "DetA", "AssA", "LocA", "MOTA", "MOTP", "IDF1", "IDP", "IDR", "IDSW", "Frag", "FP",
        "FN", "TP", "MT", "PT", "ML", "MAE_V",
    ]
    .map(String::from)
    .to_vec();
    want.sort();
    assert_eq!(keys(&v["tracking"]), want);
    assert!(v["tracking"]["IDSW"].is_u64() && v["tracking"]["TP"].as_u64() == Some(1));
    assert!((v["tracking"]["MAE_V"].as_f64().unwrap() - 1.0).abs() < 1e-12);
    let bins = v["speed_bins"].as_array().unwrap();
    assert_eq!(bins.len(), 5);
    for bin in bins {
        assert_eq!(
            keys(bin),
            [
                "HOTA",
                "IDF1",
                "IDSW_per_1000",
                "MAE_V",
                "MOTA",
                "frames",
                "max_mps",
                "min_mps"
            ]
        );
    }
    let edges: Vec<(f64, Option<f64>)> = bins
        .iter()
        .map(|b| (b["min_mps"].as_f64().unwrap(), b["max_mps"].as_f64()))
        .collect();
    assert_eq!(
        edges,
        [
            (0.0, Some(5.0)),
            (5.0, Some(10.0)),
            (10.0, Some(18.0)),
            (18.0, Some(25.0)),
            (25.0, None)
        ]
    );
    // Reference speed 5 m/s: the [5, 10) bin.
    assert_eq!(bins[1]["frames"], 1);
    assert!(bins[0]["MOTA"].is_null() && bins[0]["frames"] == 0);

    let det = as_json(&evaluate(&frames, EvalKind::Detection));
    assert_eq!(keys(&det), ["detection", "speed_bins"]);
    assert!(det["speed_bins"].as_array().unwrap().is_empty());
    let trk = as_json(&evaluate(&frames, EvalKind::Tracking));
    assert_eq!(keys(&trk), ["speed_bins", "tracking"]);
    // Round trip.
    let r = evaluate(&frames, EvalKind::Both);
    let back: MetricsReport = serde_json::from_value(as_json(&r)).unwrap();
    assert_eq!(back, r);
}

#[test]
fn degenerate_inputs_give_finite_numbers() {
    let nan_box = EvalBox::new(
        Some(1),
        BevBox {
            l: f64::NAN,
            ..bb(0.0, 0.0, 0.0)
        },
        0.9,
    );
    let cases: Vec<Vec<EvalFrame>> = vec![
        vec![],
        vec![EvalFrame::default()],
        // No predictions at all.
        vec![EvalFrame {
            reference: vec![b(1, 0.0, 1.0)],
            ..Default::default()
        }],
        // No reference at all.
        vec![EvalFrame {
            predictions: vec![b(1, 0.0, 0.5)],
            ..Default::default()
        }],
        // Invalid geometry and scores.
        vec![EvalFrame {
            time_s: Some(f64::NAN),
            reference: vec![nan_box, b(2, 0.0, 1.0)],
            predictions: vec![
                nan_box,
                EvalBox {
                    score: f64::NAN,
                    ..b(3, 0.0, 0.5)
                },
            ],
        }],
    ];
    for frames in cases {
        let r = evaluate(&frames, EvalKind::Both);
        let s = serde_json::to_string(&r).unwrap();
        assert!(!s.contains("NaN") && !s.contains("inf"), "{s}");
        let t = r.tracking.unwrap();
        for v in [
            t.HOTA, t.DetA, t.AssA, t.LocA, t.MOTA, t.MOTP, t.IDF1, t.IDP, t.IDR,
        ] {
            assert!(v.is_finite(), "{s}");
        }
    }
    // No reference boxes: AP undefined; no predictions: AP 0.
    let r = evaluate(
        &[EvalFrame {
            predictions: vec![b(1, 0.0, 0.5)],
            ..Default::default()
        }],
        EvalKind::Detection,
    );
    assert_eq!(r.detection.unwrap().ap.iou_0_5, None);
    let r = evaluate(
        &[EvalFrame {
            reference: vec![b(1, 0.0, 1.0)],
            ..Default::default()
        }],
        EvalKind::Detection,
    );
    assert_eq!(r.detection.unwrap().ap.iou_0_5, Some(0.0));
}

#[test]
fn velocity_error_and_bins() {
    // Reference moves at 20 m/s along x (finite differences, 0.5 s apart);
    // predictions carry explicit velocities off by (0, 2) m/s.
    let frames: Vec<EvalFrame> = (0..4)
        .map(|t| {
            let x = 10.0 * t as f64;
            EvalFrame {
                time_s: Some(0.5 * t as f64),
                reference: vec![b(1, x, 1.0)],
                predictions: vec![b(5, x + 0.1, 0.9).with_velocity(20.0, 2.0)],
            }
        })
        .collect();
    let ev = evaluate_detailed(&frames, EvalKind::Tracking);
    let t = ev.tracking.as_ref().unwrap();
    assert_eq!(t.velocity.num_pairs_total, 4);
    assert_eq!(t.velocity.num_pairs_with_velocity, 3);
    assert!((t.velocity.mae_v.unwrap() - 2.0).abs() < 1e-12);
    let bins = &ev.report().speed_bins;
    assert_eq!(bins[3].frames, 3); // 20 m/s: [18, 25)
    assert_eq!(bins[3].MOTA, Some(1.0));
    assert_eq!(bins[3].IDF1, Some(1.0));
    assert_eq!(bins[3].IDSW_per_1000, Some(0.0));
    assert!((bins[3].MAE_V.unwrap() - 2.0).abs() < 1e-12);
    assert_eq!(bins.iter().map(|b| b.frames).sum::<u64>(), 3);
}

#[test]
fn speed_bins_attribute_id_switches() {
    // A reference standing still (bin 0) tracked by two ids in turn.
    let frames: Vec<EvalFrame> = (0..4)
        .map(|t| EvalFrame {
            time_s: Some(t as f64),
            reference: vec![b(1, 0.0, 1.0).with_velocity(1.0, 0.0)],
            predictions: vec![b(if t < 2 { 10 } else { 11 }, 0.0, 0.9)],
        })
        .collect();
    let r = evaluate(&frames, EvalKind::Tracking);
    let t = r.tracking.as_ref().unwrap();
    assert_eq!(t.IDSW, 1);
    assert_eq!(r.speed_bins[0].frames, 4);
    assert_eq!(r.speed_bins[0].IDSW_per_1000, Some(250.0));
    assert_eq!(r.speed_bins[0].MOTA, Some(0.75));
    assert_eq!(r.speed_bins[0].IDF1, Some(t.IDF1));
    assert_eq!(t.IDF1, 0.5);
}

mod relabel {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand::seq::SliceRandom;

    /// (track, dx, dy, dyaw, score) per box.
    type RawBox = (u8, f64, f64, f64, f64);

    fn arb_frames() -> impl Strategy<Value = Vec<(Vec<RawBox>, Vec<RawBox>)>> {
        let bx = |tracks: u8| {
            (
                0..tracks,
                -1.0..1.0f64,
                -1.0..1.0f64,
                -0.3..0.3f64,
                0.0..1.0f64,
            )
        };
        let frame = (
            proptest::collection::vec(bx(6), 0..5),
            proptest::collection::vec(bx(9), 0..6),
        );
        proptest::collection::vec(frame, 1..10)
    }

    /// Build frames; ids go through `gt_id` / `pred_id`. Ids repeated in a
    /// frame are dropped (kept first) to keep ids unique per frame.
    fn build(
        raw: &[(Vec<RawBox>, Vec<RawBox>)],
        gt_id: &dyn Fn(u8) -> u64,
        pred_id: &dyn Fn(u8) -> u64,
    ) -> Vec<EvalFrame> {
        let side = |boxes: &[RawBox], id: &dyn Fn(u8) -> u64| {
            let mut seen = [false; 16];
            boxes
                .iter()
                .filter(|b| !std::mem::replace(&mut seen[b.0 as usize], true))
                .map(|&(k, dx, dy, dyaw, s)| {
                    EvalBox::new(Some(id(k)), bb(3.0 * f64::from(k % 6) + dx, dy, dyaw), s)
                })
                .collect::<Vec<_>>()
        };
        raw.iter()
            .enumerate()
            .map(|(t, (g, p))| EvalFrame {
                time_s: Some(t as f64),
                reference: side(g, gt_id),
                predictions: side(p, pred_id),
            })
            .collect()
    }

    fn summary(frames: &[EvalFrame]) -> Vec<f64> {
        let r = evaluate(frames, EvalKind::Both);
        let t = r.tracking.unwrap();
        let d = r.detection.unwrap();
        vec![
            t.HOTA,
            t.DetA,
            t.AssA,
            t.LocA,
            t.MOTA,
            t.MOTP,
            t.IDF1,
            t.IDP,
            t.IDR,
            t.IDSW as f64,
            t.Frag as f64,
            t.FP as f64,
            t.FN as f64,
            t.MT as f64,
            t.PT as f64,
            d.ap.iou_0_5.unwrap_or(-1.0),
        ]
    }

    proptest! {
        #[test]
        fn metrics_ignore_id_values(
            raw in arb_frames(),
            gt_perm in Just((0u64..6).collect::<Vec<_>>()).prop_shuffle(),
            pred_perm in Just((0u64..9).collect::<Vec<_>>()).prop_shuffle(),
            offset in 0u64..1_000_000_000,
        ) {
            let plain = build(&raw, &|k| u64::from(k), &|k| u64::from(k));
            let relabelled = build(
                &raw,
                &|k| gt_perm[k as usize] * 7919 + offset,
                &|k| pred_perm[k as usize] * 104729 + offset,
            );
            prop_assert_eq!(summary(&plain), summary(&relabelled));
        }

        #[test]
        fn metrics_ignore_box_order(raw in arb_frames(), seed in any::<u64>()) {
            let frames = build(&raw, &|k| u64::from(k), &|k| u64::from(k));
            let mut shuffled = frames.clone();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            for f in &mut shuffled {
                f.reference.shuffle(&mut rng);
                f.predictions.shuffle(&mut rng);
            }
            let (a, b) = (summary(&frames), summary(&shuffled));
            for (x, y) in a.iter().zip(&b) {
                prop_assert!((x - y).abs() < 1e-9, "{:?} vs {:?}", a, b);
            }
        }
    }
}

mod documents {
    use super::*;
    use crate::labels::{LabelBox, LabelDocument, LabelFrame, LabelScan};

    fn lbox(id: &str, x: f64, yaw: f64) -> LabelBox {
        LabelBox {
            track_id: Some(id.into()),
            class: "Car".into(),
            x,
            y: 1.0,
            z: None,
            yaw,
            l: 4.0,
            w: 2.0,
            h: None,
            vx: None,
            vy: None,
            score: Some(0.8),
            t_us: None,
            doppler: None,
            source: None,
            box_id: None,
            keyframe: None,
        }
    }

    fn doc(frame: LabelFrame, scans: Vec<(i64, Vec<LabelBox>)>) -> LabelDocument {
        let mut d = LabelDocument::new(frame);
        d.scans = scans
            .into_iter()
            .map(|(timestamp_us, boxes)| LabelScan {
                timestamp_us,
                ego: None,
                boxes,
            })
            .collect();
        d
    }

    #[test]
    fn pairs_scans_by_timestamp() {
        let reference = doc(
            LabelFrame::Radar,
            vec![
                (2_000_000, vec![lbox("a", 10.0, 0.2), lbox("b", 30.0, 0.0)]),
                (1_000_000, vec![lbox("a", 0.0, 0.2)]),
                (3_000_000, vec![lbox("b", 40.0, 0.0)]),
            ],
        );
        let predictions = doc(
            LabelFrame::Radar,
            vec![
                (1_000_000, vec![lbox("x", 0.0, 0.2)]),
                (2_000_000, vec![lbox("x", 10.0, 0.2)]),
            ],
        );
        let frames =
            frames_from_documents(&reference, &predictions, "ref.json", "pred.json").unwrap();
        assert_eq!(frames.len(), 3);
        assert_eq!(
            frames.iter().map(|f| f.time_s.unwrap()).collect::<Vec<_>>(),
            [0.0, 1.0, 2.0]
        );
        assert_eq!(frames[0].reference[0].id, Some(0));
        assert_eq!(
            frames[1].reference.iter().map(|b| b.id).collect::<Vec<_>>(),
            [Some(0), Some(1)]
        );
        assert!(frames[2].predictions.is_empty());
        assert_eq!(frames[0].predictions[0].score, 0.8);
        let r = evaluate(&frames, EvalKind::Tracking);
        let t = r.tracking.unwrap();
        assert_eq!((t.TP, t.FN, t.FP, t.IDSW), (2, 2, 0, 0));
        // 10 m/s by finite difference: reference a in the [10, 18) bin.
        assert_eq!(r.speed_bins[2].frames, 2);
        assert_eq!(t.MAE_V, Some(0.0));
    }

    #[test]
    fn lidar_yaw_is_negated() {
        let reference = doc(LabelFrame::Lidar, vec![(5, vec![lbox("a", 0.0, 0.4)])]);
        let predictions = doc(LabelFrame::Lidar, vec![(5, vec![lbox("p", 0.0, 0.4)])]);
        let frames = frames_from_documents(&reference, &predictions, "r", "p").unwrap();
        assert_eq!(frames[0].reference[0].bbox.yaw, -0.4);
        assert_eq!(
            crate::geometry::bev_iou(&frames[0].reference[0].bbox, &frames[0].predictions[0].bbox),
            1.0
        );
        let radar = doc(LabelFrame::Radar, vec![(5, vec![lbox("a", 0.0, 0.4)])]);
        let f = frames_from_documents(&radar, &radar, "r", "p").unwrap();
        assert_eq!(f[0].reference[0].bbox.yaw, 0.4);
    }

    fn err(reference: &LabelDocument, predictions: &LabelDocument) -> String {
        frames_from_documents(reference, predictions, "ref.json", "pred.json")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn bad_predictions_are_rejected_with_scan_and_box() {
        let reference = doc(LabelFrame::Radar, vec![(7, vec![lbox("a", 0.0, 0.0)])]);
        for (field, bad) in [
            (
                "l",
                LabelBox {
                    l: f64::NAN,
                    ..lbox("p", 0.0, 0.0)
                },
            ),
            (
                "w",
                LabelBox {
                    w: -2.0,
                    ..lbox("p", 0.0, 0.0)
                },
            ),
            (
                "x",
                LabelBox {
                    x: f64::NAN,
                    ..lbox("p", 0.0, 0.0)
                },
            ),
            (
                "yaw",
                LabelBox {
                    yaw: f64::INFINITY,
                    ..lbox("p", 0.0, 0.0)
                },
            ),
        ] {
            let predictions = doc(LabelFrame::Radar, vec![(7, vec![lbox("q", 0.0, 0.0), bad])]);
            let e = err(&reference, &predictions);
            assert!(
                e.contains("pred.json")
                    && e.contains("scans[0]")
                    && e.contains("boxes[1]")
                    && e.contains(&format!("field {field}")),
                "{e}"
            );
        }
        // The reference side is checked too.
        let bad_ref = doc(
            LabelFrame::Radar,
            vec![(
                7,
                vec![LabelBox {
                    l: -1.0,
                    ..lbox("a", 0.0, 0.0)
                }],
            )],
        );
        let e = err(&bad_ref, &reference);
        assert!(
            e.contains("ref.json") && e.contains("scans[0]") && e.contains("boxes[0]"),
            "{e}"
        );
    }

    #[test]
    fn not_radlab_json_is_rejected() {
        let good = doc(LabelFrame::Radar, vec![(7, vec![lbox("a", 0.0, 0.0)])]);
        let mut other = good.clone();
        other.format = "kitti".into();
        let e = err(&good, &other);
        assert!(
            e.contains("pred.json") && e.contains("field format") && e.contains("radlab-json"),
            "{e}"
        );
        let mut v2 = good.clone();
        v2.version = 2;
        assert!(err(&v2, &good).contains("field version"));
        // Bytes that are not a radlab-json document at all.
        let e = LabelDocument::from_json_slice(br#"{"frames": []}"#, "pred.json")
            .unwrap_err()
            .to_string();
        assert!(e.contains("pred.json") && e.contains("radlab-json"), "{e}");
    }

    #[test]
    fn unpaired_duplicate_and_mismatched_scans_are_rejected() {
        let reference = doc(LabelFrame::Radar, vec![(7, vec![lbox("a", 0.0, 0.0)])]);
        let stray = doc(
            LabelFrame::Radar,
            vec![(7, vec![]), (8, vec![lbox("p", 0.0, 0.0)])],
        );
        let e = err(&reference, &stray);
        assert!(
            e.contains("pred.json") && e.contains("scans[1]") && e.contains("timestamp_us 8"),
            "{e}"
        );

        let dup_ts = doc(LabelFrame::Radar, vec![(7, vec![]), (7, vec![])]);
        let e = err(&reference, &dup_ts);
        assert!(e.contains("scans[1]") && e.contains("duplicate"), "{e}");

        let dup_id = doc(
            LabelFrame::Radar,
            vec![(7, vec![lbox("p", 0.0, 0.0), lbox("p", 9.0, 0.0)])],
        );
        let e = err(&reference, &dup_id);
        assert!(
            e.contains("scans[0]") && e.contains("boxes[1]") && e.contains("track_id"),
            "{e}"
        );

        let lidar = doc(LabelFrame::Lidar, vec![(7, vec![])]);
        let e = err(&reference, &lidar);
        assert!(e.contains("field frame"), "{e}");
    }

    #[test]
    fn fixture_parser_rejects_bad_boxes() {
        let ok = br#"{"frames": [{"t": 0.5, "gt": [{"id": "a", "x": 0, "y": 0, "l": 4, "w": 2, "yaw": 0}],
                     "pred": [{"id": 3, "x": 0, "y": 0, "l": 4, "w": 2, "yaw": 0, "score": 0.5}]}]}"#;
        let f = parse_fixture(ok, "ok.json").unwrap();
        assert_eq!(
            (f[0].time_s, f[0].reference[0].id, f[0].predictions[0].score),
            (Some(0.5), Some(0), 0.5)
        );
        let neg = br#"{"frames": [{"gt": [], "pred": [{"id": 3, "x": 0, "y": 0, "l": -4, "w": 2, "yaw": 0, "score": 0.5}]}]}"#;
        let e = parse_fixture(neg, "neg.json").unwrap_err().to_string();
        assert!(
            e.contains("neg.json") && e.contains("frames[0].pred[0]") && e.contains("field l"),
            "{e}"
        );
        let dup = br#"{"frames": [{"gt": [{"id": 1, "x": 0, "y": 0, "l": 4, "w": 2, "yaw": 0}, {"id": 1, "x": 9, "y": 0, "l": 4, "w": 2, "yaw": 0}]}]}"#;
        let e = parse_fixture(dup, "dup.json").unwrap_err().to_string();
        assert!(e.contains("frames[0].gt[1]"), "{e}");
        let e = parse_fixture(b"{\"format\": \"radlab-json\"}", "x.json")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("x.json") && e.contains("not a metric fixture"),
            "{e}"
        );
    }
}
