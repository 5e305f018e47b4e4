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
}
