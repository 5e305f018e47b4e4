//! The paper's Table III / Fig. 5 analogue (issue 18) on a simulated drive:
//! truth radar boxes and the two simulated radar detector views (`rafd`,
//! `sira`), tracked with zero init., the Doppler prior, Doppler as a
//! measurement and (truth boxes only) the GT prior; HOTA, MOTA, IDF1, IDSW,
//! MAE_V overall and per speed bin. Doppler speeds: the re-centred
//! estimator on scans corrected with the estimated ego velocity (averaged
//! pairs, chained prior). Then the t* prediction change on the truth boxes
//! (every box at the scan time vs at its own t*).
//!
//! `cargo bench -p radlab-core --bench radar_table3` (`T3_SECONDS`,
//! default 60; `T3_SEED`, default 41; `T3_SCENARIO`, default highway).

use radlab_core::doppler::VehicleParams;
use radlab_core::sim::Scenario;
use radlab_core::tracking::radar::{BirthPrior, RadarTrackOptions};

#[path = "../tests/radar_tracking.rs"]
mod harness;

use harness::{annotate_scans, detection_scans, drive, print_table3_row, track_and_evaluate_with};

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() {
    let seconds: f64 = env_or("T3_SECONDS", 60.0);
    let seed: u64 = env_or("T3_SEED", 41);
    let scenario: Scenario = env_or("T3_SCENARIO", Scenario::Highway);
    let d = drive(scenario, seconds, seed);
    println!(
        "{scenario} {seconds} s seed {seed}: {} scans, {} truth boxes",
        d.truth.scans.len(),
        d.truth.scans.iter().map(|s| s.boxes.len()).sum::<usize>()
    );
    let on = RadarTrackOptions::default();
    let off = RadarTrackOptions {
        predict_to_box_time: false,
    };
    for input in ["truth", "rafd", "sira"] {
        let scans = if input == "truth" {
            d.truth.scans.clone()
        } else {
            detection_scans(&d, input)
        };
        for (tag, params) in [
            ("recentred", VehicleParams::recentred(d.beta_s)),
            ("paper", VehicleParams::paper(d.beta_s)),
        ] {
            let ann = annotate_scans(&d, &scans, params);
            println!("== {input}, Doppler speeds by the {tag} estimator, boxes at t*");
            for prior in BirthPrior::ALL {
                if prior == BirthPrior::GroundTruth && input != "truth" {
                    continue;
                }
                if tag == "paper" && matches!(prior, BirthPrior::Zero | BirthPrior::GroundTruth) {
                    continue;
                }
                let r = track_and_evaluate_with(&d, &ann, prior, &on);
                print_table3_row(input, prior, &r);
            }
            if input == "truth" && tag == "recentred" {
                println!("== truth, t* prediction off (every box at the scan time)");
                for prior in BirthPrior::ALL {
                    let r = track_and_evaluate_with(&d, &ann, prior, &off);
                    print_table3_row(input, prior, &r);
                }
            }
        }
    }
}
